"""``limits.mode = "scale"`` reproduces the logs of amr-hil before the mode existed, bit for bit.

tests/data/scale_golden.json holds digests of logs written by tests/helpers/golden.py: the sim
runs of the whole suite on main at 572132c (before ``limits.mode``); the lockstep runs were
re-recorded in scale mode at 37af37a, after issue 12 changed the board run on purpose (one more
set-up request, /truth stamped at the sample's board time, a final /link record), which no
controller mode can undo. Each run is repeated here with ``--set limits.mode=scale`` and its
messages must hash the same.
"""

from __future__ import annotations

import json
from pathlib import Path

import pytest
from helpers.golden import GOLDEN_FILE, GOLDEN_RUNS, record

GOLDEN = json.loads(GOLDEN_FILE.read_text(encoding="utf-8"))
FAST_RUN = "sim paper_3_2"


def test_the_golden_file_has_every_run() -> None:
    assert set(GOLDEN) == set(GOLDEN_RUNS)
    assert FAST_RUN in GOLDEN_RUNS


@pytest.mark.parametrize(
    "name",
    [
        # make test-fast keeps one run (the paper's 3.2 path in sim); every other is a whole
        # path run, the lockstep ones through the emulator
        name if name == FAST_RUN else pytest.param(name, marks=pytest.mark.slow)
        for name in sorted(GOLDEN_RUNS)
    ],
)
def test_scale_mode_reproduces_the_log_bit_for_bit(name: str, tmp_path: Path) -> None:
    digests = record(name, [*GOLDEN_RUNS[name], "--set", "limits.mode=scale"], tmp_path)
    assert digests == GOLDEN[name]
