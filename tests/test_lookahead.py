"""limits.mode = "lookahead": the paper's law wherever no limit binds, curvature kept under the
wheel limits with a look-ahead over switches, regulation on time, no dead-lock, measured wheel
acceleration within the limit, path advice. Expected values are derived in the comments."""

from __future__ import annotations

import itertools
import math
from pathlib import Path as FilePath
from typing import Any

import numpy as np
import pytest
from helpers.paths import PATHS

from amr_hil.cli import main
from amr_hil.config import Config, load_config
from amr_hil.control import ControlOutput, MotionController
from amr_hil.controller import posture_error, regulate, steer
from amr_hil.kinematics import Pose2D, integrate_arc
from amr_hil.limits import BIND_NONE, BIND_OMEGA
from amr_hil.path import Motion, Path, load_path
from amr_hil.replay.resim import resimulate
from amr_hil.settings import wheel_units
from amr_hil.sim import simulate
from amr_hil.tracker import MODE_DONE, MODE_REGULATOR

SUITE = sorted(p.stem for p in PATHS.glob("*.toml"))
FAST = ["controller.gamma=2.5", "controller.delta=8"]


def _run(
    path: Path, config: Config, duration_s: float = 60.0
) -> tuple[list[Pose2D], list[ControlOutput]]:
    """The kinematic simulation, keeping the pose each step saw and what it returned."""
    controller = MotionController(path, config)
    dt = 1.0 / config.loop.rate_hz
    pose = path.start_pose()
    poses, outs = [], []
    for k in range(round(duration_s / dt)):
        out = controller.step(k * dt, pose, dt)
        poses.append(pose)
        outs.append(out)
        if out.stopped:
            break
        pose = integrate_arc(pose, out.v_mps, out.omega_radps, dt)
    return poses, outs


@pytest.mark.parametrize("name", SUITE)
def test_where_no_limit_binds_the_papers_law_is_commanded(name: str) -> None:
    # limit 'none' means the command is the tracker's, and the tracker's is eq. (18)-(19) in
    # its regulator mode and eq. (19) for the profile's speed: recomputed here from the pose.
    path = load_path(PATHS / f"{name}.toml")
    config = Config()
    poses, outs = _run(path, config)
    free = [
        (p, o)
        for p, o in zip(poses, outs, strict=True)
        if o.record.limit == BIND_NONE and o.record.mode != MODE_DONE
    ]
    # Not vacuous: on the paths with moving motions the law runs free most of the way (56 to
    # 84 % of the steps); the regulation paths are limited nearly throughout (v_max, approach).
    moving = any(m.v_mps > 0.0 for m in path.motions)
    assert len(free) >= (0.5 * len(outs) if moving else 5)
    gains = config.controller
    for pose, out in free:
        rec = out.record
        assert (out.v_mps, out.omega_radps) == (rec.v_ref, rec.omega_ref)
        err = posture_error(pose, path.motions[rec.target].pose())
        if rec.mode == MODE_REGULATOR:
            assert (rec.v_ref, rec.omega_ref) == regulate(err, gains.gamma, gains.delta, 0.05)
        elif rec.v_ref != 0.0:
            assert rec.omega_ref == pytest.approx(steer(err, rec.v_ref, gains.delta), abs=1e-12)


@pytest.mark.parametrize("gains", [[], FAST], ids=["default gains", "gamma 2.5 delta 8"])
@pytest.mark.parametrize("name", SUITE)
def test_every_path_completes_with_curvature_kept_and_within_the_limits(
    name: str, gains: list[str]
) -> None:
    # Curvature kept: every output on the ray of its shaped command (limits.limit_along);
    # omega_max binds nowhere on the suite. Every wheel changes by at most
    # (1 - 0.25) x 2.0 m/s^2 x 0.01 s = 0.015 m/s per step, within 0.8 m/s; |v| <= 0.6 m/s,
    # |omega| <= 3 rad/s; every motion within its eps, the last one's heading within 0.02 rad.
    path = load_path(PATHS / f"{name}.toml")
    config = load_config(None, gains)
    poses, outs = _run(path, config)
    assert outs[-1].stopped
    assert all(o.curvature_kept or o.record.limit == BIND_OMEGA for o in outs)
    lim = config.limits
    step = lim.command_accel_mps2 / config.loop.rate_hz
    previous = (0.0, 0.0)
    for o in outs:
        w = (o.wheels.left_mps, o.wheels.right_mps)
        assert max(abs(w[0] - previous[0]), abs(w[1] - previous[1])) <= step * (1 + 1e-9)
        assert max(abs(w[0]), abs(w[1])) <= lim.wheel_speed_max + 1e-12
        assert abs(o.v_mps) <= lim.v_max + 1e-12 and abs(o.omega_radps) <= lim.omega_max + 1e-12
        previous = w
    targets = [o.record.target for o in outs]
    for m in range(1, len(path.motions) - 1):
        k = targets.index(m + 1)  # the first step after the switch away from motion m
        a = math.hypot(poses[k].x_m - path.motions[m].x_m, poses[k].y_m - path.motions[m].y_m)
        assert a <= path.motions[m].eps_m
    last = path.motions[-1]
    rest = integrate_arc(poses[-1], 0.0, 0.0, 0.01)
    assert math.hypot(rest.x_m - last.x_m, rest.y_m - last.y_m) <= last.eps_m
    assert abs(math.remainder(rest.theta_rad - last.theta_rad, 2 * math.pi)) <= 0.02


