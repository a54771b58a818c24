"""Board API over a real pty and over virtual CAN, against FakeFirmware (tests/helpers).

``board_env`` yields (Board, FakeFirmware) for each medium; FakeFirmware records every request so
the tests check the exact commands sent. Tests that only need a board (no fault knobs) use
``board_only``, which a fixture can later point at the emulator instead.
"""

from __future__ import annotations

import contextlib
import dataclasses
import itertools
import math
import time
from collections.abc import Iterator

import pytest
from helpers import CanResponder, FakeFirmware, PtyResponder
from helpers.firmwares import with_firmware

from amr_hil.config import (
    BoardConfig,
    Config,
    EmulatorConfig,
    EncoderConfig,
    LimitsConfig,
    Lm629Config,
    MotorConfig,
    RobotConfig,
    WheelsConfig,
)
from amr_hil.settings import board_settings, emulator_settings
from amr_hil_drivers.board import (
    SETTLE_READINGS,
    Board,
    BoardInfo,
    CycleReply,
    EncoderReading,
)
from amr_hil_drivers.codes import BoardFlag, Result
from amr_hil_drivers.errors import (
    BoardError,
    ExchangeMissed,
    LinkFault,
    LinkTimeout,
    PortOpenError,
)
from amr_hil_drivers.lm629 import RDSTAT_OP, Command, Status, encode_rsti
from amr_hil_drivers.messages import (
    ChipRequest,
    ClearFlagsRequest,
    CycleRequest,
    EncodersReply,
    ReadEncodersRequest,
    SetWatchdogRequest,
)

# Every value the hand-computed bytes below depend on is pinned here, not taken from defaults.
FAST = Config(
    robot=dataclasses.replace(RobotConfig(), wheel_radius=0.05),
    limits=dataclasses.replace(LimitsConfig(), wheel_speed_max=0.8, wheel_accel_max=2.0),
    wheels=WheelsConfig(left_axis=0, right_axis=1, left_sign=1, right_sign=-1),
    encoder=EncoderConfig(lines=500),
    motor=dataclasses.replace(MotorConfig(), gear_ratio=10.0),
    lm629=Lm629Config(
        clock_hz=8.0e6,
        kp=40,
        ki=2,
        kd=400,
        il=200,
        derivative_interval=0,
        position_error_limit=2000,
    ),
    board=BoardConfig(watchdog_s=0.2, reply_timeout_s=0.25, retries=1),
)
SWAPPED = dataclasses.replace(
    FAST, wheels=WheelsConfig(left_axis=1, right_axis=0, left_sign=-1, right_sign=1)
)
_channels = itertools.count()


def _open(medium: str, config: Config, fake: FakeFirmware) -> tuple[Board, object]:
    if medium == "serial":
        responder = PtyResponder(fake)
        return Board.open_serial(responder.path, board_settings(config)), responder
    channel = f"amr-hil-board-{next(_channels)}"
    can_responder = CanResponder(fake, channel)
    return Board.open_can("virtual", channel, board_settings(config)), can_responder


@pytest.fixture(params=["serial", "can"])
def medium(request: pytest.FixtureRequest) -> str:
    return request.param


@pytest.fixture
def board_env(medium: str) -> Iterator[tuple[Board, FakeFirmware]]:
    fake = FakeFirmware()
    board, responder = _open(medium, FAST, fake)
    yield board, fake
    board.close()
    responder.close()  # type: ignore[attr-defined]


def _chip_log(fake: FakeFirmware) -> list[tuple[int, int, str]]:
    return [(r.axis, r.op, r.data.hex()) for r in fake.requests if isinstance(r, ChipRequest)]


def test_ping_reports_versions_and_simulator(board_env: tuple[Board, FakeFirmware]) -> None:
    board, _ = board_env
    info = board.ping()
    assert info == BoardInfo(1, 0, 3, True, board.link.name)


