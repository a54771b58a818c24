"""A machine-speed reference printed beside every benchmark figure: the time of a fixed
pure-Python loop, so that figures from different machines (or a busy and a quiet one) compare.

``reference_s()`` is the best of 5 times of the same loop (integer and float arithmetic, a
list, a dict, attribute access and calls: what the stack's Python does). ``Figures`` collects a
script's headline figures, each with the reference measured right after it (the machine is
shared: its speed changes during a run), and prints them as one table at the end.
"""

from __future__ import annotations

import time


class _Point:
    __slots__ = ("x", "y")

    def __init__(self, x: float, y: float) -> None:
        self.x = x
        self.y = y


def _loop() -> float:
    acc = 0.0
    table: dict[int, float] = {}
    items: list[_Point] = []
    for i in range(100_000):
        p = _Point(i * 0.5, i & 0xFF)
        acc += p.x * 1e-6 - p.y
        table[i & 0x3FF] = acc
        if i & 0xF == 0:
            items.append(p)
    return acc + len(items) + len(table)


def reference_s(repeats: int = 5) -> float:
    """Best-of-``repeats`` wall time of the fixed loop [s]."""
    best = float("inf")
    for _ in range(repeats):
        start = time.perf_counter()
        _loop()
        best = min(best, time.perf_counter() - start)
    return best


def reference_line() -> str:
    return (
        f"machine-speed reference: fixed pure-Python loop {reference_s() * 1e3:.1f} ms "
        "(bench/machine.py; smaller is a faster machine)"
    )


class Figures:
    """Headline figures, each printed beside the machine-speed reference taken just after it."""

    def __init__(self, title: str) -> None:
        self.title = title
        self._rows: list[tuple[str, str, float]] = []

    def add(self, name: str, value: str) -> None:
        self._rows.append((name, value, reference_s(3)))

    def print(self) -> None:
        width = max((len(name) for name, _, _ in self._rows), default=0)
        values = max((len(value) for _, value, _ in self._rows), default=0)
        print(f"{self.title} (reference: bench/machine.py's loop, measured after each figure)")
        for name, value, ref_s in self._rows:
            print(f"  {name:<{width}}  {value:<{values}}  [reference {ref_s * 1e3:.1f} ms]")


if __name__ == "__main__":
    print(reference_line())
