"""The C firmware (firmware/core through amr_hil_firmware_sim.c_firmware) against the Python
firmware and against docs/protocol_vectors.json, and what only the byte-level bus shows (busy,
stuck busy).

The differential run (tests/helpers/firmware_diff.py) feeds 100,000 seeded random and mutated
request frames to both firmwares, each with its own chips, and requires identical replies and
identical chip state throughout; bench/firmware_diff.py runs longer streams.
"""

from __future__ import annotations

import dataclasses
import json
import os
import subprocess
from collections.abc import Callable
from pathlib import Path
from typing import Any

import pytest
from helpers.firmware_diff import DiffReport, run_streams
from helpers.firmwares import FIRMWARES, with_firmware
from helpers.paths import AMR_HIL, PROTOCOL_VECTORS

from amr_hil.config import Config, EmulatorConfig
from amr_hil.settings import emulator_settings
from amr_hil_drivers.can_mapping import can_frames
from amr_hil_drivers.codes import REPLY_BIT, BoardFlag, BoardOp, Result
from amr_hil_drivers.framing import SYNC, Frame, FrameDecoder, encode_frame
from amr_hil_drivers.lm629 import (
    RDSTAT_OP,
    Command,
    Status,
    encode_lfil,
    encode_ltrj,
    velocity_trajectory,
)
from amr_hil_drivers.lm629 import Filter as LmFilter
from amr_hil_drivers.messages import (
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
    SimTruthRequest,
    decode_reply,
    encode_request,
    request_frame,
)
from amr_hil_drivers.pose import Pose2D
from amr_hil_firmware_sim.c_firmware import CBoardFirmware
from amr_hil_firmware_sim.chip import Lm629Chip
from amr_hil_firmware_sim.firmwares import make_firmware
from amr_hil_firmware_sim.world import EmulatedWorld

DATA = json.loads(PROTOCOL_VECTORS.read_text())
VECTORS = {v["name"]: v for v in DATA["vectors"]}
STREAMS = {s["name"]: s for s in DATA["streams"]}


# --- the differential run ------------------------------------------------------------------


@pytest.mark.slow
@pytest.mark.parametrize(
    ("seed", "emulator"),
    [
        (20261217, EmulatorConfig(firmware="c")),  # busy 20 us per word, RESET 1.5 ms
        (7, EmulatorConfig(firmware="c", lm629_busy_s=0.0, lm629_reset_busy_s=0.0)),
    ],
    ids=["busy-20us", "busy-0"],
)
def test_both_firmwares_answer_50k_random_and_mutated_frames_alike(
    seed: int, emulator: EmulatorConfig
) -> None:
    """Two runs of 50,000 frames (100,000 in all): run_streams raises Mismatch, with the last
    events, at the first reply, counter, flag, watchdog state or chip register that differs."""
    report = run_streams(seed, 50_000, Config(emulator=emulator))
    assert report.frames >= 50_000
    # The streams reached every documented RESULT, the watchdog, CAN and the chip comparisons.
    assert set(report.results) == {int(r) for r in Result}, report.results
    assert report.results[int(Result.BAD_CRC)] > 500
    assert report.watchdog_trips > 5
    assert report.can_frames > 1000
    assert report.chip_checks > 500


def test_a_difference_is_reported_with_the_events_before_it() -> None:
    """The harness itself can fail: a C board whose chip 1 differs is caught at once."""
    import helpers.firmware_diff as harness

    class Skewed(harness.Twin):
        def __init__(self, config: Config) -> None:
            super().__init__(config)
            self.worlds[1].chips[1].command(Command.STT)  # motor on: status 0x04, not 0x84

    original = harness.Twin
    harness.Twin = Skewed  # type: ignore[misc]
    try:
        with pytest.raises(harness.Mismatch, match="differ") as caught:
            run_streams(1, 2_000)
    finally:
        harness.Twin = original  # type: ignore[misc]
    assert "last events:" in str(caught.value)


def test_diff_report_counts_what_it_saw() -> None:
    report = run_streams(3, 300)
    assert isinstance(report, DiffReport) and report.frames >= 300 and report.reply_bytes > 0


# --- docs/protocol_vectors.json through the C core ------------------------------------------


