"""Loop timing: highest rate without deadline misses, period jitter, logging overhead.

1. Link bound: bytes of one CYCLE exchange (request + reply, encoded by the real codec) at
   115200 baud, 8N1: the highest rate the wire allows (as bench/protocol.py computes it).
2. Lockstep at ``board.baudrate = 115200`` with the modelled wire delay: on the virtual clock a
   cycle misses its deadline only when the exchange's wire time exceeds the period; the sweep
   gives the highest rate without a miss, and the host's throughput (virtual / wall seconds).
3. The pty emulator in real time (``amr-hil emulate --pty`` as a subprocess, the pty ignores the
   baud rate): a sweep of rates, each for ``--sweep-s`` seconds; the highest rate with no miss.
4. Period jitter |period - nominal| p50 / p99 / max at 100 Hz and 500 Hz, ``--jitter-s``
   seconds each (60 by default), over the pty.
5. The control step (bench/controller.py): ``MotionController.step`` and ``Tracker.step`` as
   multiples of an independent plain implementation of the tracker, law and arc integration.
6. Logging overhead per cycle: the same lockstep run with the real ``RunLogWriter`` (threaded,
   as in real-time runs) and with a sink that drops everything, taking turns three times; the
   difference of the best host times per cycle, and the records per cycle.

Last, the rows of issue 15's table these give, each beside the machine-speed reference taken
right after it.

The machine-speed reference (``bench/machine.py``, a fixed pure-Python loop) is printed first and
last.

The loop drives laps of a 1 m square (v = 0.3 m/s) until ``--duration``; ground truth off
(``truth_every = 0``) so only the control exchange is on the link.

Run: ``.venv/bin/python bench/loop.py [--sweep-s 5] [--jitter-s 60]``
"""

from __future__ import annotations

import argparse
import math
import os
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

# One OpenBLAS thread, as `amr-hil run` and `emulate` set (amr_hil.cli.SINGLE_BLAS_THREAD).
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

from controller import step_costs  # bench/controller.py: the script's folder is on sys.path
from machine import Figures, reference_line

from amr_hil.commands.boards import EmbeddedEmulator
from amr_hil.commands.run import realtime_tuning
from amr_hil.config import load_config
from amr_hil.control import MotionController
from amr_hil.log import RunLogWriter
from amr_hil.loop import ControlLoop, LoopOptions, LoopResult
from amr_hil.path import Path as MotionPath
from amr_hil.path import path_from_mapping
from amr_hil.settings import board_settings, emulator_settings, wheel_map, wheel_units
from amr_hil_drivers.board import Board
from amr_hil_drivers.clock import Clock, LockstepLinkClock, WallClock
from amr_hil_drivers.framing import encode_frame
from amr_hil_drivers.messages import CycleRequest, EncodersReply, reply_frame, request_frame
from amr_hil_firmware_sim.lockstep import LockstepBoard

ROOT = Path(__file__).resolve().parent.parent
BAUD = 115_200
RATES_LOCKSTEP = (100, 200, 250, 300, 350, 400, 500, 1000)
RATES_PTY = (100, 200, 300, 500, 700, 1000, 1500, 2000)


class NullSink:
    def set_time_origin(self, start_unix_ns: int) -> None:
        """Drop it."""

    def write(self, topic: str, log_time_ns: int, message: Any) -> None:
        """Drop the record."""


def square_path(laps: int = 30) -> MotionPath:
    corners = [(1.0, 0.0, math.pi / 2), (1.0, 1.0, math.pi), (0.0, 1.0, -math.pi / 2),
               (0.0, 0.0, 0.0)]  # fmt: skip
    motions: list[dict[str, float]] = [{"x": 0.0, "y": 0.0, "theta": 0.0, "v": 0.0}]
    for _ in range(laps):
        for x, y, theta in corners:
            motions.append({"x": x, "y": y, "theta": theta, "v": 0.3, "eps": 0.05})
    motions[-1]["v"] = 0.0
    return path_from_mapping({"motion": motions}, "bench square")


