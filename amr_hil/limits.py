"""Speed and acceleration limits that keep the commanded curvature omega / v.

Two modes (``limits.mode``). **scale** (``apply_limits``, the behaviour before the mode existed):
v and omega are scaled by one common factor s in [0, 1], so the path's curvature is unchanged,
and s is the largest value with

    |s v| <= v_max,  |s omega| <= omega_max,  |s w_i| <= wheel_speed_max,
    |s w_i - p_i| <= wheel_accel_max dt        (w_i the reference wheel speeds, p_i the previous)

Each acceleration bound is an interval of s; the speed bounds cap it. When the intersection is
empty (typically a step in omega at a motion switch: the wheel speed difference 2 Cr s omega
cannot reach its new value in one step for any s), curvature cannot be kept this step and the
acceleration limit wins: each wheel moves from its previous speed towards s_speed w_i by at most
wheel_accel_max dt (s_speed: the factor of the speed bounds alone). The result still satisfies
every speed bound (each wheel lies between its previous value and its bounded target, and so do
v and omega) and is reported with ``curvature_kept = False`` and ``scale = s_speed``.

**lookahead** (``limit_along``; control.py shapes (v, omega) first, docs/control.md): the same
largest s on the ray of the shaped command, under the wheel speed bound, the acceleration box
|s w_i - p_i| <= step (step = (1 - accel_headroom) wheel_accel_max dt) and a centre speed cap
from the look-ahead (``switch_speed``: the speed from which the next motion's ray is reachable
in one step). Where the box misses the ray, the command is the point of the box (within the
wheel speeds, then v_max and omega_max) nearest to the ray in wheel space: as close to the
curvature as the bounds allow, ``curvature_kept = False``.

``ramp_to_stop`` is the stop: with no reference left (the last motion reached) both wheels are
scaled down by one factor so that neither changes by more than the commanded acceleration
(``LimitsConfig.command_accel_mps2``) times dt (the curvature is kept), and they are exactly
zero on the first step that can reach zero within the limit.
"""

from __future__ import annotations

import math
from typing import NamedTuple

from amr_hil.config import LimitsConfig
from amr_hil.errors import AmrHilError
from amr_hil.kinematics import WheelSpeeds, wheels_to_body

BIND_NONE = "none"
BIND_V = "v_max"
BIND_OMEGA = "omega_max"
BIND_WHEEL_SPEED = "wheel_speed_max"
BIND_WHEEL_ACCEL = "wheel_accel_max"
BIND_ACCEL_INFEASIBLE = "wheel_accel_max per wheel"
BIND_APPROACH = "approach"  # lookahead: the approach speed raised |v| (regulation on time)
BIND_LOOKAHEAD = "lookahead"  # lookahead: braking for the next motion's switch
BIND_REVERSAL = "reversal"  # lookahead: braking for the sign change of v where b1 reaches 0
BIND_VELOCITY_WORD = "velocity_word"  # lookahead: a wheel raised to one LM629 velocity word

_SLACK = 1e-12  # relative tolerance on the interval intersection (rounding only)


class LimitResult(NamedTuple):
    """The limited command (immutable; a NamedTuple as it is built every control step)."""

    v_mps: float
    omega_radps: float
    wheels: WheelSpeeds
    scale: float  # the common factor applied to (v, omega), in [0, 1]
    binding: str  # which limit set the scale (BIND_*)
    curvature_kept: bool


_STOPPED = WheelSpeeds(0.0, 0.0)
_RAMP_DONE = LimitResult(0.0, 0.0, _STOPPED, 1.0, BIND_NONE, True)


def _clamp(x: float, lo: float, hi: float) -> float:
    return lo if x < lo else hi if x > hi else x


def _check_dt(where: str, dt_s: float) -> None:
    if not (dt_s > 0.0 and math.isfinite(dt_s)):
        raise AmrHilError(f"{where}: dt_s must be a finite time > 0, got {dt_s!r}")


def ramp_to_stop(
    previous: WheelSpeeds, dt_s: float, limits: LimitsConfig, half_track_m: float
) -> LimitResult:
    """One step of the stop from the wheel commands ``previous``, within wheel_accel_max.

    ``scale`` is the factor applied to ``previous`` while the limit holds the wheels above zero
    (``binding`` BIND_WHEEL_ACCEL); once they are zero, scale 1 and BIND_NONE (nothing limits).
    AmrHilError for a dt_s that is not a finite time > 0.
    """
    _check_dt("ramp_to_stop", dt_s)
    return ramp_step(previous, limits.command_accel_mps2 * dt_s, half_track_m)


