"""Pure codec tests for drivers/codes.py, framing.py, messages.py, can_mapping.py and stats.py
(docs/protocol.md): CRC, frames, FrameDecoder,
board command payloads, CAN mapping; hand-computed bytes plus hypothesis properties."""

from __future__ import annotations

import contextlib
import math
import random

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from amr_hil_drivers.can_mapping import (
    CanReassembler,
    can_frames,
    can_id,
    is_protocol_can_id,
    split_can_id,
)
from amr_hil_drivers.codes import REPLY_BIT, BoardOp, Result
from amr_hil_drivers.errors import ProtocolError
from amr_hil_drivers.framing import MAX_PAYLOAD, SYNC, Frame, FrameDecoder, crc16, encode_frame
from amr_hil_drivers.lm629 import (
    RDSTAT_OP,
    Command,
    Lm629Error,
    Lm629LengthError,
    encode_ltrj,
    velocity_trajectory,
)
from amr_hil_drivers.lm629 import decode_request as lm629_decode_request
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
    SetWatchdogRequest,
    SimTruthReply,
    SimTruthRequest,
    chip_data_fits,
    chip_reply_length,
    chip_request_length,
    decode_reply,
    decode_request,
    encode_reply,
    encode_request,
    reply_frame,
    request_frame,
)
from amr_hil_drivers.stats import LinkStats


def crc_bitwise(data: bytes) -> int:
    """Reference CRC-16/CCITT-FALSE, bit by bit (poly 0x1021, init 0xFFFF, MSB first)."""
    crc = 0xFFFF
    for byte in data:
        crc ^= byte << 8
        for _ in range(8):
            crc = ((crc << 1) ^ 0x1021) & 0xFFFF if crc & 0x8000 else (crc << 1) & 0xFFFF
    return crc


# --- CRC ---------------------------------------------------------------------------------------


def test_crc_check_value() -> None:
    assert crc16(b"123456789") == 0x29B1  # CRC-16/CCITT-FALSE (IBM-3740) catalogue check


def test_crc_of_nothing_is_init() -> None:
    assert crc16(b"") == 0xFFFF


@given(st.binary(max_size=200))
def test_crc_matches_bitwise_reference(data: bytes) -> None:
    assert crc16(data) == crc_bitwise(data)


def test_crc_is_incremental() -> None:
    assert crc16(b"56789", crc16(b"1234")) == 0x29B1


# --- frames ------------------------------------------------------------------------------------


def test_ping_request_bytes_by_hand() -> None:
    # LEN 0, SEQ 1, ADDR 0, OP 1; CRC over 00 01 00 01
    wire = encode_request(PingRequest(), 1)
    assert wire[:5] == bytes.fromhex("a5 00 01 00 01")
    assert wire[5:] == crc_bitwise(bytes.fromhex("00 01 00 01")).to_bytes(2, "big")


def test_ltrj_rides_verbatim() -> None:
    # Issue 3 example: velocity mode, forward, acceleration and velocity loaded, 1.5 counts/sample
    # (0x00018000) and 0.01 counts/sample^2 (0.01 x 65536 = 655.36 -> 0x028F).
    data = encode_ltrj(velocity_trajectory(0x18000, 0x28F))
    assert data == bytes.fromhex("1828 0000028f 00018000")
    frame = request_frame(ChipRequest(0, Command.LTRJ, data), 9)
    assert frame == Frame(9, 0x01, 0x1F, data)
    wire = encode_frame(frame)
    assert wire[:5] == bytes.fromhex("a5 0a 09 01 1f") and wire[5:15] == data


def test_frame_rejects_bad_fields() -> None:
    with pytest.raises(ProtocolError, match="SEQ"):
        Frame(256, 0, 1)
    with pytest.raises(ProtocolError, match="65 bytes exceeds the 64-byte limit"):
        Frame(0, 0, 1, bytes(65))
    Frame(0, 0, 1, bytes(64))


def test_frame_describe_names_op_and_bytes() -> None:
    text = request_frame(ChipRequest(1, Command.LTRJ, b"\x04\x00"), 3).describe()
    assert text.startswith("axis 1 LTRJ (0x1F) request SEQ 3 [a5 02 03 02 1f 04 00")


# --- decoder ----------------------------------------------------------------------------------