def test_configure_sends_the_documented_sequence(board_env: tuple[Board, FakeFirmware]) -> None:
    board, fake = board_env
    board.configure()
    # LFIL: control word = derivative interval 0 << 8 | kp, ki, kd, il loaded (0x000F), then
    # kp 40 = 0x0028, ki 2 = 0x0002, kd 400 = 0x0190, il 200 = 0x00C8 (FAST above).
    lfil = "000f00280002019000c8"
    # LTRJ: velocity mode 0x0800 | forward 0x1000 | velocity loaded 0x0008 | accel loaded 0x0020
    # = 0x1828; accel: the commanded (1 - 0.25) x 2.0 = 1.5 m/s^2 (lookahead mode, the default;
    # scale mode loads wheel_accel_max itself, 547 = 0x223): counts/m = 4*500*10/(2 pi 0.05) =
    # 63661.98; x (256 us)^2 x 65536 x 1.5 = 410.14 -> 410 = 0x19A; velocity 0.
    ltrj = "18280000019a00000000"
    per_axis = [
        (Command.RESET, ""),
        (Command.RSTI, "0000"),
        (Command.PORT8, ""),
        (Command.LFIL, lfil),
        (Command.UDF, ""),
        (Command.LPES, "07d0"),  # 2000 counts
        (Command.LTRJ, ltrj),
        (Command.STT, ""),
    ]
    expected = [(axis, int(op), data) for axis in (0, 1) for op, data in per_axis]
    assert _chip_log(fake) == expected
    assert fake.requests[-2:] == [ClearFlagsRequest(0x03), SetWatchdogRequest(200)]
    assert fake.watchdog_ms == 200
    assert not fake.flags & BoardFlag.RESET


def test_cycle_maps_wheels_to_axes_and_signs(board_env: tuple[Board, FakeFirmware]) -> None:
    board, fake = board_env
    fake.flags = int(BoardFlag.SIMULATOR)
    fake.statuses = [0x00, 0x00]
    reply = board.cycle(0.5, 0.5)
    # 0.5 m/s = 0.5 x 63661.98 counts/m x 256 us = 8.14873 counts/sample; x 65536 = 534035.4
    # Default wheels: left = axis 0 (+1), right = axis 1 (-1, mirror-mounted).
    assert fake.requests[-1] == CycleRequest(534035, -534035)
    assert isinstance(reply, CycleReply)
    assert (reply.left_counts, reply.right_counts) == (8, -9)  # fake: word >> 16 per cycle
    assert reply.board_flags == int(BoardFlag.SIMULATOR)


def test_cycle_with_swapped_axes(medium: str) -> None:
    fake = FakeFirmware()
    fake.flags = 0
    fake.statuses = [0x04, 0x00]
    board, responder = _open(medium, SWAPPED, fake)
    try:
        fake.positions = [1110, 2220]
        reply = board.cycle(0.2, 0.1)
        # left (0.2 m/s = word 213614) is axis 1 with sign -1; right (0.1 = 106807) axis 0, +1
        assert fake.requests[-1] == CycleRequest(106807, -213614)
        assert reply.left_counts == 2220 + (-213614 >> 16)  # axis 1
        assert reply.right_counts == 1110 + (106807 >> 16)  # axis 0
        assert (reply.left_status, reply.right_status) == (0x00, 0x04)
        reading = board.read_encoders()
        assert isinstance(reading, EncoderReading)
        assert (reading.left_counts, reading.right_counts) == (
            reply.left_counts,
            reply.right_counts,
        )
    finally:
        board.close()
        responder.close()  # type: ignore[attr-defined]


