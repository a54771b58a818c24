"""The seeded faulty line (firmware_sim/faults.py) and its two front ends: the pyserial URL
handler ``faulty://`` and the python-can interface ``faulty``, in lockstep (deterministic, on
the virtual clock), over a real pty to the emulator, and over python-can's virtual bus."""

from __future__ import annotations

import itertools
import math
import re
import time
from pathlib import Path

import can
import pytest
import serial
from helpers import CanResponder, FakeFirmware
from helpers.paths import PATH_3_2

from amr_hil.config import BoardConfig, Config
from amr_hil.settings import board_settings, emulator_settings
from amr_hil_drivers.board import Board
from amr_hil_drivers.clock import LockstepLinkClock
from amr_hil_drivers.errors import LinkTimeout, PortOpenError
from amr_hil_drivers.messages import PingReply, PingRequest
from amr_hil_drivers.serial_link import SerialLink
from amr_hil_drivers.stats import LinkStats
from amr_hil_firmware_sim.can_faulty import FaultyBus, parse_channel
from amr_hil_firmware_sim.faults import FaultSpec, FaultSpecError, FaultyLine
from amr_hil_firmware_sim.lockstep import LockstepBoard
from amr_hil_firmware_sim.pty_server import RealTimeBoard, serving_in_thread
from amr_hil_firmware_sim.urlhandler import install_url_handler
from amr_hil_firmware_sim.urlhandler.protocol_faulty import parse_url

install_url_handler()
_names = itertools.count()
ONE_PERCENT = "flip=0.01&drop=0.01&delay=0.01&delay_ms=0-20&dup=0.005"
PROMPT = Config(board=BoardConfig(reply_timeout_s=0.02, retries=8))


def test_the_url_gives_the_faults_and_the_inner_url_verbatim() -> None:
    spec, inner = parse_url(
        "faulty://?flip=0.01&drop=0.02&delay=0.5&delay_ms=1-20&dup=0.005&seed=7"
        "&url=spy:///dev/ttyUSB0?file=x.txt&color"
    )
    assert spec == FaultSpec(0.01, 0.02, 0.5, (1.0, 20.0), 0.005, 7)
    assert inner == "spy:///dev/ttyUSB0?file=x.txt&color"
    assert parse_url("faulty://?url=amrsim://a") == (FaultSpec(), "amrsim://a")
    assert parse_channel("?drop=0.1&bus=socketcan:can0") == (
        FaultSpec(drop=0.1),
        "socketcan",
        "can0",
    )


@pytest.mark.parametrize(
    ("url", "said"),
    [
        ("faulty://?flip=1.5&url=loop://", "flip='1.5' must be a probability"),
        ("faulty://?drop=-0&url=loop://", None),  # -0 is 0: fine
        ("faulty://?drop=nan&url=loop://", "drop='nan' must be a probability"),
        ("faulty://?delay_ms=20-1&url=loop://", "delay_ms='20-1' must be LO-HI"),
        ("faulty://?delay_ms=x&url=loop://", "delay_ms='x'"),
        ("faulty://?seed=-1&url=loop://", "seed='-1' must be a whole number"),
        ("faulty://?seed=1.5&url=loop://", "seed='1.5'"),
        ("faulty://?jitter=1&url=loop://", "unknown option 'jitter'"),
        ("faulty://?flip=0.1&flip=0.2&url=loop://", "'flip' given twice"),
        ("faulty://?flip&url=loop://", "'flip' is not name=value"),
        ("faulty://?flip=0.1", "no url=INNER_URL"),
        ("faulty://loop://", "expected faulty://?OPTIONS&url=INNER_URL"),
        ("faulty://?url=faulty://?url=loop://", "faulty:// again"),
    ],
)
def test_a_bad_fault_option_is_one_line_naming_it(url: str, said: str | None) -> None:
    if said is None:
        parse_url(url)
        return
    with pytest.raises(FaultSpecError, match=said.replace("?", r"\?")) as caught:
        parse_url(url)
    assert "\n" not in str(caught.value)
    with pytest.raises(PortOpenError) as opening:  # through the driver: one line, the hint
        SerialLink.open(url)
    assert "faulty://?OPTIONS&url=INNER_URL" in str(opening.value)


