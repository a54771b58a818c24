"""Fault tests in real time, with processes: `amr-hil emulate --pty` and `amr-hil run --port`.

The host is killed (SIGKILL), interrupted (SIGINT), or loses its emulator mid-run; the log and the
emulated wheels are then checked from outside. Path: 3 m straight ahead, so the wheels run at
the speed limit for seconds.
"""

from __future__ import annotations

import itertools
import math
import os
import signal
import subprocess
import sys
import time
from collections.abc import Iterator
from pathlib import Path

import pytest
from helpers import problems
from helpers.paths import AMR_HIL, ROOT
from helpers.processes import tagged_emulators

from amr_hil.config import load_config, watchdog_stop_bound
from amr_hil.log import RunLog
from amr_hil.log import topics as T
from amr_hil.settings import board_settings, wheel_units
from amr_hil_drivers.board import Board, EncoderReading
from amr_hil_drivers.lm629 import Status

ENV = dict(os.environ, PYTHONPATH=str(ROOT))
# A loaded CI box can stall the real-time emulator for a while: a more patient watchdog and
# reply timeout than the defaults keep these tests about the fault they inject.
TOLERANT = ("board.watchdog_s=0.5", "board.reply_timeout_s=0.1", "board.link_loss_s=0.4")
CONFIG = load_config(None, TOLERANT)
STRAIGHT = """
[[motion]]
x = 0.0
y = 0.0
theta = 0.0
v = 0.0

[[motion]]
x = 3.0
y = 0.0
theta = 0.0
v = 0.0
eps = 0.01
"""

pytestmark = [
    pytest.mark.realtime,
    pytest.mark.skipif(sys.platform != "linux", reason="ptys and signals (Linux)"),
]


@pytest.fixture
def path_file(tmp_path: Path) -> Path:
    file = tmp_path / "straight.toml"
    file.write_text(STRAIGHT)
    return file


@pytest.fixture
def emulator() -> Iterator[tuple[subprocess.Popen[bytes], str]]:
    process = subprocess.Popen(
        [*AMR_HIL, "emulate", "--pty"],
        stdout=subprocess.PIPE,
        stderr=subprocess.DEVNULL,
        env=ENV,
        start_new_session=True,
    )
    assert process.stdout is not None
    port = process.stdout.readline().decode().strip()
    assert port.startswith("/dev/"), port
    yield process, port
    if process.poll() is None:
        process.send_signal(signal.SIGTERM)
        try:
            process.wait(5)
        except subprocess.TimeoutExpired:
            process.kill()
            process.wait()


def _start_host(*args: str) -> subprocess.Popen[str]:
    tolerant = [part for text in TOLERANT for part in ("--set", text)]
    return subprocess.Popen(
        [*AMR_HIL, "run", *tolerant, *args],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        env=ENV,
    )


def _wait_for_motion(log_file: Path, host: subprocess.Popen[str], seconds: float) -> None:
    """Wait until the host has run ``seconds`` past opening its log (the loop starts then)."""
    deadline = time.monotonic() + 20.0
    while not log_file.exists():
        assert host.poll() is None, host.communicate()
        assert time.monotonic() < deadline, "the host never opened its log"
        time.sleep(0.02)
    time.sleep(seconds)
    assert host.poll() is None, host.communicate()


def _signal_host(
    host: subprocess.Popen[str], log_file: Path, after_s: float, signum: int
) -> tuple[str, str]:
    """Send ``signum`` ``after_s`` past the log's opening, wait for the host's exit; its
    (stdout, stderr). A host still running after 15 s is killed."""
    try:
        _wait_for_motion(log_file, host, after_s)
        host.send_signal(signum)
        return host.communicate(timeout=15)
    finally:
        if host.poll() is None:
            host.kill()


def _read_twice(port: str, gap_s: float) -> tuple[EncoderReading, EncoderReading]:
    """Two encoder readings ``gap_s`` apart over our own connection to the emulator."""
    board = Board.open_serial(port, board_settings(CONFIG))
    try:
        first = board.read_encoders()
        time.sleep(gap_s)
        second = board.read_encoders()
    finally:
        board.close()
    return first, second


