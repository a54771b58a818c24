"""`amr-hil check`: the bring-up verdicts, on hand-made runs and on miswired emulated robots."""

from __future__ import annotations

import contextlib
import itertools
import math
import signal
import subprocess
import time
from collections.abc import Callable, Iterator

import pytest
from helpers.paths import AMR_HIL, ROOT

from amr_hil.bringup import WheelRun, judge, truth_motion
from amr_hil.commands.check import drive_one_wheel
from amr_hil.config import Config, config_from_mapping
from amr_hil.kinematics import Pose2D
from amr_hil.safety import StopRequest
from amr_hil.settings import board_settings, emulator_settings
from amr_hil_drivers.board import Board
from amr_hil_drivers.clock import LockstepLinkClock
from amr_hil_drivers.units import Side
from amr_hil_firmware_sim.lockstep import LockstepBoard

pytestmark = pytest.mark.realtime

CR = Config().robot.half_track  # 0.22 m
_names = itertools.count()


def _config(**sections: dict[str, object]) -> Config:
    return config_from_mapping(sections)


def _run(side: Side, *, forward: float, turn: float) -> WheelRun:
    """A 0.1 m run of ``side`` whose encoders agree with the command."""
    return WheelRun(side, 0.1, 0.1, 0.0, forward, turn)


# Left wheel alone, 0.1 m forward: the robot pivots about the right wheel, so the centre runs
# 0.05 m and theta changes by -0.1 / (2 x 0.22) = -0.22727 rad (eq. 2, REP-103).
TURN = 0.1 / (2 * CR)


def test_a_run_that_matches_the_config_has_no_findings() -> None:
    assert judge(_run("left", forward=0.05, turn=-TURN), Config()) == ()
    assert judge(_run("right", forward=0.05, turn=+TURN), Config()) == ()
    assert judge(WheelRun("left", 0.1, 0.1, 0.0), Config()) == ()  # no truth: encoders only


def test_a_backwards_wheel_names_its_sign_key() -> None:
    # Left wheel backwards: centre -0.05 m, omega = (0 - (-v)) / 2Cr > 0.
    (finding,) = judge(_run("left", forward=-0.05, turn=+TURN), Config())
    assert "wheels.left_sign = -1" in finding and "backwards" in finding


def test_a_swapped_axis_names_the_axis_keys() -> None:
    # Commanding "left" moved the right wheel forward: centre +0.05 m, turn +TURN.
    (finding,) = judge(_run("left", forward=0.05, turn=+TURN), Config())
    assert "swap wheels.left_axis and wheels.right_axis" in finding


def test_wrong_scale_and_wrong_half_track_are_told_apart() -> None:
    (scale,) = judge(_run("left", forward=0.1, turn=-2 * TURN), Config())
    assert "encoder.lines, motor.gear_ratio and robot.wheel_radius" in scale
    # The rim ran 0.1 m but the robot turned as if Cr were 0.3 m.
    (track,) = judge(_run("left", forward=0.05, turn=-0.1 / 0.6), Config())
    assert "robot.half_track" in track and "0.3000 m" in track


def test_encoder_findings_need_no_truth() -> None:
    lagging, other_moved = WheelRun("right", 0.1, 0.05, 0.0), WheelRun("right", 0.1, 0.1, 0.02)
    assert "did not follow the trajectory" in judge(lagging, Config())[0]
    assert "left wheel's encoder ran +0.0200 m" in judge(other_moved, Config())[0]
    (still,) = judge(_run("left", forward=0.001, turn=0.0), Config())
    assert "hardly moved" in still


def test_truth_motion_is_the_arc_of_a_pivot_turn() -> None:
    # Pivot about a wheel Cr to the right of a centre at heading 0.3 rad, turning by -0.5 rad:
    # the centre runs Cr x 0.5 m on that circle.
    start = Pose2D(1.0, 2.0, 0.3)
    pivot = (start.x_m + CR * math.sin(0.3), start.y_m - CR * math.cos(0.3))
    end_theta = 0.3 - 0.5
    end = Pose2D(pivot[0] - CR * math.sin(end_theta), pivot[1] + CR * math.cos(end_theta),
                 end_theta)
    arc, turn = truth_motion(start, end)
    assert arc == pytest.approx(CR * 0.5, rel=1e-12) and turn == pytest.approx(-0.5)
    back, back_turn = truth_motion(end, start)
    assert back == pytest.approx(-CR * 0.5, rel=1e-12) and back_turn == pytest.approx(0.5)


OpenPair = Callable[[Config, Config], tuple[Board, LockstepBoard]]


