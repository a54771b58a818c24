"""Differential harness: the Python and the C board firmware fed the same seeded random streams.

Each firmware has its own ``EmulatedWorld``; both get the same serial bytes and CAN frames at the
same times, the same world samples and the same stuck-busy faults. After every event their
replies must be byte-identical, and so must their counters, flags, watchdog state, pending bytes
and next event; every ``CHIP_EVERY`` events (and at the end) the chip models' whole state too.

The streams (``StreamGenerator``): valid requests with random values to every target, then
mutated: bad CRC (a flipped bit anywhere), wrong LEN, truncated frames, oversized LEN, reply-bit
frames, garbage between frames (with false SYNCs), reads split at random points and spread over
time (past the 20 ms frame timeout now and then), short watchdog periods and time jumps past
them (expiries and stop sequences), BOARD_RESET and chip RESET, CAN segments (lost, late,
foreign identifiers). Used by tests/test_firmware_diff.py and bench/firmware_diff.py.
"""

from __future__ import annotations

import dataclasses
import random
from collections import Counter
from collections.abc import Callable
from dataclasses import dataclass, field

from amr_hil.config import Config, EmulatorConfig
from amr_hil.settings import emulator_settings
from amr_hil_drivers.can_mapping import can_frames
from amr_hil_drivers.codes import BoardOp
from amr_hil_drivers.framing import MAX_PAYLOAD, SYNC, Frame, FrameDecoder, encode_frame
from amr_hil_drivers.lm629 import RDSTAT_OP, Command
from amr_hil_drivers.messages import chip_request_length
from amr_hil_firmware_sim.c_firmware import CBoardFirmware
from amr_hil_firmware_sim.firmware import BoardFirmware
from amr_hil_firmware_sim.world import EmulatedWorld

CHIP_EVERY = 50
_CHIP_OPS = [int(c) for c in Command] + [RDSTAT_OP]
_BAD_CHIP_OPS = [0x0E, 0x10, 0x19, 0x22, 0x7F, 0x81, 0xFF]
_LTRJ_WORDS = [0x1808, 0x0808, 0x1828, 0x0828, 0x0C00, 0x0900, 0x0A00, 0x0002, 0x0022, 0x002A]


class Mismatch(AssertionError):
    """The two firmwares disagreed; the message says where, with the recent events."""


@dataclass
class DiffReport:
    frames: int = 0
    events: int = 0
    reply_bytes: int = 0
    results: Counter[int] = field(default_factory=Counter)
    can_frames: int = 0
    watchdog_trips: int = 0
    chip_checks: int = 0


def _reply_results(data: bytes, into: Counter[int]) -> None:
    for frame in FrameDecoder().feed(data, 0.0):
        if frame.payload:
            into[frame.payload[0]] += 1


class Twin:
    """The two firmwares side by side (see the module docstring)."""

    def __init__(self, config: Config) -> None:
        settings = emulator_settings(config)
        self.worlds = (EmulatedWorld(settings), EmulatedWorld(settings))
        self.python = BoardFirmware(self.worlds[0], settings)
        self.c = CBoardFirmware(self.worlds[1], settings)
        self.history: list[tuple[object, ...]] = []
        self.watchdog_trips = 0
        self._trips_seen = 0

    def close(self) -> None:
        self.c.close()

    def _fail(self, what: str) -> None:
        recent = "\n  ".join(_describe(event) for event in self.history[-12:])
        raise Mismatch(f"{what}\nlast events:\n  {recent}")

    def _same(self, what: str, a: object, b: object) -> None:
        if a != b:
            self._fail(f"{what} differ: python {a!r} vs c {b!r}")

    def note(self, *event: object) -> None:
        self.history.append(event)
        if len(self.history) > 64:
            del self.history[:32]

    def receive(self, data: bytes, now_s: float) -> bytes:
        self.note("receive", now_s, data)
        a = self.python.receive(data, now_s)
        b = self.c.receive(data, now_s)
        if a != b:
            self._same("serial replies", a.hex(" "), b.hex(" "))
        self.check_board()
        return a

    def tick(self, now_s: float) -> bytes:
        self.note("tick", now_s)
        a = self.python.tick(now_s)
        b = self.c.tick(now_s)
        if a != b:
            self._same("tick replies", a.hex(" "), b.hex(" "))
        self.check_board()
        return a

    def can(self, arbitration_id: int, data: bytes, now_s: float) -> list[tuple[int, bytes]]:
        self.note("can", now_s, arbitration_id, data)
        a = self.python.receive_can(arbitration_id, data, now_s)
        b = self.c.receive_can(arbitration_id, data, now_s)
        self._same("CAN replies", a, b)
        self.check_board()
        return a

    def advance(self, samples: int) -> None:
        self.note("advance", samples)
        for world in self.worlds:
            world.advance(samples)

    def stuck(self, axis: int, on: bool) -> None:
        self.note("stuck", axis, on)
        for world in self.worlds:
            world.chips[axis].stuck_busy = on

    def check_board(self) -> None:
        a, b = self.python, self.c
        self._same("stats", a.stats, b.stats)
        self._same("flags", a.flags, b.flags)
        self._same("watchdog", (a.watchdog, a.watchdog_ms), (b.watchdog, b.watchdog_ms))
        self._same("pending", a.pending, b.pending)
        self._same("next event", a.next_event_s(), b.next_event_s())
        trips = a.stats.watchdog_trips  # since power-on or BOARD_RESET
        self.watchdog_trips += trips - self._trips_seen if trips >= self._trips_seen else trips
        self._trips_seen = trips

    def check_chips(self) -> None:
        for axis in (0, 1):
            self._same(
                f"axis {axis} chip state",
                vars(self.worlds[0].chips[axis]),
                vars(self.worlds[1].chips[axis]),
            )


