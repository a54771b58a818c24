"""Section 2.2: tracking ordered, discontinuous motions, eq. (21)-(27).

The target index m is 0-based: motion 0 of the path is the start pose and m starts at 1 (the
paper's m = 2). Each step:

1. Switching (24): while |a| <= eps_m to target m and m is not the last motion, m <- m + 1 and a
   new segment starts (tau = 0). Reaching the last motion (|a| <= eps_last) ends the run: from
   then on v = omega = 0 and ``done`` is set.
2. Segment law. If v_{m-1} + v_m == 0 the regulator of section 2.1 drives the robot to f_m
   (eq. 18-19). Otherwise the speed follows the cubic (26)
       v(tau) = v0 + 3 dv (tau/tau_f)^2 - 2 dv (tau/tau_f)^3,   dv = v_m - v0,
   with tau_f = 2 d_{m-1} / (v0 + v_m) (the corrected eq. 27: the time to cover d_{m-1} at the
   profile's mean speed), and is held at v_m once tau >= tau_f. Continuity: v0 is the speed the
   tracker commanded on the previous step, not the nominal v_{m-1}; the two agree when the
   previous profile had ended, and when the switch comes early or late the next profile starts
   from the actual speed, so v is continuous across every switch (as long as the sign below
   does not flip at the switch).
3. Sign: v = speed * approach_factor(b1): opposite to b1, so a' = b1 v <= 0 and the robot
   approaches the target; inside |b1| < b1_min the factor goes linearly through 0 (see
   controller.py). omega then follows eq. (19) with this v.
4. Stop motions (v_m = 0: the last one, and any middle one): the cubic brings the speed down,
   and the regulator of section 2.1 takes over (latched) where its |v| (eq. 18, ~ gamma a),
   above the profile's |v| earlier in the segment, is no longer above it, or when the profile
   ends. It converges exponentially, so the robot comes within eps_m of the motion instead of
   halting short of it. Taking over at the crossing keeps v continuous; a regulator already
   slower at tau = 0 (a short segment) lets the profile run to tau_f, and only a robot still
   lagging at tau_f sees a step up of gamma a.
"""

from __future__ import annotations

import math
from typing import Any, NamedTuple

from amr_hil.config import ControllerConfig
from amr_hil.controller import (
    PostureError,
    approach_factor,
    posture_error,
    regulate,
    steer,
)
from amr_hil.kinematics import Pose2D
from amr_hil.path import Path

MODE_REGULATOR = "regulator"  # v_{m-1} + v_m == 0: section 2.1
MODE_PROFILE = "profile"  # cubic speed profile (26)-(27), held at v_m after tau_f
MODE_FINAL = "final"  # stop motion (v_m = 0), regulator after the profile
MODE_DONE = "done"  # last motion reached, v = omega = 0


class ControllerRecord(NamedTuple):
    """The /controller log message of one control step (units: s, m, rad, m/s, rad/s).

    ``v`` and ``omega`` are the commands actually sent (after limits); ``v_ref``, ``omega_ref``
    are the law's output before limits, ``scale`` the common limit factor applied (1 = none) and
    ``limit`` the limit that set it (limits.BIND_*; 'wheel_accel_max per wheel' when the
    curvature could not be kept). ``target`` is the 0-based index of the current motion in the
    path file; ``mode`` one of 'regulator', 'profile', 'final', 'done' (see the module doc).
    In mode 'done' the reference is v_ref = omega_ref = 0 and ``v``, ``omega`` are the stop ramp
    of control.py (limit 'wheel_accel_max' while the ramp is under way).

    A NamedTuple (immutable) rather than a frozen dataclass: one is built every control step,
    and its 16 fields cost 3 us as a frozen dataclass, 0.4 us as a NamedTuple
    (bench/controller.py).
    """

    t: float
    xe: float
    ye: float
    theta_e: float
    a: float
    alpha: float
    b1: float
    b2: float
    v: float
    omega: float
    target: int
    v_ref: float
    omega_ref: float
    scale: float
    limit: str
    mode: str

    def to_message(self) -> dict[str, Any]:
        """The JSON-able dict written to the /controller topic (field names as above)."""
        return {
            "t": self.t,
            "xe": self.xe,
            "ye": self.ye,
            "theta_e": self.theta_e,
            "a": self.a,
            "alpha": self.alpha,
            "b1": self.b1,
            "b2": self.b2,
            "v": self.v,
            "omega": self.omega,
            "target": self.target,
            "v_ref": self.v_ref,
            "omega_ref": self.omega_ref,
            "scale": self.scale,
            "limit": self.limit,
            "mode": self.mode,
        }


