"""The lockstep board (firmware_sim/lockstep.py) through the project's own driver, over the
``amrsim://`` pyserial URL handler and the ``amrsim`` python-can interface, on a virtual clock."""

from __future__ import annotations

import itertools
import math
from collections.abc import Iterator

import can
import pytest
import serial
from helpers.firmwares import FIRMWARES, with_firmware

from amr_hil.config import BoardConfig, Config, EmulatorConfig
from amr_hil.settings import board_settings, emulator_settings, wheel_units
from amr_hil_drivers.board import Board, CycleReply
from amr_hil_drivers.can_mapping import can_frames, can_id
from amr_hil_drivers.clock import LockstepLinkClock
from amr_hil_drivers.codes import BoardFlag
from amr_hil_drivers.errors import BoardError, DriverError, PortOpenError
from amr_hil_drivers.framing import SYNC, FrameDecoder
from amr_hil_drivers.lm629 import Status
from amr_hil_drivers.messages import (
    PingReply,
    PingRequest,
    decode_reply,
    encode_request,
    request_frame,
)
from amr_hil_firmware_sim.lockstep import LockstepBoard, LockstepError

_names = itertools.count()
LOOP_S = 0.01
CONFIG = Config()


@pytest.fixture
def lockstep(firmware: str) -> Iterator[LockstepBoard]:
    """A registered lockstep board running each firmware."""
    settings = emulator_settings(with_firmware(CONFIG, firmware))
    with LockstepBoard(settings).register(f"test{next(_names)}") as board:
        yield board


def _run(board: Board, clock_board: LockstepBoard, left: float, right: float, until_s: float
         ) -> list[CycleReply]:
    """The loop's shape: CYCLE, then sleep to the next 10 ms deadline on the virtual clock."""
    clock = clock_board.clock
    replies = []
    t = clock.now_s()
    while t < until_s:
        replies.append(board.cycle(left, right))
        t += LOOP_S
        clock.sleep_until(t)
    return replies


def _link_clock(board: LockstepBoard) -> LockstepLinkClock:
    """Reply deadlines on the virtual clock: on wall time a loaded machine would time a reply
    out and retry, and the retry would change the bytes' timeline (as in ``amr-hil run``)."""
    return LockstepLinkClock(board.clock)


def _counts_per_sample(a: CycleReply, b: CycleReply, side: str) -> float:
    samples = (b.board_time_us - a.board_time_us) / 256.0  # T = 2048 / 8 MHz = 256 us
    counts = getattr(b, f"{side}_counts") - getattr(a, f"{side}_counts")
    return counts / samples


def test_velocity_step_ramps_at_the_acceleration_and_settles(lockstep: LockstepBoard) -> None:
    config = CONFIG
    units = wheel_units(config)
    url, clock = f"amrsim://{lockstep.name}", _link_clock(lockstep)
    with Board.open_serial(url, board_settings(config), clock=clock) as board:
        board.configure()
        start = lockstep.clock.now_s()
        replies = _run(board, lockstep, 0.3, 0.3, start + 1.0)
    velocity = units.velocity_word(0.3) / 65536  # 4.889 counts/sample
    # configure() loads the commanded acceleration, (1 - 0.25) x 2.0 = 1.5 m/s^2 (lookahead).
    accel = units.acceleration_word(config.limits.command_accel_mps2) / 65536  # 0.00626
    ramp_samples = velocity / accel  # 781 samples = 0.2 s
    # During the ramp the speed grows by accel per sample: compare two windows 40 ms apart.
    v1 = _counts_per_sample(replies[3], replies[5], "left")  # around 40 ms
    v2 = _counts_per_sample(replies[7], replies[9], "left")  # around 80 ms
    slope = (v2 - v1) / ((replies[8].board_time_us - replies[4].board_time_us) / 256.0)
    assert slope == pytest.approx(accel, rel=0.15)
    assert v2 < 0.8 * velocity
    assert 256e-6 * ramp_samples < 0.21
    # Settled: the mean over the last 0.6 s is the commanded counts/sample (right wheel
    # mirrored: wheels.right_sign = -1 counts backwards).
    assert _counts_per_sample(replies[40], replies[-1], "left") == pytest.approx(velocity, 2e-3)
    assert _counts_per_sample(replies[40], replies[-1], "right") == pytest.approx(-velocity, 2e-3)