def _describe(event: tuple[object, ...]) -> str:
    kind, *args = event
    if kind == "receive":
        now_s, data = args
        return f"t={now_s:.6f} receive {data.hex(' ')}"  # type: ignore[union-attr]
    if kind == "tick":
        return f"t={args[0]:.6f} tick"
    if kind == "can":
        now_s, arbitration_id, data = args
        return f"t={now_s:.6f} CAN 0x{arbitration_id:03X} {data.hex(' ')}"  # type: ignore[union-attr]
    if kind == "advance":
        return f"world advanced {args[0]} samples"
    return f"axis {args[0]} stuck busy: {args[1]}"


class StreamGenerator:
    """Seeded random requests and their mutations (see the module docstring)."""

    def __init__(self, rng: random.Random) -> None:
        self.rng = rng

    def _u(self, bits: int) -> int:
        return self.rng.getrandbits(bits)

    def chip_payload(self, op: int) -> bytes:
        rng = self.rng
        if op == Command.LTRJ:
            word = rng.choice(_LTRJ_WORDS) if rng.random() < 0.8 else self._u(16)
            values = b""
            for bit, big in ((0x20, 0x400), (0x08, 0x40000), (0x02, 0x100000)):
                if word & bit:
                    value = rng.randrange(1, big) if rng.random() < 0.9 else self._u(32)
                    values += value.to_bytes(4, "big")
            return word.to_bytes(2, "big") + values
        if op == Command.LFIL:
            word = rng.choice((0x000F, 0x010F, 0x0008, 0x0003))
            if rng.random() < 0.2:
                word = self._u(16)
            count = (word & 0x0F).bit_count()
            coefficients = b"".join(rng.randrange(0x900).to_bytes(2, "big") for _ in range(count))
            return word.to_bytes(2, "big") + coefficients
        length = chip_request_length(op, b"") or 0
        if op in (Command.LPES, Command.LPEI) and rng.random() < 0.9:
            return rng.randrange(0, 0x7FFF).to_bytes(2, "big")
        if op == Command.RSTI and rng.random() < 0.7:
            return b"\x00\x00"
        return bytes(self._u(8) for _ in range(length))

    def request(self) -> Frame:
        rng = self.rng
        seq = self._u(8)
        roll = rng.random()
        if roll < 0.30:  # CYCLE, the fast path
            limit = 0x3FFFFFFF if rng.random() < 0.05 else 0x60000
            words = [rng.randrange(-limit, limit + 1) for _ in range(2)]
            if rng.random() < 0.03:
                words[rng.randrange(2)] = rng.choice((0x40000000, -0x40000000, 0x7FFFFFFF))
            payload = b"".join(w.to_bytes(4, "big", signed=True) for w in words)
            return Frame(seq, 0, BoardOp.CYCLE, payload)
        if roll < 0.55:
            op = rng.choice(list(BoardOp))
            if op == BoardOp.BOARD_RESET and rng.random() < 0.8:
                op = BoardOp.PING
            if op == BoardOp.SET_WATCHDOG:
                ms = rng.choice((0, 3, 5, 8, 12, 20, 50, 200))
                payload = (ms if rng.random() < 0.9 else self._u(16)).to_bytes(2, "big")
            elif op == BoardOp.CLEAR_FLAGS:
                payload = bytes((rng.choice((0x01, 0x02, 0x03, 0xFF, self._u(8))),))
            elif op == BoardOp.CYCLE:
                payload = bytes(8)
            else:
                payload = b""
            if rng.random() < 0.03:
                op = rng.choice((0x00, 0x09, 0x42, 0x80, 0xFF))
            return Frame(seq, 0, int(op), payload)
        axis_addr = rng.choice((1, 2))
        op = rng.choice(_CHIP_OPS) if rng.random() < 0.95 else rng.choice(_BAD_CHIP_OPS)
        payload = self.chip_payload(op) if op in _CHIP_OPS else b""
        return Frame(seq, axis_addr, op, payload)

    def mutate_frame(self, frame: Frame) -> bytes:
        """The wire bytes of ``frame``, sometimes damaged."""
        rng = self.rng
        roll = rng.random()
        if roll < 0.02:
            frame = dataclasses.replace(frame, addr=rng.choice((0x03, 0x0F, 0x11, 0x40, 0x81)))
        elif roll < 0.05:
            extra = rng.choice((-1, 1, 2))
            payload = frame.payload[:-1] if extra < 0 else frame.payload + bytes(extra)
            frame = dataclasses.replace(frame, payload=payload[: MAX_PAYLOAD])
        wire = bytearray(encode_frame(frame))
        roll = rng.random()
        if roll < 0.06:  # a flipped bit: bad CRC, LEN, SYNC ...
            where = rng.randrange(len(wire))
            wire[where] ^= 1 << rng.randrange(8)
        elif roll < 0.09:  # truncated
            del wire[rng.randrange(1, len(wire)) :]
        elif roll < 0.11:  # a byte replaced by a false SYNC
            wire[rng.randrange(1, len(wire))] = SYNC
        elif roll < 0.12:  # oversized LEN
            wire[1] = rng.randrange(65, 256)
        return bytes(wire)

    def garbage(self) -> bytes:
        rng = self.rng
        n = rng.choice((1, 1, 2, 3, 5, 9, 30))
        return bytes(
            rng.choice((SYNC, 0x00, 0x02, 0x41, 0xFF, self._u(8))) for _ in range(n)
        )


