"""The board's microcontroller: framing, CRC, replies, the cycle command, the watchdog.

Pure and clock-free: the front end (pty_server, slcan_server, lockstep) advances the world and
passes the board time in; nothing here reads a clock. The payloads are ``amr_hil_drivers.messages``
(one codec for host and board), the LM629 bytes go verbatim to the chips of
``amr_hil_firmware_sim.world.EmulatedWorld``. The C firmware (firmware/core, bound by
``amr_hil_firmware_sim.c_firmware.CBoardFirmware``) is the same design and answers alike byte for
byte (tests/test_firmware_diff.py); this module sees the chips only as that firmware does.

Use::

    firmware = BoardFirmware(world, settings)       # settings: EmulatorSettings
    out = firmware.receive(data, now_s)              # serial bytes in -> reply bytes out
    out += firmware.tick(now_s)                      # often: watchdog, stale partial frames
    frames = firmware.receive_can(can_id, data, now_s)   # CAN mapping: -> [(can_id, data)]
    firmware.next_event_s()                          # when tick must run next (lockstep)

Time is a free-running 32-bit microsecond counter, ``round(now_s * 1e6)``, as on the board.
``receive`` and ``tick`` are one pass of the board's main loop at that time: a partial frame
older than the frame timeout loses its SYNC, the bytes are scanned, then the watchdog runs.

Receiver (docs/protocol.md sections 4-5): ``amr_hil_drivers.framing.FrameDecoder``'s algorithm, one
byte at a time (``_rx_*``; fed in runs of bytes that cannot end a frame, for speed). Each held
byte keeps its arrival time and each candidate is timed from its own SYNC: a partial frame whose
SYNC arrived more than the frame timeout ago loses it, and so does every candidate behind it that
is as old. A scan runs when a byte arrives and when a partial frame times out; the first damage
one scan finds is reported: a CRC mismatch counted and answered 0x01 with the SEQ, ADDR and OP it
arrived with, an oversized LEN answered 0x02 with the three bytes after LEN (each on its own,
once they have come within the frame timeout of its SYNC), each only if ADDR is 0x00-0x02;
further damage in the same scan lies in bytes already judged and is neither counted nor answered.
A scan after a frame timeout answers no damage (its bytes belong to a frame given up on) but
counts its CRC mismatch.

Requests: every CRC-valid request gets exactly one reply, SEQ and OP echoed, ADDR bit 7 set; 0x02
bad length, 0x03 unknown command or address, 0x06 bad value (``amr_hil_drivers.codes.Result``);
frames with ADDR bit 7 set (replies) are ignored. The chips are used as the LM629 bus allows
(``_lm_command``): busy is polled before a command (a chip stuck busy answers 0x05 with its status
byte and is given nothing), and a command error (0x04) is known only from status bit 1, clear before
the command and set after it.

Board commands: PING (flags bit 0 = simulator), SET_WATCHDOG, READ_ENCODERS and CYCLE (which
leaves an axis alone that LPES turned off, see ``_cycle``; RDRP of both chips, then both status
bytes, and the board time of the request), BOARD_STATUS, BOARD_RESET (reply first, then RESET to
both chips, flags back to power-on: "reset" set), CLEAR_FLAGS (the simulator bit stays) and
SIM_TRUTH, which exists only in this simulator: the world's ground-truth pose, x and y in um and
theta in urad, saturated at the i32 range.

Watchdog (docs/protocol.md section 8). Power-on period ``settings.watchdog_s`` in whole ms; it
runs from the first request that feeds it (a board nobody has driven has nothing to stop), and
only those restart it (``feeds_watchdog``): an executed CYCLE, LTRJ, STT or RESET to a chip, and
SET_WATCHDOG, the explicit keep-alive. Reads, PING, BOARD_STATUS, CLEAR_FLAGS and SIM_TRUTH do not,
so a monitor polling the board does not keep a dead host's last command running. When it
expires: flag "watchdog expired" (bit 0, in every flags
byte until CLEAR_FLAGS), LTRJ stop-smoothly + STT on each chip whose motor is on, then, once both
desired velocities read 0 (polled every ``STOP_POLL_S``; at the latest after
``STOP_TIMEOUT_S``), LTRJ motor-off + STT on both. A CYCLE that is executed (not refused 0x02 or
0x06), or an STT or RESET to a chip, from the host hands control back to it.
"""

from __future__ import annotations

