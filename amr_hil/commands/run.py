"""`amr-hil run`: drive a path on a board, log every cycle to MCAP, stop safely on every exit.

Boards are chosen by ``--port`` / ``--can`` / ``--lockstep`` (``amr_hil.commands.boards``): by
default the emulated board on a pty in real time; with ``--lockstep`` in-process on a virtual
clock, as fast as the host allows.

Exit status: 0 path complete; 1 not complete within ``--duration`` or an internal error; 2 a
user error (bad argument, config, path, port); 3 link lost; 4 board fault; 130 SIGINT; 143
SIGTERM; 129 SIGHUP. One line says what happened (stderr; stdout after a completed path); the
summary goes to stdout, as JSON with ``--json``. A status line on stderr shows the progress, in
place and fitted to the terminal's width, when stderr is a terminal.
"""

from __future__ import annotations

import argparse
import contextlib
import dataclasses
import gc
import importlib.resources
import itertools
import json
import math
import os
import platform
import shutil
import signal
import sys
import time
from collections.abc import Callable, Iterator
from datetime import UTC, datetime
from pathlib import Path
from typing import IO, Any

from amr_hil.cli import config_from_args, seconds
from amr_hil.commands.boards import Target, add_board_arguments, open_board
from amr_hil.commands.sim import warn_path
from amr_hil.config import Config, watchdog_stop_bound
from amr_hil.control import MotionController
from amr_hil.errors import USER_ERRORS, AmrHilError
from amr_hil.live import LiveSession, add_live_arguments
from amr_hil.log import RunLogWriter
from amr_hil.loop import ControlLoop, LoopOptions, LoopResult, Progress
from amr_hil.path import Path as MotionPath
from amr_hil.path import load_path
from amr_hil.safety import SignalStop, Stop, StopReason, StopRequest
from amr_hil.settings import wheel_units

DEFAULT_PATH_IN_DATA = Path("paths") / "paper_3_2.toml"
DEFAULT_PATH = Path("config") / DEFAULT_PATH_IN_DATA
REALTIME_TRUTH_EVERY = 10
"""Real time: ground truth (a second round trip) every 10th cycle, 10 Hz at 100 Hz."""

SWITCH_INTERVAL_S = 0.0005
"""GIL hand-over interval during a real-time run (CPython's default is 5 ms): the log writer
thread can then hold the loop thread up for at most this long when it wakes."""


@contextlib.contextmanager
def realtime_tuning(enabled: bool) -> Iterator[None]:
    """For a real-time run: the GIL is handed over every ``SWITCH_INTERVAL_S`` instead of 5 ms,
    and what setup allocated is frozen out of the garbage collector (``gc.freeze``), so the
    collections during the run only look at what the run allocates. Undone on exit."""
    if not enabled:
        yield
        return
    previous = sys.getswitchinterval()
    gc.collect()
    gc.freeze()
    sys.setswitchinterval(SWITCH_INTERVAL_S)
    try:
        yield
    finally:
        sys.setswitchinterval(previous)
        gc.unfreeze()



def _positive_int(text: str) -> int:
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected an integer, got {text!r}") from None
    if value < 0:
        raise argparse.ArgumentTypeError(f"must be >= 0, got {text!r}")
    return value


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument(
        "--path",
        type=Path,
        help=f"path TOML file (default: {DEFAULT_PATH}, the paper's section 3.2 path)",
    )
    add_board_arguments(parser)
    parser.add_argument(
        "--log", type=Path, help="MCAP run log (default: <log.dir>/<UTC start time>.mcap)"
    )
    parser.add_argument(
        "--duration",
        type=seconds,
        metavar="S",
        help="stop after S seconds of run time; exit 1 if the path was not completed by then",
    )
    parser.add_argument(
        "--truth-every",
        type=_positive_int,
        metavar="N",
        help="log the emulator's ground truth every N cycles, 0 = never "
        f"(default: 1 in lockstep, {REALTIME_TRUTH_EVERY} in real time, 0 on a real board)",
    )
    add_live_arguments(parser, default_choice="foxglove")
    parser.add_argument(
        "--json",
        action="store_true",
        help="print the end-of-run summary as JSON on stdout (the status line is on stderr)",
    )


def resolve_path_file(given: Path | None) -> Path:
    """The path file: as given, else the 3.2 path installed with amr-hil (``config/`` is the
    package ``amr_hil_data``: the checkout's folder in an editable install, a copy in a wheel)."""
    if given is not None:
        return given
    installed = Path(str(importlib.resources.files("amr_hil_data"))) / DEFAULT_PATH_IN_DATA
    if installed.is_file():
        return installed
    raise AmrHilError(
        f"default path file {installed} not found (is amr-hil installed whole?); pass --path FILE"
    )