def _frames() -> list[bytes]:
    return [
        encode_request(PingRequest(), 1),
        encode_request(CycleRequest(1, -1), 2),
        encode_reply(Frame(3, 0, BoardOp.READ_ENCODERS), EncodersReply(1, 2, 3, 4, 5, 6)),
        encode_frame(Frame(4, 2, 0x0A, bytes(MAX_PAYLOAD))),
    ]


def test_decoder_byte_by_byte() -> None:
    dec = FrameDecoder()
    wire = b"".join(_frames())
    got = [f for b in wire for f in dec.feed(bytes((b,)))]
    assert [encode_frame(f) for f in got] == _frames()
    assert dec.stats.frames == 4 and dec.stats.garbage_bytes == 0 and dec.pending == 0


def test_decoder_skips_garbage_and_counts_it() -> None:
    dec = FrameDecoder()
    frames = dec.feed(b"\x00\x01\x02" + _frames()[0] + b"\xff" + _frames()[1])
    assert len(frames) == 2
    assert dec.stats.garbage_bytes == 4


def test_decoder_rejects_oversized_len_and_resyncs() -> None:
    dec = FrameDecoder()
    frames = dec.feed(bytes((SYNC, 65, 0, 0)) + _frames()[1])
    assert [encode_frame(f) for f in frames] == [_frames()[1]]
    assert dec.stats.oversized == 1
    assert dec.stats.garbage_bytes == 4  # the SYNC, then 65 0 0 before the next SYNC


def test_decoder_finds_frame_inside_damaged_one() -> None:
    good = _frames()[0]
    # A SYNC + LEN 12 header whose CRC will fail; the real frame starts at its third byte.
    damaged = bytes((SYNC, 12)) + good + bytes(12)
    dec = FrameDecoder()
    frames = dec.feed(damaged)
    assert [encode_frame(f) for f in frames] == [good]
    assert dec.stats.crc_errors == 1


def test_decoder_counts_crc_error() -> None:
    wire = bytearray(_frames()[1])
    wire[6] ^= 0x01
    dec = FrameDecoder()
    assert dec.feed(bytes(wire)) == []
    assert dec.stats.crc_errors == 1
    assert [encode_frame(f) for f in dec.feed(_frames()[2])] == [_frames()[2]]


def test_decoder_abandons_partial_frame_after_timeout() -> None:
    dec = FrameDecoder(frame_timeout_s=0.01)
    truncated = _frames()[1][:6]
    assert dec.feed(truncated, now_s=100.0) == []
    assert dec.pending == 6
    assert dec.expire(100.005) == [] and dec.pending == 6  # not yet
    frames = dec.feed(_frames()[0], now_s=100.02)
    assert [encode_frame(f) for f in frames] == [_frames()[0]]
    assert dec.stats.timeouts == 1
    assert dec.pending == 0


def test_decoder_keeps_a_partial_frame_whose_rest_arrived_in_time() -> None:
    """Read 30 ms after the first half (the reader was held up) but known to have arrived after
    100.005 s only: the frame timeout is judged then, so the frame is whole, not abandoned."""
    dec = FrameDecoder(frame_timeout_s=0.01)
    frame = _frames()[1]
    assert dec.feed(frame[:6], now_s=100.0) == []
    frames = dec.feed(frame[6:], now_s=100.03, arrived_after_s=100.005)
    assert [encode_frame(f) for f in frames] == [frame]
    assert dec.stats.timeouts == 0
    late = dec.feed(frame[:6], now_s=101.0) + dec.feed(frame[6:], 101.03, arrived_after_s=101.02)
    assert late == [] and dec.stats.timeouts == 1  # its rest came after the timeout


def test_each_false_sync_is_timed_from_its_own_arrival() -> None:
    """Line noise of five nested false SYNCs (each a LEN of 48 that never completes), arriving
    0-4 ms, then a good frame at 5 ms: every candidate times out 20 ms after its own SYNC, so
    the frame is out 20 ms after the last false SYNC, not 5 x 20 ms later."""
    dec = FrameDecoder()  # 20 ms frame timeout
    for i in range(5):
        assert dec.feed(bytes((SYNC, 0x30)), now_s=i * 1e-3) == []
    assert dec.feed(_frames()[0], now_s=5e-3) == []  # inside the first candidate's 55 bytes
    assert dec.candidate_since_s == 0.0
    assert dec.expire(0.0205) == [] and dec.stats.timeouts == 1  # only the first is that old
    assert dec.candidate_since_s == 1e-3
    frames = dec.expire(0.0245)
    assert [encode_frame(f) for f in frames] == [_frames()[0]]
    assert dec.stats.timeouts == 5 and dec.pending == 0
    assert dec.stats.garbage_bytes == 10  # the SYNCs and their LEN bytes


