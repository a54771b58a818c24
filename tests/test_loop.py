"""Unit-level logic of the loop against a small test double of the Board (documented interface).

The double is ``FakeBoardPort`` (tests/helpers/fake_board.py), an ideal robot: the wheels take
the commanded rim speed at once, positions are integrated on the virtual clock, counts are 32-bit
(started near +2^31 so they wrap mid-run).
The end-to-end behaviour over the real emulator is in test_run_cli.py and test_faults.py.
"""

from __future__ import annotations

import math
import threading
from typing import Any

import pytest
from helpers import FakeBoardPort, problems
from helpers.paths import PATH_3_2

from amr_hil.config import load_config
from amr_hil.control import MotionController
from amr_hil.kinematics import Pose2D, WheelSpeeds
from amr_hil.limits import scale_towards_stop
from amr_hil.log import topics
from amr_hil.loop import ControlLoop, LoopOptions, compose, relative
from amr_hil.path import load_path
from amr_hil.safety import Stop, StopReason, StopRequest
from amr_hil.settings import board_settings, emulator_settings
from amr_hil_drivers.board import EncoderReading, reading_fault
from amr_hil_drivers.errors import BoardError, LinkTimeout
from amr_hil_drivers.lm629 import Status, wrap_i32

CONFIG = load_config()
SETTINGS = board_settings(CONFIG)
LEFT, RIGHT = CONFIG.wheels.left_sign, CONFIG.wheels.right_sign


class ListLog:
    def __init__(self) -> None:
        self.records: list[tuple[str, int, dict[str, Any]]] = []
        self.origins: list[int] = []

    def set_time_origin(self, start_unix_ns: int) -> None:
        assert not self.records and not self.origins
        self.origins.append(start_unix_ns)

    def write(self, topic: str, log_time_ns: int, message: Any) -> None:
        assert not problems(topic, message), problems(topic, message)
        self.records.append((topic, log_time_ns, dict(message)))

    def topic(self, name: str) -> list[dict[str, Any]]:
        return [m for t, _, m in self.records if t == name]


def _run(
    board: FakeBoardPort, *, log: Any = None, controller: Any = None, **options: Any
) -> tuple[Any, Any]:
    """The 3.2 path on ``board``: the real controller and a ListLog unless given; ``options``
    are LoopOptions overrides (truth every cycle unless said) and ``stop_request``."""
    path = load_path(PATH_3_2)
    log = ListLog() if log is None else log
    stop_request = options.pop("stop_request", None)
    options.setdefault("truth_every", 1)
    loop = ControlLoop(
        board=board,
        controller=MotionController(path, CONFIG) if controller is None else controller,
        clock=board.clock,
        log=log,
        config=CONFIG,
        path=path,
        options=LoopOptions.from_config(CONFIG, **options),
        stop_request=stop_request,
    )
    return loop.run(), log


def test_stop_ramp_keeps_curvature_and_the_acceleration_limit() -> None:
    # Peak 0.5 m/s, 2 m/s^2 over 0.01 s: 0.02 m/s less on the faster wheel, ratio 0.96 kept.
    out, scale = scale_towards_stop(WheelSpeeds(0.25, -0.5), 2.0 * 0.01)
    assert scale == pytest.approx(0.96)
    assert out.left_mps == pytest.approx(0.24)
    assert out.right_mps == pytest.approx(-0.48)
    assert scale_towards_stop(WheelSpeeds(0.01, 0.005), 2.0 * 0.01) == (WheelSpeeds(0.0, 0.0), 0.0)


def test_compose_and_relative_are_inverse() -> None:
    a = Pose2D(1.0, -2.0, 2.5)
    b = Pose2D(0.3, 0.4, -1.0)
    # compose: rotate b by 2.5 rad and shift by a.
    c = compose(a, b)
    assert c.x_m == pytest.approx(1.0 + 0.3 * math.cos(2.5) - 0.4 * math.sin(2.5))
    back = relative(a, c)
    assert (back.x_m, back.y_m, back.theta_rad) == pytest.approx((0.3, 0.4, -1.0))