import binascii
from dataclasses import dataclass
from enum import Enum

from amr_hil_drivers.can_mapping import CanReassembler, can_frames, is_protocol_can_id
from amr_hil_drivers.codes import PROTOCOL_VERSION, BoardFlag, PingFlag, Result, Target
from amr_hil_drivers.errors import ProtocolError
from amr_hil_drivers.framing import (
    DEFAULT_FRAME_TIMEOUT_S,
    HEADER_SIZE,
    MAX_PAYLOAD,
    OVERHEAD,
    SYNC,
    Frame,
    encode_frame,
)
from amr_hil_drivers.lm629 import (
    RDSTAT_OP,
    Command,
    Status,
    TrajectoryControl,
    encode_ltrj,
    stop_trajectory,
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
    decode_request,
    reply_frame,
)
from amr_hil_firmware_sim.chip import Lm629Chip
from amr_hil_firmware_sim.settings import EmulatorSettings
from amr_hil_firmware_sim.world import EmulatedWorld

FIRMWARE_MAJOR = 1
FIRMWARE_MINOR = 0
STOP_POLL_S = 0.001
"""How often the watchdog's stop sequence looks at the chips [s]."""
STOP_TIMEOUT_S = 2.0
"""Motor off at the latest this long after a watchdog stop began [s]."""
FRAME_TIMEOUT_US = round(DEFAULT_FRAME_TIMEOUT_S * 1e6)
STOP_POLL_US = round(STOP_POLL_S * 1e6)
STOP_TIMEOUT_US = round(STOP_TIMEOUT_S * 1e6)
_U32 = 0xFFFFFFFF
_I32_MIN, _I32_MAX = -(1 << 31), (1 << 31) - 1
# LTRJ control words of CYCLE (velocity mode, velocity loaded, forward or not), from the codec.
_LTRJ_FORWARD = encode_ltrj(velocity_trajectory(1))[:2]
_LTRJ_REVERSE = encode_ltrj(velocity_trajectory(-1))[:2]
_LTRJ_STOP = encode_ltrj(stop_trajectory(TrajectoryControl.STOP_SMOOTHLY))
_LTRJ_OFF = encode_ltrj(stop_trajectory(TrajectoryControl.MOTOR_OFF))
_LPES_TRIPPED = int(Status.POSITION_ERROR | Status.MOTOR_OFF)
_BUSY = int(Status.BUSY)
_COMMAND_ERROR = int(Status.COMMAND_ERROR)
_MOTOR_OFF = int(Status.MOTOR_OFF)
_OK = int(Result.OK)
_BUSY_TIMEOUT = int(Result.BUSY_TIMEOUT)
_CHIP_ERROR = int(Result.CHIP_COMMAND_ERROR)
_SYNC = SYNC
_SYNC_BYTE = bytes((SYNC,))
_MAX_PAYLOAD = MAX_PAYLOAD
_OVERHEAD = OVERHEAD


@dataclass
class _BadLength:
    """The SEQ, ADDR and OP after an oversized LEN, being collected, and its SYNC's arrival."""

    header: bytearray
    since_us: int


class WatchdogState(Enum):
    IDLE = "idle"  # not armed (no frame yet, or period 0), or armed and not expired
    STOPPING = "stopping"  # expired: decelerating, motor off once stopped
    STOPPED = "stopped"  # expired: motors off


@dataclass(frozen=True)
class FirmwareStats:
    """Counters since power-on or BOARD_RESET (docs/protocol.md, BOARD_STATUS)."""

    frames_received: int
    crc_errors: int
    error_replies: int
    ignored_frames: int
    watchdog_trips: int


_FEEDING_CHIP_OPS = frozenset((int(Command.LTRJ), int(Command.STT), int(Command.RESET)))
_CONTROL_CHIP_OPS = frozenset((int(Command.STT), int(Command.RESET)))


def feeds_watchdog(request: Request) -> bool:
    """Whether ``request`` restarts the watchdog (docs/protocol.md section 8): only what the
    driving host sends to set the wheels' motion, CYCLE and LTRJ, STT or RESET to a chip, and
    SET_WATCHDOG, the explicit keep-alive (it starts the period it sets afresh). Reads, PING,
    BOARD_STATUS, CLEAR_FLAGS and SIM_TRUTH do not."""
    if isinstance(request, CycleRequest | SetWatchdogRequest):
        return True
    return isinstance(request, ChipRequest) and request.op in _FEEDING_CHIP_OPS


