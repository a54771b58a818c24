"""Emulated boards by name, for what opens them by name: pyserial URL handlers (``amrsim://NAME``)
and python-can channels (``can.Bus(interface="amrsim", channel=NAME)``).

One ``BoardRegistry`` per kind of board, process-wide, guarded by one lock. Nothing here reads a
clock or touches a port.
"""

from __future__ import annotations

import re
import threading
from collections.abc import Callable
from typing import Generic, TypeVar

NAME = re.compile(r"[A-Za-z0-9._-]+")
"""A name that is the whole netloc of ``amrsim://NAME`` and a python-can channel."""

BoardT = TypeVar("BoardT")


class BoardRegistry(Generic[BoardT]):
    """Boards of one ``kind`` (e.g. ``"lockstep board"``) by name.

    Errors are ``error(message)``; a failed ``lookup`` names the registered boards, then
    ``lookup_hint``.
    """

    def __init__(
        self, kind: str, error: Callable[[str], Exception], *, lookup_hint: str = ""
    ) -> None:
        self.kind = kind
        self._error = error
        self._lookup_hint = lookup_hint
        self._boards: dict[str, BoardT] = {}
        self._lock = threading.Lock()

    def add(self, name: str, board: BoardT, *, current: str | None = None) -> None:
        """Register ``board`` as ``name``; ``current`` is the name it already has, if any."""
        if not isinstance(name, str) or not NAME.fullmatch(name):
            raise self._error(f"{self.kind} name {name!r}: use letters, digits, '.', '-', '_'")
        with self._lock:
            other = self._boards.get(name)
            if other is not None and other is not board:
                raise self._error(f"{self.kind} name {name!r} is already registered")
            if current is not None and current != name:
                raise self._error(
                    f"this {self.kind} is already registered as {current!r}; "
                    f"unregister it before registering it as {name!r}"
                )
            self._boards[name] = board

    def remove(self, name: str | None, board: BoardT) -> None:
        """Forget ``name`` if it is ``board``'s."""
        with self._lock:
            if name is not None and self._boards.get(name) is board:
                del self._boards[name]

    def lookup(self, name: str) -> BoardT:
        """The board registered as ``name``; the error names the registered ones if none."""
        with self._lock:
            board = self._boards.get(name)
            known = ", ".join(sorted(self._boards)) or "none"
        if board is None:
            raise self._error(
                f"no {self.kind} registered as {name!r} (registered: {known}){self._lookup_hint}"
            )
        return board
