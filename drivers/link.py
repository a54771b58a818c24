"""What every medium of the board protocol shares (docs/protocol.md, sec. 5, 9): ``Link``.

Sequence numbers, reply deadlines on an injectable monotonic clock, bounded and counted retries,
statistics, after python-can's ``BusABC`` template: the retries live here, each medium adds
``_send`` / ``_receive`` (``serial_link.SerialLink``: a pyserial port; ``can_link.CanLink``: a
python-can bus). One request at a time: a link is not thread-safe.
"""

from __future__ import annotations

import contextlib
import time
from abc import ABC, abstractmethod
from collections.abc import Callable, Iterator
from types import TracebackType

from amr_hil_drivers.codes import REPLY_BIT, Result
from amr_hil_drivers.errors import LinkFault, LinkTimeout, ProtocolError
from amr_hil_drivers.framing import Frame
from amr_hil_drivers.messages import ErrorReply, Reply, Request, decode_reply, request_frame
from amr_hil_drivers.stats import LinkStats

Clock = Callable[[], float]

_CRC = "crc"
# RESULTs a board sends for a request it received damaged (docs/protocol.md, section 5): 0x01
# echoes the header as it arrived (its ADDR or OP may be the damaged bytes), 0x02 also answers a
# LEN above 64, which this host never sends.
_DAMAGED_REQUEST = (bytes((Result.BAD_CRC,)), bytes((Result.BAD_LENGTH,)))


