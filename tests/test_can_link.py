"""CanLink over python-can's own ``virtual`` interface: segmentation, SEQ, retries, faults.

The board side is ``FakeFirmware`` (tests/helpers) behind a second virtual Bus on the same
channel, speaking the CAN mapping of docs/protocol.md through the protocol codec.
"""

from __future__ import annotations

import itertools
import os
import threading
import time
import tty
from collections.abc import Iterator

import can
import pytest
from helpers import PATIENT_S, TIMEOUT_S, CanResponder, FakeFirmware

from amr_hil_drivers.can_link import CanLink
from amr_hil_drivers.can_mapping import CanReassembler, can_frames
from amr_hil_drivers.codes import PingFlag
from amr_hil_drivers.errors import LinkFault, LinkTimeout, PortOpenError
from amr_hil_drivers.messages import (
    CycleRequest,
    EncodersReply,
    PingReply,
    PingRequest,
    ReadEncodersRequest,
    SetWatchdogRequest,
)

_channels = itertools.count()


@pytest.fixture
def channel() -> str:
    return f"amr-hil-test-{next(_channels)}"


@pytest.fixture
def can_board(channel: str) -> Iterator[CanResponder]:
    responder = CanResponder(FakeFirmware(), channel)
    yield responder
    responder.close()


@pytest.fixture
def link(can_board: CanResponder, channel: str) -> Iterator[CanLink]:
    with CanLink.open("virtual", channel, reply_timeout_s=PATIENT_S, retries=2) as lnk:
        yield lnk


def test_ping_over_virtual_can(link: CanLink) -> None:
    assert link.request(PingRequest()) == PingReply(1, 0, 3, int(PingFlag.SIMULATOR))
    stats = link.stats
    assert stats.frames_sent == 1 and stats.bytes_sent == 1  # header byte only
    assert stats.frames_received == 1 and stats.bytes_received == 6  # header, RESULT, 4 bytes
    assert stats.rtt_count == 1


def test_cycle_request_and_reply_are_segmented(link: CanLink, can_board: CanResponder) -> None:
    reply = link.request(CycleRequest(3 * 65536, -2 * 65536))
    assert isinstance(reply, EncodersReply)
    assert (reply.position0_counts, reply.position1_counts) == (3, -2)
    stats = link.stats
    # 8 payload bytes -> 7 + 1 in two frames; 16 reply bytes -> 7 + 7 + 2 in three frames
    assert (stats.frames_sent, stats.bytes_sent) == (2, 8 + 2)
    assert (stats.frames_received, stats.bytes_received) == (3, 16 + 3)
    ids = {m.arbitration_id for m in can_board.sent}
    assert ids == {0x104}  # node 0 (board), reply bit, OP 0x04


def test_silent_board_gives_link_timeout_after_retries_plus_one(
    link: CanLink, can_board: CanResponder, channel: str
) -> None:
    can_board.board.silent = True
    link.reply_timeout_s = TIMEOUT_S
    with pytest.raises(LinkTimeout, match=f"virtual:{channel}") as info:
        link.request(SetWatchdogRequest(200))
    assert "SET_WATCHDOG" in str(info.value)
    deadline = time.monotonic() + 2.0  # the responder thread may still be reading the last one
    while len(can_board.board.frames) < 3 and time.monotonic() < deadline:
        time.sleep(0.01)
    time.sleep(0.05)
    assert len(can_board.board.frames) == 3
    assert [f.seq for f in can_board.board.frames] == [1, 2, 3]
    assert (link.stats.retries, link.stats.timeouts) == (2, 3)


def test_seq_wraps_at_three_bits(link: CanLink, can_board: CanResponder) -> None:
    for _ in range(10):
        link.request(ReadEncodersRequest())
    assert [f.seq for f in can_board.board.frames] == [1, 2, 3, 4, 5, 6, 7, 0, 1, 2]
    assert link.stats.rtt_count == 10


def test_truncated_reply_is_dropped_and_retried(link: CanLink, can_board: CanResponder) -> None:
    can_board.truncate = 1
    link.reply_timeout_s = 0.1
    assert isinstance(link.request(ReadEncodersRequest()), EncodersReply)
    stats = link.stats
    # the partial reply waits out the attempt; the retry's first segment drops its two segments
    assert stats.timeouts >= 1 and stats.retries >= 1
    assert stats.dropped_segments >= 2