@pytest.mark.parametrize(
    ("flags", "statuses", "words"),
    [
        (BoardFlag.WATCHDOG_EXPIRED, (0, 0), ("watchdog", "board.watchdog_s")),
        (BoardFlag.RESET, (0, 0), ("reset", "start again (Board.configure()")),
        (0, (Status.COMMAND_ERROR, 0), ("left wheel (axis 0)", "command error")),
        (0, (0, Status.POSITION_ERROR | Status.MOTOR_OFF), ("right wheel (axis 1)", "motor off")),
    ],
)
def test_cycle_raises_board_error_on_bad_state(
    board_env: tuple[Board, FakeFirmware], flags: int, statuses: tuple[int, int], words: tuple[str]
) -> None:
    board, fake = board_env
    fake.flags = int(flags)
    fake.statuses = list(statuses)
    with pytest.raises(BoardError) as info:
        board.cycle(0.1, 0.1)
    for word in words:
        assert word in str(info.value)


def test_position_error_with_motor_on_is_not_an_error(
    board_env: tuple[Board, FakeFirmware],
) -> None:
    board, fake = board_env
    fake.flags = 0
    fake.statuses = [int(Status.POSITION_ERROR), 0]
    assert board.cycle(0.0, 0.0).left_status == Status.POSITION_ERROR


def test_chip_command_error_is_board_error_with_status(
    board_env: tuple[Board, FakeFirmware],
) -> None:
    board, fake = board_env
    fake.chip_errors = {int(Command.LPES)}
    with pytest.raises(BoardError, match="axis 1 LPES") as info:
        board.chip_command(1, Command.LPES, b"\x00\x10")
    err = info.value
    assert (err.result, err.axis, err.status) == (Result.CHIP_COMMAND_ERROR, 1, 0x86)
    assert "command error" in str(err) and "motor off" in str(err)


def test_chip_command_returns_read_bytes(board_env: tuple[Board, FakeFirmware]) -> None:
    board, fake = board_env
    fake.positions = [-2, 70000]
    assert board.chip_command(0, Command.RDRP) == b"\xff\xff\xff\xfe"
    assert board.chip_command(1, Command.RDRP) == (70000).to_bytes(4, "big")
    assert board.chip_command(1, RDSTAT_OP) == b"\x84"


def test_status_reports_board_and_chip_status(board_env: tuple[Board, FakeFirmware]) -> None:
    board, fake = board_env
    fake.statuses = [0x84, 0x04]
    status = board.status()
    assert status.watchdog_s == pytest.approx(0.2)
    assert status.board_flags == fake.flags
    assert (status.left_status, status.right_status) == (0x84, 0x04)


def test_truth_from_simulator_and_none_from_hardware(medium: str) -> None:
    for simulator, expected in ((True, (1.5, -0.25, 0.785398)), (False, None)):
        fake = FakeFirmware(simulator=simulator)
        board, responder = _open(medium, FAST, fake)
        try:
            pose = board.truth()
            if expected is None:
                assert pose is None
            else:
                assert pose is not None
                assert (pose.x_m, pose.y_m, pose.theta_rad) == pytest.approx(expected)
        finally:
            board.close()
            responder.close()  # type: ignore[attr-defined]


def _stops(fake: FakeFirmware) -> list[tuple[int, int, str]]:
    return [c for c in _chip_log(fake) if c[1] in (Command.LTRJ, Command.STT)]


STOP_SMOOTHLY = "0c00"  # LTRJ control word: stop smoothly 0x0400 | velocity mode 0x0800
MOTOR_OFF = "0900"  # motor off 0x0100 | velocity mode 0x0800
EXIT_SEQUENCE = [
    (0, Command.LTRJ, STOP_SMOOTHLY),
    (0, Command.STT, ""),
    (1, Command.LTRJ, STOP_SMOOTHLY),
    (1, Command.STT, ""),
    (0, Command.LTRJ, MOTOR_OFF),
    (0, Command.STT, ""),
    (1, Command.LTRJ, MOTOR_OFF),
    (1, Command.STT, ""),
]


