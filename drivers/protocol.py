"""The board protocol codec (docs/protocol.md): frames, CRC-16, board commands, CAN mapping.

Pure: bytes and values in, bytes and values out. No ports, threads or clocks; where a timeout
matters (``FrameDecoder``, ``CanReassembler``) the caller passes a monotonic timestamp in.

Host side: ``request_frame`` / ``encode_request`` build a request, ``FrameDecoder`` turns the
received bytes back into ``Frame`` objects, ``decode_reply`` types the reply. Board side (the
emulator): ``FrameDecoder``, ``decode_request``, ``reply_frame`` / ``encode_reply``.
"""

from __future__ import annotations

import binascii
import dataclasses
import functools
import struct
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass, field
from enum import IntEnum, IntFlag
from functools import reduce
from operator import or_
from typing import ClassVar, Self

from amr_hil_drivers.errors import ProtocolError
from amr_hil_drivers.lm629 import (
    DERIVATIVE_INTERVAL_MAX,
    DERIVATIVE_INTERVAL_SHIFT,
    RDSTAT_OP,
    SPECS,
    VELOCITY_MAX,
    Command,
    Direction,
    FilterControl,
    Lm629Error,
    Lm629LengthError,
    Lm629UnknownCommandError,
    TrajectoryControl,
    spec_for,
)
from amr_hil_drivers.lm629 import decode_request as decode_chip_request

PROTOCOL_VERSION = 1
SYNC = 0xA5
MAX_PAYLOAD = 64
HEADER_SIZE = 5  # SYNC, LEN, SEQ, ADDR, OP
CRC_SIZE = 2
OVERHEAD = HEADER_SIZE + CRC_SIZE
MAX_FRAME = OVERHEAD + MAX_PAYLOAD
REPLY_BIT = 0x80
TARGET_MASK = 0x0F
DEFAULT_FRAME_TIMEOUT_S = 0.02


# --- CRC-16/CCITT-FALSE (docs/protocol.md, "Integrity check") --------------------------------


def crc16(data: bytes | bytearray | memoryview, crc: int = 0xFFFF) -> int:
    """CRC-16/CCITT-FALSE: poly 0x1021, init 0xFFFF, unreflected, xorout 0; check 0x29B1.

    The standard library's ``binascii.crc_hqx`` is this CRC (CRC-CCITT, MSB first) with the
    initial value passed in; ``crc`` continues a running CRC over several pieces.
    """
    return binascii.crc_hqx(data, crc)


# --- codes (docs/protocol.md, "Addresses", "Board commands", "Replies") ------------------------


class Target(IntEnum):
    """ADDR bits 0-3."""

    BOARD = 0
    AXIS0 = 1
    AXIS1 = 2


class BoardOp(IntEnum):
    """Board command codes (ADDR target 0)."""

    PING = 0x01
    SET_WATCHDOG = 0x02
    READ_ENCODERS = 0x03
    CYCLE = 0x04
    BOARD_STATUS = 0x05
    BOARD_RESET = 0x06
    SIM_TRUTH = 0x07
    CLEAR_FLAGS = 0x08


class Result(IntEnum):
    """The RESULT byte that starts every reply payload."""

    OK = 0x00
    BAD_CRC = 0x01
    BAD_LENGTH = 0x02
    UNKNOWN = 0x03
    CHIP_COMMAND_ERROR = 0x04
    BUSY_TIMEOUT = 0x05
    BAD_VALUE = 0x06


RESULT_DESCRIPTIONS: dict[int, str] = {
    Result.OK: "ok",
    Result.BAD_CRC: "the board received the request with a bad CRC (check cabling, baud rate, "
    "ground; the host retries)",
    Result.BAD_LENGTH: "bad length: LEN does not fit the command (host and firmware disagree on "
    "the protocol; update one of them)",
    Result.UNKNOWN: "unknown command or address (the firmware does not implement it; check the "
    "firmware version with PING)",
    Result.CHIP_COMMAND_ERROR: "the LM629 flagged a command error (status bit 1): the command or "
    "its data were not accepted; reset the chip and configure again",
    Result.BUSY_TIMEOUT: "the LM629 busy bit did not clear: the chip is not responding (check its "
    "clock, power and reset line)",
    Result.BAD_VALUE: "a field is out of its documented range (e.g. a CYCLE velocity word beyond "
    "0x3FFFFFFF); fix the value sent",
}


class BoardFlag(IntFlag):
    """Board flags byte (docs/protocol.md, "Board flags")."""

    WATCHDOG_EXPIRED = 0x01
    RESET = 0x02
    SIMULATOR = 0x04


_FLAG_TEXT = {
    BoardFlag.WATCHDOG_EXPIRED: "watchdog expired",
    BoardFlag.RESET: "board was reset",
    BoardFlag.SIMULATOR: "simulator",
}


def describe_flags(flags: int) -> str:
    """The set bits of a board flags byte, e.g. ``"0x05 (watchdog expired, simulator)"``."""
    names = [text for bit, text in _FLAG_TEXT.items() if flags & bit]
    return f"0x{flags:02X} ({', '.join(names) if names else 'none'})"


