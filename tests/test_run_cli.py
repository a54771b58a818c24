"""`amr-hil run` end to end on the real emulator: lockstep over serial and CAN, determinism, the
embedded pty emulator, arguments and errors."""

from __future__ import annotations

import contextlib
import io
import itertools
import math
import os
import re
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

import pytest
from helpers import problems
from helpers.paths import AMR_HIL, PATH_3_2, ROOT, SHORT_PATH
from helpers.processes import tagged_emulators

from amr_hil.cli import main
from amr_hil.log import LogMessage as RunLogMessage
from amr_hil.log import RunLog, pose_from_message
from amr_hil.log import topics as T
from amr_hil.path import load_path

pytestmark = pytest.mark.realtime




def _host(
    *args: str, cwd: Path | None = None, timeout: float = 60.0
) -> subprocess.CompletedProcess:
    env = dict(os.environ, PYTHONPATH=str(ROOT))
    return subprocess.run(
        [*AMR_HIL, "run", *args],
        capture_output=True,
        text=True,
        cwd=cwd or ROOT,
        env=env,
        timeout=timeout,
    )


def _last_pose(log: RunLog, topic: str) -> tuple[float, float, float]:
    messages = log.read_all([topic])
    assert messages, f"no {topic} messages"
    return pose_from_message(messages[-1].data)


def _check_3_2_run(log_file: Path) -> None:
    log = RunLog(log_file, progress=False)
    last = load_path(PATH_3_2).motions[-1]
    x, y, theta = _last_pose(log, T.TRUTH)
    assert math.hypot(x - last.x_m, y - last.y_m) < 0.02
    assert abs(math.remainder(theta - last.theta_rad, 2 * math.pi)) < 0.05
    # Odometry vs ground truth within 1 % of the distance travelled (by truth).
    truth = [pose_from_message(m.data) for m in log.read_all([T.TRUTH])]
    travelled = sum(math.hypot(b[0] - a[0], b[1] - a[1]) for a, b in itertools.pairwise(truth))
    assert travelled > 6.0
    ox, oy, _ = _last_pose(log, T.ODOM)
    assert math.hypot(ox - x, oy - y) < 0.01 * travelled
    events = log.read_all([T.EVENTS])
    assert [m.data["event"] for m in events][-2:] == ["end", "log_closed"]
    assert events[-2].data["reason"] == "path_complete"
    reached = [m.data["target"] for m in events if m.data["event"] == "motion_reached"]
    assert reached == [1, 2, 3, 4, 5, 6]
    assert log.report is not None and log.report.complete


@pytest.fixture(scope="module")
def serial_run(tmp_path_factory: pytest.TempPathFactory) -> tuple[int, str, Path]:
    """One lockstep run of the 3.2 path over amrsim:// (shared: it takes a few seconds)."""
    log_file = tmp_path_factory.mktemp("serial") / "serial.mcap"
    out = io.StringIO()
    with contextlib.redirect_stdout(out):
        status = main(["run", "--lockstep", "--log", str(log_file)])
    return status, out.getvalue(), log_file


def test_lockstep_serial_drives_the_3_2_path(serial_run: tuple[int, str, Path]) -> None:
    status, out, log_file = serial_run
    assert status == 0
    assert "path complete" in out and "6 of 6 motions reached" in out
    _check_3_2_run(log_file)


def test_lockstep_can_drives_the_3_2_path(tmp_path: Path, capsys: pytest.CaptureFixture) -> None:
    log_file = tmp_path / "can.mcap"
    assert main(["run", "--lockstep", "--can", "amrsim", "--log", str(log_file)]) == 0
    assert "over CAN" in capsys.readouterr().out
    _check_3_2_run(log_file)


def on_run_clock(m: RunLogMessage) -> tuple[str, int, dict[str, Any]]:
    """A record on the run clock: two runs differ only by their wall-clock start, and a
    Foxglove stamp is the record's log time, so it goes too (checked to be that)."""
    data = {k: v for k, v in m.data.items() if k != "timestamp"}
    if "timestamp" in m.data:
        stamp = m.data["timestamp"]
        assert stamp["sec"] * 10**9 + stamp["nsec"] == m.log_time_ns
    return m.topic, m.run_time_ns, data


def test_the_c_firmware_drives_the_3_2_path_exactly_as_the_python_one(
    tmp_path: Path, serial_run: tuple[int, str, Path]
) -> None:
    """`amr-hil run --lockstep --set emulator.firmware=c`: the C board firmware (firmware/) gives
    the same run, message for message, as the Python firmware: same replies, same chips."""
    log_file = tmp_path / "c.mcap"
    out = io.StringIO()
    with contextlib.redirect_stdout(out):
        status = main(["run", "--lockstep", "--set", "emulator.firmware=c", "--log", str(log_file)])
    assert status == 0 and "c firmware" in out.getvalue()
    _check_3_2_run(log_file)
    topics = [T.TRUTH, T.ODOM, T.CONTROLLER, T.WHEELS_COMMAND, T.WHEELS_ENCODER, T.BOARD_STATUS]
    python, c = (RunLog(f, progress=False).read_all(topics) for f in (serial_run[2], log_file))
    assert len(python) > 10_000
    assert [on_run_clock(m) for m in c] == [on_run_clock(m) for m in python]