def ramp_step(previous: WheelSpeeds, step_mps: float, half_track_m: float) -> LimitResult:
    """``ramp_to_stop`` with the step [m/s] given and nothing checked (its caller did:
    ``MotionController.step`` validates its inputs once)."""
    wheels, scale = scale_towards_stop(previous, step_mps)
    if wheels == _STOPPED:
        return _RAMP_DONE
    v, omega = wheels_to_body(wheels, half_track_m)
    return LimitResult(v, omega, wheels, scale, BIND_WHEEL_ACCEL, True)


def scale_towards_stop(previous: WheelSpeeds, step_mps: float) -> tuple[WheelSpeeds, float]:
    """Both wheels scaled by one factor so neither changes by more than ``step_mps``.

    Returns the wheels and the factor; zero wheels (factor 0) once zero is within one step.
    """
    peak = max(abs(previous.left_mps), abs(previous.right_mps))
    if peak <= step_mps:
        return _STOPPED, 0.0
    scale = 1.0 - step_mps / peak
    return WheelSpeeds(scale * previous.left_mps, scale * previous.right_mps), scale


def apply_limits(
    v_mps: float,
    omega_radps: float,
    previous: WheelSpeeds,
    dt_s: float,
    limits: LimitsConfig,
    half_track_m: float,
) -> LimitResult:
    """Scale (v, omega) under the limits of ``limits``; ``previous`` are the last wheel commands.
    AmrHilError for a dt_s that is not a finite time > 0 or a command that is not finite."""
    _check_dt("apply_limits", dt_s)
    finite = math.isfinite
    if not (
        finite(v_mps)
        and finite(omega_radps)
        and finite(previous.left_mps)
        and finite(previous.right_mps)
    ):
        raise AmrHilError(
            f"apply_limits: command not finite: v {v_mps!r} m/s, omega {omega_radps!r} rad/s, "
            f"previous wheels {previous}"
        )
    return scale_limits(
        v_mps, omega_radps, previous, limits.wheel_accel_max * dt_s, limits, half_track_m
    )


def scale_limits(
    v_mps: float,
    omega_radps: float,
    previous: WheelSpeeds,
    step_mps: float,
    limits: LimitsConfig,
    half_track_m: float,
) -> LimitResult:
    """``apply_limits`` with the largest change of a wheel this step [m/s] given and nothing
    checked (its caller did: ``MotionController.step`` validates its inputs once)."""
    left = v_mps - omega_radps * half_track_m
    right = v_mps + omega_radps * half_track_m

    scale = 1.0
    binding = BIND_NONE
    if abs(v_mps) > limits.v_max:
        scale = limits.v_max / abs(v_mps)
        binding = BIND_V
    if abs(omega_radps) * scale > limits.omega_max:
        scale = limits.omega_max / abs(omega_radps)
        binding = BIND_OMEGA
    wheel_max = max(abs(left), abs(right))
    if wheel_max * scale > limits.wheel_speed_max:
        scale = limits.wheel_speed_max / wheel_max
        binding = BIND_WHEEL_SPEED

    step = step_mps
    lo, hi = 0.0, scale
    feasible = True
    for w, p in ((left, previous.left_mps), (right, previous.right_mps)):
        if w > 0.0:
            lo = max(lo, (p - step) / w)
            hi = min(hi, (p + step) / w)
        elif w < 0.0:
            lo = max(lo, (p + step) / w)
            hi = min(hi, (p - step) / w)
        elif abs(p) > step:
            feasible = False
    if feasible and lo <= hi * (1.0 + _SLACK) + _SLACK:
        kept = max(hi, 0.0) if hi < scale else scale
        # The slack above is on the factor; what must hold is the step of each wheel. With a
        # huge reference (gamma 1e12: wheels of 1e10 m/s) a slack of 1e-12 in the factor is
        # metres per second at the wheel, so the step is checked where it matters.
        bound = step * (1.0 + 1e-9) + 1e-12
        if abs(kept * left - previous.left_mps) <= bound and (
            abs(kept * right - previous.right_mps) <= bound
        ):
            if hi < scale:
                binding = BIND_WHEEL_ACCEL
            return LimitResult(
                kept * v_mps,
                kept * omega_radps,
                WheelSpeeds(kept * left, kept * right),
                kept,
                binding,
                True,
            )

    wheels = WheelSpeeds(
        _clamp(scale * left, previous.left_mps - step, previous.left_mps + step),
        _clamp(scale * right, previous.right_mps - step, previous.right_mps + step),
    )
    v, omega = wheels_to_body(wheels, half_track_m)
    return LimitResult(v, omega, wheels, scale, BIND_ACCEL_INFEASIBLE, False)


