"""The AVR board firmware in simavr: CPU cycles per CYCLE frame, round trips, the cycle rate.

The ATmega2560 image that ``make firmware`` builds runs in simavr at 16 MHz with both LM629s
modelled at its pins (firmware/ports/avr/sim, ``amr_hil_firmware_sim.simavr_board``). After the
host driver's ``configure()`` over the simulated wire, CYCLE requests (0.5 m/s on both wheels)
go back to back, stop-and-wait, for each baud rate and chip busy time:

- CPU cycles per frame: the firmware's work marker (PB7 high from the first byte a poll takes
  to the end of that poll), with zero busy time; cycles with interrupts masked (the UART and
  timer handlers) are counted apart.
- round trip: the request's first start bit to the reply's last stop bit. The host sends at
  the nominal rate (an adapter making exactly 115,200 or 1,000,000 baud); the board sends at
  its own (117,647 baud for 115,200: docs/firmware.md).
- highest cycle rate: frames per second of simulated time when each request leaves the moment
  the previous reply has arrived (host and adapter latency excluded).
- wire-only limit: bench/protocol.py's figure, the same frames at 10 bits a byte with nothing
  else in the way.

Also: flash and static RAM from avr-size, the deepest stack seen, the USART settings, and the
shortest bus intervals measured on the pins against the LM629's AC table.

Run: ``.venv/bin/python bench/firmware.py [--frames N]`` (needs gcc-avr, avr-libc, simavr,
libsimavr-dev).
"""

from __future__ import annotations

import argparse
import dataclasses
import importlib.util
import re
import subprocess
import sys
from pathlib import Path
from typing import Any

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from amr_hil.config import Config
from amr_hil.settings import board_settings
from amr_hil_drivers.board import Board
from amr_hil_drivers.codes import BoardOp
from amr_hil_drivers.framing import Frame, encode_frame
from amr_hil_drivers.messages import (
    CycleRequest,
    EncodersReply,
    decode_reply,
    encode_request,
    reply_frame,
)
from amr_hil_firmware_sim.simavr_board import (
    PORT_DIR,
    FirmwarePaths,
    SimavrBoard,
    build_firmware,
    missing_tools,
)

ROOT = Path(__file__).resolve().parent.parent
BAUD_RATES = (115_200, 1_000_000)
BUSY_US = (0, 20, 100)


def _load(name: str, path: Path) -> Any:
    """A script loaded as a module by its path (bench/protocol.py, firmware/ports/avr/baud.py)."""
    spec = importlib.util.spec_from_file_location(name, path)
    assert spec is not None and spec.loader is not None
    module = importlib.util.module_from_spec(spec)
    sys.modules[name] = module
    spec.loader.exec_module(module)
    return module


def _size() -> str:
    out = subprocess.run(["make", "-s", "-C", str(PORT_DIR), "size"], capture_output=True,
                         text=True, check=True).stdout  # fmt: skip
    match = re.search(r"flash \d+ of \d+ bytes, static RAM \d+ of \d+ bytes", out)
    return match.group(0) if match else out.strip()


def _cycle_request(seq: int) -> bytes:
    settings = board_settings(Config())
    word = settings.units.velocity_word(0.5)
    axes = settings.wheels.to_axes(word, word)
    return encode_request(CycleRequest(*axes), seq & 0xFF)


def measure(paths: FirmwarePaths, baud: int, busy_us: int, frames: int) -> dict[str, float]:
    """Configure, then ``frames`` CYCLE exchanges back to back; means and the sustained rate."""
    with SimavrBoard(paths, jumper_115200=baud == 115_200).register("bench") as board:
        for axis in (0, 1):
            board.chip(axis).busy_ns = busy_us * 1000
        settings = dataclasses.replace(board_settings(Config()), baudrate=baud)
        with Board.open_serial("simavr://bench", settings, clock=board.now_s) as host:
            host.configure()
            board.host_discard()
            board.clear_counters()
            busy_before = sum(board.chip(a).status_reads_busy for a in (0, 1))
            start = board.cycle
            round_trips = []
            latencies = []
            for k in range(frames):
                exchange = board.exchange(_cycle_request(k), host_baud=baud)
                reply = decode_reply(exchange.frames[0])
                assert isinstance(reply, EncodersReply), reply
                assert exchange.round_trip_s is not None and exchange.reply_start_cycle
                round_trips.append(exchange.round_trip_s)
                latencies.append(exchange.reply_start_cycle - exchange.request_end_cycle)
            elapsed_s = (board.cycle - start) / board.frequency_hz
            counters = board.counters()
            busy_reads = sum(board.chip(a).status_reads_busy for a in (0, 1)) - busy_before
        return {
            "latency_cycles": sum(latencies) / frames,
            "round_trip_us": 1e6 * sum(round_trips) / frames,
            "max_round_trip_us": 1e6 * max(round_trips),
            "rate_hz": frames / elapsed_s,
            "marker_cycles": counters.marker_cycles / frames,
            "masked_cycles": counters.masked_cycles / frames,
            "violations": counters.total_violations,
            "stack_bytes": counters.stack_bytes,
            "busy_reads": busy_reads / frames,
            "ubrr_u2x": board.uart_setting,
        }


