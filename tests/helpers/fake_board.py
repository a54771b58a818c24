"""The fake board, one per side of the link (neither duplicates the other).

``FakeFirmware`` is the board side: the firmware's end of docs/protocol.md, a small responder
built on the protocol codec with knobs to inject faults (silence, corrupted, late or wrong
replies, chip errors); it records every request. ``PtyResponder`` runs one behind the master end
of a real pty (the host opens ``path``); ``CanResponder`` runs one on a python-can ``virtual``
bus channel. The link and Board tests drive it through the real driver; board-level tests can
swap in the real emulator through their fixtures.

``FakeBoardPort`` is the host side: what the control loop sees of a ``Board``
(``amr_hil.loop.BoardPort``), with no protocol under it: ideal wheels on a virtual clock, the
driver's own reading type and fault classification, faults injected by time. The loop tests
use it.
"""

from __future__ import annotations

import os
import select
import threading
import time
import tty

import can

from amr_hil.config import Config
from amr_hil.kinematics import Pose2D, WheelSpeeds, integrate_arc, wheels_to_body
from amr_hil.settings import board_settings, wheel_units
from amr_hil_drivers.board import EncoderReading, TruthReading, reading_fault
from amr_hil_drivers.can_mapping import CanReassembler, can_frames
from amr_hil_drivers.clock import VirtualClock
from amr_hil_drivers.codes import BoardFlag, PingFlag, Result
from amr_hil_drivers.errors import ExchangeMissed, LinkTimeout, ProtocolError
from amr_hil_drivers.framing import Frame, FrameDecoder, encode_frame
from amr_hil_drivers.lm629 import (
    RDSTAT_OP,
    Command,
    Status,
    TrajectoryControl,
    decode_ltrj,
    wrap_i32,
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
    chip_reply_length,
    decode_request,
    reply_frame,
)

TIMEOUT_S = 0.03  # for tests that wait out timeouts on purpose
PATIENT_S = 0.25  # for tests that count exact attempts: a busy machine must not cause retries