class Rig:
    """A board (``firmware``) in a state a vector needs; ``send`` returns its reply bytes."""

    def __init__(self, firmware: str, *, simulator: bool = True, start: Pose2D | None = None):
        self.settings = emulator_settings(with_firmware(Config(), firmware))
        self.world = EmulatedWorld(self.settings, start)
        if firmware == "c":
            self.fw: Any = CBoardFirmware(self.world, self.settings, simulator=simulator)
        else:
            assert simulator, "the Python firmware is always a simulator"
            self.fw = make_firmware(self.world, self.settings)

    def chip(self, axis: int) -> Lm629Chip:
        return self.world.chips[axis]

    def send(self, wire: bytes | str, t_s: float = 0.0) -> bytes:
        return self.fw.receive(bytes.fromhex(wire) if isinstance(wire, str) else wire, t_s)

    def request(self, name: str, t_s: float = 0.0) -> bytes:
        return self.send(VECTORS[name]["hex"], t_s)


def _hex(name: str) -> bytes:
    return bytes.fromhex(VECTORS[name]["hex"])


def _motors_on(rig: Rig) -> None:
    for axis in (0, 1):
        rig.chip(axis).command(Command.STT)  # motor on, trajectory complete kept: status 0x04


def _read_encoders(rig: Rig) -> bytes:
    _motors_on(rig)
    rig.chip(0).sample(12345)
    rig.chip(1).sample(-12345)
    rig.send(encode_request(ClearFlagsRequest(int(BoardFlag.RESET)), 0))
    return rig.request("read-encoders-request", 1.0)


def _cycle(rig: Rig) -> bytes:
    for axis, raw in ((0, 0x7FFFFFF0), (1, -(1 << 31))):
        rig.chip(axis).command(Command.RSTI, b"\x00\x00")  # status 0x80
        rig.chip(axis).sample(raw)
    rig.send(encode_request(ClearFlagsRequest(0xFF), 0))
    return rig.request("cycle-request", 10.0)


def _board_status(rig: Rig) -> bytes:
    for seq in range(999):
        rig.send(encode_request(PingRequest(), seq & 0xFF))
    for seq in range(3):
        bad = bytearray(encode_request(PingRequest(), seq))
        bad[-1] ^= 0x40
        rig.send(bytes(bad))
    return rig.request("board-status-request")


def _chip_error(rig: Rig) -> bytes:
    chip = rig.chip(1)
    command = chip.command

    def rejects_ltrj(code: int, data: bytes = b"") -> bytes:  # a chip that refuses this LTRJ
        if code == Command.LTRJ:
            chip.bus_error("LTRJ refused")
            return b""
        return command(code, data)

    chip.command = rejects_ltrj  # type: ignore[method-assign]
    return rig.request("ltrj-axis1-request")


def _busy_timeout(rig: Rig) -> bytes:
    chip = rig.chip(0)
    chip.command(Command.RSTI, b"\x00\x00")
    chip.command(Command.STT)  # status 0x00
    chip.stuck_busy = True  # reads 0x01 from now on
    return rig.send(encode_frame(Frame(17, 1, int(Command.RESET))))


def _rdrp(rig: Rig) -> bytes:
    rig.chip(1).sample(-200)
    return rig.request("rdrp-request")


def _bad_crc(rig: Rig) -> bytes:
    wire = bytearray(encode_request(PingRequest(), 15))
    wire[-1] ^= 0x01
    return rig.send(bytes(wire))


# reply vector -> (how to get it, simulator board?)
REPLIES: dict[str, tuple[Callable[[Rig], bytes], bool]] = {
    "ping-reply": (lambda rig: rig.request("ping-request"), True),
    "set-watchdog-reply": (lambda rig: rig.request("set-watchdog-request"), True),
    "read-encoders-reply": (_read_encoders, True),
    "cycle-reply": (_cycle, False),
    "board-status-reply": (_board_status, False),
    "board-reset-reply": (lambda rig: rig.request("board-reset-request"), True),
    "sim-truth-reply": (lambda rig: rig.request("sim-truth-request", 2.0), True),
    "clear-flags-reply": (lambda rig: rig.request("clear-flags-request"), True),
    "ltrj-reply": (lambda rig: rig.request("ltrj-request"), True),
    "rdrp-reply": (_rdrp, True),
    "rdstat-reply": (lambda rig: rig.request("rdstat-request"), True),
    "chip-error-reply": (_chip_error, True),
    "bad-crc-reply": (_bad_crc, True),
    "unknown-command-reply": (lambda rig: rig.send(encode_frame(Frame(16, 0, 0x42))), True),
    "busy-timeout-reply": (_busy_timeout, True),
}
# request vectors answered 0x00 without a reply vector of their own
PLAIN_REQUESTS = ("lfil-request", "stt-request")
SIM_TRUTH_START = Pose2D(1.5, -0.25, 0.785398)