def test_exit_stops_smoothly_waits_then_motor_off(board_env: tuple[Board, FakeFirmware]) -> None:
    board, fake = board_env
    with board:
        fake.flags = 0
        fake.statuses = [0, 0]
        board.cycle(0.3, 0.3)
    assert _stops(fake) == EXIT_SEQUENCE
    assert any(isinstance(r, ReadEncodersRequest) for r in fake.requests)  # waited for stop
    assert board.link.closed


def test_wait_stopped_ends_on_trajectory_complete_or_board_time(
    board_env: tuple[Board, FakeFirmware],
) -> None:
    board, fake = board_env
    fake.statuses = [int(Status.TRAJECTORY_COMPLETE), int(Status.TRAJECTORY_COMPLETE)]
    seen: list[int] = []
    paced: list[int] = []
    assert board.wait_stopped(1.0, pace=lambda: paced.append(1), on_reading=seen.append)
    polls = sum(isinstance(r, ReadEncodersRequest) for r in fake.requests)
    assert polls == 1 + SETTLE_READINGS  # complete, and still for SETTLE_READINGS readings
    assert len(seen) == len(paced) == polls
    fake.statuses = [int(Status.TRAJECTORY_COMPLETE), 0]
    assert not board.wait_stopped(0.01)  # fake board time: +1 ms per request
    polls = sum(isinstance(r, ReadEncodersRequest) for r in fake.requests) - polls
    assert polls == 12  # first reading, then until more than 10 ms of board time have passed


def test_wait_stopped_waits_for_a_wheel_still_moving(board_env: tuple[Board, FakeFirmware]) -> None:
    board, fake = board_env
    fake.statuses = [int(Status.TRAJECTORY_COMPLETE), int(Status.TRAJECTORY_COMPLETE)]
    seen: list[EncoderReading] = []

    def creep(reading: EncoderReading) -> None:
        seen.append(reading)
        if len(seen) <= 6:  # the wheel still moves 5 counts between the first 7 readings
            fake.positions[0] += 5

    assert board.wait_stopped(1.0, on_reading=creep)
    assert len(seen) == 7 + SETTLE_READINGS  # then SETTLE_READINGS still readings
    assert seen[6].left_counts - seen[0].left_counts == 30


def test_a_long_stop_wait_repeats_the_stop_to_keep_the_watchdog_fed(
    board_env: tuple[Board, FakeFirmware],
) -> None:
    # docs/protocol.md section 8: reads do not feed the watchdog; the host's stop does.
    board, fake = board_env
    fake.statuses = [0, 0]  # not complete: until the stop is repeated (this fake stops at once)
    assert board.wait_stopped(1.0)  # fake board time: +1 ms per request
    polls = [i for i, r in enumerate(fake.requests) if isinstance(r, ReadEncodersRequest)]
    stops = [
        i for i, r in enumerate(fake.requests) if isinstance(r, ChipRequest)
        and r.op == int(Command.STT)
    ]  # fmt: skip
    assert len(stops) == 2  # both axes, once
    assert sum(p < stops[0] for p in polls) == 101  # after 0.1 s (half the watchdog) of polls


def test_exit_after_error_in_body_still_stops_and_reraises(
    board_env: tuple[Board, FakeFirmware],
) -> None:
    board, fake = board_env
    with pytest.raises(ZeroDivisionError), board:
        _ = 1 / 0
    assert _stops(fake) == EXIT_SEQUENCE
    assert board.link.closed


def test_exit_with_silent_board_keeps_original_exception(
    board_env: tuple[Board, FakeFirmware],
) -> None:
    board, fake = board_env
    fake.silent = True
    board.link.reply_timeout_s = 0.03
    start = time.monotonic()
    with pytest.raises(KeyError) as info, board:
        raise KeyError("from the loop")
    assert time.monotonic() - start < 2.0
    notes = getattr(info.value, "__notes__", [])
    assert notes and "while stopping the motors" in notes[0]
    assert board.link.closed


