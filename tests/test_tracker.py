"""Section 2.2: switching (24), the cubic profile (26)-(27), sign of v, last motion."""

from __future__ import annotations

import itertools
import math

import pytest
from helpers.paths import PATH_3_2

from amr_hil.config import ControllerConfig, load_config
from amr_hil.controller import posture_error, regulate
from amr_hil.kinematics import Pose2D
from amr_hil.limits import BIND_ACCEL_INFEASIBLE, BIND_WHEEL_ACCEL
from amr_hil.path import Motion, Path, load_path
from amr_hil.sim import simulate
from amr_hil.tracker import MODE_DONE, MODE_FINAL, MODE_PROFILE, MODE_REGULATOR, Tracker

GAINS = ControllerConfig()
HUGE_LIMITS = [  # the law without limits: scale mode (lookahead also shapes the approach)
    "limits.mode=scale",
    "limits.v_max=1e9",
    "limits.omega_max=1e9",
    "limits.wheel_speed_max=1e9",
    "limits.wheel_accel_max=1e12",
]

# Along the x axis: start (0,0,0) v=0; (1,0,0) v=0.5; (2,0,0) v=0.
LINE = Path(
    (
        Motion(0.0, 0.0, 0.0, 0.0, 0.0),
        Motion(1.0, 0.0, 0.0, 0.5, 0.01),
        Motion(2.0, 0.0, 0.0, 0.0, 0.01),
    ),
    "line",
)


def test_profile_is_eq_26_with_corrected_tau_f() -> None:
    # v_0 + v_1 = 0.5 != 0: cubic from 0 to 0.5 over tau_f = 2 d_0 / (0 + 0.5) = 4 s.
    # Robot parked on the x axis facing the target: b1 = cos(0 - pi) = -1, so v = +speed.
    tracker = Tracker(LINE, GAINS)
    pose = Pose2D(0.0, 0.0, 0.0)
    expected = {
        0.0: 0.0,
        1.0: 0.5 * (3 / 16 - 2 / 64),  # 3 dv u^2 - 2 dv u^3 at u = 1/4: 0.078125
        2.0: 0.25,  # half way: the mean of v0 and v_m
        3.0: 0.5 * (27 / 16 - 54 / 64),  # u = 3/4: 0.421875
        4.0: 0.5,
        6.0: 0.5,  # held at v_m after tau_f
    }
    for t, v in expected.items():
        cmd = tracker.step(t, pose)
        assert cmd.mode == MODE_PROFILE and cmd.target == 1
        assert cmd.v_mps == pytest.approx(v, abs=1e-12)
        assert cmd.omega_radps == pytest.approx(0.0, abs=1e-12)  # on the line, alpha = 0


def test_sign_of_v_makes_a_decrease() -> None:
    # Same segment, robot facing away from the target (theta = pi): b1 = cos(pi - pi) = 1 > 0,
    # so v must be negative (reverse) for a' = b1 v < 0.
    tracker = Tracker(LINE, GAINS)
    tracker.step(0.0, Pose2D(0.0, 0.0, math.pi))
    cmd = tracker.step(2.0, Pose2D(0.0, 0.0, math.pi))
    assert cmd.error.b1 == pytest.approx(1.0)
    assert cmd.v_mps == pytest.approx(-0.25)


def test_switch_at_eps_and_next_profile_starts_from_actual_speed() -> None:
    tracker = Tracker(LINE, GAINS)
    tracker.step(0.0, Pose2D(0.0, 0.0, 0.0))
    before = tracker.step(2.0, Pose2D(0.98, 0.0, 0.0))  # a = 0.02 > eps = 0.01: no switch
    assert before.target == 1 and before.v_mps == pytest.approx(0.25)
    after = tracker.step(2.0, Pose2D(0.995, 0.0, 0.0))  # a = 0.005 <= 0.01: eq. (24)
    assert after.target == 2
    # The new profile starts from the speed commanded last (0.25, not the nominal v_1 = 0.5),
    # over tau_f = 2 d_1 / (0.25 + 0) = 8 s, so v is continuous across the switch.
    assert after.v_mps == pytest.approx(0.25)
    later = tracker.step(6.0, Pose2D(1.5, 0.0, 0.0))  # u = 4/8: mean speed 0.125
    assert later.v_mps == pytest.approx(0.125)


def test_zero_speed_segment_uses_the_regulator() -> None:
    # v_0 + v_1 = 0: section 2.1 (eq. 18-19) drives the robot to motion 1.
    path = Path((Motion(0.0, 0.0, 0.3, 0.0, 0.0), Motion(1.0, 0.5, 0.0, 0.0, 0.001)), "reg")
    tracker = Tracker(path, GAINS)
    pose = Pose2D(0.1, 0.2, 0.3)
    cmd = tracker.step(0.0, pose)
    err = posture_error(pose, Pose2D(1.0, 0.5, 0.0))
    assert cmd.mode == MODE_REGULATOR
    assert (cmd.v_mps, cmd.omega_radps) == regulate(err, GAINS.gamma, GAINS.delta, GAINS.b1_min)


