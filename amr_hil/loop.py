"""The real-time loop: an imperative shell around the pure controller, odometry and units.

Everything with a side effect is passed in: the clock (wall or virtual), the board, the log sink,
the controller and the stop request. One cycle, at each absolute deadline of ``loop.rate_hz``:

1. ``board.cycle(command)``: one exchange that starts the wheel velocities computed in the
   previous cycle and returns both encoder positions, status bytes and the board time. The
   protocol's CYCLE command does both in one round trip, so the loop pays one round trip per
   cycle; the price is one period of command latency (the command computed from the reading at
   t_k takes effect at t_{k+1}), constant and deterministic. A separate read then command would
   halve the reachable rate on a slow link for ~compute-time less latency.
   The exchange may take until just before the next deadline (``EXCHANGE_MARGIN``): retries
   inside a cycle are bounded by that time as well as by ``board.retries``. A cycle whose
   exchange fails is **missed**, not fatal: it is counted, odometry is not updated from a
   reading it did not get (the counts are absolute: the next good reading carries the whole
   motion), the controller does not step, and the command stays on the board (the next cycle
   sends it again). The driver declares the link lost only when no valid exchange has happened
   for ``board.link_loss_s`` (less than the watchdog), and then the run stops as a link fault.
2. Check the reply: the driver's one classification (``amr_hil_drivers.board.reading_fault``:
   watchdog expired, unexpected reset, command error, position error with the motor off, motor
   off) raises ``BoardError`` carrying the reading, which is logged, and the run ends as a board
   fault; the first reading is checked the same way (``board.check``).
3. Odometry update from the raw counts (``wheels.*_sign`` applied), then
   ``controller.step(t, pose, period)`` (tracker, limits and wheel speeds inside control.py):
   the next command.
4. Log the cycle: /wheels/command (what the board received this cycle, with the LM629 words),
   /wheels/encoder (forward-positive counts, board time), /board/status, /odom, /controller,
   /loop/timing; /truth every ``truth_every`` cycles (a second round trip, made after the
   command was computed so it never delays the control path; 0 = never, e.g. on a real board);
   /link every ``link_every`` cycles; /events for start (with the initial encoder counts, as
   /wheels/encoder logs them), motion_reached, stopping, fault, end; /path (the motions) once at
   the start. Every message is built by its topic's builder in ``amr_hil.log.topics``.
   /truth is the emulator's pose relative to its pose at the start, placed at the path's start
   pose, so /odom and /truth share the ``world`` frame.

Stopping. At the end of the path, at ``--duration``, or on a stop request (SIGINT / SIGTERM
through ``safety.SignalStop``, or a failing log) the loop keeps cycling but ramps the command
down from what the wheels were last sent: both wheel speeds are scaled by one factor so that
neither changes by more than the commanded acceleration (``limits.wheel_accel_max``, less its
``limits.accel_headroom`` in lookahead mode) times the period per cycle (the curvature is
kept), until both commands are zero and the encoders have stopped (``settle_cycles`` cycles
within ``settle_counts``); then motor off. The ramp is logged and odometry follows it. When the
board itself is at fault (position error, command error, reset, watchdog) or the cycle raised,
the chips' own stop-smoothly is used instead (deceleration at the acceleration ``configure()``
loaded: ``board.watchdog_decel``, by default ``LimitsConfig.command_accel_mps2``), and the
driver's ``wait_stopped`` polls the encoders on the same grid until they stop (odometry and the
encoder records follow), then motor off. On a link fault nothing can be sent any more: the
board's watchdog stops the wheels within the time and distance ``config.watchdog_stop_bound``
states. Every ending goes through ``ControlLoop._halt`` (as ros2_control's ``halt()``); the
stopping state is one ``Stopping`` object.

Timing. The run clock starts at the first deadline. Log times are Unix ns: the wall time
(``unix_ns``, ``time.time_ns``) of that first deadline plus the run clock, given to the log once
(``set_time_origin``); on the virtual clock that is the wall time at the start plus virtual time,
so two lockstep runs differ only by that offset. /loop/timing carries the values measured on
the loop's clock (on the virtual clock: compute time 0, round trip = modelled wire time, so
lockstep logs are deterministic); the end-of-run summary reports the period jitter
|period - nominal| on the loop's clock and the host's wall time (``time.perf_counter``) for
compute and round trip, which is what a lockstep run costs.
"""

from __future__ import annotations

import dataclasses
import math
import time
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from typing import Any, Protocol

import numpy as np

from amr_hil import odometry
from amr_hil.clock import Tick, Ticker
from amr_hil.config import Config, watchdog_stop_bound
from amr_hil.errors import USER_ERRORS
from amr_hil.kinematics import Pose2D, WheelSpeeds, wrap_angle
from amr_hil.limits import scale_towards_stop
from amr_hil.log import topics
from amr_hil.odometry import OdometryParams, OdometryState, counts_delta
from amr_hil.path import Path
from amr_hil.safety import Stop, StopReason, StopRequest
from amr_hil.settings import wheel_map, wheel_units
from amr_hil_drivers.board import wait_stopped
from amr_hil_drivers.clock import Clock
from amr_hil_drivers.codes import BoardFlag
from amr_hil_drivers.errors import (
    BoardError,
    ExchangeMissed,
    LinkFault,
    LinkTimeout,
    ProtocolError,
)
from amr_hil_drivers.lm629 import Status, wrap_i32