def test_exit_after_link_fault_keeps_original_exception() -> None:
    fake = FakeFirmware()
    responder = PtyResponder(fake)
    board = Board.open_serial(responder.path, board_settings(FAST))
    try:
        with pytest.raises(LinkFault, match="failed") as info, board:
            responder.close_master()
            board.cycle(0.1, 0.1)
        assert "while stopping the motors" in info.value.__notes__[0]
        assert board.link.closed
    finally:
        responder.close()


def test_exit_without_error_reports_a_failed_stop() -> None:
    fake = FakeFirmware()
    responder = PtyResponder(fake)
    board = Board.open_serial(responder.path, board_settings(FAST))
    try:
        with pytest.raises(LinkFault), board:
            responder.close_master()
        assert board.link.closed
    finally:
        responder.close()


def _lose_the_link(board: Board, fake: FakeFirmware) -> None:
    """What the loop does: a cycle times out (LinkTimeout), the loop handles it and returns."""
    fake.silent = True
    with pytest.raises(LinkTimeout):
        board.cycle(0.3, 0.3)
    assert board.link_lost


def test_a_missed_cycle_is_not_a_lost_link_until_link_loss_s(
    board_env: tuple[Board, FakeFirmware],
) -> None:
    board, fake = board_env
    fake.flags, fake.statuses = 0, [0, 0]  # configured, motors on
    board.cycle(0.0, 0.0)
    fake.silent = True
    period_s = 0.03
    start = time.monotonic()
    missed = 0
    with pytest.raises(LinkTimeout, match=r"no valid exchange for 0\.15 s"):
        while True:
            deadline_s = board.link.now_s() + period_s
            with contextlib.suppress(ExchangeMissed):
                board.cycle(0.0, 0.0, deadline_s=deadline_s)
            assert board.link.now_s() <= deadline_s + 0.05  # the deadline bounds the attempts
            assert not board.link_lost
            missed += 1
    elapsed = time.monotonic() - start
    assert board.link_lost
    assert missed >= 3 and FAST.board.link_loss_s <= elapsed < FAST.board.link_loss_s + 0.1
    fake.silent = False
    board.cycle(0.0, 0.0)  # back: the next exchange clears it
    assert not board.link_lost


def test_cycles_answered_only_damaged_lose_the_link_after_link_loss_s(
    board_env: tuple[Board, FakeFirmware],
) -> None:
    # Every CYCLE is answered RESULT 0x01 (it reached the board damaged): the line is alive, so
    # the request-level count keeps starting again, but no command has reached the board since
    # the last good CYCLE, and the board's watchdog would stop the wheels at watchdog_s.
    board, fake = board_env
    fake.flags, fake.statuses = 0, [0, 0]
    board.cycle(0.0, 0.0)
    fake.bad_crc_replies = 10**6
    start_s = board.link.now_s()
    with pytest.raises(LinkTimeout, match=r"no valid CYCLE exchange for 0\.15 s"):
        while True:
            with contextlib.suppress(ExchangeMissed):
                board.cycle(0.0, 0.0, deadline_s=board.link.now_s() + 0.01)
            assert board.link.now_s() - start_s < FAST.board.link_loss_s + 0.05
    assert board.link_lost
    assert FAST.board.link_loss_s <= board.link.now_s() - start_s


def test_a_request_without_deadline_rides_through_more_failures_than_retries(
    board_env: tuple[Board, FakeFirmware],
) -> None:
    board, fake = board_env
    fake.bad_crc_replies = 3 * (FAST.board.retries + 1)  # three rounds of retries
    assert board.ping().protocol_version == 1
    assert board.stats.board_crc_errors == 3 * (FAST.board.retries + 1)
    assert not board.link_lost


