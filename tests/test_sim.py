"""Kinematic simulation and `amr-hil sim`: completion, determinism, the MCAP log."""

from __future__ import annotations

import dataclasses
import json
import math
from pathlib import Path as FilePath
from typing import Any

import pytest
from helpers import problems
from helpers.paths import PATH_3_1, PATH_3_2
from helpers.raw_log import metadata as raw_metadata
from helpers.raw_log import raw_messages

from amr_hil import cli
from amr_hil.config import Config
from amr_hil.control import MotionController
from amr_hil.errors import AmrHilError
from amr_hil.kinematics import Pose2D, WheelSpeeds, integrate_arc
from amr_hil.log import topics
from amr_hil.path import load_path
from amr_hil.sim import simulate


@pytest.mark.parametrize("file", [PATH_3_1, PATH_3_2], ids=["3.1", "3.2"])
def test_paper_paths_complete_under_default_limits(file: FilePath) -> None:
    path = load_path(file)
    config = Config()
    result = simulate(path, config, duration_s=120.0)
    assert result.completed
    assert result.final_distance_m <= path.motions[-1].eps_m
    assert [r.index for r in result.reached] == list(range(1, len(path.motions)))
    assert result.peak_v_mps <= config.limits.v_max + 1e-12
    assert result.peak_omega_radps <= config.limits.omega_max + 1e-12


def test_paper_3_2_cruises_at_the_papers_speed() -> None:
    # V = 0.5 m/s on motions 2..5: the robot reaches it (and no more: v_max is 0.6).
    result = simulate(load_path(PATH_3_2), Config(), duration_s=120.0)
    assert result.peak_v_mps == pytest.approx(0.5, abs=1e-6)


def test_control_step_is_deterministic_and_resimulates_from_poses() -> None:
    # Feed the poses the controller saw back into a fresh MotionController (what log
    # re-simulation does): the records are identical.
    path = load_path(PATH_3_2)
    config = Config()
    dt = 1.0 / config.loop.rate_hz
    first = MotionController(path, config)
    pose = path.start_pose()
    poses, records = [], []
    for k in range(600):
        out = first.step(k * dt, pose, dt)
        poses.append(pose)
        records.append(out.record)
        pose = integrate_arc(pose, out.v_mps, out.omega_radps, dt)
    again = MotionController(path, config)
    assert [again.step(k * dt, p, dt).record for k, p in enumerate(poses)] == records


@pytest.mark.parametrize("t", [math.nan, math.inf])
def test_control_step_refuses_a_time_that_is_not_finite(t: float) -> None:
    # In a profile segment tau = t - t0 enters eq. (26): a NaN time made NaN wheel commands.
    path = load_path(PATH_3_2)
    controller = MotionController(path, Config())
    controller.step(0.0, path.start_pose(), 0.01)
    with pytest.raises(AmrHilError, match="time"):
        controller.step(t, path.start_pose(), 0.01)


def test_not_completed_within_duration() -> None:
    result = simulate(load_path(PATH_3_2), Config(), duration_s=2.0)
    assert not result.completed
    assert result.t_end_s == pytest.approx(2.0)
    assert result.steps == 201  # t = 0, 0.01, ..., 2.00


def test_cli_prints_summary_and_exit_status(capsys: pytest.CaptureFixture[str]) -> None:
    assert cli.main(["sim", "--path", str(PATH_3_2)]) == 0
    out = capsys.readouterr().out
    for index in range(1, 7):
        assert f"motion {index} reached at t =" in out
    assert "final pose" in out and "peak |v|" in out and "path completed" in out
    assert cli.main(["sim", "--path", str(PATH_3_2), "--duration", "3"]) == 1
    captured = capsys.readouterr()
    assert "NOT completed" in captured.out and "not completed" in captured.err


@pytest.mark.parametrize("duration", ["0", "-1", "nan", "soon"])
def test_cli_rejects_bad_duration(capsys: pytest.CaptureFixture[str], duration: str) -> None:
    with pytest.raises(SystemExit) as info:
        cli.main(["sim", "--path", str(PATH_3_2), "--duration", duration])
    assert info.value.code == 2
    assert "--duration" in capsys.readouterr().err


def _read(file: FilePath) -> tuple[dict[str, list[tuple[int, Any]]], dict[str, dict[str, str]]]:
    return raw_messages(file, log_time_order=True), raw_metadata(file)