@pytest.mark.parametrize("firmware", FIRMWARES)
def test_same_commands_give_bit_identical_readings(firmware: str) -> None:
    def run(name: str) -> list[CycleReply]:
        settings = emulator_settings(with_firmware(Config(), firmware))
        with LockstepBoard(settings).register(name) as lb, Board.open_serial(
            f"amrsim://{name}", board_settings(CONFIG), clock=_link_clock(lb)
        ) as board:
            board.configure()
            t0 = lb.clock.now_s()
            return _run(board, lb, 0.4, 0.1, t0 + 0.3) + _run(board, lb, -0.2, 0.5, t0 + 0.6)

    first, second = run("det-a"), run("det-b")
    assert first == second
    assert first[-1].left_counts != 0


def test_a_stalled_wheel_trips_lpes_and_the_motor_turns_off(firmware: str) -> None:
    config = Config(emulator=EmulatorConfig(wheel_load=5.0, firmware=firmware))  # >> Kt V / R
    with LockstepBoard(emulator_settings(config)).register("stall") as lb, Board.open_serial(
        "amrsim://stall", board_settings(config), clock=_link_clock(lb)
    ) as board:
        board.configure()
        with pytest.raises(BoardError) as caught:
            _run(board, lb, 0.3, 0.3, lb.clock.now_s() + 2.0)
        status = caught.value.status
        assert status is not None
        assert status & Status.POSITION_ERROR and status & Status.MOTOR_OFF
        assert "position-error" in str(caught.value)
        # The trip happened: desired ran ahead of a wheel that did not move.
        reading = board.read_encoders()
        assert abs(reading.left_counts) < 50 and lb.clock.now_s() < 1.0


def test_watchdog_stops_the_wheels_when_the_host_goes_quiet(lockstep: LockstepBoard) -> None:
    url, clock = f"amrsim://{lockstep.name}", _link_clock(lockstep)
    with Board.open_serial(url, board_settings(CONFIG), clock=clock) as board:
        board.configure()
        moving = _run(board, lockstep, 0.3, 0.3, lockstep.clock.now_s() + 0.3)
        assert moving[-1].left_counts > 1000
        quiet_from = lockstep.clock.now_s()
        # watchdog 0.2 s, then the stop from 0.3 m/s at the loaded acceleration (1.5 m/s^2:
        # 0.2 s), then motor off
        stop_s = 0.3 / CONFIG.limits.command_accel_mps2
        lockstep.clock.sleep_until(quiet_from + 0.2 + stop_s + 0.05)
        first = board.read_encoders()
        lockstep.clock.sleep_until(quiet_from + 1.0)
        later = board.read_encoders()
        assert first.board_flags & BoardFlag.WATCHDOG_EXPIRED
        assert first.left_status & Status.MOTOR_OFF and first.right_status & Status.MOTOR_OFF
        assert abs(later.left_counts - first.left_counts) <= 2
        assert abs(later.right_counts - first.right_counts) <= 2
        with pytest.raises(BoardError, match="watchdog expired"):
            board.cycle(0.3, 0.3)


def test_a_reset_mid_run_is_visible_to_the_host(lockstep: LockstepBoard) -> None:
    url, clock = f"amrsim://{lockstep.name}", _link_clock(lockstep)
    with Board.open_serial(url, board_settings(CONFIG), clock=clock) as board:
        board.configure()
        before = _run(board, lockstep, 0.3, 0.3, lockstep.clock.now_s() + 0.3)[-1]
        assert before.left_counts > 1000
        board.reset()
        reading = board.read_encoders()
        assert reading.board_flags & BoardFlag.RESET
        assert reading.left_status & Status.MOTOR_OFF
        assert abs(reading.left_counts) < 50  # the chips re-homed at the reset
        with pytest.raises(BoardError, match="reset"):
            board.cycle(0.3, 0.3)
        board.configure()
        assert board.cycle(0.0, 0.0).board_flags == int(BoardFlag.SIMULATOR)


def test_link_delay_is_the_bytes_time_on_the_wire(firmware: str) -> None:
    config = with_firmware(Config(board=BoardConfig(baudrate=115_200)), firmware)
    with LockstepBoard(emulator_settings(config)).register("delay") as lb:
        port = serial.serial_for_url("amrsim://delay", timeout=0.05)
        port.write(encode_request(PingRequest(), 1))  # 7 bytes
        request_s = 7 * 10 / 115_200
        reply_s = 12 * 10 / 115_200  # PING reply: 7 bytes framing + RESULT + 4
        lb.clock.sleep_until(request_s + reply_s * 0.99)
        assert port.in_waiting == 0  # still on the wire
        reply = port.read(64)  # waits for it: the virtual clock moves to its last bit
        assert lb.clock.now_s() == pytest.approx(request_s + reply_s, abs=1e-12)
        (frame,) = FrameDecoder().feed(reply)
        assert isinstance(decode_reply(frame), PingReply)
        port.close()