def link_bound_hz(config: Any) -> tuple[int, float]:
    units = wheel_units(config)
    words = wheel_map(config).to_axes(units.velocity_word(0.5), units.velocity_word(0.5))
    request = request_frame(CycleRequest(*words), seq=1)
    reply = reply_frame(request, EncodersReply(0, 0, 0, 0, 0, 0))
    size = len(encode_frame(request)) + len(encode_frame(reply))
    return size, BAUD / (10 * size)


def run_loop(board: Any, clock: Clock, config: Any, duration_s: float, log: Any) -> LoopResult:
    path = square_path()
    return ControlLoop(
        board=board,
        controller=MotionController(path, config),
        clock=clock,
        log=log,
        config=config,
        path=path,
        options=LoopOptions.from_config(config, duration_s=duration_s, truth_every=0),
    ).run()


def lockstep_run(
    rate_hz: float, duration_s: float, log_file: Path | None
) -> tuple[LoopResult, float, int]:
    """A lockstep run of the square; (result, wall s, records written: 0 without a log)."""
    config = load_config(None, [f"loop.rate_hz={rate_hz}", f"board.baudrate={BAUD}"])
    name = f"bench{rate_hz:g}{'log' if log_file else ''}"
    records = 0
    with LockstepBoard(emulator_settings(config)).register(name) as lockstep:
        board = Board.open_serial(
            f"amrsim://{name}", board_settings(config), clock=LockstepLinkClock(lockstep.clock)
        )
        with board:
            board.configure()
            start, start_cpu = time.perf_counter(), time.process_time()
            if log_file is None:
                result = run_loop(board, lockstep.clock, config, duration_s, NullSink())
            else:
                with RunLogWriter(
                    log_file, config=config, path=square_path(), versions={}, threaded=True
                ) as writer:
                    result = run_loop(board, lockstep.clock, config, duration_s, writer)
                records = writer.written
            wall = time.perf_counter() - start
            LAST_CPU_S[0] = time.process_time() - start_cpu
    return result, wall, records


LAST_CPU_S = [0.0]
"""CPU seconds (both threads) of the last ``lockstep_run``."""


def logging_overhead(seconds: float = 20.0, repeat: int = 3) -> dict[str, float]:
    """Host time per cycle of a lockstep run at 100 Hz with the threaded ``RunLogWriter`` and
    with ``NullSink``, the two taking turns ``repeat`` times (best of each; the machine is
    shared); ``overhead_us`` their difference, ``cpu_overhead_us`` that of the CPU time of both
    threads (the writer's own work, without the wait for the GIL), ``records`` the records per
    cycle."""
    best_null = best_log = cpu_null = cpu_log = math.inf
    records = 0.0
    with tempfile.TemporaryDirectory() as tmp:
        for i in range(repeat):
            result, wall, _ = lockstep_run(100, seconds, None)
            best_null = min(best_null, wall / result.timing.cycles)
            cpu_null = min(cpu_null, LAST_CPU_S[0] / result.timing.cycles)
            result, wall, written = lockstep_run(100, seconds, Path(tmp) / f"bench{i}.mcap")
            best_log = min(best_log, wall / result.timing.cycles)
            cpu_log = min(cpu_log, LAST_CPU_S[0] / result.timing.cycles)
            records = written / result.timing.cycles
    return {
        "null_us": best_null * 1e6,
        "log_us": best_log * 1e6,
        "overhead_us": (best_log - best_null) * 1e6,
        "cpu_overhead_us": (cpu_log - cpu_null) * 1e6,
        "records": records,
    }


def control_step_line(figures: Figures) -> None:
    """bench/controller.py's figures: MotionController.step (both modes) and Tracker.step as
    multiples of the plain implementation, on the 3.2 path."""
    us = step_costs(ROOT / "config" / "paths" / "paper_3_2.toml", [], 5)
    plain = us["plain"]
    print(
        f"Control step on the 3.2 path (bench/controller.py), plain implementation {plain:.2f} us"
    )
    for name, key in (("MotionController.step, lookahead", "lookahead"),
                      ("MotionController.step, scale", "scale"), ("Tracker.step", "tracker")):
        print(f"  {name:<33} {us[key]:6.2f} us = {us[key] / plain:.2f}x")
    figures.add(
        "MotionController.step (tracker + limits + wheel speeds)",
        f"{us['lookahead'] / plain:.1f}x the plain implementation in lookahead mode, "
        f"{us['scale'] / plain:.1f}x in scale mode ({plain:.2f} us); "
        f"Tracker.step alone {us['tracker'] / plain:.2f}x",
    )


