"""Common scaling of (v, omega) under speed, wheel speed and wheel acceleration limits."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import assume, given, settings
from hypothesis import strategies as st

from amr_hil.config import LimitsConfig
from amr_hil.errors import AmrHilError
from amr_hil.kinematics import WheelSpeeds, body_to_wheels, wheels_to_body
from amr_hil.limits import (
    BIND_ACCEL_INFEASIBLE,
    BIND_LOOKAHEAD,
    BIND_NONE,
    BIND_OMEGA,
    BIND_V,
    BIND_WHEEL_ACCEL,
    BIND_WHEEL_SPEED,
    apply_limits,
    limit_along,
    ramp_to_stop,
    switch_speed,
)

LIM = LimitsConfig(mode="scale")  # v 0.6 m/s, omega 3 rad/s, wheel 0.8 m/s, accel 2 m/s^2
CR = 0.22
DT = 0.01
STEP = LIM.wheel_accel_max * DT  # 0.02 m/s per step
TOL = 1e-12


def test_nothing_binds_inside_the_limits() -> None:
    prev = body_to_wheels(0.3, 0.5, CR)
    out = apply_limits(0.3, 0.5, prev, DT, LIM, CR)
    assert (out.v_mps, out.omega_radps, out.scale, out.binding) == (0.3, 0.5, 1.0, BIND_NONE)
    assert out.wheels == prev and out.curvature_kept


@pytest.mark.parametrize(
    ("v", "omega", "scale", "binding"),
    [
        (1.2, 0.0, 0.5, BIND_V),  # 0.6 / 1.2
        (0.0, 6.0, 0.5, BIND_OMEGA),  # 3 / 6
        # wheels 0.5 -+ 2 * 0.22 = (0.06, 0.94): 0.8 / 0.94
        (0.5, 2.0, 0.8 / 0.94, BIND_WHEEL_SPEED),
    ],
)
def test_speed_limits_scale_both(v: float, omega: float, scale: float, binding: str) -> None:
    prev = body_to_wheels(v * scale, omega * scale, CR)  # already there: accel not binding
    out = apply_limits(v, omega, prev, DT, LIM, CR)
    assert out.scale == pytest.approx(scale)
    assert out.binding == binding
    assert (out.v_mps, out.omega_radps) == pytest.approx((v * scale, omega * scale))


def test_acceleration_scales_both_when_it_can() -> None:
    # From rest to v = 0.5, omega = 0.5: wheels (0.39, 0.61); the right wheel may gain 0.02:
    # s = 0.02 / 0.61, and the left one then gains 0.39 s < 0.02: curvature kept.
    out = apply_limits(0.5, 0.5, WheelSpeeds(0.0, 0.0), DT, LIM, CR)
    assert out.binding == BIND_WHEEL_ACCEL and out.curvature_kept
    assert out.scale == pytest.approx(0.02 / 0.61)
    assert out.omega_radps / out.v_mps == pytest.approx(1.0)


def test_infeasible_acceleration_moves_each_wheel_by_the_limit() -> None:
    # Leaving a left turn (omega -0.5 at 0.5 m/s: wheels (0.61, 0.39)) for a straight line
    # (wheels (0.5, 0.5)): s 0.5 within 0.02 of 0.61 needs s >= 1.18, of 0.39 needs s <= 0.82.
    prev = body_to_wheels(0.5, -0.5, CR)
    out = apply_limits(0.5, 0.0, prev, DT, LIM, CR)
    assert not out.curvature_kept and out.binding == BIND_ACCEL_INFEASIBLE
    assert out.scale == 1.0
    assert out.wheels.left_mps == pytest.approx(prev.left_mps - STEP)
    assert out.wheels.right_mps == pytest.approx(prev.right_mps + STEP)
    assert out.v_mps == pytest.approx(0.5)
    assert out.omega_radps == pytest.approx((0.39 + 0.02 - 0.61 + 0.02) / 0.44)


def test_stopped_reference_wheel_with_moving_previous_is_infeasible() -> None:
    # Reference wheel speed 0 can't be scaled: |0 - 0.5| > 0.02 for every s.
    out = apply_limits(0.0, 0.0, WheelSpeeds(0.5, 0.5), DT, LIM, CR)
    assert not out.curvature_kept
    assert out.wheels == WheelSpeeds(pytest.approx(0.48), pytest.approx(0.48))


@pytest.mark.parametrize("dt", [0.0, -0.01, math.nan, math.inf])
def test_bad_dt_is_refused(dt: float) -> None:
    with pytest.raises(AmrHilError, match="dt_s"):
        apply_limits(0.1, 0.1, WheelSpeeds(0.0, 0.0), dt, LIM, CR)


@pytest.mark.parametrize(
    ("v", "omega", "previous"),
    [
        (math.nan, 0.1, WheelSpeeds(0.0, 0.0)),
        (0.1, math.inf, WheelSpeeds(0.0, 0.0)),
        (0.1, -math.inf, WheelSpeeds(0.0, 0.0)),
        (0.1, 0.1, WheelSpeeds(math.nan, 0.0)),
    ],
)
def test_non_finite_command_is_refused(v: float, omega: float, previous: WheelSpeeds) -> None:
    # NaN passed every comparison and came out as NaN wheels; inf omega gave 0 * inf = NaN.
    with pytest.raises(AmrHilError, match="not finite"):
        apply_limits(v, omega, previous, DT, LIM, CR)


def _valid_previous(v: float, omega: float) -> WheelSpeeds:
    """A previous command that itself satisfies the speed limits (what the limiter outputs)."""
    s = min(1.0, LIM.v_max / max(abs(v), 1e-300), LIM.omega_max / max(abs(omega), 1e-300))
    w = body_to_wheels(v * s, omega * s, CR)
    s2 = min(1.0, LIM.wheel_speed_max / max(abs(w.left_mps), abs(w.right_mps), 1e-300))
    return WheelSpeeds(w.left_mps * s2, w.right_mps * s2)


@given(
    st.floats(-3, 3),
    st.floats(-20, 20),
    st.floats(-1, 1),
    st.floats(-5, 5),
    st.floats(1e-4, 0.1),
)
def test_every_limit_holds_for_any_command(
    v: float, omega: float, pv: float, pomega: float, dt: float
) -> None:
    prev = _valid_previous(pv, pomega)
    out = apply_limits(v, omega, prev, dt, LIM, CR)
    step = LIM.wheel_accel_max * dt
    assert abs(out.v_mps) <= LIM.v_max + TOL
    assert abs(out.omega_radps) <= LIM.omega_max + TOL
    for w, p in ((out.wheels.left_mps, prev.left_mps), (out.wheels.right_mps, prev.right_mps)):
        assert abs(w) <= LIM.wheel_speed_max + TOL
        assert abs(w - p) <= step * (1 + 1e-9) + TOL
    assert 0.0 <= out.scale <= 1.0
    # the reported (v, omega) are the wheels' (eq. 2) in every case
    back = body_to_wheels(out.v_mps, out.omega_radps, CR)
    assert back.left_mps == pytest.approx(out.wheels.left_mps, abs=1e-12)
    assert back.right_mps == pytest.approx(out.wheels.right_mps, abs=1e-12)


@given(st.floats(-3, 3), st.floats(-20, 20), st.floats(-1, 1), st.floats(-5, 5))
@settings(max_examples=100)  # in every profile: with fewer, assume() trips the filter health check
def test_curvature_kept_and_scale_maximal_when_feasible(
    v: float, omega: float, pv: float, pomega: float
) -> None:
    prev = _valid_previous(pv, pomega)
    out = apply_limits(v, omega, prev, DT, LIM, CR)
    assume(out.curvature_kept)
    assert out.v_mps == pytest.approx(out.scale * v, abs=1e-12)
    assert out.omega_radps == pytest.approx(out.scale * omega, abs=1e-12)
    reference = body_to_wheels(v, omega, CR)
    if out.binding != BIND_NONE and max(abs(reference.left_mps), abs(reference.right_mps)) > 1e-6:
        # a slightly larger factor breaks some limit: the scale is the largest allowed (below
        # 1e-6 m/s a 1e-6 relative change of the wheels is lost in the rounding of p +- step)
        s = out.scale * (1 + 1e-6) + 1e-9
        w = body_to_wheels(s * v, s * omega, CR)
        broken = (
            abs(s * v) > LIM.v_max
            or abs(s * omega) > LIM.omega_max
            or max(abs(w.left_mps), abs(w.right_mps)) > LIM.wheel_speed_max
            or abs(w.left_mps - prev.left_mps) > STEP
            or abs(w.right_mps - prev.right_mps) > STEP
        )
        assert broken


def test_ramp_to_stop_keeps_curvature_within_the_acceleration_limit() -> None:
    # Peak |w| = 0.05, step 0.02: scale 1 - 0.02 / 0.05 = 0.6 -> (0.03, -0.018); then
    # 1 - 0.02 / 0.03 = 1/3 -> (0.01, -0.006); then 0.01 <= 0.02: exactly zero.
    prev = WheelSpeeds(0.05, -0.03)
    out = ramp_to_stop(prev, DT, LIM, CR)
    assert out.wheels.left_mps == pytest.approx(0.03) and out.scale == pytest.approx(0.6)
    assert out.wheels.right_mps == pytest.approx(-0.018) and out.binding == BIND_WHEEL_ACCEL
    assert (out.v_mps, out.omega_radps) == pytest.approx(wheels_to_body(out.wheels, CR))
    out = ramp_to_stop(out.wheels, DT, LIM, CR)
    assert out.wheels.left_mps == pytest.approx(0.01)
    out = ramp_to_stop(out.wheels, DT, LIM, CR)
    assert out.wheels == WheelSpeeds(0.0, 0.0) and (out.v_mps, out.omega_radps) == (0.0, 0.0)
    assert (out.scale, out.binding) == (1.0, BIND_NONE)


@given(
    left=st.floats(-0.8, 0.8),
    right=st.floats(-0.8, 0.8),
)
def test_ramp_to_stop_reaches_zero_within_the_limit(left: float, right: float) -> None:
    wheels = WheelSpeeds(left, right)
    for _ in range(int(0.8 / STEP) + 1):
        out = ramp_to_stop(wheels, DT, LIM, CR)
        assert abs(out.wheels.left_mps - wheels.left_mps) <= STEP * (1 + TOL)
        assert abs(out.wheels.right_mps - wheels.right_mps) <= STEP * (1 + TOL)
        wheels = out.wheels
    assert wheels == WheelSpeeds(0.0, 0.0)


@pytest.mark.parametrize("dt", [0.0, -0.01, math.nan, math.inf])
def test_ramp_to_stop_refuses_bad_dt(dt: float) -> None:
    with pytest.raises(AmrHilError, match="ramp_to_stop: dt_s"):
        ramp_to_stop(WheelSpeeds(0.1, 0.1), dt, LIM, CR)


# -- lookahead mode: limit_along, switch_speed --------------------------------------------------

LOOK = LimitsConfig()  # mode lookahead: commands (1 - 0.25) x 2.0 = 1.5 m/s^2
LOOK_STEP = LOOK.command_accel_mps2 * DT  # 0.015 m/s per step


def test_lookahead_ramps_to_stop_at_the_commanded_acceleration() -> None:
    # 1.5 m/s^2: from a peak of 0.05 the factor is 1 - 0.015 / 0.05 = 0.7.
    out = ramp_to_stop(WheelSpeeds(0.05, -0.03), DT, LOOK, CR)
    assert out.scale == pytest.approx(0.7)
    assert out.wheels.right_mps == pytest.approx(-0.03 * 0.7)


def test_limit_along_keeps_the_command_when_it_is_reachable() -> None:
    prev = body_to_wheels(0.3, 0.5, CR)
    out = limit_along(0.3, 0.5, prev, LOOK_STEP, math.inf, LOOK, CR)
    assert (out.v_mps, out.omega_radps, out.scale, out.binding) == (0.3, 0.5, 1.0, BIND_NONE)
    assert out.curvature_kept


def test_limit_along_caps_the_scale_for_the_look_ahead() -> None:
    prev = body_to_wheels(0.3, 0.5, CR)
    out = limit_along(0.3, 0.5, prev, LOOK_STEP, 0.98, LOOK, CR)
    # 0.98 x 0.3 = 0.294: the wheels move by 0.02 x (0.19, 0.41) = (0.0038, 0.0082) < 0.015
    assert out.scale == pytest.approx(0.98) and out.binding == BIND_LOOKAHEAD
    assert out.omega_radps / out.v_mps == pytest.approx(0.5 / 0.3)


def test_limit_along_lags_on_the_ray_when_the_law_slows_faster_than_the_wheels() -> None:
    # From (0.5, 0.5) to a reference of 0.2 m/s straight on: s 0.2 would drop each wheel by
    # 0.3; the wheels may drop 0.015, so s = (0.5 - 0.015) / 0.2 = 2.425 > 1, still on the ray.
    out = limit_along(0.2, 0.0, WheelSpeeds(0.5, 0.5), LOOK_STEP, math.inf, LOOK, CR)
    assert out.curvature_kept and out.binding == BIND_WHEEL_ACCEL
    assert out.v_mps == pytest.approx(0.5 - LOOK_STEP) and out.omega_radps == 0.0


def test_limit_along_takes_the_nearest_point_when_the_ray_is_out_of_reach() -> None:
    # Turning left (omega 0.5 at 0.5 m/s, wheels (0.39, 0.61)) to straight on: the ray
    # (s, s) misses the box [0.374, 0.406] x [0.594, 0.626]; its nearest point to the ray is
    # the corner (0.406, 0.594), the wheels closest to equal.
    prev = body_to_wheels(0.5, 0.5, CR)
    out = limit_along(0.5, 0.0, prev, LOOK_STEP, math.inf, LOOK, CR)
    assert not out.curvature_kept and out.binding == BIND_ACCEL_INFEASIBLE
    assert out.wheels.left_mps == pytest.approx(0.39 + LOOK_STEP)
    assert out.wheels.right_mps == pytest.approx(0.61 - LOOK_STEP)


@given(
    st.floats(-3, 3),
    st.floats(-20, 20),
    st.floats(-1, 1),
    st.floats(-5, 5),
    st.floats(0.0, 2.0),
)
def test_limit_along_holds_every_limit_for_any_command(
    v: float, omega: float, pv: float, pomega: float, cap: float
) -> None:
    # The shaped command is within v_max and omega_max (control.py clamps them first).
    v = max(-LOOK.v_max, min(LOOK.v_max, v))
    omega = max(-LOOK.omega_max, min(LOOK.omega_max, omega))
    prev = _valid_previous(pv, pomega)
    out = limit_along(v, omega, prev, LOOK_STEP, cap, LOOK, CR)
    assert abs(out.v_mps) <= LOOK.v_max + TOL
    assert abs(out.omega_radps) <= LOOK.omega_max + TOL
    for w, p in ((out.wheels.left_mps, prev.left_mps), (out.wheels.right_mps, prev.right_mps)):
        assert abs(w) <= LOOK.wheel_speed_max + TOL
        assert abs(w - p) <= LOOK_STEP * (1 + 1e-9) + TOL
    if out.curvature_kept:
        assert out.v_mps == pytest.approx(out.scale * v, abs=1e-12)
        assert out.omega_radps == pytest.approx(out.scale * omega, abs=1e-12)


def _switch_speed_by_search(
    old: tuple[float, float], new: tuple[float, float], step: float
) -> float:
    """Largest r on a grid with min over tau (grid) of max_i |tau new_i - r old_i| <= step.

    The gap grows with r (for r1 < r2, tau r1 / r2 does for r1 what tau does for r2, scaled by
    r1 / r2 <= 1), so the grid of r is bisected rather than scanned: 11 gaps instead of 2001."""
    taus = np.linspace(0.0, 20.0, 20001)
    rs = np.linspace(0.0, 2.0, 2001)

    def gap(r: float) -> float:
        spread = np.abs(taus[:, None] * np.array(new) - r * np.array(old))
        return float(np.max(spread, axis=1).min())

    if gap(rs[-1]) <= step:
        return float(rs[-1])
    lo, hi = 0, len(rs) - 1  # gap(rs[lo]) <= step < gap(rs[hi]); rs[0] = 0 has gap 0 (tau 0)
    while hi - lo > 1:
        mid = (lo + hi) // 2
        if gap(rs[mid]) <= step:
            lo = mid
        else:
            hi = mid
    return float(rs[lo])


@pytest.mark.parametrize(
    ("old", "new"),
    [
        ((1.0, 1.0), (0.78, 1.22)),  # straight on, into a left arc of 1 m radius (Cr 0.22)
        ((0.78, 1.22), (1.22, 0.78)),  # left arc into right arc: the curvature flips
        ((1.0, 1.0), (-1.0, -1.0)),  # a reversal: only from a standstill
        ((1.0, 1.0), (-0.5, 0.5)),  # into a turn on the spot
    ],
)
def test_switch_speed_is_the_largest_speed_that_reaches_the_new_ray(
    old: tuple[float, float], new: tuple[float, float]
) -> None:
    # From wheels r (old) the new ray tau (new) is within one step where r <= step / g,
    # g = min over tau of max_i |tau new_i - old_i|; e.g. straight into the 1 m arc: at
    # tau = 1 the gap is 0.22, and no tau does better, so r = 0.015 / 0.22 = 0.068.
    r = switch_speed(*old, *new, LOOK_STEP)
    assert r == pytest.approx(_switch_speed_by_search(old, new, LOOK_STEP), abs=1.5e-3)


def test_switch_speed_is_unbounded_on_the_same_ray() -> None:
    assert switch_speed(0.78, 1.22, 0.39, 0.61, LOOK_STEP) == math.inf


def test_a_huge_reference_cannot_step_a_wheel_past_the_limit() -> None:
    # controller.gamma = 1e12 asked for wheel speeds of 1e12 m/s; the factor's 1e-12 slack was
    # then metres per second at the wheel: this one went from 0.8 to 0 m/s in one 10 ms cycle.
    prev = WheelSpeeds(0.7999908919468042, 0.6366268890796984)
    out = apply_limits(972272055.8228283, -14297049756470.186, prev, DT, LIM, CR)
    assert abs(out.wheels.left_mps - prev.left_mps) <= STEP * (1 + 1e-9)
    assert abs(out.wheels.right_mps - prev.right_mps) <= STEP * (1 + 1e-9)


@given(
    st.floats(-1e20, 1e20),
    st.floats(-1e20, 1e20),
    st.floats(-1, 1),
    st.floats(-5, 5),
)
def test_every_limit_holds_for_huge_references(
    v: float, omega: float, pv: float, pomega: float
) -> None:
    prev = _valid_previous(pv, pomega)
    out = apply_limits(v, omega, prev, DT, LIM, CR)
    for w, p in ((out.wheels.left_mps, prev.left_mps), (out.wheels.right_mps, prev.right_mps)):
        assert abs(w) <= LIM.wheel_speed_max + TOL
        assert abs(w - p) <= STEP * (1 + 1e-9) + TOL
