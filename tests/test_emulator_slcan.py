"""The slcan (LAWICEL) front end: the adapter's line protocol, then the board through a real pty
with python-can's own ``slcan`` interface (firmware_sim/slcan_server.py)."""

from __future__ import annotations

import signal
import subprocess
import time
from collections.abc import Iterator

import can
import pytest
from helpers.firmwares import with_firmware
from helpers.paths import AMR_HIL, ROOT

from amr_hil.config import Config
from amr_hil.settings import board_settings, emulator_settings, wheel_units
from amr_hil_drivers.board import Board
from amr_hil_drivers.can_mapping import CanReassembler, can_frames
from amr_hil_drivers.codes import BoardFlag
from amr_hil_drivers.messages import PingReply, PingRequest, decode_reply, request_frame
from amr_hil_firmware_sim.pty_server import RealTimeBoard, serving_in_thread
from amr_hil_firmware_sim.slcan_server import BELL, OK, SlcanAdapter, format_frame

pytestmark = pytest.mark.realtime


class Echo:
    """A CAN node that answers every frame with id + 1 and the data reversed."""

    def __init__(self) -> None:
        self.seen: list[tuple[int, bytes, float]] = []

    def __call__(self, arbitration_id: int, data: bytes, now_s: float) -> list[tuple[int, bytes]]:
        self.seen.append((arbitration_id, data, now_s))
        return [(arbitration_id + 1, data[::-1])]


def test_format_frame_is_lawicel_t() -> None:
    assert format_frame(0x123, bytes([0xDE, 0xAD])) == b"t1232DEAD\r"
    assert format_frame(0x7FF, b"") == b"t7FF0\r"


def test_python_can_open_sequence_and_frames() -> None:
    node = Echo()
    adapter = SlcanAdapter(node)
    # python-can slcanBus(bitrate=500000): C, S6, (empty data-bitrate line), O.
    assert adapter.feed(b"C\rS6\r\rO\r", 0.0) == OK * 4
    assert adapter.is_open and adapter.bitrate == 500_000
    reply = adapter.feed(b"t1012BEEF\r", 1.5)
    assert reply == b"z\r" + b"t1022EFBE\r"
    assert node.seen == [(0x101, bytes([0xBE, 0xEF]), 1.5)]


def test_frames_split_across_reads_are_reassembled() -> None:
    node = Echo()
    adapter = SlcanAdapter(node)
    adapter.feed(b"O\r", 0.0)
    assert adapter.feed(b"t10", 0.0) == b""
    assert adapter.feed(b"11AA\r", 0.0) == b"z\rt1021AA\r"


def test_errors_get_bell_and_the_adapter_keeps_serving() -> None:
    node = Echo()
    adapter = SlcanAdapter(node)
    assert adapter.feed(b"t1011AA\r", 0.0) == BELL  # channel closed
    assert adapter.feed(b"O\r", 0.0) == OK
    assert adapter.feed(b"S6\r", 0.0) == BELL  # bit rate while open
    for bad in (b"t10", b"t1013AA", b"t10G1AA", b"t1019" + b"00" * 9, b"?", b"\xff\xfe"):
        assert adapter.feed(bad + b"\r", 0.0) == BELL, bad
    assert adapter.feed(b"x" * 200 + b"\r", 0.0) == BELL  # overlong line, dropped
    assert node.seen == []
    assert adapter.feed(b"t1010\r", 0.0) == b"z\rt1020\r"
    assert adapter.errors == 9


def test_version_status_and_ignored_frames() -> None:
    node = Echo()
    adapter = SlcanAdapter(node)
    assert adapter.feed(b"V\r", 0.0) == b"V1013\r"
    assert adapter.feed(b"N\r", 0.0) == b"NA123\r"
    assert adapter.feed(b"F\r", 0.0) == b"F00\r"
    adapter.feed(b"O\r", 0.0)
    assert adapter.feed(b"T123456782AABB\r", 0.0) == b"Z\r"
    assert adapter.feed(b"r1010\r", 0.0) == b"z\r"
    assert node.seen == []


@pytest.fixture
def slcan_pty(firmware: str) -> Iterator[str]:
    """The board (each firmware) behind the slcan adapter on a pty, served from a thread;
    yields the path."""
    board = RealTimeBoard(emulator_settings(with_firmware(Config(), firmware)))
    with serving_in_thread(board, SlcanAdapter(board.receive_can).feed) as path:
        yield path


def test_python_can_slcan_talks_to_the_board_unchanged(slcan_pty: str) -> None:
    bus = can.Bus(interface="slcan", channel=slcan_pty, sleep_after_open=0, bitrate=1_000_000)
    try:
        (piece,) = can_frames(request_frame(PingRequest(), 5))
        bus.send(can.Message(arbitration_id=piece.arbitration_id, data=piece.data,
                             is_extended_id=False))
        msg = bus.recv(timeout=2.0)
        assert msg is not None and not msg.is_extended_id
        frame = CanReassembler().feed(msg.arbitration_id, bytes(msg.data))
        assert frame is not None and frame.seq == 5
        assert isinstance(decode_reply(frame), PingReply)
    finally:
        bus.shutdown()


def test_board_over_slcan_velocity_step_and_reset(slcan_pty: str) -> None:
    """Board.open_can("slcan", pty) -> python-can slcan -> adapter -> firmware. The right wheel
    is mirrored (wheels.right_sign = -1): driving it backwards gives positive counts."""
    config = Config()
    units = wheel_units(config)
    replies = []
    with Board.open_can("slcan", slcan_pty, board_settings(config)) as board:
        assert board.ping().simulator
        board.configure()
        deadline = time.monotonic()
        end = deadline + 0.7
        while deadline < end:
            replies.append(board.cycle(0.3, -0.3))
            deadline += 0.01
            time.sleep(max(0.0, deadline - time.monotonic()))
        board.reset()
        reset = board.read_encoders()
    assert reset.board_flags & BoardFlag.RESET
    velocity = units.velocity_word(0.3) / 65536
    late = [r for r in replies if r.board_time_us - replies[0].board_time_us > 350_000]
    samples = (late[-1].board_time_us - late[0].board_time_us) / 256.0
    assert (late[-1].left_counts - late[0].left_counts) / samples == pytest.approx(velocity, 5e-3)
    assert (late[-1].right_counts - late[0].right_counts) / samples == pytest.approx(velocity, 5e-3)


def test_cli_slcan_serves_python_can_and_exits_0_on_sigterm(firmware: str) -> None:
    proc = subprocess.Popen(
        [*AMR_HIL, "emulate", "--slcan", "--set",
         f"emulator.firmware={firmware}"],
        cwd=ROOT,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    try:
        assert proc.stdout is not None
        path = proc.stdout.readline().strip()
        with Board.open_can("slcan", path, board_settings(Config())) as board:
            assert board.ping().simulator
            assert board.read_encoders().board_flags & BoardFlag.SIMULATOR
        proc.send_signal(signal.SIGTERM)
        assert proc.wait(10) == 0
        assert proc.stderr is not None and "Traceback" not in proc.stderr.read()
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
