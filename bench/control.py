"""Path tracking suite: amr-hil beside the paper's law without acceleration limits and a pure
pursuit, on the kinematic simulation and on the lockstep board, in one table.

    .venv/bin/python bench/control.py [--platform sim|lockstep|both] [--gains default|fast|both]
                                      [--only STEM ...] [--controllers NAME ...] [--set K=V ...]

Controllers: ``amr-hil`` (``limits.mode = "lookahead"``, the default), ``scale`` (the former
behaviour, ``limits.mode = "scale"``), ``paper`` (the tracker of section 2.2, v and omega
clamped separately to v_max and omega_max, the wheels scaled to wheel_speed_max, no acceleration
limit; on the lockstep board the chips' acceleration word is then that of 10 m/s^2) and
``pursuit`` (bench/pursuit.py). Gains: ``default`` (gamma 1.35, delta 4.6) and ``fast``
(gamma 2.5, delta 8). The full table takes a few minutes (the lockstep runs).

Columns: done (the last motion reached); time [s] (when the controller reached it); pos err
[mm] at every motion (by ground truth at the step that left it; the last: where the robot came
to rest) and the worst of them as a share of its eps (/eps); heading err [mrad] likewise; vs
paper [mrad]: the worst |heading err| at a switch minus the paper law's at the same switch
(<= 0: no worse); peak wheel acceleration commanded and measured [m/s^2] (measured:
``measured_peak_accel``, from the encoder counts of consecutive cycles at the LM629 sample they
were read at, differenced twice; quantisation alone is +-2 counts per cycle^2, 0.31 m/s^2 at
the default encoder and 100 Hz); curv: steps whose command left the ray of the controller's own
command (ControlOutput.curvature_kept); w_max: steps where omega_max bound; flips: sign changes
of omega beyond +-0.05 rad/s; dev [m]: the largest distance of the ground-truth track from the
polyline through the motions.
"""

from __future__ import annotations

import argparse
import dataclasses
import itertools
import math
import sys
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))

from pursuit import PurePursuit

from amr_hil.config import Config, load_config
from amr_hil.control import ControlOutput, MotionController
from amr_hil.kinematics import Pose2D, WheelSpeeds, integrate_arc, wrap_angle
from amr_hil.limits import BIND_NONE, BIND_OMEGA, BIND_V, BIND_WHEEL_SPEED, LimitResult
from amr_hil.log import topics
from amr_hil.loop import ControlLoop, LoopOptions
from amr_hil.path import Path as MotionPath
from amr_hil.path import load_path
from amr_hil.settings import board_settings, emulator_settings, wheel_units
from amr_hil.tracker import ControllerRecord, Tracker
from amr_hil_drivers.board import Board
from amr_hil_drivers.clock import LockstepLinkClock
from amr_hil_firmware_sim.lockstep import LockstepBoard

ROOT = Path(__file__).resolve().parent.parent
SUITE = (
    ("paper 3.1", "paper_3_1.toml"),
    ("paper 3.2", "paper_3_2.toml"),
    ("sideways", "sideways.toml"),
    ("(0,1,pi)", "equilibrium.toml"),
    ("square", "square.toml"),
    ("figure-8", "figure_eight.toml"),
    ("lane change", "lane_change.toml"),
    ("rev. parking", "reverse_parking.toml"),
)
GAINS = {"default": [], "fast": ["controller.gamma=2.5", "controller.delta=8"]}
PAPER_CHIP_ACCEL = 10.0
DURATION_S = 60.0
FLIP_DEADBAND_RADPS = 0.05
"""A sign flip of omega counts when omega goes from beyond +0.05 to beyond -0.05 rad/s (or
back): the odometry's count quantisation alone dithers omega around 0 on a straight line."""


