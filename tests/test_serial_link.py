"""SerialLink over real ptys and loop://: requests, retries, CRC errors, stale replies, faults.

The board side here is ``FakeFirmware`` (tests/helpers), a small responder built on the protocol
codec, run behind the master end of a real pty (``PtyResponder``). It is not the emulator: it
exists to inject faults (silence, corrupted or late replies).
"""

from __future__ import annotations

import contextlib
import os
import select
import threading
import time
import tty
from collections.abc import Iterator

import pytest
import serial
from helpers import PATIENT_S, TIMEOUT_S, FakeFirmware, PtyResponder
from hypothesis import given, settings
from hypothesis import strategies as st

from amr_hil.config import BoardConfig, Config
from amr_hil.settings import emulator_settings
from amr_hil_drivers.codes import PingFlag, Result
from amr_hil_drivers.errors import LinkFault, LinkTimeout, PortOpenError, ProtocolError
from amr_hil_drivers.framing import SYNC, Frame, FrameDecoder, encode_frame
from amr_hil_drivers.lm629 import Command, Status
from amr_hil_drivers.messages import (
    AckReply,
    BoardStatusReply,
    BoardStatusRequest,
    ChipReply,
    ChipRequest,
    CycleRequest,
    EncodersReply,
    ErrorReply,
    PingReply,
    PingRequest,
    ReadEncodersRequest,
    SetWatchdogRequest,
    encode_request,
    reply_frame,
)
from amr_hil_drivers.serial_link import Link, SerialLink
from amr_hil_firmware_sim.firmware import BoardFirmware
from amr_hil_firmware_sim.pty_server import RealTimeBoard, serving_in_thread
from amr_hil_firmware_sim.world import EmulatedWorld


@pytest.fixture
def pty_board() -> Iterator[PtyResponder]:
    responder = PtyResponder(FakeFirmware())
    yield responder
    responder.close()


@pytest.fixture
def link(pty_board: PtyResponder) -> Iterator[SerialLink]:
    with SerialLink.open(pty_board.path, reply_timeout_s=PATIENT_S, retries=2) as lnk:
        yield lnk


def test_ping_over_pty_counts_frames_bytes_and_round_trip(link: SerialLink) -> None:
    reply = link.request(PingRequest())
    assert reply == PingReply(1, 0, 3, int(PingFlag.SIMULATOR))
    stats = link.stats
    assert (stats.requests, stats.frames_sent, stats.frames_received) == (1, 1, 1)
    assert stats.bytes_sent == len(encode_request(PingRequest(), 1)) == 7
    assert stats.bytes_received == 7 + 5  # RESULT + 4 data bytes
    assert stats.retries == stats.timeouts == stats.crc_errors == 0
    assert stats.rtt_count == 1
    assert stats.rtt_min_s == stats.rtt_max_s == stats.rtt_last_s == stats.rtt_mean_s
    assert 0 < stats.rtt_last_s < PATIENT_S


def test_control_characters_pass_the_pty_unchanged(
    link: SerialLink, pty_board: PtyResponder
) -> None:
    # CR, LF, XON, XOFF, ^C, ^D, DEL would be translated or eaten by a cooked tty.
    nasty = bytes.fromhex("0d0a 1113 0304 7f0d")
    lfil = bytes.fromhex("0007") + nasty[:6]  # control word: ki, kd, il loaded
    assert isinstance(link.request(ChipRequest(0, Command.LFIL, lfil)), ChipReply)
    assert pty_board.board.requests[-1] == ChipRequest(0, Command.LFIL, lfil)
    pty_board.board.positions[1] = int.from_bytes(nasty[:4], "big", signed=True)
    reply = link.request(ChipRequest(1, Command.RDRP))
    assert reply == ChipReply(nasty[:4])


def test_sequence_numbers_advance_per_request(link: SerialLink, pty_board: PtyResponder) -> None:
    for _ in range(3):
        link.request(ReadEncodersRequest())
    assert [f.seq for f in pty_board.board.frames] == [1, 2, 3]
    assert link.stats.rtt_count == 3