def _rig(firmware: str, name: str, simulator: bool) -> Rig:
    start = SIM_TRUTH_START if name == "sim-truth-reply" else None
    return Rig(firmware, simulator=simulator, start=start)


def _cases() -> list[Any]:
    cases = []
    for name, (_, simulator) in REPLIES.items():
        for firmware in FIRMWARES if simulator else ("c",):
            cases.append(pytest.param(name, firmware, id=f"{name}-{firmware}"))
    return cases


@pytest.mark.parametrize(("name", "firmware"), _cases())
def test_every_reply_vector_comes_out_of_the_firmware(name: str, firmware: str) -> None:
    """Each serial reply vector is exactly what the firmware sends to its request, in the
    state the vector describes (cycle-reply and board-status-reply: a real board, no simulator
    flag; the C core only)."""
    get, simulator = REPLIES[name]
    rig = _rig(firmware, name, simulator)
    assert get(rig).hex(" ") == VECTORS[name]["hex"]


@pytest.mark.parametrize("firmware", FIRMWARES)
@pytest.mark.parametrize("name", PLAIN_REQUESTS)
def test_requests_without_a_reply_vector_are_answered_ok(name: str, firmware: str) -> None:
    frame = Frame(**{k: v for k, v in VECTORS[name]["frame"].items() if k != "payload"},
                    payload=bytes.fromhex(VECTORS[name]["frame"]["payload"]))
    (reply,) = FrameDecoder().feed(Rig(firmware).request(name))
    assert (reply.seq, reply.addr, reply.op, reply.payload) == (
        frame.seq, frame.addr | REPLY_BIT, frame.op, b"\x00"
    )


def _can_exchange(rig: Rig, frames: list[dict[str, str]], t_s: float = 0.0) -> list[dict[str, str]]:
    out = []
    for piece in frames:
        for identifier, data in rig.fw.receive_can(int(piece["id"], 16),
                                                   bytes.fromhex(piece["data"]), t_s):
            out.append({"id": f"0x{identifier:03X}", "data": data.hex(" ")})
    return out


@pytest.mark.parametrize("firmware", FIRMWARES)
def test_can_vectors_round_trip(firmware: str) -> None:
    rig = Rig(firmware)
    ping = _can_exchange(rig, VECTORS["can-ping-request"]["can"])
    ping_reply = Frame(1, 0x80, 0x01, bytes.fromhex(VECTORS["ping-reply"]["frame"]["payload"]))
    assert ping == [{"id": f"0x{c.arbitration_id:03X}", "data": c.data.hex(" ")}
                    for c in can_frames(ping_reply)]

    rig = Rig(firmware)  # can-cycle-reply: board time 1 s, +12345 / -12345, status 0x04, sim
    rig.chip(0).sample(12345)
    rig.chip(1).sample(-12345)
    rig.send(encode_request(ClearFlagsRequest(int(BoardFlag.RESET)), 0))
    assert _can_exchange(rig, VECTORS["can-cycle-request"]["can"], 1.0) == \
        VECTORS["can-cycle-reply"]["can"]

    rig = Rig(firmware)
    (ltrj,) = _can_exchange(rig, VECTORS["can-ltrj-request"]["can"])
    assert ltrj == {"id": "0x31F", "data": "30 00"}  # SEQ 1, LAST, segment 0; RESULT 0x00

    rig = Rig(firmware)
    rig.chip(1).command(Command.STT)  # status 0x04
    request = can_frames(request_frame(ChipRequest(1, RDSTAT_OP), 2))
    frames = [{"id": f"0x{c.arbitration_id:03X}", "data": c.data.hex(" ")} for c in request]
    assert _can_exchange(rig, frames) == VECTORS["can-rdstat-reply"]["can"]


@pytest.mark.parametrize("firmware", FIRMWARES)
def test_stream_vectors(firmware: str) -> None:
    rig = Rig(firmware)
    replies = FrameDecoder().feed(rig.send(STREAMS["stream-garbage-then-ping"]["hex"]))
    # The SYNC with LEN 0xFF is answered 0x02 with the 3 bytes after LEN (a5 00 01) as its
    # header (docs/protocol.md section 5); then the PING, SEQ 1.
    assert [(r.seq, r.addr, r.op, r.payload[:1]) for r in replies] == [
        (0xA5, 0x80, 0x01, b"\x02"), (1, 0x80, 0x01, b"\x00")
    ]
    rig = Rig(firmware)
    replies = FrameDecoder().feed(rig.send(STREAMS["stream-bad-crc-then-ping"]["hex"]))
    assert [(r.seq, r.payload[:1]) for r in replies] == [(2, b"\x01"), (1, b"\x00")]
    status = decode_reply(FrameDecoder().feed(
        rig.send(encode_request(BoardStatusRequest(), 9)))[0])
    assert isinstance(status, BoardStatusReply) and status.crc_errors == 1


