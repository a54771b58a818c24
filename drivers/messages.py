"""The board protocol's requests and replies (docs/protocol.md, "Board commands", "Replies",
"LM629 commands"): one frozen dataclass per payload with its codec, and the typing of frames.

Host side: ``request_frame`` / ``encode_request`` build a request, ``decode_reply`` types the
reply frame (``amr_hil_drivers.framing.FrameDecoder`` finds the frames). Board side (the
emulator): ``decode_request``, ``reply_frame`` / ``encode_reply``. Pure: values in, bytes and
values out.
"""

from __future__ import annotations

import dataclasses
import functools
import struct
from collections.abc import Callable
from dataclasses import dataclass
from functools import reduce
from operator import or_
from typing import ClassVar, Self

from amr_hil_drivers.codes import (
    REPLY_BIT,
    RESULT_DESCRIPTIONS,
    TARGET_MASK,
    BoardOp,
    PingFlag,
    Result,
    Target,
    axis_addr,
    board_addr,
    chip_op_name,
    is_chip_op,
)
from amr_hil_drivers.errors import ProtocolError
from amr_hil_drivers.framing import MAX_PAYLOAD, Frame, check_u8, encode_frame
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

# --- LM629 command lengths (docs/protocol.md, "LM629 commands") --------------------------------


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


@functools.cache
def _field_ranges(cls: type) -> tuple[tuple[str, int, int], ...]:
    """(field, lo, hi) of each field of a ``_Packed`` class, from its struct code."""
    codes = cls.FORMAT[1:]  # type: ignore[attr-defined]
    return tuple(
        (name, *_RANGES[code]) for name, code in zip(_field_names(cls), codes, strict=True)
    )


@dataclass(frozen=True)
class _Packed:
    """A request or reply whose fields travel in order as ``FORMAT`` (big-endian struct codes).

    Each field is range-checked by its code (B u8, H u16, I u32, i i32): out of range is a
    ProtocolError (BAD_VALUE), never a wrap. A subclass with no fields has no data. Checked
    once: a message the program builds in ``__post_init__`` (its codes' ranges, then the
    subclass's ``_check_values``); one decoded from bytes (``from_payload``) only by
    ``_check_values``, as ``struct`` already bounds each field by its code.
    """

    NAME: ClassVar[str] = ""
    FORMAT: ClassVar[str] = ">"

    def __post_init__(self) -> None:
        for name, lo, hi in _field_ranges(type(self)):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, int) or not lo <= value <= hi:
                _check_range(f"{self.NAME} {name}", value, lo, hi)
        self._check_values()

    def _check_values(self) -> None:
        """A subclass's rules beyond its fields' codes (ProtocolError); none by default."""

    def payload(self) -> bytes:
        return struct.pack(self.FORMAT, *(getattr(self, n) for n in _field_names(type(self))))

    @classmethod
    def from_payload(cls, payload: bytes) -> Self:
        values = _unpack(cls.FORMAT, payload, cls.NAME)
        message = object.__new__(cls)
        message.__dict__.update(zip(_field_names(cls), values, strict=True))
        message._check_values()
        return message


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

    def _check_values(self) -> None:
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
        check_u8("chip OP", self.op)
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
    return Frame.of_bytes(request.seq, request.addr | REPLY_BIT, request.op, reply_payload(reply))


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
