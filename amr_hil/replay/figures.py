"""Figures in the spirit of the paper's figs. 5-8, for one run or several overlaid.

``trajectory`` (the plane, with the motions and their headings; ground truth and odometry),
``speeds`` (v and omega), ``heading`` (theta, with the motions' headings on the right axis),
``errors`` (a and alpha), ``wheels`` (commanded and measured rim speeds, and their difference).
Motion switches are dotted vertical lines.

Every pair drawn together has its own colour and line style: per run, ``PAIRS[i]`` gives two
colours (truth and odometry, commanded and measured, left and right), solid for the first and
dashed for the second; with several runs each line's legend names its run as well as what it
is. The figures are made with matplotlib's object API (``matplotlib.figure.Figure``): no pyplot,
no backend is chosen or changed. ``constrained`` layout keeps labels inside the figure. PNG at
``PNG_DPI``; ``svg`` and ``pdf`` are vector.
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np
from matplotlib.figure import Figure

from amr_hil.errors import AmrHilError
from amr_hil.replay.data import RunData
from amr_hil.replay.summary import measured_wheel_speeds, odom_drift, summarize, wheel_speeds

MAX_POINTS = 20_000
PNG_DPI = 150
FORMATS = ("png", "svg", "pdf")
PAIRS = (
    ("tab:blue", "tab:orange"),
    ("tab:green", "tab:red"),
    ("tab:purple", "tab:brown"),
    ("tab:pink", "tab:olive"),
    ("tab:cyan", "tab:gray"),
)
"""Colours of the two lines of a pair (truth/odometry, commanded/measured, left/right), by run."""
RUN_COLORS = ("tab:blue", "tab:orange", "tab:green", "tab:red", "tab:purple", "tab:brown")
"""One colour per run where a run draws a single line (speeds, errors)."""
SECOND = "--"
"""Line style of the second line of a pair."""


def _thin(*arrays: np.ndarray) -> list[np.ndarray]:
    n = len(arrays[0])
    step = max(1, n // MAX_POINTS)
    return [a[::step] for a in arrays]


def _pair(i: int) -> tuple[str, str]:
    return PAIRS[i % len(PAIRS)]


def _who(runs: Sequence[RunData], run: RunData, what: str) -> str:
    """A legend entry: what the line is, and which run when there are several."""
    return what if len(runs) == 1 else f"{Path(run.file).name}: {what}"


def _switches(ax: Any, run: RunData, *, label: bool = False) -> None:
    first = label
    for arrival in summarize(run).arrivals:
        if arrival.t_s is not None:
            ax.axvline(arrival.t_s, color="0.6", lw=0.8, ls=":", zorder=0,
                       label="motion reached" if first else None)  # fmt: skip
            first = False


def _subtitle(fig: Figure, runs: Sequence[RunData]) -> None:
    names = ", ".join(Path(r.file).name for r in runs)
    fig.supxlabel(f"log: {names}", fontsize=8, color="0.35")


def _figure(rows: int = 1, *, height: float = 2.9, width: float = 9.0, **kw: Any) -> Any:
    fig = Figure(figsize=(width, height * rows), layout="constrained")
    axes = fig.subplots(rows, 1, squeeze=False, **kw)[:, 0]
    return fig, axes


def _save(fig: Figure, file: Path) -> Path:
    try:
        fig.savefig(file, dpi=PNG_DPI)
    except OSError as err:
        raise AmrHilError(f"--plot {file}: cannot be written ({err.strerror})") from None
    return file


def trajectory(runs: Sequence[RunData], file: Path) -> Path:
    both = [r for r in runs if len(r.truth["t"]) and len(r.odom["t"])]
    fig = Figure(figsize=(8.0, 8.8 if both else 6.8), layout="constrained")
    if both:
        ax, ax_d = fig.subplots(2, 1, gridspec_kw={"height_ratios": [3.2, 1.0]})
    else:
        ax, ax_d = fig.subplots(1, 1), None
    motions = runs[0].motions()
    if motions:
        xs = np.array([m["x"] for m in motions])
        ys = np.array([m["y"] for m in motions])
        th = np.array([m["theta"] for m in motions])
        span = max(np.ptp(xs), np.ptp(ys), 0.5)
        ax.plot(xs, ys, color="0.75", lw=1, ls=":", zorder=1, label="motions, in order")
        ax.quiver(xs, ys, np.cos(th), np.sin(th), angles="xy", scale_units="xy",
                  scale=8.0 / span, width=0.004, color="k", zorder=4,
                  label="motion heading")  # fmt: skip
        ax.scatter(xs, ys, s=30, color="k", zorder=5)
        for i, m in enumerate(motions):
            ax.annotate(f"{i}", (m["x"], m["y"]), textcoords="offset points", xytext=(6, -12),
                        fontsize=10, fontweight="bold", annotation_clip=False)  # fmt: skip
    for i, run in enumerate(runs):
        first, second = _pair(i)
        if len(run.truth["t"]):
            x, y = _thin(run.truth["x"], run.truth["y"])
            ax.plot(x, y, color=first, lw=1.8, label=_who(runs, run, "ground truth (emulator)"))
        if len(run.odom["t"]):
            x, y = _thin(run.odom["x"], run.odom["y"])
            ax.plot(x, y, color=second, lw=1.4, ls=SECOND,
                    label=_who(runs, run, "odometry (encoders)"))  # fmt: skip
    ax.set_aspect("equal", adjustable="datalim")
    ax.margins(0.08)
    ax.set_xlabel("x [m]")
    ax.set_ylabel("y [m]")
    ax.set_title("Trajectory in the plane (world frame, REP-103)")
    ax.grid(True, alpha=0.3)
    ax.legend(loc="best", fontsize=8)
    if ax_d is not None:
        for i, run in enumerate(runs):
            if run in both:
                gap_t, gap = odom_drift(run)
                tt, gg = _thin(gap_t, gap * 1e3)
                ax_d.plot(tt, gg, color=_pair(i)[1], lw=1.2,
                          label=_who(runs, run, "|odometry − ground truth|"))  # fmt: skip
        _switches(ax_d, runs[0], label=True)
        ax_d.set_xlabel("t [s]")
        ax_d.set_ylabel("drift [mm]")
        ax_d.set_title("Odometry drift from ground truth", fontsize=10)
        ax_d.grid(True, alpha=0.3)
        ax_d.legend(loc="upper left", fontsize=8)
    _subtitle(fig, runs)
    return _save(fig, file)


def _time_plot(
    runs: Sequence[RunData],
    file: Path,
    rows: Sequence[tuple[str, str, str]],
    title: str,
) -> Path:
    """rows: (column of /controller, y label, what the line is)."""
    fig, axes = _figure(len(rows), sharex=True)
    for row, (ax, (col, ylabel, what)) in enumerate(zip(axes, rows, strict=True)):
        for i, run in enumerate(runs):
            c = run.controller
            if len(c["t"]):
                t, y = _thin(c["t"], c[col])
                ax.plot(t, y, color=RUN_COLORS[i % len(RUN_COLORS)], lw=1.3,
                        ls="-" if i == 0 else SECOND, label=_who(runs, run, what))  # fmt: skip
        _switches(ax, runs[0], label=row == 0)
        ax.set_ylabel(ylabel)
        ax.grid(True, alpha=0.3)
        ax.legend(loc="best", fontsize=8)
    axes[0].set_title(title)
    axes[-1].set_xlabel("t [s]")
    _subtitle(fig, runs)
    return _save(fig, file)


def heading(runs: Sequence[RunData], file: Path) -> Path:
    fig, (ax,) = _figure(1, height=3.8)
    for i, run in enumerate(runs):
        first, second = _pair(i)
        tracks = ((run.truth, first, "-", "ground truth (emulator)"),
                  (run.odom, second, SECOND, "odometry (encoders)"))  # fmt: skip
        for track, color, ls, what in tracks:
            if len(track["t"]):
                t, th = _thin(track["t"], np.unwrap(track["theta"]))
                ax.plot(t, th, color=color, ls=ls, lw=1.3, label=_who(runs, run, what))
    levels: dict[float, list[str]] = {}
    for m_i, m in enumerate(runs[0].motions()[1:], start=1):
        levels.setdefault(round(m["theta"], 9), []).append(str(m_i))
    for level in levels:
        ax.axhline(level, color="0.85", lw=0.8, zorder=0)
    _switches(ax, runs[0], label=True)
    ax.set_xlabel("t [s]")
    ax.set_ylabel("θ [rad]")
    ax.set_title("Heading (grey: the motions' headings, named on the right)")
    ax.grid(True, alpha=0.3)
    ax.legend(loc="best", fontsize=8)
    if levels:
        right = ax.twinx()
        right.set_ylim(ax.get_ylim())
        right.set_yticks(list(levels))
        right.set_yticklabels([f"motion {', '.join(n)}" for n in levels.values()], fontsize=7,
                              color="0.35")  # fmt: skip
        right.tick_params(length=0)
    _subtitle(fig, runs)
    return _save(fig, file)


def _previous(t: np.ndarray, values: np.ndarray, at: np.ndarray) -> np.ndarray:
    """The value last logged strictly before each time in ``at`` (the command then in force)."""
    i = np.searchsorted(t, at - 1e-9, side="left") - 1
    return np.where(i >= 0, values[np.clip(i, 0, len(values) - 1)], np.nan)


def wheels(runs: Sequence[RunData], file: Path) -> Path:
    any_measured = any(measured_wheel_speeds(r) is not None for r in runs)
    fig, axes = _figure(3 if any_measured else 2, sharex=True)
    for i, run in enumerate(runs):
        first, second = _pair(i)
        t, left, right, source = wheel_speeds(run)
        measured = measured_wheel_speeds(run)
        if measured is not None and len(t):
            mt = measured[0]
            # left / right: colours of their own, not those of commanded / measured above
            left_color, right_color = _pair(i + len(runs))
            for side, color, ls in ((1, left_color, "-"), (2, right_color, SECOND)):
                cmd = _previous(t, left if side == 1 else right, mt)
                tt, err = _thin(mt, (measured[side] - cmd) * 1e3)
                name = "left" if side == 1 else "right"
                axes[2].plot(tt, err, color=color, ls=ls, lw=0.9,
                             label=_who(runs, run, f"{name} wheel"))  # fmt: skip
        for ax, cmd, side in ((axes[0], left, 0), (axes[1], right, 1)):
            if len(t):
                tt, yy = _thin(t, cmd)
                ax.step(tt, yy, where="post", color=first, lw=1.4,
                        label=_who(runs, run, f"commanded ({source})"))  # fmt: skip
            if measured is not None:
                mt, mv = _thin(measured[0], measured[1 + side])
                ax.plot(mt, mv, color=second, lw=1.0, ls=SECOND,
                        label=_who(runs, run, "measured (encoders)"))  # fmt: skip
    for ax, side in zip(axes[:2], ("left", "right"), strict=True):
        ax.set_ylabel(f"{side} wheel [m/s]")
    if any_measured:
        axes[2].set_ylabel("measured − commanded\n[mm/s]")
        axes[2].set_title("Wheel speed tracking error (command of the previous cycle)", fontsize=10)
    for row, ax in enumerate(axes):
        _switches(ax, runs[0], label=row == 0)
        ax.grid(True, alpha=0.3)
        ax.legend(loc="best", fontsize=8)
    axes[0].set_title("Wheel rim speeds: commanded vs measured")
    axes[-1].set_xlabel("t [s]")
    _subtitle(fig, runs)
    return _save(fig, file)


def write_figures(runs: Sequence[RunData], out_dir: Path | str, fmt: str = "png") -> list[Path]:
    """Write the five figures into ``out_dir`` (created) as ``fmt`` files; returns their paths."""
    if not runs:
        raise AmrHilError("figures: no runs to plot")
    if fmt not in FORMATS:
        raise AmrHilError(f"--plot-format {fmt!r}: expected one of {', '.join(FORMATS)}")
    out = Path(out_dir)
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as err:
        raise AmrHilError(f"--plot {out}: cannot create the folder ({err.strerror})") from None
    return [
        trajectory(runs, out / f"trajectory.{fmt}"),
        _time_plot(
            runs,
            out / f"speeds.{fmt}",
            [("v", "v [m/s]", "v, tangent speed"), ("omega", "ω [rad/s]", "ω, angular speed")],
            "Tangent and angular speed commands (after limits)",
        ),
        heading(runs, out / f"heading.{fmt}"),
        _time_plot(
            runs,
            out / f"errors.{fmt}",
            [
                ("a", "a [m]", "a, distance to the target"),
                ("alpha", "α [rad]", "α, bearing of the target"),
            ],
            "Distance a and bearing α to the current target",
        ),
        wheels(runs, out / f"wheels.{fmt}"),
    ]