class Link(ABC):
    """Request -> reply over one medium with retries (docs/protocol.md, "Sequence numbers").

    Each attempt takes a fresh SEQ; a reply is the first frame with the reply bit, that SEQ
    (modulo ``seq_modulus``), the request's ADDR and OP. Other replies are stale (counted and
    skipped). An attempt fails when ``reply_timeout_s`` passes, when a damaged frame arrives
    (CRC error, counted) or when the board answers RESULT 0x01 (bad CRC). A RESULT 0x02 (bad
    length) is retried too: a LEN above 64 is line noise; only when every attempt gets it is it
    the board's answer (host and firmware disagree). After ``retries`` failed retries the
    request raises ``LinkTimeout``.
    """

    seq_modulus = 256

    def __init__(
        self, name: str, *, reply_timeout_s: float, retries: int, clock: Clock = time.monotonic
    ) -> None:
        if reply_timeout_s <= 0:
            raise ValueError(f"reply_timeout_s must be > 0, got {reply_timeout_s}")
        if retries < 0:
            raise ValueError(f"retries must be >= 0, got {retries}")
        self.name = name
        self.reply_timeout_s = reply_timeout_s
        self.retries = retries
        self._clock = clock
        self._seq = 0
        self._answered: Frame | None = None  # the last attempt that got its reply
        self._heard = 0  # valid reply frames from the board, whatever they answered
        self._stats = LinkStats()
        self._closed = False

    # -- medium-specific ------------------------------------------------------------------

    @abstractmethod
    def _send(self, frame: Frame) -> None:
        """Write one frame; raise LinkFault when the medium fails."""

    @abstractmethod
    def _receive(self, deadline_s: float) -> list[Frame]:
        """Frames received before ``deadline_s``: returns as soon as there are some or a damaged
        frame was seen (``_damaged`` moved), [] at the deadline; raise LinkFault when the medium
        fails."""

    @abstractmethod
    def _damaged(self) -> int:
        """Running count of damaged frames seen (CRC errors, broken CAN segment chains)."""

    @abstractmethod
    def _close(self) -> None:
        """Release the medium."""

    def _extra_stats(self, stats: LinkStats) -> LinkStats:
        return stats

    def describe(self, frame: Frame) -> str:
        """What ``frame`` looks like on this medium, for messages."""
        return frame.describe()

    # -- shared -----------------------------------------------------------------------------

    @property
    def stats(self) -> LinkStats:
        """A copy of the counters (docs/protocol.md, "Statistics")."""
        return self._extra_stats(self._stats.copy())

    @property
    def closed(self) -> bool:
        return self._closed

    def close(self) -> None:
        """Close the medium; idempotent."""
        if not self._closed:
            self._closed = True
            self._close()

    def __enter__(self) -> Link:
        return self

    def __exit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None:
        self.close()

    @contextlib.contextmanager
    def single_attempt(self) -> Iterator[None]:
        """Requests inside make one attempt, no retries (a last try on a link seen lost)."""
        retries, self.retries = self.retries, 0
        try:
            yield
        finally:
            self.retries = retries

    def _next_seq(self) -> int:
        self._seq = (self._seq + 1) % self.seq_modulus
        return self._seq

    def now_s(self) -> float:
        """The link's clock: reply deadlines and a request's ``deadline_s`` are on it."""
        return self._clock()

    @property
    def replies_heard(self) -> int:
        """Reply frames received so far, whatever they answered (RESULT 0x01, stale, duplicate)
        and damaged ones (a CRC error): each shows the line and the board are alive."""
        return self._heard + self._damaged()

    def request(
        self, request: Request, *, deadline_s: float | None = None, attempts: int | None = None
    ) -> Reply:
        """Send ``request``, return its typed reply (an ``ErrorReply`` for a board error).

        At most ``retries`` + 1 attempts, each waiting ``reply_timeout_s``; with ``deadline_s``
        (on ``now_s``'s clock, e.g. a control cycle's next deadline) no attempt waits past it
        and no retry starts after it, so the time left bounds the retries as well as the count;
        ``attempts`` lowers the count for this request.
        Raises LinkTimeout (no valid reply after all attempts or by the deadline), LinkFault
        (medium failed), ProtocolError (a reply with our SEQ that does not fit the request).
        """
        if self._closed:
            raise LinkFault(f"{self.name}: the link is closed; open the board again")
        self._stats.requests += 1
        attempts = self.retries + 1 if attempts is None else max(1, min(attempts, self.retries + 1))
        crc_failures = 0
        board_crc = 0
        bad_lengths = 0
        frame = request_frame(request, self._next_seq())
        tried = 0
        for attempt in range(attempts):
            if attempt:
                if deadline_s is not None and self._clock() >= deadline_s:
                    break
                self._stats.retries += 1
                frame = request_frame(request, self._next_seq())
            start_s = self._clock()
            tried += 1
            self._send(frame)
            wait_s = start_s + self.reply_timeout_s
            if deadline_s is not None:
                wait_s = min(wait_s, max(deadline_s, start_s))
            outcome = self._await_reply(frame, wait_s)
            if outcome is None:
                self._stats.timeouts += 1
                continue
            if outcome == _CRC:
                crc_failures += 1
                continue
            assert isinstance(outcome, Frame)
            try:
                reply = decode_reply(outcome)
            except ProtocolError as err:
                raise ProtocolError(
                    f"{self.name}: bad reply to {self.describe(frame)}: {err}. Host and board "
                    "disagree on the protocol (docs/protocol.md); compare the firmware version "
                    "(PING) with the driver's"
                ) from err
            if isinstance(reply, ErrorReply) and reply.result == Result.BAD_CRC:
                self._stats.board_crc_errors += 1
                board_crc += 1
                continue
            if isinstance(reply, ErrorReply) and reply.result == Result.BAD_LENGTH:
                bad_lengths += 1  # line noise (an oversized LEN) until every attempt says so
                if bad_lengths < attempts:
                    continue
            self._stats.round_trip(self._clock() - start_s)
            return reply
        cut = " by the deadline" if tried < attempts or (
            deadline_s is not None and self._clock() >= deadline_s
        ) else ""
        raise LinkTimeout(
            f"{self.name}: no valid reply to {self.describe(frame)} after {tried} attempt(s)"
            f"{cut} ({self.reply_timeout_s:g} s each; {crc_failures} damaged replies, "
            f"{board_crc} requests the board received damaged). Check that the board is powered "
            "and connected to this port, that the baud rate or bitrate matches, and consider "
            "raising board.reply_timeout_s or board.retries.",
            attempts=tried,
        )

    def _answers(self, got: Frame, sent: Frame | None) -> bool:
        """Whether reply ``got`` has the SEQ (modulo ``seq_modulus``), ADDR and OP of ``sent``."""
        mask = self.seq_modulus - 1
        return (
            sent is not None
            and (got.seq & mask) == (sent.seq & mask)
            and got.addr == (sent.addr | REPLY_BIT)
            and got.op == sent.op
        )

    def _skip(self, got: Frame) -> None:
        """Count a frame that answers nothing outstanding: a request (an echo), a repeat of the
        reply to the last answered attempt (the line duplicated it), or a stale reply."""
        if not got.is_reply:
            self._stats.unexpected_frames += 1
        elif self._answers(got, self._answered):
            self._stats.duplicate_replies += 1
        else:
            self._stats.stale_replies += 1

    def _await_reply(self, sent: Frame, deadline_s: float) -> Frame | str | None:
        damaged_before = self._damaged()
        mask = self.seq_modulus - 1
        while True:
            frames = self._receive(deadline_s)
            self._heard += sum(got.is_reply for got in frames)
            for i, got in enumerate(frames):
                if not got.is_reply or (got.seq & mask) != (sent.seq & mask):
                    self._skip(got)
                    continue
                if not self._answers(got, sent):
                    if got.payload in _DAMAGED_REQUEST:
                        return got  # the board echoed our damaged header: retried
                    raise ProtocolError(
                        f"{self.name}: the reply with SEQ {got.seq} does not answer "
                        f"{self.describe(sent)}: got {got.describe()}. Host and board disagree on "
                        "the protocol (docs/protocol.md); check the firmware version."
                    )
                self._answered = sent
                for later in frames[i + 1 :]:  # read with it: counted, not lost silently
                    self._skip(later)
                return got
            if self._damaged() != damaged_before:
                return _CRC
            if not frames and self._clock() >= deadline_s:
                return None