def run_streams(
    seed: int,
    frames: int,
    config: Config | None = None,
    progress: Callable[[DiffReport], None] | None = None,
) -> DiffReport:
    """Feed ``frames`` request frames (serial and CAN, mutated or not) to both firmwares; raises
    ``Mismatch`` at the first difference. Returns what was exercised."""
    config = config or Config(emulator=EmulatorConfig(firmware="c"))
    rng = random.Random(seed)
    gen = StreamGenerator(rng)
    twin = Twin(config)
    report = DiffReport()
    now = 0.0
    try:
        while report.frames < frames:
            report.events += 1
            roll = rng.random()
            if roll < 0.10:
                report.frames += _can_burst(twin, gen, rng, now)
                report.can_frames += 1
            else:
                stream = bytearray()
                for _ in range(rng.choice((1, 1, 1, 2, 3))):
                    if rng.random() < 0.15:
                        stream += gen.garbage()
                    stream += gen.mutate_frame(gen.request())
                    report.frames += 1
                if rng.random() < 0.1:
                    stream += gen.garbage()
                now = _deliver(twin, rng, bytes(stream), now, report)
            now = _pass_time(twin, rng, now)
            if rng.random() < 0.2:
                twin.advance(rng.randrange(1, 6))
            for axis in (0, 1):  # a stuck chip now and then, for a few events
                stuck = twin.worlds[0].chips[axis].stuck_busy
                if rng.random() < (0.2 if stuck else 0.002):
                    twin.stuck(axis, not stuck)
            if report.events % CHIP_EVERY == 0:
                twin.check_chips()
                report.chip_checks += 1
                if progress is not None:
                    progress(report)
        twin.check_chips()
        report.chip_checks += 1
        report.watchdog_trips = twin.watchdog_trips
        return report
    finally:
        twin.close()


def _deliver(
    twin: Twin, rng: random.Random, stream: bytes, now: float, report: DiffReport
) -> float:
    """One stream: whole, or split at random points over time (a gap past the frame timeout
    now and then)."""
    cuts = sorted(rng.sample(range(1, len(stream)), min(len(stream) - 1, rng.choice((0, 0, 1, 3)))))
    pieces = [stream[a:b] for a, b in zip([0, *cuts], [*cuts, len(stream)], strict=True)]
    for piece in pieces:
        out = twin.receive(piece, now)
        report.reply_bytes += len(out)
        _reply_results(out, report.results)
        now += rng.choice((0.0, 1e-6, 5e-5, 1e-3)) if rng.random() < 0.97 else 0.021
    return now


def _can_burst(twin: Twin, gen: StreamGenerator, rng: random.Random, now: float) -> int:
    frame = gen.request()
    if rng.random() < 0.05:
        twin.can(rng.choice((0x050, 0x123, 0x2FF, 0x600, 0x7FF)), b"\x10", now)
        return 1
    pieces = can_frames(frame)
    if rng.random() < 0.1 and len(pieces) > 1:
        del pieces[rng.randrange(len(pieces))]
    for piece in pieces:
        twin.can(piece.arbitration_id, piece.data, now)
        now += 2e-4 if rng.random() < 0.95 else 0.025
    return 1


def _pass_time(twin: Twin, rng: random.Random, now: float) -> float:
    roll = rng.random()
    if roll < 0.05:
        due = twin.python.next_event_s()
        if due is not None and due >= now:
            now = due  # exactly at the watchdog deadline or a stop poll
        twin.tick(now)
    elif roll < 0.08:
        now += rng.uniform(0.005, 0.08)  # long enough for short watchdogs to expire
        twin.tick(now)
    elif roll < 0.2:
        now += rng.uniform(0, 2e-3)
        twin.tick(now)
    else:
        now += rng.choice((1e-5, 1e-4, 5e-4, 2e-3))
    return now