@pytest.mark.parametrize(
    ("name", "within_s"), [("paper_3_1", 6.0), ("paper_3_2", 21.5)], ids=["3.1", "3.2"]
)
def test_paper_paths_are_faster_than_the_laws_own_time(name: str, within_s: float) -> None:
    # Issue 11: paper 3.2 in <= 21.5 s (the law without acceleration limits) and 3.1 in <= 6.0 s
    # (the law with separate v and omega clamps), limits honoured (checked above).
    result = simulate(load_path(PATHS / f"{name}.toml"), Config(), duration_s=60.0)
    assert result.completed and result.reached[-1].t_s <= within_s


@pytest.mark.parametrize("tilt", [0.0, 1e-12, -1e-12])
def test_the_equilibrium_start_is_left_forward_whatever_the_round_off(tilt: float) -> None:
    # (0, 1, pi) -> (0, 0, 0): b1 = cos(pi - pi/2) = 0 and alpha = 0, where the regulator's
    # v = -gamma a b1 / b1_min^2 and omega = -delta alpha vanish. The approach speed leaves it
    # forward from rest (inside the band the way the robot last moved): round-off of either
    # sign in the start heading changes nothing visible, where in scale mode it picks the side.
    path = Path(
        (Motion(0.0, 1.0, math.pi + tilt, 0.0, 0.0), Motion(0.0, 0.0, 0.0, 0.0, 0.001)), "eq"
    )
    poses, outs = _run(path, Config())
    assert outs[0].v_mps > 0.0
    assert outs[-1].stopped and len(outs) * 0.01 < 5.0
    at_half_s = poses[50]
    reference = _run(
        Path((Motion(0.0, 1.0, math.pi, 0.0, 0.0), Motion(0.0, 0.0, 0.0, 0.0, 0.001)), "eq"),
        Config(),
    )[0][50]
    assert math.hypot(at_half_s.x_m - reference.x_m, at_half_s.y_m - reference.y_m) < 1e-6


@pytest.mark.parametrize(
    ("dx", "dtheta"), list(itertools.product((-0.02, 0.0, 0.02), (-0.05, 0.0, 0.05)))
)
def test_the_neighbourhood_of_the_equilibrium_is_left_too(dx: float, dtheta: float) -> None:
    path = Path(
        (
            Motion(dx, 1.0, math.pi + dtheta, 0.0, 0.0),
            Motion(0.0, 0.0, 0.0, 0.0, 0.001),
        ),
        "near",
    )
    result = simulate(path, Config(), duration_s=10.0)
    assert result.completed and result.final_distance_m <= 0.001


@pytest.mark.slow
def test_the_equilibrium_start_completes_on_the_lockstep_board(tmp_path: FilePath) -> None:
    # The scale mode never moved here on the board (v ~ 3e-14 m/s is velocity word 0).
    log = tmp_path / "eq.mcap"
    code = main(
        ["run", "--lockstep", "--path", str(PATHS / "equilibrium.toml"), "--log", str(log)]
    )
    assert code == 0


@pytest.mark.parametrize("name", ["equilibrium", "paper_3_1", "sideways"])
def test_no_wheel_command_is_silently_a_zero_velocity_word(name: str) -> None:
    config = Config()
    left, right = wheel_units(config, "left"), wheel_units(config, "right")
    _, outs = _run(load_path(PATHS / f"{name}.toml"), config)
    for o in outs:
        for w, units in ((o.wheels.left_mps, left), (o.wheels.right_mps, right)):
            assert w == 0.0 or units.velocity_word(w) != 0


