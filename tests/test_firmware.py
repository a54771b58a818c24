"""BoardFirmware (firmware_sim/firmware.py) against docs/protocol.md, through the shared codec.

The firmware is driven directly (no front end): requests are encoded with amr_hil_drivers.messages,
replies decoded with it, and the world is advanced by hand, so every test is exact.
"""

from __future__ import annotations

import random

import pytest
from helpers.firmwares import FIRMWARES, with_firmware
from hypothesis import given, settings
from hypothesis import strategies as st

from amr_hil.config import BoardConfig, Config, EmulatorConfig
from amr_hil.settings import emulator_settings
from amr_hil_drivers.can_mapping import CanReassembler, can_frames
from amr_hil_drivers.codes import PROTOCOL_VERSION, BoardFlag, BoardOp, PingFlag, Result
from amr_hil_drivers.framing import MAX_FRAME, SYNC, Frame, FrameDecoder, encode_frame
from amr_hil_drivers.lm629 import (
    RDSTAT_OP,
    Command,
    Filter,
    Status,
    encode_lfil,
    encode_lpes,
    encode_ltrj,
    velocity_trajectory,
)
from amr_hil_drivers.messages import (
    AckReply,
    BoardResetRequest,
    BoardStatusReply,
    BoardStatusRequest,
    ChipReply,
    ChipRequest,
    ClearFlagsReply,
    ClearFlagsRequest,
    CycleRequest,
    EncodersReply,
    ErrorReply,
    PingReply,
    PingRequest,
    ReadEncodersRequest,
    Reply,
    Request,
    SetWatchdogRequest,
    SimTruthReply,
    SimTruthRequest,
    decode_reply,
    encode_request,
    request_frame,
)
from amr_hil_firmware_sim.firmware import STOP_POLL_S, WatchdogState
from amr_hil_firmware_sim.firmwares import make_firmware
from amr_hil_firmware_sim.world import EmulatedWorld

DOCUMENTED_RESULTS = {int(r) for r in Result}
pytestmark = pytest.mark.parametrize("firmware", FIRMWARES)  # every test, both firmwares


class Host:
    """A host on a perfect wire: frames in, reply frames out."""

    def __init__(self, firmware: str, config: Config | None = None) -> None:
        self.config = with_firmware(config or Config(), firmware)
        self.world = EmulatedWorld(emulator_settings(self.config))
        self.fw = make_firmware(self.world, self.world.settings)
        self.decoder = FrameDecoder()
        self.now_s = 0.0

    def raw(self, data: bytes) -> list[Frame]:
        return self.decoder.feed(self.fw.receive(data, self.now_s))

    def frame(self, frame: Frame) -> Frame:
        replies = self.raw(encode_frame(frame))
        assert len(replies) == 1, replies
        return replies[0]

    def request(self, request: Request, seq: int = 1) -> Reply:
        reply = self.frame(request_frame(request, seq))
        assert reply.seq == seq
        return decode_reply(reply)

    def chip(self, axis: int, command: int, data: bytes = b"") -> Reply:
        return self.request(ChipRequest(axis, int(command), data))

    def configure(self) -> None:
        """What amr_hil_drivers.board.Board.configure sends, per axis (DS "Initialization")."""
        lm = self.config.lm629
        lfil = encode_lfil(Filter(lm.derivative_interval, kp=lm.kp, ki=lm.ki, kd=lm.kd, il=lm.il))
        accel = 65536 // 100  # 0.01 counts/sample^2
        for axis in (0, 1):
            for command, data in (
                (Command.RESET, b""),
                (Command.LFIL, lfil),
                (Command.UDF, b""),
                (Command.LPES, encode_lpes(lm.position_error_limit)),
                (Command.LTRJ, encode_ltrj(velocity_trajectory(0, accel))),
                (Command.STT, b""),
            ):
                assert isinstance(self.chip(axis, command, data), ChipReply)

    def advance_to(self, t_s: float) -> None:
        """Run the world and the firmware's ticks (every 1 ms) up to ``t_s``."""
        while self.now_s + 1e-3 <= t_s + 1e-12:
            self.now_s += 1e-3
            self.world.advance_to(self.now_s)
            assert self.fw.tick(self.now_s) == b""

    def encoders(self) -> EncodersReply:
        reply = self.request(ReadEncodersRequest())
        assert isinstance(reply, EncodersReply)
        return reply