def test_same_path_and_config_give_identical_logs(
    tmp_path: Path, serial_run: tuple[int, str, Path]
) -> None:
    files = [serial_run[2], tmp_path / "b.mcap"]
    assert main(["run", "--lockstep", "--path", str(PATH_3_2), "--log", str(files[1])]) == 0
    logs = [RunLog(f, progress=False) for f in files]
    a, b = (log.read_all() for log in logs)
    assert len(a) > 10_000

    # Two lockstep runs differ only by their wall-clock start: log time = start + run clock.
    assert [on_run_clock(m) for m in a] == [on_run_clock(m) for m in b]
    for log, messages in zip(logs, (a, b), strict=True):
        assert {m.log_time_ns - m.run_time_ns for m in messages} == {log.time_origin_ns}
    assert logs[0].time_origin_ns != logs[1].time_origin_ns
    assert abs(logs[1].time_origin_ns - time.time_ns()) < 600 * 10**9  # the run's real date
    # Every topic of the run is there.
    assert {m.topic for m in a} >= {
        T.ODOM, T.TRUTH, T.CONTROLLER, T.WHEELS_COMMAND, T.WHEELS_ENCODER,
        T.BOARD_STATUS, T.LOOP_TIMING, T.LINK, T.EVENTS,
    }  # fmt: skip
    for m in a[:2000]:
        assert not problems(m.topic, m.data), (m.topic, problems(m.topic, m.data))


def test_duration_bounds_a_run_and_exits_non_zero(
    tmp_path: Path, capsys: pytest.CaptureFixture
) -> None:
    log_file = tmp_path / "short.mcap"
    assert main(["run", "--lockstep", "--duration", "3", "--log", str(log_file)]) == 1
    captured = capsys.readouterr()
    assert "path not completed within --duration 3 s" in captured.err
    assert len(captured.err.strip().splitlines()) == 1
    events = RunLog(log_file, progress=False).read_all([T.EVENTS])
    end = events[-2].data
    assert (end["event"], end["reason"]) == ("end", "duration")
    assert re.fullmatch(r"path not completed within --duration 3 s \(at motion [1-5] of 6\)",
                        end["detail"]), end["detail"]  # fmt: skip
    # The ramp: stopped within v / a (0.3 s at most from 0.6 m/s) plus a few settling cycles.
    assert 3.0 <= events[-2].data["t"] < 3.6


def test_default_path_and_log_folder_from_any_cwd(tmp_path: Path) -> None:
    result = _host("--lockstep", "--duration", "0.5", cwd=tmp_path)
    assert result.returncode == 1, result.stderr
    logs = list((tmp_path / "logs").glob("*.mcap"))
    assert len(logs) == 1
    assert logs[0].name.endswith("Z.mcap")
    log = RunLog(logs[0], progress=False)
    assert log.metadata_json(T.META_PATH)["source"].endswith("paper_3_2.toml")
    assert result.stdout.strip(), "a summary is printed even when stdout is not a tty"
    assert "\r" not in result.stdout  # no progress line when not on a terminal


@pytest.mark.parametrize(
    ("args", "message"),
    [
        (["--lockstep", "--port", "/dev/ttyUSB0"], "amrsim://"),
        (["--lockstep", "--can", "socketcan:can0"], "amrsim"),
        (["--can", "nocolon:"], "INTERFACE:CHANNEL"),
        (["--port", "/dev/amr-hil-no-such-port"], "/dev/amr-hil-no-such-port"),
        (["--path", "/nonexistent/path.toml"], "/nonexistent/path.toml"),
    ],
)
def test_user_errors_are_one_line_and_exit_2(args: list[str], message: str) -> None:
    result = _host(*args)
    assert result.returncode == 2, result.stderr
    lines = result.stderr.strip().splitlines()
    assert len(lines) == 1 and message in lines[0], result.stderr
    assert "Traceback" not in result.stderr


