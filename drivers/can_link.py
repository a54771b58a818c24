"""CAN transport for the board protocol over any python-can interface (docs/protocol.md, sec. 10).

Frames are segmented into classic CAN frames by ``amr_hil_drivers.can_mapping.can_frames`` and
rebuilt by ``CanReassembler``; SEQ travels as its low 3 bits. Statistics count CAN frames and CAN
data bytes.
"""

from __future__ import annotations

import contextlib
import dataclasses
import time
from typing import Any

import can

from amr_hil_drivers.can_mapping import (
    CAN_INDEX_MASK,
    CAN_SEQ_MASK,
    CanReassembler,
    can_frames,
    is_protocol_can_id,
)
from amr_hil_drivers.codes import op_name
from amr_hil_drivers.errors import LinkFault, PortOpenError
from amr_hil_drivers.framing import DEFAULT_FRAME_TIMEOUT_S, Frame
from amr_hil_drivers.link import Clock, Link
from amr_hil_drivers.stats import LinkStats

SEND_TIMEOUT_S = 0.25
"""Least time one frame may take to go out. pyserial-backed adapters (slcan) check a write's
deadline after the write itself, so a host descheduled for longer than a 50 ms reply timeout saw
a frame that went out as a "Write timeout" (seen with 3 busy loops on 2 cores). A bus that cannot
send (no ACK, bus-off) is still a LinkFault within this, and the board watchdog stops the wheels."""


class CanLink(Link):
    """The board protocol over a ``can.BusABC`` (socketcan, slcan, virtual, amrsim, ...)."""

    seq_modulus = CAN_SEQ_MASK + 1

    def __init__(
        self,
        bus: can.BusABC,
        *,
        name: str | None = None,
        reply_timeout_s: float = 0.05,
        retries: int = 3,
        frame_timeout_s: float = DEFAULT_FRAME_TIMEOUT_S,
        clock: Clock = time.monotonic,
    ) -> None:
        super().__init__(
            name or f"CAN {bus.channel_info}",
            reply_timeout_s=reply_timeout_s,
            retries=retries,
            clock=clock,
        )
        self.bus = bus
        self.reassembler = CanReassembler(frame_timeout_s)
        self._foreign = 0

    @classmethod
    def open(
        cls,
        interface: str,
        channel: str,
        *,
        reply_timeout_s: float = 0.05,
        retries: int = 3,
        frame_timeout_s: float = DEFAULT_FRAME_TIMEOUT_S,
        clock: Clock = time.monotonic,
        **bus_kwargs: Any,
    ) -> CanLink:
        """``can.Bus(interface=..., channel=..., **bus_kwargs)``; slcan gets
        ``sleep_after_open=0`` unless given. Raises PortOpenError naming interface and channel."""
        if interface == "slcan":
            bus_kwargs.setdefault("sleep_after_open", 0)
        try:
            bus = can.Bus(interface=interface, channel=channel, **bus_kwargs)
        except (can.CanError, OSError, ValueError, ImportError, TypeError) as err:
            raise PortOpenError(
                f"cannot open CAN interface {interface!r} channel {channel!r}: {err}. Check the "
                "interface name (python-can: socketcan, slcan, virtual, amrsim, ...), that the "
                "adapter is plugged in and the link is up (ip link set can0 up type can bitrate "
                "1000000), and the bus options."
            ) from err
        return cls(
            bus,
            name=f"CAN {interface}:{channel}",
            reply_timeout_s=reply_timeout_s,
            retries=retries,
            frame_timeout_s=frame_timeout_s,
            clock=clock,
        )

    def describe(self, frame: Frame) -> str:
        """Name, SEQ and the CAN frames (identifier: data) of ``frame``."""
        kind = "reply" if frame.is_reply else "request"
        pieces = "; ".join(
            f"0x{c.arbitration_id:03X}: {c.data.hex(' ')}" for c in can_frames(frame)
        )
        return f"{op_name(frame.addr, frame.op)} {kind} SEQ {frame.seq & CAN_SEQ_MASK} [{pieces}]"

    def _fault(self, what: str, err: BaseException) -> LinkFault:
        cause = err.__cause__  # python-can wraps the adapter's error: "Could not write ..."
        text = f"{err} ({cause})" if cause is not None and str(cause) not in str(err) else err
        return LinkFault(
            f"{self.name}: {what} failed: {text}. Check the CAN cable, termination, bitrate and "
            "that the adapter is still present, then open the board again"
        )

    def _send(self, frame: Frame) -> None:
        for piece in can_frames(frame):
            msg = can.Message(
                arbitration_id=piece.arbitration_id, data=piece.data, is_extended_id=False
            )
            try:
                self.bus.send(msg, timeout=max(self.reply_timeout_s, SEND_TIMEOUT_S))
            except (can.CanError, OSError, ValueError) as err:
                raise self._fault("send", err) from err
            self._stats.frames_sent += 1
            self._stats.bytes_sent += len(piece.data)

    def _receive(self, deadline_s: float) -> list[Frame]:
        while True:
            remaining = deadline_s - self._clock()
            if remaining <= 0:
                return []
            try:
                msg = self.bus.recv(timeout=remaining)
            except (can.CanError, OSError, ValueError) as err:
                raise self._fault("receive", err) from err
            if msg is None:
                return []
            self._stats.frames_received += 1
            self._stats.bytes_received += len(msg.data)
            if (
                msg.is_error_frame
                or msg.is_remote_frame
                or msg.is_extended_id
                or not is_protocol_can_id(msg.arbitration_id)
            ):
                self._foreign += 1  # another node's traffic (docs/protocol.md section 10)
                continue
            dropped = self.reassembler.stats.dropped_segments
            frame = self.reassembler.feed(msg.arbitration_id, bytes(msg.data), self._clock())
            if frame is not None:
                return [frame]
            broken = self.reassembler.stats.dropped_segments != dropped
            if broken and msg.data[0] & CAN_INDEX_MASK:
                return []  # a broken chain, not a restart at index 0: the attempt has failed

    def _damaged(self) -> int:
        return self.reassembler.stats.dropped_segments

    def _extra_stats(self, stats: LinkStats) -> LinkStats:
        re = self.reassembler.stats
        return dataclasses.replace(
            stats,
            dropped_segments=re.dropped_segments,
            unexpected_frames=stats.unexpected_frames + re.foreign + self._foreign,
        )

    def _close(self) -> None:
        """Shut the bus down; an adapter that is gone is no error (as ``SerialLink``). slcan's
        shutdown writes "C" before closing its port, so a failed write would leak the port."""
        try:
            self.bus.shutdown()
        except (can.CanError, OSError):
            port = getattr(self.bus, "serialPortOrig", None)
            with contextlib.suppress(Exception):
                if port is not None:
                    port.close()