def test_silent_board_gives_link_timeout_after_retries_plus_one(
    link: SerialLink, pty_board: PtyResponder
) -> None:
    pty_board.board.silent = True
    link.reply_timeout_s = TIMEOUT_S
    start = time.monotonic()
    with pytest.raises(LinkTimeout) as info:
        link.request(CycleRequest(65536, -65536))
    elapsed = time.monotonic() - start
    assert len(pty_board.board.frames) == 3  # retries=2 -> 3 attempts
    assert [f.seq for f in pty_board.board.frames] == [1, 2, 3]  # a fresh SEQ per attempt
    stats = link.stats
    assert (stats.retries, stats.timeouts, stats.frames_sent) == (2, 3, 3)
    message = str(info.value)
    assert pty_board.path in message and "CYCLE" in message and "3 attempt" in message
    assert isinstance(info.value, TimeoutError)
    assert 3 * TIMEOUT_S <= elapsed < 3 * TIMEOUT_S + 0.5


def test_corrupted_reply_is_counted_and_retried(link: SerialLink, pty_board: PtyResponder) -> None:
    pty_board.board.corrupt = 1
    reply = link.request(ReadEncodersRequest())
    assert isinstance(reply, EncodersReply)
    stats = link.stats
    assert stats.crc_errors == 1
    assert stats.retries == 1
    assert stats.timeouts == 0  # retried at once on the damaged frame, not after the timeout
    assert len(pty_board.board.frames) == 2


def test_board_reporting_bad_crc_is_counted_and_retried(
    link: SerialLink, pty_board: PtyResponder
) -> None:
    pty_board.board.bad_crc_replies = 2
    assert isinstance(link.request(PingRequest()), PingReply)
    assert link.stats.board_crc_errors == 2
    assert link.stats.retries == 2


def test_late_reply_is_stale_and_skipped(link: SerialLink, pty_board: PtyResponder) -> None:
    pty_board.board.late = 1  # the reply to attempt 1 comes just before the reply to attempt 2
    link.reply_timeout_s = 0.1
    reply = link.request(PingRequest())
    assert isinstance(reply, PingReply)
    stats = link.stats
    assert stats.stale_replies >= 1
    assert stats.timeouts >= 1 and stats.retries >= 1


def test_a_duplicated_reply_is_counted_not_dropped_silently(
    link: SerialLink, pty_board: PtyResponder
) -> None:
    pty_board.board.duplicate = 2  # the line repeats the next two replies
    assert isinstance(link.request(PingRequest()), PingReply)
    assert isinstance(link.request(ReadEncodersRequest()), EncodersReply)
    assert isinstance(link.request(PingRequest()), PingReply)
    stats = link.stats
    assert stats.duplicate_replies == 2
    assert stats.stale_replies == 0 and stats.retries == 0


def test_garbage_before_replies_is_counted(link: SerialLink, pty_board: PtyResponder) -> None:
    pty_board.board.garbage = b"\x00\xa5\xff\x13"  # includes a SYNC with an oversized LEN
    assert isinstance(link.request(PingRequest()), PingReply)
    assert link.stats.garbage_bytes == 4


def test_reply_with_our_seq_but_other_op_is_a_protocol_error(
    link: SerialLink, pty_board: PtyResponder
) -> None:
    pty_board.board.wrong_op = True
    with pytest.raises(ProtocolError, match="does not answer PING"):
        link.request(PingRequest())


def test_board_error_result_is_returned_as_error_reply(
    link: SerialLink, pty_board: PtyResponder
) -> None:
    pty_board.board.chip_errors = {int(Command.LTRJ)}
    reply = link.request(ChipRequest(1, Command.LTRJ, b"\x01\x00"))
    assert reply == ErrorReply(Result.CHIP_COMMAND_ERROR, 0x84 | Status.COMMAND_ERROR)