def test_without_link_delay_replies_are_immediate(firmware: str) -> None:
    config = Config(emulator=EmulatorConfig(model_link_delay=False, firmware=firmware))
    with LockstepBoard(emulator_settings(config)).register("nodelay") as lb:
        port = serial.serial_for_url("amrsim://nodelay", timeout=0.05)
        port.write(encode_request(PingRequest(), 1))
        assert port.in_waiting == 12
        assert lb.clock.now_s() == 0.0
        port.close()


def test_reading_with_nothing_on_the_way_does_not_move_the_clock(lockstep: LockstepBoard) -> None:
    port = serial.serial_for_url(f"amrsim://{lockstep.name}", timeout=0.5)
    port.write(b"\x00garbage")  # no frame: nothing will be answered
    assert port.read(10) == b""
    assert lockstep.clock.now_s() == pytest.approx(8 * 10 / 1e6)  # only the request's wire time
    port.close()


def test_the_same_board_over_the_amrsim_can_interface(lockstep: LockstepBoard) -> None:
    with Board.open_can(
        "amrsim", lockstep.name or "", board_settings(CONFIG), clock=_link_clock(lockstep)
    ) as board:
        info = board.ping()
        assert info.simulator
        board.configure()
        replies = _run(board, lockstep, 0.3, 0.3, lockstep.clock.now_s() + 0.5)
    units = wheel_units(CONFIG)
    assert _counts_per_sample(replies[30], replies[-1], "left") == pytest.approx(
        units.velocity_word(0.3) / 65536, rel=3e-3
    )


def test_can_frames_take_their_bit_time(lockstep: LockstepBoard) -> None:
    bus = can.Bus(interface="amrsim", channel=lockstep.name)
    try:
        (piece,) = can_frames(request_frame(PingRequest(), 1))
        bus.send(can.Message(arbitration_id=piece.arbitration_id, data=piece.data,
                             is_extended_id=False))
        msg = bus.recv(timeout=0.1)
        assert msg is not None and msg.arbitration_id == can_id(0x80, 0x01)
        # Request: 47 + 8 * 1 bits; reply (header + RESULT + 4 bytes): 47 + 8 * 6 bits, at 1 Mbit/s.
        assert lockstep.clock.now_s() == pytest.approx((55 + 95) * 1e-6, abs=1e-12)
        assert bus.recv(timeout=0.1) is None
    finally:
        bus.shutdown()


def test_unknown_names_are_one_clear_error() -> None:
    with pytest.raises(PortOpenError, match="no lockstep board registered as 'nobody'"):
        Board.open_serial("amrsim://nobody", board_settings(Config()))
    with pytest.raises(PortOpenError, match="nobody"):
        Board.open_can("amrsim", "nobody", board_settings(Config()))
    with pytest.raises(serial.SerialException):
        serial.serial_for_url("amrsim://")


def test_a_name_is_registered_once(lockstep: LockstepBoard) -> None:
    with pytest.raises(LockstepError):
        LockstepBoard(emulator_settings(Config())).register(lockstep.name or "")
    assert LockstepBoard.lookup(lockstep.name or "") is lockstep
    lockstep.unregister()
    with pytest.raises(DriverError):
        LockstepBoard.lookup("nobody")


def test_a_frame_behind_a_stale_partial_is_answered_when_the_partial_times_out(
    lockstep: LockstepBoard,
) -> None:
    """SYNC + LEN 20 of a frame that never completes, then a PING (7 bytes) inside its length:
    the decoder finds the PING once the partial frame is abandoned (frame timeout 20 ms)."""
    port = serial.serial_for_url(f"amrsim://{lockstep.name}", timeout=0)
    port.write(bytes([SYNC, 20]) + encode_request(PingRequest(), 33))
    lockstep.clock.sleep_until(0.01)
    assert port.in_waiting == 0
    lockstep.clock.sleep_until(0.05)  # the tick at 0.05 s abandons the partial, answers PING
    port.timeout = 0.01
    (frame,) = FrameDecoder().feed(port.read(64))  # waits the reply's wire time
    assert frame.seq == 33 and isinstance(decode_reply(frame), PingReply)
    port.close()


def test_a_board_has_one_name_and_the_name_is_free_after_close() -> None:
    board = LockstepBoard(emulator_settings(Config())).register("one-name")
    with pytest.raises(LockstepError, match="already registered as 'one-name'"):
        board.register("other-name")
    board.unregister()
    with pytest.raises(LockstepError):
        LockstepBoard.lookup("other-name")
    with LockstepBoard(emulator_settings(Config())).register("one-name") as again:
        assert LockstepBoard.lookup("one-name") is again


