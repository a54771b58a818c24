"""Cost of one control step in CPython, and the kinematic simulation's real-time factor.

    .venv/bin/python bench/controller.py [--path FILE] [--repeat N]

Prints microseconds per step of (0) an independent plain implementation of the tracker, the
law and the arc integration (``plain_run``: one function per equation, no limits, no record,
no checks; issue 15's yardstick), (1) controller + tracker (``Tracker.step``: posture error,
switching, profile, eq. 19; target < 10 us) and (2) the whole ``MotionController.step``
(tracker + limits + wheel speeds + /controller record) in each limits mode, each over the poses
of a real run of the path, best of ``--repeat`` passes taking turns (the machine is shared), and
(1) and (2) as multiples of (0) (issue 15: within 1.5x); then the simulation's real-time factor
(simulated time / wall time, no log). The machine-speed reference (bench/machine.py) first and
last.
"""

from __future__ import annotations

import argparse
import math
import platform
import time
from collections.abc import Callable
from pathlib import Path

from machine import reference_line

from amr_hil.config import Config, load_config
from amr_hil.control import MotionController
from amr_hil.kinematics import Pose2D, integrate_arc
from amr_hil.path import Path as MotionPath
from amr_hil.path import load_path
from amr_hil.sim import simulate
from amr_hil.tracker import Tracker

ROOT = Path(__file__).resolve().parent.parent


def _run_poses(path_file: Path, config: Config) -> list[tuple[float, Pose2D]]:
    path = load_path(path_file)
    dt = 1.0 / config.loop.rate_hz
    controller = MotionController(path, config)
    pose = path.start_pose()
    out: list[tuple[float, Pose2D]] = []
    k = 0
    while not controller.done:
        t = k * dt
        cmd = controller.step(t, pose, dt)
        out.append((t, pose))
        pose = integrate_arc(pose, cmd.v_mps, cmd.omega_radps, dt)
        k += 1
    return out


def _plain_error(x: float, y: float, th: float, ref: tuple[float, ...]) -> tuple[float, ...]:
    """(a, alpha, b1, b2 a) of eq. (4), (7)-(9), (13)-(14)."""
    c, s = math.cos(ref[2]), math.sin(ref[2])
    xe = c * (x - ref[0]) + s * (y - ref[1])
    ye = c * (y - ref[1]) - s * (x - ref[0])
    te = _plain_wrap(th - ref[2])
    phi = math.atan2(ye, xe)
    alpha = _plain_wrap(te - _plain_wrap(2.0 * phi))
    return math.hypot(xe, ye), alpha, math.cos(te - phi), 2.0 * math.sin(phi - te)


def _plain_wrap(angle: float) -> float:
    wrapped = math.remainder(angle, 2.0 * math.pi)
    return wrapped + 2.0 * math.pi if wrapped <= -math.pi else wrapped


def _plain_regulate(err: tuple[float, ...], gamma: float, delta: float, b1_min: float):
    """Eq. (18)-(19), regularised for |b1| < b1_min."""
    a, alpha, b1, b2a = err
    v_over_a = -gamma / b1 if abs(b1) >= b1_min else -gamma * b1 / (b1_min * b1_min)
    return v_over_a * a, -b2a * v_over_a - delta * alpha


def _plain_arc(x: float, y: float, th: float, v: float, omega: float, dt: float):
    """Eq. (3) over dt with (v, omega) held."""
    half = 0.5 * omega * dt
    sinc = 1.0 - half * half / 6.0 if abs(half) < 1e-3 else math.sin(half) / half
    chord = v * dt * sinc
    x, y = x + chord * math.cos(th + half), y + chord * math.sin(th + half)
    return x, y, _plain_wrap(th + 2.0 * half)


def plain_run(path: MotionPath, config: Config, dt: float, steps: int) -> int:
    """An independent plain implementation of section 2.2's tracker (switching (24), the cubic
    profile (26)-(27), the regulator (18)-(19) for stops and after a stop's profile) and the
    exact arc integration of eq. (3): one function per equation, tuples, no limits, no
    records, no checks. Runs ``steps`` steps or to the last motion; returns the steps run.
    What ``MotionController.step`` is compared with (the issue's plain implementation)."""
    ms = [(m.x_m, m.y_m, m.theta_rad, m.v_mps, m.eps_m) for m in path.motions]
    dist = path.distances()
    gains = config.controller
    gamma, delta, b1_min = gains.gamma, gains.delta, gains.b1_min
    x, y, th = ms[0][0], ms[0][1], ms[0][2]
    last = len(ms) - 1
    target, t0, v0, tau_f, v_prev, profile, reg_above = 1, 0.0, 0.0, 0.0, 0.0, False, False
    for k in range(steps):
        t = k * dt
        err = _plain_error(x, y, th, ms[target])
        while k == 0 or (err[0] <= ms[target][4] and target < last):
            if k > 0:
                target += 1
                err = _plain_error(x, y, th, ms[target])
            v_m = ms[target][3]
            t0, v0, reg_above = t, abs(v_prev), False
            profile = ms[target - 1][3] + v_m != 0.0 and v0 + v_m > 0.0
            tau_f = 2.0 * dist[target - 1] / (v0 + v_m) if profile else 0.0
            if k == 0:
                break
        a, alpha, b1, b2a = err
        if a <= ms[target][4] and target == last:
            return k
        v_reg, omega_reg = _plain_regulate(err, gamma, delta, b1_min)
        v_m = ms[target][3]
        if profile:
            tau = t - t0
            u = tau / tau_f if tau < tau_f else 1.0
            speed = v0 + (v_m - v0) * u * u * (3.0 - 2.0 * u)
            factor = -1.0 if b1 >= b1_min else 1.0 if b1 <= -b1_min else -b1 / b1_min
            v = speed * factor
            omega = -b2a * v / a - delta * alpha if v != 0.0 else -delta * alpha
            if v_m == 0.0:
                above = abs(v_reg) > abs(v)
                reg_above = reg_above or above
                if tau >= tau_f or (reg_above and not above):
                    profile, v, omega = False, v_reg, omega_reg
        else:
            v, omega = v_reg, omega_reg
        v_prev = v
        x, y, th = _plain_arc(x, y, th, v, omega, dt)
    return steps

