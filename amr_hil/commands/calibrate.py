"""`amr-hil calibrate`: UMBmark (Borenstein and Feng, 1996) on any board, corrected wheel radii
and half track, written as a TOML overlay (``amr_hil.umbmark``).

The robot drives a square of ``--side`` metres (4 m) by odometry, ``--runs`` times clockwise and
as often counter-clockwise (5 each), from a start mark. Where each square truly ended comes from
the emulator's ground truth (SIM_TRUTH), or on a real robot from the user: typed at a prompt on
a terminal after each square, or all at once with ``--measured`` (no driving then). The fitted
geometry is printed with the odometry end-point error before and after (as predicted from the
runs), and written with ``--out`` as ``[robot]`` (the host's odometry) and ``[emulator.plant]``
(an emulator twin of this robot).

Exit status: 0 calibrated; 2 a user error (a bad ``--measured``); 3 link lost; 4 board fault;
130 / 143 / 129 a signal. The wheels are stopped on every exit.
"""

from __future__ import annotations

import argparse
import math
import sys
from datetime import UTC, datetime
from pathlib import Path
from typing import Any

from amr_hil.cli import config_from_args
from amr_hil.commands.boards import (
    DRIVE_FAILURES,
    Interrupted,
    add_board_arguments,
    failed_drive,
    open_board,
)
from amr_hil.commands.overlay import emit_overlay
from amr_hil.config import Config
from amr_hil.errors import AmrHilError
from amr_hil.identify import toml_text
from amr_hil.loop import relative
from amr_hil.odometry import counts_delta
from amr_hil.safety import SignalStop, StopRequest
from amr_hil.settings import wheel_units
from amr_hil.umbmark import (
    Calibration,
    Geometry,
    Run,
    Travel,
    calibrate,
    centroid,
    ideal_travels,
    square_commands,
)
from amr_hil_drivers.clock import Clock

REST_S = 0.5
"""Zero speed held after each leg and turn, so the next starts from rest."""
CONVENTION = (
    "x forward along the first leg, y to the robot's left at the start, metres, from the start "
    "mark to the same point of the robot"
)


def _positive(kind: type) -> Any:
    def parse(text: str) -> Any:
        try:
            value = kind(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"expected a number > 0, got {text!r}") from None
        if not (value > 0 and math.isfinite(value)):
            raise argparse.ArgumentTypeError(f"must be finite and > 0, got {text!r}")
        return value

    return parse


def add_arguments(parser: argparse.ArgumentParser) -> None:
    add_board_arguments(parser)
    parser.add_argument(
        "--runs", type=_positive(int), default=5, metavar="N",
        help="squares in each direction (default 5, as UMBmark)",
    )  # fmt: skip
    parser.add_argument(
        "--side", type=_positive(float), default=4.0, metavar="M",
        help="side of the square [m] (default 4, as UMBmark)",
    )  # fmt: skip
    parser.add_argument(
        "--speed", type=_positive(float), default=0.3, metavar="MPS",
        help="rim speed on the legs [m/s] (default 0.3); turns at half of it",
    )  # fmt: skip
    parser.add_argument(
        "--measured", metavar="'X,Y X,Y ...'",
        help=f"the end points, clockwise runs first ({CONVENTION}); no driving then",
    )
    parser.add_argument("--out", type=Path, metavar="FILE.toml", help="write the TOML overlay")


def expected_form(runs: int) -> str:
    return (
        f"expected {2 * runs} end points 'X,Y X,Y ...' ({runs} clockwise, then {runs} "
        f"counter-clockwise; {CONVENTION}), e.g. '0.031,-0.012 ...'"
    )


def parse_measured(text: str, runs: int, side_m: float) -> list[tuple[float, float]]:
    """``--measured``: 2 x runs pairs ``X,Y``; one AmrHilError line showing the form if not."""
    pairs = text.replace(";", " ").split()
    if len(pairs) != 2 * runs:
        raise AmrHilError(f"--measured: got {len(pairs)} end points; {expected_form(runs)}")
    out = []
    for i, pair in enumerate(pairs, 1):
        parts = pair.split(",")
        try:
            if len(parts) != 2:
                raise ValueError
            x, y = float(parts[0]), float(parts[1])
        except ValueError:
            raise AmrHilError(f"--measured: point {i} {pair!r}; {expected_form(runs)}") from None
        if not (math.isfinite(x) and math.isfinite(y)) or math.hypot(x, y) > 0.25 * side_m:
            raise AmrHilError(
                f"--measured: point {i} {pair!r} is not a small end-point error of a "
                f"{side_m:g} m square (metres, not mm?); {expected_form(runs)}"
            )
        out.append((x, y))
    return out


def drive_square(
    board: Any, clock: Clock, config: Config, clockwise: bool, side_m: float, speed_mps: float,
    request: StopRequest,
) -> tuple[list[Travel], Any, Any]:
    """Drive one square; the believed travels of each cycle, truth at start and end (or None)."""
    left_units, right_units = wheel_units(config, "left"), wheel_units(config, "right")
    wheels = config.wheels
    period_s = 1.0 / config.loop.rate_hz
    commands = square_commands(
        side_m, clockwise, speed_mps, 0.5 * speed_mps, config.robot.half_track,
        config.loop.rate_hz, REST_S,
    )  # fmt: skip
    truth_start = board.truth()
    last = board.read_encoders()
    travels: list[Travel] = []

    def travel(reading: Any) -> Travel:
        return (
            wheels.left_sign * counts_delta(reading.left_counts, last.left_counts)
            / left_units.counts_per_m,
            wheels.right_sign * counts_delta(reading.right_counts, last.right_counts)
            / right_units.counts_per_m,
        )

    deadline = clock.now_s()
    for left, right in commands:
        if request:
            raise Interrupted
        reply = board.cycle(left, right)
        travels.append(travel(reply))
        last = reply
        deadline += period_s
        clock.sleep_until(deadline)
    travels.append(travel(board.read_encoders()))
    return travels, truth_start, board.truth()