class TrackerCommand(NamedTuple):
    """What the tracker asks for in one step, before limits (immutable, cheap to build)."""

    error: PostureError  # with respect to motion ``target``
    target: int
    v_mps: float
    omega_radps: float
    mode: str
    done: bool


class Tracker:
    """Stateful but deterministic: the output depends only on the sequence of (t, pose) given."""

    def __init__(
        self, path: Path, gains: ControllerConfig, *, switch_at_closest: bool = False
    ) -> None:
        """``switch_at_closest`` (lookahead mode): a motion is left (or, the last one, reached)
        at the step within eps_m that comes closest to it (``_closer_next``), not the first one:
        (24) holds throughout, and the switch pose is the nearest the step grid allows."""
        self._motions = path.motions
        self._refs = tuple(m.pose() for m in path.motions)
        self._d = path.distances()
        self._last = len(path.motions) - 1
        self._gamma = gains.gamma
        self._delta = gains.delta
        self._b1_min = gains.b1_min
        self._target = 1
        self._started = False
        self._t0 = 0.0  # start of the current segment: tau = t - t0
        self._v0 = 0.0
        self._tau_f = 0.0
        self._mode = MODE_REGULATOR
        self._v_prev = 0.0
        self._reg_above = False  # the regulator's |v| was above the profile's in this segment
        self._done = False
        self._v_applied = 0.0  # note_applied: the speed the limits let through (lookahead mode)
        self._braking = False  # note_applied: the look-ahead held that speed down
        self._closest = switch_at_closest
        self._a_last = math.inf  # |a| of the last step, same target (switch_at_closest)
        self._b1_last = 0.0  # and its b1

    @property
    def target(self) -> int:
        return self._target

    @property
    def done(self) -> bool:
        return self._done

    @property
    def segment_speed(self) -> float:
        """v0 of the current segment's profile (26): the speed it was entered at [m/s]."""
        return self._v0

    @property
    def last(self) -> int:
        """Index of the last motion."""
        return self._last

    def note_applied(self, v_mps: float, *, braking: bool = False) -> None:
        """The speed actually commanded after the limits on this step (lookahead mode): a segment
        then starts its profile (26) from the larger of it and the tracker's own previous speed,
        so a speed the limits raised (the approach of control.py) carries on across a switch.
        ``braking``: the look-ahead held the speed down for the next switch (a deliberate crawl,
        not the regulator's tail; see ``_closer_next``). Never called in scale mode, where the
        profile starts from the tracker's own speed."""
        self._v_applied = abs(v_mps)
        self._braking = braking

    def error_to(self, m: int, pose: Pose2D) -> PostureError:
        """The posture error of ``pose`` with respect to motion ``m`` (eq. 4, 7-9, 13-14)."""
        return posture_error(pose, self._refs[m])

    def entry_reference(self, m: int, err: PostureError, speed_mps: float) -> tuple[float, float]:
        """(v, omega) the tracker commands on the first step of motion ``m`` (1..last) for the
        error ``err`` to it, entered at ``speed_mps``: the profile's v0 (eq. 26 at tau = 0) with
        eq. (19), or the regulator of eq. (18)-(19) for a segment between two stops."""
        v_m = self._motions[m].v_mps
        if self._motions[m - 1].v_mps + v_m == 0.0 or speed_mps + v_m <= 0.0:
            return regulate(err, self._gamma, self._delta, self._b1_min)
        v = speed_mps * approach_factor(err.b1, self._b1_min)
        if err.a_m == 0.0:
            return 0.0, -self._delta * err.alpha_rad
        return v, steer(err, v, self._delta)

    def _start_segment(self, t_s: float) -> None:
        """Enter target m = self._target at time t_s (tau = 0), eq. (26)-(27)."""
        m = self._target
        v_m = self._motions[m].v_mps
        v0 = abs(self._v_prev)
        if self._v_applied > v0:
            v0 = self._v_applied
        self._t0 = t_s
        self._v0 = v0
        self._reg_above = False
        if self._motions[m - 1].v_mps + v_m == 0.0 or v0 + v_m <= 0.0:
            self._mode = MODE_REGULATOR
            self._tau_f = 0.0
        else:
            self._mode = MODE_PROFILE
            self._tau_f = 2.0 * self._d[m - 1] / (v0 + v_m)

    def _profile_speed(self, tau: float) -> float:
        """Eq. (26), held at v_m for tau >= tau_f."""
        v_m = self._motions[self._target].v_mps
        if tau >= self._tau_f:
            return v_m
        u = tau / self._tau_f
        dv = v_m - self._v0
        return self._v0 + dv * u * u * (3.0 - 2.0 * u)

    def _closer_next(self, err: PostureError) -> bool:
        """switch_at_closest: the next step will come nearer the motion than this one. The last
        step came ``closer`` nearer; at that pace the next one ends at |a - closer|, nearer while
        closer < 1.9 a, unless the robot has just passed the motion (b1 changes sign there), down
        to |a| = eps_m / 4 (nearer, the law's b2 = b2a / a makes omega swing with every count of
        odometry). A stop motion (v_m = 0), which the robot approaches ever more slowly, is held
        only while
        |a| > eps_m / 10 and the robot closes in at least 1.5 times as fast as the regulator,
        |b1| v > 1.5 gamma a, or crawls at the speed the look-ahead holds it to for the switch:
        the regulator's exponential tail (a' = -gamma a) comes ever closer without arriving, and
        is left at the first step within eps_m, as in (24)."""
        closer = self._a_last - err.a_m
        if not (0.0 < closer < 1.9 * err.a_m and err.b1 * self._b1_last > 0.0):
            return False
        motion = self._motions[self._target]
        if motion.v_mps > 0.0:
            return err.a_m > 0.25 * motion.eps_m
        if err.a_m <= 0.1 * motion.eps_m:
            return False
        return self._braking or abs(err.b1) * self._v_applied > 1.5 * self._gamma * err.a_m

    def step(self, t_s: float, pose: Pose2D) -> TrackerCommand:
        """One step of section 2.2 at time ``t_s`` [s] for the measured ``pose``."""
        if not self._started:
            self._started = True
            self._start_segment(t_s)
        err = posture_error(pose, self._refs[self._target])
        if not self._done:
            while err.a_m <= self._motions[self._target].eps_m:
                if self._closest and self._closer_next(err):
                    break
                if self._target == self._last:
                    self._done = True
                    self._mode = MODE_DONE
                    break
                self._target += 1
                self._start_segment(t_s)
                err = posture_error(pose, self._refs[self._target])
                self._a_last = math.inf
            self._a_last = err.a_m
            self._b1_last = err.b1
        if self._done:
            self._v_prev = 0.0
            return TrackerCommand(err, self._target, 0.0, 0.0, MODE_DONE, True)

        if self._mode == MODE_PROFILE:
            tau = t_s - self._t0
            speed = self._profile_speed(tau)
            v = speed * approach_factor(err.b1, self._b1_min)
            omega = steer(err, v, self._delta)
            if self._motions[self._target].v_mps == 0.0:
                v_reg, omega_reg = regulate(err, self._gamma, self._delta, self._b1_min)
                above = abs(v_reg) > abs(v)
                self._reg_above = self._reg_above or above
                if tau >= self._tau_f or (self._reg_above and not above):
                    self._mode = MODE_FINAL
                    v, omega = v_reg, omega_reg
        else:
            v, omega = regulate(err, self._gamma, self._delta, self._b1_min)
        self._v_prev = v
        return TrackerCommand(err, self._target, v, omega, self._mode, False)
