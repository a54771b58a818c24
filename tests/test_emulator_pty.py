"""The emulated board in real time behind a real pty (firmware_sim/pty_server.py), driven by the
project's own driver (amr_hil_drivers.board.Board) exactly as a real board on /dev/ttyUSB0 would
be."""

from __future__ import annotations

import os
import signal
import subprocess
import time
from collections.abc import Iterator

import pytest
import serial
from helpers.firmwares import with_firmware
from helpers.paths import AMR_HIL, ROOT

from amr_hil.config import BoardConfig, Config
from amr_hil.settings import board_settings, emulator_settings, wheel_units
from amr_hil_drivers.board import Board, CycleReply
from amr_hil_drivers.codes import BoardFlag, BoardOp, Result
from amr_hil_drivers.errors import BoardError
from amr_hil_drivers.framing import SYNC, Frame, FrameDecoder, encode_frame
from amr_hil_drivers.lm629 import (
    Command,
    Filter,
    Status,
    encode_lfil,
    encode_ltrj,
    velocity_trajectory,
)
from amr_hil_drivers.messages import (
    CycleRequest,
    EncodersReply,
    ErrorReply,
    PingReply,
    PingRequest,
    ReadEncodersRequest,
    decode_reply,
    encode_request,
)
from amr_hil_firmware_sim.pty_server import (
    CATCH_UP_FIRST,
    RealTimeBoard,
    open_raw_pty,
    serve_step,
    serving_in_thread,
)

pytestmark = pytest.mark.realtime

# The real-time emulator shares two cores with the test: a scheduler stall longer than the
# default 0.2 s watchdog would stop the wheels, and one longer than the default reply timeouts
# would lose the link, in a test that is about neither.
STALL_TOLERANT = Config(board=BoardConfig(watchdog_s=1.0, link_loss_s=0.8, reply_timeout_s=0.2))


@pytest.fixture
def pty_board(firmware: str) -> Iterator[str]:
    """The board (each firmware) served on a pty from a thread; yields the slave path."""
    settings = emulator_settings(with_firmware(Config(), firmware))
    with serving_in_thread(RealTimeBoard(settings)) as path:
        yield path


def _run(board: Board, left: float, right: float, duration_s: float) -> list[CycleReply]:
    replies = []
    deadline = time.monotonic()
    end = deadline + duration_s
    while deadline < end:
        replies.append(board.cycle(left, right))
        deadline += 0.01
        time.sleep(max(0.0, deadline - time.monotonic()))
    return replies


def test_cli_prints_the_pty_path_first_and_exits_0_on_sigterm(firmware: str) -> None:
    command = [*AMR_HIL, "emulate", "--pty", "--set", f"emulator.firmware={firmware}"]
    proc = subprocess.Popen(command, cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                            text=True)
    try:
        assert proc.stdout is not None
        path = proc.stdout.readline().strip()
        assert path.startswith("/dev/pts/")
        with Board.open_serial(path, board_settings(Config())) as board:
            assert board.ping().simulator
        proc.send_signal(signal.SIGTERM)
        assert proc.wait(10) == 0
        assert proc.stderr is not None
        stderr = proc.stderr.read()
        assert "Traceback" not in stderr and f"{firmware} firmware on {path}" in stderr
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()


def test_cli_survives_a_burst_of_signals_and_exits_0() -> None:
    # A second SIGTERM arriving inside the first one's handler once deadlocked the emulator
    # (threading.Event.set takes a lock): a host's parent-death signal plus its own SIGTERM.
    proc = subprocess.Popen([*AMR_HIL, "emulate", "--pty"], cwd=ROOT, stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True)
    try:
        assert proc.stdout is not None
        assert proc.stdout.readline().startswith("/dev/pts/")
        for _ in range(200):
            proc.send_signal(signal.SIGTERM)
        assert proc.wait(10) == 0
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()


def test_cli_exits_0_on_sigint_and_rejects_bad_config_in_one_line() -> None:
    proc = subprocess.Popen([*AMR_HIL, "emulate", "--slcan"], cwd=ROOT, stdout=subprocess.PIPE,
                            text=True)
    try:
        assert proc.stdout is not None
        assert proc.stdout.readline().startswith("/dev/pts/")
        proc.send_signal(signal.SIGINT)
        assert proc.wait(10) == 0
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    bad = subprocess.run([*AMR_HIL, "emulate", "--pty", "--set", "board.watchdog_s=-1"],
                         cwd=ROOT, capture_output=True, text=True, timeout=20)
    assert bad.returncode == 2
    assert bad.stderr.count("\n") == 1 and "board.watchdog_s" in bad.stderr