def default_log_file(config: Config, started: datetime) -> Path:
    """``<log.dir>/<UTC start time>.mcap``, with a suffix if that name is taken."""
    folder = Path(config.log.dir)
    stem = started.strftime("%Y-%m-%dT%H-%M-%SZ")
    file = folder / f"{stem}.mcap"
    for n in itertools.count(1):
        if not file.exists():
            return file
        file = folder / f"{stem}-{n}.mcap"
    raise AssertionError("unreachable")


def _board_versions(info: Any) -> dict[str, str]:
    """The PING reply as ``versions`` metadata entries."""
    values = dataclasses.asdict(info) if dataclasses.is_dataclass(info) else {}
    return {f"board_{key}": str(value) for key, value in values.items()}


STATUS_PERIOD_S = 0.1
"""The status line is redrawn at most this often (host wall time): lockstep runs are fast."""


def status_fields(p: Progress) -> list[str]:
    """The status line's fields, most important first."""
    phase = "stopping" if p.stopping else f"motion {p.target}/{p.motions - 1}"
    return [
        f"t {p.t_s:6.2f} s",
        phase,
        f"x {p.pose.x_m:+7.3f} y {p.pose.y_m:+7.3f} m",
        f"theta {p.pose.theta_rad:+6.3f} rad",
        f"v {p.v_mps:+5.2f} m/s",
        f"omega {p.omega_radps:+5.2f} rad/s",
    ]


def status_text(p: Progress, columns: int) -> str:
    """As many fields as fit in ``columns - 1`` characters (the last column is left free, so the
    terminal never wraps the line); the first field is cut if even it does not fit."""
    room = max(1, columns - 1)
    text = ""
    for field in status_fields(p):
        candidate = f"{text}  {field}" if text else field
        if len(candidate) > room:
            break
        text = candidate
    return text or status_fields(p)[0][:room]


class StatusLine:
    """One status line redrawn in place on a terminal (``\r``, the text, erase to the end of the
    line), fitted to the terminal's width at every redraw; nothing when ``stream`` is not a tty.
    The run's output proper (the summary, ``--json``) goes to stdout; this goes to stderr."""

    def __init__(
        self,
        stream: IO[str],
        *,
        columns: Callable[[], int] | None = None,
        clock: Callable[[], float] = time.monotonic,
        period_s: float = STATUS_PERIOD_S,
    ) -> None:
        self.stream = stream
        self.enabled = stream.isatty()
        self.columns = columns or self._terminal_columns
        self.clock = clock
        self.period_s = period_s
        self.shown = False
        self._last = -math.inf

    def _terminal_columns(self) -> int:
        """The width of the terminal ``stream`` is on (stdout may be a pipe meanwhile)."""
        try:
            return os.get_terminal_size(self.stream.fileno()).columns
        except (OSError, ValueError, AttributeError):
            return shutil.get_terminal_size().columns

    def __call__(self, p: Progress) -> None:
        now = self.clock()
        if not self.enabled or now - self._last < self.period_s:
            return
        self._last = now
        self.stream.write(f"\r{status_text(p, self.columns())}\x1b[K")
        self.stream.flush()
        self.shown = True

    def clear(self) -> None:
        if self.shown:
            self.stream.write("\r\x1b[K")
            self.stream.flush()
            self.shown = False


def watchdog_line(config: Config) -> str:
    """What the board's watchdog guarantees at this config (``watchdog_stop_bound``)."""
    time_s, distance_m = watchdog_stop_bound(config)
    return (
        f"board watchdog: the wheels stand still within {time_s:.2f} s and {distance_m:.2f} m "
        f"of the board's last motion command (from {config.limits.wheel_speed_max:g} m/s: "
        f"{config.board.watchdog_s:g} s, then braking at {config.watchdog_decel_mps2:g} m/s^2)"
    )