class PaperLaw:
    """Section 2.2's tracker, v and omega clamped separately, wheels scaled to the wheel speed
    limit; no acceleration limit (the wheels go to zero at once at the end)."""

    def __init__(self, path: MotionPath, config: Config) -> None:
        self._tracker = Tracker(path, config.controller)
        self._lim = config.limits
        self._cr = config.robot.half_track

    @property
    def target(self) -> int:
        return self._tracker.target

    @property
    def done(self) -> bool:
        return self._tracker.done

    def step(self, t_s: float, pose: Pose2D, dt_s: float) -> ControlOutput:
        cmd = self._tracker.step(t_s, pose)
        lim, cr = self._lim, self._cr
        v, w = cmd.v_mps, cmd.omega_radps
        binding = BIND_NONE
        if abs(v) > lim.v_max:
            v, binding = math.copysign(lim.v_max, v), BIND_V
        if abs(w) > lim.omega_max:
            w, binding = math.copysign(lim.omega_max, w), BIND_OMEGA
        peak = max(abs(v - w * cr), abs(v + w * cr))
        scale = 1.0
        if peak > lim.wheel_speed_max:
            scale, binding = lim.wheel_speed_max / peak, BIND_WHEEL_SPEED
        v, w = v * scale, w * scale
        res = LimitResult(v, w, WheelSpeeds(v - w * cr, v + w * cr), scale, binding, True)
        err = cmd.error
        record = ControllerRecord(
            t_s, err.xe_m, err.ye_m, err.theta_e_rad, err.a_m, err.alpha_rad, err.b1, err.b2,
            res.v_mps, res.omega_radps, cmd.target, cmd.v_mps, cmd.omega_radps, scale,
            binding, cmd.mode,
        )  # fmt: skip
        return ControlOutput(
            record, res.v_mps, res.omega_radps, res.wheels, cmd.done, True, cmd.done
        )


class Recorder:
    """Wraps a controller and keeps what each step returned."""

    def __init__(self, inner: Any) -> None:
        self.inner = inner
        self.outputs: list[ControlOutput] = []

    @property
    def done(self) -> bool:
        return self.inner.done

    def step(self, t_s: float, pose: Pose2D, dt_s: float) -> ControlOutput:
        out = self.inner.step(t_s, pose, dt_s)
        self.outputs.append(out)
        return out


class MemoryLog:
    """The records of three topics, by run time [ns] (log time less the run's start)."""

    def __init__(self) -> None:
        self.by_topic: dict[str, list[tuple[int, dict[str, Any]]]] = {}
        self.origin_ns = 0

    def set_time_origin(self, start_unix_ns: int) -> None:
        self.origin_ns = start_unix_ns

    def write(self, topic: str, log_time_ns: int, message: Any) -> None:
        if topic in (topics.TRUTH, topics.WHEELS_COMMAND, topics.WHEELS_ENCODER):
            run_ns = log_time_ns - self.origin_ns
            self.by_topic.setdefault(topic, []).append((run_ns, dict(message)))


@dataclasses.dataclass
class Trace:
    outputs: list[ControlOutput]
    truth_t: np.ndarray
    truth: np.ndarray  # (n, 3) x, y, theta
    wheel_t: np.ndarray
    wheels: np.ndarray  # (n, 2) commanded
    measured_accel: float | None
    rest: Pose2D


def _make(kind: str, path: MotionPath, config: Config) -> Any:
    if kind in ("amr-hil", "scale"):
        return MotionController(path, config)
    if kind == "paper":
        return PaperLaw(path, config)
    return PurePursuit(path, config)


def run_sim(kind: str, path: MotionPath, config: Config) -> Trace:
    rec = Recorder(_make(kind, path, config))
    dt = 1.0 / config.loop.rate_hz
    pose = path.start_pose()
    ts, poses = [], []
    for k in range(int(DURATION_S / dt) + 1):
        t = k * dt
        ts.append(t)
        poses.append((pose.x_m, pose.y_m, pose.theta_rad))
        out = rec.step(t, pose, dt)
        if out.stopped:
            break
        pose = integrate_arc(pose, out.v_mps, out.omega_radps, dt)
    wheels = np.array([(o.wheels.left_mps, o.wheels.right_mps) for o in rec.outputs])
    t = np.array(ts)
    return Trace(rec.outputs, t, np.array(poses), t[: len(wheels)], wheels, None, pose)


_names = iter(range(1 << 30))