def test_the_line_is_seeded_in_order_and_at_the_rates_asked() -> None:
    spec = FaultSpec(flip=0.01, drop=0.02, delay=0.05, delay_ms=(0.0, 20.0), dup=0.03, seed=5)
    runs = []
    for _ in range(2):
        line = FaultyLine(spec)
        runs.append([line.pass_chunk(20, i * 1e-3) for i in range(20_000)])
    assert runs[0] == runs[1]
    assert runs[0] != [FaultyLine(spec, stream=1).pass_chunk(20, i * 1e-3) for i in range(20_000)]
    verdicts = runs[0]
    n = len(verdicts)
    assert abs(sum(v.copies == 0 for v in verdicts) / n - 0.02) < 0.005
    assert abs(sum(v.copies == 2 for v in verdicts) / n - 0.03 * 0.98) < 0.006
    flips = sum(len(v.flips) for v in verdicts)
    assert abs(flips / (20 * n) - 0.01) < 0.002
    kept = [v for v in verdicts if v.copies]
    late = [v.release_s - i * 1e-3 for i, v in enumerate(verdicts) if v.copies]
    assert max(late) <= 0.02 + 1e-9 and sum(x > 0 for x in late) / n > 0.04
    releases = [v.release_s for v in kept]
    assert releases == sorted(releases)  # a line does not reorder


def _lockstep_run(url_options: str, cycles: int) -> tuple[LinkStats, list[tuple[int, int]], int]:
    config = PROMPT  # 9 attempts of 20 ms stay within the 0.2 s watchdog
    with LockstepBoard(emulator_settings(config)).register(f"faults{next(_names)}") as lockstep:
        url = f"faulty://?{url_options}&url=amrsim://{lockstep.name}"
        link_clock = LockstepLinkClock(lockstep.clock)
        failed = 0
        readings = []
        with Board.open_serial(url, board_settings(config), clock=link_clock) as board:
            board.configure()
            t = lockstep.clock.now_s()
            for _ in range(cycles):
                t += 0.01
                lockstep.clock.sleep_until(t)
                try:
                    reply = board.cycle(0.3, 0.3)
                except LinkTimeout:
                    failed += 1
                    continue
                readings.append((reply.board_time_us, reply.left_counts))
            return board.stats, readings, failed


@pytest.mark.slow  # four lockstep runs of 300 cycles
def test_lockstep_faults_are_deterministic_by_seed() -> None:
    first = _lockstep_run(f"{ONE_PERCENT}&seed=3", 300)
    again = _lockstep_run(f"{ONE_PERCENT}&seed=3", 300)
    other = _lockstep_run(f"{ONE_PERCENT}&seed=4", 300)
    assert first == again
    assert first[0].retries > 10 and first[0].crc_errors > 5  # the faults did happen
    assert other[0] != first[0]
    clean = _lockstep_run("seed=3", 300)
    assert clean[0].retries == clean[2] == 0 and len(clean[1]) == 300


def test_a_lost_reply_costs_its_timeout_in_virtual_time_not_wall_time() -> None:
    config = Config()
    with LockstepBoard(emulator_settings(config)).register(f"faults{next(_names)}") as lockstep:
        url = f"faulty://?drop=1&url=amrsim://{lockstep.name}"
        board = Board.open_serial(
            url, board_settings(config), clock=LockstepLinkClock(lockstep.clock)
        )
        with pytest.raises(LinkTimeout):
            wall = time.monotonic()
            try:
                board.ping()
            finally:
                wall = time.monotonic() - wall
                board.close()
        # Tried until board.link_loss_s passed without a valid exchange, in virtual time.
        assert lockstep.clock.now_s() >= config.board.link_loss_s
        assert wall < 1.0  # LockstepLinkClock's 2 s stall guard never had to fire


@pytest.mark.parametrize("budget_s", [0.0005, 0.003, 0.009])
def test_a_request_with_a_deadline_gives_up_at_it_not_a_poll_later(budget_s: float) -> None:
    # The port polls every 10 ms; a control cycle's exchange that waited out the whole poll
    # overran its 9 ms budget by up to 10 ms, and the next cycle's slot was lost with it.
    with LockstepBoard(emulator_settings(Config())).register(f"faults{next(_names)}") as lockstep:
        url = f"faulty://?drop=1&url=amrsim://{lockstep.name}"
        link = SerialLink.open(url, clock=LockstepLinkClock(lockstep.clock))
        with link:
            assert link.port.timeout == 0.01
            start_s = link.now_s()
            with pytest.raises(LinkTimeout):
                link.request(PingRequest(), deadline_s=start_s + budget_s)
            assert start_s + budget_s <= link.now_s() <= start_s + budget_s + 1e-4
            assert link.port.timeout == 0.01  # the poll is back for the next request


