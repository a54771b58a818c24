"""Old and new logs: version 1 (all JSON, run-clock times) replays and re-simulates as before;
version 2 (protobuf Foxglove poses and events, Unix log times) opens in rerun's own MCAP loader
with the poses where amr-hil puts them."""

from __future__ import annotations

import math
import subprocess
from pathlib import Path

import pytest
from foxglove_schemas_protobuf.Log_pb2 import Log
from foxglove_schemas_protobuf.PoseInFrame_pb2 import PoseInFrame
from foxglove_schemas_protobuf.PosesInFrame_pb2 import PosesInFrame
from helpers.paths import AMR_HIL, ROOT, TEST_DATA
from helpers.raw_log import raw_messages
from mcap.reader import make_reader
from mcap_protobuf.schema import build_file_descriptor_set

from amr_hil.log import RunLog, topics
from amr_hil.replay.data import load_run
from amr_hil.replay.resim import resimulate
from amr_hil.replay.summary import summarize

pytestmark = pytest.mark.slow  # lockstep runs in subprocesses, rerun's importer


@pytest.fixture(scope="module")
def lockstep_log(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A version 2 log: the 3.2 path, lockstep, stopped after 3 s, in the limits mode the
    version 1 logs were written in (``limits.mode = "scale"``, the only one then)."""
    file = tmp_path_factory.mktemp("v2") / "run.mcap"
    done = subprocess.run(
        [*AMR_HIL, "run", "--lockstep", "--duration", "3", "--log",
         str(file), "--set", "limits.mode=scale"], cwd=ROOT, capture_output=True, text=True,
        timeout=300,
    )  # fmt: skip
    assert done.returncode == 1, done.stderr  # not completed within --duration: exit 1
    return file


@pytest.mark.parametrize(("name", "source"), [("v1_lockstep", "encoders"), ("v1_sim", "kinematic")])
def test_version_1_logs_replay_and_resimulate(name: str, source: str) -> None:
    file = TEST_DATA / f"{name}.mcap"
    run = RunLog(file, progress=False)
    assert run.metadata["versions"]["amr_hil_schema_version"] == "1"
    assert run.time_origin_ns == 0  # no 'clock' record: log times are the run clock
    data = load_run(file, progress=False)
    pose = data.pose()
    assert len(pose["t"]) > 250 and pose["t"][0] == 0.0
    assert pose["x"][0] == pytest.approx(data.motions()[0]["x"])
    s = summarize(data)
    assert 3.0 <= s.duration_s < 3.2 and not s.completed  # --duration 3, then the ramp down
    assert [e["event"] for e in data.events][:1] == ["start"]
    result = resimulate(file, progress=False)
    assert result.source == source and result.steps > 290
    assert result.identical, result.describe()


def test_version_2_log_reads_like_version_1(lockstep_log: Path) -> None:
    """The same run in both versions reads into the same columns on the run clock: the
    cycles' times, the record counts and the events agree, and the poses are the same to well
    under a millimetre (the board run itself changed a little since the version 1 logs were
    written: issue 12 stamps /truth at its sample's board time and adds a set-up request)."""
    old, new = (load_run(f, progress=False) for f in (TEST_DATA / "v1_lockstep.mcap", lockstep_log))
    assert list(old.odom["t"]) == list(new.odom["t"]) and len(old.odom["t"]) > 250
    assert list(old.controller["t"]) == list(new.controller["t"])
    assert len(old.truth["t"]) == len(new.truth["t"])
    for track in ("truth", "odom"):
        for column in ("x", "y", "theta"):
            gap = abs(getattr(old, track)[column] - getattr(new, track)[column]).max()
            assert gap < 1e-4, (track, column, gap)
    assert [e["event"] for e in old.events] == [e["event"] for e in new.events]
    assert old.time_origin_ns == 0 and new.time_origin_ns > 1_700_000_000 * 10**9
    result = resimulate(lockstep_log, progress=False)
    assert result.identical and result.steps > 290, result.describe()


def test_foxglove_topics_carry_foxglove_descriptors(lockstep_log: Path) -> None:
    """/odom, /truth, /path and /events: protobuf with Foxglove's own FileDescriptorSet."""
    expected = {"/odom": PoseInFrame, "/truth": PoseInFrame, "/path": PosesInFrame, "/events": Log}
    with lockstep_log.open("rb") as fh:
        summary = make_reader(fh).get_summary()
    assert summary is not None
    channels = {c.topic: c for c in summary.channels.values()}
    for topic, cls in expected.items():
        channel = channels[topic]
        schema = summary.schemas[channel.schema_id]
        assert channel.message_encoding == schema.encoding == "protobuf"
        assert schema.name == cls.DESCRIPTOR.full_name
        assert schema.data == build_file_descriptor_set(cls).SerializeToString()
    assert {c.message_encoding for t, c in channels.items() if t not in expected} == {"json"}


def test_foxglove_sdk_writes_the_same_messages() -> None:
    """The descriptors amr-hil writes (foxglove-schemas-protobuf) have, message by message, the
    fields foxglove-sdk's own writer declares for the same schema (it may add newer ones)."""
    import foxglove.messages as sdk
    from google.protobuf.descriptor_pb2 import FileDescriptorSet

    def fields(data: bytes) -> dict[str, list[tuple[str, int, int, str]]]:
        files = FileDescriptorSet.FromString(data).file
        return {f"{f.package}.{m.name}": [(x.name, x.number, x.type, x.type_name) for x in m.field]
                for f in files for m in f.message_type}  # fmt: skip

    for name, topic in (("PoseInFrame", topics.ODOM), ("PosesInFrame", topics.PATH),
                        ("Log", topics.EVENTS)):  # fmt: skip
        ours = fields(topics.schema_bytes(topic))
        theirs = fields(sdk.__dict__[name].get_schema().data)
        assert ours.keys() <= theirs.keys()
        for message, declared in ours.items():
            assert declared == theirs[message][: len(declared)], message
        assert f"foxglove.{name}" in ours


def test_json_pose_schema_matches_foxglove_pose_in_frame() -> None:
    """The JSON Schema of the pose dicts (and of version-1 poses) has the fields, nesting and
    types of Foxglove's published PoseInFrame, read off its protobuf descriptor."""
    numbers = {1: "number", 2: "number", 3: "integer", 5: "integer", 9: "string", 13: "integer"}

    def shape(schema: dict, descriptor: object) -> None:
        props = schema["properties"]
        for f in descriptor.fields:  # type: ignore[attr-defined]
            kind = None if f.message_type is None else f.message_type.full_name
            if kind == "google.protobuf.Timestamp":
                assert set(props[f.name]["properties"]) == {"sec", "nsec"}
            elif f.message_type is not None:
                shape(props[f.name], f.message_type)
            else:
                assert props[f.name]["type"] == numbers[f.type], f.name
        assert set(props) == {f.name for f in descriptor.fields}  # type: ignore[attr-defined]

    shape(topics.SCHEMAS[topics.ODOM], PoseInFrame.DESCRIPTOR)


def test_rerun_mcap_loader_draws_the_poses_where_amr_hil_puts_them(lockstep_log: Path) -> None:
    """rerun's own MCAP importer (``rerun.chunk.McapReader``, as ``rerun run.mcap`` uses it):
    /odom and /truth become InstancePoses3D at the logged coordinates, on a timeline of the
    run's real date, /events a TextLog and /path one pose per motion."""
    from rerun.chunk import McapReader

    ours = raw_messages(lockstep_log)
    run = RunLog(lockstep_log, progress=False)
    found: dict[str, list[tuple[int, list[float], list[float]]]] = {}
    texts: list[str] = []
    for chunk in McapReader(lockstep_log).stream():
        if chunk.is_static:
            continue
        batch = chunk.to_record_batch()
        names = batch.schema.names
        times = batch.column("message_log_time").cast("int64").to_pylist()
        if "InstancePoses3D:translations" in names:
            xyz = batch.column("InstancePoses3D:translations").to_pylist()
            quat = batch.column("InstancePoses3D:quaternions").to_pylist()
            for t, p, q in zip(times, xyz, quat, strict=True):
                found.setdefault(chunk.entity_path, []).append((t, p, q))
        if "TextLog:text" in names:
            texts += [text for row in batch.column("TextLog:text").to_pylist() for text in row]
    for topic in ("/odom", "/truth"):
        drawn = sorted((t, p, q) for t, (p,), (q,) in found[topic])
        logged = sorted(
            (run.time_origin_ns + run_ns,
             [m["pose"]["position"][k] for k in "xyz"],
             [m["pose"]["orientation"][k] for k in "xyzw"])
            for run_ns, m in ours[topic]
        )  # fmt: skip
        assert len(drawn) == len(logged) > 250
        for (t, p, q), (t_logged, p_logged, q_logged) in zip(drawn, logged, strict=True):
            assert t == t_logged
            assert p == pytest.approx(p_logged, abs=1e-6) and p[2] == 0.0  # rerun keeps float32
            assert q == pytest.approx(q_logged, abs=1e-6)
    # The robot starts at motion 0 and moves towards motion 1: drawn there, not mirrored.
    (_, (start,), _) = min(found["/truth"], key=lambda record: record[0])
    motion0 = ours["/path"][0][1]["poses"][0]["position"]
    assert start[:2] == pytest.approx([motion0["x"], motion0["y"]], abs=1e-6)
    (_, motions, _), = found["/path"]
    assert len(motions) == 7
    assert texts[0].startswith("start t=0.0") and any(t.startswith("end ") for t in texts)
    first_ns = min(t for t, _, _ in found["/odom"])
    assert first_ns > 1_700_000_000 * 10**9 and not math.isnan(first_ns)  # a real date