def test_the_drivers_classification_picks_the_stop() -> None:
    from amr_hil.loop import board_error_stop

    tripped = int(Status.POSITION_ERROR | Status.MOTOR_OFF)
    err = reading_fault(EncoderReading(0, 0, 0, 0, tripped, 0), SETTINGS)
    assert err is not None and board_error_stop(err).reason is StopReason.BOARD_ERROR
    assert "right wheel" in str(err) and "position-error limit" in str(err)
    watchdog = reading_fault(EncoderReading(0, 0, 0, 0, 0, 0x01), SETTINGS)
    assert watchdog is not None and board_error_stop(watchdog).reason is StopReason.WATCHDOG
    # The simulator flag alone is not a fault.
    assert reading_fault(EncoderReading(0, 0, 0, 0, 0, 0x04), SETTINGS) is None


@pytest.mark.slow  # the whole 3.2 path
def test_missed_cycles_keep_the_command_and_lose_no_odometry() -> None:
    board = FakeBoardPort(CONFIG)
    board.missed_s = (5.0, 5.08)  # 8 cycles of a lossy link, shorter than board.link_loss_s
    result, log = _run(board)
    assert result.stop.reason is StopReason.PATH_COMPLETE and result.motors_off
    assert board.calls.count("missed") == 8
    missed = [m for m in log.topic(topics.LOOP_TIMING) if m.get("missed")]
    first = missed[0]["t"]  # run time 0 is one period after the board's time 0
    assert [round(m["t"], 2) for m in missed] == [round(first + 0.01 * i, 2) for i in range(8)]
    assert result.timing.missed_exchanges == 8
    assert 0.08 <= result.timing.worst_gap_s <= 0.09 + 1e-9
    # No reading, no odometry step, no controller step: those cycles log none of them.
    encoder_t = [round(m["t"], 2) for m in log.topic(topics.WHEELS_ENCODER)]
    assert not set(encoder_t) & {round(m["t"], 2) for m in missed}
    controller_t = {round(m["t"], 2) for m in log.topic(topics.CONTROLLER)}
    assert not controller_t & {round(m["t"], 2) for m in missed}
    # The first good reading after the gap carries the whole motion: odometry is exact.
    assert result.truth_pose is not None
    odo, truth = result.odom_pose, result.truth_pose
    assert math.hypot(odo.x_m - truth.x_m, odo.y_m - truth.y_m) < 1e-3


@pytest.mark.slow  # the whole 3.2 path
def test_completes_the_path_then_motor_off() -> None:
    board = FakeBoardPort(CONFIG)
    result, log = _run(board)
    assert result.stop.reason is StopReason.PATH_COMPLETE
    assert result.path_complete and result.motors_off
    assert result.targets_reached == 6
    assert board.calls[-1] == "motor_off"
    last = load_path(PATH_3_2).motions[-1]
    assert result.truth_pose is not None
    err = math.hypot(result.truth_pose.x_m - last.x_m, result.truth_pose.y_m - last.y_m)
    assert err < 0.02
    # Ideal wheels: odometry equals truth to the count quantisation, counters wrapped on the way.
    odo, truth = result.odom_pose, result.truth_pose
    assert math.hypot(odo.x_m - truth.x_m, odo.y_m - truth.y_m) < 1e-3
    counts = [m["left_counts"] for m in log.topic(topics.WHEELS_ENCODER)]
    assert min(counts) < 0 < max(counts)
    events = [m["event"] for m in log.topic(topics.EVENTS)]
    assert events[0] == "start" and events[-1] == "end"
    # The start event holds the initial reading, as /wheels/encoder logs counts (forward +).
    start = log.topic(topics.EVENTS)[0]
    assert (start["left_counts"], start["right_counts"]) == (
        wrap_i32(LEFT * board.start_counts),
        wrap_i32(RIGHT * board.start_counts),
    )
    reached = [m["target"] for m in log.topic(topics.EVENTS) if m["event"] == "motion_reached"]
    assert reached == [1, 2, 3, 4, 5, 6]