class PingFlag(IntFlag):
    """PING reply flags byte."""

    SIMULATOR = 0x01


def board_addr() -> int:
    """ADDR of board commands."""
    return int(Target.BOARD)


def axis_addr(axis: int) -> int:
    """ADDR of the LM629 of ``axis`` (0 or 1)."""
    if axis not in (0, 1):
        raise ProtocolError(f"axis must be 0 or 1, got {axis!r}")
    return 1 + axis


def op_name(addr: int, op: int) -> str:
    """A readable name for (ADDR, OP), e.g. ``CYCLE`` or ``axis 1 LTRJ (0x1F)``."""
    target = addr & TARGET_MASK
    if target == Target.BOARD:
        try:
            return BoardOp(op).name
        except ValueError:
            return f"board op 0x{op:02X}"
    if target in (Target.AXIS0, Target.AXIS1):
        return f"axis {target - 1} {chip_op_name(op)}"
    return f"target {target} op 0x{op:02X}"


def chip_op_name(op: int) -> str:
    """The LM629 mnemonic of a chip OP, e.g. ``LTRJ (0x1F)``."""
    if op == RDSTAT_OP:
        return "RDSTAT (0x80)"
    try:
        return f"{Command(op).name} (0x{op:02X})"
    except ValueError:
        return f"chip op 0x{op:02X}"


def is_chip_op(op: int) -> bool:
    """True for an LM629 command code (DS Table 2: 0x00-0x0D, 0x1A-0x21) or RDSTAT (0x80)."""
    return op == RDSTAT_OP or op in Command._value2member_map_


# Bits of the LTRJ / LFIL control words that mean something (the enums' members, and LFIL's
# derivative interval code); the others do not change the data length.
_CONTROL_BITS = {
    Command.LTRJ: reduce(or_, TrajectoryControl, 0),
    Command.LFIL: reduce(or_, FilterControl, 0)
    | DERIVATIVE_INTERVAL_MAX << DERIVATIVE_INTERVAL_SHIFT,
}


def chip_data_fits(op: int, data: bytes) -> bool:
    """Whether ``data`` has the length chip command ``op`` needs (RDSTAT: none).

    The rule is amr_hil_drivers.lm629's own: ``decode_request`` checks the length (LTRJ / LFIL: from
    the control word) before the values, so only an ``Lm629LengthError`` says it does not fit;
    a bad value is the chip's to reject (docs/protocol.md section 6). Unused control-word bits,
    which lm629 rejects before the length, are cleared first.
    """
    if op == RDSTAT_OP:
        return not data
    known = _CONTROL_BITS.get(op)  # type: ignore[call-overload]
    if known is not None and len(data) >= 2:
        word = int.from_bytes(data[:2], "big") & known
        data = word.to_bytes(2, "big") + data[2:]
    try:
        decode_chip_request(op, data)
    except Lm629LengthError:
        return False
    except Lm629Error:
        return True
    return True


def chip_request_length(op: int, data: bytes) -> int | None:
    """Data bytes a chip request must carry, or None if ``op`` is not a chip op.

    Fixed by the command (DS Table 2, ``lm629.SPECS``), or for LTRJ and LFIL by the control
    word read from ``data`` (too short data give the 2-byte minimum): the first length from the
    command's word range that ``chip_data_fits`` accepts with that control word.
    """
    if op == RDSTAT_OP:
        return 0
    try:
        spec = spec_for(op)
    except Lm629UnknownCommandError:
        return None
    if spec.direction is not Direction.WRITE:
        return 0
    control = data[:2]
    if spec.min_words == spec.max_words or len(control) < 2:
        return spec.min_bytes
    for words in range(spec.min_words, spec.max_words + 1):
        if chip_data_fits(op, control + bytes(2 * words - 2)):
            return 2 * words
    return spec.max_bytes  # not reached: every control word fits one of them


def chip_reply_length(op: int) -> int | None:
    """Data bytes of an ok reply to a chip op (after RESULT): the bytes read (RDSTAT: 1)."""
    if op == RDSTAT_OP:
        return 1
    try:
        spec = SPECS[Command(op)]
    except ValueError:
        return None
    return spec.max_bytes if spec.direction is Direction.READ else 0


# --- frames (docs/protocol.md, "Serial frame") -------------------------------------------------


def _check_u8(name: str, value: int) -> None:
    if isinstance(value, bool) or not isinstance(value, int) or not 0 <= value <= 0xFF:
        raise ProtocolError(f"frame {name} must be an integer 0..255, got {value!r}")