def takes_control(request: Request) -> bool:
    """Whether ``request`` ends the watchdog's own stop sequence: CYCLE, or STT or RESET to a
    chip (an LTRJ only loads; nothing moves until STT)."""
    if isinstance(request, CycleRequest):
        return True
    return isinstance(request, ChipRequest) and request.op in _CONTROL_CHIP_OPS


def _saturate_i32(value: float) -> int:
    """SIM_TRUTH's fields saturate at the i32 range (docs/protocol.md), they do not wrap."""
    return max(_I32_MIN, min(_I32_MAX, round(value)))


def board_time_us(now_s: float) -> int:
    """The board's microsecond clock at ``now_s`` (unwrapped; the board keeps its low 32 bits)."""
    return round(now_s * 1e6)


def sim_truth_words(world: EmulatedWorld) -> tuple[int, int, int]:
    """SIM_TRUTH's x [um], y [um], theta [urad] of the world's pose, saturated to i32."""
    pose = world.truth_pose()
    return (
        _saturate_i32(pose.x_m * 1e6),
        _saturate_i32(pose.y_m * 1e6),
        _saturate_i32(pose.theta_rad * 1e6),
    )


def _crc_ok(buf: bytearray, length: int) -> bool:
    """CRC-16/CCITT-FALSE = binascii.crc_hqx with init 0xFFFF (docs/protocol.md section 3)."""
    end = HEADER_SIZE + length
    return binascii.crc_hqx(buf[1:end], 0xFFFF) == (buf[end] << 8 | buf[end + 1])


