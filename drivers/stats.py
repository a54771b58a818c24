"""A link's statistics (docs/protocol.md, "Statistics"): ``LinkStats``, shared by every medium.

One plain mutable dataclass: the links (``amr_hil_drivers.link.Link`` and its media) count into
their own instance, readers get a copy (``Link.stats``).
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field


@dataclass
class LinkStats:
    """A link's counters since it was opened.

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
    _rtt_sum_s: float = field(default=0.0, repr=False, compare=False)
    """Sum of the round trips behind ``rtt_mean_s`` (not a statistic of its own)."""

    def round_trip(self, seconds: float) -> None:
        """Count one request's round trip of ``seconds``."""
        self.rtt_count += 1
        self._rtt_sum_s += seconds
        self.rtt_last_s = seconds
        self.rtt_min_s = seconds if self.rtt_min_s is None else min(self.rtt_min_s, seconds)
        self.rtt_max_s = seconds if self.rtt_max_s is None else max(self.rtt_max_s, seconds)
        self.rtt_mean_s = self._rtt_sum_s / self.rtt_count

    def copy(self) -> LinkStats:
        """A copy for a reader: later counting does not change it."""
        return dataclasses.replace(self)
