"""Campaign throughput: lockstep runs per minute on 1 and 2 process-pool workers and on a
2-worker Dask LocalCluster, and the scaling from 1 to 2 workers.

Each run is ``amr_hil.campaign.runner.run_one`` (lockstep run + figures from its log) of the
section 3.1 path with the default config (to its end: about 3.9 s of robot time). Every
executor is warmed up first (each worker runs one run untimed: imports, first log), then
``--runs`` runs are timed from the first submission to the last result. The three executors
take turns ``--repeat`` times and the best rate of each is printed (the machine is shared:
others' load only ever slows a rate down). The machine-speed reference (bench/machine.py) is
printed before and after.

Run: ``.venv/bin/python bench/sweep.py [--runs 8] [--repeat 3]``
"""

from __future__ import annotations

import argparse
import os
import time
from concurrent.futures import Executor, wait
from pathlib import Path

# One OpenBLAS thread, as `amr-hil sweep` sets (amr_hil.cli.SINGLE_BLAS_THREAD), before numpy
# loads; the workers inherit it.
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

from machine import reference_line

from amr_hil.campaign.executors import open_executor
from amr_hil.campaign.runner import run_one
from amr_hil.campaign.spec import RunInput
from amr_hil.config import Config
from amr_hil.path import load_path

ROOT = Path(__file__).resolve().parents[1]
PATH = ROOT / "config" / "paths" / "paper_3_1.toml"


def runs_per_minute(executor: Executor, workers: int, runs: int) -> float:
    path = load_path(PATH)
    inputs = [RunInput(i, {}, Config(), path) for i in range(runs + workers)]
    wait([executor.submit(run_one, run) for run in inputs[:workers]])  # warm-up
    start = time.perf_counter()
    rows = [f.result() for f in [executor.submit(run_one, run) for run in inputs[workers:]]]
    elapsed = time.perf_counter() - start
    errors = [row["error"] for row in rows if row["error"]]
    assert not errors, errors
    return runs / elapsed * 60.0


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--runs", type=int, default=8, help="timed runs per executor")
    parser.add_argument("--repeat", type=int, default=3, help="turns of the three executors")
    args = parser.parse_args()
    print(reference_line())
    print(
        f"{args.runs} lockstep runs of {PATH.name} (to its end) per executor, "
        f"best of {args.repeat} turns"
    )
    results: dict[str, float] = {}
    executors = (
        ("process pool, 1 worker ", None, 1),
        ("process pool, 2 workers", None, 2),
        ("Dask LocalCluster, 2 workers", "local-dask", 2),
    )
    for _ in range(args.repeat):
        for label, url, workers in executors:
            with open_executor(url, workers) as (executor, _info):
                rate = runs_per_minute(executor, workers, args.runs)
            results[label] = max(results.get(label, 0.0), rate)
    for label, _, _ in executors:
        print(f"  {label:<29} {results[label]:7.1f} runs/min")
    one = results["process pool, 1 worker "]
    pool2, dask2 = results["process pool, 2 workers"], results["Dask LocalCluster, 2 workers"]
    print(f"  scaling 1 -> 2 workers: process pool {pool2 / one:.2f}x, "
          f"LocalCluster {dask2 / one:.2f}x (vs 1 pool worker)")
    print(reference_line())


if __name__ == "__main__":
    main()