def test_one_exchange_per_cycle_with_one_period_of_command_latency() -> None:
    board = FakeBoardPort(CONFIG)
    _, log = _run(board, duration_s=1.0)
    controller = log.topic(topics.CONTROLLER)
    sent = log.topic(topics.WHEELS_COMMAND)
    cycles = log.topic(topics.LOOP_TIMING)
    assert board.calls.count("cycle") == len(cycles) == len(sent)
    # Cycle k sends what cycle k-1 computed; v of the command = controller v one period earlier.
    for k in range(1, len(controller)):
        v_sent = 0.5 * (sent[k]["v_left_mps"] + sent[k]["v_right_mps"])
        assert v_sent == pytest.approx(controller[k - 1]["v"], abs=1e-12)
    assert sent[0]["v_left_mps"] == 0.0
    # Absolute deadlines on the virtual clock: every period exactly 10 ms, no miss.
    assert all(m["period_s"] == pytest.approx(0.01) for m in cycles)
    assert not any(m["deadline_miss"] for m in cycles)
    assert [m["cycle"] for m in cycles] == list(range(len(cycles)))


def test_duration_ends_the_run_with_a_ramp_within_the_acceleration_limit() -> None:
    board = FakeBoardPort(CONFIG)
    result, _ = _run(board, duration_s=1.0)
    assert result.targets_reached == 0  # still on the way to motion 1 at 1 s
    assert result.stop.reason is StopReason.DURATION
    assert result.stop.reason.exit_status != 0
    assert "not completed within --duration 1" in result.stop.message
    assert not result.path_complete and result.motors_off
    assert board.calls[-1] == "motor_off"
    # Every command step, the ramp included, within the commanded acceleration (lookahead:
    # (1 - accel_headroom) x wheel_accel_max) * period (+ rounding).
    step_max = CONFIG.limits.command_accel_mps2 * 0.01 + 1e-9
    for a, b in zip(board.commands, board.commands[1:], strict=False):
        assert abs(b.left_mps - a.left_mps) <= step_max
        assert abs(b.right_mps - a.right_mps) <= step_max
    assert board.commands[-1] == WheelSpeeds(0.0, 0.0)
    assert max(abs(c.left_mps) for c in board.commands) > 0.1


def test_a_stop_request_ramps_down_and_reports_its_reason() -> None:
    board = FakeBoardPort(CONFIG)
    request = StopRequest()

    original = board.cycle

    def cycle(left: float, right: float, **kwargs: Any) -> EncoderReading:
        if board.t_s >= 5.0:
            request.request(StopReason.INTERRUPTED, "interrupted (Ctrl-C)")
        return original(left, right, **kwargs)

    board.cycle = cycle  # type: ignore[method-assign]
    result, _ = _run(board, stop_request=request)
    assert result.stop.reason is StopReason.INTERRUPTED
    assert result.stop.reason.exit_status == 130
    assert 5.0 <= result.t_s < 5.0 + 0.5 / 2.0 + 0.2
    assert board.commands[-1] == WheelSpeeds(0.0, 0.0)
    assert board.calls[-1] == "motor_off"


def test_link_fault_stops_at_once_and_names_the_watchdog() -> None:
    board = FakeBoardPort(CONFIG)
    board.link_fault_at_s = 3.0
    result, log = _run(board)
    assert result.stop.reason is StopReason.LINK_FAULT
    assert "watchdog" in result.stop.message and "fake: no reply" in result.stop.message
    assert not result.motors_off
    assert "motor_off" not in board.calls
    # Run time 0 is the first deadline, one period after the board's time 0. The end event
    # carries the fault's message, so the log says what happened (issue 12 item 6).
    end = log.topic(topics.EVENTS)[-1]
    assert end == {
        "t": pytest.approx(2.99),
        "event": "end",
        "reason": "link_fault",
        "detail": result.stop.message,
    }