def _ask_end(index: int, clockwise: bool) -> tuple[float, float]:
    way = "clockwise" if clockwise else "counter-clockwise"
    while True:
        text = input(f"square {index} ({way}) done: its end point X,Y [m] ({CONVENTION}): ")
        try:
            x, y = (float(v) for v in text.split(","))
            return x, y
        except ValueError:
            print("  expected two numbers X,Y, e.g. 0.031,-0.012")


def geometry_of(config: Config) -> Geometry:
    r = config.robot
    return Geometry(r.radius_m("left"), r.radius_m("right"), r.half_track)


def main(args: argparse.Namespace) -> int:
    config = config_from_args(args)
    believed = geometry_of(config)
    if args.measured is not None:
        points = parse_measured(args.measured, args.runs, args.side)
        runs = [
            Run(tuple(ideal_travels(args.side, i < args.runs, believed.half_track_m)),
                i < args.runs, x, y)
            for i, (x, y) in enumerate(points)
        ]  # fmt: skip
        return _report(args, config, calibrate(runs, believed), runs)
    if args.speed > config.limits.wheel_speed_max:
        raise AmrHilError(
            f"--speed {args.speed:g} m/s is above limits.wheel_speed_max = "
            f"{config.limits.wheel_speed_max:g} m/s"
        )
    request = StopRequest()
    runs: list[Run] = []
    with SignalStop(request), open_board(args, config) as (board, target):
        info = board.ping()
        print(f"board: {target.description} ({'simulator' if info.simulator else 'hardware'}); "
              f"{args.runs} squares of {args.side:g} m each way", flush=True)  # fmt: skip
        manual = not info.simulator
        if manual and not sys.stdin.isatty():
            raise AmrHilError(
                "a real robot has no ground truth: run on a terminal to type each end point, "
                "or drive the squares and pass --measured"
            )
        try:
            for i in range(2 * args.runs):
                clockwise = i < args.runs
                if manual:
                    input(f"place the robot on the start mark, facing along the first leg "
                          f"({'right' if clockwise else 'left'} turns), then press Enter ")
                board.configure()  # the watchdog ran out while we waited for the user
                travels, t0, t1 = drive_square(
                    board, target.clock, config, clockwise, args.side, args.speed, request
                )
                if manual or t0 is None or t1 is None:
                    x, y = _ask_end(i + 1, clockwise)
                else:
                    end = relative(t0, t1)
                    x, y = end.x_m, end.y_m
                runs.append(Run(tuple(travels), clockwise, x, y))
                print(f"  square {i + 1} ({'cw' if clockwise else 'ccw'}): ended at "
                      f"x {x:+.4f} m, y {y:+.4f} m", flush=True)  # fmt: skip
        except DRIVE_FAILURES as err:
            return failed_drive("calibrate", err, board, request)
        board.motor_off()
    return _report(args, config, calibrate(runs, believed), runs)


def _report(args: argparse.Namespace, config: Config, cal: Calibration, runs: list[Run]) -> int:
    b, a = cal.before, cal.after
    cw, ccw = centroid(runs, True), centroid(runs, False)
    print(f"centroids: clockwise x {cw[0]:+.4f} y {cw[1]:+.4f} m, counter-clockwise "
          f"x {ccw[0]:+.4f} y {ccw[1]:+.4f} m")  # fmt: skip
    print(f"wheel radius ratio right/left: {b.ratio:.6f} -> {a.ratio:.6f}")
    print(f"robot.wheel_radius_left:  {b.radius_left_m:.6f} -> {a.radius_left_m:.6f} m")
    print(f"robot.wheel_radius_right: {b.radius_right_m:.6f} -> {a.radius_right_m:.6f} m")
    print(f"robot.half_track:         {b.half_track_m:.6f} -> {a.half_track_m:.6f} m")
    before = [cal.error_before(r) for r in runs]
    after = [cal.error_after(r) for r in runs]
    print(f"odometry end-point error: before mean {1000 * sum(before) / len(before):.3f} mm, "
          f"max {1000 * max(before):.3f} mm; after (predicted) mean "
          f"{1000 * sum(after) / len(after):.3f} mm, max {1000 * max(after):.3f} mm")  # fmt: skip
    overlay = {
        "robot": {"wheel_radius_left": a.radius_left_m, "wheel_radius_right": a.radius_right_m,
                  "half_track": a.half_track_m},
        "emulator.plant": {"wheel_radius_left": a.radius_left_m,
                           "wheel_radius_right": a.radius_right_m, "half_track": a.half_track_m},
    }  # fmt: skip
    text = toml_text(overlay, header=(
        f"amr-hil calibrate (UMBmark, {args.runs} x {args.side:g} m squares each way), "
        f"{datetime.now(UTC).isoformat(timespec='seconds')}",
        "The mean wheel radius is kept (UMBmark cannot see it): measure it by a straight run.",
    ))  # fmt: skip
    emit_overlay(text, args.out)
    del config
    return 0


__all__ = ["add_arguments", "main", "parse_measured"]
