"""pyserial URL handler ``simavr://NAME``: a serial port to the AVR firmware in simavr.

``serial.serial_for_url("simavr://NAME", baudrate=..., timeout=...)`` opens a registered
``amr_hil_firmware_sim.simavr_board.SimavrBoard``: ``write`` puts the bytes on the AVR's receive
line at the port's baud rate, ``read`` runs the AVR (in simulated time, up to the read timeout)
until the firmware's bytes have crossed back. Pair it with ``clock=board.now_s`` for the host's
deadlines (``Board.open_serial(url, settings, clock=board.now_s)``).
"""

from __future__ import annotations

from serial.serialutil import PortNotOpenError, SerialException, to_bytes

from amr_hil_firmware_sim.simavr_board import SimavrBoard, SimavrError
from amr_hil_firmware_sim.urlhandler.base import UrlPort, url_name


class UnknownSimavrBoardError(SerialException, SimavrError):
    """``simavr://NAME`` names no registered simavr board, or the URL is malformed."""


def board_name(url: str) -> str:
    """NAME of ``simavr://NAME``; ``UnknownSimavrBoardError`` for anything else."""
    name = url_name(url, "simavr")
    if name is None:
        raise UnknownSimavrBoardError(f"expected a URL of the form simavr://NAME, got {url!r}")
    return name


class Serial(UrlPort):
    """A serial port whose other end is a ``SimavrBoard``: the baud rate is read at every write,
    nothing else is modelled; RTS and DTR are not wired (an Arduino Mega's auto-reset is not
    modelled)."""

    def __init__(self, *args: object, **kwargs: object) -> None:
        self.board: SimavrBoard | None = None
        super().__init__(*args, **kwargs)  # type: ignore[arg-type]

    def _connect(self, url: str) -> None:
        try:
            board = SimavrBoard.lookup(board_name(url))
        except SimavrError as err:
            raise UnknownSimavrBoardError(f"{url}: {err}") from None
        board.host_discard()
        self.board = board

    def close(self) -> None:
        self.is_open = False
        self.board = None

    def _board(self) -> SimavrBoard:
        if not self.is_open or self.board is None:
            raise PortNotOpenError()
        if self.board.name is None:
            raise SerialException(f"{self._port}: the simavr board was closed")
        return self.board

    @property
    def in_waiting(self) -> int:
        return self._board().host_in_waiting

    def read(self, size: int = 1) -> bytes:
        board = self._board()
        if self._timeout == 0:
            return board.host_read(size, 0.0)
        return board.host_read(size, self._timeout)

    def write(self, data: bytes) -> int:  # type: ignore[override]
        payload = to_bytes(data)
        self._board().send(payload, host_baud=int(self._baudrate))
        return len(payload)

    def reset_input_buffer(self) -> None:
        self._board().host_discard()
