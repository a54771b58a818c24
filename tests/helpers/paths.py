"""Constants the tests share: the repository's paths, the CLI as a command, a short path file.

Import them from here (``from helpers.paths import ROOT, PATH_3_2``; tests/ is on sys.path);
fixtures are in tests/conftest.py.
"""

from __future__ import annotations

import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]
"""The repository's root (the checkout the tests run from)."""
PATHS = ROOT / "config" / "paths"
PATH_3_1 = PATHS / "paper_3_1.toml"
"""The paper's section 3.1 path: one motion."""
PATH_3_2 = PATHS / "paper_3_2.toml"
"""The paper's section 3.2 path: six motions (the default of ``amr-hil run``)."""
TEST_DATA = ROOT / "tests" / "data"
PROTOCOL_VECTORS = ROOT / "docs" / "protocol_vectors.json"
AMR_HIL = [sys.executable, "-m", "amr_hil"]
"""The CLI in a subprocess, on this interpreter."""

SHORT_PATH = """
[[motion]]
x = 0.0
y = 0.0
theta = 0.0
v = 0.0

[[motion]]
x = 0.3
y = 0.0
theta = 0.0
v = 0.0
eps = 0.01
"""
"""Two motions, 0.3 m straight ahead to a stop: a run of a few seconds."""
