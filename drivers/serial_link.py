"""Serial transport for the board protocol over any pyserial URL (docs/protocol.md, sec. 2, 9).

``SerialLink`` is a ``link.Link`` on a pyserial port with a ``FrameDecoder``. One request at a
time: a link is not thread-safe.
"""

from __future__ import annotations

import contextlib
import dataclasses
import errno
import math
import time
from typing import Any

import serial

from amr_hil_drivers.errors import LinkFault, PortOpenError
from amr_hil_drivers.framing import DEFAULT_FRAME_TIMEOUT_S, Frame, FrameDecoder, encode_frame
from amr_hil_drivers.link import Clock, Link
from amr_hil_drivers.stats import LinkStats

AMRSIM_HANDLER_PACKAGE = "amr_hil_firmware_sim.urlhandler"
"""Where the emulator's pyserial URL handler ``amrsim://`` lives (``protocol_amrsim``)."""
AMRSIM_HANDLER_LINE = f'serial.protocol_handler_packages.append("{AMRSIM_HANDLER_PACKAGE}")'
"""The one line that lets ``serial.serial_for_url`` open ``amrsim://NAME`` in any program."""


def _open_error(url: str, err: BaseException) -> PortOpenError:
    text = str(err)
    code = getattr(err, "errno", None)
    if code == errno.ENOENT:
        hint = (
            "no such port; check the cable and the device name (ls /dev/ttyUSB* /dev/ttyACM*), "
            "or that the emulator is running (amr-hil emulate --pty)"
        )
    elif code == errno.EACCES:
        hint = "permission denied; add your user to the 'dialout' group or fix the device mode"
    elif code in (errno.EBUSY, errno.EAGAIN) or "exclusively lock" in text:
        hint = f"the port is busy: another program has it open (fuser -v {url}); close it"
    elif code == errno.ENOTTY or "Inappropriate ioctl" in text:
        hint = "not a serial port (no tty settings); give the adapter's device, e.g. /dev/ttyUSB0"
    elif url.lower().startswith("faulty:"):
        hint = (
            "faulty://?OPTIONS&url=INNER_URL wraps another port (options flip, drop, delay, "
            "delay_ms, dup, seed; url= last); check the options and the inner port"
        )
    elif url.lower().startswith("amrsim:"):
        hint = (
            "amrsim://NAME names an in-process lockstep board registered by this program: "
            "amr-hil run/check --lockstep [--port amrsim://NAME]; for the emulator in another "
            "process use the pty path that amr-hil emulate --pty prints"
        )
        if "not known" in text:  # pyserial has no entry points: the handler is registered by hand
            hint += (
                f"; a program of its own registers pyserial's handler with {AMRSIM_HANDLER_LINE} "
                "(amr_hil_firmware_sim's LockstepBoard(settings).register(NAME) does it too)"
            )
    else:
        hint = (
            "check the URL (pyserial URLs: /dev/ttyUSB0, /dev/pts/N, loop://, "
            "rfc2217://host:port, amrsim://) and the settings"
        )
    return PortOpenError(f"cannot open serial port {url!r}: {hint} ({text})")