LINK_ERRORS: tuple[type[BaseException], ...] = (LinkTimeout, LinkFault, ProtocolError, OSError)

FLAG_WATCHDOG = int(BoardFlag.WATCHDOG_EXPIRED)
FLAG_RESET = int(BoardFlag.RESET)
# The names the log's /board/status uses for the board flags (docs/replay.md).
_FLAG_NAMES = (
    (FLAG_WATCHDOG, "watchdog"),
    (FLAG_RESET, "reset"),
    (int(BoardFlag.SIMULATOR), "simulator"),
)
_STATUS_BITS = tuple((int(bit), bit.name.lower()) for bit in Status if bit.name)
EXCHANGE_MARGIN = 0.1
"""Part of a period left before the next deadline when a cycle's exchange is given up, so the
next cycle can start on time."""
ENCODER_JUMP_SPEED_FACTOR = 1.5
"""A wheel step beyond this times the fastest the wheel can turn (the motor's no-load speed at the
supply voltage, or ``limits.wheel_speed_max`` if higher) over the time since the last reading
(board time or loop clock, the longer, plus one period) is no motion but a counter that jumped
(re-homed, glitched)."""


class Reading(Protocol):
    """What ``Board.cycle`` / ``Board.read_encoders`` return: raw chip counts mapped to
    left/right (``wheels.*_sign`` not applied: odometry applies it)."""

    board_time_us: int
    left_counts: int
    right_counts: int
    left_status: int
    right_status: int
    board_flags: int


class TruthSample(Protocol):
    """What ``Board.read_truth`` returns: the simulator's pose and its sample's board time."""

    pose: Pose2D
    board_time_us: int


class BoardPort(Protocol):
    """The part of ``amr_hil_drivers.board.Board`` the loop uses."""

    def cycle(
        self, left_mps: float, right_mps: float, *, deadline_s: float | None = None
    ) -> Reading: ...
    def read_encoders(self) -> Reading: ...
    def read_truth(self, *, deadline_s: float | None = None) -> TruthSample | None: ...
    def check(self, reading: Reading) -> None: ...
    def set_watchdog(self, period_s: float) -> None: ...
    def stop_smoothly(self) -> None: ...
    def motor_off(self) -> None: ...


class ControlStep(Protocol):
    """``amr_hil.control.ControlOutput``."""

    record: Any
    v_mps: float
    omega_radps: float
    wheels: WheelSpeeds
    done: bool


class Controller(Protocol):
    def step(self, t_s: float, pose: Pose2D, dt_s: float) -> ControlStep: ...


class LogSink(Protocol):
    """``amr_hil.log.RunLogWriter``: the run's wall-clock start once, then the records."""

    def set_time_origin(self, start_unix_ns: int) -> None: ...
    def write(self, topic: str, log_time_ns: int, message: Mapping[str, Any]) -> None: ...


@dataclass(frozen=True)
class LoopOptions:
    """Knobs of one run; ``from_config`` fills the rate and the acceleration from the config
    (``limits.command_accel_mps2``: the stop ramp changes a wheel as fast as the controller
    may)."""

    rate_hz: float
    wheel_accel_max_mps2: float
    duration_s: float | None = None
    truth_every: int = 0
    link_every: int = 100
    link_rtt: bool = False
    progress_every: int = 20
    settle_counts: int = 2
    settle_cycles: int = 3
    stop_timeout_s: float = 3.0

    @classmethod
    def from_config(cls, config: Config, **overrides: Any) -> LoopOptions:
        accel = config.limits.command_accel_mps2
        values: dict[str, Any] = {
            "rate_hz": config.loop.rate_hz,
            "wheel_accel_max_mps2": accel,
            "link_every": max(1, round(config.loop.rate_hz)),
            "stop_timeout_s": 1.0 + config.limits.wheel_speed_max / accel,
        }
        values.update(overrides)
        return cls(**values)


@dataclass(frozen=True)
class Progress:
    """Passed to the progress callback every ``progress_every`` cycles."""

    t_s: float
    target: int
    motions: int
    pose: Pose2D
    v_mps: float
    omega_radps: float
    stopping: bool


@dataclass(frozen=True)
class Spread:
    """p50 / p99 / max of a per-cycle quantity [s]."""

    p50: float
    p99: float
    max: float

    @classmethod
    def of(cls, values: list[float]) -> Spread:
        if not values:
            return cls(math.nan, math.nan, math.nan)
        arr = np.asarray(values, dtype=float)
        return cls(float(np.percentile(arr, 50)), float(np.percentile(arr, 99)), float(arr.max()))

    def ms(self) -> str:
        return f"p50 {self.p50 * 1e3:.3f} / p99 {self.p99 * 1e3:.3f} / max {self.max * 1e3:.3f} ms"