def test_late_reply_is_stale(link: CanLink, can_board: CanResponder) -> None:
    can_board.board.late = 1
    link.reply_timeout_s = 0.1
    assert isinstance(link.request(PingRequest()), PingReply)
    assert link.stats.stale_replies >= 1


def test_foreign_frames_are_counted_and_ignored(link: CanLink, can_board: CanResponder) -> None:
    can_board.send_raw(can.Message(arbitration_id=0x7E5, data=b"\x01", is_extended_id=False))
    can_board.send_raw(can.Message(arbitration_id=0x1ABCDEF, data=b"", is_extended_id=True))
    assert isinstance(link.request(PingRequest()), PingReply)
    assert link.stats.unexpected_frames == 2


def test_unknown_interface_is_port_open_error() -> None:
    with pytest.raises(PortOpenError, match="'nosuchbus'"):
        CanLink.open("nosuchbus", "can0")


def test_missing_socketcan_channel_is_port_open_error() -> None:
    with pytest.raises(PortOpenError, match="canNOPE"):
        CanLink.open("socketcan", "canNOPE")


def test_other_nodes_frames_inside_our_id_range_are_ignored(
    link: CanLink, can_board: CanResponder
) -> None:
    """0x123 and 0x345 are not in the identifier table (docs/protocol.md section 10): another
    node's traffic, even when its first byte reads as our SEQ or as a segment index."""
    for identifier, data in ((0x123, b"\x30\x00"), (0x345, b"\x43\x00"), (0x1FF, b"\x50")):
        can_board.send_raw(can.Message(arbitration_id=identifier, data=data, is_extended_id=False))
    assert isinstance(link.request(PingRequest()), PingReply)
    stats = link.stats
    assert (stats.retries, stats.stale_replies, stats.dropped_segments) == (0, 0, 0)
    assert stats.unexpected_frames == 3


def test_reply_with_a_lost_middle_segment_is_retried_at_once(channel: str) -> None:
    """A segment after a gap shows the chain is broken (docs/protocol.md section 10): the host
    retries at once instead of waiting out reply_timeout_s (here 2 s)."""
    board = FakeFirmware()
    bus = can.Bus(interface="virtual", channel=channel)
    stop = threading.Event()

    def serve() -> None:
        reassembler = CanReassembler()
        first = True
        while not stop.is_set():
            msg = bus.recv(timeout=0.01)
            frame = None if msg is None else reassembler.feed(msg.arbitration_id, bytes(msg.data))
            for reply in [] if frame is None else board.handle(frame):
                pieces = can_frames(reply)
                if first:
                    first = False
                    del pieces[1]
                for piece in pieces:
                    bus.send(
                        can.Message(
                            arbitration_id=piece.arbitration_id,
                            data=piece.data,
                            is_extended_id=False,
                        )
                    )

    thread = threading.Thread(target=serve, daemon=True)
    thread.start()
    try:
        with CanLink.open("virtual", channel, reply_timeout_s=2.0, retries=1) as lnk:
            start = time.monotonic()
            assert isinstance(lnk.request(ReadEncodersRequest()), EncodersReply)
            elapsed = time.monotonic() - start
            assert (lnk.stats.retries, lnk.stats.timeouts) == (1, 0)
    finally:
        stop.set()
        thread.join(2.0)
        bus.shutdown()
    assert elapsed < 1.0


def test_unplugged_slcan_adapter_is_a_link_fault_saying_why() -> None:
    """python-can's slcan wraps the serial error as "Could not read from serial device"; the
    LinkFault keeps the adapter's own reason (the other end went away)."""
    master, slave = os.openpty()
    tty.setraw(slave)
    path = os.ttyname(slave)
    try:
        with CanLink.open("slcan", path, reply_timeout_s=0.5, retries=0) as lnk:
            os.close(master)
            master = -1
            with pytest.raises(LinkFault) as info:
                lnk.request(PingRequest())
            message = str(info.value)
            assert path in message
            assert "Could not" in message  # python-can's words, then the adapter's reason:
            assert "returned no data" in message or "Input/output error" in message
            assert "\n" not in message
    finally:
        for fd in (master, slave):
            if fd >= 0:
                os.close(fd)