def test_closed_master_is_a_link_fault(pty_board: PtyResponder) -> None:
    with SerialLink.open(pty_board.path, reply_timeout_s=PATIENT_S, retries=1) as lnk:
        assert isinstance(lnk.request(PingRequest()), PingReply)
        pty_board.close_master()
        with pytest.raises(LinkFault) as info:
            lnk.request(PingRequest())
    message = str(info.value)
    assert pty_board.path in message
    assert "closed" in message or "EIO" in message


def test_peer_closing_while_waiting_for_a_reply_is_a_link_fault(pty_board: PtyResponder) -> None:
    pty_board.board.silent = True
    with SerialLink.open(pty_board.path, reply_timeout_s=0.5, retries=0) as lnk:
        timer = threading.Timer(0.05, pty_board.close_master)
        timer.start()
        start = time.monotonic()
        with pytest.raises(LinkFault, match="read failed") as info:
            lnk.request(PingRequest())
        timer.join()
    assert time.monotonic() - start < 0.4  # the fault ends the wait, not the timeout
    assert "closed" in str(info.value) or "EIO" in str(info.value)


def test_request_on_closed_link_is_a_link_fault(link: SerialLink) -> None:
    link.close()
    with pytest.raises(LinkFault, match="closed"):
        link.request(PingRequest())


def test_missing_port_is_port_open_error_naming_it() -> None:
    with pytest.raises(PortOpenError, match="/dev/ttyNOPE") as info:
        SerialLink.open("/dev/ttyNOPE")
    assert "no such port" in str(info.value)


def test_busy_port_is_port_open_error(pty_board: PtyResponder) -> None:
    with (
        SerialLink.open(pty_board.path, reply_timeout_s=TIMEOUT_S),
        pytest.raises(PortOpenError, match="busy") as info,
    ):
        SerialLink.open(pty_board.path)
    assert pty_board.path in str(info.value)


@pytest.mark.parametrize(
    ("url", "words"),
    [("/dev/null", "not a serial port"), ("amrsim://nobody", "lockstep board")],
)
def test_port_that_is_no_serial_port_is_named_for_what_it_is(url: str, words: str) -> None:
    with pytest.raises(PortOpenError) as info:
        SerialLink.open(url)
    message = str(info.value)
    assert url in message and words in message and "\n" not in message


def test_bad_url_is_port_open_error() -> None:
    with pytest.raises(PortOpenError, match="nosuchscheme://x"):
        SerialLink.open("nosuchscheme://x")


def test_loop_url_frames_survive_pyserial_in_chunks() -> None:
    port = serial.serial_for_url("loop://", timeout=0.01)
    frames = [encode_request(CycleRequest(i * 65536, -i), i) for i in range(1, 6)]
    decoder = FrameDecoder()  # no timestamps: a slow test machine must not expire frames
    got: list[Frame] = []
    for data in frames:
        port.write(data[:3])
        got += decoder.feed(port.read(64))
        port.write(data[3:])
        got += decoder.feed(port.read(64))
    port.close()
    assert [encode_frame(f) for f in got] == frames


def test_loop_url_own_request_echo_is_not_a_reply() -> None:
    with SerialLink.open("loop://", reply_timeout_s=TIMEOUT_S, retries=1) as lnk:
        with pytest.raises(LinkTimeout, match="loop://"):
            lnk.request(PingRequest())
        stats = lnk.stats
    assert stats.unexpected_frames == 2  # each attempt's request came back on the loop
    assert stats.frames_received == 2 and stats.timeouts == 2


@contextlib.contextmanager
def _emulator_flipping(index: int, mask: int) -> Iterator[SerialLink]:
    """The real emulated board on a pty, whose first request arrives with byte ``index`` ^ mask."""
    board = RealTimeBoard(emulator_settings(Config(board=BoardConfig(watchdog_s=5.0))))
    flipped = threading.Event()

    def feed(data: bytes, now_s: float) -> bytes:
        if not flipped.is_set() and len(data) > index:
            flipped.set()
            damaged = bytearray(data)
            damaged[index] ^= mask
            data = bytes(damaged)
        return board.receive(data, now_s)

    with (
        serving_in_thread(board, feed) as path,
        SerialLink.open(path, reply_timeout_s=PATIENT_S, retries=2) as lnk,
    ):
        yield lnk
    assert flipped.is_set()