def format_summary(
    result: LoopResult,
    path: MotionPath,
    target: Target,
    log_file: Path,
    log_info: str,
    config: Config | None = None,
) -> str:
    """The end-of-run summary."""
    last = path.motions[-1]
    lines = [
        f"run on the {target.description}: {result.stop.reason.label}, "
        f"{result.targets_reached} of {len(path.motions) - 1} motions reached, "
        f"{result.t_s:.2f} s run time",
    ]

    def pose_line(name: str, pose: Any) -> str:
        dist = math.hypot(pose.x_m - last.x_m, pose.y_m - last.y_m)
        heading = math.remainder(pose.theta_rad - last.theta_rad, 2 * math.pi)
        return (
            f"  final pose by {name:<8} ({pose.x_m:.4f}, {pose.y_m:.4f}, {pose.theta_rad:+.4f}): "
            f"{dist:.4f} m and {heading:+.4f} rad from the last motion"
        )

    lines.append(pose_line("odometry", result.odom_pose))
    if result.truth_pose is not None:
        lines.append(pose_line("truth", result.truth_pose))
        drift = math.hypot(
            result.odom_pose.x_m - result.truth_pose.x_m,
            result.odom_pose.y_m - result.truth_pose.y_m,
        )
        share = 100.0 * drift / result.distance_m if result.distance_m > 0 else 0.0
        lines.append(
            f"  odometry vs truth: {drift:.4f} m after {result.distance_m:.3f} m "
            f"travelled ({share:.3f} %)"
        )
    lines += [f"  {line}" for line in result.timing.lines()]
    if config is not None:
        lines.append(f"  {watchdog_line(config)}")
    lines.append(f"  log {log_file}: {log_info}")
    return "\n".join(lines)


def summary_dict(
    result: LoopResult,
    stop: Stop,
    path: MotionPath,
    target: Target,
    log_file: Path,
    log: dict[str, Any],
) -> dict[str, Any]:
    """``run --json``: the end-of-run summary as plain values (units in the key names)."""
    last = path.motions[-1]

    def pose(p: Any) -> dict[str, float] | None:
        if p is None:
            return None
        return {
            "x_m": p.x_m,
            "y_m": p.y_m,
            "theta_rad": p.theta_rad,
            "distance_to_last_motion_m": math.hypot(p.x_m - last.x_m, p.y_m - last.y_m),
            "heading_error_rad": math.remainder(p.theta_rad - last.theta_rad, 2 * math.pi),
        }

    timing = result.timing
    spreads = ("jitter", "compute_wall", "round_trip_wall")
    return {
        "board": target.description,
        "ended": stop.reason.label,
        "message": stop.message,
        "exit_status": stop.reason.exit_status,
        "motions_reached": result.targets_reached,
        "motions": len(path.motions) - 1,
        "path_complete": result.path_complete,
        "run_time_s": result.t_s,
        "cycles": result.cycles,
        "distance_m": result.distance_m,
        "motors_off": result.motors_off,
        "odometry": pose(result.odom_pose),
        "truth": pose(result.truth_pose),
        "timing": {
            "rate_hz": 1.0 / timing.nominal_period_s,
            "deadline_misses": timing.deadline_misses,
            "skipped_slots": timing.skipped_slots,
            **{
                f"{name}_s": dataclasses.asdict(getattr(timing, name))
                for name in spreads
            },
        },
        "log": {"file": str(log_file), **log},
    }


def _close_log(writer: RunLogWriter) -> Exception | None:
    """Close the run log after the motors are off; its failure (disk full) is returned."""
    try:
        writer.close()
    except USER_ERRORS as err:
        return err
    return None


def _truth_every(args: argparse.Namespace, simulator: bool, target: Target) -> int:
    """--truth-every, else 0 on a real board, 10 in real time and 1 in lockstep."""
    if args.truth_every is not None:
        return int(args.truth_every)
    if not simulator:
        return 0
    return REALTIME_TRUTH_EVERY if target.realtime else 1


def _open_log(
    log_file: Path,
    config: Config,
    path: MotionPath,
    target: Target,
    info: Any,
    started: datetime,
    live: LiveSession | None,
) -> RunLogWriter:
    versions = {
        "python": platform.python_version(),
        "command": "run",
        "board": target.description,
        "started_utc": started.isoformat(),
        **_board_versions(info),
    }
    return RunLogWriter(
        log_file,
        config=config,
        path=path,
        versions=versions,
        queue_size=config.log.queue_size,
        flush_period_s=config.log.flush_period_s,
        threaded=target.realtime,
        tee=live.tee if live is not None else None,
    )


def _after_a_second_signal(err: KeyboardInterrupt, first: Stop) -> int:
    """A second signal ended the run at once; the Board's exit stopped the motors instead. The
    process is on its way out: a late signal of the burst must not end it as -15."""
    for signum in (signal.SIGINT, signal.SIGTERM, getattr(signal, "SIGHUP", None)):
        if signum is not None:
            signal.signal(signum, signal.SIG_IGN)
    how = "; ".join(getattr(err, "__notes__", ())) or "stop smoothly, then motor off"
    print(
        f"amr-hil run: {first.message}; a second signal ended the run at once, the board "
        f"stopped the wheels itself ({how})",
        file=sys.stderr,
    )
    return first.reason.exit_status