def test_ping_says_simulator_and_protocol_version(firmware: str) -> None:
    reply = Host(firmware).request(PingRequest(), seq=42)
    assert reply == PingReply(PROTOCOL_VERSION, 1, 0, int(PingFlag.SIMULATOR))


def test_power_on_flags_reset_and_simulator_and_clear_keeps_simulator(firmware: str) -> None:
    host = Host(firmware)
    assert host.encoders().flags == int(BoardFlag.RESET | BoardFlag.SIMULATOR)
    cleared = host.request(ClearFlagsRequest(0xFF))
    assert cleared == ClearFlagsReply(int(BoardFlag.SIMULATOR))


def test_bad_crc_is_answered_with_the_sequence_number_it_arrived_with(firmware: str) -> None:
    host = Host(firmware)
    wire = bytearray(encode_request(PingRequest(), seq=77))
    wire[-1] ^= 0x01
    (reply,) = host.raw(bytes(wire))
    assert (reply.seq, reply.addr, reply.op) == (77, 0x80, int(BoardOp.PING))
    assert decode_reply(reply) == ErrorReply(int(Result.BAD_CRC))
    status = host.request(BoardStatusRequest())
    assert isinstance(status, BoardStatusReply) and status.crc_errors == 1


def test_length_above_64_is_answered_bad_length(firmware: str) -> None:
    host = Host(firmware)
    (reply,) = host.raw(bytes([SYNC, 65, 9, 0x00, 0x01]) + bytes(20))
    assert (reply.seq, reply.op) == (9, 0x01)
    assert decode_reply(reply) == ErrorReply(int(Result.BAD_LENGTH))


def test_documented_error_replies(firmware: str) -> None:
    host = Host(firmware)
    cases = [
        (Frame(1, 0, int(BoardOp.PING), b"\x00"), Result.BAD_LENGTH),
        (Frame(2, 0, int(BoardOp.CYCLE), bytes(7)), Result.BAD_LENGTH),
        (Frame(3, 0, 0x55), Result.UNKNOWN),
        (Frame(4, 3, 0x01), Result.UNKNOWN),
        (Frame(5, 1, 0x10), Result.UNKNOWN),
        (Frame(6, 2, int(Command.LTRJ), bytes.fromhex("0008")), Result.BAD_LENGTH),
        (Frame(7, 1, int(Command.STT), b"\x00\x00"), Result.BAD_LENGTH),
        (
            Frame(8, 0, int(BoardOp.CYCLE), (0x40000000).to_bytes(4, "big") + bytes(4)),
            Result.BAD_VALUE,
        ),
    ]
    for frame, result in cases:
        reply = host.frame(frame)
        assert (reply.seq, reply.addr, reply.op) == (frame.seq, frame.addr | 0x80, frame.op)
        assert decode_reply(reply) == ErrorReply(int(result)), frame
    assert isinstance(host.request(PingRequest()), PingReply)


def test_chip_command_error_carries_the_status_byte(firmware: str) -> None:
    host = Host(firmware)
    reply = host.chip(0, Command.PORT12)  # LM628 only: the LM629 flags a command error
    assert isinstance(reply, ErrorReply)
    assert reply.result == Result.CHIP_COMMAND_ERROR
    assert reply.status is not None and reply.status & Status.COMMAND_ERROR
    rdstat = host.chip(0, RDSTAT_OP)
    assert isinstance(rdstat, ChipReply) and rdstat.data == bytes((reply.status,))


def test_replies_from_the_host_side_are_ignored(firmware: str) -> None:
    host = Host(firmware)
    assert host.raw(encode_frame(Frame(1, 0x80, 0x01, b"\x00"))) == []
    assert host.fw.stats.ignored_frames == 1


def test_garbage_around_a_frame_is_skipped(firmware: str) -> None:
    host = Host(firmware)
    rng = random.Random(1)
    junk = bytes(rng.randrange(256) for _ in range(300)).replace(bytes((SYNC,)), b"\x00")
    replies = host.raw(junk + encode_request(PingRequest(), 5) + junk)
    assert [(r.seq, r.op) for r in replies] == [(5, 1)]