class BoardFirmware:
    """The board firmware in front of ``world``'s two LM629 chips (see the module docstring)."""

    def __init__(self, world: EmulatedWorld, settings: EmulatorSettings) -> None:
        self.world = world
        self.settings = settings
        self._can = CanReassembler()
        self._rx = bytearray()
        self._rx_us: list[int] = []  # when each held byte arrived
        self._scan_reported = False
        self._scan_answers = True
        self._bad_lengths: list[_BadLength] = []
        self._now_us = 0
        self._out: list[bytes] = []
        self._reset_after_reply = False
        self._power_on()

    def _power_on(self) -> None:
        self.flags = int(BoardFlag.RESET | BoardFlag.SIMULATOR)
        self.watchdog_ms = round(self.settings.watchdog_s * 1000.0)
        self._armed = False
        self._last_request_us = 0
        self.watchdog = WatchdogState.IDLE
        self._stop_started_us = 0
        self._next_poll_us = 0
        self.frames_received = 0
        self.crc_errors = 0
        self.error_replies = 0
        self.ignored_frames = 0
        self.watchdog_trips = 0

    @property
    def watchdog_s(self) -> float:
        """The watchdog period [s] (0: off)."""
        return self.watchdog_ms / 1000.0

    @property
    def pending(self) -> int:
        """Bytes of an unfinished frame held (abandoned after the frame timeout)."""
        return len(self._rx)

    @property
    def stats(self) -> FirmwareStats:
        return FirmwareStats(
            self.frames_received,
            self.crc_errors,
            self.error_replies,
            self.ignored_frames,
            self.watchdog_trips,
        )

    # -- main loop ---------------------------------------------------------------------------

    def receive(self, data: bytes, now_s: float) -> bytes:
        """Bytes from the host at board time ``now_s``; returns the reply bytes (maybe none)."""
        self._now_us = board_time_us(now_s)
        self._rx_expire()
        self._rx_bytes(bytes(data))
        self._watchdog_run()
        return self._take_output()

    def tick(self, now_s: float) -> bytes:
        """The main loop without new bytes at ``now_s``: stale partial frame, watchdog; returns
        replies to frames that a stale partial hid."""
        self._now_us = board_time_us(now_s)
        self._rx_expire()
        self._watchdog_run()
        return self._take_output()

    def _take_output(self) -> bytes:
        out = b"".join(self._out)
        self._out.clear()
        return out

    def _send(self, frame: Frame) -> None:
        self._out.append(encode_frame(frame))

    # -- receiver (docs/protocol.md sections 4 and 5) ----------------------------------------

    def _rx_bytes(self, data: bytes) -> None:
        """Each byte as if fed alone: runs that cannot end a frame go in at once (see
        ``_run_length``), with the oversized-LEN headers taking their bytes first."""
        i, n = 0, len(data)
        while i < n:
            k = self._run_length(data, i)
            run = data[i : i + k]
            i += k
            if self._bad_lengths:
                self._collect_bad_lengths(run)
            if not self._rx and run[0] != _SYNC:
                continue  # garbage: each byte would be dropped by its own scan
            self._rx += run
            self._rx_us += [self._now_us] * k
            self._rx_scan()

    def _run_length(self, data: bytes, i: int) -> int:
        """Bytes of ``data[i:]`` whose scans, byte by byte, could decide nothing before the last:
        garbage up to the next SYNC; a SYNC and its LEN; the rest of a frame whose LEN is known."""
        rx = self._rx
        if len(rx) >= 2:
            return min(len(data) - i, _OVERHEAD + rx[1] - len(rx))
        if rx:
            return 1
        sync = data.find(_SYNC_BYTE, i)
        if sync < 0:
            return len(data) - i
        if sync > i:
            return sync - i
        if i + 1 < len(data) and data[i + 1] <= _MAX_PAYLOAD:
            return min(len(data) - i, _OVERHEAD + data[i + 1])
        return min(len(data) - i, 2)

    def _rx_expire(self) -> None:
        """Section 4 step 3: each partial frame whose SYNC is older than the frame timeout loses
        it."""
        while self._rx and (self._now_us - self._rx_us[0]) & _U32 > FRAME_TIMEOUT_US:
            self._rx_drop(1)
            self._rx_scan(answers=False)

    def _rx_drop(self, count: int) -> None:
        del self._rx[:count]
        del self._rx_us[:count]

    def _rx_scan(self, answers: bool = True) -> None:
        """FrameDecoder._scan on the held bytes; frames are handled as they are found."""
        self._scan_reported = False
        self._scan_answers = answers
        rx = self._rx
        while rx:
            sync = rx.find(_SYNC_BYTE)
            if sync < 0:
                self._rx_drop(len(rx))
                break
            if sync:
                self._rx_drop(sync)
            if len(rx) < 2:
                break
            length = rx[1]
            if length > _MAX_PAYLOAD:
                self._damage_oversized()
                self._rx_drop(1)
                continue
            total = _OVERHEAD + length
            if len(rx) < total:
                break
            if not _crc_ok(rx, length):
                self._damage_crc()
                self._rx_drop(1)
                continue
            frame = Frame.of_bytes(
                rx[2], rx[3], rx[4], bytes(rx[HEADER_SIZE : HEADER_SIZE + length])
            )
            self._rx_drop(total)
            reply = self._handle(frame)
            if reply is not None:
                self._send(reply)
            self._after_reply()

    def _damage_reply(self, seq: int, addr: int, op: int, result: Result) -> None:
        if addr > Target.AXIS1:
            return  # the header itself is damaged: nobody to answer
        self.error_replies += 1
        self._send(reply_frame(Frame(seq, addr, op), ErrorReply(int(result))))

    def _damage_crc(self) -> None:
        if self._scan_reported:
            return
        self._scan_reported = True
        self.crc_errors += 1
        if self._scan_answers:
            rx = self._rx
            self._damage_reply(rx[2], rx[3], rx[4], Result.BAD_CRC)

    def _damage_oversized(self) -> None:
        """An oversized LEN: answered 0x02 with the three bytes after LEN as SEQ ADDR OP once
        they have come within the frame timeout of its SYNC (those held now, the rest as they
        arrive), each on its own."""
        if self._scan_reported:
            return
        self._scan_reported = True
        if not self._scan_answers:
            return
        bad = _BadLength(bytearray(self._rx[2:5]), self._rx_us[0])
        if len(bad.header) == 3:
            self._damage_reply(bad.header[0], bad.header[1], bad.header[2], Result.BAD_LENGTH)
        else:
            self._bad_lengths.append(bad)

    def _collect_bad_lengths(self, data: bytes) -> None:
        """Received bytes complete the headers of earlier oversized LENs; one whose header did
        not come within the frame timeout of its SYNC is given up (like a timed-out frame)."""
        waiting: list[_BadLength] = []
        for bad in self._bad_lengths:
            if (self._now_us - bad.since_us) & _U32 > FRAME_TIMEOUT_US:
                continue
            bad.header += data[: 3 - len(bad.header)]
            if len(bad.header) == 3:
                self._damage_reply(bad.header[0], bad.header[1], bad.header[2], Result.BAD_LENGTH)
            else:
                waiting.append(bad)
        self._bad_lengths = waiting

    # -- CAN ---------------------------------------------------------------------------------

    def receive_can(
        self, arbitration_id: int, data: bytes, now_s: float
    ) -> list[tuple[int, bytes]]:
        """One CAN frame from the host (docs/protocol.md, CAN mapping); returns reply frames.

        Identifiers outside the mapping's table are other nodes' traffic: ignored, never
        answered (an 0x03 reply would put frames on identifiers this board does not own)."""
        if not is_protocol_can_id(arbitration_id):
            self.ignored_frames += 1
            return []
        frame = self._can.feed(arbitration_id, bytes(data), now_s)
        if frame is None:
            return []
        self._now_us = board_time_us(now_s)
        reply = self._handle(frame)
        self._after_reply()
        if reply is None:
            return []
        return [(f.arbitration_id, f.data) for f in can_frames(reply)]

    # -- requests ------------------------------------------------------------------------------

    def _handle(self, frame: Frame) -> Frame | None:
        """Execute one CRC-valid frame; the reply frame, or None for a frame that is a reply."""
        if frame.is_reply:
            self.ignored_frames += 1
            return None
        self.frames_received += 1
        try:
            request = decode_request(frame)
        except ProtocolError as err:
            self.error_replies += 1
            result = err.result if err.result is not None else Result.UNKNOWN
            return reply_frame(frame, ErrorReply(int(result)))
        if feeds_watchdog(request):
            self._armed = True
            self._last_request_us = self._now_us
            if takes_control(request):
                self.watchdog = WatchdogState.IDLE
        reply = self._execute(request)
        if isinstance(reply, ErrorReply):
            self.error_replies += 1
        self._reset_after_reply = isinstance(request, BoardResetRequest)
        return reply_frame(frame, reply)

    def _after_reply(self) -> None:
        """BOARD_RESET after its reply: RESET to both chips, the board back to power-on."""
        if self._reset_after_reply:
            self._reset_after_reply = False
            for chip in self.world.chips:
                _lm_command(chip, Command.RESET)
            self._power_on()

    def _execute(self, request: Request) -> Reply:
        if isinstance(request, ChipRequest):
            return self._chip_request(request)
        if isinstance(request, CycleRequest):
            return self._cycle(request)
        if isinstance(request, ReadEncodersRequest):
            return self._encoders()
        if isinstance(request, PingRequest):
            return PingReply(
                PROTOCOL_VERSION, FIRMWARE_MAJOR, FIRMWARE_MINOR, int(PingFlag.SIMULATOR)
            )
        if isinstance(request, SetWatchdogRequest):
            self.watchdog_ms = request.period_ms
            return AckReply()
        if isinstance(request, BoardStatusRequest):
            return BoardStatusReply(
                self.flags,
                self.watchdog_ms,
                self.frames_received & _U32,
                self.crc_errors & _U32,
            )
        if isinstance(request, ClearFlagsRequest):
            self.flags &= ~request.mask | int(BoardFlag.SIMULATOR)
            return ClearFlagsReply(self.flags)
        if isinstance(request, SimTruthRequest):
            x_um, y_um, theta_urad = sim_truth_words(self.world)
            return SimTruthReply(x_um, y_um, theta_urad, self._now_us & _U32)
        return AckReply()  # BOARD_RESET: acknowledged, then done by _after_reply

    def _chip(self, axis: int) -> Lm629Chip:
        return self.world.chips[axis]

    def _chip_request(self, request: ChipRequest) -> Reply:
        chip = self._chip(request.axis)
        if request.op == RDSTAT_OP:
            status = chip.read_status()
            if status & _BUSY:
                return ErrorReply(_BUSY_TIMEOUT, status)
            return ChipReply(bytes((status,)))
        result, status, data = _lm_command(chip, request.op, request.data)
        if result != _OK:
            return ErrorReply(result, status)
        return ChipReply(data)

    def _cycle(self, request: CycleRequest) -> Reply:
        """CYCLE: for each axis LTRJ (velocity mode, forward = sign >= 0, |word|) then STT if the
        chip accepted it; both axes are commanded even if one fails; then the positions.

        An axis the LM629 turned off for excessive position error (LPES: status bits 5 and 7)
        is not restarted: STT would turn its motor back on at the next cycle and hide the trip.
        The reply shows its status; RESET (``Board.configure``) brings it back."""
        error: ErrorReply | None = None
        for axis, word in enumerate((request.velocity0_word, request.velocity1_word)):
            chip = self._chip(axis)
            status = chip.read_status()
            if status & _BUSY:
                result = _BUSY_TIMEOUT
            elif status & _LPES_TRIPPED == _LPES_TRIPPED:
                continue
            else:
                prefix = _LTRJ_FORWARD if word >= 0 else _LTRJ_REVERSE
                result, status = _trajectory(chip, prefix + abs(word).to_bytes(4, "big"))
            if result != _OK and error is None:
                error = ErrorReply(result, status)
        return error or self._encoders()

    def _encoders(self) -> Reply:
        """RDRP of both chips, then both status bytes, and the board time of the request."""
        positions = []
        for chip in self.world.chips:
            result, status, data = _lm_command(chip, Command.RDRP)
            if result != _OK:
                return ErrorReply(result, status)
            positions.append(int.from_bytes(data, "big", signed=True))
        statuses = []
        for chip in self.world.chips:
            status = chip.read_status()
            if status & _BUSY:
                return ErrorReply(_BUSY_TIMEOUT, status)
            statuses.append(status)
        return EncodersReply(
            self._now_us & _U32, positions[0], positions[1], statuses[0], statuses[1], self.flags
        )

    # -- watchdog ------------------------------------------------------------------------------

    def next_event_s(self) -> float | None:
        """When ``tick`` has something to do next (watchdog expiry or a stop poll), if ever."""
        if self.watchdog is WatchdogState.STOPPING:
            return self._next_poll_us / 1e6
        if self.watchdog is WatchdogState.IDLE and self._armed and self.watchdog_ms:
            return (self._last_request_us + 1000 * self.watchdog_ms) / 1e6
        return None

    def _watchdog_run(self) -> None:
        now = self._now_us
        if (
            self.watchdog is WatchdogState.IDLE
            and self._armed
            and self.watchdog_ms
            and (now - self._last_request_us) & _U32 >= 1000 * self.watchdog_ms
        ):
            self._trip()
        if self.watchdog is WatchdogState.STOPPING and (now - self._next_poll_us) & _U32 < 1 << 31:
            self._poll_stop()

    def _trip(self) -> None:
        self.flags |= int(BoardFlag.WATCHDOG_EXPIRED)
        self.watchdog_trips += 1
        self.watchdog = WatchdogState.STOPPING
        self._stop_started_us = self._now_us
        self._next_poll_us = self._now_us + STOP_POLL_US
        for chip in self.world.chips:
            status = chip.read_status()
            if not status & (_BUSY | _MOTOR_OFF):
                _trajectory(chip, _LTRJ_STOP)

    def _poll_stop(self) -> None:
        stopped = True
        for chip in self.world.chips:
            result, _, data = _lm_command(chip, Command.RDDV)
            if result != _OK or any(data):
                stopped = False
        elapsed = (self._now_us - self._stop_started_us) & _U32
        if not stopped and elapsed < STOP_TIMEOUT_US:
            self._next_poll_us = self._now_us + STOP_POLL_US
            return
        for chip in self.world.chips:
            _trajectory(chip, _LTRJ_OFF)
        self.watchdog = WatchdogState.STOPPED


def _lm_command(chip: Lm629Chip, op: int, data: bytes = b"") -> tuple[int, int, bytes]:
    """One command as the LM629 bus shows it (DS p12, p21; firmware/core/amr_lm629.c): the
    RESULT, the status byte read after the command, the data read. Busy is polled first (the
    stuck-busy fault answers 0x05 and the chip is given nothing; otherwise every command of this
    model completes at once); 0x04 when status bit 1 is set after and was clear before."""
    before = chip.read_status()
    if before & _BUSY:
        return _BUSY_TIMEOUT, before, b""
    read = chip.command(op, data)
    after = chip.read_status()
    if after & _COMMAND_ERROR and not before & _COMMAND_ERROR:
        return _CHIP_ERROR, after, b""
    return _OK, after, read


def _trajectory(chip: Lm629Chip, ltrj: bytes) -> tuple[int, int]:
    """LTRJ with data ``ltrj``, then STT if it was accepted: (RESULT, status)."""
    result, status, _ = _lm_command(chip, Command.LTRJ, ltrj)
    if result != _OK:
        return result, status
    result, status, _ = _lm_command(chip, Command.STT)
    return result, status
