"""`amr-hil compare A.mcap B.mcap ...`: overlaid figures and the differences to the first log."""

from __future__ import annotations

import argparse
import dataclasses
import json
import math
from pathlib import Path

from amr_hil.commands.replay import add_plot_format, warn
from amr_hil.replay.compare import compare_runs, format_comparison
from amr_hil.replay.data import load_run
from amr_hil.replay.summary import summarize
from amr_hil.replay.twin import format_twin, twin_check


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("logs", type=Path, nargs="+", metavar="LOG", help="two or more logs")
    parser.add_argument("--plot", type=Path, metavar="DIR", help="write overlaid figures")
    add_plot_format(parser)
    parser.add_argument("--json", action="store_true", help="print the comparison as JSON")
    parser.add_argument(
        "--window", type=float, default=0.5, metavar="S",
        help="half-width of the window around each motion switch [s] (default 0.5)",
    )  # fmt: skip
    progress = parser.add_mutually_exclusive_group()
    progress.add_argument("--progress", dest="progress", action="store_true", default=None)
    progress.add_argument("--no-progress", dest="progress", action="store_false")


def main(args: argparse.Namespace) -> int:
    from amr_hil.errors import AmrHilError

    if len(args.logs) < 2:
        raise AmrHilError(f"needs at least two logs to compare, got {len(args.logs)}")
    if not (args.window > 0.0 and math.isfinite(args.window)):
        raise AmrHilError(f"--window must be a finite time > 0 s, got {args.window}")
    if args.config is not None or args.overrides:
        warn("--config/--set change nothing here: each log is compared as recorded")
    runs = [load_run(f, progress=args.progress, on_warning=warn) for f in args.logs]
    pairs = compare_runs(runs, window_s=args.window)
    twins = [twin_check(runs[0], other) for other in runs[1:]]
    figures: list[str] = []
    if args.plot is not None:
        from amr_hil.replay.figures import write_figures

        figures = [str(p) for p in write_figures(runs, args.plot, args.plot_format)]
    if args.json:
        out = {
            "runs": [summarize(r).to_dict() for r in runs],
            "comparisons": [p.to_dict() for p in pairs],
            "twin": [dataclasses.asdict(t) for t in twins],
            "figures": figures,
        }
        print(json.dumps(out, indent=2, default=str))
    else:
        print(format_comparison(pairs))
        for twin in twins:
            print(format_twin(twin))
        for fig in figures:
            print(f"figure: {fig}")
    return 0