def switch_speed(
    old_left: float, old_right: float, new_left: float, new_right: float, step_mps: float
) -> float:
    """The largest r for which wheels r (old_left, old_right) reach the ray through (new_left,
    new_right) within ``step_mps`` per wheel: step / g, g = min over tau >= 0 of
    max_i |tau new_i - old_i| (a convex piecewise-linear function: its minimum is at one of the
    break points tried below). ``old`` is the current wheel direction per unit centre speed;
    ``new`` any positive multiple of the next motion's reference wheels. inf when the new ray
    passes through the old point (g = 0)."""
    best = max(abs(old_left), abs(old_right))  # tau = 0
    for num, den in (
        (old_left, new_left),
        (old_right, new_right),
        (old_left - old_right, new_left - new_right),
        (old_left + old_right, new_left + new_right),
    ):
        if den != 0.0:
            tau = num / den
            if tau > 0.0:
                g = max(abs(tau * new_left - old_left), abs(tau * new_right - old_right))
                if g < best:
                    best = g
    return step_mps / best if best > 0.0 else math.inf


def limit_along(
    v_mps: float,
    omega_radps: float,
    previous: WheelSpeeds,
    step_mps: float,
    scale_cap: float,
    limits: LimitsConfig,
    half_track_m: float,
    last_left_mps: float = 0.0,
    last_right_mps: float = 0.0,
    jerk_mps: float = math.inf,
) -> LimitResult:
    """The lookahead mode's wheel-level limits (see the module docstring).

    (v, omega) is the shaped command, already within v_max and omega_max; ``previous`` the last
    wheel command; ``step_mps`` the largest change of a wheel this step; ``scale_cap`` the
    look-ahead's bound on s (inf: none). ``scale`` is the factor s applied to (v, omega);
    ``binding`` the wheel-level bound that set it (BIND_NONE when s = 1).
    """
    left = v_mps - omega_radps * half_track_m
    right = v_mps + omega_radps * half_track_m
    pl, pr = previous.left_mps, previous.right_mps
    scale = 1.0
    binding = BIND_NONE
    wheel_max = max(abs(left), abs(right))
    if wheel_max > limits.wheel_speed_max:
        scale = limits.wheel_speed_max / wheel_max
        binding = BIND_WHEEL_SPEED
    # The farthest s may go on the ray: the wheel, v and omega bounds. Beyond s = 1 only when
    # the law slows faster than the wheels may: the command then lags on the ray.
    hard = limits.wheel_speed_max / wheel_max if wheel_max > 0.0 else math.inf
    if v_mps != 0.0:
        hard = min(hard, limits.v_max / abs(v_mps))
    if omega_radps != 0.0:
        hard = min(hard, limits.omega_max / abs(omega_radps))
    if scale > scale_cap:
        scale = scale_cap
        binding = BIND_LOOKAHEAD
    lo, hi = 0.0, hard
    feasible = True
    for w, p in ((left, pl), (right, pr)):
        if w != 0.0:
            lo, hi = _narrow(lo, hi, w, p, step_mps)
        elif abs(p) > step_mps * (1.0 + _SLACK):
            feasible = False
    if feasible and lo <= hi * (1.0 + _SLACK) + _SLACK:
        if jerk_mps < math.inf:
            lo, hi = _jerk_band(
                lo, hi, left, right, pl + last_left_mps, pr + last_right_mps, jerk_mps
            )
        if scale > hi:
            scale = hi
            binding = BIND_WHEEL_ACCEL
        if scale < lo:  # braking as hard as the acceleration allows, still on the ray
            scale = min(lo, hi)
            binding = BIND_WHEEL_ACCEL
        return LimitResult(
            scale * v_mps,
            scale * omega_radps,
            WheelSpeeds(scale * left, scale * right),
            scale,
            binding,
            True,
        )
    end = min(scale, hard)  # the ray up to the speed bounds and the look-ahead's
    wheels = _nearest_in_box(left * end, right * end, pl, pr, step_mps, limits, half_track_m)
    v, omega = wheels_to_body(wheels, half_track_m)
    return LimitResult(v, omega, wheels, end, BIND_ACCEL_INFEASIBLE, False)


