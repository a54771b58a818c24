"""RunLogWriter: schemas, channels, metadata and counts read back with mcap's own readers."""

from __future__ import annotations

import io
import json
import math
import os
import signal
import subprocess
import sys
import textwrap
import threading
import time
from pathlib import Path
from typing import Any

import pytest
from foxglove_schemas_protobuf.Log_pb2 import Log
from foxglove_schemas_protobuf.PoseInFrame_pb2 import PoseInFrame
from helpers import problems
from helpers.paths import ROOT
from helpers.run_logs import FakePath, controller_msg
from mcap.reader import NonSeekingReader, make_reader
from mcap_protobuf.decoder import DecoderFactory
from mcap_protobuf.schema import build_file_descriptor_set

from amr_hil.config import Config
from amr_hil.log import LogError, RunLogWriter, pose_from_message, pose_in_frame, topics
from amr_hil.log.reader import RunLog


def make_writer(file: Path, **kw: Any) -> RunLogWriter:
    return RunLogWriter(file, config=Config(), path=FakePath(), versions={"board": "emu-1.0"}, **kw)


START_NS = 1_750_000_000_123_456_789
"""A Unix time [ns] for run-clock 0 (2025-06-15)."""


@pytest.mark.parametrize("threaded", [True, False])
def test_round_trip_schemas_channels_metadata_counts(tmp_path: Path, threaded: bool) -> None:
    file = tmp_path / "run.mcap"
    with make_writer(file, threaded=threaded, queue_size=1000, flush_period_s=0.05) as log:
        log.set_time_origin(START_NS)
        for k in range(100):
            t_ns = START_NS + k * 10_000_000
            log.write(topics.TRUTH, t_ns, pose_in_frame(t_ns, 0.01 * k, -0.02 * k, 0.03 * k))
            log.write(topics.CONTROLLER, t_ns, controller_msg(k * 0.01, k))
        log.write(topics.EVENTS, START_NS + 990_000_000, topics.event(0.99, "end", reason="test"))
    assert log.dropped == 0
    with file.open("rb") as fh:
        reader = make_reader(fh, decoder_factories=[DecoderFactory()])
        summary = reader.get_summary()
        assert summary is not None
        schemas = {s.name: s for s in summary.schemas.values()}
        assert set(schemas) == {"foxglove.PoseInFrame", "amr_hil.Controller", "foxglove.Log"}
        # The protobuf schemas are Foxglove's own descriptors (foxglove-schemas-protobuf).
        for name, cls in (("foxglove.PoseInFrame", PoseInFrame), ("foxglove.Log", Log)):
            assert schemas[name].encoding == "protobuf"
            assert schemas[name].data == build_file_descriptor_set(cls).SerializeToString()
        controller_schema = json.loads(schemas["amr_hil.Controller"].data)
        assert schemas["amr_hil.Controller"].encoding == "jsonschema"
        assert controller_schema["$id"] == "amr_hil.Controller/v2"
        channels = {c.topic: c for c in summary.channels.values()}
        assert set(channels) == {"/truth", "/controller", "/events"}
        assert {t: c.message_encoding for t, c in channels.items()} == {
            "/truth": "protobuf", "/controller": "json", "/events": "protobuf"}  # fmt: skip
        for channel in channels.values():
            assert channel.metadata == {"amr_hil_schema_version": "2"}
        counts = {channels_by_id.topic: n for channels_by_id, n in (
            (summary.channels[cid], n)
            for cid, n in summary.statistics.channel_message_counts.items()
        )}  # fmt: skip
        # 100 poses, 100 controller steps, one 'end' and the writer's closing 'log_closed'.
        assert counts == {"/truth": 100, "/controller": 100, "/events": 2}
        assert summary.statistics.message_start_time == START_NS
        meta = {m.name: m.metadata for m in reader.iter_metadata()}
        assert set(meta) == {"config", "path", "versions", "clock", "log_stats"}
        assert meta["clock"] == {"start_unix_ns": str(START_NS)}
        assert json.loads(meta["config"]["json"]) == Config().to_dict()
        assert json.loads(meta["config"]["controller"])["gamma"] == 1.35
        assert json.loads(meta["path"]["json"]) == FakePath().to_dict()
        assert meta["versions"]["board"] == "emu-1.0"
        assert meta["versions"]["amr_hil_schema_version"] == "2"
        assert meta["log_stats"] == {"dropped": "0", "messages": "201"}
        ctrl = [json.loads(m.data) for _, _, m in reader.iter_messages(topics=["/controller"])]
        decoded = {
            topic: [(m.log_time, d) for _, _, m, d in reader.iter_decoded_messages(topics=[topic])]
            for topic in ("/truth", "/events")
        }
    assert ctrl[37] == controller_msg(0.37, 37)  # floats survive the JSON round trip exactly
    t_ns, truth = decoded["/truth"][50]
    assert truth.frame_id == "world" and truth.timestamp.ToNanoseconds() == t_ns
    assert t_ns == START_NS + 500_000_000
    assert (truth.pose.position.x, truth.pose.position.y) == (0.5, -1.0)
    q = truth.pose.orientation
    assert 2 * math.atan2(q.z, q.w) == pytest.approx(1.5, abs=1e-12) and q.x == q.y == 0.0
    (end_ns, end), (closed_ns, closed) = decoded["/events"]
    assert (end.message, end.level, end.name) == ('end t=0.99 reason="test"', Log.WARNING,
                                                  "amr_hil")  # fmt: skip
    assert end.timestamp.ToNanoseconds() == end_ns == START_NS + 990_000_000
    # The closing record's t is the last log time on the run clock, (t_ns - start) * 1e-9.
    assert closed.message == f"log_closed t={990_000_000 * 1e-9!r} dropped=0 messages=201"
    assert closed_ns == end_ns and closed.level == Log.INFO
    back = RunLog(file).read_all()
    assert [m.run_time_ns for m in back[:4]] == [0, 0, 10_000_000, 10_000_000]
    assert back[-2].data == topics.event(0.99, "end", reason="test")