def _best_us(passes: dict[str, tuple[Callable[[], object], int]], repeat: int) -> dict[str, float]:
    """Best time per step [us] of each pass (fn, steps), the passes taking turns ``repeat``
    times so that each sees the same load (the machine is shared)."""
    best = dict.fromkeys(passes, float("inf"))
    for _ in range(repeat):
        for name, (fn, _n) in passes.items():
            start = time.perf_counter()
            fn()
            best[name] = min(best[name], time.perf_counter() - start)
    return {name: best[name] / n * 1e6 for name, (_fn, n) in passes.items()}


def step_costs(path_file: Path, overrides: list[str], repeat: int) -> dict[str, float]:
    """Microseconds per step, the passes taking turns: ``plain`` (``plain_run``), ``tracker``
    (``Tracker.step``), ``lookahead`` and ``scale`` (``MotionController.step`` in each mode),
    each over the poses of its own run of the path; ``steps``: the poses of the first."""
    path = load_path(path_file)
    config = load_config(None, overrides)
    dt = 1.0 / config.loop.rate_hz
    passes: dict[str, tuple[Callable[[], object], int]] = {}
    for mode in ("lookahead", "scale"):
        mode_config = load_config(None, [*overrides, f"limits.mode={mode}"])
        poses = _run_poses(path_file, mode_config)

        def step_pass(poses: list[tuple[float, Pose2D]] = poses, cfg: Config = mode_config) -> None:
            controller = MotionController(path, cfg)
            for t, pose in poses:
                controller.step(t, pose, dt)

        passes[mode] = (step_pass, len(poses))
    poses = _run_poses(path_file, config)

    def tracker_pass() -> None:
        tracker = Tracker(path, config.controller)
        for t, pose in poses:
            tracker.step(t, pose)

    plain_steps = plain_run(path, config, dt, 100_000)
    passes["plain"] = (lambda: plain_run(path, config, dt, plain_steps), plain_steps)
    passes["tracker"] = (tracker_pass, len(poses))
    return {**_best_us(passes, repeat), "steps": float(len(poses))}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--path", type=Path, default=ROOT / "config/paths/paper_3_2.toml")
    parser.add_argument("--repeat", type=int, default=5)
    parser.add_argument(
        "--set",
        dest="overrides",
        action="append",
        default=[],
        metavar="SECTION.KEY=VALUE",
        help="config override (repeatable), e.g. controller.gamma=2.5",
    )
    args = parser.parse_args()
    config = load_config(None, args.overrides)
    path = load_path(args.path)
    dt = 1.0 / config.loop.rate_hz
    us = step_costs(args.path, args.overrides, args.repeat)
    plain_us, tracker_us = us["plain"], us["tracker"]

    start = time.perf_counter()
    result = simulate(path, config, duration_s=120.0)
    wall = time.perf_counter() - start
    simulated = result.t_end_s + dt

    print(reference_line())
    print(f"CPython {platform.python_version()} on {platform.machine()}, path {args.path.name}")
    print(f"{us['steps']:.0f} steps per pass, best of {args.repeat} (the passes taking turns)")
    verdict = "ok" if tracker_us < 10.0 else "over the 10 us target"
    print(f"plain tracker + law + arc integration:                {plain_us:6.2f} us")
    print(
        f"controller + tracker step (Tracker.step):             {tracker_us:6.2f} us = "
        f"{tracker_us / plain_us:.2f}x the plain implementation ({verdict})"
    )
    for mode in ("lookahead", "scale"):
        print(
            f"full control step (MotionController.step, {mode:>9}): {us[mode]:6.2f} us = "
            f"{us[mode] / plain_us:.2f}x the plain implementation (target <= 1.5x)"
        )
    print(
        f"sim: {simulated:.2f} s simulated in {wall * 1e3:.1f} ms wall: "
        f"real-time factor {simulated / wall:.0f}x at {config.loop.rate_hz:g} Hz"
    )
    print(reference_line())


if __name__ == "__main__":
    main()