@pytest.mark.parametrize(
    ("index", "mask", "board_crc_errors"),
    [(4, 0x02, 1), (3, 0x01, 1), (3, 0x02, 1), (1, 0x80, 0), (1, 0x40, 0)],
    ids=["OP-01-to-03", "ADDR-0-to-1", "ADDR-0-to-2", "LEN-0-to-128", "LEN-0-to-64"],
)
def test_one_flipped_request_header_bit_is_retried(
    index: int, mask: int, board_crc_errors: int
) -> None:
    """A bit flip in OP or ADDR is answered 0x01 with the damaged header echoed, one in LEN (above
    64) 0x02 (docs/protocol.md section 5): line noise the host must retry, not a protocol error."""
    with _emulator_flipping(index, mask) as lnk:
        reply = lnk.request(PingRequest())
        assert isinstance(reply, PingReply)
        assert lnk.stats.retries == 1
        assert lnk.stats.board_crc_errors == board_crc_errors


class _BadLengthBoard(FakeFirmware):
    """Answers every request 0x02, as a firmware of another protocol version would."""

    def handle(self, frame: Frame) -> list[Frame]:
        self.frames.append(frame)
        return [reply_frame(frame, ErrorReply(Result.BAD_LENGTH))]


def test_bad_length_on_every_attempt_is_the_boards_answer() -> None:
    """A request the board answers 0x02 on every attempt is returned (host and firmware
    disagree, docs/protocol.md section 5), not a LinkTimeout; two in a row were taken as that
    answer, which a noisy line (two oversized LENs) also gives."""
    responder = PtyResponder(_BadLengthBoard())
    try:
        with SerialLink.open(responder.path, reply_timeout_s=PATIENT_S, retries=3) as lnk:
            assert lnk.request(PingRequest()) == ErrorReply(Result.BAD_LENGTH)
            assert lnk.stats.retries == 3
        assert len(responder.board.frames) == 4
    finally:
        responder.close()


def test_damaged_reply_is_retried_at_once_not_after_the_timeout(
    pty_board: PtyResponder,
) -> None:
    """docs/protocol.md section 9: a CRC error while waiting fails the attempt and the host
    retries at once; waiting out reply_timeout_s (here 2 s) cost a loop 5 cycles at 50 ms."""
    with SerialLink.open(pty_board.path, reply_timeout_s=2.0, retries=1) as lnk:
        pty_board.board.corrupt = 1
        start = time.monotonic()
        assert isinstance(lnk.request(ReadEncodersRequest()), EncodersReply)
        elapsed = time.monotonic() - start
    assert lnk.stats.crc_errors == 1 and lnk.stats.retries == 1
    assert elapsed < 1.0


class _FaultyWire(Link):
    """The Link logic in front of the real firmware over an in-memory wire on a virtual clock,
    with one fault per attempt: a request byte flipped or dropped, garbage before it, a reply
    flipped, lost, truncated, duplicated, or held back until after the next attempt's."""

    def __init__(self, faults: list[tuple[str, int, int]]) -> None:
        self.t = 0.0
        super().__init__("wire", reply_timeout_s=0.05, retries=3, clock=lambda: self.t)
        config = Config()
        world = EmulatedWorld(emulator_settings(config))
        self.firmware = BoardFirmware(world, world.settings)
        self.decoder = FrameDecoder()
        self.faults = faults
        self.inbox: list[bytes] = []
        self.held: list[bytes] = []

    def _send(self, frame: Frame) -> None:
        data = bytearray(encode_frame(frame))
        kind, i, v = self.faults.pop(0) if self.faults else ("none", 0, 0)
        self.t += 0.001
        if kind == "request flip":
            data[i % len(data)] ^= v or 1
        elif kind == "request drop":
            del data[i % len(data)]
        elif kind == "garbage":
            data[0:0] = bytes((SYNC, v, i))
        reply = self.firmware.receive(bytes(data), self.t)
        if reply and kind == "reply flip":
            reply = bytes(b ^ (v or 1) if n == i % len(reply) else b for n, b in enumerate(reply))
        elif kind == "reply lost":
            reply = b""
        elif kind == "reply truncated":
            reply = reply[: i % (len(reply) or 1)]
        elif kind == "reply duplicated":
            reply += reply
        elif kind == "reply late":
            self.held.append(reply)
            reply = b""
        if self.held and kind != "reply late":
            self.inbox.append(self.held.pop(0))
        if reply:
            self.inbox.append(reply)

    def _receive(self, deadline_s: float) -> list[Frame]:
        if self.inbox:
            return self.decoder.feed(self.inbox.pop(0), self.t)
        self.t = max(self.t, deadline_s)
        return self.decoder.expire(self.t)

    def _damaged(self) -> int:
        return self.decoder.stats.crc_errors

    def _close(self) -> None:
        """Nothing to release."""