def test_last_motion_hands_over_to_the_regulator_then_stops() -> None:
    tracker = Tracker(LINE, GAINS)
    tracker.step(0.0, Pose2D(0.0, 0.0, 0.0))
    assert tracker.step(4.0, Pose2D(0.9, 0.0, 0.0)).v_mps == pytest.approx(0.5)
    tracker.step(4.0, Pose2D(0.995, 0.0, 0.0))  # switch to the last motion at speed 0.5
    # Profile 0.5 -> 0 over tau_f = 2 * 1 / 0.5 = 4 s. At t = 7 (u = 3/4) the profile speed is
    # 0.5 (1 - 27/16 + 54/64) = 0.078125; at a = 0.05 the regulator asks gamma a = 0.0675,
    # less, so it takes over (and stays).
    cmd = tracker.step(7.0, Pose2D(1.95, 0.0, 0.0))
    assert cmd.mode == MODE_FINAL
    assert cmd.v_mps == pytest.approx(GAINS.gamma * 0.05)
    cmd = tracker.step(7.01, Pose2D(1.995, 0.0, 0.0))  # a = 0.005 <= eps = 0.01
    assert cmd.done and cmd.mode == MODE_DONE
    assert (cmd.v_mps, cmd.omega_radps) == (0.0, 0.0)
    # latched: moving the robot away does not restart it
    cmd = tracker.step(8.0, Pose2D(0.0, 0.0, 0.0))
    assert cmd.done and (cmd.v_mps, cmd.omega_radps) == (0.0, 0.0)


def test_last_motion_regulator_after_profile_end_when_lagging() -> None:
    tracker = Tracker(LINE, GAINS)
    tracker.step(0.0, Pose2D(0.0, 0.0, 0.0))
    tracker.step(4.0, Pose2D(0.9, 0.0, 0.0))
    tracker.step(4.0, Pose2D(0.995, 0.0, 0.0))
    # At t = 5 (u = 1/4) the profile asks 0.5 (1 - 3/16 + 2/64) = 0.421875 and the regulator
    # gamma * 0.5 = 0.675: profile.
    assert tracker.step(5.0, Pose2D(1.5, 0.0, 0.0)).mode == MODE_PROFILE
    # profile over (tau = 4 s) and still 0.5 m short: regulator (v = gamma a = 0.675)
    cmd = tracker.step(8.0, Pose2D(1.5, 0.0, 0.0))
    assert cmd.mode == MODE_FINAL and cmd.v_mps == pytest.approx(0.675)


def test_switch_from_standstill_to_a_stop_uses_the_regulator() -> None:
    # The speed commanded before the switch is 0 (only t = 0 was stepped) and v_2 = 0, so
    # v0 + v_m = 0 and tau_f would be infinite: the regulator of section 2.1 is used.
    tracker = Tracker(LINE, GAINS)
    tracker.step(0.0, Pose2D(0.0, 0.0, 0.0))
    assert tracker.step(4.0, Pose2D(0.995, 0.0, 0.0)).mode == MODE_REGULATOR


def test_skips_several_motions_in_one_step_when_all_are_within_eps() -> None:
    path = Path(
        (
            Motion(0.0, 0.0, 0.0, 0.0, 0.0),
            Motion(1.0, 0.0, 0.0, 0.5, 0.1),
            Motion(1.05, 0.0, 0.0, 0.5, 0.1),
            Motion(3.0, 0.0, 0.0, 0.0, 0.01),
        ),
        "close",
    )
    tracker = Tracker(path, GAINS)
    tracker.step(0.0, Pose2D(0.0, 0.0, 0.0))
    assert tracker.step(1.0, Pose2D(1.0, 0.0, 0.0)).target == 3


def _sim_3_2(overrides: list[str]):
    return simulate(
        load_path(PATH_3_2), load_config(None, overrides), duration_s=120.0, keep_records=True
    )


@pytest.mark.parametrize("overrides", [[], HUGE_LIMITS], ids=["default limits", "no limits"])
def test_paper_3_2_completes_in_order_and_stops_within_eps(overrides: list[str]) -> None:
    result = _sim_3_2(overrides)
    assert result.completed
    assert [r.index for r in result.reached] == [1, 2, 3, 4, 5, 6]
    eps = [m.eps_m for m in load_path(PATH_3_2).motions]
    for r in result.reached:
        assert r.a_m <= eps[r.index]
    times = [r.t_s for r in result.reached]
    assert times == sorted(times) and len(set(times)) == len(times)
    targets = [rec.target for rec in result.records]
    assert targets == sorted(targets)  # never goes back
    assert result.final_distance_m <= eps[-1]
    last = result.records[-1]
    assert last.mode == MODE_DONE and (last.v, last.omega) == (0.0, 0.0)