def test_every_vector_is_covered() -> None:
    covered = set(REPLIES) | set(PLAIN_REQUESTS) | {
        "ping-request", "set-watchdog-request", "read-encoders-request", "cycle-request",
        "board-status-request", "board-reset-request", "sim-truth-request", "clear-flags-request",
        "ltrj-request", "rdrp-request", "rdstat-request", "ltrj-axis1-request",
        "can-ping-request", "can-cycle-request", "can-cycle-reply", "can-ltrj-request",
        "can-rdstat-reply",
    }
    assert covered == set(VECTORS) and set(STREAMS) == {
        "stream-garbage-then-ping", "stream-bad-crc-then-ping"
    }


# --- what only the byte-level bus shows ----------------------------------------------------


def _c_board(**emulator: Any) -> tuple[EmulatedWorld, CBoardFirmware]:
    config = Config(emulator=dataclasses.replace(EmulatorConfig(firmware="c"), **emulator))
    settings = emulator_settings(config)
    world = EmulatedWorld(settings)
    return world, CBoardFirmware(world, settings)


def _ask(fw: Any, request: Request, seq: int, t_s: float) -> Reply:
    (frame,) = FrameDecoder().feed(fw.receive(encode_request(request, seq), t_s))
    return decode_reply(frame)


def test_the_c_firmware_waits_for_busy_and_never_writes_into_it() -> None:
    """Busy 100 us after every command byte and data word, 1.5 ms after RESET (the chip model's
    bus face ignores a write while busy, DS p22): a configure and cycles go through with every
    byte taken and RESET answered 0x00, not 0x05 (the final status read waits, DS p14)."""
    world, fw = _c_board(lm629_busy_s=100e-6, lm629_reset_busy_s=1.5e-3)
    lm = Config().lm629
    lfil = encode_lfil(LmFilter(lm.derivative_interval, kp=lm.kp, ki=lm.ki, kd=lm.kd, il=lm.il))
    t = 0.0
    for axis in (0, 1):
        for command, data in (
            (Command.RESET, b""),
            (Command.RSTI, b"\x00\x00"),
            (Command.LFIL, lfil),
            (Command.UDF, b""),
            (Command.LTRJ, encode_ltrj(velocity_trajectory(0, 600))),
            (Command.STT, b""),
        ):
            t += 1e-4  # faster than the chip's busy time: the firmware must wait
            assert _ask(fw, ChipRequest(axis, int(command), data), 1, t) == ChipReply(), command
    reply = _ask(fw, CycleRequest(65536, -65536), 2, t + 1e-4)
    assert isinstance(reply, EncodersReply)
    assert reply.status0 == reply.status1 == 0  # motors on, moving, no command error
    assert [bus.ignored_writes for bus in fw.buses] == [0, 0]
    assert world.chips[0].desired_velocity == 0  # velocity ramps from 0 with the samples
    world.advance(100)
    assert world.chips[0].desired_velocity == 100 * 600  # acceleration 600 per sample


def test_a_chip_stuck_busy_is_a_busy_timeout_after_5_ms_and_gets_nothing() -> None:
    world, fw = _c_board()
    world.chips[1].stuck_busy = True
    before = vars(world.chips[1]).copy()
    reply = _ask(fw, ChipRequest(1, int(Command.STT)), 3, 1.0)
    assert reply == ErrorReply(int(Result.BUSY_TIMEOUT), 0x84 | int(Status.BUSY))
    assert fw.buses[1].t_us >= 1_000_000 + 5_000  # the firmware polled for its 5 ms
    assert vars(world.chips[1]) == before and fw.buses[1].ignored_writes == 0
    cycle = _ask(fw, CycleRequest(1000, 1000), 4, 1.1)  # axis 0 is still commanded
    assert cycle == ErrorReply(int(Result.BUSY_TIMEOUT), 0x85)
    assert not world.chips[0].motor_off
    world.chips[1].stuck_busy = False
    assert isinstance(_ask(fw, ReadEncodersRequest(), 5, 1.2), EncodersReply)