def _corner_path() -> Path:
    # 1 m straight along x at 0.5 m/s, then a quarter circle of 1 m radius (centre (1, 1)) to
    # (2, 1, pi/2) at 0.5 m/s, then 1 m straight on to a stop. Motion 1 lies on motion 2's
    # circle C heading along it (alpha = 0), so the law's curvature steps from 0 to 1 1/m there.
    return Path(
        (
            Motion(0.0, 0.0, 0.0, 0.0, 0.0),
            Motion(1.0, 0.0, 0.0, 0.5, 0.01),
            Motion(2.0, 1.0, math.pi / 2, 0.5, 0.01),
            Motion(2.0, 2.0, math.pi / 2, 0.0, 0.01),
        ),
        "corner",
    )


def test_a_switch_whose_new_omega_needs_several_cycles_keeps_the_curvature() -> None:
    # At cruise the new omega is 0.5 rad/s: the wheels must part by 2 x 0.5 x 0.22 = 0.22 m/s,
    # 0.11 m/s each, 8 steps of 0.015 m/s. Keeping the curvature at the switch needs a speed
    # v with v (kappa_new - kappa_old) Cr within one step: v <= 0.015 / 0.22 = 0.068 m/s
    # (0.8 of it, 0.055 m/s, is the look-ahead's target). So the robot brakes before the switch,
    # takes the new curvature at once and speeds up on it.
    path = _corner_path()
    config = Config()
    step = config.limits.command_accel_mps2 / config.loop.rate_hz
    _, outs = _run(path, config)
    k = next(i for i, o in enumerate(outs) if o.record.target == 2)
    entry = outs[k].record
    new_wheel_gap = abs(entry.omega_ref) * 2 * 0.22
    assert new_wheel_gap > 2 * step * 5  # the law's new omega needs more than 5 cycles
    assert abs(outs[k - 1].v_mps) <= step / 0.22  # braked for it
    assert max(abs(o.v_mps) for o in outs[:k]) > 0.4  # from well above it (cubic, eq. 26)
    for o in outs[k - 5 : k + 60]:
        assert o.curvature_kept
        if o.v_mps != 0.0 and o.record.target == 2:
            # on the new ray: omega / v equals the command's (19) curvature
            assert o.omega_radps / o.v_mps == pytest.approx(
                o.record.omega_ref / o.record.v_ref, rel=1e-9
            )
    assert abs(outs[k + 60].v_mps) > 3 * abs(outs[k].v_mps)  # and speeds up again


def test_scale_mode_drops_the_curvature_at_that_switch() -> None:
    # The same corner in the former behaviour: the per-wheel fallback at the switch.
    _, outs = _run(_corner_path(), load_config(None, ["limits.mode=scale"]))
    assert sum(1 for o in outs if not o.curvature_kept) >= 5


def _measured_peak_accel(log: FilePath) -> float:
    """Counts of consecutive cycles, each at the LM629 sample it was read at: floor(board time /
    T) T (the board time is the request's; the emulated chips sample on multiples of T =
    2048 / f_clk = 256 us), differenced twice."""
    from amr_hil.replay.data import load_run

    run = load_run(log, progress=False)
    enc = run.encoder
    config = load_config(None, [])
    units = wheel_units(config)
    per_m = np.array([units.counts_per_m, wheel_units(config, "right").counts_per_m])
    t = np.floor(enc["board_time_us"] * 1e-6 / units.sample_period_s + 1e-9)
    t *= units.sample_period_s
    counts = np.stack([enc["left_counts"], enc["right_counts"]], axis=1)
    speed = np.diff(counts, axis=0) / per_m[None, :] / np.diff(t)[:, None]
    middle = 0.5 * (t[1:] + t[:-1])
    accel = np.diff(speed, axis=0) / np.diff(middle)[:, None]
    return float(np.max(np.abs(accel)))


@pytest.mark.slow
def test_the_encoder_measured_wheel_acceleration_stays_within_the_limit(
    tmp_path: FilePath,
) -> None:
    # From the encoder counts of consecutive cycles, differenced twice: the raw measure the count
    # quantisation (15.7 um, +-2 counts per cycle^2 = +-0.31 m/s^2) is in.
    log = tmp_path / "run.mcap"
    code = main(["run", "--lockstep", "--path", str(PATHS / "paper_3_1.toml"), "--log", str(log)])
    assert code == 0
    assert _measured_peak_accel(log) <= 1.05 * Config().limits.wheel_accel_max


def _sim_stderr(capsys: pytest.CaptureFixture[str], path_file: FilePath) -> list[str]:
    assert main(["sim", "--path", str(path_file)]) == 0
    return [line for line in capsys.readouterr().err.splitlines() if "warning" in line]


