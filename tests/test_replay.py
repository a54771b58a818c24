"""amr-hil replay: the summary against values computed independently, figures, rerun, the CLI."""

from __future__ import annotations

import itertools
import json
import math
import struct
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from helpers.paths import PATH_3_2
from helpers.raw_log import raw_messages
from helpers.rrd import column, rrd_chunks
from helpers.run_logs import FAULT_CYCLE, MISSES, jitter
from mcap.writer import Writer

from amr_hil.cli import main as cli_main
from amr_hil.config import Config
from amr_hil.log import RunLogWriter, pose_in_frame, topics
from amr_hil.path import load_path
from amr_hil.replay.data import load_run
from amr_hil.replay.summary import summarize


def test_sim_summary_matches_the_simulation_and_the_raw_log(sim_file: tuple[Path, Any]) -> None:
    file, result = sim_file
    s = summarize(load_run(file))
    raw = raw_messages(file)
    ctrl = [d for _, d in raw["/controller"]]
    truth = [d["pose"]["position"] for _, d in raw["/truth"]]
    assert s.completed and result.completed
    assert s.cycles == len(ctrl) == result.steps
    # arrival times and |a| at the switch: exactly what the simulation itself reported
    assert [a.index for a in s.arrivals] == [r.index for r in result.reached] == [1, 2, 3, 4, 5, 6]
    for arrival, reached in zip(s.arrivals, result.reached, strict=True):
        assert arrival.t_s == pytest.approx(reached.t_s, abs=1e-9)
        assert arrival.a_m == pytest.approx(reached.a_m, abs=1e-12)
        assert arrival.truth_error_m == arrival.a_m  # the sim's controller sees the truth
    # peaks and distance from the raw messages, by plain loops
    assert s.peak_v_mps == max(abs(d["v"]) for d in ctrl) == pytest.approx(result.peak_v_mps)
    assert s.peak_omega_radps == pytest.approx(result.peak_omega_radps, abs=1e-15)
    dist = sum(math.dist((p["x"], p["y"]), (q["x"], q["y"])) for p, q in itertools.pairwise(truth))
    assert s.distance_m == pytest.approx(dist, rel=1e-12)
    assert s.final_position_error_m == pytest.approx(result.final_distance_m, abs=1e-12)
    assert s.final_heading_error_rad == pytest.approx(result.final_heading_error_rad, abs=1e-9)
    assert s.duration_s == pytest.approx(result.t_end_s, abs=1e-9)
    cr = Config().robot.half_track
    wheels = [(d["v"] - d["omega"] * cr, d["v"] + d["omega"] * cr) for d in ctrl]
    assert s.peak_wheel_speed_mps == pytest.approx(max(max(abs(a), abs(b)) for a, b in wheels))
    acc = max(max(abs(w1[0] - w0[0]), abs(w1[1] - w0[1])) / 0.01
              for w0, w1 in itertools.pairwise(wheels))  # fmt: skip
    assert s.peak_wheel_accel_mps2 == pytest.approx(acc, rel=1e-6)
    assert s.odom_drift_final_m is None and s.period_jitter_s is None
    assert s.ended == "path_complete" and s.dropped == 0 and s.damage is None