@dataclass(frozen=True)
class Frame:
    """One frame without SYNC, LEN and CRC: what travels, whatever the medium."""

    seq: int
    addr: int
    op: int
    payload: bytes = b""

    def __post_init__(self) -> None:
        _check_u8("SEQ", self.seq)
        _check_u8("ADDR", self.addr)
        _check_u8("OP", self.op)
        if not isinstance(self.payload, bytes):
            object.__setattr__(self, "payload", bytes(self.payload))
        if len(self.payload) > MAX_PAYLOAD:
            raise ProtocolError(
                f"frame payload of {len(self.payload)} bytes exceeds the {MAX_PAYLOAD}-byte limit",
                result=Result.BAD_LENGTH,
            )

    @property
    def is_reply(self) -> bool:
        return bool(self.addr & REPLY_BIT)

    @property
    def target(self) -> int:
        return self.addr & TARGET_MASK

    def describe(self) -> str:
        """One line for error messages: name, SEQ and the wire bytes in hex."""
        kind = "reply" if self.is_reply else "request"
        return (
            f"{op_name(self.addr, self.op)} {kind} SEQ {self.seq} [{encode_frame(self).hex(' ')}]"
        )


def encode_frame(frame: Frame) -> bytes:
    """SYNC LEN SEQ ADDR OP PAYLOAD CRC16(big-endian) over LEN..PAYLOAD."""
    body = bytes((len(frame.payload), frame.seq, frame.addr, frame.op)) + frame.payload
    return bytes((SYNC,)) + body + crc16(body).to_bytes(2, "big")


@dataclass(frozen=True)
class DecoderStats:
    """Counters of a ``FrameDecoder`` since it was made."""

    frames: int = 0
    crc_errors: int = 0
    garbage_bytes: int = 0
    oversized: int = 0
    timeouts: int = 0


class FrameDecoder:
    """Streaming frame decoder: fed bytes, returns whole frames; holds no port.

    Resynchronises by scanning for SYNC: bytes before it are garbage; a LEN above ``max_payload``
    or a CRC mismatch drops that SYNC byte only and scans again from the next byte, so a frame
    that starts inside a damaged one is still found. A partial frame whose SYNC arrived more
    than ``frame_timeout_s`` ago (on the monotonic timestamps passed to ``feed``/``expire``) is
    abandoned the same way, and so is every candidate behind it that is as old: each candidate
    is judged by its own SYNC's arrival, so false SYNCs in line noise cost one frame timeout
    together, not one each. Every dropped byte, SYNCs included, is counted as garbage: the
    bytes fed are the good frames' bytes, the garbage and ``pending``. Never raises on any byte
    sequence (docs/protocol.md, "Receiver").
    """

    def __init__(
        self, frame_timeout_s: float = DEFAULT_FRAME_TIMEOUT_S, max_payload: int = MAX_PAYLOAD
    ) -> None:
        if not 0 <= max_payload <= 0xFF:
            raise ProtocolError(f"max_payload must be 0..255, got {max_payload}")
        self.frame_timeout_s = frame_timeout_s
        self.max_payload = max_payload
        self._buf = bytearray()
        self._base = 0  # bytes dropped or consumed so far: the stream offset of _buf[0]
        self._arrivals: deque[tuple[int, float | None]] = deque()  # (stream offset, fed at)
        self._frames = 0
        self._crc_errors = 0
        self._garbage = 0
        self._oversized = 0
        self._timeouts = 0

    @property
    def stats(self) -> DecoderStats:
        return DecoderStats(
            self._frames, self._crc_errors, self._garbage, self._oversized, self._timeouts
        )

    @property
    def pending(self) -> int:
        """Bytes held: the start of a frame not yet complete."""
        return len(self._buf)

    @property
    def consumed(self) -> int:
        """Bytes fed so far that are no longer held (good frames and garbage)."""
        return self._base

    @property
    def candidate_since_s(self) -> float | None:
        """When the partial frame held arrived (its SYNC's ``feed`` time), None if none."""
        return self._arrivals[0][1] if self._buf else None

    def reset(self) -> None:
        """Forget any partial frame (counted as garbage)."""
        self._garbage += len(self._buf)
        self._drop(len(self._buf))

    def feed(
        self,
        data: bytes | bytearray | memoryview,
        now_s: float | None = None,
        *,
        arrived_after_s: float | None = None,
    ) -> list[Frame]:
        """Add received bytes; return the frames they complete, in order.

        The bytes are stamped ``now_s``, the latest time they can have arrived. A partial frame
        is first expired as of ``arrived_after_s`` (default ``now_s``): a reader that knows
        ``data`` was not there yet at that time (it last looked then) does not lose a frame
        whose rest was waiting while the reader was held up past the frame timeout.
        """
        check_s = now_s if arrived_after_s is None else arrived_after_s
        frames = self.expire(check_s) if check_s is not None else []
        if data:
            self._arrivals.append((self._base + len(self._buf), now_s))
            self._buf += data
            frames += self._scan()
        return frames

    def expire(self, now_s: float) -> list[Frame]:
        """Abandon each partial frame whose SYNC arrived more than ``frame_timeout_s`` before
        ``now_s``, and return the frames found in what it held."""
        frames: list[Frame] = []
        while self._buf:
            since_s = self._arrivals[0][1]
            if since_s is None or now_s - since_s <= self.frame_timeout_s:
                break
            self._timeouts += 1
            self._garbage += 1
            self._drop(1)
            frames += self._scan()
        return frames

    def _drop(self, count: int) -> None:
        """Forget the first ``count`` bytes held, and the arrival stamps no byte needs."""
        del self._buf[:count]
        self._base += count
        arrivals = self._arrivals
        if not self._buf:
            arrivals.clear()
            return
        while len(arrivals) > 1 and arrivals[1][0] <= self._base:
            arrivals.popleft()

    def _scan(self) -> list[Frame]:
        frames: list[Frame] = []
        buf = self._buf
        while buf:
            start = buf.find(SYNC)
            if start < 0:
                self._garbage += len(buf)
                self._drop(len(buf))
                break
            if start:
                self._garbage += start
                self._drop(start)
            if len(buf) < 2:
                break
            length = buf[1]
            if length > self.max_payload:
                self._oversized += 1
                self._garbage += 1
                self._drop(1)
                continue
            total = OVERHEAD + length
            if len(buf) < total:
                break
            body = bytes(buf[1 : HEADER_SIZE + length])
            if crc16(body) != int.from_bytes(buf[HEADER_SIZE + length : total], "big"):
                self._crc_errors += 1
                self._garbage += 1
                self._drop(1)
                continue
            frames.append(Frame(body[1], body[2], body[3], body[4:]))
            self._frames += 1
            self._drop(total)
        return frames