@pytest.mark.realtime
def test_faults_over_a_real_pty_to_the_emulator() -> None:
    board = RealTimeBoard(emulator_settings(Config()))
    with serving_in_thread(board) as path:
        url = f"faulty://?flip=0.02&drop=0.02&delay=0.02&dup=0.02&seed=1&url={path}"
        link = SerialLink.open(url, reply_timeout_s=0.05, retries=10)
        try:
            answered = sum(isinstance(link.request(PingRequest()), PingReply) for _ in range(200))
            stats = link.stats
            port = link.port
        finally:
            link.close()
    assert answered == 200
    assert stats.retries > 0 and stats.crc_errors + stats.board_crc_errors > 0
    assert isinstance(port, serial.SerialBase)
    assert port.to_board.counts.flipped_bytes > 0  # type: ignore[attr-defined]
    assert port.from_board.counts.duplicated > 0  # type: ignore[attr-defined]


@pytest.mark.slow  # three lockstep runs of 300 cycles
def test_can_faults_in_lockstep_are_deterministic_by_seed() -> None:
    def run(seed: int) -> tuple[LinkStats, int]:
        config = PROMPT
        with LockstepBoard(emulator_settings(config)).register(f"faults{next(_names)}") as lockstep:
            channel = f"?{ONE_PERCENT}&seed={seed}&bus=amrsim:{lockstep.name}"
            link_clock = LockstepLinkClock(lockstep.clock)
            failed = 0
            settings = board_settings(config)
            with Board.open_can("faulty", channel, settings, clock=link_clock) as board:
                board.configure()
                t = lockstep.clock.now_s()
                for _ in range(300):
                    t += 0.01
                    lockstep.clock.sleep_until(t)
                    try:
                        board.cycle(0.3, 0.3)
                    except LinkTimeout:
                        failed += 1
                return board.stats, failed

    first, again = run(2), run(2)
    assert first == again
    assert first[0].retries > 5 and first[0].dropped_segments > 0
    assert run(3) != first


def test_can_faults_in_front_of_a_wall_clock_bus() -> None:
    responder = CanResponder(FakeFirmware(), "faulty-virtual")
    try:
        bus = can.Bus(interface="faulty", channel="?dup=1&seed=1&bus=virtual:faulty-virtual")
        assert isinstance(bus, FaultyBus)
        from amr_hil_drivers.can_link import CanLink

        link = CanLink(bus, reply_timeout_s=0.2, retries=0)
        try:
            for _ in range(5):
                assert isinstance(link.request(PingRequest()), PingReply)
            stats = link.stats
        finally:
            link.close()
    finally:
        responder.close()
    assert stats.retries == 0
    assert stats.duplicate_replies + stats.stale_replies >= 4  # every frame came twice
    assert len(responder.board.frames) == 5 * 2  # and so did every request


def test_a_bad_can_fault_channel_is_one_line() -> None:
    with pytest.raises(PortOpenError, match="no bus=INTERFACE:CHANNEL") as caught:
        from amr_hil_drivers.can_link import CanLink

        CanLink.open("faulty", "?drop=0.1")
    assert "\n" not in str(caught.value)


@pytest.mark.parametrize(
    ("options", "during"),
    [
        ("drop=1", "PING"),  # nothing gets through
        # The 5 % line, seed 1: configure() loses the link (it said "error:", exit 2).
        ("flip=0.05&drop=0.05&delay=0.05&dup=0.025&seed=1", "axis 0"),
    ],
)
def test_a_link_lost_before_the_loop_is_a_link_fault_not_a_user_error(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], options: str, during: str
) -> None:
    from amr_hil.cli import main

    name = f"faults{next(_names)}"
    url = f"faulty://?{options}&url=amrsim://{name}"
    status = main(["run", "--lockstep", "--port", url, "--log", str(tmp_path / "x.mcap")])
    err = capsys.readouterr().err.strip().splitlines()
    assert status == 3, err
    assert len(err) == 1 and err[0].startswith("amr-hil run: link to the board lost: ")
    assert during in err[0] and "error:" not in err[0]