@pytest.mark.parametrize("name", ["x y", "x#y", "x:y", "", 5])
def test_a_name_that_is_no_url_netloc_is_refused(name: object) -> None:
    with pytest.raises(LockstepError, match="use letters, digits"):
        LockstepBoard(emulator_settings(Config())).register(name)  # type: ignore[arg-type]


def test_the_clock_refuses_a_non_finite_time(lockstep: LockstepBoard) -> None:
    lockstep.clock.sleep_until(0.01)
    for t in (math.nan, math.inf):
        with pytest.raises(ValueError, match="finite"):
            lockstep.clock.advance_to(t)
        with pytest.raises(LockstepError, match="finite"):
            lockstep.advance_to(t)
    assert lockstep.clock.now_s() == 0.01
    lockstep.clock.advance_to(0.005)  # never backwards
    assert lockstep.clock.now_s() == 0.01


def test_a_port_or_bus_on_a_closed_board_fails_like_a_closed_one() -> None:
    with LockstepBoard(emulator_settings(Config())).register("closing") as lb:
        port = serial.serial_for_url("amrsim://closing", timeout=0.05)
        bus = can.Bus(interface="amrsim", channel="closing")
    try:
        assert not lb.registered
        with pytest.raises(serial.SerialException, match="closed"):
            port.write(encode_request(PingRequest(), 1))
        with pytest.raises(serial.SerialException, match="closed"):
            port.read(1)
        with pytest.raises(can.CanOperationError, match="closed"):
            bus.send(can.Message(arbitration_id=0x101, data=b"\x01", is_extended_id=False))
    finally:
        port.close()
        bus.shutdown()


def test_the_amrsim_bus_refuses_io_after_shutdown(lockstep: LockstepBoard) -> None:
    bus = can.Bus(interface="amrsim", channel=lockstep.name)
    bus.shutdown()
    with pytest.raises(can.CanOperationError, match="shut down"):
        bus.send(can.Message(arbitration_id=0x101, data=b"\x01", is_extended_id=False))
    with pytest.raises(can.CanOperationError, match="shut down"):
        bus.recv(0.1)
    bus.shutdown()  # twice is fine, as on python-can's own buses


@pytest.mark.parametrize("bitrate", [0, -1, math.nan, True, 1e6])
def test_a_bad_can_bitrate_is_one_clear_error(bitrate: object) -> None:
    # NaN passed the old `<= 0` check and made every CAN frame time NaN.
    with pytest.raises(LockstepError, match="can_bitrate must be a positive integer"):
        LockstepBoard(emulator_settings(Config()), can_bitrate=bitrate)  # type: ignore[arg-type]


@pytest.mark.parametrize("overrides", [[], ["board.watchdog_decel=4"]])
def test_the_watchdog_stops_the_wheels_within_the_stated_time_and_distance(
    overrides: list[str],
) -> None:
    # amr_hil.config.watchdog_stop_bound is what the run prints and docs/bringup.md states; by
    # default the chips brake at the commanded acceleration, 1.5 m/s^2.
    from amr_hil.config import load_config, watchdog_stop_bound

    config = load_config(None, overrides)
    decel = config.watchdog_decel_mps2
    bound_s, bound_m = watchdog_stop_bound(config)
    top = config.limits.wheel_speed_max
    with LockstepBoard(emulator_settings(config)).register(f"test{next(_names)}") as lockstep:
        url = f"amrsim://{lockstep.name}"
        board = Board.open_serial(url, board_settings(config), clock=_link_clock(lockstep))
        with board:
            board.configure()
            _run(board, lockstep, top, top, 1.5)
            last = board.cycle(top, top)  # the host dies after this CYCLE
            last_s, start = last.board_time_us * 1e-6, lockstep.world.truth_pose()
            track = []
            while lockstep.clock.now_s() < last_s + 2.0:  # nobody talks to the board
                lockstep.clock.advance_to(lockstep.clock.now_s() + 1e-3)
                pose = lockstep.world.truth_pose()
                track.append((lockstep.clock.now_s() - last_s, pose.x_m - start.x_m))
            assert lockstep.firmware.watchdog_trips == 1
    final_m = track[-1][1]
    stopped_s = max(t for t, x in track if abs(final_m - x) > 1e-4)  # within 0.1 mm from then on
    ideal_s = config.board.watchdog_s + top / decel
    ideal_m = top * config.board.watchdog_s + top * top / (2 * decel)
    print(f"stopped {stopped_s:.3f} s / {final_m:.4f} m; stated {bound_s:.3f} s / {bound_m:.4f} m")
    # The ideal profile: its last 0.1 mm take 10-12 ms (at 1.5-4 m/s^2), and the wheel lags it.
    assert ideal_s - 0.02 <= stopped_s <= bound_s
    assert 0.99 * ideal_m <= final_m <= bound_m
