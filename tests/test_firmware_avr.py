"""The ATmega2560 firmware (firmware/ports/avr) as built by `make firmware`, run in simavr with
two LM629s modelled at its pins (docs/firmware.md).

Every request reaches the firmware as bytes on USART0's wire and every chip access is a bus
cycle on the pins, timed against the LM629's AC table. The tests need the Debian packages
gcc-avr, avr-libc, simavr and libsimavr-dev and are skipped, naming what is missing, without
them; with AMR_HIL_REQUIRE_FIRMWARE=1 (.ci/run sets it) a missing tool fails them instead.
They build the image first (avr-gcc, a few seconds): marked slow, make test-fast leaves them out.
"""

from __future__ import annotations

import dataclasses
import importlib.util
import json
import os
import re
import subprocess
import sys
from collections.abc import Callable, Iterator
from typing import Any

import pytest
from helpers.paths import PROTOCOL_VECTORS

from amr_hil.config import Config
from amr_hil.settings import board_settings
from amr_hil_drivers import messages
from amr_hil_drivers.board import Board
from amr_hil_drivers.codes import BoardFlag, PingFlag, Result
from amr_hil_drivers.framing import Frame, FrameDecoder, encode_frame
from amr_hil_drivers.lm629 import encode_lpes
from amr_hil_drivers.messages import (
    BoardRequest,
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
    decode_reply,
    encode_request,
)
from amr_hil_firmware_sim.simavr_board import (
    BUILD_DIR,
    PORT_DIR,
    FirmwarePaths,
    SimavrBoard,
    build_firmware,
    missing_tools,
)

DATA = json.loads(PROTOCOL_VECTORS.read_text())
SERIAL = {v["name"]: v for v in DATA["vectors"] if v["medium"] == "serial"}
STREAMS = {s["name"]: s for s in DATA["streams"]}
SIM = int(BoardFlag.SIMULATOR)
F_CPU_HZ = 16_000_000

pytestmark = pytest.mark.slow


def _require_tools(reason: str | None = None) -> None:
    reason = reason or missing_tools()
    if reason is None:
        return
    if os.environ.get("AMR_HIL_REQUIRE_FIRMWARE") == "1":
        pytest.fail(f"AMR_HIL_REQUIRE_FIRMWARE=1 but the AVR tools are missing: {reason}")
    pytest.skip(f"needs the AVR tool chain and simavr, missing: {reason}")