@pytest.mark.realtime  # waits out the link loss in wall time
def test_exit_after_a_lost_link_makes_one_short_attempt_and_does_not_raise(
    board_env: tuple[Board, FakeFirmware],
) -> None:
    # FAST: reply_timeout_s 0.25, retries 1. Before, exit spent 2 x 0.25 s on the stop and
    # 2 x 0.25 s on motor off (4 frames), then raised that LinkTimeout from a clean body.
    board, fake = board_env
    with board:
        _lose_the_link(board, fake)
        requests = len(fake.requests)
        start = time.monotonic()
    elapsed = time.monotonic() - start
    assert fake.requests[requests:] == [CycleRequest(0, 0)]  # one frame: both wheels to 0
    assert elapsed < 2 * FAST.board.reply_timeout_s
    assert board.link.closed and board.link.retries == FAST.board.retries


@pytest.mark.realtime  # waits out the link loss in wall time
def test_exit_after_a_lost_link_that_came_back_stops_fully(
    board_env: tuple[Board, FakeFirmware],
) -> None:
    board, fake = board_env
    with board:
        _lose_the_link(board, fake)
        fake.silent = False
        requests = len(fake.requests)
    assert fake.requests[requests] == CycleRequest(0, 0)
    fake.requests[: requests + 1] = []
    assert _stops(fake) == EXIT_SEQUENCE
    assert board.link.closed


@pytest.mark.realtime  # waits out the link loss in wall time
def test_exit_after_a_lost_link_notes_the_attempt_on_the_body_error(
    board_env: tuple[Board, FakeFirmware],
) -> None:
    board, fake = board_env
    with pytest.raises(LinkTimeout, match="no valid reply") as info, board:
        fake.silent = True
        board.cycle(0.3, 0.3)
    notes = getattr(info.value, "__notes__", [])
    assert len(notes) == 1 and "while stopping the motors on exit" in notes[0]
    assert "1 attempt(s)" in notes[0]


@pytest.mark.realtime  # waits out reply timeouts in wall time
def test_exit_with_a_link_dying_during_exit_gives_up_after_one_request(
    board_env: tuple[Board, FakeFirmware],
) -> None:
    # The link looked fine, so the stop is tried until board.link_loss_s has passed without a
    # valid exchange and more than board.retries attempts went unanswered (FAST: a 0.25 s
    # attempt cut at 0.15 s, then one more); the loss is news for the caller and is raised,
    # but motor off is not tried again through the dead link.
    board, fake = board_env
    start = time.monotonic()
    with pytest.raises(LinkTimeout, match=r"no valid exchange for 0\.15 s"), board:
        fake.silent = True
    elapsed = time.monotonic() - start
    stop = ChipRequest(0, int(Command.LTRJ), bytes.fromhex(STOP_SMOOTHLY))
    assert fake.requests == [stop] * (FAST.board.retries + 1)  # every attempt, then no more
    assert FAST.board.link_loss_s + FAST.board.reply_timeout_s <= elapsed < 0.9
    assert board.link.closed


def test_open_serial_missing_port() -> None:
    with pytest.raises(PortOpenError, match="/dev/ttyNOPE"):
        Board.open_serial("/dev/ttyNOPE", board_settings(FAST))


def test_stats_come_from_the_link(board_env: tuple[Board, FakeFirmware]) -> None:
    board, _ = board_env
    board.ping()
    board.read_encoders()
    stats = board.stats
    assert stats.requests == 2 and stats.rtt_count == 2
    assert stats.rtt_max_s is not None and math.isfinite(stats.rtt_max_s)


# --- against the emulator (amr_hil_firmware_sim.lockstep), when it is installed -------------------