def test_messages_match_their_schemas() -> None:
    assert problems(topics.TRUTH, pose_in_frame(1_500_000_000, 1.0, 2.0, 3.0)) == []
    assert problems(topics.CONTROLLER, controller_msg(0.0, 1)) == []
    bad = controller_msg(0.0, 1)
    del bad["alpha"]
    bad["target"] = 1.5
    found = problems(topics.CONTROLLER, bad)
    assert any("'alpha' is a required property" in p for p in found)
    assert any("target: 1.5 is not of type 'integer'" in p for p in found)
    assert problems("/nope", {}) == ["unknown topic '/nope'"]
    msg = pose_in_frame(2_000_000_001, 0.0, 0.0, -3.0)
    assert msg["timestamp"] == {"sec": 2, "nsec": 1}
    assert pose_from_message(msg)[2] == pytest.approx(-3.0, abs=1e-12)
    assert problems(topics.EVENTS, topics.event(1.0, "motion_reached", target=2, a=0.01)) == []
    assert problems(topics.EVENTS, {"t": 1.0, "event": "nap"})  # not an event kind
    with pytest.raises(ValueError, match="unknown event 'nap'"):
        topics.event(1.0, "nap")


def test_event_text_round_trips_every_field() -> None:
    """/events as foxglove.Log keeps its fields: ``EVENT t=T key=VALUE ...`` with JSON values."""
    message = topics.event(12.5, "end", reason='a "quoted" reason = x', target=3, a=1 / 3,
                           ok=True)  # fmt: skip
    text = topics.event_text(message)
    assert text == (
        'end t=12.5 reason="a \\"quoted\\" reason = x" target=3 a=0.3333333333333333 ok=true'
    )
    assert topics.parse_event_text(text) == message
    with pytest.raises(ValueError, match="expected ' key=VALUE'"):
        topics.parse_event_text("end t=1 junk")


def test_time_origin_is_set_once_before_any_record(tmp_path: Path) -> None:
    with make_writer(tmp_path / "a.mcap", threaded=False) as log:
        log.write(topics.CONTROLLER, 0, controller_msg(0.0, 0))
        with pytest.raises(LogError, match="set once, before any record"):
            log.set_time_origin(START_NS)


def test_sync_mode_is_deterministic(tmp_path: Path) -> None:
    files = [tmp_path / "a.mcap", tmp_path / "b.mcap"]
    for file in files:
        with make_writer(file, threaded=False, flush_period_s=0.1) as log:
            for k in range(300):
                log.write(topics.CONTROLLER, k * 10_000_000, controller_msg(k * 0.01, k))
    assert files[0].read_bytes() == files[1].read_bytes()
    chunks = sum(1 for _ in NonSeekingReader(files[0].open("rb")).iter_messages())
    assert chunks == 301