def run_lockstep(kind: str, path: MotionPath, config: Config) -> Trace:
    if kind == "paper":
        config = dataclasses.replace(
            config, limits=dataclasses.replace(config.limits, wheel_accel_max=PAPER_CHIP_ACCEL)
        )
    rec = Recorder(_make(kind, path, config))
    log = MemoryLog()
    name = f"bench{next(_names)}"
    with LockstepBoard(emulator_settings(config)).register(name) as lockstep:
        clock = lockstep.clock
        url, settings = f"amrsim://{name}", board_settings(config)
        with Board.open_serial(url, settings, clock=LockstepLinkClock(clock)) as b:
            b.ping()
            b.configure()
            loop = ControlLoop(
                board=b,
                controller=rec,
                clock=clock,
                log=log,
                config=config,
                path=path,
                options=LoopOptions.from_config(config, duration_s=DURATION_S, truth_every=1),
            )
            result = loop.run()
    truth = log.by_topic.get(topics.TRUTH, [])
    tt = np.array([t for t, _ in truth]) * 1e-9
    tp = np.array([topics.pose_from_message(m) for _, m in truth])
    cmd = log.by_topic.get(topics.WHEELS_COMMAND, [])
    wt = np.array([m["t"] for _, m in cmd])
    wheels = np.array([(m["v_left_mps"], m["v_right_mps"]) for _, m in cmd])
    enc = log.by_topic.get(topics.WHEELS_ENCODER, [])
    left, right = wheel_units(config, "left"), wheel_units(config, "right")
    meas = None
    if len(enc) > 3:
        c = np.array([(m["left_counts"], m["right_counts"]) for _, m in enc], dtype=float)
        bt = np.array([m["board_time_us"] for _, m in enc], dtype=float) * 1e-6
        per_m = np.array([left.counts_per_m, right.counts_per_m])
        meas = measured_peak_accel(c, bt, per_m, left.sample_period_s)
    rest = result.truth_pose or result.odom_pose
    return Trace(rec.outputs, tt, tp, wt, wheels, meas, rest)


def measured_peak_accel(
    counts: np.ndarray, board_time_s: np.ndarray, counts_per_m: np.ndarray, sample_s: float
) -> float:
    """Peak |wheel acceleration| [m/s^2] from the encoder counts of consecutive cycles: each
    reading's counts are the LM629's real position at its last sample, floor(board time /
    T) T on the emulated board (the board time is the request's); one cycle's count difference
    over that time is a speed, and the speeds of consecutive cycles are differenced over the
    time between their middles. Quantisation alone is +-2 counts per cycle^2 (0.31 m/s^2 at
    the default encoder and 100 Hz)."""
    t = np.floor(board_time_s / sample_s + 1e-9) * sample_s
    speed = np.diff(counts, axis=0) / counts_per_m[None, :] / np.diff(t)[:, None]
    middle = 0.5 * (t[1:] + t[:-1])
    accel = np.diff(speed, axis=0) / np.diff(middle)[:, None]
    return float(np.max(np.abs(accel)))


@dataclasses.dataclass
class Row:
    done: bool
    time_s: float | None
    pos_mm: list[float]
    head_mrad: list[float]
    eps_share: float
    accel_cmd: float
    accel_meas: float | None
    curvature_lost: int
    omega_bound: int
    flips: int
    deviation_m: float


def _polyline_distance(xy: np.ndarray, path: MotionPath) -> float:
    best = np.full(len(xy), np.inf)
    ms = path.motions
    for a, b in itertools.pairwise(ms):
        p0 = np.array([a.x_m, a.y_m])
        d = np.array([b.x_m - a.x_m, b.y_m - a.y_m])
        u = np.clip(((xy - p0) @ d) / (d @ d), 0.0, 1.0)
        best = np.minimum(best, np.hypot(*(xy - p0 - u[:, None] * d).T))
    return float(best.max()) if len(best) else 0.0


def measure(trace: Trace, path: MotionPath) -> Row:
    outs = trace.outputs
    ms = path.motions
    t_steps = np.array([o.record.t for o in outs])
    targets = [o.record.target for o in outs]
    done_at = next((i for i, o in enumerate(outs) if o.done), None)
    pos, head = [], []

    def truth_at(t: float) -> tuple[float, float, float]:
        i = int(np.searchsorted(trace.truth_t, t + 1e-9, side="right")) - 1
        return tuple(trace.truth[max(i, 0)])  # type: ignore[return-value]

    for m in range(1, len(ms)):
        if m < len(ms) - 1:
            k = next((i for i, tg in enumerate(targets) if tg > m), None)
            if k is None:
                pos.append(math.nan)
                head.append(math.nan)
                continue
            x, y, th = truth_at(t_steps[k])
        else:
            if done_at is None:
                pos.append(math.nan)
                head.append(math.nan)
                continue
            x, y, th = trace.rest.x_m, trace.rest.y_m, trace.rest.theta_rad
        pos.append(1e3 * math.hypot(x - ms[m].x_m, y - ms[m].y_m))
        head.append(1e3 * wrap_angle(th - ms[m].theta_rad))
    share = max((p / (1e3 * ms[i + 1].eps_m) for i, p in enumerate(pos)), default=math.nan)
    w = trace.wheels
    if len(w) > 1:
        dt = np.diff(trace.wheel_t)
        dt[dt <= 0] = np.nan
        accel_cmd = float(np.nanmax(np.abs(np.diff(w, axis=0)) / dt[:, None]))
    else:
        accel_cmd = 0.0
    omegas = np.array([o.omega_radps for o in outs])
    nz = np.sign(omegas[np.abs(omegas) > FLIP_DEADBAND_RADPS])
    flips = int(np.sum(nz[1:] != nz[:-1])) if len(nz) > 1 else 0
    return Row(
        done=done_at is not None,
        time_s=float(t_steps[done_at]) if done_at is not None else None,
        pos_mm=pos,
        head_mrad=head,
        eps_share=share,
        accel_cmd=accel_cmd,
        accel_meas=trace.measured_accel,
        curvature_lost=sum(1 for o in outs if not o.curvature_kept),
        omega_bound=sum(1 for o in outs if o.record.limit == BIND_OMEGA),
        flips=flips,
        deviation_m=_polyline_distance(trace.truth[:, :2], path),
    )


