"""Run logs the replay tests read: a real ``sim`` run of the 3.2 path and a synthetic board run
(``sim_log``, ``board_log``; tests/conftest.py shares one of each per session as the fixtures
``sim_run`` and ``board_run``), and the small parts of log-writer tests (``FakePath``,
``controller_msg``)."""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any

from amr_hil import odometry
from amr_hil.config import Config
from amr_hil.control import MotionController
from amr_hil.kinematics import WheelSpeeds, integrate_arc, wheels_to_body
from amr_hil.log import RunLogWriter, pose_in_frame, topics
from amr_hil.path import load_path
from amr_hil.settings import wheel_map, wheel_units
from amr_hil.sim import simulate
from helpers.paths import PATH_3_2

MISSES = (100, 101, 700)  # cycles flagged as deadline misses in the synthetic board run
FAULT_CYCLE = 900  # cycle whose board status carries a flag


def sim_log(file: Path, config: Config | None = None) -> Any:
    """A real `amr-hil sim` run of the 3.2 path logged through RunLogWriter (synchronous)."""
    config = config or Config()
    path = load_path(PATH_3_2)
    with RunLogWriter(
        file, config=config, path=path, versions={"command": "sim"}, threaded=False
    ) as log:
        result = simulate(path, config, duration_s=60.0, writer=log)
        log.write(topics.EVENTS, round(result.t_end_s * 1e9),
                  {"t": result.t_end_s, "event": "end", "reason": "path_complete"})  # fmt: skip
    return result


def jitter(k: int) -> float:
    return 1e-4 * math.sin(0.37 * k)


def board_log(file: Path, *, initial: tuple[int, int] = (1000, -5000)) -> None:
    """A board-like run in the loop's record order: each cycle logs the command sent (the
    previous cycle's output), the encoder reading after the robot moved under it, the status,
    odometry, the controller step, timing and (every 10th cycle) link statistics. The robot is
    ideal; its counts (forward positive, as the loop logs them) are the rounded rim travel, so
    odometry drifts a little from the truth."""
    config = Config()
    path = load_path(PATH_3_2)
    dt = 1.0 / config.loop.rate_hz
    cr = config.robot.half_track
    units = wheel_units(config)
    wmap = wheel_map(config)
    params = odometry.OdometryParams.from_config(config, apply_wheel_signs=False)
    ctrl = MotionController(path, config)
    truth = path.start_pose()
    travel = [0.0, 0.0]
    state = odometry.start(path.start_pose(), *initial)
    command = WheelSpeeds(0.0, 0.0)
    with RunLogWriter(file, config=config, path=path, versions={}, threaded=False) as log:
        log.write(topics.EVENTS, 0, {"t": 0.0, "event": "start", "left_counts": initial[0],
                                     "right_counts": initial[1]})  # fmt: skip
        k = 0
        while True:
            t = k * dt
            tn = round(t * 1e9)
            if k:
                truth = integrate_arc(truth, *wheels_to_body(command, cr), dt)
                travel[0] += command.left_mps * dt
                travel[1] += command.right_mps * dt
            counts = [initial[i] + units.counts(travel[i]) for i in (0, 1)]
            log.write(topics.TRUTH, tn, pose_in_frame(tn, truth.x_m, truth.y_m, truth.theta_rad))
            axis0, axis1 = wmap.to_axes(command.left_mps, command.right_mps)
            log.write(topics.WHEELS_COMMAND, tn, {
                "t": t, "v_left_mps": command.left_mps, "v_right_mps": command.right_mps,
                "axis0_velocity_word": units.velocity_word(axis0),
                "axis1_velocity_word": units.velocity_word(axis1),
            })  # fmt: skip
            log.write(topics.WHEELS_ENCODER, tn, {"t": t, "left_counts": counts[0],
                      "right_counts": counts[1], "board_time_us": k * 10_000})  # fmt: skip
            flags = ["left.position_error"] if k == FAULT_CYCLE else []
            log.write(topics.BOARD_STATUS, tn, {"t": t, "left_status": 0x40 if flags else 0,
                      "right_status": 0, "board_flags": 0, "flags": flags})  # fmt: skip
            state = odometry.update(params, state, *counts).state
            p = state.pose
            log.write(topics.ODOM, tn, pose_in_frame(tn, p.x_m, p.y_m, p.theta_rad))
            out = ctrl.step(t, p, dt)
            log.write(topics.CONTROLLER, tn, out.record.to_message())
            command = out.wheels
            log.write(topics.LOOP_TIMING, tn, {
                "t": t, "period_s": dt + jitter(k), "compute_s": 1e-5 * (1 + k % 7),
                "round_trip_s": 2e-3 + 1e-6 * (k % 13), "deadline_miss": k in MISSES,
                "cycle": k,
            })  # fmt: skip
            if k % 10 == 0:
                log.write(topics.LINK, tn, {"t": t, "frames_sent": k + 1,
                          "frames_received": k + 1, "crc_errors": 0, "timeouts": 0})  # fmt: skip
            if out.done or k == 6000:
                break
            k += 1
        log.write(topics.EVENTS, tn, {"t": t, "event": "end", "reason": "path_complete"})


class FakePath:
    """Stands in for amr_hil.path.Path: anything with to_dict() is accepted."""

    def to_dict(self) -> dict[str, Any]:
        return {
            "source": "test.toml",
            "motions": [
                {"x_m": 0.0, "y_m": 0.0, "theta_rad": 0.0, "v_mps": 0.0, "eps_m": 0.0},
                {"x_m": 1.0, "y_m": 0.0, "theta_rad": 0.0, "v_mps": 0.0, "eps_m": 0.05},
            ],
        }


def controller_msg(t: float, k: int) -> dict[str, Any]:
    return {
        "t": t, "xe": 0.1 * k, "ye": -0.2, "theta_e": 0.3, "a": 1.0 / 3.0, "alpha": -0.5,
        "b1": 0.9, "b2": 1.1, "v": 0.25, "omega": math.pi / 7, "target": 1,
    }  # fmt: skip