def test_position_error_uses_the_chips_stop_then_motor_off() -> None:
    board = FakeBoardPort(CONFIG)
    board.status_at_s = 4.0
    result, _ = _run(board)
    assert result.stop.reason is StopReason.BOARD_ERROR
    assert "left wheel" in result.stop.message
    tail = board.calls[board.calls.index("stop_smoothly") :]
    assert tail[-1] == "motor_off" and "read_encoders" in tail


def test_a_board_that_refuses_the_fault_stop_still_gets_motor_off_and_says_so() -> None:
    board = FakeBoardPort(CONFIG)
    board.status_at_s = 4.0

    def refuse() -> None:
        board.calls.append("stop_smoothly")
        raise BoardError("fake: chip command error on LTRJ", status=0x02, axis=0)

    board.stop_smoothly = refuse  # type: ignore[method-assign]
    result, _ = _run(board)
    assert result.stop.reason is StopReason.BOARD_ERROR
    assert "refused the smooth stop (fake: chip command error" in result.stop.message
    assert "link" not in result.stop.message and result.motors_off
    assert board.calls[-2:] == ["stop_smoothly", "motor_off"]


def test_unexpected_reset_is_reported() -> None:
    board = FakeBoardPort(CONFIG)
    board.flags_at_s = 1.0
    result, _ = _run(board)
    assert result.stop.reason is StopReason.BOARD_RESET
    assert "reset" in result.stop.message


def test_an_exception_in_the_cycle_stops_the_wheels_and_is_reported() -> None:
    board = FakeBoardPort(CONFIG)
    path = load_path(PATH_3_2)
    inner = MotionController(path, CONFIG)

    class Failing:
        def step(self, t_s: float, pose: Pose2D, dt_s: float) -> Any:
            if t_s >= 2.0:
                raise ZeroDivisionError("boom")
            return inner.step(t_s, pose, dt_s)

    result, _ = _run(board, controller=Failing(), truth_every=0)
    assert result.stop.reason is StopReason.EXCEPTION
    assert "ZeroDivisionError: boom" in result.stop.message
    assert "test_loop.py" in result.stop.message  # where it happened
    tail = board.calls[board.calls.index("stop_smoothly") :]
    assert tail[-1] == "motor_off"
    assert board.command == WheelSpeeds(0.0, 0.0) or board.stopping


def test_a_failing_log_ramps_down_and_says_so() -> None:
    from amr_hil.log import LogError

    board = FakeBoardPort(CONFIG)

    class Broken(ListLog):
        def write(self, topic: str, log_time_ns: int, message: Any) -> None:
            if log_time_ns - self.origins[0] > 1_000_000_000:
                raise LogError("log x.mcap: writer failed (disk full)")
            super().write(topic, log_time_ns, message)

    result, _ = _run(board, log=Broken(), truth_every=0)
    assert result.stop.reason is StopReason.EXCEPTION
    assert "disk full" in result.stop.message
    assert board.commands[-1] == WheelSpeeds(0.0, 0.0) and board.calls[-1] == "motor_off"


def test_signal_stop_turns_the_first_signal_into_a_request_and_the_second_into_an_abort() -> None:
    import os
    import signal

    from amr_hil.safety import SignalStop

    request = StopRequest()
    previous = signal.getsignal(signal.SIGTERM)
    with SignalStop(request):
        os.kill(os.getpid(), signal.SIGTERM)
        assert request.stop is not None
        assert request.stop.reason is StopReason.TERMINATED
        with pytest.raises(KeyboardInterrupt):
            os.kill(os.getpid(), signal.SIGINT)
        assert request.stop.reason is StopReason.TERMINATED  # the first reason is kept
    assert signal.getsignal(signal.SIGTERM) is previous