# --- board command payloads (docs/protocol.md, "Board commands") -------------------------------


def _unpack(fmt: str, payload: bytes, what: str) -> tuple[int, ...]:
    size = struct.calcsize(fmt)
    if len(payload) != size:
        raise ProtocolError(
            f"{what}: payload of {len(payload)} bytes, expected {size}", result=Result.BAD_LENGTH
        )
    return struct.unpack(fmt, payload)


def _check_range(what: str, value: int, lo: int, hi: int) -> None:
    if isinstance(value, bool) or not isinstance(value, int) or not lo <= value <= hi:
        raise ProtocolError(f"{what} must be {lo}..{hi}, got {value!r}", result=Result.BAD_VALUE)


_RANGES = {
    "B": (0, 0xFF),
    "H": (0, 0xFFFF),
    "I": (0, 0xFFFFFFFF),
    "i": (-(1 << 31), (1 << 31) - 1),
}


@functools.cache
def _field_names(cls: type) -> tuple[str, ...]:
    return tuple(f.name for f in dataclasses.fields(cls))


@dataclass(frozen=True)
class _Packed:
    """A request or reply whose fields travel in order as ``FORMAT`` (big-endian struct codes).

    Each field is range-checked by its code (B u8, H u16, I u32, i i32): out of range is a
    ProtocolError (BAD_VALUE), never a wrap. A subclass with no fields has no data.
    """

    NAME: ClassVar[str] = ""
    FORMAT: ClassVar[str] = ">"

    def __post_init__(self) -> None:
        for name, code in zip(_field_names(type(self)), self.FORMAT[1:], strict=True):
            lo, hi = _RANGES[code]
            _check_range(f"{self.NAME} {name}", getattr(self, name), lo, hi)

    def payload(self) -> bytes:
        return struct.pack(self.FORMAT, *(getattr(self, n) for n in _field_names(type(self))))

    @classmethod
    def from_payload(cls, payload: bytes) -> Self:
        return cls(*_unpack(cls.FORMAT, payload, cls.NAME))


@dataclass(frozen=True)
class PingRequest(_Packed):
    NAME: ClassVar[str] = "PING request"
    OP: ClassVar[BoardOp] = BoardOp.PING


@dataclass(frozen=True)
class SetWatchdogRequest(_Packed):
    """Watchdog period in ms, 0 = off."""

    NAME: ClassVar[str] = "SET_WATCHDOG request"
    OP: ClassVar[BoardOp] = BoardOp.SET_WATCHDOG
    FORMAT: ClassVar[str] = ">H"
    period_ms: int


@dataclass(frozen=True)
class ReadEncodersRequest(_Packed):
    NAME: ClassVar[str] = "READ_ENCODERS request"
    OP: ClassVar[BoardOp] = BoardOp.READ_ENCODERS


@dataclass(frozen=True)
class CycleRequest(_Packed):
    """Signed LM629 velocity words (16.16 counts/sample) for axis 0 and axis 1."""

    NAME: ClassVar[str] = "CYCLE request"
    OP: ClassVar[BoardOp] = BoardOp.CYCLE
    FORMAT: ClassVar[str] = ">ii"
    velocity0_word: int
    velocity1_word: int

    def __post_init__(self) -> None:
        super().__post_init__()
        for name in ("velocity0_word", "velocity1_word"):
            _check_range(
                f"CYCLE {name}", getattr(self, name), -VELOCITY_MAX, VELOCITY_MAX
            )


@dataclass(frozen=True)
class BoardStatusRequest(_Packed):
    NAME: ClassVar[str] = "BOARD_STATUS request"
    OP: ClassVar[BoardOp] = BoardOp.BOARD_STATUS


@dataclass(frozen=True)
class BoardResetRequest(_Packed):
    NAME: ClassVar[str] = "BOARD_RESET request"
    OP: ClassVar[BoardOp] = BoardOp.BOARD_RESET


