"""Emulator benchmarks: lockstep real-time factor, and the real-time mode's sample-clock drift.

Lockstep (one core, one thread): first ``amr-hil run --lockstep`` on the section 3.2 path end to
end (in this process: controller, limits, protocol frames, link model, chips, motors, odometry
and the MCAP log); then both axes configured and driven at 0.3 m/s with the DME60 motor model,
the world alone (chips + motors + robot, sample by sample) in the compiled loop
(``firmware_sim/fastworld.py``) and in the Python reference models, then the whole stack the
loop uses, ``amr_hil_drivers.board.Board`` at 100 Hz over ``amrsim://`` and over the ``amrsim``
CAN interface, with the modelled link delay. Real-time factor = virtual seconds / CPU seconds
of this process (wall seconds after it). Then the control step (bench/controller.py) and the
logging overhead (bench/loop.py). The machine-speed reference (``bench/machine.py``, a fixed
pure-Python loop) is printed first and last, and at the end issue 15's table: each of its
figures beside the reference measured right after it, so figures from different or busy
machines can be compared.

Real time: the pty server (``amr_hil_firmware_sim.pty_server``) in a thread, a host cycling at 100
Hz
over the real pty with ``Board``. Drift is reported two ways: samples the server ran against
elapsed monotonic time / T (its own lock), and the board's timestamps against the host's
monotonic clock (the exchanges with the smallest round trip at start and end).

Run: ``.venv/bin/python bench/emulator.py [--lockstep-s 20] [--drift-s 20]``
"""

from __future__ import annotations

import argparse
import contextlib
import io
import os
import tempfile
import time
from pathlib import Path

# One OpenBLAS thread, as `amr-hil run` and `emulate` set (amr_hil.cli.SINGLE_BLAS_THREAD).
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

from loop import control_step_line, logging_line
from machine import Figures, reference_line

from amr_hil.cli import main as amr_hil_main
from amr_hil.config import Config
from amr_hil.settings import board_settings, emulator_settings, wheel_units
from amr_hil_drivers.board import Board
from amr_hil_drivers.clock import LockstepLinkClock
from amr_hil_drivers.lm629 import Command, Filter, encode_lfil, encode_lpes, encode_ltrj
from amr_hil_drivers.lm629 import velocity_trajectory as vtraj
from amr_hil_firmware_sim.lockstep import LockstepBoard
from amr_hil_firmware_sim.pty_server import RealTimeBoard, serving_in_thread
from amr_hil_firmware_sim.world import EmulatedWorld

LOOP_HZ = 100.0


def run_lockstep_rtf() -> tuple[float, float, float]:
    """``amr-hil run --lockstep`` of the 3.2 path in this process; (robot s, CPU s, wall s)."""
    with tempfile.TemporaryDirectory() as tmp:
        out = io.StringIO()
        start_wall, start_cpu = time.perf_counter(), time.process_time()
        with contextlib.redirect_stdout(out):
            status = amr_hil_main(["run", "--lockstep", "--log", str(Path(tmp) / "run.mcap")])
        wall, cpu = time.perf_counter() - start_wall, time.process_time() - start_cpu
    assert status == 0, out.getvalue()
    robot_s = float(out.getvalue().split(" s run time")[0].rsplit(", ", 1)[1])
    return robot_s, cpu, wall


def world_rtf(config: Config, seconds: float, fast: bool = True) -> tuple[float, float]:
    """Chips, motors and robot alone, both axes moving at 0.3 m/s; (per CPU s, per wall s)."""
    world = EmulatedWorld(emulator_settings(config), fast=fast)
    units = wheel_units(config)
    lm = config.lm629
    lfil = encode_lfil(Filter(lm.derivative_interval, kp=lm.kp, ki=lm.ki, kd=lm.kd, il=lm.il))
    accel = units.acceleration_word(config.limits.wheel_accel_max)
    for chip, sign in zip(world.chips, (1, -1), strict=True):
        chip.command(Command.LFIL, lfil)
        chip.command(Command.UDF)
        chip.command(Command.LPES, encode_lpes(lm.position_error_limit))
        chip.command(Command.LTRJ, encode_ltrj(vtraj(sign * units.velocity_word(0.3), accel)))
        chip.command(Command.STT)
    samples = round(seconds / world.sample_period_s)
    start_wall, start_cpu = time.perf_counter(), time.process_time()
    world.advance(samples)
    wall, cpu = time.perf_counter() - start_wall, time.process_time() - start_cpu
    assert abs(world.encoder_counts(0)) > 1000, "the wheels did not move"
    virtual = samples * world.sample_period_s
    return virtual / cpu, virtual / wall


def board_rtf(config: Config, seconds: float, over_can: bool) -> tuple[float, float, float]:
    """Board.cycle at 100 Hz on a lockstep board; (per CPU s, per wall s, CPU us per cycle)."""
    name = f"bench-{'can' if over_can else 'serial'}"
    with LockstepBoard(emulator_settings(config)).register(name) as lockstep:
        clock = lockstep.clock
        link_clock = LockstepLinkClock(clock)
        if over_can:
            board = Board.open_can("amrsim", name, board_settings(config), clock=link_clock)
        else:
            board = Board.open_serial(f"amrsim://{name}", board_settings(config), clock=link_clock)
        with board:
            board.configure()
            t0 = clock.now_s()
            t = t0
            cycles = 0
            start_wall, start_cpu = time.perf_counter(), time.process_time()
            while t < t0 + seconds:
                board.cycle(0.3, 0.3)
                cycles += 1
                t += 1.0 / LOOP_HZ
                clock.sleep_until(t)
            wall, cpu = time.perf_counter() - start_wall, time.process_time() - start_cpu
            virtual = clock.now_s() - t0
    return virtual / cpu, virtual / wall, cpu / cycles * 1e6