@pytest.mark.skipif(not Path("/proc").is_dir(), reason="needs /proc")
def test_embedded_default_drives_a_short_path_over_the_pty_emulator(tmp_path: Path) -> None:
    # A unique --set value tags the embedded emulator's command line so we can look for it.
    tag = f"emulator.seed={os.getpid() * 1000 + int(time.time()) % 1000}"
    path_file = tmp_path / "short.toml"
    path_file.write_text(SHORT_PATH)
    log_file = tmp_path / "rt.mcap"
    # A patient watchdog: a loaded box can stall the real-time emulator past the default 0.2 s.
    result = _host(
        "--path", str(path_file), "--log", str(log_file), "--set", tag,
        "--set", "board.watchdog_s=0.5", "--set", "board.reply_timeout_s=0.1",
        "--set", "board.link_loss_s=0.4",
    )  # fmt: skip
    assert result.returncode == 0, (result.stdout, result.stderr)
    assert "emulated board on /dev/pts/" in result.stdout
    assert "path complete" in result.stdout and "period jitter" in result.stdout
    log = RunLog(log_file, progress=False)
    x, y, _ = _last_pose(log, T.TRUTH)
    assert math.hypot(x - 0.3, y) < 0.02
    timing = [m.data for m in log.read_all([T.LOOP_TIMING])]
    assert len(timing) > 100
    periods = sorted(m["period_s"] for m in timing)
    assert periods[len(periods) // 2] == pytest.approx(0.01, abs=0.001)
    assert log.metadata[T.META_VERSIONS]["board_simulator"] == "True"
    assert tagged_emulators(tag) == []  # the embedded emulator was stopped


def test_default_log_names_are_utc_start_times_and_never_overwrite(tmp_path: Path) -> None:
    from datetime import UTC, datetime

    from amr_hil.commands.run import default_log_file, resolve_path_file
    from amr_hil.config import load_config

    config = load_config(None, [f"log.dir={str(tmp_path)!r}".replace("'", '"')])
    started = datetime(2026, 1, 2, 3, 4, 5, tzinfo=UTC)
    first = default_log_file(config, started)
    assert first == tmp_path / "2026-01-02T03-04-05Z.mcap"
    first.write_bytes(b"")
    assert default_log_file(config, started) == tmp_path / "2026-01-02T03-04-05Z-1.mcap"
    assert resolve_path_file(None) == PATH_3_2
    assert resolve_path_file(Path("x.toml")) == Path("x.toml")


def _limit_file_size() -> None:
    import resource
    import signal

    signal.signal(signal.SIGXFSZ, signal.SIG_IGN)  # writes past the limit fail with EFBIG
    resource.setrlimit(resource.RLIMIT_FSIZE, (300_000, resource.RLIM_INFINITY))


@pytest.mark.skipif(sys.platform != "linux", reason="RLIMIT_FSIZE / SIGXFSZ")
def test_a_log_that_fills_the_disk_mid_run_stops_the_run_with_one_line(tmp_path: Path) -> None:
    # The file size limit stands in for a full disk: the log's writes fail a few s into the run.
    env = dict(os.environ, PYTHONPATH=str(ROOT))
    result = subprocess.run(
        [*AMR_HIL, "run", "--lockstep", "--log", str(tmp_path / "f.mcap")],
        capture_output=True, text=True, cwd=ROOT, env=env, timeout=120,
        preexec_fn=_limit_file_size,
    )  # fmt: skip
    assert result.returncode == 1, result.stderr
    assert "Traceback" not in result.stderr
    lines = result.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("amr-hil run: the run log failed"), lines
    assert "f.mcap: cannot be written (File too large)" in lines[0]
    assert "exception" in result.stdout and "not finished" in result.stdout


def test_a_log_on_a_full_device_is_a_user_error(tmp_path: Path) -> None:
    if not Path("/dev/full").exists():
        pytest.skip("needs /dev/full")
    result = _host("--lockstep", "--log", "/dev/full")
    assert result.returncode == 2, result.stderr
    assert "Traceback" not in result.stderr
    lines = result.stderr.strip().splitlines()
    assert len(lines) == 1 and "/dev/full" in lines[0] and "No space left" in lines[0], lines


def test_limits_the_lm629_cannot_take_are_refused_before_the_board_moves() -> None:
    result = _host("--lockstep", "--set", "encoder.lines=1000000", "--set", "motor.gear_ratio=1000")
    assert result.returncode == 2 and "Traceback" not in result.stderr
    lines = result.stderr.strip().splitlines()
    assert len(lines) == 1 and "limits.wheel_speed_max = 0.8 m/s" in lines[0], lines
    assert "outside 1..0x3FFFFFFF" in lines[0]


def test_a_slow_log_to_open_does_not_trip_the_watchdog(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture
) -> None:
    """Slow storage: opening the log takes 1.5 s, longer than the board watchdog (1 s here, so
    a loaded machine's own stalls do not trip it). The watchdog is armed after the log is open,
    so the run goes on (here until --duration)."""
    import amr_hil.commands.run as run_command

    class SlowWriter(run_command.RunLogWriter):
        def __init__(self, *args: object, **kwargs: object) -> None:
            time.sleep(1.5)
            super().__init__(*args, **kwargs)  # type: ignore[arg-type]

    monkeypatch.setattr(run_command, "RunLogWriter", SlowWriter)
    status = main(["run", "--duration", "1", "--set", "board.watchdog_s=1.0",
                   "--log", str(tmp_path / "slow.mcap")])
    err = capsys.readouterr().err
    assert status == 1 and "watchdog" not in err, err
    assert "not completed within --duration 1 s" in err
