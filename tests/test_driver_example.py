"""docs/driver.md's example runs as written against `amr-hil emulate --pty` (a real pty)."""

from __future__ import annotations

import re
import subprocess
import sys

import pytest
from helpers.paths import AMR_HIL, ROOT

pytestmark = pytest.mark.realtime



def _example() -> str:
    text = (ROOT / "docs" / "driver.md").read_text()
    blocks = re.findall(r"```python\n(.*?)```", text, flags=re.S)
    assert len(blocks) == 1, "docs/driver.md has one python example"
    return blocks[0]


def test_the_example_is_ten_lines_of_code() -> None:
    code = [line for line in _example().splitlines() if line.strip()]
    assert len(code) <= 12, code


def test_the_driver_example_runs_against_the_emulated_board() -> None:
    emulator = subprocess.Popen(
        [*AMR_HIL, "emulate", "--pty", "--set", "board.watchdog_s=1.0"],
        cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
    )  # fmt: skip
    try:
        assert emulator.stdout is not None
        port = emulator.stdout.readline().strip()
        assert port.startswith("/dev/"), port
        code = _example().replace('"/dev/ttyUSB0"', repr(port))
        # The example alone, in a fresh interpreter, outside the repository.
        run = subprocess.run(
            [sys.executable, "-c", code], capture_output=True, text=True, timeout=60, cwd="/"
        )
        assert run.returncode == 0, run.stderr
        left, right, board_time = (int(x) for x in run.stdout.split())
        assert board_time > 0
        # One 10 ms-old CYCLE at 0.2 m/s from rest: the wheels have barely started, and the
        # mirrored right wheel (default wiring) counts the other way or not yet.
        assert abs(left) < 200 and abs(right) < 200
    finally:
        emulator.terminate()
        emulator.wait(timeout=10)
