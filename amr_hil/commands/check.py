"""`amr-hil check`: bring-up check of a board and the wheel mapping, one wheel at a time.

Each wheel in turn is driven forward alone at ``--speed`` for ``--time`` (the robot turns about
the other wheel, about 13 degrees with the defaults), then stopped; the encoders and, on the
emulator, ground truth are compared with what ``config.wheels``, ``encoder``, ``motor`` and
``robot`` predict (``amr_hil.bringup``). On a real board the operator watches the robot: the
output says what it should have done. Boards are chosen as for ``amr-hil run``.

Exit status: 0 both wheels as configured; 1 a finding (each names the config key to change); 2 a
user error; 3 link lost; 4 board fault (e.g. the position-error limit tripped: a stalled wheel,
a swapped or dead encoder); 129 SIGHUP; 130 SIGINT; 143 SIGTERM. The wheels are stopped on
every exit.
"""

from __future__ import annotations

import argparse
import sys
from typing import Any

from amr_hil.bringup import WheelRun, expected_turn_rad, judge, truth_motion
from amr_hil.cli import config_from_args, seconds
from amr_hil.commands.boards import (
    DRIVE_FAILURES,
    Interrupted,
    add_board_arguments,
    failed_drive,
    open_board,
)
from amr_hil.config import Config
from amr_hil.errors import AmrHilError
from amr_hil.odometry import counts_delta
from amr_hil.safety import SignalStop, StopRequest
from amr_hil.settings import wheel_units
from amr_hil_drivers.clock import Clock
from amr_hil_drivers.units import Side

CYCLE_PERIOD_S = 0.01
"""The check's command period: 100 Hz, well inside any sane board watchdog."""
SETTLE_S = 0.2
"""Velocity 0 is held this long after the deceleration ramp before the wheels are measured."""


def _speed(text: str) -> float:
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a speed in m/s, got {text!r}") from None
    if not 0.0 < value <= 1.0:
        raise argparse.ArgumentTypeError(f"must be in (0, 1] m/s, got {text!r}")
    return value


def add_arguments(parser: argparse.ArgumentParser) -> None:
    add_board_arguments(parser)
    parser.add_argument(
        "--speed", type=_speed, default=0.1, metavar="MPS",
        help="rim speed of the driven wheel [m/s] (default 0.1)",
    )
    parser.add_argument(
        "--time", dest="time_s", type=seconds, default=1.0, metavar="S",
        help="how long each wheel is driven [s] (default 1.0)",
    )


def drive_one_wheel(
    board: Any, clock: Clock, config: Config, side: Side, speed_mps: float, time_s: float,
    request: StopRequest,
) -> WheelRun:
    """Drive ``side`` forward alone for ``time_s``, stop it, and measure both wheels."""
    units, units_right = wheel_units(config, "left"), wheel_units(config, "right")
    wheels = config.wheels
    truth_before = board.truth()
    start = board.read_encoders()
    left, right = (speed_mps, 0.0) if side == "left" else (0.0, speed_mps)
    first = board.cycle(left, right)
    t0 = deadline = clock.now_s()
    stopped = None
    settle_s = speed_mps / config.limits.wheel_accel_max + SETTLE_S
    while stopped is None or deadline - t0 < time_s + settle_s - 1e-9:
        deadline += CYCLE_PERIOD_S
        clock.sleep_until(deadline)
        if request:
            raise Interrupted
        if deadline - t0 < time_s - 1e-9:
            board.cycle(left, right)
        else:
            reply = board.cycle(0.0, 0.0)
            stopped = stopped or reply
    assert stopped is not None
    end = board.read_encoders()
    truth_after = board.truth()
    run_us = counts_delta(stopped.board_time_us, first.board_time_us)
    moved_left = wheels.left_sign * units.metres(counts_delta(end.left_counts, start.left_counts))
    moved_right = wheels.right_sign * units_right.metres(
        counts_delta(end.right_counts, start.right_counts)
    )
    driven, other = (moved_left, moved_right) if side == "left" else (moved_right, moved_left)
    forward = turn = None
    if truth_before is not None and truth_after is not None:
        forward, turn = truth_motion(truth_before, truth_after)
    return WheelRun(side, speed_mps * run_us * 1e-6, driven, other, forward, turn)


def _report(run: WheelRun, config: Config, findings: tuple[str, ...]) -> list[str]:
    d = run.commanded_m
    other = "right" if run.side == "left" else "left"
    lines = [
        f"  encoders: {run.side} {run.driven_m:+.4f} m of {d:.4f} m commanded, "
        f"{other} {run.other_m:+.4f} m"
    ]
    if run.truth_forward_m is not None and run.truth_turn_rad is not None:
        lines.append(
            f"  ground truth: centre ran {run.truth_forward_m:+.4f} m, turn "
            f"{run.truth_turn_rad:+.4f} rad (expected {d / 2:+.4f} m, "
            f"{expected_turn_rad(run.side, d, config.robot.half_track):+.4f} rad)"
        )
    else:
        way = "clockwise" if run.side == "left" else "counter-clockwise"
        lines.append(
            f"  look: the {run.side} wheel should have turned forward and the robot {way} (seen "
            f"from above) about the {other} wheel; if the {other} wheel turned, swap "
            f"wheels.left_axis and wheels.right_axis; if it turned backwards, flip "
            f"wheels.{run.side}_sign"
        )
    lines += [f"  finding: {finding}" for finding in findings]
    lines.append("  ok" if not findings else f"  {len(findings)} finding(s)")
    return lines


def main(args: argparse.Namespace) -> int:
    config = config_from_args(args)
    if args.time_s <= args.speed / config.limits.wheel_accel_max:
        raise AmrHilError(
            f"--time {args.time_s:g} s is too short to reach {args.speed:g} m/s at "
            f"limits.wheel_accel_max = {config.limits.wheel_accel_max:g} m/s^2"
        )
    if args.speed > config.limits.wheel_speed_max:
        raise AmrHilError(
            f"--speed {args.speed:g} m/s is above limits.wheel_speed_max = "
            f"{config.limits.wheel_speed_max:g} m/s"
        )
    request = StopRequest()
    findings: list[str] = []
    side: Side = "left"
    with SignalStop(request), open_board(args, config) as (board, target):
        info = board.ping()
        kind = "simulator" if info.simulator else "hardware"
        print(
            f"board: {target.description}, protocol {info.protocol_version}, firmware "
            f"{info.firmware_major}.{info.firmware_minor} ({kind})",
            flush=True,
        )
        driving = ""  # which wheel, for a failure's message (none yet while configuring)
        try:
            board.configure()
            for side in ("left", "right"):
                driving = f"{side} wheel"
                axis = getattr(config.wheels, f"{side}_axis")
                sign = getattr(config.wheels, f"{side}_sign")
                print(
                    f"{side} wheel (axis {axis}, sign {sign:+d}): forward at {args.speed:g} m/s "
                    f"for {args.time_s:g} s",
                    flush=True,
                )
                run = drive_one_wheel(
                    board, target.clock, config, side, args.speed, args.time_s, request
                )
                found = judge(run, config)
                print("\n".join(_report(run, config, found)), flush=True)
                findings += found
        except DRIVE_FAILURES as err:
            return failed_drive("check", err, board, request, driving)
        board.motor_off()
    if findings:
        print(f"amr-hil check: {len(findings)} finding(s); fix them and check again",
              file=sys.stderr)
        return 1
    print("amr-hil check: both wheels follow their commands as configured")
    return 0


__all__ = ["add_arguments", "drive_one_wheel", "main"]
