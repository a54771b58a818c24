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
5. Logging overhead per cycle: the same lockstep run with the real ``RunLogWriter`` (threaded,
   as in real-time runs) and with a sink that drops everything; the difference in host time per
   cycle.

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

from machine import reference_line  # bench/machine.py: the script's folder is on sys.path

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
) -> tuple[LoopResult, float]:
    config = load_config(None, [f"loop.rate_hz={rate_hz}", f"board.baudrate={BAUD}"])
    name = f"bench{rate_hz:g}{'log' if log_file else ''}"
    with LockstepBoard(emulator_settings(config)).register(name) as lockstep:
        board = Board.open_serial(
            f"amrsim://{name}", board_settings(config), clock=LockstepLinkClock(lockstep.clock)
        )
        with board:
            board.configure()
            start = time.perf_counter()
            if log_file is None:
                result = run_loop(board, lockstep.clock, config, duration_s, NullSink())
            else:
                with RunLogWriter(
                    log_file, config=config, path=square_path(), versions={}, threaded=True
                ) as writer:
                    result = run_loop(board, lockstep.clock, config, duration_s, writer)
            wall = time.perf_counter() - start
    return result, wall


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
        result, wall = lockstep_run(rate, args.lockstep_s, None)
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

    with tempfile.TemporaryDirectory() as tmp:
        _, wall_null = lockstep_run(100, 20.0, None)
        result, wall_log = lockstep_run(100, 20.0, Path(tmp) / "bench.mcap")
    cycles = result.timing.cycles
    print("Logging overhead (lockstep, 100 Hz, 20 s, threaded RunLogWriter vs a null sink)")
    print(
        f"  {wall_null / cycles * 1e6:.0f} us/cycle without log, {wall_log / cycles * 1e6:.0f} "
        f"us/cycle with log: {(wall_log - wall_null) / cycles * 1e6:.0f} us per cycle "
        "(8 to 9 records)"
    )
    print(reference_line())
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