@settings(max_examples=300)
@given(st.lists(st.binary(max_size=40), max_size=30), st.integers(0, 3))
def test_every_byte_fed_is_a_frame_byte_garbage_or_pending(
    chunks: list[bytes], syncs_every: int
) -> None:
    """docs/protocol.md section 4: dropped bytes, SYNCs included, are garbage."""
    dec = FrameDecoder()
    fed = frame_bytes = 0
    for i, chunk in enumerate(chunks):
        if syncs_every and i % syncs_every == 0:
            chunk = bytes((SYNC,)) + chunk + _frames()[i % len(_frames())]
        frames = dec.feed(chunk, now_s=i * 7e-3)
        fed += len(chunk)
        frame_bytes += sum(len(encode_frame(f)) for f in frames)
        assert fed == frame_bytes + dec.stats.garbage_bytes + dec.pending
        assert dec.consumed == frame_bytes + dec.stats.garbage_bytes


def test_decoder_without_timestamps_never_times_out() -> None:
    dec = FrameDecoder(frame_timeout_s=0.0)
    dec.feed(_frames()[1][:6])
    assert dec.feed(_frames()[1][6:]) != []
    assert dec.stats.timeouts == 0


@settings(max_examples=300)
@given(st.binary(max_size=600))
def test_decoder_never_raises_on_random_bytes(data: bytes) -> None:
    dec = FrameDecoder()
    t = 0.0
    for i in range(0, len(data), 37):
        t += 0.005
        for frame in dec.feed(data[i : i + 37], t):
            assert len(frame.payload) <= MAX_PAYLOAD
    assert dec.pending <= 7 + MAX_PAYLOAD


@st.composite
def mutated_stream(draw: st.DrawFn) -> tuple[bytes, bytes]:
    """A valid frame mutated (flip, insert, delete, truncate), then a valid frame after it."""
    wire = bytearray(draw(st.sampled_from(_frames())))
    for _ in range(draw(st.integers(1, 4))):
        kind = draw(st.sampled_from(["flip", "insert", "delete", "truncate"]))
        pos = draw(st.integers(0, max(0, len(wire) - 1)))
        if kind == "flip" and wire:
            wire[pos] ^= draw(st.integers(1, 255))
        elif kind == "insert":
            wire.insert(pos, draw(st.integers(0, 255)))
        elif kind == "delete" and wire:
            del wire[pos]
        elif kind == "truncate":
            del wire[pos:]
    return bytes(wire), draw(st.sampled_from(_frames()))


@pytest.mark.slow
@settings(max_examples=400)
@given(mutated_stream(), st.integers(1, 16))
def test_decoder_resyncs_after_any_mutation(stream: tuple[bytes, bytes], chunk: int) -> None:
    damaged, good = stream
    dec = FrameDecoder()
    # Padding of non-SYNC bytes completes any false candidate the damage left open.
    wire = damaged + good + bytes(7 + MAX_PAYLOAD)
    got: list[Frame] = []
    for i in range(0, len(wire), chunk):
        got += dec.feed(wire[i : i + chunk])
    assert got, "the good frame must be found"
    assert encode_frame(got[-1]) == good


# --- board command payloads ---------------------------------------------------------------------

u8 = st.integers(0, 0xFF)
u16 = st.integers(0, 0xFFFF)
u32 = st.integers(0, 0xFFFFFFFF)
i32 = st.integers(-(1 << 31), (1 << 31) - 1)
velocity = st.integers(-0x3FFFFFFF, 0x3FFFFFFF)


def _chip_request() -> st.SearchStrategy[ChipRequest]:
    def build(axis: int, op: int, filler: bytes) -> ChipRequest:
        if op == Command.LTRJ:
            data = encode_ltrj(velocity_trajectory(int.from_bytes(filler[:2], "big") - 30000))
        elif op == Command.LFIL:
            data = bytes.fromhex("0003") + filler[:4].ljust(4, b"\0")
        else:
            data = filler.ljust(8, b"\0")[: chip_request_length(op, b"")]
        return ChipRequest(axis, op, data)

    ops = st.sampled_from([int(c) for c in Command] + [RDSTAT_OP])
    return st.builds(build, st.integers(0, 1), ops, st.binary(min_size=8, max_size=8))