def test_sigkill_of_the_host_leaves_a_readable_log_up_to_the_last_second(
    tmp_path: Path, path_file: Path
) -> None:
    log_file = tmp_path / "killed.mcap"
    tag = f"emulator.seed={os.getpid() % 100_000 * 10 + 7}"  # marks the embedded emulator
    host = _start_host("--path", str(path_file), "--log", str(log_file), "--set", tag)
    _signal_host(host, log_file, 3.0, signal.SIGKILL)
    # The embedded emulator goes with its host (parent-death signal), even after a SIGKILL.
    deadline = time.monotonic() + 5.0
    while tagged_emulators(tag) and time.monotonic() < deadline:
        time.sleep(0.05)
    assert tagged_emulators(tag) == []
    # The log was never finished: the streaming reader recovers every complete chunk.
    log = RunLog(log_file, progress=False)
    messages = log.read_all()
    assert log.report is not None and not log.report.complete
    timing = [m for m in messages if m.topic == T.LOOP_TIMING]
    # Killed about 3 s after the log opened; chunks are flushed every log.flush_period_s = 1 s.
    last_s = timing[-1].run_time_ns * 1e-9
    assert last_s >= 3.0 - CONFIG.log.flush_period_s - 0.6, last_s
    # Every recovered message decodes and fits its schema; the cycles are contiguous.
    for m in messages:
        assert not problems(m.topic, m.data), (m.topic, m.data)
    cycles = [m.data["cycle"] for m in timing]
    assert cycles == list(range(len(cycles)))
    assert any(m.data["v_left_mps"] > 0.3 for m in messages if m.topic == T.WHEELS_COMMAND)


def test_killing_the_emulator_stops_the_host_with_a_clear_message_and_a_closed_log(
    tmp_path: Path, path_file: Path, emulator: tuple[subprocess.Popen[bytes], str]
) -> None:
    process, port = emulator
    log_file = tmp_path / "lost.mcap"
    host = _start_host("--port", port, "--path", str(path_file), "--log", str(log_file))
    try:
        _wait_for_motion(log_file, host, 1.5)
        process.send_signal(signal.SIGKILL)
        killed = time.monotonic()
        out, err = host.communicate(timeout=15)
        stopped_after = time.monotonic() - killed
    finally:
        if host.poll() is None:
            host.kill()
    assert host.returncode == 3, (out, err)
    message = err.strip().splitlines()
    assert len(message) == 1, err
    assert "link to the board lost" in message[0] and "watchdog" in message[0]
    assert "Traceback" not in err
    assert "link_fault" in out  # the summary still printed
    assert stopped_after < 3.0
    log = RunLog(log_file, progress=False)
    events = log.read_all([T.EVENTS])
    assert log.report is not None and log.report.complete  # finished, with its summary
    assert [m.data["event"] for m in events][-3:] == ["fault", "end", "log_closed"]
    assert events[-2].data["reason"] == "link_fault"


def test_sigkill_of_the_host_lets_the_board_watchdog_stop_the_wheels(
    tmp_path: Path, path_file: Path, emulator: tuple[subprocess.Popen[bytes], str]
) -> None:
    _, port = emulator
    log_file = tmp_path / "orphaned.mcap"
    host = _start_host(
        "--port", port, "--path", str(path_file), "--log", str(log_file),
        "--set", "log.flush_period_s=0.1",
    )  # fmt: skip
    _signal_host(host, log_file, 2.0, signal.SIGKILL)
    # Send nothing before the watchdog could have fired (our own frames would feed it):
    # watchdog period, then the chips' smooth stop from at most wheel_speed_max.
    limits = CONFIG.limits
    stop_s = CONFIG.board.watchdog_s + limits.wheel_speed_max / limits.wheel_accel_max
    time.sleep(stop_s + 0.2)
    first, second = _read_twice(port, 0.2)
    assert first.board_flags & 0x01, "the board's watchdog flag is not set"
    assert first.left_counts == second.left_counts
    assert first.right_counts == second.right_counts
    # The wheels were running at the kill, and stopped within the watchdog period plus the
    # ramp: from the last logged reading (<= 0.1 s + one cycle before the kill) they moved at
    # most v (0.1 s + watchdog + 0.1 s slack) + v^2 / (2 a).
    log = RunLog(log_file, progress=False)
    encoder = log.read_all([T.WHEELS_ENCODER])[-1].data
    command = log.read_all([T.WHEELS_COMMAND])[-1].data
    v = max(abs(command["v_left_mps"]), abs(command["v_right_mps"]))
    assert v > 0.3
    units = wheel_units(CONFIG)
    moved_m = units.metres(
        abs(CONFIG.wheels.left_sign * second.left_counts - encoder["left_counts"])
    )
    bound_m = v * (0.1 + CONFIG.board.watchdog_s + 0.1) + v * v / (2 * limits.wheel_accel_max)
    print(f"moved after the last logged reading {moved_m:.3f} m, bound {bound_m:.3f} m")
    assert moved_m <= bound_m, (moved_m, bound_m)