def test_cycle_starts_both_axes_and_reads_after(firmware: str) -> None:
    host = Host(firmware)
    host.configure()
    word = 3 * 65536 // 2  # 1.5 counts/sample
    reply = host.request(CycleRequest(word, -word))
    assert isinstance(reply, EncodersReply)
    assert reply.status0 & Status.MOTOR_OFF == 0 and reply.status1 & Status.MOTOR_OFF == 0
    host.advance_to(1.0)
    reading = host.encoders()
    assert reading.position0_counts > 1000 and reading.position1_counts < -1000
    # The board's microsecond clock when it handled the request; the positions are those of the
    # chips' last sample before it (at most one 256 us sample earlier), as on a real LM629.
    assert reading.board_time_us == round(host.now_s * 1e6)
    assert 0 <= host.now_s - host.world.time_s < host.world.sample_period_s


def test_watchdog_stops_smoothly_then_turns_the_motors_off(firmware: str) -> None:
    config = Config(board=BoardConfig(watchdog_s=0.1))
    host = Host(firmware, config)
    host.configure()
    host.request(CycleRequest(2 * 65536, 2 * 65536))
    # 0.01 counts/sample^2: 2 counts/sample after 200 samples (51.2 ms); the last frame was at
    # t = 0, so the watchdog trips at 0.1 s and the smooth stop takes another 200 samples.
    host.advance_to(0.099)
    assert host.fw.watchdog is WatchdogState.IDLE
    stopped_at = None
    while host.now_s < 0.5:
        host.advance_to(host.now_s + 1e-3)
        if stopped_at is None and host.fw.watchdog is WatchdogState.STOPPED:
            stopped_at = host.now_s
    assert stopped_at is not None and 0.1 + 0.050 <= stopped_at <= 0.1 + 0.055
    first = host.encoders()
    assert first.flags & BoardFlag.WATCHDOG_EXPIRED
    assert first.status0 & Status.MOTOR_OFF and first.status1 & Status.MOTOR_OFF
    # Desired travel: 200 samples up (200 counts) + 190 at 2 counts/sample (380) + 200 samples
    # down (200): 780 counts; the real position follows within the PID's error.
    assert 740 <= first.position0_counts <= 840
    host.advance_to(1.0)
    later = host.encoders()
    assert abs(later.position0_counts - first.position0_counts) <= 2
    assert later.flags & BoardFlag.WATCHDOG_EXPIRED  # until cleared
    cleared = host.request(ClearFlagsRequest(int(BoardFlag.WATCHDOG_EXPIRED)))
    assert isinstance(cleared, ClearFlagsReply)
    assert not cleared.flags & BoardFlag.WATCHDOG_EXPIRED


def test_watchdog_deadline_and_polls_are_announced_for_lockstep(firmware: str) -> None:
    host = Host(firmware, Config(board=BoardConfig(watchdog_s=0.25)))
    assert host.fw.next_event_s() is None  # not armed before the first frame
    host.now_s = 1.0
    host.request(PingRequest())
    assert host.fw.next_event_s() is None  # a PING does not arm it: nothing was commanded
    host.chip(0, Command.RESET)
    assert host.fw.next_event_s() == 1.25
    host.fw.tick(1.25)
    assert host.fw.watchdog is WatchdogState.STOPPING
    assert host.fw.next_event_s() == 1.25 + STOP_POLL_S
    host.request(SetWatchdogRequest(0))
    host.fw.tick(1.3)
    assert host.fw.watchdog is WatchdogState.STOPPED  # motors were off: stopped at once
    assert host.fw.next_event_s() is None