def test_full_queue_drops_and_counts(tmp_path: Path) -> None:
    release = threading.Event()
    taken = threading.Event()

    class SlowWriter(RunLogWriter):
        def _write_one(self, item: Any) -> None:
            if item[0] == topics.CONTROLLER and not release.is_set():
                taken.set()
                release.wait(5.0)
            super()._write_one(item)

    file = tmp_path / "drop.mcap"
    log = SlowWriter(file, config=Config(), path=FakePath(), versions={}, queue_size=2)
    log.write(topics.CONTROLLER, 0, controller_msg(0.0, 0))
    assert taken.wait(5.0)  # the thread holds record 0; the queue has room for 2 more
    for k in range(1, 8):
        log.write(topics.CONTROLLER, k, controller_msg(k * 1e-9, k))
    assert log.dropped == 5
    release.set()
    log.close()
    log.close()  # idempotent
    messages = RunLog(file).read_all()
    assert [m.data["xe"] for m in messages if m.topic == "/controller"] == [0.0, 0.1, 0.2]
    closing = [m.data for m in messages if m.topic == "/events"]
    assert closing == [{"t": 2e-9, "event": "log_closed", "dropped": 5, "messages": 3}]
    meta = {m.name: m.metadata for m in make_reader(file.open("rb")).iter_metadata()}
    assert meta["log_stats"]["dropped"] == "5"


def test_errors_and_exit_paths(tmp_path: Path) -> None:
    file = tmp_path / "exc.mcap"
    with pytest.raises(RuntimeError), make_writer(file) as log:
        log.write(topics.CONTROLLER, 0, controller_msg(0.0, 0))
        raise RuntimeError("loop crashed")
    run = RunLog(file)
    assert len(run.read_all()) == 2 and run.report is not None and run.report.complete
    with pytest.raises(LogError, match="after close"):
        log.write(topics.CONTROLLER, 1, controller_msg(0.0, 0))
    with make_writer(tmp_path / "t.mcap") as log, pytest.raises(LogError, match="unknown topic"):
        log.write("/cmd_vel", 0, {})
    log = make_writer(tmp_path / "bad.mcap")
    log.write(topics.CONTROLLER, 0, {"t": object()})
    with pytest.raises(LogError, match=r"/controller message cannot be encoded.*not JSON"):
        log.close()
    log = make_writer(tmp_path / "bad_pose.mcap")
    log.write(topics.ODOM, 0, {"frame_id": "world", "pose": {}})
    with pytest.raises(LogError, match=r"/odom message cannot be encoded.*timestamp"):
        log.close()
    with pytest.raises(LogError, match="cannot be created"):
        make_writer(tmp_path / "exc.mcap" / "sub.mcap")


@pytest.mark.parametrize("threaded", [True, False])
def test_a_full_device_is_a_log_error_naming_the_file(threaded: bool) -> None:
    if not Path("/dev/full").exists():
        pytest.skip("needs /dev/full")
    with pytest.raises(LogError, match=r"/dev/full: cannot be written \(No space left"):
        make_writer(Path("/dev/full"), threaded=threaded)


@pytest.mark.parametrize("threaded", [True, False])
def test_a_huge_flush_period_writes_a_readable_log(tmp_path: Path, threaded: bool) -> None:
    """The config allows any finite period > 0; 1e300 s means: flush only at close."""
    file = tmp_path / "huge.mcap"
    with make_writer(file, threaded=threaded, flush_period_s=1e300) as log:
        for k in range(10):
            log.write(topics.CONTROLLER, k * 10_000_000, controller_msg(k * 0.01, k))
    run = RunLog(file)
    assert len(run.read_all()) == 11 and run.report is not None and run.report.complete


KILLED_WRITER = textwrap.dedent(
    """
    import sys, time
    from amr_hil.config import Config
    from amr_hil.log import RunLogWriter, pose_in_frame
    class P:
        def to_dict(self): return {"source": "x", "motions": []}
    log = RunLogWriter(sys.argv[1], config=Config(), path=P(), versions={},
                       queue_size=1000, flush_period_s=0.25)
    start = time.monotonic()
    k = 0
    while True:
        t_ns = int((time.monotonic() - start) * 1e9)
        log.write("/truth", t_ns, pose_in_frame(t_ns, k * 1e-3, 0.0, 0.0))
        k += 1
        if k % 50 == 0:
            print(t_ns, flush=True)
        time.sleep(0.004)
    """
)


@pytest.mark.slow
def test_sigkilled_writer_leaves_a_readable_file(tmp_path: Path) -> None:
    file = tmp_path / "killed.mcap"
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    proc = subprocess.Popen(
        [sys.executable, "-c", KILLED_WRITER, str(file)], stdout=subprocess.PIPE, text=True, env=env
    )
    assert proc.stdout is not None
    last_ns = 0
    deadline = time.monotonic() + 20.0
    while last_ns < 1_500_000_000 and time.monotonic() < deadline:
        last_ns = int(proc.stdout.readline())
    proc.send_signal(signal.SIGKILL)
    proc.wait()
    assert last_ns >= 1_500_000_000
    # mcap's non-seeking reader recovers every complete chunk, then stops at the torn end.
    times = []
    with file.open("rb") as fh, pytest.raises(Exception):  # noqa: B017
        for _, _, message in NonSeekingReader(fh).iter_messages(log_time_order=False):
            times.append(message.log_time)
    assert times and max(times) >= last_ns - 1_000_000_000
    run = RunLog(file)
    recovered = run.read_all()
    assert run.report is not None and not run.report.complete
    assert "truncated" in (run.report.warning or "")
    assert len(recovered) == len(times)
    assert recovered[-1].log_time_ns == times[-1]
    assert run.metadata["versions"]["amr_hil_schema_version"] == "2"