@pytest.mark.slow
def test_board_summary_timing_link_faults_drift(board_file: Path) -> None:
    s = summarize(load_run(board_file))
    raw = raw_messages(board_file)
    timing = [d for _, d in raw["/loop/timing"]]
    n = len(timing)
    assert s.completed and s.control_source == "odom" and s.pose_source == "truth"
    jit = np.abs(np.array([jitter(k) for k in range(1, n)]))
    assert s.period_jitter_s is not None
    assert s.period_jitter_s.max == pytest.approx(jit.max(), abs=1e-15)
    assert s.period_jitter_s.p50 == pytest.approx(np.percentile(jit, 50), abs=1e-15)
    assert s.period_jitter_s.p99 == pytest.approx(np.percentile(jit, 99), abs=1e-15)
    assert s.compute_s is not None and s.compute_s.max == pytest.approx(7e-5)
    assert s.round_trip_s is not None and s.round_trip_s.max == pytest.approx(2.012e-3)
    assert s.deadline_misses == len(MISSES)
    assert s.board_faults == {"left.position_error": pytest.approx(FAULT_CYCLE * 0.01)}
    assert s.link["frames_sent"] == 10 * ((n - 1) // 10) + 1
    # odometry vs truth at the end, and the largest gap, from the raw poses
    odom = [d["pose"]["position"] for _, d in raw["/odom"]]
    truth = [d["pose"]["position"] for _, d in raw["/truth"]]
    gaps = [math.dist((o["x"], o["y"]), (t["x"], t["y"])) for o, t in zip(odom, truth, strict=True)]
    assert s.odom_drift_final_m == pytest.approx(gaps[-1], abs=1e-12)
    assert s.odom_drift_max_m == pytest.approx(max(gaps), abs=1e-12)
    assert 0.0 < s.odom_drift_max_m < 0.01
    assert s.wheel_source == "/wheels/command"
    cmd = [d for _, d in raw["/wheels/command"]]
    peak = max(max(abs(d["v_left_mps"]), abs(d["v_right_mps"])) for d in cmd)
    assert s.peak_wheel_speed_mps == peak
    # the arrival pose is the odometry the controller saw
    switch = next(a for a in s.arrivals if a.index == 2)
    assert switch.t_s is not None and switch.a_m is not None and switch.a_m <= 0.01
    assert switch.truth_error_m != switch.a_m


def test_cli_json_and_table(sim_file: tuple[Path, Any], capsys: pytest.CaptureFixture) -> None:
    file, result = sim_file
    assert cli_main(["replay", str(file), "--json"]) == 0
    out = json.loads(capsys.readouterr().out)
    summary = out["summary"]
    assert summary["completed"] is True
    assert [a["index"] for a in summary["arrivals"]] == [1, 2, 3, 4, 5, 6]
    # the last motion is reached where the controller says so (then the wheels ramp down)
    assert summary["arrivals"][-1]["t_s"] == pytest.approx(result.reached[-1].t_s)
    assert cli_main(["replay", str(file)]) == 0
    table = capsys.readouterr().out
    assert "final position error" in table and "path_complete" in table
    assert f"{result.reached[2].t_s:.3f} s" in table


def test_cli_bad_input_is_one_line(tmp_path: Path, capsys: pytest.CaptureFixture) -> None:
    bad = tmp_path / "notes.mcap"
    bad.write_text("not a log")
    assert cli_main(["replay", str(bad)]) == 2
    err = capsys.readouterr().err.strip()
    assert err == f"amr-hil replay: error: log {bad}: not an MCAP file (no MCAP magic at its start)"
    assert cli_main(["replay", str(tmp_path / "missing.mcap")]) == 2
    assert "no such file" in capsys.readouterr().err


def test_truncated_log_replays_with_a_warning(
    sim_file: tuple[Path, Any], tmp_path: Path, capsys: pytest.CaptureFixture
) -> None:
    file, _ = sim_file
    data = file.read_bytes()
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(data[: len(data) // 2])
    assert cli_main(["replay", str(cut), "--json"]) == 0
    captured = capsys.readouterr()
    summary = json.loads(captured.out)["summary"]
    assert "warning: log" in captured.err and "truncated" in captured.err
    assert "recovered" in captured.err
    assert not summary["completed"]
    assert 0 < summary["recovered_messages"] < 4448
    assert summary["ended"].startswith("log ends early")


def _png_dpi(file: Path) -> float:
    data = file.read_bytes()
    i = data.index(b"pHYs")
    per_m_x, per_m_y, unit = struct.unpack(">IIB", data[i + 4 : i + 13])
    assert unit == 1 and per_m_x == per_m_y  # pixels per metre, square
    return per_m_x * 0.0254


@pytest.mark.slow
def test_plot_writes_readable_pngs_at_150_dpi(board_file: Path, tmp_path: Path) -> None:
    out = tmp_path / "figs"
    assert cli_main(["replay", str(board_file), "--plot", str(out)]) == 0
    names = sorted(p.name for p in out.iterdir())
    assert names == ["errors.png", "heading.png", "speeds.png", "trajectory.png", "wheels.png"]
    for p in out.iterdir():
        assert p.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" and p.stat().st_size > 20_000
        assert _png_dpi(p) == pytest.approx(150, abs=0.1)


@pytest.mark.slow
@pytest.mark.parametrize(("fmt", "magic"), [("svg", b"<?xml"), ("pdf", b"%PDF")])
def test_plot_format_svg_and_pdf(board_file: Path, tmp_path: Path, fmt: str, magic: bytes) -> None:
    out = tmp_path / fmt
    args = ["replay", str(board_file), "--plot", str(out), "--plot-format", fmt, "--no-progress"]
    assert cli_main(args) == 0
    files = sorted(out.iterdir())
    assert [p.name for p in files] == [f"{n}.{fmt}" for n in
                                       ("errors", "heading", "speeds", "trajectory", "wheels")]
    for p in files:
        assert p.read_bytes()[:5].startswith(magic[:4])


@pytest.mark.slow
def test_every_pair_drawn_together_is_told_apart_and_named(
    board_file: Path, sim_file: tuple[Path, Any], monkeypatch: pytest.MonkeyPatch, tmp_path: Path
) -> None:
    """In every axes, no two named lines share colour and style; every legend entry says what
    its line is (with several runs, which run too); nothing is drawn outside the figure."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg

    from amr_hil.replay import figures

    drawn: list[Any] = []

    def keep(fig: Any, file: Path) -> Path:
        drawn.append(fig)
        return file

    monkeypatch.setattr(figures, "_save", keep)
    for runs in ([load_run(board_file)], [load_run(board_file), load_run(sim_file[0])]):
        drawn.clear()
        figures.write_figures(runs, tmp_path / "figs")
        assert len(drawn) == 5
        stems = {Path(r.file).stem for r in runs} | {Path(r.file).name for r in runs}
        for fig in drawn:
            canvas = FigureCanvasAgg(fig)
            canvas.draw()  # constrained layout, then the extents below
            renderer = canvas.get_renderer()
            box = fig.bbox
            for ax in fig.axes:
                lines = [ln for ln in ax.get_lines() if not ln.get_label().startswith("_")]
                looks = [(ln.get_color(), ln.get_linestyle()) for ln in lines]
                assert len(set(looks)) == len(looks), [ln.get_label() for ln in lines]
                legend = ax.get_legend()
                for text in [] if legend is None else legend.get_texts():
                    label = text.get_text()
                    assert label not in stems and len(label) > 3, label
                    if len(runs) > 1 and label != "motion reached" and not label.startswith(
                        "motion"
                    ):
                        assert any(label.startswith(f"{Path(r.file).name}: ") for r in runs)
                # The axes with its labels, ticks, annotations and legend: inside the figure.
                extent = ax.get_tightbbox(renderer)
                assert box.x0 - 1 <= extent.x0 and extent.x1 <= box.x1 + 1, ax.get_title()
                assert box.y0 - 1 <= extent.y0 and extent.y1 <= box.y1 + 1, ax.get_title()


@pytest.mark.slow
def test_rerun_recording(tmp_path: Path) -> None:
    """REP-103 coordinates (no mirrored y, z up), /events as a TextLog, a view for every
    entity, a new recording id per export named by the log's file name, the real date."""
    import rerun as rr

    from amr_hil.replay.rerun_export import VIEW_ORIGINS

    log = tmp_path / "run.mcap"
    sim = ["sim", "--path", str(PATH_3_2), "--log", str(log), "--set", "loop.rate_hz=50"]
    assert cli_main(sim) == 0
    rrds = [tmp_path / "a" / "run.rrd", tmp_path / "b" / "run.rrd"]
    for rrd in rrds:
        assert cli_main(["replay", str(log), "--rerun", str(rrd), "--no-progress"]) == 0
        assert rrd.read_bytes()[:4] == b"RRF2"
    from rerun.chunk import RrdReader

    ids = {RrdReader(rrd).recordings()[0].recording_id for rrd in rrds}
    assert len(ids) == 2  # two exports never merge in one viewer
    chunks = rrd_chunks(rrds[0])
    assert column(chunks["/__properties"], "RecordingInfo:name") == ["run.mcap"]
    run = load_run(log, progress=False)
    # The truth track where the log has it: y not negated, z = 0, in a z-up right-handed frame.
    positions = column(chunks["/world/truth/pose"], "Points3D:positions")
    assert len(positions) == len(run.truth["t"]) > 100
    assert max(p[1] for p in positions) > 0.5  # the 3.2 path goes to +y
    for p, x, y in zip(positions, run.truth["x"], run.truth["y"], strict=True):
        assert p == pytest.approx([x, y, 0.0], abs=1e-6)
    (xyz,) = column(chunks["/world"], "ViewCoordinates:xyz")
    assert bytes(xyz) == bytes(rr.ViewCoordinates.RIGHT_HAND_Z_UP.as_arrow_array().to_pylist()[0])
    texts = column(chunks["/events"], "TextLog:text")
    assert texts[0] == "start t=0.0" and texts[-1].startswith("log_closed ")
    assert sum(t.startswith("motion_reached ") for t in texts) == 6
    # The real date on a second timeline: log time = clock.start_unix_ns + run time.
    batch = chunks["/controller/target"][0]
    stamps = batch.column("log_time").cast("int64").to_pylist()
    assert stamps[0] == run.time_origin_ns > 1_700_000_000 * 10**9
    # Every entity is in some view of the blueprint, and the blueprint has exactly those views.
    for entity in chunks:
        if not entity.startswith("/__"):
            assert any(entity == o or entity.startswith(o + "/") for o in VIEW_ORIGINS), entity
    views = rrd_chunks(rrds[0], "blueprint")
    origins = {o for batches in views.values()
               for o in column(batches, "ViewBlueprint:space_origin")}  # fmt: skip
    assert origins == set(VIEW_ORIGINS)
    assert "/controller/target" in chunks and "/events" in chunks


@pytest.mark.slow
def test_corrupted_log_replays_up_to_the_damage(
    board_file: Path, tmp_path: Path, capsys: pytest.CaptureFixture
) -> None:
    from mcap.reader import make_reader

    data = bytearray(board_file.read_bytes())
    with board_file.open("rb") as fh:
        summary = make_reader(fh).get_summary()
    assert summary is not None
    chunk = summary.chunk_indexes[len(summary.chunk_indexes) // 2]
    # inside a chunk of the second half (the bytes around the middle of the file may be a
    # message index, which a reader need not read)
    start = chunk.chunk_start_offset + chunk.chunk_length // 2
    for i in range(start, start + 64):
        data[i] ^= 0x5A
    bad = tmp_path / "corrupt.mcap"
    bad.write_bytes(bytes(data))
    assert cli_main(["replay", str(bad), "--json"]) == 0
    captured = capsys.readouterr()
    summary = json.loads(captured.out)["summary"]
    assert "is damaged" in captured.err and "recovered" in captured.err
    assert summary["recovered_messages"] > 0
    assert summary["cycles"] < len(raw_messages(board_file)["/controller"])
    assert summary["arrivals"][0]["t_s"] is not None  # the first motion lies before the damage


def test_spawn_without_a_display_is_one_clear_error(
    sim_file: tuple[Path, Any], monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture
) -> None:
    monkeypatch.delenv("DISPLAY", raising=False)
    monkeypatch.delenv("WAYLAND_DISPLAY", raising=False)
    monkeypatch.setattr("sys.platform", "linux")
    assert cli_main(["replay", str(sim_file[0]), "--spawn"]) == 2
    assert capsys.readouterr().err.startswith("amr-hil replay: error: --spawn: no display")


def _log_with(file: Path, records: list[tuple[str, int, dict[str, Any]]]) -> Path:
    with RunLogWriter(
        file, config=Config(), path=load_path(PATH_3_2), versions={}, threaded=False
    ) as log:
        for topic, t_ns, message in records:
            log.write(topic, t_ns, message)
    return file


def _v1_log_with(file: Path, topic: str, message: dict[str, Any]) -> Path:
    """A version-1 log (every topic JSON, as amr-hil wrote them before protobuf poses) with one
    record, by mcap's own writer."""
    with file.open("wb") as fh:
        writer = Writer(fh)
        writer.start()
        writer.add_metadata("versions", {"amr_hil_schema_version": "1"})
        schema = writer.register_schema(topics.POSE_IN_FRAME, "jsonschema",
                                        json.dumps(topics.SCHEMAS[topic]).encode())  # fmt: skip
        channel = writer.register_channel(topic, "json", schema, {"amr_hil_schema_version": "1"})
        writer.add_message(channel, 0, json.dumps(message).encode(), 0)
        writer.finish()
    return file


@pytest.mark.parametrize(
    ("topic", "message"),
    [
        (topics.TRUTH, {"timestamp": {"sec": 0, "nsec": 0}, "frame_id": "world"}),
        (topics.ODOM, {"pose": {"position": {"x": 0.0}}}),
    ],
)
def test_malformed_version_1_pose_is_one_line(
    tmp_path: Path, capsys: pytest.CaptureFixture, topic: str, message: dict
) -> None:
    """A JSON pose of an old (version 1) log that breaks its schema: no traceback."""
    file = _v1_log_with(tmp_path / "bad.mcap", topic, message)
    assert cli_main(["replay", str(file), "--no-progress"]) == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith(f"amr-hil replay: error: log {file}: malformed {topic} record at t = 0")
    assert "\n" not in err


@pytest.mark.parametrize(
    ("topic", "message", "what"),
    [
        (topics.CONTROLLER, {"t": 0.0, "a": 1.0}, "/controller"),
        (topics.CONTROLLER, {"t": 0.0, "target": "one"}, "/controller"),
        (topics.BOARD_STATUS, {"t": 0.0, "flags": 3}, "/board/status"),
    ],
)
def test_malformed_record_is_one_line(
    tmp_path: Path, capsys: pytest.CaptureFixture, topic: str, message: dict, what: str
) -> None:
    """Valid JSON that breaks its schema (another writer, a hand-edited log): no traceback."""
    file = _log_with(tmp_path / "bad.mcap", [(topic, 0, message)])
    assert cli_main(["replay", str(file), "--no-progress"]) == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith(f"amr-hil replay: error: log {file}: malformed {what} record at t = 0")
    assert "\n" not in err


def test_malformed_log_stats_is_ignored(tmp_path: Path, capsys: pytest.CaptureFixture) -> None:
    file = _log_with(tmp_path / "a.mcap", [(topics.CONTROLLER, 0, _controller_message())])
    data = file.read_bytes()
    start = data.index(b"log_stats")
    at = data.index(b"dropped\x01\x00\x00\x000", start) + len(b"dropped\x01\x00\x00\x00")
    file.write_bytes(data[:at] + b"x" + data[at + 1 :])  # "dropped": "x"
    assert cli_main(["replay", str(file), "--no-progress", "--json"]) == 0
    assert json.loads(capsys.readouterr().out)["summary"]["dropped"] == 0  # from /events


def _controller_message() -> dict[str, Any]:
    return {"t": 0.0, "xe": 0.0, "ye": 0.0, "theta_e": 0.0, "a": 1.0, "alpha": 0.0, "b1": 1.0,
            "b2": 0.0, "v": 0.0, "omega": 0.0, "target": 1}  # fmt: skip


@pytest.mark.slow
def test_plot_that_cannot_be_written_is_one_line(
    board_file: Path, tmp_path: Path, capsys: pytest.CaptureFixture
) -> None:
    out = tmp_path / "figs"
    (out / "trajectory.png").mkdir(parents=True)  # the figure's name is taken by a folder
    assert cli_main(["replay", str(board_file), "--plot", str(out), "--no-progress"]) == 2
    err = capsys.readouterr().err.strip()
    figure = out / "trajectory.png"
    assert err == f"amr-hil replay: error: --plot {figure}: cannot be written (Is a directory)"


def test_rerun_output_that_cannot_be_written_is_one_line(
    sim_file: tuple[Path, Any], tmp_path: Path, capfd: pytest.CaptureFixture
) -> None:
    target = tmp_path / "taken.rrd"
    target.mkdir()
    assert cli_main(["replay", str(sim_file[0]), "--rerun", str(target), "--no-progress"]) == 2
    err = capfd.readouterr().err.strip()  # fd 2: rerun's own logger writes there too
    assert err == f"amr-hil replay: error: --rerun {target}: cannot be written (Is a directory)"


def _straight_log(
    file: Path, *, sample_late_s: list[float], tick_jitter_s: list[float], truth_until: int
) -> None:
    """Straight ahead at 0.5 m/s, ideal odometry, logged as the loop does: cycle k at run time
    t_k = 10 ms k (+ the wake-up jitter), its reading's sample ``sample_late_s[k]`` after the
    tick on the board's clock (retries), /truth sampled 0.5 ms after the reading and stamped at
    t_k plus that board time; ground truth only for the first ``truth_until`` cycles."""
    v, records = 0.5, []
    for k, late in enumerate(sample_late_s):
        t = 0.01 * k + tick_jitter_s[k]
        b = 0.01 * k + late  # the board's clock [s]
        tn = round(t * 1e9)
        records.append((topics.WHEELS_COMMAND, tn, {"t": t, "v_left_mps": 0.02 * k,
                        "v_right_mps": 0.02 * k, "axis0_velocity_word": 0,
                        "axis1_velocity_word": 0}))  # fmt: skip
        records.append((topics.WHEELS_ENCODER, tn, {"t": t, "left_counts": 0, "right_counts": 0,
                        "board_time_us": round(b * 1e6)}))  # fmt: skip
        records.append((topics.ODOM, tn, pose_in_frame(tn, v * b, 0.0, 0.0)))
        if k < truth_until:
            tt = round((t + 0.0005) * 1e9)
            records.append((topics.TRUTH, tt, pose_in_frame(tt, v * (b + 0.0005), 0.0, 0.0)))
    _log_with(file, records)


def test_odometry_drift_is_compared_on_the_board_clock_within_the_truth(tmp_path: Path) -> None:
    # Under retries the readings' samples come 0-8 ms after the loop's tick; compared at the
    # log's times, ideal odometry showed up to v x 8 ms = 4 mm of "drift", and the truth held
    # past its end made the final drift 0.5 m here.
    rng = np.random.default_rng(3)
    late = list(rng.uniform(0.0, 0.008, 200))
    file = tmp_path / "retries.mcap"
    _straight_log(file, sample_late_s=late, tick_jitter_s=[0.0] * 200, truth_until=100)
    s = summarize(load_run(file))
    assert s.odom_drift_max_m is not None and s.odom_drift_max_m < 1e-6  # us rounding
    assert s.odom_drift_final_m is not None and s.odom_drift_final_m < 1e-6


def test_peak_wheel_accel_divides_by_the_board_clock_not_the_log_time(tmp_path: Path) -> None:
    # 0.02 m/s per 10 ms cycle (2 m/s^2) with the loop waking up to 2 ms late or early: by the
    # log's times that read as up to 2.5 m/s^2; the board got the commands 10 ms apart.
    jit = [0.002 * math.sin(1.7 * k) for k in range(100)]
    file = tmp_path / "jitter.mcap"
    _straight_log(file, sample_late_s=[0.0] * 100, tick_jitter_s=jit, truth_until=100)
    s = summarize(load_run(file))
    assert s.peak_wheel_accel_mps2 == pytest.approx(2.0, rel=1e-9)


def _listeners(port: int) -> set[str]:
    """Local addresses (hex, as /proc/net/tcp* has them) in LISTEN state on ``port``."""
    found = set()
    for table in ("/proc/net/tcp", "/proc/net/tcp6"):
        with open(table) as fh:
            for line in fh.readlines()[1:]:
                local, state = line.split()[1], line.split()[3]
                address, _, port_hex = local.rpartition(":")
                if state == "0A" and int(port_hex, 16) == port:
                    found.add(address)
    return found


@pytest.mark.skipif(not Path("/proc/net/tcp").exists(), reason="reads /proc/net/tcp (Linux)")
def test_the_viewer_spawn_starts_listens_on_loopback_only() -> None:
    # rerun's own default is --bind 0.0.0.0: every interface, the recording open to the network.
    import os
    import signal
    import socket

    from amr_hil.replay.rerun_export import start_viewer

    with socket.socket() as probe:  # a free port, so a running viewer is not reused
        probe.bind(("127.0.0.1", 0))
        port = probe.getsockname()[1]
    # The same command line as --spawn; --serve-grpc: the viewer's server without a window.
    pid = start_viewer(port, extra_args=("--serve-grpc",))
    assert pid is not None
    try:
        assert _listeners(port) == {"0100007F"}  # 127.0.0.1 only: not 0.0.0.0, not ::
    finally:
        os.killpg(pid, signal.SIGTERM)  # the viewer's own session (it is started detached)