def main(args: argparse.Namespace) -> int:
    config = config_from_args(args)
    path = load_path(resolve_path_file(args.path))
    warn_path("run", path)
    started = datetime.now(UTC)
    log_file = args.log if args.log is not None else default_log_file(config, started)
    request = StopRequest()
    status = StatusLine(sys.stderr)
    progress = status if status.enabled else None
    live = LiveSession.from_args(
        args,
        motions=[(m.x_m, m.y_m, m.theta_rad) for m in path.motions],
        counts_per_m=wheel_units(config).counts_per_m,
    )
    live_lines: list[str] = []
    if live is not None:
        # Before the board: a slow start (rerun's import) must not stall a lockstep link.
        live.start()

    try:
        # On an exception the log is closed after the board's exit has stopped the motors.
        with (
            SignalStop(request),
            contextlib.closing(live) if live is not None else contextlib.nullcontext(),
            contextlib.ExitStack() as after_board,
            open_board(args, config) as (board, target),
        ):
            info = board.ping()
            truth_every = _truth_every(args, bool(getattr(info, "simulator", True)), target)
            writer = _open_log(log_file, config, path, target, info, started, live)
            after_board.callback(_close_log, writer)
            # The watchdog is armed by the loop right before its first cycle: opening the log
            # (slow storage) and the loop's first reads must not eat into it.
            board.configure(arm_watchdog=False)
            loop = ControlLoop(
                board=board,
                controller=MotionController(path, config),
                clock=target.clock,
                log=writer,
                config=config,
                path=path,
                options=LoopOptions.from_config(
                    config,
                    duration_s=args.duration,
                    truth_every=truth_every,
                    link_rtt=target.realtime,  # wall-clock round trips: not in lockstep logs
                ),
                stop_request=request,
                progress=progress,
            )
            try:
                with realtime_tuning(target.realtime):
                    result = loop.run()
            finally:
                status.clear()
            log_failure = _close_log(writer)
            log_counts: dict[str, Any] = {"messages": writer.written, "dropped": writer.dropped}
        # The live session closed after the board (contextlib.closing): its flush may take
        # seconds, and a lockstep link must not sit idle that long before the board's stop.
        if live is not None:
            live_lines = live.closed_lines

    except KeyboardInterrupt as err:
        if request.stop is None:
            raise
        return _after_a_second_signal(err, request.stop)
    return _report(
        args, config, path, target, log_file, result, log_failure, log_counts, live_lines
    )


def _report(
    args: argparse.Namespace,
    config: Config,
    path: MotionPath,
    target: Target,
    log_file: Path,
    result: LoopResult,
    log_failure: Exception | None,
    log_counts: dict[str, Any],
    live_lines: list[str],
) -> int:
    """Print the run's summary (JSON with ``--json``) and the one line saying how it ended;
    return its exit status. A completed path whose log failed to close is a failure."""
    log_info = f"{log_counts['messages']} messages, {log_counts['dropped']} dropped"
    stop = result.stop
    if log_failure is not None:
        log_info += f", not finished: {log_failure}"
        if stop.reason is StopReason.PATH_COMPLETE:
            message = f"path complete, but the run log failed ({log_failure})"
            stop = Stop(StopReason.EXCEPTION, message)
    if args.json:
        log_counts["failure"] = None if log_failure is None else str(log_failure)
        summary = summary_dict(result, stop, path, target, log_file, log_counts)
        summary["live"] = live_lines
        print(json.dumps(_finite(summary), indent=2, allow_nan=False))
    else:
        print(format_summary(result, path, target, log_file, log_info, config))
        for line in live_lines:
            print(f"  {line}")
    done = stop.reason is StopReason.PATH_COMPLETE and not args.json
    print(f"amr-hil run: {stop.message}", file=sys.stdout if done else sys.stderr)
    return stop.reason.exit_status


def _finite(value: Any) -> Any:
    """``value`` with every non-finite float (a spread of no cycles is NaN) as None: JSON."""
    if isinstance(value, dict):
        return {k: _finite(v) for k, v in value.items()}
    if isinstance(value, float) and not math.isfinite(value):
        return None
    return value


__all__ = ["add_arguments", "main"]