requests = st.one_of(
    st.just(PingRequest()),
    st.builds(SetWatchdogRequest, u16),
    st.just(ReadEncodersRequest()),
    st.builds(CycleRequest, velocity, velocity),
    st.just(BoardStatusRequest()),
    st.just(BoardResetRequest()),
    st.just(SimTruthRequest()),
    st.builds(ClearFlagsRequest, u8),
    _chip_request(),
)


@given(requests, u8)
def test_every_request_round_trips(request: object, seq: int) -> None:
    wire = encode_request(request, seq)  # type: ignore[arg-type]
    (frame,) = FrameDecoder().feed(wire)
    assert frame.seq == seq and not frame.is_reply
    assert decode_request(frame) == request


board_replies = st.one_of(
    st.tuples(st.just(BoardOp.PING), st.builds(PingReply, u8, u8, u8, u8)),
    st.tuples(st.sampled_from([BoardOp.SET_WATCHDOG, BoardOp.BOARD_RESET]), st.just(AckReply())),
    st.tuples(
        st.sampled_from([BoardOp.READ_ENCODERS, BoardOp.CYCLE]),
        st.builds(EncodersReply, u32, i32, i32, u8, u8, u8),
    ),
    st.tuples(st.just(BoardOp.BOARD_STATUS), st.builds(BoardStatusReply, u8, u16, u32, u32)),
    st.tuples(st.just(BoardOp.SIM_TRUTH), st.builds(SimTruthReply, i32, i32, i32, u32)),
    st.tuples(st.just(BoardOp.CLEAR_FLAGS), st.builds(ClearFlagsReply, u8)),
    st.tuples(
        st.sampled_from(list(BoardOp)),
        st.one_of(
            st.builds(ErrorReply, st.sampled_from([1, 2, 3, 6])),
            st.builds(ErrorReply, st.sampled_from([4, 5]), u8),
        ),
    ),
)


@given(board_replies, u8)
def test_every_board_reply_round_trips(op_reply: tuple[BoardOp, object], seq: int) -> None:
    op, reply = op_reply
    request = Frame(seq, 0, op)
    (frame,) = FrameDecoder().feed(encode_reply(request, reply))  # type: ignore[arg-type]
    assert frame.is_reply and frame.addr == REPLY_BIT and frame.op == op and frame.seq == seq
    assert decode_reply(frame) == reply


@given(
    st.integers(0, 1),
    st.sampled_from([int(c) for c in Command] + [RDSTAT_OP]),
    st.binary(min_size=4, max_size=4),
)
def test_every_chip_reply_round_trips(axis: int, op: int, filler: bytes) -> None:
    length = chip_reply_length(op)
    assert length is not None
    reply = ChipReply(filler[:length])
    request = Frame(5, 1 + axis, op)
    assert decode_reply(reply_frame(request, reply)) == reply


def test_chip_lengths_follow_the_datasheet() -> None:
    assert chip_reply_length(RDSTAT_OP) == 1
    assert chip_reply_length(Command.RDRP) == 4 and chip_reply_length(Command.RDRV) == 2
    assert chip_reply_length(Command.RDSIGS) == 2 and chip_reply_length(Command.LTRJ) == 0
    assert chip_request_length(Command.LTRJ, bytes.fromhex("1828")) == 10  # accel + vel
    assert chip_request_length(Command.LTRJ, bytes.fromhex("0400")) == 2
    assert chip_request_length(Command.LFIL, bytes.fromhex("000f")) == 10
    assert chip_request_length(Command.SBPA, b"") == 4
    assert chip_request_length(0x10, b"") is None


@given(
    st.sampled_from(list(Command)),
    st.integers(0, 0xFFFF),
    st.integers(0, 14),
)
def test_chip_request_length_is_the_lm629_codec_rule(
    command: Command, control: int, extra: int
) -> None:
    # One rule: ChipRequest takes exactly the data lengths amr_hil_drivers.lm629.decode_request
    # takes
    # for a valid control word (values themselves are the chip's to judge), whatever the word.
    data = (control.to_bytes(2, "big") + bytes(14))[:extra]
    used = {Command.LTRJ: 0x1F3F, Command.LFIL: 0xFF0F}.get(command)  # DS Table 6, p18
    probe = data
    if used is not None and len(data) >= 2:
        probe = (control & used).to_bytes(2, "big") + data[2:]
    try:
        lm629_decode_request(command, probe)
        fits = True
    except Lm629LengthError:
        fits = False
    except Lm629Error:
        fits = True
    assert chip_data_fits(command, data) == fits
    if fits:
        ChipRequest(0, int(command), data)
        assert chip_request_length(command, data) == len(data)
    else:
        with pytest.raises(ProtocolError, match=f"needs {chip_request_length(command, data)} "):
            ChipRequest(0, int(command), data)