def _timestamp(board: Board, tries: int = 20) -> tuple[float, int]:
    """(host monotonic at the middle of the exchange, board time [us]) with the least RTT."""
    best: tuple[float, float, int] | None = None
    for _ in range(tries):
        before = time.monotonic()
        reading = board.read_encoders()
        after = time.monotonic()
        if best is None or after - before < best[0]:
            best = (after - before, 0.5 * (before + after), reading.board_time_us)
    assert best is not None
    return best[1], best[2]


def realtime_drift(config: Config, seconds: float) -> dict[str, float]:
    """Serve on a pty in a thread; cycle over it at 100 Hz for ``seconds``; measure drift."""
    server = RealTimeBoard(emulator_settings(config))
    settings = board_settings(config)
    with serving_in_thread(server) as path, Board.open_serial(path, settings) as board:
        board.configure()
        host0, board0 = _timestamp(board)
        deadline = time.monotonic()
        end = deadline + seconds
        while deadline < end:
            board.cycle(0.2, 0.2)
            deadline += 1.0 / LOOP_HZ
            time.sleep(max(0.0, deadline - time.monotonic()))
        host1, board1 = _timestamp(board)
        rtt_mean_s = board.stats.rtt_mean_s or 0.0
    elapsed = server.last_catch_up_s
    done = server.samples_done
    period = server.sample_period_s
    board_us = (board1 - board0) % (1 << 32)
    host_us = (host1 - host0) * 1e6
    return {
        "elapsed_s": elapsed,
        "samples_done": done,
        "samples_due": elapsed / period,
        "server_drift_samples": done - elapsed / period,
        "host_drift_us": board_us - host_us,
        "host_span_s": host_us / 1e6,
        "rtt_mean_ms": rtt_mean_s * 1e3,
        "period_us": period * 1e6,
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--lockstep-s", type=float, default=20.0, help="virtual seconds per run")
    parser.add_argument("--drift-s", type=float, default=20.0, help="real-time run length [s]")
    args = parser.parse_args()
    config = Config()
    print(reference_line())

    figures = Figures("issue 15's table")
    robot_s, cpu, wall = run_lockstep_rtf()
    print("amr-hil run --lockstep, section 3.2 path, end to end (MCAP log included):")
    print(
        f"  {robot_s:.2f} s robot time in {cpu:.2f} s CPU ({robot_s / cpu:.1f} x real time), "
        f"{wall:.2f} s wall ({robot_s / wall:.1f} x)"
    )
    figures.add(
        "amr-hil run --lockstep, 3.2 path",
        f"{wall:.2f} s wall for {robot_s:.2f} s of robot time ({robot_s / wall:.1f}x real time; "
        f"{robot_s / cpu:.1f}x per CPU s); target 100x",
    )
    print(f"lockstep, two axes with the DME60 model, {args.lockstep_s:g} s virtual each")
    print("  (real-time factor = virtual s / CPU s of this one thread; wall-clock figure after)")
    cpu_rtf, wall_rtf = world_rtf(config, args.lockstep_s)
    print(f"  world alone (chips+motors+robot):  {cpu_rtf:6.1f} x   (wall {wall_rtf:6.1f} x)")
    figures.add(
        "bench/emulator.py: world alone (two chips, two motors, robot)",
        f"{cpu_rtf:.0f}x per CPU s (wall {wall_rtf:.0f}x); target 500x",
    )
    ref_s = min(args.lockstep_s, 5.0)
    cpu_rtf, wall_rtf = world_rtf(config, ref_s, fast=False)
    print(
        f"  the same in the Python reference:  {cpu_rtf:6.1f} x   (wall {wall_rtf:6.1f} x; "
        f"{ref_s:g} s virtual)"
    )
    samples = int(1.0 / LOOP_HZ / wheel_units(config).sample_period_s)
    for over_can, label in ((False, "Board over amrsim:// at 100 Hz:   "),
                            (True, "Board over CAN amrsim at 100 Hz:  ")):
        cpu_rtf, wall_rtf, us = board_rtf(config, args.lockstep_s, over_can)
        print(
            f"  {label}{cpu_rtf:6.1f} x   (wall {wall_rtf:6.1f} x; {us:.0f} us CPU per cycle, "
            f"{samples} samples each)"
        )
        if not over_can:
            figures.add(
                "bench/emulator.py: Board over amrsim:// at 100 Hz",
                f"{cpu_rtf:.1f}x, {us:.0f} us of CPU per 10 ms cycle ({samples} chip samples "
                "per axis)",
            )
    control_step_line(figures)
    logging_line(figures)

    print(f"real time, pty server + Board at 100 Hz over the pty for {args.drift_s:g} s:")
    d = realtime_drift(config, args.drift_s)
    ppm_server = d["server_drift_samples"] / d["samples_due"] * 1e6
    ppm_host = d["host_drift_us"] / (d["host_span_s"] * 1e6) * 1e6
    print(
        f"  server: {d['samples_done']:.0f} samples run in {d['elapsed_s']:.6f} s monotonic "
        f"(due {d['samples_due']:.3f}): {d['server_drift_samples']:+.3f} samples "
        f"({ppm_server:+.3f} ppm; always within (-1, 0]: whole samples only)"
    )
    print(
        f"  host:   board clock vs host monotonic over {d['host_span_s']:.3f} s: "
        f"{d['host_drift_us']:+.0f} us = {d['host_drift_us'] / d['period_us']:+.2f} samples "
        f"({ppm_host:+.1f} ppm; mean RTT {d['rtt_mean_ms']:.2f} ms)"
    )
    figures.print()
    print(reference_line())


if __name__ == "__main__":
    main()