def test_velocity_step_through_the_pty(pty_board: str) -> None:
    config = STALL_TOLERANT
    units = wheel_units(config)
    with Board.open_serial(pty_board, board_settings(config)) as board:
        board.configure()
        replies = _run(board, 0.3, 0.3, 0.8)
        assert board.truth() is not None
    velocity = units.velocity_word(0.3) / 65536  # 4.889 counts/sample
    first, last = replies[0], replies[-1]
    late = [r for r in replies if r.board_time_us - first.board_time_us > 400_000]
    samples = (last.board_time_us - late[0].board_time_us) / 256.0
    assert (last.left_counts - late[0].left_counts) / samples == pytest.approx(velocity, rel=5e-3)
    # The ramp: 0.15 s at 2 m/s^2, so 50 ms in the wheel has covered well under half speed.
    early = next(r for r in replies if r.board_time_us - first.board_time_us > 50_000)
    t_samples = (early.board_time_us - first.board_time_us) / 256.0
    assert early.left_counts - first.left_counts < 0.5 * velocity * t_samples


def test_watchdog_over_the_pty_stops_the_wheels(pty_board: str) -> None:
    config = Config(board=BoardConfig(watchdog_s=0.3))
    with Board.open_serial(pty_board, board_settings(config)) as board:
        board.configure()
        _run(board, 0.3, 0.3, 0.3)
        time.sleep(0.75)  # 0.3 s watchdog + 0.15 s smooth stop + margin
        first = board.read_encoders()
        later = first
        give_up = time.monotonic() + 5.0  # a reply after a stall holds the time of its backlog
        while later.board_time_us - first.board_time_us < 190_000 and time.monotonic() < give_up:
            time.sleep(0.05)
            later = board.read_encoders()
        assert first.board_flags & BoardFlag.WATCHDOG_EXPIRED
        assert first.left_status & Status.MOTOR_OFF and first.right_status & Status.MOTOR_OFF
        assert abs(later.left_counts - first.left_counts) <= 2
        assert later.board_time_us - first.board_time_us >= 190_000


def test_malformed_frames_get_documented_replies_and_the_board_keeps_serving(
    pty_board: str,
) -> None:
    port = serial.Serial(pty_board, timeout=0.05)
    decoder = FrameDecoder()

    def exchange(data: bytes, expect: int) -> list[Frame]:
        port.write(data)
        frames: list[Frame] = []
        deadline = time.monotonic() + 2.0
        while len(frames) < expect and time.monotonic() < deadline:
            frames += decoder.feed(port.read(64), time.monotonic())
        time.sleep(0.05)
        frames += decoder.feed(port.read(port.in_waiting), time.monotonic())
        return frames

    bad_crc = bytearray(encode_request(PingRequest(), 11))
    bad_crc[-2] ^= 0xFF
    cases = [
        (bytes(bad_crc), 11, Result.BAD_CRC),
        (bytes([SYNC, 99, 12, 0, 1]), 12, Result.BAD_LENGTH),
        (encode_frame(Frame(13, 0, int(BoardOp.PING), b"\x01\x02")), 13, Result.BAD_LENGTH),
        (encode_frame(Frame(14, 0, 0x42)), 14, Result.UNKNOWN),
        (encode_frame(Frame(15, 2, 0x10)), 15, Result.UNKNOWN),
    ]
    try:
        for data, seq, result in cases:
            (reply,) = exchange(data, 1)
            assert reply.seq == seq and decode_reply(reply) == ErrorReply(int(result))
        assert exchange(bytes(range(0x00, 0xA0)) + b"\xff" * 50, 1) == []  # garbage: no reply
        time.sleep(0.05)  # let a partial frame in the garbage time out
        (ping,) = exchange(encode_request(PingRequest(), 16), 1)
        assert ping.seq == 16 and isinstance(decode_reply(ping), PingReply)
    finally:
        port.close()
    with Board.open_serial(pty_board, board_settings(STALL_TOLERANT)) as board:
        status = board.status()
        assert status.crc_errors >= 1 and status.frames_received >= 4


def test_a_reset_mid_run_is_visible_through_the_pty(pty_board: str) -> None:
    with Board.open_serial(pty_board, board_settings(STALL_TOLERANT)) as board:
        board.configure()
        assert _run(board, 0.3, 0.3, 0.3)[-1].left_counts > 500
        board.reset()
        reading = board.read_encoders()
        assert reading.board_flags & BoardFlag.RESET and reading.left_status & Status.MOTOR_OFF
        with pytest.raises(BoardError, match="reset"):
            board.cycle(0.3, 0.3)


def test_reset_re_homes_both_chips_through_the_pty(pty_board: str) -> None:
    """RESET makes the current position home (DS "RESET"): a wheel at rest reads 0 after it.

    The wheel is stopped first; a coasting wheel would keep counting for as long as the
    host takes to ask, which depends on the machine's load, not on the chip."""
    with Board.open_serial(pty_board, board_settings(STALL_TOLERANT)) as board:
        board.configure()
        _run(board, 0.3, 0.3, 0.3)
        board.stop_smoothly()
        assert board.wait_stopped(5.0)
        at_rest = board.read_encoders()
        assert abs(at_rest.left_counts) > 500 and abs(at_rest.right_counts) > 500
        board.reset()
        reading = board.read_encoders()
        assert reading.board_flags & BoardFlag.RESET
        assert abs(reading.left_counts) <= 2 and abs(reading.right_counts) <= 2


