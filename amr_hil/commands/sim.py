"""`amr-hil sim`: the ideal kinematic robot under the controller, no board.

Prints each motion reached (time, |a| at the switch), the final pose error and the peak |v|,
|omega|; exit status 0 iff the last motion was reached within ``--duration``, else 1.
"""

from __future__ import annotations

import argparse
import platform
import sys
import time
from pathlib import Path

from amr_hil.advice import advise
from amr_hil.cli import config_from_args, seconds
from amr_hil.log import RunLogWriter
from amr_hil.path import Path as MotionPath
from amr_hil.path import load_path
from amr_hil.sim import SimResult, simulate

DEFAULT_DURATION_S = 120.0


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument(
        "--path", type=Path, required=True, help="path TOML file, e.g. config/paths/paper_3_2.toml"
    )
    parser.add_argument("--log", type=Path, help="write an MCAP run log to this file")
    parser.add_argument(
        "--duration",
        type=seconds,
        default=DEFAULT_DURATION_S,
        metavar="S",
        help=f"give up after this much simulated time [s] (default {DEFAULT_DURATION_S:g})",
    )


def format_summary(result: SimResult, rate_hz: float) -> str:
    """The human-readable summary printed by the command."""
    lines = [f"sim at {rate_hz:g} Hz, {result.steps} steps, t_end = {result.t_end_s:.2f} s"]
    for r in result.reached:
        lines.append(f"  motion {r.index} reached at t = {r.t_s:7.2f} s, |a| = {r.a_m:.4f} m")
    pose = result.final_pose
    lines.append(
        f"final pose ({pose.x_m:.4f}, {pose.y_m:.4f}, {pose.theta_rad:.4f}): "
        f"distance {result.final_distance_m:.4f} m, "
        f"heading error {result.final_heading_error_rad:+.4f} rad"
    )
    lines.append(
        f"peak |v| = {result.peak_v_mps:.3f} m/s, "
        f"peak |omega| = {result.peak_omega_radps:.3f} rad/s"
    )
    lines.append("path completed" if result.completed else "path NOT completed within the duration")
    return "\n".join(lines)


def warn_path(command: str, path: MotionPath) -> None:
    """Print the path's advice (amr_hil.advice) to stderr, one line per finding."""
    for line in advise(path):
        print(f"amr-hil {command}: warning: path {path.source}: {line}", file=sys.stderr)


def main(args: argparse.Namespace) -> int:
    config = config_from_args(args)
    path = load_path(args.path)
    warn_path("sim", path)
    if args.log is None:
        result = simulate(path, config, duration_s=args.duration)
    else:
        with RunLogWriter(
            args.log,
            config=config,
            path=path,
            versions={"python": platform.python_version(), "command": "sim"},
            queue_size=config.log.queue_size,
            flush_period_s=config.log.flush_period_s,
            threaded=False,
        ) as writer:
            result = simulate(
                path, config, duration_s=args.duration, writer=writer, start_unix_ns=time.time_ns()
            )
    print(format_summary(result, config.loop.rate_hz))
    if args.log is not None:
        print(f"log written to {args.log}")
    if not result.completed:
        print(f"amr-hil sim: path {args.path} not completed", file=sys.stderr)
    return 0 if result.completed else 1