def logging_line(figures: Figures, seconds: float = 20.0) -> None:
    log = logging_overhead(seconds)
    print(f"Logging overhead (lockstep, 100 Hz, {seconds:g} s, threaded RunLogWriter vs a null "
          "sink, best of 3 each, taking turns)")
    per_record = log["overhead_us"] / log["records"]
    print(
        f"  {log['null_us']:.0f} us/cycle without log, {log['log_us']:.0f} us/cycle with log: "
        f"{log['overhead_us']:.0f} us per cycle ({log['records']:.1f} records, "
        f"{per_record:.1f} us per record; target <= 50 us per cycle); CPU of both threads: "
        f"{log['cpu_overhead_us']:.0f} us per cycle more"
    )
    figures.add(
        "logging, bench/loop.py",
        f"{log['overhead_us']:.0f} us per cycle for {log['records']:.1f} records "
        f"(about {per_record:.0f} us per record)",
    )


def pty_run(emulator: EmbeddedEmulator, rate_hz: float, duration_s: float) -> LoopResult:
    config = load_config(None, [f"loop.rate_hz={rate_hz}"])
    with Board.open_serial(emulator.port, board_settings(config)) as board:
        board.configure()
        with realtime_tuning(True):  # as `amr-hil run` does in real time
            return run_loop(board, WallClock(), config, duration_s, NullSink())


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--sweep-s", type=float, default=5.0, help="seconds per pty sweep rate")
    parser.add_argument("--jitter-s", type=float, default=60.0, help="seconds per jitter run")
    parser.add_argument("--lockstep-s", type=float, default=10.0, help="virtual s per rate")
    args = parser.parse_args()

    config = load_config()
    print(reference_line())
    size, bound = link_bound_hz(config)
    print(f"CYCLE exchange: {size} bytes; at {BAUD} baud (8N1) the wire allows {bound:.0f} Hz")
    print()

    print(f"Lockstep at {BAUD} baud (modelled wire delay), {args.lockstep_s:g} s virtual per rate")
    best = None
    for rate in RATES_LOCKSTEP:
        result, wall, _ = lockstep_run(rate, args.lockstep_s, None)
        t = result.timing
        print(
            f"  {rate:5d} Hz: misses {t.deadline_misses:4d}, round trip (virtual) "
            f"{t.round_trip.p50 * 1e3:.3f} ms, host {wall / max(t.cycles, 1) * 1e6:6.0f} us/cycle"
            f" = {t.cycles / wall:6.0f} cycles/s, real-time factor {result.t_s / wall:5.1f}"
        )
        if t.deadline_misses == 0:
            best = rate
    print(f"  highest rate without a deadline miss: {best} Hz (wire bound {bound:.0f} Hz)")
    print()

    emulator = EmbeddedEmulator(None, [])
    try:
        print(f"pty emulator in real time (baud rate ignored by ptys), {args.sweep_s:g} s per rate")
        best = None
        for rate in RATES_PTY:
            result = pty_run(emulator, rate, args.sweep_s)
            t = result.timing
            print(
                f"  {rate:5d} Hz: misses {t.deadline_misses:4d}, jitter {t.jitter.ms()}, "
                f"round trip p50 {t.round_trip_wall.p50 * 1e3:.3f} ms ({result.stop.reason.label})"
            )
            if t.deadline_misses == 0 and (best is None or rate > best):
                best = rate
        print(
            f"  highest rate without a deadline miss: {best} Hz (115200-baud wire: {bound:.0f} Hz)"
        )
        print()
        for rate in (100, 500):
            print(f"Jitter at {rate} Hz over the pty, {args.jitter_s:g} s")
            result = pty_run(emulator, rate, args.jitter_s)
            print(f"  ended: {result.stop.message}")
            for line in result.timing.lines():
                print(f"  {line}")
    finally:
        emulator.stop()
    print()

    figures = Figures("issue 15's table, this script's rows")
    control_step_line(figures)
    print()
    logging_line(figures)
    print()
    figures.print()
    print(reference_line())
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