def _jerk_band(
    lo: float, hi: float, left: float, right: float, cl: float, cr: float, jerk_mps: float
) -> tuple[float, float]:
    """[lo, hi] narrowed so that each wheel's change stays within ``jerk_mps`` of its last
    change, the wheel at ``cl``, ``cr`` (the same change again): the servo follows a gradual
    change of acceleration without overshoot. It may hold s above a soft cap for a step or two,
    never above the command itself (s = 1) unless the acceleration bound needs it."""
    jlo, jhi = lo, hi
    if left != 0.0:
        jlo, jhi = _narrow(jlo, jhi, left, cl, jerk_mps)
    if right != 0.0:
        jlo, jhi = _narrow(jlo, jhi, right, cr, jerk_mps)
    top = lo if lo > 1.0 else 1.0
    if jlo <= jhi and jlo <= top:
        return jlo, (jhi if jhi < top else top)
    if hi > lo:
        # The two wheels' bands miss each other on the ray (its direction changed, at a
        # switch): the s whose larger change of acceleration is least, for a step.
        s = _least_worst(left, right, cl, cr, lo, hi if hi < top else top)
        return s, s
    return lo, hi


def _least_worst(wl: float, wr: float, cl: float, cr: float, lo: float, hi: float) -> float:
    """The s in [lo, hi] least in max(|s wl - cl|, |s wr - cr|) (convex, piecewise linear: at a
    break point or an end)."""
    best_s, best = lo, max(abs(lo * wl - cl), abs(lo * wr - cr))
    for num, den in ((cl, wl), (cr, wr), (cl - cr, wl - wr), (cl + cr, wl + wr), (hi, 1.0)):
        if den != 0.0:
            s = num / den
            if lo <= s <= hi:
                worst = max(abs(s * wl - cl), abs(s * wr - cr))
                if worst < best:
                    best_s, best = s, worst
    return best_s


def _narrow(lo: float, hi: float, w: float, centre: float, half: float) -> tuple[float, float]:
    """[lo, hi] narrowed to the s with |s w - centre| <= half (w != 0)."""
    a = (centre - half) / w
    b = (centre + half) / w
    if w < 0.0:
        a, b = b, a
    return (a if a > lo else lo), (b if b < hi else hi)


def _nearest_in_box(
    end_left: float,
    end_right: float,
    pl: float,
    pr: float,
    step_mps: float,
    limits: LimitsConfig,
    half_track_m: float,
) -> WheelSpeeds:
    """The point of the box |w_i - p_i| <= step, |w_i| <= wheel_speed_max nearest to the segment
    from 0 to ``end`` (the ray within the wheel speed bound), then pulled towards p until
    |v| <= v_max and |omega| <= omega_max (p itself is within both: the box is convex)."""
    cap = limits.wheel_speed_max
    l0, l1 = max(pl - step_mps, -cap), min(pl + step_mps, cap)
    r0, r1 = max(pr - step_mps, -cap), min(pr + step_mps, cap)
    if l0 > l1:
        l0 = l1 = _clamp(pl, -cap, cap)
    if r0 > r1:
        r0 = r1 = _clamp(pr, -cap, cap)
    ee = end_left * end_left + end_right * end_right
    best = math.inf
    ql, qr = pl, pr
    for cl, cr in ((l0, r0), (l0, r1), (l1, r0), (l1, r1)):
        t = _clamp((cl * end_left + cr * end_right) / ee, 0.0, 1.0) if ee > 0.0 else 0.0
        d = (cl - t * end_left) ** 2 + (cr - t * end_right) ** 2
        if d < best:
            best, ql, qr = d, cl, cr
    for el, er in ((0.0, 0.0), (end_left, end_right)):
        cl, cr = _clamp(el, l0, l1), _clamp(er, r0, r1)
        d = (cl - el) ** 2 + (cr - er) ** 2
        if d < best:
            best, ql, qr = d, cl, cr
    # v and omega bounds: the largest lam in [0, 1] with p + lam (q - p) inside both bands.
    lam = 1.0
    for f_p, f_q, bound in (
        (0.5 * (pl + pr), 0.5 * (ql + qr), limits.v_max),
        ((pr - pl) / (2.0 * half_track_m), (qr - ql) / (2.0 * half_track_m), limits.omega_max),
    ):
        if abs(f_q) > bound and f_q != f_p:
            edge = math.copysign(bound, f_q)
            lam = min(lam, max(0.0, (edge - f_p) / (f_q - f_p)))
    if lam < 1.0:
        ql, qr = pl + lam * (ql - pl), pr + lam * (qr - pr)
    return WheelSpeeds(ql, qr)
