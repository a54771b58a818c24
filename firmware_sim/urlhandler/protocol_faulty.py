"""pyserial URL handler ``faulty://``: any other port, with a seeded faulty line in between.

URL form (pyserial's ``scheme://`` syntax; the options are the query, ``url=`` comes last and
takes the rest verbatim, so the inner URL may have options of its own)::

    faulty://?flip=0.01&drop=0.01&delay=0.01&delay_ms=0-20&dup=0.005&seed=1&url=/dev/ttyUSB0
    faulty://?flip=0.01&seed=3&url=amrsim://NAME

``flip`` is the probability per byte of one flipped bit, ``drop``, ``delay`` and ``dup`` are
probabilities per chunk, ``delay_ms`` the range of a delay, ``seed`` the random seed
(``amr_hil_firmware_sim.faults``). A chunk is one ``write`` towards the board, and what one
read finds waiting from it (a reply, usually). Both directions get the same options, each its
own random stream.

Time. A delayed chunk is held and handed on once its time has come, on the next ``write``,
``read`` or ``in_waiting``; ``read`` waits for it within its timeout. When the inner port has a
``clock`` (``amrsim://``: the lockstep board's virtual clock) the line uses it: delays and read
timeouts then pass in virtual time, and a lockstep run with faults is as deterministic as one
without (a reply that never comes costs its timeout in virtual time, not a wall-clock stall).
Otherwise it is the wall clock, polling the inner port every ``POLL_S``. Held bytes not yet due
when the port is closed are lost with it.
"""

from __future__ import annotations

import time
from collections import deque
from typing import Any, Protocol

import serial
from serial.serialutil import PortNotOpenError, SerialBase, to_bytes

from amr_hil_firmware_sim.faults import (
    FaultSpec,
    FaultSpecError,
    FaultyLine,
    apply_flips,
    split_options,
)
from amr_hil_firmware_sim.urlhandler.base import UrlPort

SCHEME = "faulty://"
POLL_S = 0.001
"""How long one wait on a wall-clock inner port may block [s]: the resolution of delays."""
TO_BOARD, FROM_BOARD = 0, 1


def parse_url(url: str) -> tuple[FaultSpec, str]:
    """(faults, inner URL) of ``faulty://?OPTIONS&url=INNER``; ``FaultSpecError`` otherwise."""
    if not url.lower().startswith(SCHEME) or not url[len(SCHEME) :].startswith("?"):
        raise FaultSpecError(
            f"{url!r}: expected faulty://?OPTIONS&url=INNER_URL, e.g. "
            "faulty://?flip=0.01&drop=0.01&seed=1&url=/dev/ttyUSB0"
        )
    options, inner = split_options(url[len(SCHEME) + 1 :], "url", url)
    if not inner:
        raise FaultSpecError(f"{url!r}: no url=INNER_URL (the port behind the faults) at the end")
    if inner.lower().startswith(SCHEME):
        raise FaultSpecError(f"{url!r}: the inner URL is faulty:// again; give one set of options")
    return FaultSpec.from_options(options, url), inner


class _Timeline(Protocol):
    def now_s(self) -> float: ...
    def wait(self, inner: SerialBase, until_s: float | None) -> bytes: ...


class _WallTime:
    """The wall clock; waits block in the inner port's read for at most ``POLL_S``."""

    def now_s(self) -> float:
        return time.monotonic()

    def wait(self, inner: SerialBase, until_s: float | None) -> bytes:
        return inner.read(1)


class _InnerClock:
    """The inner port's own clock (``now_s``, ``sleep_until``): a lockstep board's."""

    def __init__(self, clock: Any) -> None:
        self.clock = clock

    def now_s(self) -> float:
        return float(self.clock.now_s())

    def wait(self, inner: SerialBase, until_s: float | None) -> bytes:
        inner.timeout = None if until_s is None else max(0.0, until_s - self.clock.now_s())
        data = inner.read(1)  # moves the clock while a reply is on its way
        if not data and until_s is not None:
            self.clock.sleep_until(until_s)
        return data