def test_only_motion_commands_feed_the_watchdog_a_polling_monitor_does_not(firmware: str) -> None:
    # docs/protocol.md section 8: the host dies after its last CYCLE at t = 0; a monitor keeps
    # polling everything that is not a motion command every 20 ms; the watchdog still trips at
    # the period after that CYCLE, and the wheels stop.
    host = Host(firmware, Config(board=BoardConfig(watchdog_s=0.2)))
    host.configure()
    host.request(ClearFlagsRequest(0xFF))
    host.request(CycleRequest(2 * 65536, 2 * 65536))
    polls: list[Request] = [
        ReadEncodersRequest(),
        PingRequest(),
        BoardStatusRequest(),
        SimTruthRequest(),
        ChipRequest(0, RDSTAT_OP),
        ChipRequest(1, int(Command.RDRP)),
        ClearFlagsRequest(0),
        Frame(9, 0, int(BoardOp.CYCLE), (0x40000000).to_bytes(4, "big") + bytes(4)),
    ]
    tripped_at = None
    for i in range(40):
        host.advance_to(0.02 * (i + 1))
        poll = polls[i % len(polls)]
        if isinstance(poll, Frame):  # a CYCLE answered 0x06 was not executed: no feed
            assert decode_reply(host.frame(poll)) == ErrorReply(int(Result.BAD_VALUE))
        else:
            host.request(poll)
        if tripped_at is None and host.fw.watchdog is not WatchdogState.IDLE:
            tripped_at = host.now_s
    assert tripped_at is not None and 0.2 <= tripped_at <= 0.2 + 0.021
    assert host.fw.watchdog is WatchdogState.STOPPED
    first = host.encoders()
    host.advance_to(1.0)
    assert host.encoders().position0_counts == first.position0_counts


def test_each_motion_command_restarts_the_watchdog(firmware: str) -> None:
    host = Host(firmware, Config(board=BoardConfig(watchdog_s=0.1)))
    host.configure()
    host.request(ClearFlagsRequest(0xFF))
    stop = encode_ltrj(velocity_trajectory(0))
    feeds: list[Request] = [
        CycleRequest(65536, 65536),
        ChipRequest(0, int(Command.LTRJ), stop),
        ChipRequest(1, int(Command.STT)),
        ChipRequest(0, int(Command.RESET)),
        SetWatchdogRequest(100),  # the explicit keep-alive: it starts the period afresh
    ]
    for i, request in enumerate(feeds * 3):
        host.advance_to(0.08 * (i + 1))
        assert host.fw.watchdog is WatchdogState.IDLE, (i, request)
        assert not isinstance(host.request(request), ErrorReply)
    assert host.fw.next_event_s() == pytest.approx(host.now_s + 0.1, abs=1e-6)


def test_board_reset_replies_first_then_resets_the_chips(firmware: str) -> None:
    host = Host(firmware)
    host.configure()
    host.request(ClearFlagsRequest(0xFF))
    host.request(CycleRequest(65536, 65536))
    host.advance_to(0.5)
    assert host.encoders().position0_counts > 100
    assert host.request(BoardResetRequest()) == AckReply()
    after = host.encoders()
    assert after.flags & BoardFlag.RESET
    assert after.status0 == 0x84 and after.status1 == 0x84  # DS RESET: motor off, complete
    assert abs(after.position0_counts) <= 2  # home = where the chip was reset


def test_sim_truth_reports_the_world_pose(firmware: str) -> None:
    host = Host(firmware)
    host.configure()
    host.request(CycleRequest(65536, -65536))  # default wheels: axis 1 mirrored
    host.advance_to(1.0)
    truth = host.request(SimTruthRequest())
    assert isinstance(truth, SimTruthReply)
    pose = host.world.truth_pose()
    assert truth.x_um == round(pose.x_m * 1e6) and truth.x_um > 10_000
    assert truth.theta_urad == round(pose.theta_rad * 1e6)


def test_can_mapping_single_and_multi_segment(firmware: str) -> None:
    host = Host(firmware)
    reassembler = CanReassembler()

    def exchange(request: Request, seq: int) -> Reply:
        out: list[Frame] = []
        for piece in can_frames(request_frame(request, seq)):
            for can_id, data in host.fw.receive_can(piece.arbitration_id, piece.data, 0.0):
                frame = reassembler.feed(can_id, data, 0.0)
                if frame is not None:
                    out.append(frame)
        assert len(out) == 1 and out[0].seq == seq
        return decode_reply(out[0])

    assert isinstance(exchange(PingRequest(), 3), PingReply)
    host_cycle = exchange(CycleRequest(65536, 65536), 4)  # 9-byte request, 16-byte reply
    assert isinstance(host_cycle, EncodersReply)
    assert host.fw.receive_can(0x7FF, b"\x00", 0.0) == []  # not ours