class FakeFirmware:
    """The board side of docs/protocol.md with knobs for faults; records every request."""

    def __init__(self, *, simulator: bool = True) -> None:
        self.simulator = simulator
        self.decoder = FrameDecoder()
        self.lock = threading.Lock()
        self.flags = int(BoardFlag.RESET) | (int(BoardFlag.SIMULATOR) if simulator else 0)
        self.watchdog_ms = 200
        self.positions = [0, 0]
        self.statuses = [0x84, 0x84]
        self.velocities = [0, 0]
        self.loaded = [TrajectoryControl(0), TrajectoryControl(0)]
        self.time_us = 0
        self.requests: list[Request] = []
        self.frames: list[Frame] = []
        self.silent = False
        self.corrupt = 0
        self.bad_crc_replies = 0
        self.late = 0
        self.duplicate = 0
        self.wrong_op = False
        self.garbage = b""
        self.chip_errors: set[int] = set()
        self._held: list[Frame] = []

    def execute(self, request: Request) -> Reply:
        self.time_us += 1000
        if isinstance(request, ChipRequest):
            return self._chip(request)
        if isinstance(request, PingRequest):
            return PingReply(1, 0, 3, int(PingFlag.SIMULATOR) if self.simulator else 0)
        if isinstance(request, SetWatchdogRequest):
            self.watchdog_ms = request.period_ms
            return AckReply()
        if isinstance(request, CycleRequest):
            self.velocities = [request.velocity0_word, request.velocity1_word]
            for axis in (0, 1):
                self.positions[axis] += self.velocities[axis] >> 16
            return self.encoders()
        if isinstance(request, ReadEncodersRequest):
            return self.encoders()
        if isinstance(request, BoardStatusRequest):
            return BoardStatusReply(self.flags, self.watchdog_ms, len(self.frames), 0)
        if isinstance(request, BoardResetRequest):
            self.flags |= BoardFlag.RESET
            return AckReply()
        if isinstance(request, SimTruthRequest):
            if not self.simulator:
                return ErrorReply(Result.UNKNOWN)
            return SimTruthReply(1_500_000, -250_000, 785_398, self.time_us)
        if isinstance(request, ClearFlagsRequest):
            self.flags &= ~request.mask | int(BoardFlag.SIMULATOR)
            return ClearFlagsReply(self.flags)
        raise AssertionError(request)

    def encoders(self) -> EncodersReply:
        return EncodersReply(
            self.time_us, self.positions[0], self.positions[1], *self.statuses, self.flags
        )

    def _chip(self, request: ChipRequest) -> Reply:
        axis, op = request.axis, request.op
        if op in self.chip_errors:
            self.statuses[axis] |= Status.COMMAND_ERROR
            return ErrorReply(Result.CHIP_COMMAND_ERROR, self.statuses[axis])
        if op == RDSTAT_OP:
            return ChipReply(bytes((self.statuses[axis],)))
        if op == Command.RDRP:
            return ChipReply(self.positions[axis].to_bytes(4, "big", signed=True))
        if op == Command.RESET:
            self.statuses[axis] = 0x84
            self.positions[axis] = 0
        if op == Command.LTRJ:
            self.loaded[axis] = decode_ltrj(request.data).control
        if op == Command.STT:
            control = self.loaded[axis]
            if control & TrajectoryControl.MOTOR_OFF:
                self.statuses[axis] |= Status.MOTOR_OFF | Status.TRAJECTORY_COMPLETE
            elif control & TrajectoryControl.STOP_SMOOTHLY:
                self.statuses[axis] |= Status.TRAJECTORY_COMPLETE  # stops at once here
            else:
                self.statuses[axis] &= ~(Status.MOTOR_OFF | Status.TRAJECTORY_COMPLETE)
        length = chip_reply_length(op) or 0
        return ChipReply(bytes(length))

    def handle(self, frame: Frame) -> list[Frame]:
        """Reply frames to one request frame, after the fault knobs."""
        with self.lock:
            self.frames.append(frame)
            try:
                request = decode_request(frame)
            except ProtocolError as err:
                return [reply_frame(frame, ErrorReply(err.result or Result.UNKNOWN))]
            self.requests.append(request)
            if self.silent:
                return []
            if self.bad_crc_replies:
                self.bad_crc_replies -= 1
                return [reply_frame(frame, ErrorReply(Result.BAD_CRC))]
            reply = reply_frame(frame, self.execute(request))
            if self.wrong_op:
                reply = Frame(reply.seq, reply.addr, reply.op ^ 0x01, reply.payload)
            if self.late:
                self.late -= 1
                self._held.append(reply)
                return []
            out, self._held = [*self._held, reply], []
            if self.duplicate:
                self.duplicate -= 1
                out.append(reply)
            return out

    def wire(self, frame: Frame) -> bytes:
        """Serial bytes of one reply frame, after the corruption knobs."""
        data = bytearray(encode_frame(frame))
        if self.corrupt:
            self.corrupt -= 1
            data[-3] ^= 0x40
        return self.garbage + bytes(data)

    def receive(self, data: bytes, now_s: float) -> bytes:
        """Serial side: bytes in, reply bytes out."""
        out = b""
        for frame in self.decoder.feed(data, now_s):
            for reply in self.handle(frame):
                out += self.wire(reply)
        return out


class PtyResponder:
    """A FakeFirmware behind the master end of a real pty; the host opens ``path``."""

    def __init__(self, board: FakeFirmware) -> None:
        self.board = board
        self.master, self.slave = os.openpty()
        tty.setraw(self.slave)  # a fresh slave is cooked: echo and ICRNL would mangle frames
        self.path = os.ttyname(self.slave)
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)
        self._thread.start()

    def _run(self) -> None:
        while not self._stop.is_set():
            try:
                ready, _, _ = select.select([self.master], [], [], 0.01)
                if not ready:
                    continue
                data = os.read(self.master, 4096)
            except OSError:
                return
            out = self.board.receive(data, time.monotonic())
            if out:
                try:
                    os.write(self.master, out)
                except OSError:
                    return

    def close_master(self) -> None:
        """Unplug: stop answering and close the master end."""
        self._stop.set()
        self._thread.join(timeout=1)
        os.close(self.master)
        self.master = -1

    def close(self) -> None:
        self._stop.set()
        self._thread.join(timeout=1)
        for fd in (self.master, self.slave):
            if fd >= 0:
                os.close(fd)


class CanResponder:
    """A FakeFirmware on a virtual CAN bus; ``truncate`` drops the last segment of N replies."""

    def __init__(self, board: FakeFirmware, channel: str) -> None:
        self.board = board
        self.bus = can.Bus(interface="virtual", channel=channel)
        self.reassembler = CanReassembler()
        self.truncate = 0
        self.sent: list[can.Message] = []
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)
        self._thread.start()

    def _run(self) -> None:
        while not self._stop.is_set():
            msg = self.bus.recv(timeout=0.01)
            if msg is None:
                continue
            frame = self.reassembler.feed(msg.arbitration_id, bytes(msg.data), time.monotonic())
            if frame is None:
                continue
            for reply in self.board.handle(frame):
                pieces = can_frames(reply)
                if self.truncate:
                    self.truncate -= 1
                    pieces = pieces[:-1]
                for piece in pieces:
                    out = can.Message(
                        arbitration_id=piece.arbitration_id, data=piece.data, is_extended_id=False
                    )
                    self.sent.append(out)
                    self.bus.send(out)

    def send_raw(self, msg: can.Message) -> None:
        self.bus.send(msg)

    def close(self) -> None:
        self._stop.set()
        self._thread.join(timeout=1)
        self.bus.shutdown()