def test_v_is_continuous_across_switches_without_limits() -> None:
    # The law's own v (no limits). Away from switches the cubic changes v by at most
    # 1.5 |dv| / tau_f * dt = 1.5 * 0.5 / 4 * 0.01 ~ 0.002 m/s per step; the 0 -> 0.5 jump a
    # restart from the nominal speed could cause would be 250 times larger.
    result = _sim_3_2(HUGE_LIMITS)
    recs = result.records
    switches = [k for k in range(1, len(recs)) if recs[k].target != recs[k - 1].target]
    assert len(switches) == 5
    for k in switches:
        assert abs(recs[k].v_ref - recs[k - 1].v_ref) < 0.005
    # and across the hand-over from the last profile to the regulator (taken at the crossing)
    handover = [k for k in range(1, len(recs)) if recs[k].mode != recs[k - 1].mode]
    assert [recs[k].mode for k in handover] == [MODE_PROFILE, MODE_FINAL, MODE_DONE]
    assert abs(recs[handover[1]].v_ref - recs[handover[1] - 1].v_ref) < 0.005
    cruise = [k for k in switches if recs[k - 1].mode == MODE_PROFILE]
    assert all(abs(recs[k].v_ref) == pytest.approx(0.5, abs=0.01) for k in cruise[:-1])


def test_applied_v_obeys_wheel_acceleration_everywhere() -> None:
    # With the default limits |dv| <= wheel_accel_max dt = 2.0 * 0.01 = 0.02 m/s per step
    # (v is the mean of two wheels each limited to 0.02), switches included, until 'done'.
    recs = _sim_3_2([]).records[:-1]
    assert max(abs(b.v - a.v) for a, b in itertools.pairwise(recs)) <= 0.02 + 1e-12


def test_record_message_has_every_field() -> None:
    record = _sim_3_2([]).records[5]
    assert record.to_message() == record._asdict()
    assert list(record.to_message()) == list(record._fields)


def test_limits_reported_in_the_record_in_scale_mode() -> None:
    # Scale mode: from rest the regulator's first commands are scaled by the acceleration
    # limit (curvature kept). The omega steps at the switches to and from the arcs
    # (0 <-> -0.5 rad/s) need a wheel speed change of 0.5 * 0.22 = 0.11 m/s, more than 0.02 per
    # step: the per-wheel fallback acts for ceil(0.11 / 0.02) = 6 steps at most after each
    # switch, nowhere else on the profiles. (Lookahead mode: tests/test_lookahead.py.)
    recs = _sim_3_2(["limits.mode=scale"]).records
    assert recs[0].limit == BIND_WHEEL_ACCEL and recs[0].scale < 0.1
    switch_times = [b.t for a, b in itertools.pairwise(recs) if b.target != a.target]
    profile_fallback = [
        r for r in recs if r.mode == MODE_PROFILE and r.limit == BIND_ACCEL_INFEASIBLE
    ]
    assert len(profile_fallback) >= 4
    for r in profile_fallback:
        assert min(abs(r.t - ts) for ts in switch_times if ts <= r.t) < 0.06


def test_intermediate_stop_motion_is_reached() -> None:
    # v = 0 on a middle motion (allowed by path.py): the cubic brings the speed to 0 at tau_f,
    # and a robot still outside eps then (it curved on the way) must not halt there for good.
    path = Path(
        (
            Motion(0.0, 0.0, 0.0, 0.0, 0.0),
            Motion(1.0, 0.0, 0.0, 0.5, 0.01),
            Motion(2.0, 0.5, 0.5, 0.0, 0.01),
            Motion(3.0, 0.0, 0.0, 0.3, 0.01),
            Motion(4.0, 0.0, 0.0, 0.0, 0.01),
        ),
        "stop in the middle",
    )
    result = simulate(path, load_config(None, []), duration_s=60.0)
    assert result.completed
    assert [r.index for r in result.reached] == [1, 2, 3, 4]


