"""``amr-hil run``'s status line: fitted to the terminal, on stderr, redrawn in place, silent
off a terminal; ``run --json`` on stdout."""

from __future__ import annotations

import fcntl
import json
import os
import pty
import re
import struct
import subprocess
import termios
from pathlib import Path

import pytest
from helpers.paths import AMR_HIL, PATH_3_1, PATH_3_2, ROOT

from amr_hil.commands.run import StatusLine, status_fields, status_text
from amr_hil.kinematics import Pose2D
from amr_hil.loop import Progress

WIDE = Progress(123.456, 6, 7, Pose2D(-12.345, 10.5, -3.14159), -0.5, -1.25, False)
ERASE = "\x1b[K"
WARNING = re.compile(r"amr-hil run: warning: [^\n]*\n")


def test_status_text_fits_every_width_and_keeps_the_first_fields() -> None:
    fields = status_fields(WIDE)
    full = "  ".join(fields)
    assert len(full) > 79  # all fields do not fit an 80-column terminal
    prefixes = {"  ".join(fields[:k]) for k in range(1, len(fields) + 1)}
    for columns in range(1, 200):
        text = status_text(WIDE, columns)
        assert len(text) <= max(1, columns - 1), columns
        # Whole fields from the first on; only the first is cut, on a very narrow terminal.
        assert text in prefixes or (fields[0].startswith(text) and columns - 1 < len(fields[0]))
    assert status_text(WIDE, 200) == full
    at_80 = status_text(WIDE, 80)
    assert at_80.startswith("t 123.46 s  motion 6/6  x -12.345 y +10.500 m")
    assert "omega" not in at_80
    stopping = Progress(1.0, 2, 7, WIDE.pose, 0.0, 0.0, True)
    assert status_text(stopping, 80).startswith("t   1.00 s  stopping  x")


class _Tty:
    def __init__(self) -> None:
        self.out: list[str] = []

    def isatty(self) -> bool:
        return True

    def write(self, text: str) -> None:
        self.out.append(text)

    def flush(self) -> None:
        pass


def test_redraws_in_place_at_most_every_period_and_follows_the_width() -> None:
    now = [0.0]
    width = [80]
    tty = _Tty()
    line = StatusLine(tty, columns=lambda: width[0], clock=lambda: now[0],  # type: ignore[arg-type]
                      period_s=0.1)  # fmt: skip
    line(WIDE)
    now[0] = 0.05
    line(WIDE)  # too soon: not drawn
    width[0] = 40
    now[0] = 0.2
    line(WIDE)
    line.clear()
    assert tty.out == [f"\r{status_text(WIDE, 80)}{ERASE}", f"\r{status_text(WIDE, 40)}{ERASE}",
                       f"\r{ERASE}"]  # fmt: skip


def _run_on_pty(columns: int, *extra: str, tmp_path: Path) -> tuple[int, str, str]:
    """``amr-hil run --lockstep`` (the 3.2 path: seconds of wall time, many redraws) with stderr on
    a pty of ``columns`` x 24 and stdout a pipe."""
    master, slave = pty.openpty()
    fcntl.ioctl(slave, termios.TIOCSWINSZ, struct.pack("HHHH", 24, columns, 0, 0))
    env = {k: v for k, v in os.environ.items() if k not in ("COLUMNS", "LINES")}
    proc = subprocess.Popen(
        [*AMR_HIL, "run", "--lockstep", "--path", str(PATH_3_2),
         "--log", str(tmp_path / f"run{columns}.mcap"), *extra],
        cwd=ROOT, env=env, stdin=subprocess.DEVNULL, stdout=subprocess.PIPE, stderr=slave,
    )  # fmt: skip
    os.close(slave)
    chunks: list[bytes] = []
    while True:
        try:
            data = os.read(master, 65536)
        except OSError:  # EIO: the child closed its end
            break
        if not data:
            break
        chunks.append(data)
    os.close(master)
    assert proc.stdout is not None
    out = proc.stdout.read().decode()
    proc.stdout.close()
    return proc.wait(timeout=60), out, b"".join(chunks).decode()


@pytest.mark.realtime
@pytest.mark.parametrize("columns", [80, 50])
def test_status_line_stays_on_one_line_of_the_terminal(columns: int, tmp_path: Path) -> None:
    status, out, err = _run_on_pty(columns, tmp_path=tmp_path)
    assert status == 0, err
    err = WARNING.sub("", err)  # the path's own warnings (a loop off the line), whole lines
    # Each redraw is \r, the text, erase-to-end-of-line; none is wider than the terminal's
    # columns - 1, so the terminal never wraps it: the line is overwritten, not repeated.
    status_part, _, rest = err.rpartition(f"\r{ERASE}")
    redraws = [r for r in status_part.split("\r") if r]
    assert len(redraws) >= 5, err
    for redraw in redraws:
        assert redraw.endswith(ERASE) and "\n" not in redraw, repr(redraw)
        text = redraw.removesuffix(ERASE)
        assert 0 < len(text) <= columns - 1, repr(text)
        assert re.match(r"t +\d+\.\d\d s", text), text
    assert rest.replace("\r\n", "\n") == "" and "amr-hil run: path complete" in out
    assert "\r" not in out and "t   " not in out  # the summary is plain text on stdout


@pytest.mark.realtime
def test_no_status_line_off_a_terminal_and_json_on_stdout(tmp_path: Path) -> None:
    done = subprocess.run(
        [*AMR_HIL, "run", "--lockstep", "--path", str(PATH_3_1), "--log",
         str(tmp_path / "run.mcap"), "--json"],
        cwd=ROOT, capture_output=True, text=True, timeout=120,
    )  # fmt: skip
    assert done.returncode == 0, done.stderr
    # No status line into a pipe: the path's warnings and the closing line only.
    assert WARNING.sub("", done.stderr) == "amr-hil run: path complete\n"
    assert "\r" not in done.stderr
    summary = json.loads(done.stdout)
    assert summary["ended"] == "path_complete" and summary["exit_status"] == 0
    assert summary["motions_reached"] == summary["motions"] == 1
    assert summary["odometry"]["distance_to_last_motion_m"] < 0.01
    assert summary["log"] == {"file": str(tmp_path / "run.mcap"), "messages": summary["log"][
        "messages"], "dropped": 0, "failure": None}  # fmt: skip
    assert summary["timing"]["rate_hz"] == 100.0 and summary["cycles"] > 100