@pytest.mark.parametrize(
    ("frame", "result"),
    [
        (Frame(1, 0, 0x42), Result.UNKNOWN),  # unknown board command
        (Frame(1, 3, 0x00), Result.UNKNOWN),  # unknown target
        (Frame(1, 0x10, BoardOp.PING), Result.UNKNOWN),  # ADDR bits 4-6 must be 0
        (Frame(1, 1, 0x10), Result.UNKNOWN),  # 0x10 is no LM629 command
        (Frame(1, 0, BoardOp.CYCLE, bytes(7)), Result.BAD_LENGTH),
        (Frame(1, 0, BoardOp.PING, b"\x00"), Result.BAD_LENGTH),
        (Frame(1, 2, Command.LTRJ, bytes.fromhex("1828 0000")), Result.BAD_LENGTH),
        (Frame(1, 1, Command.RDRP, b"\x00\x00"), Result.BAD_LENGTH),
        (Frame(1, 0, BoardOp.CYCLE, bytes.fromhex("40000000 00000000")), Result.BAD_VALUE),
    ],
)
def test_bad_requests_carry_the_result_to_answer(frame: Frame, result: Result) -> None:
    with pytest.raises(ProtocolError) as info:
        decode_request(frame)
    assert info.value.result == result


@pytest.mark.parametrize(
    "frame",
    [
        Frame(1, 0, BoardOp.PING),  # not a reply
        Frame(1, 0x80, BoardOp.PING, b""),  # no RESULT
        Frame(1, 0x80, BoardOp.PING, b"\x00\x01"),  # short data
        Frame(1, 0x80, 0x42, b"\x00"),  # unknown op
        Frame(1, 0x80, BoardOp.PING, b"\x04"),  # chip error without status
        Frame(1, 0x80, BoardOp.PING, b"\x03\x00"),  # unknown with data
        Frame(1, 0x81, Command.RDRP, b"\x00\x01"),  # RDRP with 1 byte
        Frame(1, 0x83, 0x00, b"\x00"),  # unknown target
    ],
)
def test_bad_replies_are_protocol_errors(frame: Frame) -> None:
    with pytest.raises(ProtocolError):
        decode_reply(frame)


def test_value_ranges_are_checked_not_wrapped() -> None:
    with pytest.raises(ProtocolError):
        CycleRequest(0x40000000, 0)
    with pytest.raises(ProtocolError):
        SetWatchdogRequest(70000)
    with pytest.raises(ProtocolError):
        EncodersReply(-1, 0, 0, 0, 0, 0)
    with pytest.raises(ProtocolError):
        ErrorReply(Result.CHIP_COMMAND_ERROR)


# --- CAN mapping ------------------------------------------------------------------------------


def test_can_ids() -> None:
    assert can_id(0x00, BoardOp.CYCLE) == 0x004
    assert can_id(0x80, BoardOp.CYCLE) == 0x104
    assert can_id(0x01, Command.LTRJ) == 0x21F
    assert can_id(0x82, RDSTAT_OP) == 0x580
    assert split_can_id(0x580) == (0x82, RDSTAT_OP)
    assert split_can_id(0x600) is None
    assert split_can_id(0x7FF) is None
    with pytest.raises(ProtocolError):
        can_id(0x03, 0)


def test_protocol_can_ids_are_the_documented_table() -> None:
    """docs/protocol.md section 10: 0x001-0x008 / 0x101-0x108, chip ops 0x00-0x0D, 0x1A-0x21
    and RDSTAT 0x80 on nodes 1 and 2, requests and replies; nothing else."""
    expected = {node | op for node in (0x000, 0x100) for op in range(1, 9)}
    chip_ops = [*range(0x00, 0x0E), *range(0x1A, 0x22), 0x80]
    expected |= {node | op for node in (0x200, 0x300, 0x400, 0x500) for op in chip_ops}
    assert {i for i in range(0x800) if is_protocol_can_id(i)} == expected