def test_v_is_continuous_into_a_short_last_segment() -> None:
    # Cruising at 0.5 m/s into a last motion 0.2 m away: the regulator's gamma a ~ 0.27 m/s is
    # below the profile's speed from the start, so there is no crossing; handing over at once
    # stepped v from 0.5 to 0.27. The profile runs on and v stays continuous.
    path = Path(
        (
            Motion(0.0, 0.0, 0.0, 0.0, 0.0),
            Motion(2.0, 0.0, 0.0, 0.5, 0.01),
            Motion(2.2, 0.0, 0.0, 0.0, 0.01),
        ),
        "short last segment",
    )
    result = simulate(path, load_config(None, HUGE_LIMITS), duration_s=60.0, keep_records=True)
    assert result.completed and result.final_distance_m <= 0.01
    recs = result.records[:-1]
    assert max(abs(b.v_ref - a.v_ref) for a, b in itertools.pairwise(recs)) < 0.01


def test_handover_inside_the_b1_band_compares_the_actual_speeds() -> None:
    # Last segment, robot beside the line with b1 = 0.01 (inside the band b1_min = 0.05): the
    # profile's v is speed * b1 / b1_min, not speed; the regulator takes over only once its
    # |v| is not above that, so v does not step up at the hand-over.
    tracker = Tracker(LINE, GAINS)
    tracker.step(0.0, Pose2D(0.0, 0.0, 0.0))
    tracker.step(4.0, Pose2D(0.9, 0.0, 0.0))
    tracker.step(4.0, Pose2D(0.995, 0.0, 0.0))  # last segment, profile from 0.5 over 4 s
    a = 0.05
    phi = math.acos(-0.01)  # heading 0, so b1 = cos(0 - phi) = -0.01
    pose = Pose2D(2.0 + a * math.cos(phi), a * math.sin(phi), 0.0)
    cmd = tracker.step(4.0, pose)
    assert cmd.error.b1 == pytest.approx(-0.01)
    v_profile = 0.5 * 0.01 / GAINS.b1_min
    v_reg = GAINS.gamma * a * 0.01 / GAINS.b1_min**2
    assert v_reg > v_profile
    assert cmd.mode == MODE_PROFILE and cmd.v_mps == pytest.approx(v_profile)


def test_switch_at_closest_leaves_a_motion_passed_at_speed_at_its_nearest_step() -> None:
    # Along LINE at 0.5 m/s the steps are 5 mm apart: a = 12 mm, 7 mm, 2 mm, then 3 mm past.
    # (24) switches at 7 mm, the first within eps = 10 mm; switch_at_closest at 2 mm, the step
    # after which the next one (at |2 - 5| = 3 mm) would be farther.
    for closest, switch_at in ((False, 0.993), (True, 0.998)):
        tracker = Tracker(LINE, GAINS, switch_at_closest=closest)
        tracker.step(0.0, Pose2D(0.5, 0.0, 0.0))
        tracker.note_applied(0.5)
        x = 0.988
        while tracker.target == 1:
            tracker.step(x, Pose2D(x, 0.0, 0.0))
            x = round(x + 0.005, 6)
        assert x - 0.005 == pytest.approx(switch_at)


def test_switch_at_closest_leaves_a_stop_on_the_regulators_tail_at_once() -> None:
    # A stop motion approached at the regulator's own pace (|b1| v = gamma a) is left at the
    # first step within eps, as in (24): its exponential tail would never come closer to stay.
    stop = Path((Motion(0.0, 0.0, 0.0, 0.0, 0.0), Motion(1.0, 0.0, 0.0, 0.0, 0.01)), "stop")
    tracker = Tracker(stop, GAINS, switch_at_closest=True)
    for k, a in enumerate((0.0125, 0.0105, 0.0095)):
        cmd = tracker.step(0.01 * k, Pose2D(1.0 - a, 0.0, 0.0))
        tracker.note_applied(cmd.v_mps)
    assert tracker.done


def test_entry_reference_is_the_first_command_of_the_next_motion() -> None:
    # What the look-ahead predicts for a switch is what the tracker then commands: along x to
    # (1, 0) at 0.5 m/s, then an arc to (2, 1, pi/2); the switch pose is 5 mm short of (1, 0).
    path = Path(
        (
            Motion(0.0, 0.0, 0.0, 0.0, 0.0),
            Motion(1.0, 0.0, 0.0, 0.5, 0.01),
            Motion(2.0, 1.0, math.pi / 2, 0.5, 0.01),
            Motion(2.0, 2.0, math.pi / 2, 0.0, 0.01),
        ),
        "corner",
    )
    tracker = Tracker(path, GAINS)
    before = tracker.step(3.0, Pose2D(0.5, 0.0, 0.0))
    pose = Pose2D(0.995, 0.001, 0.01)
    expected = tracker.entry_reference(2, tracker.error_to(2, pose), abs(before.v_mps))
    cmd = tracker.step(3.01, pose)
    assert cmd.target == 2
    assert (cmd.v_mps, cmd.omega_radps) == expected
