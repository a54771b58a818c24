"""--resim: clean logs re-simulate bit for bit; an altered one reports its first divergence."""

from __future__ import annotations

import json
import math
import subprocess
import sys
from collections.abc import Callable
from pathlib import Path
from typing import Any

import pytest
from helpers.paths import ROOT
from helpers.raw_log import raw_messages
from mcap.reader import make_reader
from mcap.writer import Writer

from amr_hil.cli import main as cli_main
from amr_hil.replay.data import load_run
from amr_hil.replay.resim import resimulate
from amr_hil.replay.summary import summarize

Edit = Callable[[str, int, dict[str, Any]], dict[str, Any]]


def rewrite(src: Path, dst: Path, edit: Edit) -> None:
    """Copy a log record by record with mcap's reader and writer, passing each JSON message by
    edit (the protobuf ones are copied as they are)."""
    with src.open("rb") as fin, dst.open("wb") as fout:
        reader = make_reader(fin)
        writer = Writer(fout)
        writer.start()
        for meta in reader.iter_metadata():
            writer.add_metadata(meta.name, dict(meta.metadata))
        schemas: dict[int, int] = {}
        channels: dict[int, int] = {}
        for schema, channel, message in reader.iter_messages(log_time_order=False):
            assert schema is not None
            if schema.id not in schemas:
                schemas[schema.id] = writer.register_schema(schema.name, schema.encoding,
                                                            schema.data)  # fmt: skip
            if channel.id not in channels:
                channels[channel.id] = writer.register_channel(
                    channel.topic, channel.message_encoding, schemas[schema.id],
                    dict(channel.metadata),
                )  # fmt: skip
            data = message.data
            if channel.message_encoding == "json":
                edited = edit(channel.topic, message.log_time, json.loads(data))
                data = json.dumps(edited).encode()
            writer.add_message(channels[channel.id], message.log_time, data,
                               message.publish_time)  # fmt: skip
        writer.finish()


@pytest.fixture(scope="module")
def logs(
    tmp_path_factory: pytest.TempPathFactory, sim_file: tuple[Path, Any], board_file: Path
) -> dict[str, Path]:
    """The session's two logs (read only) and a folder for altered copies."""
    return {"sim": sim_file[0], "board": board_file, "dir": tmp_path_factory.mktemp("resim")}


@pytest.mark.slow
def test_clean_logs_are_identical(logs: dict[str, Path]) -> None:
    sim = resimulate(logs["sim"])
    assert sim.identical and sim.source == "kinematic" and sim.steps > 2000
    assert sim.values_compared > 25 * sim.steps  # 19 controller fields + 6 truth fields
    board = resimulate(logs["board"])
    assert board.identical and board.source == "encoders" and board.steps > 2000
    assert board.unmatched == () and "bit for bit" in board.describe()


def nudge(topic: str, field: str, at_ns: int, how: Callable[[Any], Any]) -> Edit:
    def edit(t: str, log_time: int, data: dict[str, Any]) -> dict[str, Any]:
        if t == topic and log_time == at_ns:
            data[field] = how(data[field])
        return data

    return edit


@pytest.mark.parametrize(
    ("log", "topic", "field", "how"),
    [
        ("sim", "/controller", "omega", lambda v: math.nextafter(v, math.inf)),
        ("board", "/controller", "alpha", lambda v: v + 1e-9),
        ("board", "/wheels/command", "axis1_velocity_word", lambda w: w + 1),
        ("board", "/wheels/encoder", "right_counts", lambda c: c + 1),
    ],
)
@pytest.mark.slow
def test_altered_log_reports_the_first_divergence(
    logs: dict[str, Path], log: str, topic: str, field: str, how: Callable[[Any], Any]
) -> None:
    at_ns = 5_000_000_000  # cycle 500
    altered = logs["dir"] / f"altered-{log}-{field}.mcap"
    rewrite(logs[log], altered, nudge(topic, field, at_ns, how))
    result = resimulate(altered)
    d = result.divergence
    assert d is not None
    assert d.t_s == pytest.approx(5.0)
    if topic == "/wheels/encoder":  # a wrong count shows in the odometry of that cycle
        assert (d.topic, d.field) == ("/odom", "pose.position.x")
    else:
        assert (d.topic, d.field) == (topic, field)
        assert d.logged == how(d.resim)
    assert "first divergence at t = 5.000000 s" in result.describe()