@pytest.mark.slow
@pytest.mark.parametrize("medium", ["serial", "can"])
def test_board_drives_the_lockstep_emulator(medium: str, firmware: str) -> None:
    lockstep_mod = pytest.importorskip("amr_hil_firmware_sim.lockstep")
    from amr_hil.clock import Ticker
    from amr_hil_drivers.clock import LockstepLinkClock

    name = f"board-test-{medium}-{next(_channels)}"
    emulator = emulator_settings(with_firmware(FAST, firmware))
    with lockstep_mod.LockstepBoard(emulator).register(name) as lockstep:
        link_clock = LockstepLinkClock(lockstep.clock)
        if medium == "serial":
            board = Board.open_serial(f"amrsim://{name}", board_settings(FAST), clock=link_clock)
        else:
            board = Board.open_can("amrsim", name, board_settings(FAST), clock=link_clock)
        with board:
            assert board.ping().simulator
            board.configure()
            ticker = Ticker(lockstep.clock, 0.01)
            for _ in range(150):  # 1.5 s at 0.3 m/s after a 0.15 s ramp at 2 m/s^2
                ticker.wait()
                reply = board.cycle(0.3, 0.3)
            assert reply.board_flags & BoardFlag.SIMULATOR
            assert reply.left_counts > 0 > reply.right_counts  # right motor mirror-mounted
            pose = board.truth()
            assert pose is not None
            assert pose.x_m == pytest.approx(0.3 * 1.5 - 0.3 * 0.15 / 2, abs=0.03)
            assert abs(pose.y_m) < 0.01
            assert board.stats.retries == 0
        for chip in lockstep.world.chips:
            assert chip.read_status() & Status.MOTOR_OFF  # exit stopped and switched off


def test_cycle_leaves_an_lpes_tripped_axis_off_until_the_host_clears_it(firmware: str) -> None:
    # docs/protocol.md section 7: CYCLE sends no LTRJ / STT to an axis with status bits 5 and 7
    # (LPES trip), whatever velocity it asks for; RSTI with bit 5 clear lets CYCLE restart it.
    from amr_hil_firmware_sim.lockstep import LockstepBoard

    # A 5 N m load stalls both wheels: LPES trips.
    config = Config(emulator=EmulatorConfig(wheel_load=5.0, firmware=firmware))
    tripped = int(Status.POSITION_ERROR | Status.MOTOR_OFF)
    with (
        LockstepBoard(emulator_settings(config)).register("lpes-doc") as lb,
        Board.open_serial("amrsim://lpes-doc", board_settings(config)) as board,
    ):
        board.configure()
        t = lb.clock.now_s()
        with pytest.raises(BoardError, match="position-error"):
            while t < 2.0:
                board.cycle(0.3, 0.3)
                t += 0.01
                lb.clock.sleep_until(t)
        word = board.units.velocity_word(0.3)
        for _ in range(3):  # raw CYCLEs: Board.cycle raises on the trip
            reply = board.link.request(CycleRequest(word, -word))
            assert isinstance(reply, EncodersReply)
            assert reply.status0 & tripped == tripped and reply.status1 & tripped == tripped
            t += 0.01
            lb.clock.sleep_until(t)
        for axis in (0, 1):
            board.chip_command(axis, Command.RSTI, encode_rsti(0))
        reply = board.link.request(CycleRequest(0, 0))
        assert isinstance(reply, EncodersReply)
        assert not (reply.status0 | reply.status1) & tripped  # both motors on again


@pytest.mark.realtime  # waits out REQUEST_PATIENCE x link_loss_s of wall time
def test_a_board_that_only_ever_answers_bad_crc_is_given_up(
    board_env: tuple[Board, FakeFirmware],
) -> None:
    # Each RESULT 0x01 shows the link alive; a request never answered otherwise still ends.
    from amr_hil_drivers.board import REQUEST_PATIENCE

    board, fake = board_env
    fake.bad_crc_replies = 10**9
    start = time.monotonic()
    with pytest.raises(LinkTimeout, match="no usable reply in"):
        board.ping()
    elapsed = time.monotonic() - start
    assert board.link_lost
    patience_s = REQUEST_PATIENCE * FAST.board.link_loss_s
    assert patience_s <= elapsed < patience_s + FAST.board.reply_timeout_s + 0.5