def test_sim_warns_of_the_squares_loops_naming_each_corner(
    capsys: pytest.CaptureFixture[str],
) -> None:
    # Each corner heads along the next edge: leaving corner m-1 the law is alpha = pi/2 off the
    # arc to corner m (alpha_0 = theta_{m-1} + theta_m - 2 beta); the arc's own heading at m
    # is 2 beta - theta_{m-1}: 0 at (2, 0), pi/2 at (2, 2), pi at (0, 2), -pi/2 at (0, 0).
    lines = _sim_stderr(capsys, PATHS / "square.toml")
    assert len(lines) == 4
    for m, fix in zip((1, 2, 3, 4), ("0", "1.571", "3.142", "-1.571"), strict=True):
        assert f"motion {m} (" in lines[m - 1] and "loop" in lines[m - 1]
        assert f"a heading of {fix} rad at motion {m}" in lines[m - 1]


def test_sim_says_nothing_of_a_path_whose_motions_lie_on_their_circles(
    capsys: pytest.CaptureFixture[str],
) -> None:
    for name in ("paper_3_2", "figure_eight", "lane_change", "reverse_parking"):
        assert _sim_stderr(capsys, PATHS / f"{name}.toml") == []


def test_sim_warns_of_a_reversal_at_a_motion_passed_at_speed(
    capsys: pytest.CaptureFixture[str], tmp_path: FilePath
) -> None:
    # Forward to (1, 0) at 0.3 m/s, then back to (0.5, 0): the second segment is driven
    # backwards (b1_0 = -cos(0 - pi) = 1 > 0), so the robot must reverse at motion 1.
    file = tmp_path / "back.toml"
    file.write_text(
        "[[motion]]\nx = 0.0\ny = 0.0\ntheta = 0.0\nv = 0.0\n"
        "[[motion]]\nx = 1.0\ny = 0.0\ntheta = 0.0\nv = 0.3\neps = 0.01\n"
        "[[motion]]\nx = 0.5\ny = 0.0\ntheta = 0.0\nv = 0.0\neps = 0.01\n"
    )
    lines = _sim_stderr(capsys, file)
    assert len(lines) == 1
    assert "motion 2 (0.5, 0, 0)" in lines[0] and "reverses at motion 1" in lines[0]
    assert "v = 0 at motion 1" in lines[0]


@pytest.mark.slow
def test_run_warns_too(capsys: pytest.CaptureFixture[str], tmp_path: FilePath) -> None:
    code = main(
        [
            "run",
            "--lockstep",
            "--path",
            str(PATHS / "square.toml"),
            "--duration",
            "0.05",
            "--log",
            str(tmp_path / "r.mcap"),
        ]
    )
    assert code == 1  # not completed within the duration
    err = capsys.readouterr().err
    assert err.count("amr-hil run: warning:") == 4


class _WithoutMode:
    """A config whose to_dict() lacks limits.mode and accel_headroom: a log of the version before
    the keys existed."""

    def __init__(self, config: Config) -> None:
        self._config = config

    def to_dict(self) -> dict[str, Any]:
        data = self._config.to_dict()
        data["limits"] = {
            k: v for k, v in data["limits"].items() if k not in ("mode", "accel_headroom")
        }
        return data


def test_resim_reruns_the_mode_a_log_was_recorded_in(tmp_path: FilePath) -> None:
    from amr_hil.log import RunLogWriter

    path = load_path(PATHS / "paper_3_1.toml")
    for mode in ("scale", "lookahead"):
        config = load_config(None, [f"limits.mode={mode}"])
        log = tmp_path / f"{mode}.mcap"
        with RunLogWriter(
            log, config=config, path=path, versions={}, queue_size=100, flush_period_s=1.0,
            threaded=False,
        ) as writer:  # fmt: skip
            simulate(path, config, duration_s=20.0, writer=writer)
        assert resimulate(log, progress=False).identical
    # A log without the key (before it existed) ran what is now the scale mode.
    scale = load_config(None, ["limits.mode=scale"])
    old = tmp_path / "old.mcap"
    with RunLogWriter(
        old, config=_WithoutMode(scale), path=path, versions={}, queue_size=100,  # type: ignore[arg-type]
        flush_period_s=1.0, threaded=False,
    ) as writer:  # fmt: skip
        simulate(path, scale, duration_s=20.0, writer=writer)
    assert resimulate(old, progress=False).identical
    other = resimulate(old, overrides={"limits": {"mode": "lookahead"}}, progress=False)
    assert not other.identical