def test_can_identifiers_outside_the_table_are_never_answered(firmware: str) -> None:
    """Another node's frames on 0x000-0x5FF but outside the table of docs/protocol.md section 10
    (board ops 0x01-0x08, chip ops and RDSTAT) get no reply: answering would put an 0x03 on an
    identifier this board does not own."""
    host = Host(firmware)
    for identifier in (0x000, 0x009, 0x050, 0x0FF, 0x210, 0x2FF, 0x40E, 0x4A0):
        assert host.fw.receive_can(identifier, b"\x10", 0.0) == [], hex(identifier)
    assert host.fw.receive_can(0x007, b"\x10", 0.0) != []  # SIM_TRUTH is in the table
    assert host.fw.stats.frames_received == 1


def test_same_commands_same_bytes(firmware: str) -> None:
    def run() -> list[bytes]:
        config = Config(emulator=EmulatorConfig(encoder_noise_counts=1.5, seed=3))
        host = Host(firmware, config)
        host.configure()
        out = []
        for k in range(30):
            out.append(host.fw.receive(encode_request(CycleRequest(k * 5000, -k * 3000), k), 0))
            host.advance_to(0.01 * (k + 1))
        return out

    assert run() == run()


def _reply_results(replies: list[Frame]) -> list[int]:
    results = []
    for frame in replies:
        assert frame.is_reply
        reply = decode_reply(frame)
        results.append(reply.result if isinstance(reply, ErrorReply) else 0)
    return results


def _flush(host: Host) -> list[int]:
    """Let time pass until every stale partial frame is abandoned (each tick past the frame
    timeout drops one SYNC; a frame found behind it is answered); the results of what came."""
    results = []
    for _ in range(MAX_FRAME):
        host.now_s += 1.0
        results += _reply_results(host.decoder.feed(host.fw.tick(host.now_s)))
        if not host.fw.pending:
            break
    assert host.fw.pending == 0
    return results


@settings(max_examples=150, deadline=None)
@given(st.binary(max_size=400))
def test_random_bytes_give_only_documented_replies(firmware: str, data: bytes) -> None:
    host = Host(firmware)
    assert set(_reply_results(host.raw(data))) <= DOCUMENTED_RESULTS
    assert set(_flush(host)) <= DOCUMENTED_RESULTS
    assert isinstance(host.request(PingRequest(), seq=200), PingReply)


_REQUESTS = [
    PingRequest(),
    ReadEncodersRequest(),
    CycleRequest(123456, -654321),
    BoardStatusRequest(),
    SetWatchdogRequest(500),
    ClearFlagsRequest(3),
    SimTruthRequest(),
    ChipRequest(0, int(Command.LTRJ), encode_ltrj(velocity_trajectory(70000, 650))),
    ChipRequest(1, int(Command.RDRP)),
    ChipRequest(1, RDSTAT_OP),
]


@settings(max_examples=200, deadline=None)
@given(
    st.lists(st.integers(0, len(_REQUESTS) - 1), min_size=1, max_size=6),
    st.lists(st.tuples(st.integers(0, 500), st.integers(0, 255)), max_size=6),
    st.lists(st.integers(0, 500), max_size=3),
)
@pytest.mark.slow
def test_mutated_streams_give_only_documented_replies(
    firmware: str, picks: list[int], flips: list[tuple[int, int]], cuts: list[int]
) -> None:
    stream = bytearray(b"".join(encode_request(_REQUESTS[i], n) for n, i in enumerate(picks)))
    for where, value in flips:
        stream[where % len(stream)] = value
    for where in cuts:
        if stream:
            del stream[where % len(stream)]
    host = Host(firmware)
    results = _reply_results(host.raw(bytes(stream)))
    assert set(results) <= DOCUMENTED_RESULTS
    results += _flush(host)
    assert set(results) <= DOCUMENTED_RESULTS
    # Every reply answers a distinct SYNC byte (a frame, a CRC failure or an oversized LEN).
    assert len(results) <= stream.count(SYNC)
    assert isinstance(host.request(PingRequest(), seq=201), PingReply)
