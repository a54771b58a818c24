"""What the ports of amr-hil's pyserial URL handlers share: ``UrlPort`` and ``url_name``."""

from __future__ import annotations

import urllib.parse

from serial.serialutil import SerialBase, SerialException


def url_name(url: str, scheme: str) -> str | None:
    """NAME of ``SCHEME://NAME`` (no query, no fragment), None for anything else."""
    parts = urllib.parse.urlsplit(url)
    name = parts.netloc or parts.path.lstrip("/")
    if parts.scheme.lower() != scheme or not name or parts.query or parts.fragment:
        return None
    return name


class UrlPort(SerialBase):
    """A ``SerialBase`` whose other end is not a tty: ``open`` checks the port is configured and
    not open, then ``_connect``s to the URL; port settings are kept, not applied (the other end
    says what they mean); nothing is held on the way out; no break condition and no modem lines
    (CTS, DSR, CD high, RI low). Subclasses write ``_connect``, ``close``, ``read``, ``write``,
    ``in_waiting`` and ``reset_input_buffer``, and whatever else they do otherwise."""

    def open(self) -> None:
        if self.is_open:
            raise SerialException("Port is already open.")
        if self._port is None:
            raise SerialException("Port must be configured before it can be used.")
        self._connect(str(self._port))
        self.is_open = True

    def _connect(self, url: str) -> None:
        """Reach what ``url`` names; raise a ``SerialException`` naming what is wrong."""
        raise NotImplementedError

    def _reconfigure_port(self) -> None:
        """Nothing to apply: the other end reads the settings it needs."""

    def flush(self) -> None:
        """Writes are handed on at once."""

    def reset_output_buffer(self) -> None:
        """Nothing is held on the way out."""

    @property
    def out_waiting(self) -> int:
        return 0

    def _update_break_state(self) -> None:
        """No break condition."""

    def _update_rts_state(self) -> None:
        """No modem lines."""

    def _update_dtr_state(self) -> None:
        """No modem lines."""

    @property
    def cts(self) -> bool:
        return True

    @property
    def dsr(self) -> bool:
        return True

    @property
    def ri(self) -> bool:
        return False

    @property
    def cd(self) -> bool:
        return True
