"""Kinematic simulation: the ideal robot of eq. (3) under ``MotionController``, no board.

The controller runs at ``loop.rate_hz``; between steps its (v, omega) are held (zero-order hold)
and the pose advances by the exact arc of ``integrate_arc``. Time starts at 0 s. A writer (e.g.
amr_hil.log.RunLogWriter) may be passed in; the simulation itself does no I/O. Log times are
``start_unix_ns`` (the caller's wall clock at the start; 0 by default) plus the simulated clock.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any, Protocol

from amr_hil.config import Config
from amr_hil.control import MotionController
from amr_hil.errors import AmrHilError
from amr_hil.kinematics import Pose2D, integrate_arc, wrap_angle
from amr_hil.log import topics
from amr_hil.path import Path
from amr_hil.tracker import ControllerRecord


class LogSink(Protocol):
    def set_time_origin(self, start_unix_ns: int) -> None: ...
    def write(self, topic: str, log_time_ns: int, message: dict[str, Any]) -> None: ...


@dataclass(frozen=True, slots=True)
class Reached:
    """Motion ``index`` was reached (switch of eq. 24, or the end) at ``t_s`` with |a| = a_m."""

    index: int
    t_s: float
    a_m: float


@dataclass(frozen=True, slots=True)
class SimResult:
    completed: bool  # the last motion was reached
    reached: tuple[Reached, ...]
    t_end_s: float  # time of the last step
    steps: int
    final_pose: Pose2D
    final_distance_m: float  # to the last motion's position
    final_heading_error_rad: float  # wrap(theta - theta_last)
    peak_v_mps: float
    peak_omega_radps: float
    records: tuple[ControllerRecord, ...]  # every step, when keep_records


def simulate(
    path: Path,
    config: Config,
    *,
    duration_s: float,
    writer: LogSink | None = None,
    keep_records: bool = False,
    start_unix_ns: int = 0,
) -> SimResult:
    """Run until the last motion is reached and the wheels have ramped to zero, or ``duration_s``
    of simulated time has passed.

    With a ``writer``, every step logs /truth (the pose the controller saw) and /controller,
    /path has the motions, and /events gets 'start', one 'motion_reached' per motion and 'end'
    (reason 'path_complete' or 'duration').
    """
    if not (duration_s > 0.0 and math.isfinite(duration_s)):
        raise AmrHilError(f"sim: duration must be a finite time > 0 s, got {duration_s!r}")
    dt = 1.0 / config.loop.rate_hz
    n_max = math.ceil(duration_s * config.loop.rate_hz - 1e-9)
    controller = MotionController(path, config)
    pose = path.start_pose()
    reached: list[Reached] = []
    records: list[ControllerRecord] = []
    peak_v = peak_omega = 0.0
    target = controller.target
    t = 0.0
    k = 0
    done = False
    while k <= n_max:
        t = k * dt
        out = controller.step(t, pose, dt)
        rec = out.record
        n_reached = len(reached)
        if rec.target != target:
            for index in range(target, rec.target):
                m = path.motions[index]
                reached.append(Reached(index, t, math.hypot(pose.x_m - m.x_m, pose.y_m - m.y_m)))
            target = rec.target
        if out.done and not done:
            reached.append(Reached(rec.target, t, rec.a))
            done = True
        if keep_records:
            records.append(rec)
        if writer is not None:
            t_ns = start_unix_ns + round(t * 1e9)
            if k == 0:
                writer.set_time_origin(start_unix_ns)
                motions = [(m.x_m, m.y_m, m.theta_rad) for m in path.motions]
                writer.write(topics.PATH, t_ns, topics.path_poses(t_ns, motions))
                writer.write(topics.EVENTS, t_ns, topics.event(t, "start"))
            truth = topics.pose_in_frame(t_ns, pose.x_m, pose.y_m, pose.theta_rad)
            writer.write(topics.TRUTH, t_ns, truth)
            writer.write(topics.CONTROLLER, t_ns, rec.to_message())
            for r in reached[n_reached:]:
                event = topics.event(t, "motion_reached", target=r.index, a=r.a_m)
                writer.write(topics.EVENTS, t_ns, event)
            if out.stopped or k == n_max:
                reason = "path_complete" if done else "duration"
                writer.write(topics.EVENTS, t_ns, topics.event(t, "end", reason=reason))
        if out.stopped:
            break
        peak_v = max(peak_v, abs(out.v_mps))
        peak_omega = max(peak_omega, abs(out.omega_radps))
        pose = integrate_arc(pose, out.v_mps, out.omega_radps, dt)
        k += 1
    last = path.motions[-1]
    return SimResult(
        completed=done,
        reached=tuple(reached),
        t_end_s=t,
        steps=k + 1 if k <= n_max else k,
        final_pose=pose,
        final_distance_m=math.hypot(pose.x_m - last.x_m, pose.y_m - last.y_m),
        final_heading_error_rad=wrap_angle(pose.theta_rad - last.theta_rad),
        peak_v_mps=peak_v,
        peak_omega_radps=peak_omega,
        records=tuple(records),
    )