class Serial(UrlPort):
    """A serial port whose bytes cross a ``FaultyLine`` each way to an inner port (which keeps
    the settings it was opened with); no modem lines through the fault line."""

    def __init__(self, *args: Any, **kwargs: Any) -> None:
        self.inner: SerialBase | None = None
        self.spec = FaultSpec()
        self.to_board = FaultyLine(self.spec, TO_BOARD)
        self.from_board = FaultyLine(self.spec, FROM_BOARD)
        self._time: _Timeline = _WallTime()
        self._to_board: deque[tuple[float, bytes]] = deque()
        self._from_board: deque[tuple[float, bytes]] = deque()
        self._ready = bytearray()
        super().__init__(*args, **kwargs)

    def _connect(self, url: str) -> None:
        spec, inner_url = parse_url(url)
        inner = serial.serial_for_url(
            inner_url,
            baudrate=self._baudrate,
            timeout=POLL_S,
            write_timeout=self._write_timeout,
            exclusive=self._exclusive,
        )
        clock = getattr(inner, "clock", None)
        self._time = _InnerClock(clock) if clock is not None else _WallTime()
        self.inner, self.spec = inner, spec
        self.to_board = FaultyLine(spec, TO_BOARD)
        self.from_board = FaultyLine(spec, FROM_BOARD)
        self._to_board.clear()
        self._from_board.clear()
        self._ready.clear()

    def close(self) -> None:
        self.is_open = False
        if self.inner is not None:
            self.inner.close()
            self.inner = None

    def _inner(self) -> SerialBase:
        if not self.is_open or self.inner is None:
            raise PortNotOpenError()
        return self.inner

    # -- the line ---------------------------------------------------------------------------

    def _pump(self, first: bytes = b"") -> None:
        """Hand on what is due each way; take what the inner port has (plus ``first``, read
        just before) as one chunk from the board."""
        inner = self._inner()
        now_s = self._time.now_s()
        while self._to_board and self._to_board[0][0] <= now_s:
            inner.write(self._to_board.popleft()[1])
        waiting = inner.in_waiting
        data = first + (inner.read(waiting) if waiting else b"")
        if data:
            verdict = self.from_board.pass_chunk(len(data), now_s)
            damaged = apply_flips(data, verdict.flips)
            self._from_board.extend((verdict.release_s, damaged) for _ in range(verdict.copies))
        while self._from_board and self._from_board[0][0] <= now_s:
            self._ready += self._from_board.popleft()[1]

    def _next_release_s(self) -> float | None:
        times = [q[0][0] for q in (self._to_board, self._from_board) if q]
        return min(times) if times else None

    def write(self, data: bytes) -> int:  # type: ignore[override]
        payload = to_bytes(data)
        self._inner()
        if payload:
            verdict = self.to_board.pass_chunk(len(payload), self._time.now_s())
            damaged = apply_flips(payload, verdict.flips)
            self._to_board.extend((verdict.release_s, damaged) for _ in range(verdict.copies))
            self._pump()
        return len(payload)

    def flush(self) -> None:
        self._inner().flush()

    @property
    def in_waiting(self) -> int:
        self._pump()
        return len(self._ready)

    def read(self, size: int = 1) -> bytes:
        """Up to ``size`` bytes within the timeout, on the line's time (see the module doc)."""
        out = bytearray()
        deadline_s = None if self._timeout is None else self._time.now_s() + self._timeout
        first = b""
        last = False
        while True:
            self._pump(first)
            take = min(size - len(out), len(self._ready))
            out += self._ready[:take]
            del self._ready[:take]
            if len(out) >= size or self._timeout == 0 or last:
                return bytes(out)
            if deadline_s is not None and self._time.now_s() >= deadline_s:
                return bytes(out)
            times = [t for t in (deadline_s, self._next_release_s()) if t is not None]
            until_s = min(times) if times else None
            first = self._time.wait(self._inner(), until_s)
            # No timeout and nothing held: on a lockstep board nothing more will ever come.
            last = not first and until_s is None and isinstance(self._time, _InnerClock)

    def reset_input_buffer(self) -> None:
        self._inner().reset_input_buffer()
        self._ready.clear()
        self._from_board.clear()

    def reset_output_buffer(self) -> None:
        self._inner().reset_output_buffer()
        self._to_board.clear()

    @property
    def out_waiting(self) -> int:
        return sum(len(data) for _, data in self._to_board)