def test_sigint_of_the_host_ramps_the_wheels_down_and_closes_the_log(
    tmp_path: Path, path_file: Path, emulator: tuple[subprocess.Popen[bytes], str]
) -> None:
    _, port = emulator
    log_file = tmp_path / "interrupted.mcap"
    host = _start_host("--port", port, "--path", str(path_file), "--log", str(log_file))
    out, err = _signal_host(host, log_file, 2.0, signal.SIGINT)
    assert host.returncode == 130, (out, err)
    assert err.strip().splitlines() == ["amr-hil run: interrupted (Ctrl-C)"]
    assert "interrupted" in out
    log = RunLog(log_file, progress=False)
    messages = log.read_all()
    assert log.report is not None and log.report.complete
    events = [m.data for m in messages if m.topic == T.EVENTS]
    assert [e["event"] for e in events][-3:] == ["stopping", "end", "log_closed"]
    assert events[-2]["reason"] == "interrupted"
    # The ramp: commands fall to zero by at most wheel_accel_max per second.
    commands = [m.data["v_left_mps"] for m in messages if m.topic == T.WHEELS_COMMAND]
    step_max = CONFIG.limits.wheel_accel_max / CONFIG.loop.rate_hz + 1e-9
    assert max(commands) > 0.3 and commands[-1] == 0.0
    assert all(abs(b - a) <= step_max for a, b in itertools.pairwise(commands))
    # The emulated wheels stand still where the log left them (motor off, no watchdog needed).
    last = [m.data for m in messages if m.topic == T.WHEELS_ENCODER][-1]
    first, second = _read_twice(port, 0.2)
    assert first.left_counts == second.left_counts
    assert abs(CONFIG.wheels.left_sign * second.left_counts - last["left_counts"]) <= 20


