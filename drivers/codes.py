"""The board protocol's numbers and their names (docs/protocol.md, "Addresses", "Board commands",
"Replies", "Board flags"): ADDR targets, board command codes, RESULT codes, board and PING flags.

Pure: values in, values and text out.
"""

from __future__ import annotations

from enum import IntEnum, IntFlag

from amr_hil_drivers.errors import ProtocolError
from amr_hil_drivers.lm629 import RDSTAT_OP, Command

PROTOCOL_VERSION = 1
REPLY_BIT = 0x80
TARGET_MASK = 0x0F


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