class SerialLink(Link):
    """The board protocol over a pyserial port (any URL ``serial.serial_for_url`` accepts)."""

    def __init__(
        self,
        port: serial.SerialBase,
        *,
        name: str | None = None,
        reply_timeout_s: float = 0.05,
        retries: int = 3,
        frame_timeout_s: float = DEFAULT_FRAME_TIMEOUT_S,
        clock: Clock = time.monotonic,
    ) -> None:
        super().__init__(
            name or f"serial {port.portstr}",
            reply_timeout_s=reply_timeout_s,
            retries=retries,
            clock=clock,
        )
        self.port = port
        self.decoder = FrameDecoder(frame_timeout_s)
        self._empty_s = -math.inf
        """When a read last found nothing waiting: what is read later arrived after it."""

    @classmethod
    def open(
        cls,
        url: str,
        *,
        baudrate: int = 1_000_000,
        reply_timeout_s: float = 0.05,
        retries: int = 3,
        frame_timeout_s: float = DEFAULT_FRAME_TIMEOUT_S,
        clock: Clock = time.monotonic,
        **serial_kwargs: Any,
    ) -> SerialLink:
        """Open ``url`` 8N1 (raw mode: pyserial clears ICANON, ECHO, ICRNL, OPOST on POSIX) and
        drop whatever was received before. Raises PortOpenError naming the port."""
        poll_s = min(0.01, reply_timeout_s / 4)
        kwargs: dict[str, Any] = {
            "baudrate": baudrate,
            "timeout": poll_s,
            "write_timeout": max(1.0, 10 * reply_timeout_s),
            "exclusive": True,
        }
        kwargs.update(serial_kwargs)
        try:
            port = serial.serial_for_url(url, **kwargs)
        except (serial.SerialException, OSError, ValueError) as err:
            raise _open_error(url, err) from err
        try:
            port.reset_input_buffer()
        except (serial.SerialException, OSError) as err:
            port.close()
            raise _open_error(url, err) from err
        return cls(
            port,
            name=f"serial {url}",
            reply_timeout_s=reply_timeout_s,
            retries=retries,
            frame_timeout_s=frame_timeout_s,
            clock=clock,
        )

    def _fault(self, what: str, err: BaseException) -> LinkFault:
        text = str(err)
        if "returned no data" in text:
            why = "the other end closed the port (emulator stopped or adapter unplugged)"
        elif "Errno 5]" in text or getattr(err, "errno", None) == errno.EIO:
            why = "I/O error (EIO): the device went away or the pty has no other end"
        elif isinstance(err, serial.SerialTimeoutException):
            why = "the write did not complete in time (flow control stuck or device hung)"
        else:
            why = text
        return LinkFault(
            f"{self.name}: {what} failed: {why}. Check the cable or restart the emulator, then "
            f"open the board again ({text})"
        )

    def _send(self, frame: Frame) -> None:
        data = encode_frame(frame)
        try:
            self.port.write(data)
            self.port.flush()
        except (serial.SerialException, OSError) as err:
            raise self._fault("write", err) from err
        self._stats.frames_sent += 1
        self._stats.bytes_sent += len(data)

    def _receive(self, deadline_s: float) -> list[Frame]:
        damaged = self.decoder.crc_errors
        while True:
            try:
                before_s = self._clock()
                waiting = self.port.in_waiting
                if not waiting:
                    self._empty_s = before_s
                data = self._read(waiting, deadline_s - before_s)
            except (serial.SerialException, OSError) as err:
                raise self._fault("read", err) from err
            now_s = self._clock()
            if data:  # it arrived after _empty_s: a stall of this reader does not expire it
                frames = self.decoder.feed(data, now_s, arrived_after_s=self._empty_s)
            else:
                frames = self.decoder.expire(now_s)
            if data:
                self._stats.bytes_received += len(data)
            if frames:
                self._stats.frames_received += len(frames)
                return frames
            if now_s >= deadline_s:
                return []
            if self.decoder.crc_errors != damaged and not self.decoder.pending:
                return []  # damaged, and no frame still coming in behind it

    def _read(self, waiting: int, left_s: float) -> bytes:
        """What is waiting, else one byte within the port's poll timeout, cut to ``left_s``
        when that is shorter: a reply deadline is not overrun by a whole poll (a control
        cycle's exchange that overran its deadline would cost the next cycle too)."""
        if waiting:
            return bytes(self.port.read(waiting))
        poll_s = self.port.timeout
        if poll_s is None or left_s >= poll_s:
            return bytes(self.port.read(1))
        self.port.timeout = max(0.0, left_s)
        try:
            return bytes(self.port.read(1))
        finally:
            self.port.timeout = poll_s

    def _damaged(self) -> int:
        return self.decoder.crc_errors

    def _extra_stats(self, stats: LinkStats) -> LinkStats:
        dec = self.decoder.stats
        return dataclasses.replace(
            stats, crc_errors=dec.crc_errors, garbage_bytes=dec.garbage_bytes
        )

    def _close(self) -> None:
        with contextlib.suppress(serial.SerialException, OSError):
            self.port.close()