def test_a_stalled_wheel_stops_the_run_as_a_board_fault(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    # Lockstep: a load torque the motor cannot hold trips the LM629's position-error limit.
    from amr_hil.cli import main

    log_file = tmp_path / "stalled.mcap"
    status = main(["run", "--lockstep", "--log", str(log_file), "--set", "emulator.wheel_load=0.5"])
    err = capsys.readouterr().err.strip().splitlines()
    assert status == 4
    assert len(err) == 1 and "position-error limit" in err[0] and "motor off" in err[0]
    log = RunLog(log_file, progress=False)
    messages = log.read_all()
    assert log.report is not None and log.report.complete
    events = [m.data for m in messages if m.topic == T.EVENTS]
    assert [e["event"] for e in events][-3:] == ["fault", "end", "log_closed"]
    assert events[-2]["reason"] == "board_error"
    # The chips' smooth stop was followed to standstill, and odometry followed it.
    encoders = [m.data for m in messages if m.topic == T.WHEELS_ENCODER][-3:]
    for side in ("left_counts", "right_counts"):
        assert max(e[side] for e in encoders) - min(e[side] for e in encoders) <= 2
    odom = [m.data for m in messages if m.topic == T.ODOM][-1]
    truth = [m.data for m in messages if m.topic == T.TRUTH][-1]
    gap = math.dist(
        (odom["pose"]["position"]["x"], odom["pose"]["position"]["y"]),
        (truth["pose"]["position"]["x"], truth["pose"]["position"]["y"]),
    )
    assert gap < 0.01


@pytest.mark.parametrize(
    ("signum", "status", "said"),
    [(signal.SIGINT, 130, "interrupted (Ctrl-C)"), (signal.SIGTERM, 143, "terminated (SIGTERM)")],
)
def test_repeated_signals_still_stop_the_wheels_and_turn_the_motors_off(
    tmp_path: Path,
    path_file: Path,
    emulator: tuple[subprocess.Popen[bytes], str],
    signum: int,
    status: int,
    said: str,
) -> None:
    # The second Ctrl-C aborts the ramp; the ones after it must not abort the exit's own stop.
    _, port = emulator
    log_file = tmp_path / "mashed.mcap"
    host = _start_host("--port", port, "--path", str(path_file), "--log", str(log_file))
    try:
        _wait_for_motion(log_file, host, 2.0)
        host.send_signal(signum)
        time.sleep(0.05)
        deadline = time.monotonic() + 10.0
        while host.poll() is None and time.monotonic() < deadline:  # a burst until it exits
            host.send_signal(signum)
            time.sleep(0.01)
        out, err = host.communicate(timeout=15)
    finally:
        if host.poll() is None:
            host.kill()
    # Read at once: the board watchdog (0.5 s) has not fired, so the host turned the motors off.
    first, _ = _read_twice(port, 0.0)
    assert first.left_status & Status.MOTOR_OFF and first.right_status & Status.MOTOR_OFF
    assert not first.board_flags & 0x01, "the watchdog, not the host, stopped the motors"
    time.sleep(0.5)
    a, b = _read_twice(port, 0.2)
    assert abs(a.left_counts - b.left_counts) <= 2 and abs(a.right_counts - b.right_counts) <= 2
    assert host.returncode == status, (out, err)
    lines = err.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith(f"amr-hil run: {said}; a second signal"), err


def test_a_hang_up_ramps_the_wheels_down_like_ctrl_c(
    tmp_path: Path, path_file: Path, emulator: tuple[subprocess.Popen[bytes], str]
) -> None:
    # SIGHUP (the SSH session dropped) would otherwise end the host with the wheels turning.
    _, port = emulator
    log_file = tmp_path / "hangup.mcap"
    host = _start_host("--port", port, "--path", str(path_file), "--log", str(log_file))
    out, err = _signal_host(host, log_file, 2.0, signal.SIGHUP)
    first, second = _read_twice(port, 0.2)  # at once: before the 0.5 s board watchdog
    assert first.left_status & Status.MOTOR_OFF and first.right_status & Status.MOTOR_OFF
    assert abs(first.left_counts - second.left_counts) <= 2  # standing: settled to a count
    assert abs(first.right_counts - second.right_counts) <= 2
    assert host.returncode == 129, (out, err)
    assert err.strip().splitlines() == ["amr-hil run: hung up (SIGHUP: terminal closed)"], err
    events = RunLog(log_file, progress=False).read_all([T.EVENTS])
    assert [m.data["event"] for m in events][-3:] == ["stopping", "end", "log_closed"]
    assert events[-2].data["reason"] == "hangup"


def test_a_reader_polling_the_board_does_not_keep_a_dead_hosts_command_alive(
    tmp_path: Path, path_file: Path, emulator: tuple[subprocess.Popen[bytes], str]
) -> None:
    # Issue 12: a monitor polling SIM_TRUTH every 100 ms fed the watchdog, and a killed host's
    # last command drove the robot 1.45 m in 2.9 s. Only motion commands feed it now, so the
    # wheels stop within the stated time and distance (watchdog_stop_bound, printed by run and
    # in docs/bringup.md) of the host's last command, a fortiori of its death.
    _, port = emulator
    log_file = tmp_path / "killed.mcap"
    host = _start_host("--port", port, "--path", str(path_file), "--log", str(log_file))
    _signal_host(host, log_file, 2.0, signal.SIGKILL)  # at full speed on the 3 m straight
    killed = time.monotonic()
    samples = []  # (host time since the kill, board time, truth x, board flags)
    monitor = Board.open_serial(port, board_settings(CONFIG), exclusive=False)
    try:
        while time.monotonic() - killed < 2.5:
            pose, reading = monitor.truth(), monitor.read_encoders()
            assert pose is not None
            samples.append(
                (time.monotonic() - killed, reading.board_time_us * 1e-6, pose.x_m,
                 reading.board_flags)
            )  # fmt: skip
            time.sleep(0.05)  # polls: reads and SIM_TRUTH only, as a monitor does
    finally:
        monitor.close()
    bound_s, bound_m = watchdog_stop_bound(CONFIG)
    first, final = samples[0], samples[-1]
    speed = (samples[2][2] - first[2]) / (samples[2][1] - first[1])
    assert speed > 0.3, "the wheels were not moving when the host died"
    moving = [s for a, s in itertools.pairwise(samples) if abs(s[2] - a[2]) > 1e-4]
    stopped_s = (moving[-1][1] if moving else first[1]) - first[1]
    moved_m = final[2] - first[2]
    print(f"after the kill: moving at {speed:.2f} m/s, stood still {stopped_s:.3f} s (board) "
          f"and {moved_m:.3f} m later; stated {bound_s:.2f} s and {bound_m:.2f} m")  # fmt: skip
    assert final[3] & 0x01, "the board's watchdog did not expire: the polls kept it fed"
    assert stopped_s <= bound_s and moved_m <= bound_m
    assert all(abs(b[2] - a[2]) <= 1e-4 for a, b in itertools.pairwise(samples[-10:]))