@dataclass(frozen=True)
class TimingSummary:
    """End-of-run timing: |period - nominal| (jitter), compute and round trip, misses."""

    cycles: int
    nominal_period_s: float
    jitter: Spread
    compute: Spread
    round_trip: Spread
    compute_wall: Spread
    round_trip_wall: Spread
    deadline_misses: int
    skipped_slots: int
    missed_exchanges: int = 0
    worst_gap_s: float = 0.0

    def lines(self) -> list[str]:
        missed = ""
        if self.missed_exchanges:
            missed = (
                f"; missed exchanges {self.missed_exchanges}, longest without a good one "
                f"{self.worst_gap_s * 1e3:.0f} ms"
            )
        return [
            f"cycles {self.cycles} at {1.0 / self.nominal_period_s:g} Hz, "
            f"deadline misses {self.deadline_misses} ({self.skipped_slots} slots skipped)"
            f"{missed}",
            f"period jitter {self.jitter.ms()}",
            f"compute       {self.compute_wall.ms()} (host wall time)",
            f"round trip    {self.round_trip_wall.ms()} (host wall time)",
        ]


@dataclass
class _TimingLog:
    period_s: float
    jitter: list[float] = field(default_factory=list)
    compute: list[float] = field(default_factory=list)
    round_trip: list[float] = field(default_factory=list)
    compute_wall: list[float] = field(default_factory=list)
    round_trip_wall: list[float] = field(default_factory=list)
    misses: int = 0
    skipped: int = 0
    missed_exchanges: int = 0
    worst_gap_s: float = 0.0
    last_good_s: float = 0.0

    def exchange(self, t_s: float, good: bool) -> None:
        """A cycle's exchange at run time ``t_s``: good, or missed (the gap since a good one)."""
        if good:
            self.last_good_s = t_s
        else:
            self.missed_exchanges += 1
        self.worst_gap_s = max(self.worst_gap_s, t_s - self.last_good_s)

    def summary(self) -> TimingSummary:
        return TimingSummary(
            cycles=len(self.compute),
            nominal_period_s=self.period_s,
            jitter=Spread.of(self.jitter),
            compute=Spread.of(self.compute),
            round_trip=Spread.of(self.round_trip),
            compute_wall=Spread.of(self.compute_wall),
            round_trip_wall=Spread.of(self.round_trip_wall),
            deadline_misses=self.misses,
            skipped_slots=self.skipped,
            missed_exchanges=self.missed_exchanges,
            worst_gap_s=self.worst_gap_s,
        )


@dataclass(frozen=True)
class LoopResult:
    """How the run ended and where the robot is, by odometry and (emulator) by ground truth.

    ``targets_reached``: motions 1.. reached in order (all of them when ``path_complete``).
    """

    stop: Stop
    t_s: float
    cycles: int
    targets_reached: int
    path_complete: bool
    odom_pose: Pose2D
    truth_pose: Pose2D | None
    distance_m: float
    timing: TimingSummary
    motors_off: bool


def compose(a: Pose2D, b: Pose2D) -> Pose2D:
    """Pose ``b`` (given in frame ``a``) in the frame ``a`` is given in."""
    c, s = math.cos(a.theta_rad), math.sin(a.theta_rad)
    return Pose2D(
        a.x_m + c * b.x_m - s * b.y_m,
        a.y_m + s * b.x_m + c * b.y_m,
        wrap_angle(a.theta_rad + b.theta_rad),
    )


def relative(origin: Pose2D, pose: Pose2D) -> Pose2D:
    """Pose ``pose`` expressed in the frame of ``origin`` (inverse of ``compose``)."""
    dx, dy = pose.x_m - origin.x_m, pose.y_m - origin.y_m
    c, s = math.cos(origin.theta_rad), math.sin(origin.theta_rad)
    return Pose2D(c * dx + s * dy, -s * dx + c * dy, wrap_angle(pose.theta_rad - origin.theta_rad))


def status_names(reading: Reading) -> list[str]:
    """Set bits as names: 'left.position_error', 'right.motor_off', 'watchdog', ..."""
    names = [
        f"{side}.{name}"
        for side, status in (("left", reading.left_status), ("right", reading.right_status))
        if status
        for bit, name in _STATUS_BITS
        if status & bit
    ]
    names += [name for bit, name in _FLAG_NAMES if reading.board_flags & bit]
    return names


def board_error_stop(err: BoardError) -> Stop:
    """The stop for a ``BoardError`` raised by the driver, by its flags (the message is kept)."""
    flags = err.flags or 0
    if flags & FLAG_WATCHDOG:
        return Stop(StopReason.WATCHDOG, str(err))
    if flags & FLAG_RESET:
        return Stop(StopReason.BOARD_RESET, str(err))
    return Stop(StopReason.BOARD_ERROR, str(err))


def _ns(t_s: float) -> int:
    return round(t_s * 1e9)


def _link_message(t_s: float, stats: Any, with_rtt: bool) -> dict[str, Any]:
    """/link: the link's integer counters; round-trip times (wall clock) only if ``with_rtt``."""
    out: dict[str, int | float] = {}
    is_record = dataclasses.is_dataclass(stats) and not isinstance(stats, type)
    names = [f.name for f in dataclasses.fields(stats)] if is_record else []
    for name in names:  # flat counters: no deep copy (dataclasses.asdict) needed
        value = getattr(stats, name)
        counter = isinstance(value, int) and not isinstance(value, bool)
        rtt = with_rtt and name.startswith("rtt_") and isinstance(value, float)
        if counter or rtt:
            out[name] = value
    return topics.link(t_s, out)