@pytest.mark.parametrize("firmware", FIRMWARES)
def test_a_command_error_already_flagged_is_not_this_commands(firmware: str) -> None:
    """docs/protocol.md section 6: 0x04 only when status bit 1 was clear before the command and
    set after it; with the bit left set by an earlier error, a good command is answered 0x00."""
    rig = Rig(firmware)
    port12 = ChipRequest(0, int(Command.PORT12))  # LM628 only: the LM629 flags an error
    assert _ask(rig.fw, port12, 1, 0.0) == ErrorReply(int(Result.CHIP_COMMAND_ERROR), 0x86)
    assert _ask(rig.fw, port12, 2, 0.0) == ChipReply()  # bit 1 was already set: unknowable
    assert _ask(rig.fw, ChipRequest(0, int(Command.RSTI), b"\x00\x00"), 3, 0.0) == ChipReply()
    assert _ask(rig.fw, port12, 4, 0.0) == ErrorReply(int(Result.CHIP_COMMAND_ERROR), 0x82)


@pytest.mark.parametrize("firmware", FIRMWARES)
def test_a_cycle_refused_for_a_bad_value_does_not_end_the_stop_sequence(firmware: str) -> None:
    rig = Rig(firmware)
    fw = rig.fw
    _ask(fw, SetWatchdogRequest(10), 1, 0.0)
    _motors_on(rig)
    fw.tick(0.011)
    assert fw.watchdog.value == "stopping"
    bad = Frame(2, 0, int(BoardOp.CYCLE), (0x40000000).to_bytes(4, "big") + bytes(4))
    (reply,) = FrameDecoder().feed(fw.receive(encode_frame(bad), 0.0115))
    assert decode_reply(reply) == ErrorReply(int(Result.BAD_VALUE))
    assert fw.watchdog.value == "stopping"
    assert isinstance(_ask(fw, CycleRequest(0, 0), 3, 0.012), EncodersReply)
    assert fw.watchdog.value == "idle"  # an executed CYCLE takes control back


@pytest.mark.parametrize("firmware", FIRMWARES)
def test_damage_found_after_a_frame_timeout_is_counted_not_answered(firmware: str) -> None:
    """A SYNC with LEN 40 swallows a PING whose CRC is bad; 20 ms later the partial frame is
    given up and its bytes rescanned: the damaged PING is counted as a CRC error (BOARD_STATUS)
    but not answered, and a good PING behind it is (docs/protocol.md sections 4-5)."""
    rig = Rig(firmware)
    damaged = bytearray(encode_request(PingRequest(), 5))
    damaged[-1] ^= 0x10
    stream = bytes([SYNC, 40]) + bytes(damaged) + encode_request(PingRequest(), 6)
    assert rig.send(stream, 0.0) == b""
    late = FrameDecoder().feed(rig.fw.tick(0.0201))
    assert [(r.seq, r.payload[:1]) for r in late] == [(6, b"\x00")]
    status = _ask(rig.fw, BoardStatusRequest(), 7, 0.03)
    assert isinstance(status, BoardStatusReply) and status.crc_errors == 1


def test_a_real_board_has_no_simulator_flags_and_no_sim_truth() -> None:
    rig = Rig("c", simulator=False)
    ping = _ask(rig.fw, PingRequest(), 1, 0.0)
    assert isinstance(ping, PingReply) and not ping.simulator
    assert _ask(rig.fw, SimTruthRequest(), 2, 0.0) == ErrorReply(int(Result.UNKNOWN))
    cleared = _ask(rig.fw, ClearFlagsRequest(0xFF), 3, 0.0)
    assert cleared == ClearFlagsReply(0)


@pytest.mark.realtime
@pytest.mark.parametrize(
    ("env", "words"),
    [
        ({"CC": "/nonexistent/cc"}, "needs a C compiler"),
        ({"AMR_HIL_FIRMWARE_LIB": "/nonexistent/lib.so"}, "cannot load the C firmware"),
    ],
)
def test_no_compiler_or_library_is_one_line(
    env: dict[str, str], words: str, tmp_path: Path
) -> None:
    command = [*AMR_HIL, "run", "--lockstep", "--duration", "0.1",
               "--set", "emulator.firmware=c", "--log", str(tmp_path / "run.mcap")]
    done = subprocess.run(command, capture_output=True, text=True, timeout=60,
                          env={**os.environ, **env})
    assert done.returncode == 2
    assert done.stderr.count("\n") == 1 and words in done.stderr, done.stderr
