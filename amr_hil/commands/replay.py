"""`amr-hil replay LOG.mcap`: summary table, --json, --plot DIR, --rerun FILE.rrd, --resim,
--live (serve the recorded run to Foxglove / rerun at ``--speed`` times its pace).

The log's own config and path are used; ``--config`` / ``--set`` override them for ``--resim``
only (a "what if" re-simulation that is expected to diverge). Exit status: 0, or 1 when
``--resim`` finds a divergence; a damaged log replays up to the damage with a warning.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
from pathlib import Path
from typing import Any

from amr_hil.config import read_toml
from amr_hil.live import LiveSession, add_live_arguments
from amr_hil.replay.data import load_run
from amr_hil.replay.resim import parse_overrides, resimulate
from amr_hil.replay.summary import format_summary, summarize


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("log", type=Path, help="MCAP run log (from `amr-hil sim` or `run`)")
    parser.add_argument("--json", action="store_true", help="print the summary as JSON")
    parser.add_argument("--plot", type=Path, metavar="DIR", help="write the figures into DIR")
    add_plot_format(parser)
    parser.add_argument("--rerun", type=Path, metavar="FILE.rrd", help="write a rerun recording")
    parser.add_argument("--spawn", action="store_true", help="open the run in a rerun viewer")
    parser.add_argument(
        "--resim",
        action="store_true",
        help="re-run the logged inputs through the controller; exit 1 on any difference",
    )
    add_live_arguments(parser, default_choice="foxglove")
    parser.add_argument(
        "--speed",
        type=_speed,
        default=1.0,
        metavar="X",
        help="--live: play at X times the recorded pace (default 1)",
    )
    progress = parser.add_mutually_exclusive_group()
    progress.add_argument(
        "--progress", dest="progress", action="store_true", default=None, help="progress bar"
    )
    progress.add_argument("--no-progress", dest="progress", action="store_false")


def _speed(text: str) -> float:
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a number, got {text!r}") from None
    if not (value > 0.0 and math.isfinite(value)):
        raise argparse.ArgumentTypeError(f"must be a finite factor > 0, got {text!r}")
    return value


def live_replay(args: argparse.Namespace) -> int:
    """``--live``: serve the log as recorded; motions and wheel units from its own metadata."""
    from amr_hil.config import config_from_mapping
    from amr_hil.live.replay import serve_replay
    from amr_hil.log import RunLog
    from amr_hil.settings import wheel_units

    log = RunLog(args.log, progress=False)
    path = log.metadata_json("path")
    motions = [
        (float(m.get("x", 0.0)), float(m.get("y", 0.0)), float(m.get("theta", 0.0)))
        for m in path.get("motion", [])
        if isinstance(m, dict)
    ]
    config = config_from_mapping(log.metadata_json("config"))
    session = LiveSession.from_args(
        args, motions=motions, counts_per_m=wheel_units(config).counts_per_m
    )
    assert session is not None
    count, lines = serve_replay(args.log, session, speed=args.speed, warn=warn)
    print(f"replayed {count} messages of {args.log} at {args.speed:g}x")
    for line in lines:
        print(f"  {line}")
    return 0


PLOT_FORMATS = ("png", "svg", "pdf")


def add_plot_format(parser: argparse.ArgumentParser) -> None:
    """``--plot-format png|svg|pdf`` (PNG at 150 dpi; the others are vector)."""
    parser.add_argument(
        "--plot-format",
        choices=PLOT_FORMATS,
        default="png",
        help="file format of the --plot figures (default png, 150 dpi)",
    )


def warn(text: str) -> None:
    print(f"amr-hil: warning: {text}", file=sys.stderr)


def resim_overrides(args: argparse.Namespace) -> dict[str, dict[str, Any]]:
    """--config FILE tables, then --set overrides, as nested tables over the logged config."""
    out: dict[str, dict[str, Any]] = {}
    if getattr(args, "config", None) is not None:
        for name, table in read_toml(args.config, "config").items():
            out.setdefault(name, {}).update(table if isinstance(table, dict) else {})
    for section, table in parse_overrides(getattr(args, "overrides", []) or []).items():
        out.setdefault(section, {}).update(table)
    return out


def main(args: argparse.Namespace) -> int:
    if args.live is not None:
        return live_replay(args)
    overrides = resim_overrides(args)
    if overrides and not args.resim:
        warn("--config/--set only change --resim; the summary uses the log as recorded")
    if args.rerun is not None or args.spawn:
        from amr_hil.replay import rerun_export

        rerun_export.require()
    run = load_run(args.log, progress=args.progress, on_warning=warn)
    summary = summarize(run)
    outputs: dict[str, Any] = {"summary": summary.to_dict()}
    if args.plot is not None:
        from amr_hil.replay.figures import write_figures

        figures = write_figures([run], args.plot, args.plot_format)
        outputs["figures"] = [str(p) for p in figures]
    if args.rerun is not None or args.spawn:
        from amr_hil.replay.rerun_export import export

        export(run, args.rerun, spawn=args.spawn)
        if args.rerun is not None:
            outputs["rerun"] = str(args.rerun)
    status = 0
    resim = None
    if args.resim:
        resim = resimulate(args.log, overrides=overrides, progress=args.progress)
        outputs["resim"] = {
            "source": resim.source,
            "steps": resim.steps,
            "values_compared": resim.values_compared,
            "identical": resim.identical,
            "divergence": None
            if resim.divergence is None
            else {
                "t_s": resim.divergence.t_s,
                "topic": resim.divergence.topic,
                "field": resim.divergence.field,
                "logged": resim.divergence.logged,
                "resim": resim.divergence.resim,
            },
        }
        status = 0 if resim.identical else 1
    if args.json:
        print(json.dumps(outputs, indent=2, default=str))
    else:
        print(format_summary(summary))
        for fig in outputs.get("figures", []):
            print(f"figure: {fig}")
        if "rerun" in outputs:
            print(f"rerun recording: {outputs['rerun']}")
        if resim is not None:
            print(resim.describe())
    return status