@pytest.mark.slow  # a logged lockstep run
def test_a_run_that_loses_its_link_logs_the_final_counters_and_the_message(
    tmp_path: Path,
) -> None:
    # Issue 12 item 6: a run that died of timeouts replayed as "retries 0, timeouts 0".
    from amr_hil.control import MotionController
    from amr_hil.log import RunLog, RunLogWriter
    from amr_hil.log import topics as T
    from amr_hil.loop import ControlLoop, LoopOptions
    from amr_hil.path import load_path
    from amr_hil.replay.data import load_run
    from amr_hil.replay.summary import summarize
    from amr_hil.safety import StopReason

    config = Config()
    path = load_path(PATH_3_2)
    file = tmp_path / "lost.mcap"
    with LockstepBoard(emulator_settings(config)).register(f"faults{next(_names)}") as lockstep:
        url = f"faulty://?seed=1&url=amrsim://{lockstep.name}"
        clock = LockstepLinkClock(lockstep.clock)
        with Board.open_serial(url, board_settings(config), clock=clock) as board:
            board.configure()
            port = board.link.port

            def cut(progress: object) -> None:  # the cable is pulled 2 s into the run
                if progress.t_s >= 2.0:  # type: ignore[attr-defined]
                    port.to_board = FaultyLine(FaultSpec(drop=1.0))  # type: ignore[attr-defined]

            with RunLogWriter(file, config=config, path=path, versions={}, threaded=False) as log:
                result = ControlLoop(
                    board=board,
                    controller=MotionController(path, config),
                    clock=lockstep.clock,
                    log=log,
                    config=config,
                    path=path,
                    options=LoopOptions.from_config(config, truth_every=1, link_every=0),
                    progress=cut,
                ).run()
    assert result.stop.reason is StopReason.LINK_FAULT
    assert re.search("no valid (CYCLE )?exchange for 0.15 s", result.stop.message)
    messages = RunLog(file, progress=False).read_all([T.LINK, T.EVENTS])
    links = [m.data for m in messages if m.topic == T.LINK]
    assert len(links) == 1 and links[0]["timeouts"] > 0  # link_every=0: only the final one
    end = [m.data for m in messages if m.topic == T.EVENTS and m.data["event"] == "end"]
    assert end[-1]["reason"] == "link_fault" and end[-1]["detail"] == result.stop.message
    s = summarize(load_run(file, progress=False))
    assert s.link["timeouts"] == links[0]["timeouts"] and s.ended.startswith("link_fault: ")


@pytest.mark.slow  # the whole 3.2 path through the CLI in lockstep
def test_the_section_3_2_path_rides_through_one_percent_faults_in_lockstep(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    # Issue 12's line at 1 %: flips per byte, drops, 0-20 ms delays per chunk, duplicates at
    # 0.5 %; before, one cycle's failed exchange ended the run (exit 3 in about 30 % of runs).
    # bench/faults.py runs 10 seeds and the pty; this is one seed.
    from amr_hil.cli import main
    from amr_hil.log import RunLog
    from amr_hil.log import topics as T
    from amr_hil.path import load_path

    name = f"faults{next(_names)}"
    url = f"faulty://?{ONE_PERCENT}&seed=1&url=amrsim://{name}"
    log_file = tmp_path / "one_percent.mcap"
    status = main(["run", "--lockstep", "--port", url, "--log", str(log_file)])
    out = capsys.readouterr().out
    assert status == 0, out
    messages = RunLog(log_file, progress=False).read_all([T.TRUTH, T.LOOP_TIMING, T.LINK])
    truth = [m.data["pose"]["position"] for m in messages if m.topic == T.TRUTH][-1]
    last = load_path(PATH_3_2).motions[-1]
    assert math.hypot(truth["x"] - last.x_m, truth["y"] - last.y_m) < 0.02
    missed = [m for m in messages if m.topic == T.LOOP_TIMING and m.data.get("missed")]
    final = [m.data for m in messages if m.topic == T.LINK][-1]
    assert len(missed) > 50 and final["retries"] > 500  # the faults did happen
    assert "missed exchanges" in out
