"""RunLog: streaming reads, truncated and corrupted files, not-MCAP and unknown versions."""

from __future__ import annotations

import json
import os
import random
from pathlib import Path

import pytest
from helpers.run_logs import FakePath, controller_msg
from mcap.records import Chunk, Message
from mcap.stream_reader import StreamReader, breakup_chunk
from mcap.writer import Writer

from amr_hil.config import Config
from amr_hil.log import LogError, RunLog, RunLogWriter, pose_in_frame, topics

RATE_NS = 10_000_000


def write_log(file: Path, n: int = 500, flush_period_s: float = 0.5) -> None:
    """n cycles at 100 Hz, synchronous writer: one chunk per flush_period_s of log time."""
    with RunLogWriter(
        file, config=Config(), path=FakePath(), versions={}, threaded=False,
        flush_period_s=flush_period_s,
    ) as log:  # fmt: skip
        for k in range(n):
            t_ns = k * RATE_NS
            log.write(topics.TRUTH, t_ns, pose_in_frame(t_ns, k * 1e-3, 0.0, 0.0))
            log.write(topics.CONTROLLER, t_ns, controller_msg(t_ns * 1e-9, k))


def chunks(file: Path) -> list[tuple[int, int, int]]:
    """(start offset, end offset, message count) of every chunk, found with mcap's StreamReader."""
    out = []
    with file.open("rb") as fh:
        reader = StreamReader(fh, emit_chunks=True)
        pos = 8
        for record in reader.records:
            end = reader._stream.count
            if isinstance(record, Chunk):
                n = sum(isinstance(r, Message) for r in breakup_chunk(record))
                out.append((pos, end, n))
            pos = end
    return out


def chunk_offsets(file: Path) -> list[int]:
    return [start for start, _, _ in chunks(file)]


def test_clean_file_reads_completely(tmp_path: Path) -> None:
    file = tmp_path / "a.mcap"
    write_log(file)
    run = RunLog(file, progress=False)
    assert json.loads(run.metadata["config"]["json"]) == Config().to_dict()
    messages = run.read_all()
    assert len(messages) == 1001
    assert run.report is not None and run.report.complete and run.report.warning is None
    assert run.report.seconds == pytest.approx(4.99)
    ctrl = [m for m in run.messages([topics.CONTROLLER])]
    assert [m.data for m in ctrl[:3]] == [controller_msg(k * 0.01, k) for k in range(3)]
    assert run.metadata["log_stats"]["messages"] == "1000"
    assert run.metadata_json("path") == FakePath().to_dict()


def test_truncated_file_replays_up_to_the_damage(tmp_path: Path) -> None:
    file = tmp_path / "a.mcap"
    write_log(file)
    data = file.read_bytes()
    layout = chunks(file)
    offsets = [start for start, _, _ in layout]
    # 5 s of log, a chunk closed when 0.5 s of log time passed (after /truth at 0.5 s, 1.0 s...);
    # the last chunk also holds the writer's closing /events record.
    assert [n for _, _, n in layout] == [101] + [100] * 9
    rng = random.Random(1)
    cuts = [*rng.sample(range(offsets[0], len(data)), 40), offsets[3], offsets[3] + 1]
    all_times = [k * RATE_NS for k in range(500) for _ in range(2)] + [499 * RATE_NS]
    warnings: list[str] = []
    for cut in cuts:
        part = tmp_path / "cut.mcap"
        part.write_bytes(data[:cut])
        run = RunLog(part, on_warning=warnings.append)
        messages = run.read_all()
        report = run.report
        assert report is not None
        # Every chunk that ends before the cut is recovered, nothing after it.
        expected = sum(n for _, end, n in layout if end <= cut)
        assert len(messages) == report.messages == expected
        assert [m.log_time_ns for m in messages] == all_times[:expected]
        assert not report.complete and report.warning is not None
        assert "truncated" in report.warning and str(part) in report.warning
    assert len(warnings) == len(cuts)


def test_corrupted_chunk_stops_there_with_a_warning(tmp_path: Path) -> None:
    file = tmp_path / "a.mcap"
    write_log(file)
    data = bytearray(file.read_bytes())
    offsets = chunk_offsets(file)
    data[offsets[4] + 200] ^= 0xFF  # inside the compressed data of the fifth chunk
    file.write_bytes(bytes(data))
    run = RunLog(file)
    messages = run.read_all()
    assert len(messages) == 401  # four good chunks: /truth of cycles 0..200, /controller 0..199
    assert run.report is not None and run.report.damage is not None
    assert "chunk" in run.report.damage
    assert "recovered 401 messages (2.00 s" in (run.report.warning or "")