def test_a_stop_request_never_blocks_even_while_another_is_being_recorded() -> None:
    # A signal handler calls request(); one arriving while the main thread is inside request()
    # must not wait for the lock that thread holds (it would wait for itself forever).
    request = StopRequest()
    assert request._lock.acquire()
    try:
        done = threading.Event()
        caller = threading.Thread(
            target=lambda: (request.request(StopReason.TERMINATED, "SIGTERM"), done.set())
        )
        caller.start()
        assert done.wait(2.0), "request() blocked on a held lock"
        caller.join()
    finally:
        request._lock.release()
    request.request(StopReason.INTERRUPTED, "Ctrl-C")
    assert request.stop == Stop(StopReason.INTERRUPTED, "Ctrl-C")


def test_a_log_failing_with_os_error_ramps_down_like_any_failing_log() -> None:
    # The unthreaded writer (lockstep runs) raises the file's own OSError when the disk is full.
    import errno

    board = FakeBoardPort(CONFIG)

    class Full(ListLog):
        def write(self, topic: str, log_time_ns: int, message: Any) -> None:
            if log_time_ns - self.origins[0] > 2_000_000_000:
                raise OSError(errno.ENOSPC, "No space left on device")
            super().write(topic, log_time_ns, message)

    result, _ = _run(board, log=Full(), truth_every=0)
    assert result.stop.reason is StopReason.EXCEPTION
    assert "the run log failed" in result.stop.message and "No space left" in result.stop.message
    assert result.motors_off and board.calls[-1] == "motor_off"
    assert "stop_smoothly" not in board.calls  # the loop's own ramp, not the fault path
    step_max = CONFIG.limits.wheel_accel_max * 0.01 + 1e-9
    for a, b in zip(board.commands, board.commands[1:], strict=False):
        assert abs(b.left_mps - a.left_mps) <= step_max
    assert board.commands[-1] == WheelSpeeds(0.0, 0.0)
    assert max(abs(c.left_mps) for c in board.commands) > 0.1


def test_an_encoder_jump_is_no_motion_and_ends_the_run_as_a_board_fault() -> None:
    # A counter that leaps (re-homed, glitched) without a flag: not a metre of travel in 10 ms.
    import dataclasses
    import itertools

    class Jumping(FakeBoardPort):
        def _reading(self) -> EncoderReading:
            reading = super()._reading()
            if self.t_s >= 2.0:
                jumped = wrap_i32(reading.left_counts - 10**6)
                return dataclasses.replace(reading, left_counts=jumped)
            return reading

    board = Jumping(CONFIG)
    result, log = _run(board)
    assert result.stop.reason is StopReason.BOARD_ERROR
    assert "left encoder jumped -100" in result.stop.message
    assert result.motors_off and board.calls[-1] == "motor_off"
    assert result.truth_pose is not None
    odo, truth = result.odom_pose, result.truth_pose  # less the one cycle the jump hid
    assert math.hypot(odo.x_m - truth.x_m, odo.y_m - truth.y_m) < 0.01
    assert abs(odo.theta_rad - truth.theta_rad) < 0.01
    odom = [_xy(m) for m in log.topic(topics.ODOM)]
    assert max(math.dist(a, b) for a, b in itertools.pairwise(odom)) < 0.01


def _xy(message: dict[str, Any]) -> tuple[float, float]:
    position = message["pose"]["position"]
    return position["x"], position["y"]


@pytest.mark.slow
def test_a_board_reset_mid_run_re_homes_the_counters_without_moving_odometry() -> None:
    # The real firmware on the lockstep board: BOARD_RESET re-homes both chips mid-run.
    from amr_hil_drivers.board import Board
    from amr_hil_drivers.clock import LockstepLinkClock
    from amr_hil_firmware_sim.lockstep import LockstepBoard

    path = load_path(PATH_3_2)
    with LockstepBoard(emulator_settings(CONFIG)).register("test-loop-reset") as lockstep:
        url = "amrsim://test-loop-reset"
        link_clock = LockstepLinkClock(lockstep.clock)
        with Board.open_serial(url, board_settings(CONFIG), clock=link_clock) as board:
            board.configure()
            done: list[bool] = []

            def progress(p: Any) -> None:
                if p.t_s > 3.0 and not done:
                    done.append(True)
                    board.reset()

            result = ControlLoop(
                board=board,
                controller=MotionController(path, CONFIG),
                clock=lockstep.clock,
                log=ListLog(),
                config=CONFIG,
                path=path,
                options=LoopOptions.from_config(CONFIG, truth_every=1),
                progress=progress,
            ).run()
    assert result.stop.reason is StopReason.BOARD_RESET
    assert result.motors_off
    assert result.truth_pose is not None
    odo, truth = result.odom_pose, result.truth_pose
    assert math.hypot(odo.x_m - truth.x_m, odo.y_m - truth.y_m) < 0.01
    assert abs(math.remainder(odo.theta_rad - truth.theta_rad, 2 * math.pi)) < 0.01


