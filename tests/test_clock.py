"""Clock and Ticker: absolute deadlines, no drift, overruns counted and skipped."""

from __future__ import annotations

import math
import time

import pytest

from amr_hil.clock import Ticker
from amr_hil_drivers.clock import LockstepLinkClock, VirtualClock, WallClock


def test_virtual_clock_moves_only_when_slept_on_and_never_backwards() -> None:
    seen: list[float] = []
    clock = VirtualClock(1.0, on_advance=seen.append)
    assert clock.now_s() == 1.0
    assert clock.now_s() == 1.0
    clock.sleep_until(1.5)
    clock.sleep_until(1.2)  # in the past: no call, no move
    clock.sleep_until(1.5)  # now: no call
    clock.advance_to(2.0)
    assert seen == [1.5, 2.0]
    assert clock.now_s() == 2.0


def test_ticker_deadlines_are_absolute_whatever_the_work_takes() -> None:
    # Work of 0.3 to 0.9 of a period per cycle: relative sleeps would drift by that much per
    # cycle; absolute deadlines keep cycle k at exactly t0 + k * 0.01.
    clock = VirtualClock(0.0)
    ticker = Ticker(clock, 0.01, t0_s=0.0)
    for k in range(1000):
        tick = ticker.wait()
        assert tick.index == k
        assert tick.deadline_s == pytest.approx(k * 0.01, abs=1e-12)
        assert tick.woke_s == tick.deadline_s
        assert tick.missed == 0
        clock.advance_to(clock.now_s() + 0.01 * (0.3 + 0.6 * ((k * 7) % 10) / 10))
    assert ticker.missed_total == 0


def test_ticker_default_start_is_one_period_ahead() -> None:
    clock = VirtualClock(5.0)
    tick = Ticker(clock, 0.02).wait()
    assert tick.deadline_s == pytest.approx(5.02)
    assert tick.missed == 0


def test_overrun_is_counted_and_skips_to_the_next_future_slot() -> None:
    clock = VirtualClock(0.0)
    ticker = Ticker(clock, 0.01, t0_s=0.0)
    assert ticker.wait().index == 0
    clock.advance_to(0.025)  # cycle 0 worked 2.5 periods: slots 1 and 2 are gone
    tick = ticker.wait()
    # Next future slot is 3 at 0.03; slots 1 and 2 skipped (not run in a burst).
    assert (tick.index, tick.missed) == (3, 2)
    assert tick.deadline_s == pytest.approx(0.03)
    assert clock.now_s() == pytest.approx(0.03)
    assert ticker.wait().index == 4
    assert ticker.missed_total == 2


def test_overrun_landing_exactly_on_a_slot_runs_that_slot() -> None:
    clock = VirtualClock(0.0)
    ticker = Ticker(clock, 0.25, t0_s=0.0)
    ticker.wait()
    clock.advance_to(0.5)  # slot 1 (0.25) passed; slot 2 is now, not in the past
    tick = ticker.wait()
    assert (tick.index, tick.missed, tick.late_s) == (2, 1, 0.0)


def test_ticker_rejects_a_bad_period() -> None:
    with pytest.raises(ValueError, match="period"):
        Ticker(VirtualClock(), 0.0)


@pytest.mark.realtime
def test_wall_clock_ticker_does_not_drift() -> None:
    # 60 cycles at 200 Hz with 2 ms of work each: relative sleeps would end 60 * 2 ms late.
    clock = WallClock()
    ticker = Ticker(clock, 0.005)
    start = ticker.t0_s
    ticks = []
    for _ in range(60):
        ticks.append(ticker.wait())
        time.sleep(0.002)
    last = ticks[-1]
    assert last.deadline_s == pytest.approx(start + last.index * 0.005, abs=1e-9)
    assert all(t.deadline_s == pytest.approx(start + t.index * 0.005, abs=1e-9) for t in ticks)
    assert all(t.woke_s >= t.deadline_s for t in ticks)
    # Relative sleeps would end 60 x 2 ms = 120 ms late; the grid ends on time (a loaded box
    # may wake late once, or skip slots, which are counted; never a drift).
    assert last.woke_s - start < last.index * 0.005 + 0.06
    late = sorted(t.late_s for t in ticks)
    assert late[len(late) // 2] < 0.005
    assert ticker.missed_total == sum(t.missed for t in ticks)


def test_lockstep_link_clock_follows_virtual_time_and_ends_a_stall() -> None:
    virtual = VirtualClock(0.0)
    wall = [100.0]
    link_clock = LockstepLinkClock(virtual, stall_s=2.0, wall=lambda: wall[0])
    assert link_clock() == 0.0
    virtual.advance_to(0.5)
    wall[0] = 100.1
    assert link_clock() == 0.5

    def poll_until(t_wall: float) -> float:
        """A wait: the link asks every 10 ms of wall time."""
        while wall[0] < t_wall:
            wall[0] += 0.01
            seen = link_clock()
        return seen

    assert poll_until(101.9) == 0.5  # virtual time stuck for 1.8 s of waiting: still virtual
    assert poll_until(102.2) > 1e5  # stuck for more than 2 s: far ahead, the deadline has passed
    virtual.advance_to(0.6)
    assert link_clock() == 0.6


def test_a_host_busy_elsewhere_between_requests_is_no_stall() -> None:
    """Seconds without asking (a slow log write, a viewer starting) then a request: its deadline
    is virtual time, not the stall's jump (which made the board run 1e6 s towards it: a hang)."""
    virtual = VirtualClock(0.0)
    wall = [100.0]
    link_clock = LockstepLinkClock(virtual, stall_s=2.0, wall=lambda: wall[0])
    assert link_clock() == 0.0
    wall[0] = 105.0  # 5 s without a call, then a request: its deadline is virtual time
    assert link_clock() == 0.0
    seen = []
    for _ in range(210):  # then a wait, polled every 10 ms
        wall[0] += 0.01
        seen.append(link_clock())
    assert seen[:190] == [0.0] * 190  # 1.9 s of waiting after the pause: not yet a stall
    assert seen[-1] > 1e5  # 2.1 s of waiting is one


@pytest.mark.parametrize("bad", [math.nan, math.inf])
def test_virtual_clock_refuses_a_time_that_is_not_finite(bad: float) -> None:
    clock = VirtualClock(1.0)
    with pytest.raises(ValueError, match="finite"):
        clock.sleep_until(bad)
    assert clock.now_s() == 1.0
    clock.advance_to(2.0)
    assert clock.now_s() == 2.0