def test_cycle_request_segments_by_hand() -> None:
    frame = request_frame(CycleRequest(0x00018000, -0x00018000), 5)
    pieces = can_frames(frame)
    # header: SEQ 5 -> 0b101 << 5 = 0xA0; segment 0 -> 0xA0, segment 1 LAST -> 0xB1
    assert [(p.arbitration_id, p.data.hex()) for p in pieces] == [
        (0x004, "a000018000fffe80"),
        (0x004, "b100"),
    ]


frames_st = st.builds(
    Frame,
    u8,
    st.sampled_from([0, 1, 2, 0x80, 0x81, 0x82]),
    u8,
    st.binary(max_size=MAX_PAYLOAD),
)


@given(frames_st)
def test_can_segmentation_round_trips(frame: Frame) -> None:
    pieces = can_frames(frame)
    assert len(pieces) == max(1, math.ceil(len(frame.payload) / 7))
    assert all(1 <= len(p.data) <= 8 and p.arbitration_id <= 0x5FF for p in pieces)
    re = CanReassembler()
    out = [re.feed(p.arbitration_id, p.data, 0.0) for p in pieces]
    assert out[:-1] == [None] * (len(pieces) - 1)
    assert out[-1] == Frame(frame.seq & 7, frame.addr, frame.op, frame.payload)


def test_reassembler_drops_broken_chains_and_recovers() -> None:
    long = request_frame(ChipRequest(0, Command.LTRJ, encode_ltrj(velocity_trajectory(5, 6))), 1)
    pieces = can_frames(long)
    assert len(pieces) == 2
    re = CanReassembler()
    assert re.feed(pieces[1].arbitration_id, pieces[1].data) is None  # no start
    assert re.feed(pieces[0].arbitration_id, pieces[0].data, 0.0) is None
    late = re.feed(pieces[1].arbitration_id, pieces[1].data, 1.0)  # after the frame timeout
    assert late is None
    assert re.stats.timeouts == 1
    for piece in pieces:
        last = re.feed(piece.arbitration_id, piece.data, 2.0)
    assert last is not None and last.payload == long.payload


@settings(max_examples=200)
@given(st.lists(st.tuples(st.integers(0, 0x7FF), st.binary(max_size=8)), max_size=60))
def test_reassembler_never_raises(messages: list[tuple[int, bytes]]) -> None:
    re = CanReassembler()
    for i, (identifier, data) in enumerate(messages):
        frame = re.feed(identifier, data, i * 0.001)
        if frame is not None:
            assert len(frame.payload) <= MAX_PAYLOAD


# --- stats --------------------------------------------------------------------------------------


def test_link_stats_round_trip_figures() -> None:
    stats = LinkStats()
    assert stats.rtt_mean_s is None
    rng = random.Random(1)
    values = [rng.uniform(0.001, 0.01) for _ in range(10)]
    for v in values:
        stats.round_trip(v)
    assert stats.rtt_count == 10
    assert stats.rtt_min_s == min(values) and stats.rtt_max_s == max(values)
    assert stats.rtt_last_s == values[-1]
    assert stats.rtt_mean_s == pytest.approx(sum(values) / 10)


def test_a_link_stats_copy_does_not_follow_later_counting() -> None:
    stats = LinkStats(requests=2)
    stats.round_trip(0.004)
    copy = stats.copy()
    stats.requests += 1
    stats.round_trip(0.002)
    assert (copy.requests, copy.rtt_count, copy.rtt_mean_s) == (2, 1, 0.004)
    assert (stats.requests, stats.rtt_count) == (3, 2)
    assert stats.rtt_mean_s == pytest.approx(0.003)


@settings(max_examples=500)
@given(st.builds(Frame, u8, u8, u8, st.binary(max_size=MAX_PAYLOAD)))
def test_typing_any_frame_raises_only_protocol_error(frame: Frame) -> None:
    for decode in (decode_request, decode_reply):
        with contextlib.suppress(ProtocolError):
            decode(frame)


@settings(max_examples=200)
@given(st.binary(max_size=400))
def test_decoded_random_frames_type_or_raise_protocol_error(data: bytes) -> None:
    # Well-formed frames with arbitrary header bytes and payloads, then the raw bytes.
    wire = b"".join(encode_frame(Frame(b, b, b, data[: b % 65])) for b in data[:8]) + data
    for frame in FrameDecoder().feed(wire):
        with contextlib.suppress(ProtocolError):
            (decode_reply if frame.is_reply else decode_request)(frame)