def test_signals_after_the_abort_are_ignored_while_the_exit_stops_the_motors() -> None:
    import os
    import signal

    from amr_hil.safety import SignalStop

    with SignalStop(StopRequest()):
        os.kill(os.getpid(), signal.SIGINT)
        with pytest.raises(KeyboardInterrupt):
            os.kill(os.getpid(), signal.SIGINT)
        os.kill(os.getpid(), signal.SIGINT)  # the exit path's stop is not interrupted
        os.kill(os.getpid(), signal.SIGTERM)


def test_a_link_lost_at_the_first_reading_is_a_link_fault_not_an_internal_error() -> None:
    board = FakeBoardPort(CONFIG)

    def no_reply() -> EncoderReading:
        raise LinkTimeout("fake: no reply")

    board.read_encoders = no_reply  # type: ignore[method-assign]
    result, _ = _run(board)
    assert result.stop.reason is StopReason.LINK_FAULT
    assert result.stop.reason.exit_status == 3
    assert result.stop.message.count("fake: no reply") == 1
    assert board.calls == []  # nothing more is sent: the board's watchdog stops the wheels


@pytest.mark.slow
def test_a_link_lost_at_the_final_motor_off_is_no_clean_exit() -> None:
    board = FakeBoardPort(CONFIG)

    def no_reply() -> None:
        raise LinkTimeout("fake: no reply")

    board.motor_off = no_reply  # type: ignore[method-assign]
    result, _ = _run(board)
    assert result.path_complete and not result.motors_off
    assert result.stop.reason is StopReason.LINK_FAULT and result.stop.reason.exit_status == 3
    assert result.stop.message.startswith("path complete; then link to the board lost")


def test_log_times_are_the_wall_clock_of_the_first_deadline_plus_the_run_clock() -> None:
    """Every record's log time is the origin given to the log plus its run time ``t``; the
    origin is the Unix time at the first deadline (one period after the start here, on the
    virtual clock), and /path carries the motions once, at run time 0."""
    log = ListLog()
    wall_at_start_ns = 1_760_000_000_000_000_000
    path = load_path(PATH_3_2)
    board = FakeBoardPort(CONFIG)
    loop = ControlLoop(
        board=board,
        controller=MotionController(path, CONFIG),
        clock=board.clock,
        log=log,
        config=CONFIG,
        path=path,
        options=LoopOptions.from_config(CONFIG, truth_every=1, duration_s=1.0),
        unix_ns=lambda: wall_at_start_ns,
    )
    loop.run()
    assert log.origins == [wall_at_start_ns + 10_000_000]  # run time 0 = first deadline
    origin = log.origins[0]
    timed = [(topic, t_ns, m) for topic, t_ns, m in log.records if "t" in m]
    assert len(timed) > 500
    for _, t_ns, m in timed:
        assert t_ns == origin + round(m["t"] * 1e9)
    for topic in (topics.ODOM, topics.TRUTH):
        for _, t_ns, m in (r for r in log.records if r[0] == topic):
            assert m["timestamp"] == {"sec": t_ns // 10**9, "nsec": t_ns % 10**9}
    (path_record,) = [r for r in log.records if r[0] == topics.PATH]
    assert path_record[1] == origin
    poses = path_record[2]["poses"]
    assert [(p["position"]["x"], p["position"]["y"]) for p in poses] == [
        (m.x_m, m.y_m) for m in path.motions
    ]
