"""The one control step shared by the simulation, the real-time loop and log re-simulation.

``MotionController(path, config).step(t_s, pose, dt_s)`` runs the tracker (section 2.2), the
limits (limits.py) and the wheel mapping (eq. 2, counter-clockwise). It is deterministic and
pure apart from its own state: no clocks, no I/O; the same (t, pose, dt) sequence gives the same
outputs. ``dt_s`` is the period the command will be held for (used by the acceleration limit).
The previous wheel command starts at zero: the robot is assumed at rest at the first step.

Two modes (``limits.mode``, docs/control.md):

* **scale**: the tracker's (v, omega) scaled by one factor under every limit (``apply_limits``),
  the behaviour of amr-hil before the mode existed; its logs are reproduced bit for bit.
* **lookahead**: the tracker's command is shaped along the law's own family (19), omega(v) =
  -b2 v - delta alpha: |v| raised to the approach speed on the way to a stop (regulation on time,
  ``controller.approach_speed``, which also carries the robot off the b1 = alpha = 0
  equilibrium, the way it last moved), |v| <= v_max, |v| braked to 0 where b1 crosses 0 (the
  reversal), each with omega from (19), then |omega| <= omega_max on its own (v kept). The wheel
  limits then keep this command's curvature (``limits.limit_along``: the largest factor on its
  ray, the jerk of each wheel softened) under caps that look ahead: before a switch the robot
  brakes to the speed from which the next motion's command is reachable within one step
  (``limits.switch_speed``), and the speed is held to where omega's rate of change and the
  ray's turn fit the wheels' acceleration. The tracker leaves each motion at the step within
  eps that comes closest to it. Each wheel command that is not zero is at least one LM629
  velocity word, so no command is silently a standstill. Wherever nothing of this acts
  (``limit`` is 'none') the command is the tracker's, eq. (18)-(19) or (26)-(27) with (19).

The stop. When the tracker reaches the last motion (``done``) its reference is v = omega = 0,
but the wheels are not zeroed at once: from the step that reaches it on, ``limits.ramp_to_stop``
brings them down from the previous command within the commanded acceleration (curvature kept;
``limit`` names wheel_accel_max while the ramp holds them up), and they are exactly zero on the
first step that can reach zero (``stopped``), usually the same step or the next few. So no
output of ``step`` ever leaves the limits. A caller that stops calling ``step`` at ``done`` (the
loop, the simulation) holds or ramps on from ``wheels`` of that step.
"""

from __future__ import annotations

import math
from typing import NamedTuple

from amr_hil.config import Config
from amr_hil.controller import PostureError, approach_speed, steer
from amr_hil.errors import AmrHilError
from amr_hil.kinematics import Pose2D, WheelSpeeds, wheels_to_body
from amr_hil.limits import (
    BIND_APPROACH,
    BIND_NONE,
    BIND_OMEGA,
    BIND_REVERSAL,
    BIND_V,
    BIND_VELOCITY_WORD,
    LimitResult,
    limit_along,
    ramp_step,
    scale_limits,
    switch_speed,
)
from amr_hil.path import Path
from amr_hil.settings import wheel_units
from amr_hil.tracker import MODE_FINAL, MODE_PROFILE, ControllerRecord, Tracker, TrackerCommand

_STOPPED = WheelSpeeds(0.0, 0.0)

APPROACH_FRACTION = 0.5
"""Lookahead mode: the approach brakes the centre at this fraction of the commanded wheel
acceleration, leaving the rest to the steering (a wheel changes by v' (1 + |kappa| Cr))."""
APPROACH_OMEGA = 1.0
"""Lookahead mode: the approach speed turns the robot by at most this [rad/s] through the b2 v
of eq. (19), |b2 a| v / a: fast only where it heads for the target along a wide circle."""
BRAKE_FRACTION = 0.8
"""Lookahead mode: the look-ahead brakes for a switch at this fraction of what the wheels allow
on the current curvature, the rest absorbing the curvature's change on the way."""
SWITCH_FRACTION = 0.8
"""Lookahead mode: the switch speed leaves a wheel this fraction of one step's acceleration, the
rest absorbing the difference between the predicted and the actual command at the switch."""
TURN_FRACTION = 0.5
"""Lookahead mode: the wheel speed is held to where the command's ray, turning at the rate seen
on the last step, moves a wheel by at most this fraction of one step's acceleration."""
JERK_FRACTION = 0.5
"""Lookahead mode: where the bounds allow, a wheel's change differs from its last change by at
most this fraction of one step's acceleration (a full reversal of acceleration takes four
steps), so the LM629 servo is not kicked by steps of acceleration."""
LATENCY_STEPS = 2
"""Lookahead mode: the distance to a switch is shortened by this many steps at the current
speed: the step being commanded and one period of command latency on a board (loop.py)."""