@dataclass(frozen=True)
class SimTruthRequest(_Packed):
    NAME: ClassVar[str] = "SIM_TRUTH request"
    OP: ClassVar[BoardOp] = BoardOp.SIM_TRUTH


@dataclass(frozen=True)
class ClearFlagsRequest(_Packed):
    """Clear the board flags whose bits are set in ``mask``."""

    NAME: ClassVar[str] = "CLEAR_FLAGS request"
    OP: ClassVar[BoardOp] = BoardOp.CLEAR_FLAGS
    FORMAT: ClassVar[str] = ">B"
    mask: int


@dataclass(frozen=True)
class ChipRequest:
    """An LM629 command (or RDSTAT) for one axis; ``data`` = the data-port bytes, verbatim."""

    axis: int
    op: int
    data: bytes = b""

    def __post_init__(self) -> None:
        axis_addr(self.axis)
        _check_u8("chip OP", self.op)
        if not is_chip_op(self.op):
            raise ProtocolError(
                f"chip op 0x{self.op:02X} is neither an LM629 command (DS Table 2) nor RDSTAT "
                "(0x80)",
                result=Result.UNKNOWN,
            )
        if not isinstance(self.data, bytes):
            object.__setattr__(self, "data", bytes(self.data))
        if not chip_data_fits(self.op, self.data):
            expected = chip_request_length(self.op, self.data)
            raise ProtocolError(
                f"{chip_op_name(self.op)} needs {expected} data bytes, got {len(self.data)}",
                result=Result.BAD_LENGTH,
            )

    def payload(self) -> bytes:
        return self.data


@dataclass(frozen=True)
class PingReply(_Packed):
    """Protocol version, firmware version, PING flags (bit 0 simulator)."""

    NAME: ClassVar[str] = "PING reply"
    OP: ClassVar[BoardOp] = BoardOp.PING
    FORMAT: ClassVar[str] = ">BBBB"
    protocol_version: int
    firmware_major: int
    firmware_minor: int
    flags: int

    @property
    def simulator(self) -> bool:
        return bool(self.flags & PingFlag.SIMULATOR)


@dataclass(frozen=True)
class AckReply(_Packed):
    """Ok with no data (SET_WATCHDOG, BOARD_RESET, chip commands that return nothing)."""

    NAME: ClassVar[str] = "reply"


@dataclass(frozen=True)
class EncodersReply(_Packed):
    """READ_ENCODERS and CYCLE reply: board time, both positions, both status bytes, flags."""

    NAME: ClassVar[str] = "READ_ENCODERS/CYCLE reply"
    FORMAT: ClassVar[str] = ">IiiBBB"
    board_time_us: int
    position0_counts: int
    position1_counts: int
    status0: int
    status1: int
    flags: int


@dataclass(frozen=True)
class BoardStatusReply(_Packed):
    """Flags, watchdog period [ms], frames received and CRC errors since reset."""

    NAME: ClassVar[str] = "BOARD_STATUS reply"
    OP: ClassVar[BoardOp] = BoardOp.BOARD_STATUS
    FORMAT: ClassVar[str] = ">BHII"
    flags: int
    watchdog_ms: int
    frames_received: int
    crc_errors: int


@dataclass(frozen=True)
class SimTruthReply(_Packed):
    """Simulator ground truth: x, y [um], theta [urad] (REP-103 world frame), board time [us]."""

    NAME: ClassVar[str] = "SIM_TRUTH reply"
    OP: ClassVar[BoardOp] = BoardOp.SIM_TRUTH
    FORMAT: ClassVar[str] = ">iiiI"
    x_um: int
    y_um: int
    theta_urad: int
    board_time_us: int


@dataclass(frozen=True)
class ClearFlagsReply(_Packed):
    """Board flags after clearing."""

    NAME: ClassVar[str] = "CLEAR_FLAGS reply"
    OP: ClassVar[BoardOp] = BoardOp.CLEAR_FLAGS
    FORMAT: ClassVar[str] = ">B"
    flags: int


@dataclass(frozen=True)
class ChipReply:
    """Ok reply to a chip command: the bytes read from the data port (empty for writes)."""

    data: bytes = b""

    def __post_init__(self) -> None:
        if not isinstance(self.data, bytes):
            object.__setattr__(self, "data", bytes(self.data))
        if len(self.data) > MAX_PAYLOAD - 1:
            raise ProtocolError(f"chip reply data of {len(self.data)} bytes exceeds 63")

    def payload(self) -> bytes:
        return self.data


@dataclass(frozen=True)
class ErrorReply:
    """A reply whose RESULT is not ok; ``status`` is the chip status byte for 0x04 and 0x05."""

    result: int
    status: int | None = None

    def __post_init__(self) -> None:
        _check_range("RESULT", self.result, 1, 0xFF)
        needs_status = self.result in (Result.CHIP_COMMAND_ERROR, Result.BUSY_TIMEOUT)
        if needs_status != (self.status is not None):
            raise ProtocolError(
                f"RESULT 0x{self.result:02X} "
                + ("carries" if needs_status else "carries no")
                + " chip status byte"
            )
        if self.status is not None:
            _check_range("status", self.status, 0, 0xFF)

    def describe(self) -> str:
        text = RESULT_DESCRIPTIONS.get(self.result, f"unknown RESULT 0x{self.result:02X}")
        return f"RESULT 0x{self.result:02X}: {text}"