@dataclass
class Stopping:
    """The stopping state, in one object: why, since when, the ramp's command, how long the
    wheels have been still (``settle_cycles`` cycles within ``settle_counts``)."""

    stop: Stop
    started_s: float
    command: WheelSpeeds
    settled: int = 0

    def ramp(self, step_mps: float) -> WheelSpeeds:
        """The next command: both wheels scaled towards 0 by at most ``step_mps`` (curvature
        kept)."""
        self.command, _ = scale_towards_stop(self.command, step_mps)
        return self.command

    def observe(self, moved_counts: float, settle_counts: int) -> None:
        """A good reading after a ramp step: the wheels moved ``moved_counts`` since the last."""
        still = self.command == WheelSpeeds(0.0, 0.0) and moved_counts <= settle_counts
        self.settled = self.settled + 1 if still else 0

    def over(self, t_s: float, options: LoopOptions) -> bool:
        """Settled, or past ``stop_timeout_s`` of ramping."""
        return (
            self.settled >= options.settle_cycles or t_s - self.started_s > options.stop_timeout_s
        )


class _Halt(Exception):
    """Raised by a step of the run to end it through ``ControlLoop._halt``."""

    def __init__(self, stop: Stop, how: str, error: BaseException | None = None) -> None:
        super().__init__(stop.message)
        self.stop, self.how, self.error = stop, how, error


RAMPED, CHIPS, LOST = "ramped", "chips", "lost"
"""How a run ends: after the loop's own ramp (motor off), by the chips' own stop (a fault), or
with nothing more to send (the link is lost: the board's watchdog stops the wheels)."""


@dataclass
class _Exchange:
    """One cycle's CYCLE exchange: its reading (None when missed) and when it ran."""

    reading: Reading | None
    clock_0: float
    clock_1: float
    wall_0: float
    wall_1: float