class ControlOutput(NamedTuple):
    """One step's output (immutable; a NamedTuple as one is built every control step)."""

    record: ControllerRecord  # the /controller message
    v_mps: float  # after limits
    omega_radps: float  # after limits
    wheels: WheelSpeeds  # after limits, left / right rim speed
    done: bool  # last motion reached: the wheels ramp to zero from now on
    curvature_kept: bool  # False when the acceleration limit had to act per wheel
    stopped: bool  # done and the wheels are exactly zero (they stay zero)


class MotionController:
    """Tracker + limits + wheel speeds for one path and one configuration."""

    def __init__(self, path: Path, config: Config) -> None:
        lookahead = config.limits.mode == "lookahead"
        self._tracker = Tracker(path, config.controller, switch_at_closest=lookahead)
        self._limits = config.limits
        self._half_track = config.robot.half_track
        self._ramp_accel = config.limits.command_accel_mps2
        self._scale_accel = config.limits.wheel_accel_max
        self._wheels = _STOPPED
        self._lookahead = _Lookahead(path, config, self._tracker) if lookahead else None

    @property
    def target(self) -> int:
        return self._tracker.target

    @property
    def done(self) -> bool:
        """The last motion was reached (the wheels may still be ramping down)."""
        return self._tracker.done

    @property
    def stopped(self) -> bool:
        """The last motion was reached and the wheel commands are zero."""
        return self._tracker.done and self._wheels == _STOPPED

    def step(self, t_s: float, pose: Pose2D, dt_s: float) -> ControlOutput:
        """Command for the pose measured at ``t_s`` [s], held for ``dt_s`` [s] (> 0).

        The inputs are checked here, once (AmrHilError: a time, pose or period that is not
        finite, dt_s <= 0), and the output before it leaves; the tracker and the limits
        behind this edge check nothing again."""
        finite = math.isfinite
        if not (finite(t_s) and dt_s > 0.0 and finite(dt_s)):
            raise AmrHilError(
                f"controller: time and dt_s must be finite, dt_s > 0: t = {t_s!r} s, "
                f"dt_s = {dt_s!r} s"
            )
        if not (finite(pose.x_m) and finite(pose.y_m) and finite(pose.theta_rad)):
            raise AmrHilError(f"controller: pose is not finite at t = {t_s!r} s: {pose}")
        cmd = self._tracker.step(t_s, pose)
        lookahead = self._lookahead
        if cmd.done:
            lim = ramp_step(self._wheels, self._ramp_accel * dt_s, self._half_track)
        elif lookahead is not None:
            lim = lookahead.step(pose, cmd, self._wheels, dt_s)
        else:
            lim = scale_limits(
                cmd.v_mps, cmd.omega_radps, self._wheels, self._scale_accel * dt_s,
                self._limits, self._half_track,
            )  # fmt: skip
        wheels = lim.wheels
        if not (finite(wheels.left_mps) and finite(wheels.right_mps)):
            raise AmrHilError(
                f"controller: command not finite at t = {t_s!r} s: v {cmd.v_mps!r} m/s, "
                f"omega {cmd.omega_radps!r} rad/s from the pose {pose}"
            )
        self._wheels = wheels
        if lookahead is not None:
            lookahead.v_out = lim.v_mps
            self._tracker.note_applied(lim.v_mps, braking=lookahead.braking)
        err = cmd.error
        record = ControllerRecord(
            t_s, err.xe_m, err.ye_m, err.theta_e_rad, err.a_m, err.alpha_rad, err.b1, err.b2,
            lim.v_mps, lim.omega_radps, cmd.target, cmd.v_mps, cmd.omega_radps, lim.scale,
            lim.binding, cmd.mode,
        )  # fmt: skip
        done = cmd.done
        return ControlOutput(
            record, lim.v_mps, lim.omega_radps, wheels, done, lim.curvature_kept,
            done and wheels == _STOPPED,
        )  # fmt: skip