_FAULTS = st.tuples(
    st.sampled_from(
        [
            "none",
            "request flip",
            "request drop",
            "garbage",
            "reply flip",
            "reply lost",
            "reply truncated",
            "reply duplicated",
            "reply late",
        ]
    ),
    st.integers(0, 40),
    st.integers(0, 255),
)


@pytest.mark.slow
@settings(max_examples=300, deadline=None)
@given(st.lists(_FAULTS, max_size=40), st.lists(st.integers(1, 60000), min_size=1, max_size=10))
def test_faulty_wire_never_gives_a_wrong_or_stale_answer(
    faults: list[tuple[str, int, int]], periods: list[int]
) -> None:
    """Each SET_WATCHDOG k is followed by BOARD_STATUS, which must report k: a stale reply
    accepted as the answer would show an earlier period, a damaged header echoed by the board
    used to be a ProtocolError. Allowed failures: LinkTimeout, and 0x02 when the last attempt's
    LEN was the byte damaged (docs/protocol.md section 9)."""
    link = _FaultyWire(faults)
    for period in periods:
        try:
            ack = link.request(SetWatchdogRequest(period))
            status = link.request(BoardStatusRequest())
        except LinkTimeout:
            continue
        if ErrorReply(Result.BAD_LENGTH) in (ack, status):
            continue
        assert ack == AckReply()
        assert isinstance(status, BoardStatusReply) and status.watchdog_ms == period


def test_reply_split_across_reads_survives_a_host_stall_past_the_frame_timeout() -> None:
    """A USB adapter delivers a reply in two chunks; the host reads the first, is held up for
    longer than the 20 ms frame timeout, then finds the rest waiting. The rest arrived in time,
    so the frame is good (docs/protocol.md section 4), not abandoned and retried."""
    board = FakeFirmware()
    master, slave = os.openpty()
    tty.setraw(slave)
    stop = threading.Event()

    def serve() -> None:
        while not stop.is_set():
            if not select.select([master], [], [], 0.01)[0]:
                continue
            reply = board.receive(os.read(master, 4096), time.monotonic())
            os.write(master, reply[:5])
            time.sleep(0.005)
            os.write(master, reply[5:])

    thread = threading.Thread(target=serve, daemon=True)
    thread.start()
    stalled = threading.Event()

    def clock() -> float:
        if lnk.decoder.pending and not stalled.is_set():
            stalled.set()
            time.sleep(0.03)  # the host is descheduled right after reading the first chunk
        return time.monotonic()

    try:
        with SerialLink.open(
            os.ttyname(slave), reply_timeout_s=PATIENT_S, retries=2, clock=clock
        ) as lnk:
            assert isinstance(lnk.request(ReadEncodersRequest()), EncodersReply)
            assert stalled.is_set()
            assert (lnk.stats.retries, lnk.stats.garbage_bytes) == (0, 0)
    finally:
        stop.set()
        thread.join(1.0)
        os.close(master)
        os.close(slave)