class ControlLoop:
    """One run of the path on a board; ``run()`` returns how it ended (never leaves wheels on)."""

    def __init__(
        self,
        *,
        board: BoardPort,
        controller: Controller,
        clock: Clock,
        log: LogSink,
        config: Config,
        path: Path,
        options: LoopOptions,
        stop_request: StopRequest | None = None,
        progress: Callable[[Progress], None] | None = None,
        wall_timer: Callable[[], float] = time.perf_counter,
        unix_ns: Callable[[], int] = time.time_ns,
    ) -> None:
        self.board = board
        self.controller = controller
        self.clock = clock
        self.log = log
        self.path = path
        self.options = options
        self.stop_request = stop_request if stop_request is not None else StopRequest()
        self.progress = progress
        self.wall = wall_timer
        self.unix_ns = unix_ns
        self._origin_ns = 0  # Unix time of run time 0: log times are this plus the run clock
        self.period_s = 1.0 / options.rate_hz
        self.watchdog_s = config.board.watchdog_s
        self.odo_params = OdometryParams.from_config(config, apply_wheel_signs=True)
        self.units = wheel_units(config, "left")
        self.units_right = wheel_units(config, "right")
        self.wheel_map = wheel_map(config)
        motor = config.motor
        no_load_mps = (
            motor.supply_voltage / motor.back_emf_constant / motor.gear_ratio
        ) * config.robot.wheel_radius
        self.wheel_speed_bound = max(config.limits.wheel_speed_max, no_load_mps)
        self._odom_s = 0.0  # the loop clock's time of the last odometry update
        self._odom_board_us = 0  # the board time of the reading it used
        self._odom_t_s = 0.0  # the run time the loop logged that reading at
        self._timing = _TimingLog(self.period_s)
        self._truth_origin: Pose2D | None = None
        self._last_truth: Pose2D | None = None
        self._t0_s = 0.0
        self._t_s = 0.0
        self._cycle = 0
        self._ticker: Ticker | None = None
        self._state: OdometryState | None = None
        self._target = 1  # motion 0 is the start pose; the first target is motion 1
        self._complete = False
        self._log_error: Exception | None = None
        self.config = config
        self._command = WheelSpeeds(0.0, 0.0)  # what the controller asks for next
        self._stopping: Stopping | None = None
        self._prev_woke_s: float | None = None
        self._last_v = self._last_omega = 0.0

    # -- helpers --------------------------------------------------------------------------

    def _write(self, topic: str, t_s: float, message: Mapping[str, Any]) -> None:
        """Log one record; a failing log is remembered (the run then stops), never raised.

        Any error counts: an unthreaded writer raises the file's own ``OSError`` (disk full).
        """
        if self._log_error is not None:
            return
        try:
            self.log.write(topic, self._log_ns(t_s), message)
        except Exception as err:
            self._log_error = err

    def _log_ns(self, t_s: float) -> int:
        """The log time of run time ``t_s``: Unix ns."""
        return self._origin_ns + _ns(t_s)

    def _event(self, t_s: float, event: str, **fields: Any) -> None:
        self._write(topics.EVENTS, t_s, topics.event(t_s, event, **fields))

    def _start_log(self, t0_s: float) -> None:
        """The run's wall-clock start (run time 0 is ``t0_s`` on the loop's clock) to the log,
        then the path's motions (/path)."""
        self._origin_ns = self.unix_ns() + _ns(t0_s - self.clock.now_s())
        try:
            self.log.set_time_origin(self._origin_ns)
        except Exception as err:
            self._log_error = err
        motions = [(m.x_m, m.y_m, m.theta_rad) for m in self.path.motions]
        self._write(topics.PATH, 0.0, topics.path_poses(self._log_ns(0.0), motions))

    def _read_truth(self, deadline_s: float | None = None) -> None:
        """Ground truth in the path's frame: the emulator's pose relative to its pose at start,
        stamped when the board took it (``_sample_time``), not when the loop asked for it."""
        reading = self.board.read_truth(deadline_s=deadline_s)
        if reading is None:
            return
        raw = reading.pose
        if self._truth_origin is None:
            self._truth_origin = raw
        pose = compose(self.path.start_pose(), relative(self._truth_origin, raw))
        self._last_truth = pose
        t_s = self._sample_time(reading.board_time_us)
        message = topics.pose_in_frame(self._log_ns(t_s), pose.x_m, pose.y_m, pose.theta_rad)
        self._write(topics.TRUTH, t_s, message)

    def _sample_time(self, board_time_us: int) -> float:
        """The run time of a board sample: the run time of the last encoder reading plus the
        board time between the two samples (the board's own clock, not the host's retries)."""
        return self._odom_t_s + wrap_i32(board_time_us - self._odom_board_us) * 1e-6

    def _log_reading(self, t_s: float, command: WheelSpeeds, reading: Reading) -> None:
        words = (self.units, self.units_right, self.wheel_map)
        message = topics.wheels_command(t_s, command.left_mps, command.right_mps, words)
        self._write(topics.WHEELS_COMMAND, t_s, message)
        self._log_encoder(t_s, reading)

    def _encoder_jump(self, reading: Reading) -> str | None:
        """Why ``reading`` cannot be motion since the last odometry update, or None if it can."""
        assert self._state is not None
        board_s = ((reading.board_time_us - self._odom_board_us) % (1 << 32)) * 1e-6
        elapsed_s = max(0.0, self.clock.now_s() - self._odom_s, board_s)
        speed = ENCODER_JUMP_SPEED_FACTOR * self.wheel_speed_bound
        reach_m = speed * (elapsed_s + self.period_s)
        limit = reach_m * self.odo_params.counts_per_m
        for side, new, old in (
            ("left", reading.left_counts, self._state.left_raw_counts),
            ("right", reading.right_counts, self._state.right_raw_counts),
        ):
            jump = counts_delta(new, old)
            if abs(jump) > limit:
                return (
                    f"{side} encoder jumped {jump:+d} counts in {elapsed_s * 1e3:.0f} ms, more "
                    f"than the wheel can turn ({limit:.0f}): counter re-homed or glitched; "
                    "odometry kept its pose"
                )
        return None

    def _rebase(self, reading: Reading) -> None:
        """Take ``reading`` as the counters' new zero, pose and distance kept (no motion)."""
        assert self._state is not None
        self._state = dataclasses.replace(
            self._state, left_raw_counts=reading.left_counts, right_raw_counts=reading.right_counts
        )
        self._odom_s = self.clock.now_s()
        self._odom_board_us, self._odom_t_s = reading.board_time_us, self._t_s

    def _forward_counts(self, reading: Reading) -> tuple[int, int]:
        """Left, right counts as /wheels/encoder logs them: wheel signs applied, 32-bit."""
        return (
            wrap_i32(self.odo_params.left_sign * reading.left_counts),
            wrap_i32(self.odo_params.right_sign * reading.right_counts),
        )

    def _log_encoder(self, t_s: float, reading: Reading) -> None:
        """/wheels/encoder (counts with the wheel signs applied: forward positive) and status."""
        left, right = self._forward_counts(reading)
        message = topics.wheels_encoder(t_s, left, right, reading.board_time_us)
        self._write(topics.WHEELS_ENCODER, t_s, message)
        self._log_status(t_s, reading)

    def _log_status(self, t_s: float, reading: Reading) -> None:
        message = topics.board_status(
            t_s,
            reading.left_status,
            reading.right_status,
            reading.board_flags,
            status_names(reading),
        )
        self._write(topics.BOARD_STATUS, t_s, message)

    def _log_odom(self, t_s: float, pose: Pose2D) -> None:
        message = topics.pose_in_frame(self._log_ns(t_s), pose.x_m, pose.y_m, pose.theta_rad)
        self._write(topics.ODOM, t_s, message)

    def _log_timing(
        self,
        tick: Tick,
        period_s: float,
        compute_s: float,
        round_trip_s: float,
        overran: bool,
        missed: bool,
    ) -> None:
        message = topics.loop_timing(
            self._t_s, period_s, compute_s, round_trip_s, overran, self._cycle, tick.missed,
            missed=missed,
        )
        self._write(topics.LOOP_TIMING, self._t_s, message)

    # -- the run --------------------------------------------------------------------------

    def run(self) -> LoopResult:
        """Drive the path until it is done, the duration ends, a stop is requested or a fault.

        Board faults, link faults and exceptions inside the cycle end the run through the
        matching stop (see the module docstring) and are reported in the result, not raised.
        ``KeyboardInterrupt`` (a second Ctrl-C) propagates: the Board's context manager stops.
        """
        try:
            return self._run()
        except Exception as err:  # a bug or an unexpected library error: stop, then report
            where = ""
            tb = err.__traceback__
            while tb is not None and tb.tb_next is not None:
                tb = tb.tb_next
            if tb is not None:
                where = f" at {tb.tb_frame.f_code.co_filename}:{tb.tb_lineno}"
            text = str(err) if isinstance(err, USER_ERRORS) else f"{type(err).__name__}: {err}"
            stop = Stop(StopReason.EXCEPTION, f"stopped on an error: {text}{where}")
            return self._halt(stop, CHIPS)

    def _run(self) -> LoopResult:
        self._ticker = Ticker(self.clock, self.period_s)
        self._t0_s = self._ticker.t0_s
        self._start_log(self._t0_s)
        try:
            self._start()
            while True:
                self._cycle_once()
        except _Halt as halt:
            return self._halt(halt.stop, halt.how, halt.error)

    def _start(self) -> None:
        """The first reading: odometry starts from its counts; the truth origin; the start event;
        then the reading is checked like any (a fault found in it ends the run at once)."""
        try:
            initial = self.board.read_encoders()
        except BoardError as err:
            raise _Halt(board_error_stop(err), CHIPS) from err
        except LINK_ERRORS as err:
            raise _Halt(Stop(StopReason.LINK_FAULT, str(err)), LOST, err) from err
        self._state = odometry.start(
            self.path.start_pose(), initial.left_counts, initial.right_counts
        )
        self._odom_s = self.clock.now_s()
        self._odom_board_us, self._odom_t_s = initial.board_time_us, 0.0
        if self.options.truth_every:
            self._side_truth(None)
        left, right = self._forward_counts(initial)
        self._event(0.0, "start", left_counts=left, right_counts=right)
        try:
            self.board.check(initial)
            # Armed (or its period restarted) now, right before the first cycle: the set-up
            # and these first reads, slow on a lossy link, do not feed it (protocol.md sec. 8).
            self.board.set_watchdog(self.watchdog_s)
        except BoardError as err:
            raise _Halt(board_error_stop(err), CHIPS) from err
        except LINK_ERRORS as err:
            raise _Halt(Stop(StopReason.LINK_FAULT, str(err)), LOST, err) from err

    def _cycle_once(self) -> None:
        """One control period: wait for the slot, exchange, follow the reading, log, time it."""
        assert self._ticker is not None
        tick = self._ticker.wait()
        self._t_s = t = tick.woke_s - self._t0_s
        prev, self._prev_woke_s = self._prev_woke_s, tick.woke_s
        period = self.period_s if prev is None else tick.woke_s - prev
        self._timing.skipped += tick.missed
        stopping = self._stopping
        if stopping is not None:
            command = stopping.ramp(self.options.wheel_accel_max_mps2 * self.period_s)
        else:
            command = self._command
        budget_s = self._ticker.deadline(tick.index + 1) - EXCHANGE_MARGIN * self.period_s
        exchange = self._exchange(t, command, budget_s)
        self._timing.exchange(t, exchange.reading is not None)
        if exchange.reading is not None:
            self._follow_cycle(t, command, exchange)
        self._side_records(t, budget_s)
        self._record_timing(tick, period, exchange)
        self._cycle += 1
        if self._stopping is not None and self._stopping.over(t, self.options):
            raise _Halt(self._stopping.stop, RAMPED)

    def _exchange(self, t_s: float, command: WheelSpeeds, budget_s: float) -> _Exchange:
        """The CYCLE: ``command`` out, a reading back, or None when it did not get through by
        ``budget_s`` (missed; the driver raises a lost link once ``board.link_loss_s`` passed)."""
        wall_0, clock_0 = self.wall(), self.clock.now_s()
        try:
            reading = self.board.cycle(command.left_mps, command.right_mps, deadline_s=budget_s)
        except ExchangeMissed:
            reading = None
        except BoardError as err:
            if err.reading is not None:  # the reading that shows the fault is logged
                self._log_reading(t_s, command, err.reading)
            raise _Halt(board_error_stop(err), CHIPS) from err
        except LINK_ERRORS as err:
            raise _Halt(Stop(StopReason.LINK_FAULT, str(err)), LOST, err) from err
        clock_1 = self.clock.now_s()
        return _Exchange(reading, clock_0, clock_1, wall_0, self.wall())

    def _follow_cycle(self, t_s: float, command: WheelSpeeds, exchange: _Exchange) -> None:
        """A good reading: log it, odometry from its counts, then the controller's next command
        (or, while stopping, how still the wheels are)."""
        reading = exchange.reading
        assert reading is not None and self._state is not None
        self._log_reading(t_s, command, reading)
        jump = self._encoder_jump(reading)
        if jump is not None:
            self._rebase(reading)
            raise _Halt(Stop(StopReason.BOARD_ERROR, jump), CHIPS)
        step = odometry.update(
            self.odo_params, self._state, reading.left_counts, reading.right_counts
        )
        self._state = step.state
        self._odom_s = exchange.clock_1
        self._odom_board_us, self._odom_t_s = reading.board_time_us, t_s
        self._log_odom(t_s, step.state.pose)
        if self._stopping is None:
            self._control(t_s, step.state.pose, command)
        else:
            self._last_v = 0.5 * (command.left_mps + command.right_mps)
            moved = max(abs(step.left_m), abs(step.right_m)) * self.odo_params.counts_per_m
            self._stopping.observe(moved, self.options.settle_counts)

    def _control(self, t_s: float, pose: Pose2D, sent: WheelSpeeds) -> None:
        """The controller's step from ``pose``: the next command, the motions reached, and
        whether to start stopping (path done, --duration, a stop request, a failing log)."""
        out = self.controller.step(t_s, pose, self.period_s)
        self._write(topics.CONTROLLER, t_s, out.record.to_message())
        self._command = out.wheels
        self._last_v, self._last_omega = out.v_mps, out.omega_radps
        new_target = int(out.record.target)
        for reached in range(self._target, new_target):
            self._event(t_s, "motion_reached", target=reached)
        self._target = new_target
        stop = self._why_stop(t_s, out.done, new_target)
        if stop is not None:
            # The ramp starts from what the wheels were last given.
            self._stopping = Stopping(stop, t_s, sent)
            self._event(t_s, "stopping", reason=stop.reason.label)

    def _why_stop(self, t_s: float, done: bool, target: int) -> Stop | None:
        """The reason to start the ramp down now, if any (the first that applies)."""
        duration = self.options.duration_s
        if done:
            self._complete = True
            self._event(t_s, "motion_reached", target=target)
            return Stop(StopReason.PATH_COMPLETE, "path complete")
        if duration is not None and t_s >= duration:
            return Stop(
                StopReason.DURATION,
                f"path not completed within --duration {duration:g} s "
                f"(at motion {target} of {len(self.path.motions) - 1})",
            )
        if self.stop_request.stop is not None:
            return self.stop_request.stop
        if self._log_error is not None:
            return Stop(StopReason.EXCEPTION, f"the run log failed ({self._log_error})")
        return None

    def _side_truth(self, budget_s: float | None) -> None:
        """Ground truth, given up (no record) when it does not get through by ``budget_s``."""
        try:
            self._read_truth(budget_s)
        except ExchangeMissed:
            return
        except LINK_ERRORS as err:
            raise _Halt(Stop(StopReason.LINK_FAULT, str(err)), LOST, err) from err

    def _side_records(self, t_s: float, budget_s: float) -> None:
        """/truth every ``truth_every`` cycles (within the cycle's time), /link every
        ``link_every``, the progress callback every ``progress_every``."""
        opts = self.options
        if opts.truth_every and self._cycle % opts.truth_every == 0:
            self._side_truth(budget_s)
        if opts.link_every and self._cycle % opts.link_every == 0:
            stats = getattr(self.board, "stats", None)
            self._write(topics.LINK, t_s, _link_message(t_s, stats, opts.link_rtt))
        if self.progress is not None and self._cycle % opts.progress_every == 0:
            assert self._state is not None
            motions = len(self.path.motions)
            self.progress(
                Progress(
                    t_s,
                    self._target,
                    motions,
                    self._state.pose,
                    self._last_v,
                    self._last_omega,
                    self._stopping is not None,
                )
            )

    def _record_timing(self, tick: Tick, period_s: float, exchange: _Exchange) -> None:
        """/loop/timing and the summary's lists: on the loop's clock and the host's wall."""
        assert self._ticker is not None
        now = self.clock.now_s()
        compute_s = now - exchange.clock_1
        round_trip_s = exchange.clock_1 - exchange.clock_0
        overran = now > self._ticker.deadline(tick.index + 1)
        timing = self._timing
        timing.misses += int(overran)
        timing.jitter.append(abs(period_s - self.period_s))
        timing.compute.append(compute_s)
        timing.round_trip.append(round_trip_s)
        timing.compute_wall.append(self.wall() - exchange.wall_1)
        timing.round_trip_wall.append(exchange.wall_1 - exchange.wall_0)
        self._log_timing(
            tick, period_s, compute_s, round_trip_s, overran, exchange.reading is None
        )

    # -- endings --------------------------------------------------------------------------

    def _halt(self, stop: Stop, how: str, error: BaseException | None = None) -> LoopResult:
        """The one way a run ends (as ros2_control's ``halt()``): after the loop's own ramp
        (RAMPED) motor off; on a board fault or an error (CHIPS) first the chips' own smooth
        stop, followed to standstill; then the final truth. A lost link (LOST), or one lost on
        the way, sends nothing more; a board refusing the stop still gets motor off once."""
        if how == LOST:
            return self._lost(error, None)
        try:
            if how == CHIPS:
                self._chips_stop(stop)
            self.board.motor_off()
            self._final_truth()
        except BoardError as err:
            return self._refused(stop, err)
        except LINK_ERRORS as err:
            return self._lost(err, stop)
        return self._result(stop, motors_off=True)

    def _pace(self) -> None:
        """The next tick of the run's grid (the fault stop polls on it)."""
        if self._ticker is None:
            self._ticker = Ticker(self.clock, self.period_s)
        tick = self._ticker.wait()
        self._t_s = tick.woke_s - self._t0_s

    def _chips_stop(self, stop: Stop) -> None:
        """The chips' own stop-smoothly, followed to standstill by the driver's ``wait_stopped``
        on the run's grid (odometry and the encoder records follow each reading)."""
        self._event(self._t_s, "fault", reason=stop.reason.label)
        self.board.stop_smoothly()
        rebase = [stop.reason is StopReason.BOARD_RESET]

        def follow(reading: Reading) -> None:
            self._follow(reading, rebase[0])
            rebase[0] = False

        wait_stopped(
            self.board,
            self.options.stop_timeout_s,
            watchdog_s=self.watchdog_s,
            pace=self._pace,
            on_reading=follow,
        )

    def _final_truth(self) -> None:
        if self.options.truth_every:
            self._read_truth()

    def _result(self, stop: Stop, motors_off: bool) -> LoopResult:
        """The end of every run in the log: the final /link counters, and the end event with
        the stop's message (a fault's, not only its label)."""
        stats = getattr(self.board, "stats", None)
        if stats is not None:
            final = _link_message(self._t_s, stats, self.options.link_rtt)
            self._write(topics.LINK, self._t_s, final)
        detail = {} if stop.reason.exit_status == 0 else {"detail": stop.message}
        self._event(self._t_s, "end", reason=stop.reason.label, **detail)
        state = self._state
        return LoopResult(
            stop=stop,
            t_s=self._t_s,
            cycles=self._cycle,
            targets_reached=self._target - 1 + int(self._complete),
            path_complete=self._complete,
            odom_pose=state.pose if state is not None else self.path.start_pose(),
            truth_pose=self._last_truth,
            distance_m=state.distance_m if state is not None else 0.0,
            timing=self._timing.summary(),
            motors_off=motors_off,
        )

    def _follow(self, reading: Reading, rebase: bool) -> None:
        """Odometry and the encoder records while the chips stop the wheels on their own.

        ``rebase`` (the first reading after a board reset re-homed the counters) and a reading
        that jumped take the counts as the new zero instead of as motion.
        """
        if self._state is None:
            return
        if rebase or self._encoder_jump(reading) is not None:
            self._rebase(reading)
        else:
            self._state = odometry.update(
                self.odo_params, self._state, reading.left_counts, reading.right_counts
            ).state
            self._odom_s = self.clock.now_s()
            self._odom_board_us, self._odom_t_s = reading.board_time_us, self._t_s
        t = self._t_s
        self._log_encoder(t, reading)
        self._log_odom(t, self._state.pose)

    def _refused(self, stop: Stop, err: BoardError) -> LoopResult:
        """The board answered the stop with an error: motor off is still tried, once. A run
        that had done its job still did not end cleanly (not exit 0)."""
        refused = f"the board refused the smooth stop ({err})"
        reason = StopReason.BOARD_ERROR if stop.reason.exit_status == 0 else stop.reason
        try:
            self.board.motor_off()
        except (*LINK_ERRORS, BoardError) as second:
            return self._lost(second, Stop(reason, f"{stop.message}; {refused}"))
        return self._result(
            Stop(reason, f"{stop.message}; {refused}, motors turned off"), motors_off=True
        )

    def _lost(self, err: BaseException | None, first: Stop | None) -> LoopResult:
        """Nothing more can be sent: the board's watchdog stops the wheels."""
        bound_s, bound_m = watchdog_stop_bound(self.config)
        text = (
            f"link to the board lost ({err}); the board's watchdog stops the wheels within "
            f"{bound_s:.2f} s and {bound_m:.2f} m of the last command it received "
            f"(board.watchdog_s {self.watchdog_s:g} s at up to "
            f"{self.config.limits.wheel_speed_max:g} m/s, then braking at "
            f"{self.config.watchdog_decel_mps2:g} m/s^2)"
        )
        if first is not None:
            # A completed path whose motor off went unanswered did not end cleanly: not exit 0.
            reason = StopReason.LINK_FAULT if first.reason.exit_status == 0 else first.reason
            stop = Stop(reason, f"{first.message}; then {text}")
        else:
            stop = Stop(StopReason.LINK_FAULT, text)
        self._event(self._t_s, "fault", reason=StopReason.LINK_FAULT.label)
        return self._result(stop, motors_off=False)

    @property
    def t0_s(self) -> float:
        """The loop clock's time of run time 0 (the first deadline)."""
        return self._t0_s


__all__ = [
    "ControlLoop",
    "LoopOptions",
    "LoopResult",
    "Progress",
    "TimingSummary",
    "compose",
    "relative",
]
