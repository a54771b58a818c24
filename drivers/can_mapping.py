"""The board protocol on CAN (docs/protocol.md, "CAN mapping"): identifiers, segmentation of a
``Frame`` into classic CAN frames (``can_frames``) and the ``CanReassembler`` that rebuilds it.

Pure: values in, values out; the reassembler's timeout is judged on timestamps passed in.
"""

from __future__ import annotations

from dataclasses import dataclass, field

from amr_hil_drivers.codes import REPLY_BIT, TARGET_MASK, BoardOp, Target, is_chip_op
from amr_hil_drivers.errors import ProtocolError
from amr_hil_drivers.framing import DEFAULT_FRAME_TIMEOUT_S, MAX_PAYLOAD, Frame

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