BoardRequest = (
    PingRequest
    | SetWatchdogRequest
    | ReadEncodersRequest
    | CycleRequest
    | BoardStatusRequest
    | BoardResetRequest
    | SimTruthRequest
    | ClearFlagsRequest
)
Request = BoardRequest | ChipRequest
Reply = (
    PingReply
    | AckReply
    | EncodersReply
    | BoardStatusReply
    | SimTruthReply
    | ClearFlagsReply
    | ChipReply
    | ErrorReply
)

_REQUEST_TYPES: dict[int, Callable[[bytes], BoardRequest]] = {
    BoardOp.PING: PingRequest.from_payload,
    BoardOp.SET_WATCHDOG: SetWatchdogRequest.from_payload,
    BoardOp.READ_ENCODERS: ReadEncodersRequest.from_payload,
    BoardOp.CYCLE: CycleRequest.from_payload,
    BoardOp.BOARD_STATUS: BoardStatusRequest.from_payload,
    BoardOp.BOARD_RESET: BoardResetRequest.from_payload,
    BoardOp.SIM_TRUTH: SimTruthRequest.from_payload,
    BoardOp.CLEAR_FLAGS: ClearFlagsRequest.from_payload,
}  # type: ignore[dict-item]

_REPLY_TYPES: dict[int, Callable[[bytes], Reply]] = {
    BoardOp.PING: PingReply.from_payload,
    BoardOp.SET_WATCHDOG: AckReply.from_payload,
    BoardOp.READ_ENCODERS: EncodersReply.from_payload,
    BoardOp.CYCLE: EncodersReply.from_payload,
    BoardOp.BOARD_STATUS: BoardStatusReply.from_payload,
    BoardOp.BOARD_RESET: AckReply.from_payload,
    BoardOp.SIM_TRUTH: SimTruthReply.from_payload,
    BoardOp.CLEAR_FLAGS: ClearFlagsReply.from_payload,
}  # type: ignore[dict-item]


def request_frame(request: Request, seq: int) -> Frame:
    """The frame carrying ``request`` with sequence number ``seq``."""
    if isinstance(request, ChipRequest):
        return Frame(seq, axis_addr(request.axis), request.op, request.data)
    return Frame(seq, board_addr(), int(request.OP), request.payload())


def encode_request(request: Request, seq: int) -> bytes:
    """Wire bytes of ``request`` (serial)."""
    return encode_frame(request_frame(request, seq))


def decode_request(frame: Frame) -> Request:
    """Board side: type a received request frame.

    Raises ProtocolError whose ``result`` is the RESULT to reply with (UNKNOWN, BAD_LENGTH,
    BAD_VALUE). Chip data lengths are checked against the LM629 command set by the board
    (docs/protocol.md, "LM629 commands"), not here.
    """
    if frame.is_reply:
        raise ProtocolError(f"expected a request, got a reply: {frame.describe()}")
    if frame.addr & ~(REPLY_BIT | TARGET_MASK):
        raise ProtocolError(f"unknown address 0x{frame.addr:02X}", result=Result.UNKNOWN)
    if frame.target == Target.BOARD:
        decode = _REQUEST_TYPES.get(frame.op)
        if decode is None:
            raise ProtocolError(f"unknown board command 0x{frame.op:02X}", result=Result.UNKNOWN)
        return decode(frame.payload)
    if frame.target in (Target.AXIS0, Target.AXIS1):
        return ChipRequest(frame.target - 1, frame.op, frame.payload)
    raise ProtocolError(f"unknown address 0x{frame.addr:02X}", result=Result.UNKNOWN)


def reply_payload(reply: Reply) -> bytes:
    """RESULT byte followed by the reply data."""
    if isinstance(reply, ErrorReply):
        return bytes((reply.result,)) + (b"" if reply.status is None else bytes((reply.status,)))
    return bytes((Result.OK,)) + reply.payload()


def reply_frame(request: Frame, reply: Reply) -> Frame:
    """Board side: the reply frame to ``request`` (SEQ and OP echoed, ADDR bit 7 set)."""
    return Frame(request.seq, request.addr | REPLY_BIT, request.op, reply_payload(reply))


def encode_reply(request: Frame, reply: Reply) -> bytes:
    """Board side: wire bytes of the reply to ``request`` (serial)."""
    return encode_frame(reply_frame(request, reply))