def test_a_missing_tool_skips_with_its_name_or_fails_in_ci(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    monkeypatch.delenv("AMR_HIL_REQUIRE_FIRMWARE", raising=False)
    with pytest.raises(pytest.skip.Exception, match=r"missing: avr-gcc \(gcc-avr\)"):
        _require_tools("avr-gcc (gcc-avr)")
    monkeypatch.setenv("AMR_HIL_REQUIRE_FIRMWARE", "1")
    with pytest.raises(pytest.fail.Exception, match=r"AMR_HIL_REQUIRE_FIRMWARE=1 .*avr-gcc"):
        _require_tools("avr-gcc (gcc-avr)")


@pytest.fixture(scope="module")
def paths() -> FirmwarePaths:
    _require_tools()
    return build_firmware()


@pytest.fixture
def board(paths: FirmwarePaths) -> Iterator[SimavrBoard]:
    with SimavrBoard(paths) as sim:
        yield sim


def _baud_module() -> Any:
    spec = importlib.util.spec_from_file_location("avr_baud", PORT_DIR / "baud.py")
    assert spec is not None and spec.loader is not None
    module = importlib.util.module_from_spec(spec)
    sys.modules[spec.name] = module  # dataclasses look their module up there
    spec.loader.exec_module(module)
    return module


def _reply(board: SimavrBoard, request: bytes, **kwargs: Any) -> Frame:
    exchange = board.exchange(request, **kwargs)
    assert len(exchange.frames) == 1, f"{request.hex(' ')} -> {exchange.reply.hex(' ')}"
    return exchange.frames[0]


def _ok(board: SimavrBoard, message: BoardRequest | ChipRequest, seq: int = 100) -> Any:
    reply = decode_reply(_reply(board, encode_request(message, seq)))
    assert not isinstance(reply, ErrorReply), reply.describe()
    return reply


def _message(spec: dict[str, Any]) -> Any:
    fields = {k: bytes.fromhex(v) if isinstance(v, str) else v for k, v in spec["fields"].items()}
    return getattr(messages, spec["type"])(**fields)


def _as_real_board(message: Any) -> Any:
    """A vector reply as a real board gives it: no simulator bit, no SIM_TRUTH."""
    if isinstance(message, PingReply):
        return dataclasses.replace(message, flags=message.flags & ~PingFlag.SIMULATOR)
    if isinstance(message, EncodersReply | BoardStatusReply | ClearFlagsReply):
        return dataclasses.replace(message, flags=message.flags & ~SIM)
    if isinstance(message, SimTruthReply):
        return ErrorReply(Result.UNKNOWN)
    return message


def _hex(name: str) -> bytes:
    return bytes.fromhex(SERIAL[name]["hex"])


# -- per-vector set-up: the state the documented reply describes ------------------------------


def _clear_flags(board: SimavrBoard) -> None:
    _ok(board, ClearFlagsRequest(0x03))


def _encoders_state(board: SimavrBoard) -> None:
    _clear_flags(board)
    board.chip(0).position = 12345
    board.chip(1).position = -12345
    board.chip(0).status = board.chip(1).status = 0x04


def _cycle_state(board: SimavrBoard) -> None:
    _clear_flags(board)
    for axis in (0, 1):
        _ok(board, ChipRequest(axis, 0x1D, b"\x00\x00"))  # RSTI: clears status bit 2
    board.chip(0).position = 0x7FFFFFF0
    board.chip(1).position = -(1 << 31)


def _thousand_frames(board: SimavrBoard) -> None:
    """999 good frames and 3 CRC errors before the BOARD_STATUS request (the 1000th frame)."""
    for k in range(999):
        _reply(board, encode_request(PingRequest(), k & 0xFF))
    for k in range(3):
        wire = bytearray(encode_request(PingRequest(), k))
        wire[-1] ^= 0x01
        assert decode_reply(_reply(board, bytes(wire))) == ErrorReply(Result.BAD_CRC)


def _bad_crc_ping() -> bytes:
    wire = bytearray(encode_request(PingRequest(), 15))
    wire[-2] ^= 0x10
    return bytes(wire)


@dataclasses.dataclass(frozen=True)
class Case:
    reply: str | None
    """The reply vector compared against (None: an ok reply without data)."""
    request: bytes
    setup: Callable[[SimavrBoard], None] = lambda board: None
    after: Callable[[SimavrBoard], None] = lambda board: None
    request_vector: str | None = None


def _after_reset(board: SimavrBoard) -> None:
    board.run_for(0.005)
    for axis in (0, 1):
        assert board.chip(axis).command_count(0x00) == 1
        assert board.chip(axis).status == 0x84


def _after_cycle(board: SimavrBoard) -> None:
    for axis, word in ((0, 534035), (1, -534035)):
        chip = board.chip(axis)
        assert (chip.velocity, chip.forward) == (abs(word), word >= 0)
        assert (chip.motor_off, chip.mode) == (0, 1)  # motor on, velocity mode


def _after_stt(board: SimavrBoard) -> None:
    assert board.chip(1).command_count(0x01) == 1 and board.chip(1).motor_off == 0


CASES: dict[str, Case] = {
    "ping": Case("ping-reply", _hex("ping-request"), request_vector="ping-request"),
    "set-watchdog": Case(
        "set-watchdog-reply", _hex("set-watchdog-request"), request_vector="set-watchdog-request"
    ),
    "read-encoders": Case(
        "read-encoders-reply", _hex("read-encoders-request"), _encoders_state,
        request_vector="read-encoders-request",
    ),
    "cycle": Case(
        "cycle-reply", _hex("cycle-request"), _cycle_state, _after_cycle,
        request_vector="cycle-request",
    ),
    "board-status": Case(
        "board-status-reply", _hex("board-status-request"), _thousand_frames,
        request_vector="board-status-request",
    ),
    "board-reset": Case(
        "board-reset-reply", _hex("board-reset-request"), after=_after_reset,
        request_vector="board-reset-request",
    ),
    "sim-truth": Case(
        "sim-truth-reply", _hex("sim-truth-request"), request_vector="sim-truth-request"
    ),
    "clear-flags": Case(
        "clear-flags-reply", _hex("clear-flags-request"), request_vector="clear-flags-request"
    ),
    "ltrj": Case("ltrj-reply", _hex("ltrj-request"), request_vector="ltrj-request"),
    "lfil": Case(None, _hex("lfil-request"), request_vector="lfil-request"),
    "stt": Case(None, _hex("stt-request"), after=_after_stt, request_vector="stt-request"),
    "rdrp": Case(
        "rdrp-reply", _hex("rdrp-request"), lambda b: setattr(b.chip(1), "position", -200),
        request_vector="rdrp-request",
    ),
    "rdstat": Case("rdstat-reply", _hex("rdstat-request"), request_vector="rdstat-request"),
    "chip-error": Case(
        "chip-error-reply", _hex("ltrj-axis1-request"),
        lambda b: setattr(b.chip(1), "reject_code", 0x1F), request_vector="ltrj-axis1-request",
    ),
    "bad-crc": Case("bad-crc-reply", _bad_crc_ping()),
    "unknown-command": Case("unknown-command-reply", encode_frame(Frame(16, 0, 0x42))),
    "busy-timeout": Case(
        "busy-timeout-reply", encode_request(ChipRequest(0, 0x00), 17),
        lambda b: setattr(b.chip(0), "stuck_busy", 1),
    ),
}  # fmt: skip


def test_every_serial_vector_is_run_through_the_firmware() -> None:
    used = {c.reply for c in CASES.values()} | {c.request_vector for c in CASES.values()}
    assert set(SERIAL) <= used, sorted(set(SERIAL) - used)


@pytest.mark.parametrize("name", list(CASES))
def test_protocol_vector_through_the_avr_firmware(paths: FirmwarePaths, name: str) -> None:
    """The documented reply, as a real board gives it (no simulator bit; SIM_TRUTH is 0x03;
    the board time is its own), to the documented request, bit for bit otherwise."""
    case = CASES[name]
    with SimavrBoard(paths) as board:
        case.setup(board)
        frame = _reply(board, case.request)
        got = decode_reply(frame)
        documented: Any = None
        expected: Any = ChipReply(b"")
        if case.reply is not None:
            vector = SERIAL[case.reply]
            documented = _message(vector["message"])
            expected = _as_real_board(documented)
            fields = vector["frame"]
            assert (frame.seq, frame.addr, frame.op) == (
                fields["seq"],
                fields["addr"],
                fields["op"],
            )
        if isinstance(expected, EncodersReply):
            assert 0 < got.board_time_us <= board.now_s() * 1e6
            expected = dataclasses.replace(expected, board_time_us=got.board_time_us)
        assert got == expected
        if case.reply is not None and expected == documented:
            assert encode_frame(frame) == _hex(case.reply)  # the documented bytes exactly
        case.after(board)
        assert board.counters().total_violations == 0


@pytest.mark.parametrize("name", list(STREAMS))
def test_stream_vector_through_the_avr_firmware(board: SimavrBoard, name: str) -> None:
    stream = STREAMS[name]
    board.send(bytes.fromhex(stream["hex"]))
    board.run_for(0.005)
    frames = FrameDecoder().feed(bytes(b for b, _ in board.receive()))
    replies = [decode_reply(f) for f in frames]
    errors = [r.result for r in replies if isinstance(r, ErrorReply)]
    assert len(replies) - len(errors) == stream["frames"]
    assert replies[-1] == PingReply(1, 1, 0, 0)
    # the damage is answered where section 5 says so (header bytes with a valid ADDR)
    assert errors.count(Result.BAD_CRC) <= stream["crc_errors"]
    assert errors.count(Result.BAD_LENGTH) <= stream["oversized"]
    assert len(errors) == errors.count(Result.BAD_CRC) + errors.count(Result.BAD_LENGTH)
    status = _ok(board, BoardStatusRequest())
    assert (status.frames_received, status.crc_errors) == (
        stream["frames"] + 1,
        stream["crc_errors"],
    )


# -- the host driver against the AVR firmware ------------------------------------------------


def test_configure_and_cycle_through_the_host_driver(board: SimavrBoard) -> None:
    """Board.configure() (no 0x04 from any chip) and Board.cycle() over the simavr:// port."""
    settings = board_settings(Config())
    board.register("avr-cycle")
    with Board.open_serial("simavr://avr-cycle", settings, clock=board.now_s) as host:
        assert host.ping().simulator is False
        host.configure()
        flt = settings.filter
        for axis in (0, 1):
            chip = board.chip(axis)
            assert (chip.kp, chip.ki, chip.kd, chip.il) == (flt.kp, flt.ki, flt.kd, flt.il)
            assert (chip.pe_limit, chip.pe_stop) == (settings.position_error_limit, 1)
            assert chip.acceleration == settings.units.acceleration_word(
                settings.wheel_accel_max_mps2
            )
            chip.stalled = 1  # positions hold still, so the reply must show exactly these
        board.chip(0).position, board.chip(1).position = 123456, -654321
        reply = host.cycle(0.3, 0.3)
        words = settings.wheels.to_axes(
            settings.units.velocity_word(0.3), settings.units.velocity_word(0.3)
        )
        for axis, word in enumerate(words):
            chip = board.chip(axis)
            assert (chip.velocity, chip.forward, chip.motor_off) == (abs(word), word >= 0, 0)
        by_axis = {settings.wheels.left_axis: reply.left_counts,
                   settings.wheels.right_axis: reply.right_counts}  # fmt: skip
        assert by_axis == {0: 123456, 1: -654321}
        assert (reply.left_status, reply.right_status, reply.board_flags) == (0, 0, 0)
    for axis in (0, 1):
        assert board.chip(axis).motor_off == 1  # the driver's exit: smooth stop, motor off
    assert board.counters().total_violations == 0


@pytest.mark.parametrize("busy_us", [0, 20, 100])
def test_bus_timing_and_busy_waits_hold_at_every_busy_time(
    paths: FirmwarePaths, busy_us: int
) -> None:
    with SimavrBoard(paths).register(f"avr-busy-{busy_us}") as board:
        for axis in (0, 1):
            board.chip(axis).busy_ns = busy_us * 1000
        settings = board_settings(Config())
        with Board.open_serial(f"simavr://avr-busy-{busy_us}", settings, clock=board.now_s) as host:
            host.configure()
            for _ in range(10):
                host.cycle(0.2, -0.1)
        counters = board.counters()
        assert counters.violations == dict.fromkeys(counters.violations, 0)
        for axis in (0, 1):
            chip = board.chip(axis)
            assert (chip.busy_violations, chip.direction_errors, chip.reset_violations) == (0, 0, 0)
            if busy_us:
                assert chip.status_reads_busy > 0  # it waited, and never moved data while busy
        assert counters.log_errors == 0 and counters.avr_resets == 0


def test_the_timing_checker_catches_a_mistimed_image(paths: FirmwarePaths) -> None:
    """The harness's bus rules can fail: the same firmware with its delays cut to nothing."""
    build = BUILD_DIR / "mistimed"
    flags = "-DREAD_ACCESS_CYCLES=1 -DWR_PULSE_CYCLES=0 -DHOLD_CYCLES=0 -DHI_Z_CYCLES=0"
    subprocess.run(
        ["make", "-s", "-C", str(PORT_DIR), f"BUILD={build}", f"EXTRA_CFLAGS={flags}", "all"],
        check=True, capture_output=True,
    )  # fmt: skip
    mistimed = dataclasses.replace(paths, elf=build / "amr_board.elf")
    with SimavrBoard(mistimed) as board:
        _reply(board, _hex("ltrj-request"))
        violations = board.counters().violations
    assert violations["t10_read_access"] > 0
    assert violations["t14_wr_pulse"] > 0
    assert violations["t16_write_hold"] > 0


# -- the port: UART, clock, watchdogs, budget ------------------------------------------------


def test_baud_settings_minimise_the_error() -> None:
    """baud.py's choice against every UBRR in both modes (ATmega2560 USART equations)."""
    baud = _baud_module()
    for rate in (1_000_000, 115_200, 57_600, 250_000, 500_000, 9_600):
        chosen = baud.choose(F_CPU_HZ, rate)
        best = min(
            abs(F_CPU_HZ / ((8 if u2x else 16) * (ubrr + 1)) / rate - 1)
            for u2x in (0, 1) for ubrr in range(4096)
        )  # fmt: skip
        assert abs(chosen.error) == pytest.approx(best, abs=1e-12)
    fast, slow = baud.choose(F_CPU_HZ, 1_000_000), baud.choose(F_CPU_HZ, 115_200)
    assert (fast.u2x, fast.ubrr, fast.error) == (0, 0, 0.0)  # tie with U2X 1, UBRR 1: U2X 0
    # 16e6 / (8 * 17) = 117647.06 baud, +2.12 %
    assert (slow.u2x, slow.ubrr) == (1, 16) and slow.error == pytest.approx(0.021242, abs=1e-6)


@pytest.mark.parametrize(("jumper", "rate"), [(False, 1_000_000), (True, 115_200)])
def test_the_uart_runs_at_the_chosen_setting(paths: FirmwarePaths, jumper: bool, rate: int) -> None:
    chosen = _baud_module().choose(F_CPU_HZ, rate)
    with SimavrBoard(paths, jumper_115200=jumper) as board:
        assert board.uart_setting == (chosen.ubrr, chosen.u2x)
        assert board.uart_byte_cycles == 10 * (chosen.ubrr + 1) * (8 if chosen.u2x else 16)
        request = _hex("ping-request")
        exchange = board.exchange(request, host_baud=rate)
        assert decode_reply(exchange.frames[0]) == PingReply(1, 1, 0, 0)
        wire_s = 10 * len(request) / rate + 10 * len(exchange.reply) / chosen.actual_baud
        assert exchange.round_trip_s > wire_s
        other = 115_200 if rate == 1_000_000 else 1_000_000
        assert board.exchange(request, host_baud=other, timeout_s=0.01).frames == ()


def test_the_board_clock_counts_microseconds(board: SimavrBoard) -> None:
    """Timer1 at clk/8 across several of its 32.768 ms overflows: board time = AVR time, to
    within one pass of the main loop (the core stamps a poll when it starts)."""
    request = encode_request(ReadEncodersRequest(), 1)
    first = board.exchange(request)
    board.run_for(0.1)
    second = board.exchange(request)
    t1, t2 = (decode_reply(e.frames[0]).board_time_us for e in (first, second))
    elapsed_us = (second.sent_cycle - first.sent_cycle) / F_CPU_HZ * 1e6
    assert abs((t2 - t1) - elapsed_us) <= 50


def test_the_protocol_watchdog_stops_the_wheels_on_the_avr_clock(board: SimavrBoard) -> None:
    """Silence after a CYCLE: at the watchdog period a smooth stop, then motor off."""
    _ok(board, SetWatchdogRequest(50))
    for axis in (0, 1):
        _ok(board, ChipRequest(axis, 0x1F, bytes.fromhex("18 28 00 00 10 00 00 00 00 00")))
        _ok(board, ChipRequest(axis, 0x01))  # acceleration 0x1000 loaded, velocity 0
    _ok(board, CycleRequest(0x00080000, -0x00080000))
    start = board.now_s()
    board.run_for(0.045)
    assert [board.chip(a).mode for a in (0, 1)] == [1, 1]  # still driving before 50 ms
    board.run_until(board.cycles(start + 0.056))
    assert [board.chip(a).mode for a in (0, 1)] == [3, 3]  # stopping smoothly after it
    assert [board.chip(a).motor_off for a in (0, 1)] == [0, 0]
    board.run_for(0.2)  # 0x80000 / 0x1000 = 128 samples of 256 us to stand still
    assert [board.chip(a).motor_off for a in (0, 1)] == [1, 1]
    flags = _ok(board, ReadEncodersRequest()).flags
    assert flags & BoardFlag.WATCHDOG_EXPIRED


def test_an_avr_reset_holds_the_chips_in_reset(board: SimavrBoard) -> None:
    """The second line of safety: whatever resets the AVR (its watchdog, brown-out, the reset
    pin), its pins float, the RST pull-down resets both LM629s, the boot resets them again."""
    _cycle_state(board)
    _ok(board, CycleRequest(0x00080000, 0x00080000))
    assert board.chip(0).motor_off == 0
    board.reset()
    board.run_for(1e-6)
    assert [board.chip(a).in_reset for a in (0, 1)] == [1, 1]
    board.boot()
    assert [board.chip(a).motor_off for a in (0, 1)] == [1, 1]
    assert [board.chip(a).hardware_resets for a in (0, 1)] == [2, 2]
    assert _ok(board, BoardStatusRequest()).flags == BoardFlag.RESET
    assert board.counters().avr_resets == 1


WDTCSR = 0x60
WDE, WDTO_120MS = 0x08, 0x03


def test_the_avr_watchdog_is_armed_and_fed(board: SimavrBoard) -> None:
    assert board.data(WDTCSR) & 0x2F == WDE | WDTO_120MS
    board.run_for(0.5)
    for axis in (0, 1):
        board.chip(axis).stuck_busy = 1
    reply = decode_reply(_reply(board, encode_request(CycleRequest(0, 0), 1)))
    assert reply == ErrorReply(Result.BUSY_TIMEOUT, 0x85)  # 5 ms per axis: well inside
    assert board.counters().avr_resets == 0


def test_the_avr_watchdog_resets_a_stalled_loop(board: SimavrBoard) -> None:
    """A poll that never returns: CYCLEs every 5 ms while both chips stay busy (5 ms timeout
    each) keep the receive ring from ever draining; 125 ms later the AVR resets itself."""
    for axis in (0, 1):
        board.chip(axis).stuck_busy = 1
    for k in range(60):
        board.send(encode_request(CycleRequest(0, 0), k))
        board.run_for(0.005)
    assert board.counters().avr_resets >= 1
    assert [board.chip(a).hardware_resets >= 2 for a in (0, 1)] == [True, True]


def test_the_firmware_fits_its_budget(paths: FirmwarePaths) -> None:
    done = subprocess.run(["make", "-s", "-C", str(PORT_DIR), "size"], capture_output=True,
                          text=True, check=True)  # fmt: skip
    match = re.search(r"flash (\d+) of (\d+) bytes, static RAM (\d+) of (\d+) bytes", done.stdout)
    assert match, done.stdout
    flash, flash_budget, ram, ram_budget = map(int, match.groups())
    assert (flash_budget, ram_budget) == (16384, 1024)
    assert 0 < flash <= flash_budget and 0 < ram <= ram_budget
    over = subprocess.run(["make", "-s", "-C", str(PORT_DIR), "size", f"FLASH_BUDGET={flash - 1}"],
                          capture_output=True, text=True, check=False)  # fmt: skip
    assert over.returncode != 0 and "flash budget exceeded" in over.stdout


def test_lpes_turns_a_stalled_axis_off_and_cycle_leaves_it_off(board: SimavrBoard) -> None:
    """The stall test of docs/firmware.md on the model: a held rotor trips LPES, status bits 5
    and 7 come back in the CYCLE reply, and CYCLE does not restart that axis."""
    _cycle_state(board)
    for axis in (0, 1):
        _ok(board, ChipRequest(axis, 0x1A, encode_lpes(100)))
        _ok(board, ChipRequest(axis, 0x1F, bytes.fromhex("18 28 00 00 10 00 00 00 00 00")))
        _ok(board, ChipRequest(axis, 0x01))
    board.chip(1).stalled = 1
    _ok(board, CycleRequest(0x00100000, 0x00100000))
    board.run_for(0.05)
    reply = _ok(board, CycleRequest(0x00100000, 0x00100000))
    assert reply.status1 & 0xA0 == 0xA0 and board.chip(1).motor_off == 1
    assert reply.status0 & 0xA0 == 0 and board.chip(0).motor_off == 0
    ltrj_before = board.chip(1).command_count(0x1F)
    _ok(board, CycleRequest(0x00100000, 0x00100000))
    assert board.chip(1).command_count(0x1F) == ltrj_before and board.chip(1).motor_off == 1


def _vectors_script() -> Any:
    spec = importlib.util.spec_from_file_location("avr_vectors", PORT_DIR / "vectors.py")
    assert spec is not None and spec.loader is not None
    module = importlib.util.module_from_spec(spec)
    sys.modules[spec.name] = module
    spec.loader.exec_module(module)
    return module


def test_the_bring_up_vector_script_passes_on_the_avr_firmware(
    paths: FirmwarePaths, capsys: pytest.CaptureFixture[str]
) -> None:
    """docs/firmware.md step 1 and 2, run here against the simulated board."""
    script = _vectors_script()
    with SimavrBoard(paths, jumper_115200=True).register("avr-vectors"):
        assert script.main(["simavr://avr-vectors", "--baud", "115200", "--chips"]) == 0
        assert script.main(["simavr://avr-vectors"]) == 1  # 1,000,000 baud: nothing answers
    out = capsys.readouterr().out
    assert "15 of 15 vectors match" in out and "0 of 9 vectors match" in out


def test_the_bring_up_vector_script_tells_the_emulator_from_a_board(
    capsys: pytest.CaptureFixture[str],
) -> None:
    """The Python emulator says it is a simulator: the script, expecting a real board, fails."""
    from amr_hil.settings import emulator_settings
    from amr_hil_firmware_sim.lockstep import LockstepBoard

    script = _vectors_script()
    with LockstepBoard(emulator_settings(Config())).register("vectors-emulator"):
        assert script.main(["amrsim://vectors-emulator"]) == 1
    assert "FAIL ping" in capsys.readouterr().out
