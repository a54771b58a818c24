"""Digests of run logs, to check that a mode reproduces logs written by an earlier version.

``log_digests(file)`` reads every message of an MCAP run log and returns, per topic, the number
of messages and a SHA-256 over (run time, canonical JSON of the message) in log order: two logs
with equal digests have the same messages bit for bit (floats are hashed by ``repr``, which JSON
keeps exactly). Metadata (config, versions, clock, log_stats) is not hashed: it names the
version and the date. The digests do not depend on the log's schema version: times are on the
run clock (schema version 2 logs Unix times, ``clock.start_unix_ns`` plus the run clock), a
Foxglove ``timestamp`` (the log time) is hashed as that run time, and ``/path`` (added in
version 2, once per run) is left out, also from the closing record's count of messages.

``python tests/helpers/golden.py OUT.json`` re-records ``tests/data/scale_golden.json``'s runs
with the code checked out (see ``GOLDEN_RUNS``); it was run on main at 572132c, before
``limits.mode`` existed, to record the behaviour that ``limits.mode = "scale"`` keeps.
"""

from __future__ import annotations

import hashlib
import json
import sys
import tempfile
from pathlib import Path
from typing import Any

from amr_hil.log import topics
from amr_hil.log.reader import RunLog

ROOT = Path(__file__).resolve().parents[2]
GOLDEN_FILE = ROOT / "tests" / "data" / "scale_golden.json"

GOLDEN_RUNS: dict[str, list[str]] = {
    # name: amr-hil arguments (the log file is appended as --log FILE)
    "sim paper_3_1": ["sim", "--path", "config/paths/paper_3_1.toml"],
    "sim paper_3_2": ["sim", "--path", "config/paths/paper_3_2.toml"],
    "sim sideways": ["sim", "--path", "config/paths/sideways.toml"],
    "sim equilibrium": ["sim", "--path", "config/paths/equilibrium.toml"],
    "sim square": ["sim", "--path", "config/paths/square.toml"],
    "sim figure_eight": ["sim", "--path", "config/paths/figure_eight.toml"],
    "sim lane_change": ["sim", "--path", "config/paths/lane_change.toml"],
    "sim reverse_parking": ["sim", "--path", "config/paths/reverse_parking.toml"],
    "sim paper_3_2 gamma 2.5 delta 8": [
        "sim",
        "--path",
        "config/paths/paper_3_2.toml",
        "--set",
        "controller.gamma=2.5",
        "--set",
        "controller.delta=8",
    ],
    "lockstep paper_3_1": ["run", "--lockstep", "--path", "config/paths/paper_3_1.toml"],
    "lockstep sideways": ["run", "--lockstep", "--path", "config/paths/sideways.toml"],
    "lockstep equilibrium 3 s": [
        "run",
        "--lockstep",
        "--path",
        "config/paths/equilibrium.toml",
        "--duration",
        "3",
    ],
}


def _canonical(value: Any) -> str:
    return json.dumps(value, sort_keys=True, separators=(",", ":"), allow_nan=True)


def log_digests(file: Path) -> dict[str, list[Any]]:
    """{topic: [message count, sha256 hex]} over every message of the log, in log order."""
    hashes: dict[str, Any] = {}
    counts: dict[str, int] = {}
    paths = 0
    for msg in RunLog(file, progress=False).messages():
        if msg.topic == topics.PATH:
            paths += 1
            continue
        data = dict(msg.data)
        if msg.topic == topics.EVENTS and data.get("event") == "log_closed":
            data["messages"] -= paths
        if "timestamp" in data:
            data["timestamp"] = {"sec": msg.run_time_ns // 10**9, "nsec": msg.run_time_ns % 10**9}
        h = hashes.setdefault(msg.topic, hashlib.sha256())
        h.update(f"{msg.run_time_ns} {_canonical(data)}\n".encode())
        counts[msg.topic] = counts.get(msg.topic, 0) + 1
    return {topic: [counts[topic], hashes[topic].hexdigest()] for topic in sorted(hashes)}


def record(name: str, argv: list[str], folder: Path) -> dict[str, list[Any]]:
    """Run ``amr-hil argv --log FILE`` in-process from the repository root; digest the log."""
    import contextlib
    import io
    import os

    from amr_hil.cli import main

    log = folder / (name.replace(" ", "_") + ".mcap")
    cwd = Path.cwd()
    os.chdir(ROOT)
    try:
        with contextlib.redirect_stdout(io.StringIO()), contextlib.redirect_stderr(io.StringIO()):
            main([*argv, "--log", str(log)])
    finally:
        os.chdir(cwd)
    return log_digests(log)


if __name__ == "__main__":
    out = Path(sys.argv[1]) if len(sys.argv) > 1 else GOLDEN_FILE
    with tempfile.TemporaryDirectory() as tmp:
        result = {name: record(name, argv, Path(tmp)) for name, argv in GOLDEN_RUNS.items()}
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps(result, indent=1, sort_keys=True) + "\n", encoding="utf-8")
    print(f"wrote {out}: {len(result)} runs")