@pytest.fixture
def lockstep_pair() -> Iterator[OpenPair]:
    """Opens a host Board (host config) on a lockstep board wired as the robot config says."""
    with contextlib.ExitStack() as stack:

        def open_pair(robot: Config, host: Config) -> tuple[Board, LockstepBoard]:
            name = f"check-{next(_names)}"
            lockstep = stack.enter_context(LockstepBoard(emulator_settings(robot)).register(name))
            clock = LockstepLinkClock(lockstep.clock)
            url, settings = f"amrsim://{name}", board_settings(host)
            board = stack.enter_context(Board.open_serial(url, settings, clock=clock))
            board.configure()
            return board, lockstep

        yield open_pair


def _check(open_pair: OpenPair, robot: Config, host: Config) -> dict[str, tuple[str, ...]]:
    board, lockstep = open_pair(robot, host)
    found = {}
    for side in ("left", "right"):
        run = drive_one_wheel(board, lockstep.clock, host, side, 0.1, 1.0, StopRequest())
        assert run.commanded_m == pytest.approx(0.1, rel=0.02)
        found[side] = judge(run, host)
    return found


def test_the_emulated_robot_as_configured_passes(lockstep_pair: OpenPair) -> None:
    assert _check(lockstep_pair, Config(), Config()) == {"left": (), "right": ()}


def test_a_mirror_motor_wired_the_other_way_is_found(lockstep_pair: OpenPair) -> None:
    robot = _config(wheels={"right_sign": 1})
    found = _check(lockstep_pair, robot, Config())
    assert found["left"] == ()
    (finding,) = found["right"]
    assert "wheels.right_sign = 1" in finding


def test_motors_on_swapped_axes_are_found(lockstep_pair: OpenPair) -> None:
    robot = _config(wheels={"left_axis": 1, "right_axis": 0})
    found = _check(lockstep_pair, robot, Config())
    assert all("swap wheels.left_axis and wheels.right_axis" in f[0] for f in found.values())


def test_a_wrong_gear_ratio_and_a_wrong_half_track_are_found(lockstep_pair: OpenPair) -> None:
    geared = _check(lockstep_pair, Config(), _config(motor={"gear_ratio": 20.0}))
    assert all("motor.gear_ratio" in f[0] for f in geared.values())
    wide = _check(lockstep_pair, Config(), _config(robot={"half_track": 0.3}))
    assert all("robot.half_track" in f[0] for f in wide.values())


def _cli(*args: str, timeout: float = 120) -> subprocess.CompletedProcess[str]:
    return subprocess.run([*AMR_HIL, "check", *args], cwd=ROOT, capture_output=True, text=True,
                          timeout=timeout)


@pytest.mark.parametrize("link", [[], ["--can", "amrsim"]], ids=["serial", "can"])
def test_check_in_lockstep_passes_and_says_what_it_saw(link: list[str]) -> None:
    done = _cli("--lockstep", *link)
    assert done.returncode == 0, done.stderr
    assert done.stdout.count("  ok\n") == 2 and "ground truth" in done.stdout
    assert "both wheels follow their commands" in done.stdout


def test_check_of_a_stalled_wheel_exits_4_with_one_line() -> None:
    done = _cli("--lockstep", "--set", "emulator.wheel_load=5.0")
    assert done.returncode == 4
    assert done.stderr.count("\n") == 1 and "left wheel" in done.stderr
    assert "position" in done.stderr and "Traceback" not in done.stderr


def test_check_refuses_a_time_too_short_for_the_ramp() -> None:
    done = _cli("--lockstep", "--time", "0.01")
    assert done.returncode == 2 and done.stderr.count("\n") == 1
    assert "limits.wheel_accel_max" in done.stderr


def test_check_over_the_embedded_pty_emulator_in_real_time() -> None:
    done = _cli("--speed", "0.2", "--time", "0.5")
    assert done.returncode == 0, done.stderr
    assert "emulated board on /dev/pts/" in done.stdout and done.stdout.count("  ok\n") == 2



def test_sigint_during_check_stops_the_wheels_and_exits_130() -> None:
    proc = subprocess.Popen([*AMR_HIL, "check", "--lockstep", "--time", "60"], cwd=ROOT,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        assert proc.stdout is not None and proc.stderr is not None
        while "left wheel" not in proc.stdout.readline():
            assert proc.poll() is None
        time.sleep(0.3)
        proc.send_signal(signal.SIGINT)
        assert proc.wait(30) == 130
        err = proc.stderr.read()
        assert err.count("\n") == 1 and "interrupted" in err and "wheels stopped" in err
    finally:
        if proc.poll() is None:
            proc.kill()