def test_cli_log_reads_back_with_mcap(
    tmp_path: FilePath, capsys: pytest.CaptureFixture[str]
) -> None:
    log = tmp_path / "run.mcap"
    args = ["sim", "--path", str(PATH_3_2), "--log", str(log), "--set", "loop.rate_hz=50"]
    assert cli.main(args) == 0
    assert str(log) in capsys.readouterr().out
    messages, metadata = _read(log)

    truth, controller = messages[topics.TRUTH], messages[topics.CONTROLLER]
    assert len(truth) == len(controller) > 100
    required = topics.SCHEMAS[topics.CONTROLLER]["required"]
    for (t_ns, rec), (t2_ns, pose) in zip(controller, truth, strict=True):
        assert t_ns == t2_ns == round(rec["t"] * 1e9)
        assert set(required) <= set(rec)
        assert problems(topics.CONTROLLER, rec) == []
        assert pose["frame_id"] == "world" and problems(topics.TRUTH, pose) == []
    assert [rec["target"] for _, rec in controller] == sorted(
        rec["target"] for _, rec in controller
    )
    assert controller[-1][1]["target"] == 6 and controller[-1][1]["v"] == 0.0
    reached = [m["target"] for _, m in messages[topics.EVENTS] if m["event"] == "motion_reached"]
    assert reached == [1, 2, 3, 4, 5, 6]

    # zero-order hold: each logged pose is the exact arc of the previous one under its command
    dt = 1.0 / 50.0
    for (_, p0), (_, rec), (_, p1) in zip(truth, controller, truth[1:], strict=False):
        x, y, th = topics.pose_from_message(p0)
        nxt = integrate_arc(Pose2D(x, y, th), rec["v"], rec["omega"], dt)
        x1, y1, _ = topics.pose_from_message(p1)
        assert math.hypot(nxt.x_m - x1, nxt.y_m - y1) < 1e-9

    config = json.loads(metadata["config"]["json"])
    assert config["loop"]["rate_hz"] == 50.0 and config["controller"]["gamma"] == 1.35
    path = json.loads(metadata["path"]["json"])
    assert len(path["motion"]) == 7 and path["source"] == str(PATH_3_2)
    ((t_path, drawn),) = messages[topics.PATH]
    start_ns = int(metadata["clock"]["start_unix_ns"])
    assert t_path == 0
    assert drawn["timestamp"] == {"sec": start_ns // 10**9, "nsec": start_ns % 10**9}
    assert [(p["position"]["x"], p["position"]["y"]) for p in drawn["poses"]] == [
        (m["x"], m["y"]) for m in path["motion"]
    ]
    # The run's real date: log times are Unix ns from the sim command's wall clock.
    assert int(metadata["clock"]["start_unix_ns"]) > 1_700_000_000 * 10**9


@pytest.mark.parametrize("gamma", [1.35, 2.0, 4.0])
def test_no_control_step_leaves_the_wheel_acceleration_limit(gamma: float) -> None:
    # With gamma = 2 the regulator still asks ~ gamma a = 0.02 m/s per wheel when the last
    # motion is reached; zeroing that at once was 2.018 m/s^2 > wheel_accel_max = 2. The stop
    # ramps instead: every step, the done ones included, stays within accel * dt, and the
    # wheels are exactly zero a few steps after 'done'.
    base = Config()
    config = dataclasses.replace(base, controller=dataclasses.replace(base.controller, gamma=gamma))
    path = load_path(PATH_3_2)
    dt = 1.0 / config.loop.rate_hz
    step = config.limits.wheel_accel_max * dt
    ctrl = MotionController(path, config)
    pose = path.start_pose()
    prev = WheelSpeeds(0.0, 0.0)
    done_at = None
    for k in range(12_000):
        out = ctrl.step(k * dt, pose, dt)
        assert abs(out.wheels.left_mps - prev.left_mps) <= step * (1 + 1e-9), k
        assert abs(out.wheels.right_mps - prev.right_mps) <= step * (1 + 1e-9), k
        assert out.stopped == ctrl.stopped == (out.done and out.wheels == WheelSpeeds(0.0, 0.0))
        if out.done and done_at is None:
            done_at = k
        if out.stopped:
            break
        prev = out.wheels
        pose = integrate_arc(pose, out.v_mps, out.omega_radps, dt)
    assert done_at is not None and out.stopped and k - done_at <= 3
    assert (out.v_mps, out.omega_radps) == (0.0, 0.0) and out.record.mode == "done"