def decode_reply(frame: Frame) -> Reply:
    """Host side: type a reply frame (ErrorReply for a RESULT other than ok).

    Raises ProtocolError when the frame is not a reply, has no RESULT byte, or its data do not
    fit its OP.
    """
    if not frame.is_reply:
        raise ProtocolError(f"expected a reply, got a request: {frame.describe()}")
    if frame.addr & ~(REPLY_BIT | TARGET_MASK):
        raise ProtocolError(f"reply from unknown address: {frame.describe()}")
    if not frame.payload:
        raise ProtocolError(f"reply without a RESULT byte: {frame.describe()}")
    result, data = frame.payload[0], frame.payload[1:]
    if result != Result.OK:
        if result in (Result.CHIP_COMMAND_ERROR, Result.BUSY_TIMEOUT):
            if len(data) != 1:
                raise ProtocolError(
                    f"RESULT 0x{result:02X} needs one status byte: {frame.describe()}"
                )
            return ErrorReply(result, data[0])
        if data:
            raise ProtocolError(f"RESULT 0x{result:02X} carries no data: {frame.describe()}")
        return ErrorReply(result)
    if frame.target == Target.BOARD:
        decode = _REPLY_TYPES.get(frame.op)
        if decode is None:
            raise ProtocolError(f"reply to unknown board command: {frame.describe()}")
        try:
            return decode(data)
        except ProtocolError as err:
            raise ProtocolError(f"{err}: {frame.describe()}") from None
    if frame.target in (Target.AXIS0, Target.AXIS1):
        expected = chip_reply_length(frame.op)
        if expected is None or len(data) != expected:
            raise ProtocolError(
                f"reply to {chip_op_name(frame.op)} with {len(data)} data bytes, expected "
                f"{expected}: {frame.describe()}"
            )
        return ChipReply(data)
    raise ProtocolError(f"reply from unknown address: {frame.describe()}")


# --- CAN mapping (docs/protocol.md, "CAN mapping") ---------------------------------------------

CAN_MAX_DATA = 8
CAN_SEGMENT_DATA = 7  # data bytes per CAN frame after the segment header
CAN_SEQ_MASK = 0x07
CAN_LAST = 0x10
CAN_INDEX_MASK = 0x0F
CAN_MAX_SEGMENTS = 16


def can_id(addr: int, op: int) -> int:
    """11-bit identifier: node (ADDR bits 0-3, 0..2) << 9 | reply bit << 8 | OP."""
    target = addr & TARGET_MASK
    if target > Target.AXIS1:
        raise ProtocolError(f"ADDR 0x{addr:02X} has no CAN node (targets 0..2)")
    return (target << 9) | ((1 if addr & REPLY_BIT else 0) << 8) | (op & 0xFF)


def split_can_id(identifier: int) -> tuple[int, int] | None:
    """(ADDR, OP) of a CAN identifier, or None if it is not one of ours."""
    if not 0 <= identifier <= 0x7FF:
        return None
    node = identifier >> 9
    if node > Target.AXIS1:
        return None
    return node | (REPLY_BIT if identifier & 0x100 else 0), identifier & 0xFF


def is_protocol_can_id(identifier: int) -> bool:
    """Whether ``identifier`` is in the table of docs/protocol.md section 10: a board command
    on node 0, an LM629 command or RDSTAT on nodes 1 and 2, request or reply. Any other
    identifier belongs to another node on the bus and is ignored."""
    ids = split_can_id(identifier)
    if ids is None:
        return False
    addr, op = ids
    if addr & TARGET_MASK == Target.BOARD:
        return op in BoardOp._value2member_map_
    return is_chip_op(op)


@dataclass(frozen=True)
class CanFrame:
    """One classic CAN data frame: standard 11-bit identifier and 0..8 data bytes."""

    arbitration_id: int
    data: bytes

    def __post_init__(self) -> None:
        if not 0 <= self.arbitration_id <= 0x7FF:
            raise ProtocolError(f"CAN identifier 0x{self.arbitration_id:X} is not 11-bit")
        if len(self.data) > CAN_MAX_DATA:
            raise ProtocolError(f"CAN frame of {len(self.data)} data bytes exceeds 8")


def can_frames(frame: Frame) -> list[CanFrame]:
    """Segment ``frame`` into CAN frames: header byte (SEQ & 7) << 5 | LAST << 4 | index."""
    identifier = can_id(frame.addr, frame.op)
    chunks = [
        frame.payload[i : i + CAN_SEGMENT_DATA]
        for i in range(0, len(frame.payload), CAN_SEGMENT_DATA)
    ] or [b""]
    seq_bits = (frame.seq & CAN_SEQ_MASK) << 5
    out = []
    for index, chunk in enumerate(chunks):
        last = CAN_LAST if index == len(chunks) - 1 else 0
        out.append(CanFrame(identifier, bytes((seq_bits | last | index,)) + chunk))
    return out


@dataclass(frozen=True)
class ReassemblerStats:
    """Counters of a ``CanReassembler``."""

    frames: int = 0
    foreign: int = 0
    dropped_segments: int = 0
    timeouts: int = 0


@dataclass
class _Partial:
    seq: int
    next_index: int
    start_s: float | None
    data: bytearray = field(default_factory=bytearray)