def _list(values: list[float]) -> str:
    return " ".join("-" if math.isnan(v) else f"{v:.0f}" for v in values)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--platform", choices=("sim", "lockstep", "both"), default="both")
    parser.add_argument("--gains", choices=("default", "fast", "both"), default="both")
    parser.add_argument("--only", nargs="*", help="suite entries by file stem, e.g. square")
    parser.add_argument(
        "--controllers",
        nargs="*",
        default=["amr-hil", "scale", "paper", "pursuit"],
        choices=["amr-hil", "scale", "paper", "pursuit"],
    )
    parser.add_argument(
        "--set",
        dest="overrides",
        action="append",
        default=[],
        metavar="SECTION.KEY=VALUE",
        help="config override for every run (repeatable), e.g. limits.wheel_accel_max=10",
    )
    args = parser.parse_args()
    platforms = ("sim", "lockstep") if args.platform == "both" else (args.platform,)
    gains = ("default", "fast") if args.gains == "both" else (args.gains,)
    runners: dict[str, Callable[[str, MotionPath, Config], Trace]] = {
        "sim": run_sim,
        "lockstep": run_lockstep,
    }
    header = (
        f"{'path':<12} {'on':<8} {'gains':<7} {'controller':<8} {'done':<4} {'time':>6} "
        f"{'pos err [mm] per motion':<30} {'/eps':>5} {'heading err [mrad]':<28} "
        f"{'vs paper':>8} {'acc cmd':>7} {'acc meas':>8} {'curv':>5} {'w_max':>5} "
        f"{'flips':>5} {'dev':>5}"
    )
    print(header)
    print("-" * len(header))
    started = time.perf_counter()
    for name, file in SUITE:
        if args.only and Path(file).stem not in args.only:
            continue
        path = load_path(ROOT / "config" / "paths" / file)
        for platform in platforms:
            for gain in gains:
                rows: dict[str, Row] = {}
                kinds = list(dict.fromkeys(["paper", *args.controllers]))
                for kind in kinds:
                    mode = "lookahead" if kind == "amr-hil" else "scale"
                    sets = [*GAINS[gain], *args.overrides, f"limits.mode={mode}"]
                    config = load_config(None, sets)
                    rows[kind] = measure(runners[platform](kind, path, config), path)
                paper = rows["paper"]
                for kind in args.controllers:
                    r = rows[kind]
                    worse = [
                        abs(h) - abs(p)
                        for h, p in zip(r.head_mrad[:-1], paper.head_mrad[:-1], strict=True)
                        if not (math.isnan(h) or math.isnan(p))
                    ]
                    vs = f"{max(worse):+.1f}" if worse else "-"
                    meas = "-" if r.accel_meas is None else f"{r.accel_meas:.2f}"
                    when = "-" if r.time_s is None else f"{r.time_s:.2f}"
                    print(
                        f"{name:<12} {platform:<8} {gain:<7} {kind:<8} "
                        f"{'yes' if r.done else 'NO':<4} {when:>6} {_list(r.pos_mm):<30} "
                        f"{r.eps_share:>5.2f} {_list(r.head_mrad):<28} {vs:>8} "
                        f"{r.accel_cmd:>7.2f} {meas:>8} {r.curvature_lost:>5} "
                        f"{r.omega_bound:>5} {r.flips:>5} {r.deviation_m:>5.2f}"
                    )
                sys.stdout.flush()
    print(f"({time.perf_counter() - started:.0f} s)")


if __name__ == "__main__":
    main()