class FakeBoardPort:
    """The host side: ideal wheels on a virtual clock behind the ``Board`` methods the loop
    uses. The wheels take the commanded rim speed at once; positions are integrated on the
    clock, counts are 32-bit raw chip counts (``config.wheels`` signs, started near +2^31 so they
    wrap mid-run); the truth pose starts at the board's origin. Faults by time: a lost link
    (``link_fault_at_s``), cycles that get no reply (``missed_s``), a tripped position-error
    status (``status_at_s``), an unexpected reset (``flags_at_s``)."""

    def __init__(self, config: Config, start_counts: int = 2**31 - 5000) -> None:
        self.config = config
        self.settings = board_settings(config)
        self.clock = VirtualClock(0.0, on_advance=self._advance)
        self.counts_per_m = wheel_units(config).counts_per_m
        self.t_s = 0.0
        self.left_m = self.right_m = 0.0
        self.start_counts = start_counts
        self.command = WheelSpeeds(0.0, 0.0)
        self.pose = Pose2D(0.0, 0.0, 0.0)  # the board's own truth frame: starts at its origin
        self.calls: list[str] = []
        self.commands: list[WheelSpeeds] = []
        self.link_fault_at_s: float | None = None
        self.missed_s: tuple[float, float] | None = None  # cycles get no reply in this window
        self.status_at_s: float | None = None
        self.flags_at_s: float | None = None
        self.stopping = False

    def _advance(self, t_s: float) -> None:
        dt = t_s - self.t_s
        if self.stopping:
            self.command = WheelSpeeds(0.0, 0.0)
        v, omega = wheels_to_body(self.command, self.config.robot.half_track)
        self.pose = integrate_arc(self.pose, v, omega, dt)
        self.left_m += self.command.left_mps * dt
        self.right_m += self.command.right_mps * dt
        self.t_s = t_s

    def raw_counts(self, travel_m: float, sign: int) -> int:
        """The chip's 32-bit count after ``travel_m`` of a wheel mounted with ``sign``."""
        return wrap_i32(self.start_counts + sign * round(travel_m * self.counts_per_m))

    def _reading(self) -> EncoderReading:
        status = Status.POSITION_ERROR | Status.MOTOR_OFF
        late = self.status_at_s is not None and self.t_s >= self.status_at_s
        flagged = self.flags_at_s is not None and self.t_s >= self.flags_at_s
        wheels = self.config.wheels
        return EncoderReading(
            board_time_us=round(self.t_s * 1e6) % 2**32,
            left_counts=self.raw_counts(self.left_m, wheels.left_sign),
            right_counts=self.raw_counts(self.right_m, wheels.right_sign),
            left_status=int(status) if late else 0,
            right_status=0,
            board_flags=int(BoardFlag.RESET) if flagged else 0,
        )

    def cycle(
        self, left_mps: float, right_mps: float, *, deadline_s: float | None = None
    ) -> EncoderReading:
        if self.link_fault_at_s is not None and self.t_s >= self.link_fault_at_s:
            raise LinkTimeout("fake: no reply")
        if self.missed_s is not None and self.missed_s[0] <= self.t_s < self.missed_s[1]:
            self.calls.append("missed")
            raise ExchangeMissed("fake: the request was lost")  # the command did not arrive
        self.calls.append("cycle")
        self.command = WheelSpeeds(left_mps, right_mps)
        self.commands.append(self.command)
        reading = self._reading()
        self.check(reading)
        return reading

    def check(self, reading: EncoderReading) -> None:
        """The driver's own classification, as ``Board.check``."""
        fault = reading_fault(reading, self.settings, "fake")
        if fault is not None:
            raise fault

    def read_encoders(self) -> EncoderReading:
        self.calls.append("read_encoders")
        return self._reading()

    def read_truth(self, *, deadline_s: float | None = None) -> TruthReading:
        return TruthReading(self.pose, round(self.t_s * 1e6) % 2**32)

    def set_watchdog(self, period_s: float) -> None:
        self.calls.append("set_watchdog")

    def stop_smoothly(self) -> None:
        self.calls.append("stop_smoothly")
        self.stopping = True

    def motor_off(self) -> None:
        self.calls.append("motor_off")