class RecordingTee:
    """A LogTee that keeps what it is handed."""

    def __init__(self) -> None:
        self.channels: list[Any] = []
        self.messages: list[tuple[str, int, bytes]] = []

    def channel(self, info: Any) -> None:
        self.channels.append(info)

    def message(self, topic: str, log_time_ns: int, data: bytes) -> None:
        self.messages.append((topic, log_time_ns, data))


@pytest.mark.parametrize("threaded", [True, False])
def test_the_tee_is_handed_the_files_channels_and_bytes(tmp_path: Path, threaded: bool) -> None:
    file = tmp_path / "run.mcap"
    tee = RecordingTee()
    with make_writer(file, threaded=threaded, tee=tee) as log:
        for k in range(20):
            t_ns = k * 10_000_000
            log.write(topics.ODOM, t_ns, pose_in_frame(t_ns, 0.01 * k, 0.0, 0.0))
            log.write(topics.CONTROLLER, t_ns, controller_msg(t_ns * 1e-9, k))
    with file.open("rb") as fh:
        stored = list(make_reader(fh).iter_messages())
    assert tee.messages == [(c.topic, m.log_time, m.data) for _, c, m in stored]
    assert tee.messages[-1][0] == topics.EVENTS  # the closing record too
    seen = {(s.name, s.encoding, s.data, c.topic, c.message_encoding) for s, c, _ in stored}
    announced = {(i.schema_name, i.schema_encoding, i.schema_data, i.topic, i.message_encoding)
                 for i in tee.channels}  # fmt: skip
    assert announced == seen and len(tee.channels) == 3  # each channel once
def test_a_file_in_the_way_of_the_folder_is_named_as_not_a_directory(tmp_path: Path) -> None:
    # mkdir said "File exists" for /etc/hostname/x.mcap; the cause is a file, not a folder.
    blocker = tmp_path / "hostname"
    blocker.write_text("robot\n")
    for file in (blocker / "x.mcap", blocker / "deeper" / "x.mcap"):
        with pytest.raises(LogError, match=f"{blocker} is not a directory") as caught:
            make_writer(file)
        assert "\n" not in str(caught.value)


@pytest.mark.slow  # a fresh interpreter
def test_a_disk_full_at_the_start_leaves_no_empty_log(tmp_path: Path) -> None:
    # A file-size limit of 0 (RLIMIT_FSIZE) fails the first write as a full disk would.
    file = tmp_path / "full.mcap"
    script = textwrap.dedent(
        f"""
        import resource, signal, sys
        sys.path.insert(0, {str(ROOT / "tests")!r})
        signal.signal(signal.SIGXFSZ, signal.SIG_IGN)
        resource.setrlimit(resource.RLIMIT_FSIZE, (0, 0))
        from test_log_writer import make_writer
        from amr_hil.log import LogError
        try:
            make_writer({str(file)!r}, threaded=False)
        except LogError as err:
            print(err)
        """
    )
    done = subprocess.run(
        [sys.executable, "-c", script], capture_output=True, text=True, timeout=60, cwd=ROOT
    )
    said = done.stdout.strip()
    assert done.returncode == 0, done.stderr
    assert said.startswith(f"log {file}: cannot be written (File too large)"), said
    assert said.endswith("nothing was kept") and "\n" not in said
    assert not file.exists()


def test_damaged_metadata_fails_the_data_section_crc(tmp_path: Path) -> None:
    # Two flipped bits in the config metadata (rate_hz 100 -> 1) changed replay's jitter
    # silently; the data section's CRC (mcap's DataEnd) now covers the metadata records.
    from mcap.stream_reader import CRCValidationError, StreamReader

    file = tmp_path / "crc.mcap"
    with make_writer(file, threaded=False) as log:
        log.write(topics.CONTROLLER, 0, controller_msg(0.0, 0))
    data = bytearray(file.read_bytes())
    assert list(StreamReader(io.BytesIO(data), validate_crcs=True).records)  # intact
    at = data.index(b'"rate_hz": 100.0')
    data[at + len('"rate_hz": ') : at + len('"rate_hz": 100')] = b"001"  # 100 -> 001
    with pytest.raises(CRCValidationError):
        list(StreamReader(io.BytesIO(data), validate_crcs=True).records)