@pytest.mark.slow
def test_cli_exit_status(logs: dict[str, Path], capsys: pytest.CaptureFixture) -> None:
    assert cli_main(["replay", str(logs["board"]), "--resim"]) == 0
    assert "identical to the log, bit for bit" in capsys.readouterr().out
    # a what-if gain: the very first step differs
    assert cli_main(["replay", str(logs["sim"]), "--resim", "--set", "controller.gamma=1.4"]) == 1
    out = capsys.readouterr().out
    assert "first divergence at t = 0.000000 s: /controller" in out
    assert cli_main(["replay", str(logs["sim"]), "--resim", "--set", "controller.nope=1"]) == 2
    assert "unknown key 'controller.nope'" in capsys.readouterr().err
    assert cli_main(["replay", str(logs["sim"]), "--resim", "--json"]) == 0
    resim = json.loads(capsys.readouterr().out)["resim"]
    assert resim["identical"] is True and resim["divergence"] is None


def test_truncated_log_resimulates_up_to_the_damage(logs: dict[str, Path]) -> None:
    data = logs["board"].read_bytes()
    cut = logs["dir"] / "cut.mcap"
    cut.write_bytes(data[: len(data) // 3])
    warnings: list[str] = []
    result = resimulate(cut, on_warning=warnings.append)
    assert result.identical and 100 < result.steps < 2000
    assert result.warning is not None and "truncated" in result.warning
    assert warnings == [result.warning]


@pytest.mark.slow
def test_lockstep_run_log(tmp_path: Path) -> None:
    """A real `amr-hil run --lockstep` log: summary against the raw messages, resim identical."""
    file = tmp_path / "lockstep.mcap"
    proc = subprocess.run(
        [sys.executable, "-m", "amr_hil", "run", "--lockstep", "--log", str(file)],
        capture_output=True, text=True, timeout=120, cwd=ROOT,
    )  # fmt: skip
    assert proc.returncode == 0, proc.stderr
    run = load_run(file)
    s = summarize(run)
    raw = raw_messages(file)
    last = run.motions()[-1]
    truth_end = raw["/truth"][-1][1]["pose"]["position"]
    assert s.completed and s.ended == "path_complete"
    assert s.cycles == len(raw["/controller"])
    assert s.final_position_error_m == pytest.approx(
        math.hypot(truth_end["x"] - last["x"], truth_end["y"] - last["y"]), abs=1e-12
    )
    misses = sum(d["deadline_miss"] for _, d in raw["/loop/timing"])
    assert s.deadline_misses == misses
    odom_end = raw["/odom"][-1][1]["pose"]["position"]
    truth_at = {t: d["pose"]["position"] for t, d in raw["/truth"]}
    t_odom = raw["/odom"][-1][0]
    if t_odom in truth_at:
        p = truth_at[t_odom]
        gap = math.hypot(odom_end["x"] - p["x"], odom_end["y"] - p["y"])
        assert s.odom_drift_final_m == pytest.approx(gap, abs=1e-12)
    start = next(d for _, d in raw["/events"] if d["event"] == "start")
    first = raw["/wheels/encoder"][0][1]
    assert isinstance(start["left_counts"], int) and isinstance(start["right_counts"], int)
    assert abs(start["left_counts"] - first["left_counts"]) < 50  # the reading before cycle 0
    result = resimulate(file)
    assert result.source == "encoders" and result.steps == s.cycles
    assert result.identical, result.describe()
