"""Serial framing of the board protocol (docs/protocol.md, "Serial frame", "Integrity check",
"Receiver"): CRC-16, ``Frame``, ``encode_frame`` and the streaming ``FrameDecoder``.

Pure: bytes in, frames out, no ports, threads or clocks; where a timeout matters
(``FrameDecoder``) the caller passes a monotonic timestamp in.
"""

from __future__ import annotations

import binascii
from collections import deque
from dataclasses import dataclass

from amr_hil_drivers.codes import REPLY_BIT, TARGET_MASK, Result, op_name
from amr_hil_drivers.errors import ProtocolError

SYNC = 0xA5
MAX_PAYLOAD = 64
HEADER_SIZE = 5  # SYNC, LEN, SEQ, ADDR, OP
CRC_SIZE = 2
OVERHEAD = HEADER_SIZE + CRC_SIZE
MAX_FRAME = OVERHEAD + MAX_PAYLOAD
DEFAULT_FRAME_TIMEOUT_S = 0.02


# --- CRC-16/CCITT-FALSE (docs/protocol.md, "Integrity check") --------------------------------


def crc16(data: bytes | bytearray | memoryview, crc: int = 0xFFFF) -> int:
    """CRC-16/CCITT-FALSE: poly 0x1021, init 0xFFFF, unreflected, xorout 0; check 0x29B1.

    The standard library's ``binascii.crc_hqx`` is this CRC (CRC-CCITT, MSB first) with the
    initial value passed in; ``crc`` continues a running CRC over several pieces.
    """
    return binascii.crc_hqx(data, crc)


# --- frames (docs/protocol.md, "Serial frame") -------------------------------------------------


def check_u8(name: str, value: int) -> None:
    """ProtocolError unless ``value`` is an integer 0..255 (a header byte ``name``)."""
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
        check_u8("SEQ", self.seq)
        check_u8("ADDR", self.addr)
        check_u8("OP", self.op)
        if not isinstance(self.payload, bytes):
            object.__setattr__(self, "payload", bytes(self.payload))
        if len(self.payload) > MAX_PAYLOAD:
            raise ProtocolError(
                f"frame payload of {len(self.payload)} bytes exceeds the {MAX_PAYLOAD}-byte limit",
                result=Result.BAD_LENGTH,
            )

    @classmethod
    def of_bytes(cls, seq: int, addr: int, op: int, payload: bytes) -> Frame:
        """A frame whose SEQ, ADDR and OP are bytes (0..255 by construction: read off the wire,
        or echoed from a checked frame) and whose payload is ``bytes``: only the payload's
        length is checked, ``__post_init__``'s other checks would find nothing."""
        if len(payload) > MAX_PAYLOAD:
            raise ProtocolError(
                f"frame payload of {len(payload)} bytes exceeds the {MAX_PAYLOAD}-byte limit",
                result=Result.BAD_LENGTH,
            )
        frame = object.__new__(cls)
        frame.__dict__.update(seq=seq, addr=addr, op=op, payload=payload)
        return frame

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
    def crc_errors(self) -> int:
        """``stats.crc_errors`` without the snapshot (the link asks several times a request)."""
        return self._crc_errors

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
            frames.append(Frame.of_bytes(body[1], body[2], body[3], body[4:]))
            self._frames += 1
            self._drop(total)
        return frames