class CanReassembler:
    """Rebuilds ``Frame`` objects from CAN frames (docs/protocol.md, "CAN mapping").

    Keyed by identifier; a segment out of order, of another SEQ, or arriving more than
    ``frame_timeout_s`` after the first of its message drops the partial message (counted).
    Frames whose identifier is not ours are counted as foreign. Never raises.
    """

    def __init__(self, frame_timeout_s: float = DEFAULT_FRAME_TIMEOUT_S) -> None:
        self.frame_timeout_s = frame_timeout_s
        self._partial: dict[int, _Partial] = {}
        self._frames = 0
        self._foreign = 0
        self._dropped = 0
        self._timeouts = 0

    @property
    def stats(self) -> ReassemblerStats:
        return ReassemblerStats(self._frames, self._foreign, self._dropped, self._timeouts)

    def reset(self) -> None:
        self._dropped += sum(p.next_index for p in self._partial.values())
        self._partial.clear()

    def feed(
        self, arbitration_id: int, data: bytes | bytearray, now_s: float | None = None
    ) -> Frame | None:
        """Add one received CAN frame; return the frame it completes, if any."""
        ids = split_can_id(arbitration_id)
        if ids is None or not 1 <= len(data) <= CAN_MAX_DATA:
            self._foreign += 1
            return None
        addr, op = ids
        header = data[0]
        seq, last, index = header >> 5, bool(header & CAN_LAST), header & CAN_INDEX_MASK
        partial = self._partial.get(arbitration_id)
        if partial is not None and (
            now_s is not None
            and partial.start_s is not None
            and now_s - partial.start_s > self.frame_timeout_s
        ):
            self._timeouts += 1
            self._dropped += partial.next_index
            del self._partial[arbitration_id]
            partial = None
        if index == 0:
            if partial is not None:
                self._dropped += partial.next_index
            partial = _Partial(seq, 0, now_s)
            self._partial[arbitration_id] = partial
        elif partial is None or partial.seq != seq or partial.next_index != index:
            self._dropped += 1 + (partial.next_index if partial is not None else 0)
            self._partial.pop(arbitration_id, None)
            return None
        partial.data += data[1:]
        partial.next_index += 1
        if len(partial.data) > MAX_PAYLOAD:
            self._dropped += partial.next_index
            del self._partial[arbitration_id]
            return None
        if not last:
            if partial.next_index >= CAN_MAX_SEGMENTS:
                self._dropped += partial.next_index
                del self._partial[arbitration_id]
            return None
        del self._partial[arbitration_id]
        self._frames += 1
        return Frame(seq, addr, op, bytes(partial.data))


# --- link statistics (shared by serial_link and can_link) --------------------------------------


@dataclass(frozen=True)
class LinkStats:
    """Snapshot of a link's counters (docs/protocol.md, "Statistics").

    Frames and bytes are counted on the medium: serial frames and every byte read or written;
    CAN frames and their data bytes. Round-trip times in seconds, None before the first reply.
    """

    requests: int = 0
    frames_sent: int = 0
    frames_received: int = 0
    bytes_sent: int = 0
    bytes_received: int = 0
    retries: int = 0
    timeouts: int = 0
    crc_errors: int = 0
    board_crc_errors: int = 0
    garbage_bytes: int = 0
    stale_replies: int = 0
    duplicate_replies: int = 0
    unexpected_frames: int = 0
    dropped_segments: int = 0
    rtt_count: int = 0
    rtt_min_s: float | None = None
    rtt_mean_s: float | None = None
    rtt_max_s: float | None = None
    rtt_last_s: float | None = None


class StatsRecorder:
    """Mutable counters behind ``LinkStats``; the links update it, ``snapshot`` freezes it."""

    def __init__(self) -> None:
        self.requests = 0
        self.frames_sent = 0
        self.frames_received = 0
        self.bytes_sent = 0
        self.bytes_received = 0
        self.retries = 0
        self.timeouts = 0
        self.crc_errors = 0
        self.board_crc_errors = 0
        self.garbage_bytes = 0
        self.stale_replies = 0
        self.duplicate_replies = 0
        self.unexpected_frames = 0
        self._rtt_count = 0
        self._rtt_sum = 0.0
        self._rtt_min: float | None = None
        self._rtt_max: float | None = None
        self._rtt_last: float | None = None

    def round_trip(self, seconds: float) -> None:
        self._rtt_count += 1
        self._rtt_sum += seconds
        self._rtt_last = seconds
        self._rtt_min = seconds if self._rtt_min is None else min(self._rtt_min, seconds)
        self._rtt_max = seconds if self._rtt_max is None else max(self._rtt_max, seconds)

    def snapshot(self) -> LinkStats:
        return LinkStats(
            requests=self.requests,
            frames_sent=self.frames_sent,
            frames_received=self.frames_received,
            bytes_sent=self.bytes_sent,
            bytes_received=self.bytes_received,
            retries=self.retries,
            timeouts=self.timeouts,
            crc_errors=self.crc_errors,
            board_crc_errors=self.board_crc_errors,
            garbage_bytes=self.garbage_bytes,
            stale_replies=self.stale_replies,
            duplicate_replies=self.duplicate_replies,
            unexpected_frames=self.unexpected_frames,
            rtt_count=self._rtt_count,
            rtt_min_s=self._rtt_min,
            rtt_mean_s=self._rtt_sum / self._rtt_count if self._rtt_count else None,
            rtt_max_s=self._rtt_max,
            rtt_last_s=self._rtt_last,
        )