class _Lookahead:
    """The lookahead mode's step: shape the tracker's command, then limit it along its ray
    (module docstring; docs/control.md has the equations)."""

    def __init__(self, path: Path, config: Config, tracker: Tracker) -> None:
        self._tracker = tracker
        self._motions = path.motions
        self._last = len(path.motions) - 1
        self._limits = config.limits
        self._v_max = config.limits.v_max
        self._omega_max = config.limits.omega_max
        self._cr = config.robot.half_track
        self._delta = config.controller.delta
        self._b1_min = config.controller.b1_min
        self._accel = config.limits.command_accel_mps2
        self._approach_decel = APPROACH_FRACTION * self._accel
        self._word_left = wheel_units(config, "left").rim_mps(1)
        self._word_right = wheel_units(config, "right").rim_mps(1)
        # The error of each motion m with respect to motion m + 1: the switch's nominal pose.
        refs = [m.pose() for m in path.motions]
        self._nominal = [
            tracker.error_to(m + 1, refs[m]) if m < self._last else None
            for m in range(len(refs))
        ]
        self.v_out = 0.0  # the last commanded v (set by MotionController)
        self.braking = False  # the look-ahead holds the speed down for the next switch
        self._direction = 0.0  # sign of the last shaped v: the approach's way in the b1 band
        self._final_target = -1  # the target whose regulator hand-over (mode 'final') began
        self._final_cap = 0.0  # the approach's cap there: the speed at the hand-over
        self._ray: tuple[float, float, int, str] | None = None  # last shaped wheel direction
        self._change_left = 0.0  # the last step's change of the wheel commands [m/s]
        self._change_right = 0.0

    def step(
        self, pose: Pose2D, cmd: TrackerCommand, previous: WheelSpeeds, dt_s: float
    ) -> LimitResult:
        err = cmd.error
        v, omega, binding = self._shape(err, cmd, dt_s)
        step = self._accel * dt_s
        cr = self._cr
        scale_cap = self._scale_cap(pose, cmd, v, omega, step, dt_s, previous)
        lim = limit_along(
            v, omega, previous, step, scale_cap, self._limits, cr,
            self._change_left, self._change_right, JERK_FRACTION * step,
        )  # fmt: skip
        wheels = lim.wheels
        self._change_left = wheels.left_mps - previous.left_mps
        self._change_right = wheels.right_mps - previous.right_mps
        wl, wr = wheels.left_mps, wheels.right_mps
        word_l, word_r = self._word_left, self._word_right
        if 0.0 < abs(wl) < 0.5 * word_l or 0.0 < abs(wr) < 0.5 * word_r:
            # A wheel below half an LM629 velocity word would be sent as 0: one word instead.
            if 0.0 < abs(wl) < 0.5 * word_l:
                wl = math.copysign(word_l, wl)
            if 0.0 < abs(wr) < 0.5 * word_r:
                wr = math.copysign(word_r, wr)
            wheels = WheelSpeeds(wl, wr)
            v_out, omega_out = wheels_to_body(wheels, cr)
            return LimitResult(
                v_out, omega_out, wheels, lim.scale, BIND_VELOCITY_WORD, lim.curvature_kept
            )
        if lim.binding is not BIND_NONE or binding is BIND_NONE:
            return lim
        return LimitResult(lim.v_mps, lim.omega_radps, wheels, lim.scale, binding, True)

    def _shape(
        self, err: PostureError, cmd: TrackerCommand, dt_s: float
    ) -> tuple[float, float, str]:
        """The tracker's (v, omega) shaped along eq. (19): the approach speed, v_max, the
        reversal's braking, omega_max (module docstring); with the bound that acted last."""
        v = cmd.v_mps
        omega = cmd.omega_radps
        target = cmd.target
        binding = BIND_NONE
        a = err.a_m
        if self._motions[target].v_mps == 0.0:
            floor = self._approach(err, v, target, cmd.mode, dt_s)
            if floor > abs(v):
                v = self._approach_sign(err.b1) * floor
                binding = BIND_APPROACH
        if abs(v) > self._v_max:
            v = math.copysign(self._v_max, v)
            binding = BIND_V
        if binding is not BIND_NONE:
            omega = steer(err, v, self._delta)
        if v != 0.0 and a > 0.0:
            # Reversal: b1 swept through 0 by turning against C (see docs/control.md).
            sin_psi = -0.5 * err.b2a
            turn = -sin_psi * (omega + err.b2a / a * v)
            if turn != 0.0:
                left_s = abs(err.b1 / turn) - LATENCY_STEPS * dt_s
                reverse = BRAKE_FRACTION * self._accel * (left_s if left_s > 0.0 else 0.0)
                if abs(v) > reverse:
                    v = math.copysign(reverse, v)
                    omega = steer(err, v, self._delta)
                    binding = BIND_REVERSAL
        if abs(omega) > self._omega_max:
            omega = math.copysign(self._omega_max, omega)
            binding = BIND_OMEGA
        if v != 0.0:
            self._direction = 1.0 if v > 0.0 else -1.0
        return v, omega, binding

    def _scale_cap(
        self, pose: Pose2D, cmd: TrackerCommand, v: float, omega: float, step: float,
        dt_s: float, previous: WheelSpeeds,
    ) -> float:  # fmt: skip
        """The look-ahead's bound on the scale s of (v, omega): the switch cap, the ray's turn
        and omega's rate of change within the wheels' acceleration (inf: none)."""
        cr = self._cr
        target = cmd.target
        left, right = v - omega * cr, v + omega * cr
        scale_cap = math.inf
        self.braking = False
        if v != 0.0 and target < self._last:
            switch_cap = self._switch_cap(pose, cmd, v, omega, step, dt_s)
            self.braking = switch_cap < abs(v)  # held down for the next switch
            scale_cap = switch_cap / abs(v)
        size = math.hypot(left, right)
        if size > 0.0:
            turn_rate = self._turn_rate(left / size, right / size, target, cmd.mode, previous)
            if turn_rate > 0.0:
                scale_cap = min(scale_cap, math.sqrt(TURN_FRACTION * step / turn_rate) / size)
        else:
            self._ray = None
        # omega of (19) changes at delta^2 |alpha| (alpha' = -delta alpha); a clamped omega
        # starts to change at delta (omega_max + |b2 v|) when it lets go; a wheel sees Cr times
        # it, times s^2 at scale s (the law's rates scale with the speed driven).
        err = cmd.error
        delta = self._delta
        demand = delta * min(delta * abs(err.alpha_rad), self._omega_max + abs(err.b2 * v))
        if demand > 0.0:
            scale_cap = min(scale_cap, math.sqrt(TURN_FRACTION * self._accel / (demand * cr)))
        return scale_cap

    def _approach(self, err: PostureError, v: float, target: int, mode: str, dt_s: float) -> float:
        """The approach speed on the way to a stop motion (controller.approach_speed), capped
        by the profile's entry speed, the speed at the regulator's hand-over, or v_max, and by
        APPROACH_OMEGA a / |b2 a|."""
        if mode == MODE_FINAL:
            if self._final_target != target:
                self._final_target = target
                self._final_cap = max(abs(v), abs(self.v_out))
            cap = self._final_cap
        elif mode == MODE_PROFILE:
            cap = self._tracker.segment_speed
        else:
            cap = self._limits.v_max
        if err.b2a != 0.0:
            cap = min(cap, APPROACH_OMEGA * err.a_m / abs(err.b2a))
        return approach_speed(
            err.a_m, err.alpha_rad, self._approach_decel, LATENCY_STEPS * dt_s, cap
        )

    def _approach_sign(self, b1: float) -> float:
        """The approach's direction: opposite to b1 (a' = b1 v < 0), and inside the band
        |b1| < b1_min the way the robot was going (forward from rest at b1 = 0), so the
        b1 = alpha = 0 equilibrium is left deterministically."""
        if b1 >= self._b1_min:
            return -1.0
        if b1 <= -self._b1_min:
            return 1.0
        return self._direction if self._direction != 0.0 else 1.0

    def _turn_rate(
        self, left: float, right: float, target: int, mode: str, previous: WheelSpeeds
    ) -> float:
        """How fast the command's ray turns: the angle [rad] between the last two shaped
        commands' wheel directions per m/s of wheel speed driven in between (the law's rates
        scale with the speed driven, so halving it halves the turn per step). 0 on the first
        step of a motion or a mode (a switch is the look-ahead's)."""
        last = self._ray
        self._ray = (left, right, target, mode)
        if last is None or last[2] != target or last[3] != mode:
            return 0.0
        angle = math.atan2(abs(left * last[1] - right * last[0]), left * last[0] + right * last[1])
        driven = math.hypot(previous.left_mps, previous.right_mps)
        return angle / driven if driven > 0.0 else 0.0

    def _switch_cap(
        self, pose: Pose2D, cmd: TrackerCommand, v: float, omega: float, step: float, dt_s: float
    ) -> float:
        """The look-ahead's bound on |v| before the next switch (eq. 24): sqrt(v_sw^2 + 2 b D),
        D the distance still to go before |a| <= eps (less LATENCY_STEPS steps), b the braking
        the wheels allow on the current curvature (BRAKE_FRACTION of it), v_sw the speed from
        which the next motion's command is reachable within one step (``switch_speed``),
        predicted at the motion itself and at the current pose."""
        target = cmd.target
        cr = self._cr
        inv = 1.0 / abs(v)
        room = cmd.error.a_m - self._motions[target].eps_m - LATENCY_STEPS * abs(self.v_out) * dt_s
        if room < 0.0:
            room = 0.0
        brake = BRAKE_FRACTION * self._accel / (1.0 + abs(omega) * inv * cr)
        reach = 2.0 * brake * room
        if v * v <= reach:
            return math.inf  # slower than braking from any switch speed needs
        speed = max(abs(cmd.v_mps), abs(v))
        old_left, old_right = (v - omega * cr) * inv, (v + omega * cr) * inv
        tracker = self._tracker
        nominal = self._nominal[target]
        v_sw = math.inf
        for err in (nominal, tracker.error_to(target + 1, pose)):
            if err is not None:
                vn, wn = tracker.entry_reference(target + 1, err, speed)
                sw = switch_speed(
                    old_left, old_right, vn - wn * cr, vn + wn * cr, SWITCH_FRACTION * step
                )
                if sw < v_sw:
                    v_sw = sw
        return math.sqrt(v_sw * v_sw + reach)