def test_corrupted_record_length_is_reported(tmp_path: Path) -> None:
    file = tmp_path / "a.mcap"
    write_log(file)
    data = bytearray(file.read_bytes())
    offsets = chunk_offsets(file)
    data[offsets[2] + 8] = 0x7F  # absurd record length
    file.write_bytes(bytes(data))
    run = RunLog(file)
    assert len(run.read_all()) == 201
    assert run.report is not None and "remain" in (run.report.damage or "")


@pytest.mark.parametrize(
    "content", [b"", b"hello world, not mcap", b"\x89MCAP0\r", json.dumps({"a": 1}).encode()]
)
def test_not_mcap_is_one_clear_error(tmp_path: Path, content: bytes) -> None:
    file = tmp_path / "x.mcap"
    file.write_bytes(content)
    with pytest.raises(LogError, match=r"x\.mcap: not an MCAP file"):
        RunLog(file)


def test_missing_file_and_directory(tmp_path: Path) -> None:
    with pytest.raises(LogError, match="no such file"):
        RunLog(tmp_path / "nope.mcap")
    with pytest.raises(LogError, match="is a directory"):
        RunLog(tmp_path)


def test_unknown_schema_version_says_so(tmp_path: Path) -> None:
    file = tmp_path / "v3.mcap"
    with file.open("wb") as fh:
        w = Writer(fh)
        w.start()
        sid = w.register_schema("amr_hil.Controller", "jsonschema", b"{}")
        cid = w.register_channel("/controller", "json", sid, {"amr_hil_schema_version": "3"})
        w.add_message(cid, 0, b"{}", 0)
        w.finish()
    with pytest.raises(LogError, match=r"unknown schema version.*'3'"):
        RunLog(file).read_all()
    foreign = tmp_path / "foreign.mcap"
    with foreign.open("wb") as fh:
        w = Writer(fh)
        w.start()
        w.add_metadata("versions", {"amr_hil_schema_version": "9"})
        w.finish()
    with pytest.raises(LogError, match="unknown schema version"):
        RunLog(foreign)


def test_unusable_paths_are_one_clear_error(tmp_path: Path) -> None:
    plain = tmp_path / "plain.mcap"
    write_log(plain, n=10)
    loop = tmp_path / "loop.mcap"
    loop.symlink_to(loop)
    fifo = tmp_path / "fifo.mcap"
    os.mkfifo(fifo)
    cases = [
        (plain / "x.mcap", "Not a directory"),
        (loop, "Too many levels of symbolic links"),
        (tmp_path / ("a" * 300), "File name too long"),
        (fifo, "not a regular file"),
    ]
    for file, what in cases:
        with pytest.raises(LogError, match=what) as err:
            RunLog(file)
        assert str(file) in str(err.value)


def test_unknown_record_inside_the_data_is_skipped_with_a_warning(tmp_path: Path) -> None:
    """A chunk whose opcode byte is damaged into the private range (>= 0x80) is skipped."""
    file = tmp_path / "a.mcap"
    write_log(file)
    layout = chunks(file)
    data = bytearray(file.read_bytes())
    data[layout[3][0]] = 0x86
    file.write_bytes(bytes(data))
    run = RunLog(file)
    messages = run.read_all()
    assert len(messages) == 1001 - layout[3][2]
    assert run.report is not None and not run.report.complete
    assert f"opcode 0x86 at byte {layout[3][0]}" in (run.report.warning or "")


@pytest.mark.parametrize("opcode", [0x02, 0x07, 0x0E, 0x0F])
def test_chunk_damaged_into_a_fixed_shape_record_is_skipped_with_a_warning(
    tmp_path: Path, opcode: int
) -> None:
    """A chunk's opcode byte damaged into footer, message index, summary offset or data end:
    its body does not have that record's shape, so it is skipped and reported, not read as
    the end of the file or ignored in silence."""
    file = tmp_path / "a.mcap"
    write_log(file)
    layout = chunks(file)
    data = bytearray(file.read_bytes())
    data[layout[3][0]] = opcode
    file.write_bytes(bytes(data))
    run = RunLog(file)
    messages = run.read_all()
    assert len(messages) == 1001 - layout[3][2]
    assert run.report is not None and not run.report.complete
    assert f"opcode 0x{opcode:02x} at byte {layout[3][0]}" in (run.report.warning or "")