def byte_cost(paths: FirmwarePaths, count: int = 100) -> float:
    """Marker cycles per byte that is no frame (0x00), each arriving alone, 1 ms apart."""
    with SimavrBoard(paths) as board:
        board.exchange(_cycle_request(0))  # the watchdog runs from the first request on
        board.clear_counters()
        for _ in range(count):
            board.send(b"\x00")
            board.run_for(0.001)
        return board.counters().marker_cycles / count


def bus_margins(paths: FirmwarePaths) -> list[tuple[str, int, int]]:
    """(rule, required cycles, shortest seen) over configure() and a few CYCLEs, 20 us busy."""
    with SimavrBoard(paths).register("bench-bus") as board:
        with Board.open_serial(
            "simavr://bench-bus", board_settings(Config()), clock=board.now_s
        ) as host:
            host.configure()
            for _ in range(5):
                host.cycle(0.5, 0.5)
        counters = board.counters()
    return [
        (rule, counters.required_cycles[rule], seen)
        for rule, seen in counters.min_interval_cycles.items()
        if seen is not None
    ]


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--frames", type=int, default=50, help="CYCLE frames per setting")
    args = parser.parse_args(argv)
    reason = missing_tools()
    if reason:
        print(f"bench/firmware.py: needs the AVR tool chain and simavr, missing: {reason}")
        return 2
    paths = build_firmware()
    protocol = _load("bench_protocol", ROOT / "bench" / "protocol.py")
    baud = _load("avr_baud", PORT_DIR / "baud.py")
    wire_bytes = len(_cycle_request(0)) + len(
        encode_frame(reply_frame(Frame(0, 0, BoardOp.CYCLE),
                                     EncodersReply(0, 0, 0, 0, 0, 0)))
    )  # fmt: skip

    print("ATmega2560 board firmware in simavr, 16 MHz, two LM629 models at the pins")
    print(f"  {_size()} (avr-size)")
    for rate in (1_000_000, 115_200):
        s = baud.choose(baud.F_CPU_HZ, rate)
        print(
            f"  USART0 for {rate:>9,} baud: U2X0={s.u2x} UBRR0={s.ubrr} -> "
            f"{s.actual_baud:,.1f} baud ({100 * s.error:+.2f} %)"
        )
    print()
    results = {(b, u): measure(paths, b, u, args.frames) for b in BAUD_RATES for u in BUSY_US}
    print("CYCLE frame in the firmware (zero busy time)")
    for rate in BAUD_RATES:
        r = results[(rate, 0)]
        print(
            f"  {rate:>9,} baud: {r['marker_cycles']:,.0f} CPU cycles per frame with PB7 high "
            f"({r['marker_cycles'] / 16:,.1f} us: taking the bytes in, bus work, encoding), "
            f"{r['masked_cycles']:,.0f} with interrupts masked; last request byte to first "
            f"reply byte {r['latency_cycles']:,.0f} cycles ({r['latency_cycles'] / 16:,.1f} us)"
        )
    cost = byte_cost(paths)
    print(f"  one received byte alone: {cost:,.0f} cycles with PB7 high "
          f"(a byte lasts 160 cycles at 1,000,000 baud, 1,360 at 117,647)")  # fmt: skip
    print(f"  deepest stack seen: {max(r['stack_bytes'] for r in results.values())} bytes")
    print()
    print(f"Round trip, CYCLE request + reply ({wire_bytes} bytes), {args.frames} frames each")
    print("  baud        busy   round trip (max)          highest rate  wire-only limit")
    for (rate, busy), r in results.items():
        wire_s = wire_bytes * protocol.SERIAL_BITS_PER_BYTE / rate
        print(
            f"  {rate:>9,}  {busy:>3} us  {r['round_trip_us']:7.1f} us "
            f"({r['max_round_trip_us']:7.1f})  {r['rate_hz']:8.1f} Hz   {1 / wire_s:7.1f} Hz "
            f"({wire_s * 1e6:.1f} us)"
        )
    for busy in BUSY_US[1:]:
        reads = results[(1_000_000, busy)]["busy_reads"]
        print(f"  status reads that found a chip busy, per frame at {busy} us: {reads:.0f}")
    violations = sum(r["violations"] for r in results.values())
    print(f"  bus timing violations over all runs: {violations}")
    print()
    print("Shortest bus intervals on the pins (configure() + CYCLEs; 62.5 ns a cycle)")
    for rule, required, seen in bus_margins(paths):
        print(f"  {rule:<16} required {required} cycles ({required * 62.5:5.1f} ns), "
              f"shortest {seen} ({seen * 62.5:6.1f} ns)")  # fmt: skip
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