def test_clients_can_close_and_reopen_the_port(pty_board: str) -> None:
    for _ in range(3):
        with Board.open_serial(pty_board, board_settings(STALL_TOLERANT)) as board:
            assert board.ping().simulator


def test_sample_clock_stays_locked_to_the_monotonic_clock() -> None:
    """Jittery iterations over 15 s of fake wall time: the world has run exactly
    floor(elapsed / T) samples at every step, so nothing accumulates (no drift)."""
    fake = [1000.0]
    board = RealTimeBoard(emulator_settings(Config()), monotonic=lambda: fake[0])
    period = board.sample_period_s
    steps = [0.0013, 0.0007, 0.00025, 0.0102, 0.0001, 0.0031]
    for k in range(6000):
        fake[0] += steps[k % len(steps)]
        board.catch_up()
        elapsed = fake[0] - 1000.0
        assert board.world.samples == board.samples_done == int(elapsed / period)
    assert elapsed > 15.0


def test_frames_waiting_after_a_stall_restart_the_watchdog_before_it_is_checked(
    firmware: str,
) -> None:
    """A server stalled longer than the watchdog reads the commands the host sent in time (they
    wait in the pty) before it looks at the watchdog: no false expiry; silence still expires."""
    fake = [100.0]
    settings = emulator_settings(with_firmware(Config(board=BoardConfig(watchdog_s=0.1)), firmware))
    board = RealTimeBoard(settings, monotonic=lambda: fake[0])
    pty = open_raw_pty()
    decoder = FrameDecoder()

    def cycle_reply(seq: int) -> EncodersReply:
        for frame in decoder.feed(os.read(pty.slave_fd, 4096), 0.0):
            reply = decode_reply(frame)
            assert isinstance(reply, EncodersReply) and frame.seq == seq
            return reply
        raise AssertionError("no reply")

    try:
        os.write(pty.slave_fd, encode_request(CycleRequest(0, 0), 1))  # arms the watchdog
        assert serve_step(board, pty.master_fd, board.receive)
        cycle_reply(1)
        os.write(pty.slave_fd, encode_request(CycleRequest(0, 0), 2))  # sent in time
        fake[0] += 0.35  # ... but the server only runs again 0.35 s later
        assert serve_step(board, pty.master_fd, board.receive)
        reply = cycle_reply(2)
        assert not reply.flags & BoardFlag.WATCHDOG_EXPIRED
        assert board.firmware.watchdog_trips == 0
        assert board.samples_done == board.samples_due(board.elapsed_s())  # caught up after it
        fake[0] += 0.35  # nothing sent this time: it expires
        serve_step(board, pty.master_fd, board.receive)
        assert board.firmware.watchdog_trips == 1
    finally:
        pty.close()


@pytest.mark.parametrize("stall_s", [0.05, 0.2])
def test_a_backlog_runs_before_the_reply_unless_it_is_long(firmware: str, stall_s: float) -> None:
    """A frame waiting after a stall: up to CATCH_UP_FIRST samples (100 ms) of backlog are run
    first, so the reply's positions belong to its board time (the request's); a longer backlog
    is run right after the reply, which holds the positions of the last sample run. Either way
    the sample clock ends locked to wall time."""
    fake = [100.0]
    settings = emulator_settings(with_firmware(Config(), firmware))
    board = RealTimeBoard(settings, monotonic=lambda: fake[0])
    world = board.world
    lm = Config().lm629
    lfil = encode_lfil(Filter(lm.derivative_interval, kp=lm.kp, ki=lm.ki, kd=lm.kd, il=lm.il))
    for chip in world.chips:  # axis 0 turning at 3 counts/sample, so positions tell samples apart
        chip.command(Command.LFIL, lfil)
        chip.command(Command.UDF)
        chip.command(Command.LTRJ, encode_ltrj(velocity_trajectory(3 * 65536, 6554)))
        chip.command(Command.STT)
    seen: list[int] = []  # axis 0 position after each run of samples
    run = world.advance

    def advance(n: int) -> None:
        run(n)
        seen.append(world.chips[0].position)

    world.advance = advance  # type: ignore[method-assign]
    pty = open_raw_pty()
    try:
        fake[0] += 0.3
        assert serve_step(board, pty.master_fd, board.receive)
        before = world.chips[0].position
        os.write(pty.slave_fd, encode_request(ReadEncodersRequest(), 1))
        fake[0] += stall_s
        request_s = board.elapsed_s()
        seen.clear()
        assert serve_step(board, pty.master_fd, board.receive)
        (frame,) = FrameDecoder().feed(os.read(pty.slave_fd, 4096), 0.0)
        reply = decode_reply(frame)
        assert isinstance(reply, EncodersReply)
        assert reply.board_time_us == round(request_s * 1e6)
        assert len(seen) == 1 and seen[0] > before + 100  # one catch-up run: the whole backlog
        expected = seen[0] if stall_s <= CATCH_UP_FIRST * board.sample_period_s else before
        assert reply.position0_counts == expected
        assert board.samples_done == board.samples_due(board.elapsed_s())
    finally:
        pty.close()
