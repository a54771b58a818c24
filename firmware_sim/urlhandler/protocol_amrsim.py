"""pyserial URL handler ``amrsim://NAME``: a serial port to a registered lockstep board.

``serial.serial_for_url("amrsim://NAME", timeout=...)`` gives a ``serial.SerialBase`` whose
``write`` hands the bytes to the board's firmware and whose ``read`` returns its reply bytes,
moving the board's virtual clock while a reply is still on the (modelled) wire; see
``amr_hil_firmware_sim.lockstep`` for the timing rules. Port settings (baud rate, parity, ...) are
accepted and ignored: the modelled wire time comes from the board's ``board.baudrate``.
"""

from __future__ import annotations

from serial.serialutil import PortNotOpenError, SerialException, to_bytes

from amr_hil_drivers.clock import VirtualClock
from amr_hil_firmware_sim.errors import EmulatorError
from amr_hil_firmware_sim.lockstep import LockstepBoard, LockstepError
from amr_hil_firmware_sim.urlhandler.base import UrlPort, url_name


class UnknownBoardError(SerialException, EmulatorError):
    """``amrsim://NAME`` names no registered lockstep board, or the URL is malformed."""


def board_name(url: str) -> str:
    """NAME of ``amrsim://NAME``; ``UnknownBoardError`` for anything else."""
    name = url_name(url, "amrsim")
    if name is None:
        raise UnknownBoardError(f"expected a URL of the form amrsim://NAME, got {url!r}")
    return name


class Serial(UrlPort):
    """A serial port whose other end is a ``LockstepBoard``: a modelled wire, nothing to
    configure, no modem lines."""

    def __init__(self, *args: object, **kwargs: object) -> None:
        self.board: LockstepBoard | None = None
        super().__init__(*args, **kwargs)  # type: ignore[arg-type]

    def _connect(self, url: str) -> None:
        try:
            board = LockstepBoard.lookup(board_name(url))
        except LockstepError as err:
            raise UnknownBoardError(f"{url}: {err}") from None
        board.discard_serial_input()
        self.board = board

    def close(self) -> None:
        self.is_open = False
        self.board = None

    def _board(self) -> LockstepBoard:
        if not self.is_open or self.board is None:
            raise PortNotOpenError()
        if not self.board.registered:
            raise SerialException(f"{self._port}: the lockstep board was closed (unregistered)")
        return self.board

    @property
    def clock(self) -> VirtualClock:
        """The board's virtual clock: what wraps this port (``faulty://``) keeps time on it."""
        return self._board().clock

    @property
    def in_waiting(self) -> int:
        return self._board().in_waiting

    def read(self, size: int = 1) -> bytes:
        """Up to ``size`` bytes; waits in virtual time as ``amr_hil_firmware_sim.lockstep``
        describes.

        ``timeout=None`` waits while a reply is on its way, never longer (nothing else will
        ever arrive on a lockstep board), so it cannot hang.
        """
        board = self._board()
        out = bytearray(board.read(size))
        if len(out) < size and self._timeout != 0:
            deadline = None if self._timeout is None else board.now_s() + self._timeout
            while len(out) < size:
                remaining = None if deadline is None else max(0.0, deadline - board.now_s())
                before = board.now_s()
                board.wait_for_serial(remaining)
                chunk = board.read(size - len(out))
                out += chunk
                if not chunk and board.now_s() == before:
                    break
                if deadline is not None and board.now_s() >= deadline:
                    out += board.read(size - len(out))
                    break
        return bytes(out)

    def write(self, data: bytes) -> int:  # type: ignore[override]
        payload = to_bytes(data)
        self._board().write(payload)
        return len(payload)

    def reset_input_buffer(self) -> None:
        self._board().discard_serial_input()
