"""The Board API the loop uses (docs/architecture.md, "drivers/board.py"; docs/protocol.md).

A ``Board`` owns one link (serial or CAN) and speaks in wheels: left/right rim speeds in, encoder
counts and status bytes out, mapped through ``BoardSettings.wheels``. Counts are the chips' raw
32-bit positions (odometry applies the wheel signs and unwraps). As a context manager its exit
always tries to stop the wheels (smoothly, then motor off) and closes the link; on a link already
seen lost it makes one short attempt only (see ``__exit__``).
"""

from __future__ import annotations

import contextlib
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from types import TracebackType
from typing import Any, Protocol, TypeVar

from amr_hil_drivers.codes import RESULT_DESCRIPTIONS, BoardFlag, Result, describe_flags, op_name
from amr_hil_drivers.errors import BoardError, ExchangeMissed, LinkFault, LinkTimeout
from amr_hil_drivers.link import Link
from amr_hil_drivers.lm629 import (
    RDSTAT_OP,
    Command,
    Filter,
    Status,
    TrajectoryControl,
    describe_status,
    encode_lfil,
    encode_lpes,
    encode_ltrj,
    encode_rsti,
    stop_trajectory,
    velocity_trajectory,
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
    request_frame,
)
from amr_hil_drivers.pose import Pose2D
from amr_hil_drivers.stats import LinkStats
from amr_hil_drivers.units import WheelMap, WheelUnits


@dataclass(frozen=True)
class BoardSettings:
    """What a ``Board`` needs to know, as plain values (amr-hil builds it from its config in
    ``amr_hil.settings.board_settings``).

    ``units`` converts the left wheel's rim speeds to LM629 words, ``units_right`` the right
    wheel's (None: as ``units``; the wheels' radii may differ), ``wheels`` maps wheels to chips;
    ``filter`` and ``position_error_limit`` are loaded by ``configure()`` (DS "LFIL", "LPES"),
    with ``watchdog_decel_mps2`` (default: ``wheel_accel_max_mps2``, the loop's own ramp) as the
    LTRJ acceleration, so it is the deceleration of every smooth stop, the watchdog's
    included; ``wheel_speed_max_mps`` bounds the smooth stop on exit; ``watchdog_s`` is set by
    ``configure()``; ``link_loss_s`` is how long without a valid exchange the link is lost (less
    than ``watchdog_s``); ``reply_timeout_s``, ``retries`` and ``baudrate`` are the link's.
    """

    units: WheelUnits
    filter: Filter
    position_error_limit: int
    wheel_speed_max_mps: float
    wheel_accel_max_mps2: float
    wheels: WheelMap = field(default_factory=WheelMap)
    units_right: WheelUnits | None = None
    watchdog_s: float = 0.2
    watchdog_decel_mps2: float | None = None
    link_loss_s: float = 0.15
    reply_timeout_s: float = 0.05
    retries: int = 3
    baudrate: int = 1_000_000

    @property
    def stop_decel_mps2(self) -> float:
        """The chips' smooth-stop deceleration: ``watchdog_decel_mps2`` or the ramp's."""
        if self.watchdog_decel_mps2 is None:
            return self.wheel_accel_max_mps2
        return self.watchdog_decel_mps2


@dataclass(frozen=True)
class BoardInfo:
    """PING reply: protocol and firmware versions, and whether the board is the emulator."""

    protocol_version: int
    firmware_major: int
    firmware_minor: int
    simulator: bool
    link: str


@dataclass(frozen=True)
class EncoderReading:
    """Both wheels' raw 32-bit chip positions and status bytes, with the board time, read
    atomically by the board (READ_ENCODERS / CYCLE), mapped to left/right by settings.wheels."""

    board_time_us: int
    left_counts: int
    right_counts: int
    left_status: int
    right_status: int
    board_flags: int


@dataclass(frozen=True)
class TruthReading:
    """The simulator's ground truth (SIM_TRUTH) and the board time of its sample [us]."""

    pose: Pose2D
    board_time_us: int


@dataclass(frozen=True)
class CycleReply(EncoderReading):
    """The CYCLE reply: positions read after the new velocities were started."""


@dataclass(frozen=True)
class BoardStatus:
    """BOARD_STATUS plus each wheel's LM629 status byte (RDSTAT)."""

    board_flags: int
    watchdog_s: float
    frames_received: int
    crc_errors: int
    left_status: int
    right_status: int


_R = TypeVar("_R", bound=EncoderReading)

REQUEST_PATIENCE = 10
"""A request the board keeps answering without success (RESULT 0x01 every time: the line
damages every request) is given up after this many ``link_loss_s`` of trying, as a lost link."""

STOP_MARGIN_S = 0.25
"""Time beyond the nominal ramp a stop on exit may take before the motors are turned off: a
wheel turned off while it still runs coasts on (the position loop lags the profile, and a
board's clock may run behind the host's), so the bound errs long."""


class Board:
    """One motor board with two LM629 axes, driven through a ``Link``."""

    def __init__(self, link: Link, settings: BoardSettings) -> None:
        self.link = link
        self.settings = settings
        self.units = settings.units
        self.units_right = settings.units_right if settings.units_right is not None else self.units
        self.wheels = settings.wheels
        self._info: BoardInfo | None = None
        self._link_lost: LinkFault | LinkTimeout | None = None
        self._failing_since_s: float | None = None  # first unanswered attempt since a valid one
        self._unanswered = 0  # attempts unanswered since the last valid exchange
        self._cycled_s: float | None = None  # the last valid CYCLE exchange (or the first try)

    # -- opening and closing ------------------------------------------------------------------

    @classmethod
    def open_serial(cls, url: str, settings: BoardSettings, **serial_kwargs: Any) -> Board:
        """Open the board on a pyserial URL with the settings' baud rate, timeout and retries."""
        from amr_hil_drivers.serial_link import SerialLink

        link = SerialLink.open(
            url,
            baudrate=settings.baudrate,
            reply_timeout_s=settings.reply_timeout_s,
            retries=settings.retries,
            **serial_kwargs,
        )
        return cls._with_link(link, settings)

    @classmethod
    def open_can(
        cls, interface: str, channel: str, settings: BoardSettings, **bus_kwargs: Any
    ) -> Board:
        """Open the board on a python-can interface/channel; extra kwargs go to ``can.Bus``."""
        from amr_hil_drivers.can_link import CanLink

        link = CanLink.open(
            interface,
            channel,
            reply_timeout_s=settings.reply_timeout_s,
            retries=settings.retries,
            **bus_kwargs,
        )
        return cls._with_link(link, settings)

    @classmethod
    def _with_link(cls, link: Link, settings: BoardSettings) -> Board:
        try:
            return cls(link, settings)
        except BaseException:
            link.close()
            raise

    @property
    def stats(self) -> LinkStats:
        return self.link.stats

    def close(self) -> None:
        self.link.close()

    def __enter__(self) -> Board:
        return self

    @property
    def link_lost(self) -> bool:
        """The last request failed with LinkFault or LinkTimeout (a later success clears it)."""
        return self._link_lost is not None

    def __exit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None:
        """Stop the wheels, best-effort, and close the link; never masks ``exc``.

        Link working: stop smoothly, wait for it (bounded), motor off; a link error on the way
        skips the rest. Link already seen lost (``link_lost``): one attempt, no retries (at most
        ``reply_timeout_s``), of a zero-velocity CYCLE (a smooth stop of both wheels in one
        frame); if the board answers, the full sequence follows, else the board's watchdog stops
        the wheels. Then close. A failure on the way is noted on ``exc``; after a clean body it
        is raised, unless it is the link loss the caller has already been told about.
        """
        known_lost = self._link_lost
        cleanup_error: Exception | None = None
        try:
            steps = (self._stop_and_wait, self.motor_off)
            if known_lost is not None:
                steps = (self._last_try, *steps)
            for step in steps:
                try:
                    step()
                except (LinkFault, LinkTimeout, ExchangeMissed) as err:
                    cleanup_error = cleanup_error or err
                    break
                except Exception as err:
                    cleanup_error = cleanup_error or err
        finally:
            try:
                self.close()
            except Exception as err:
                cleanup_error = cleanup_error or err
        if cleanup_error is None:
            return
        if exc is not None:
            exc.add_note(f"while stopping the motors on exit: {cleanup_error}")
            return
        if known_lost is not None and isinstance(
            cleanup_error, LinkFault | LinkTimeout | ExchangeMissed
        ):
            return  # the body already saw (and handled) the lost link
        raise cleanup_error

    def _last_try(self) -> None:
        """CYCLE 0, 0 with one attempt: the chips decelerate at the configured acceleration."""
        request = CycleRequest(0, 0)
        try:
            with self.link.single_attempt():
                reply = self.link.request(request)
        except (LinkFault, LinkTimeout) as err:
            self._link_lost = err
            raise
        self._answered(request, reply)

    # -- requests -------------------------------------------------------------------------------

    def _request(self, request: Request, deadline_s: float | None = None) -> Reply:
        """One request, tolerant of a lossy link: retried (rounds of ``retries``) until it is
        answered, its ``deadline_s`` has passed (``ExchangeMissed``: the time left bounds a
        cycle's retries) or the link is lost (``LinkTimeout``):
        nothing valid heard from the board for ``link_loss_s`` since the first unanswered attempt
        after the last valid exchange, and more than ``retries`` attempts unanswered in a row (a
        few slow timeouts alone, 3 x 50 ms at the defaults, are no lost link). A valid reply of
        any kind (RESULT 0x01 for a request damaged on the way, a late one) shows the link
        alive and starts the count again."""
        link, settings = self.link, self.settings
        give_up_s = link.now_s() + REQUEST_PATIENCE * settings.link_loss_s
        while True:
            now_s = link.now_s()
            since_s = self._failing_since_s if self._failing_since_s is not None else now_s
            lost_at_s = since_s + settings.link_loss_s
            # Before lost_at attempts end there; after it each runs its whole reply timeout.
            cap_s = lost_at_s if now_s < lost_at_s else None
            until_s = deadline_s if cap_s is None else min(deadline_s or cap_s, cap_s)
            left = None if cap_s is not None else settings.retries + 1 - self._unanswered
            heard = link.replies_heard
            try:
                reply = link.request(request, deadline_s=until_s, attempts=left)
                break
            except LinkFault as err:
                self._link_lost = err
                raise
            except LinkTimeout as err:
                if link.replies_heard != heard:  # the board answered something: alive
                    self._failing_since_s, self._unanswered = link.now_s(), 0
                else:
                    self._failing_since_s = since_s
                    self._unanswered += err.attempts
                if link.now_s() >= lost_at_s and self._unanswered > settings.retries:
                    raise self._lost(
                        f"no valid exchange for {settings.link_loss_s:g} s (link_loss_s)", err
                    ) from err
                if link.now_s() >= give_up_s:
                    raise self._lost(
                        f"no usable reply in {REQUEST_PATIENCE * settings.link_loss_s:g} s of "
                        "trying (the board answered, but never this request)",
                        err,
                    ) from err
                if deadline_s is not None and link.now_s() >= deadline_s:
                    raise ExchangeMissed(str(err)) from err
        return self._answered(request, reply)

    def _answered(self, request: Request, reply: Reply) -> Reply:
        """A valid exchange: the link is fine again; an error RESULT is a ``BoardError``."""
        self._failing_since_s = None
        self._unanswered = 0
        self._link_lost = None
        if isinstance(reply, ErrorReply):
            frame = request_frame(request, 0)
            axis = request.axis if isinstance(request, ChipRequest) else None
            status = ""
            if reply.status is not None:
                status = f"; chip status {describe_status(reply.status)}"
            raise BoardError(
                f"{self.link.name}: {op_name(frame.addr, frame.op)} failed: "
                f"{RESULT_DESCRIPTIONS.get(reply.result, f'RESULT 0x{reply.result:02X}')}{status}",
                result=reply.result,
                status=reply.status,
                axis=axis,
            )
        return reply

    def _lost(self, why: str, err: LinkTimeout | ExchangeMissed) -> LinkTimeout:
        """The link is declared lost: remembered for ``__exit__``; a later request starts a new
        count."""
        self._failing_since_s = None
        self._unanswered = 0
        self._cycled_s = None
        lost = LinkTimeout(f"{why}: {err}", attempts=getattr(err, "attempts", 0))
        self._link_lost = lost
        return lost

    def _expect(self, request: Request, kind: type, deadline_s: float | None = None) -> Any:
        reply = self._request(request, deadline_s)
        if not isinstance(reply, kind):
            raise BoardError(
                f"{self.link.name}: unexpected reply {reply!r} to {request!r}; check the firmware"
            )
        return reply

    def chip_command(self, axis: int, command: Command | int, data: bytes = b"") -> bytes:
        """Send one LM629 command (or ``RDSTAT_OP``) to ``axis`` verbatim; return the bytes read.

        Raises BoardError (RESULT 0x04 chip command error, 0x05 busy timeout, ...)."""
        reply = self._expect(ChipRequest(axis, int(command), bytes(data)), ChipReply)
        return reply.data

    def read_status_byte(self, axis: int) -> int:
        """RDSTAT of one axis (LM629 status byte, DS "RDSTAT")."""
        return self.chip_command(axis, RDSTAT_OP)[0]

    def ping(self) -> BoardInfo:
        """PING: versions and simulator flag (cached for ``truth``)."""
        reply: PingReply = self._expect(PingRequest(), PingReply)
        self._info = BoardInfo(
            reply.protocol_version,
            reply.firmware_major,
            reply.firmware_minor,
            reply.simulator,
            self.link.name,
        )
        return self._info

    def set_watchdog(self, period_s: float) -> None:
        """SET_WATCHDOG in whole ms (at least 1 ms); 0 turns it off. The period starts afresh:
        it is also the explicit keep-alive (docs/protocol.md section 8)."""
        period_ms = 0 if period_s == 0 else max(1, round(period_s * 1000))
        self._request(SetWatchdogRequest(period_ms))

    def reset(self) -> None:
        """BOARD_RESET: both chips reset (motors off, re-homed); the board's reset flag stays set
        until cleared, so the next CYCLE raises BoardError until ``configure()`` (protocol.md)."""
        self._expect(BoardResetRequest(), AckReply)

    def clear_flags(self, mask: int) -> int:
        """CLEAR_FLAGS; returns the flags left."""
        reply: ClearFlagsReply = self._expect(ClearFlagsRequest(mask), ClearFlagsReply)
        return reply.flags

    def configure(self, *, arm_watchdog: bool = True) -> None:
        """Reset and set up both chips from the settings, then the watchdog.

        SET_WATCHDOG 0 first: the set-up's RSTI, PORT8, LFIL, UDF and LPES do not feed the
        watchdog, and on a lossy link a watchdog expiring mid-set-up would turn a configured
        motor off again. Per axis (DS "Initialization", "LFIL", "LPES", "LTRJ"): RESET, RSTI 0
        (clear the interrupt flags the reset left), PORT8, LFIL (derivative interval, kp, ki,
        kd, il) + UDF, LPES (position_error_limit), LTRJ velocity mode with acceleration
        ``stop_decel_mps2`` and velocity 0, STT. Then CLEAR_FLAGS (watchdog, reset) and
        SET_WATCHDOG watchdog_s, unless ``arm_watchdog`` is False (the caller arms it with
        ``set_watchdog`` right before its first motion command, as the control loop does).

        The acceleration loaded is the rate of every velocity change the chips make: the
        steps of the loop's ramp (limited by the host to wheel_accel_max_mps2, at most
        stop_decel_mps2) and the smooth stops, the watchdog's included, since the LM629 cannot
        change an acceleration while the wheels move (DS "LTRJ").
        """
        settings = self.settings
        accel_words = self.wheels.to_axes(
            self.units.acceleration_word(settings.stop_decel_mps2),
            self.units_right.acceleration_word(settings.stop_decel_mps2),
        )
        lfil = encode_lfil(settings.filter)
        self.set_watchdog(0)  # nothing moves during the set-up, and most of it does not feed it
        for axis in (0, 1):
            start = encode_ltrj(velocity_trajectory(0, abs(accel_words[axis])))
            self.chip_command(axis, Command.RESET)
            self.chip_command(axis, Command.RSTI, encode_rsti(0))
            self.chip_command(axis, Command.PORT8)
            self.chip_command(axis, Command.LFIL, lfil)
            self.chip_command(axis, Command.UDF)
            self.chip_command(axis, Command.LPES, encode_lpes(settings.position_error_limit))
            self.chip_command(axis, Command.LTRJ, start)
            self.chip_command(axis, Command.STT)
        self.clear_flags(int(BoardFlag.WATCHDOG_EXPIRED | BoardFlag.RESET))
        if arm_watchdog:
            self.set_watchdog(settings.watchdog_s)

    def _reading(self, reply: EncodersReply, kind: type[_R]) -> _R:
        positions = (reply.position0_counts, reply.position1_counts)
        statuses = (reply.status0, reply.status1)
        left, right = self.wheels.left_axis, self.wheels.right_axis
        return kind(
            reply.board_time_us,
            positions[left],
            positions[right],
            statuses[left],
            statuses[right],
            reply.flags,
        )

    def check(self, reading: EncoderReading) -> None:
        """Raise the ``BoardError`` that ``reading`` shows (``reading_fault``), if any."""
        fault = reading_fault(reading, self.settings, self.link.name)
        if fault is not None:
            raise fault

    def cycle(
        self, left_mps: float, right_mps: float, *, deadline_s: float | None = None
    ) -> CycleReply:
        """CYCLE: set both rim speeds [m/s, forward positive], read both encoders, one exchange.

        With ``deadline_s`` (the link's clock: a control cycle's next deadline) the retries stop
        there and ``ExchangeMissed`` says the cycle is missed while the link is not yet lost.
        Raises BoardError for the fault the reply shows (``reading_fault``: watchdog expiry,
        unexpected reset, a command error, a position error, a motor off); Lm629Error if a speed
        is beyond the chip's range.
        """
        word0, word1 = self.wheels.to_axes(
            self.units.velocity_word(left_mps), self.units_right.velocity_word(right_mps)
        )
        request = CycleRequest(word0, word1)
        if self._cycled_s is None:
            self._cycled_s = self.link.now_s()
        try:
            reply: EncodersReply = self._expect(request, EncodersReply, deadline_s)
        except ExchangeMissed as err:
            # No command has reached the board (as far as the host knows) since the last good
            # CYCLE: give up before its watchdog (link_loss_s < watchdog_s), whatever else got
            # through meanwhile.
            if self.link.now_s() - self._cycled_s >= self.settings.link_loss_s:
                raise self._lost(
                    f"no valid CYCLE exchange for {self.settings.link_loss_s:g} s (link_loss_s)",
                    err,
                ) from err
            raise
        self._cycled_s = self.link.now_s()
        reading = self._reading(reply, CycleReply)
        self.check(reading)
        return reading

    def read_encoders(self, *, deadline_s: float | None = None) -> EncoderReading:
        """READ_ENCODERS: both positions, status bytes and board time, read atomically
        (``deadline_s`` as for ``cycle``)."""
        reply: EncodersReply = self._expect(ReadEncodersRequest(), EncodersReply, deadline_s)
        return self._reading(reply, EncoderReading)

    def status(self) -> BoardStatus:
        """BOARD_STATUS and both chips' status bytes."""
        reply: BoardStatusReply = self._expect(BoardStatusRequest(), BoardStatusReply)
        return BoardStatus(
            reply.flags,
            reply.watchdog_ms / 1000.0,
            reply.frames_received,
            reply.crc_errors,
            self.read_status_byte(self.wheels.left_axis),
            self.read_status_byte(self.wheels.right_axis),
        )

    def _stop(self, how: TrajectoryControl) -> None:
        data = encode_ltrj(stop_trajectory(how))
        for axis in (0, 1):
            self.chip_command(axis, Command.LTRJ, data)
            self.chip_command(axis, Command.STT)

    def stop_smoothly(self) -> None:
        """LTRJ stop smoothly (bit 10, velocity mode kept) + STT on both axes (DS "LTRJ")."""
        self._stop(TrajectoryControl.STOP_SMOOTHLY)

    def motor_off(self) -> None:
        """LTRJ motor off (bit 8) + STT on both axes: the chips stop driving the motors."""
        self._stop(TrajectoryControl.MOTOR_OFF)

    def wait_stopped(
        self,
        timeout_s: float,
        *,
        pace: Callable[[], object] | None = None,
        on_reading: Callable[[EncoderReading], object] | None = None,
    ) -> bool:
        """Wait for the wheels to stand still after a stop (``wait_stopped``, the one wait)."""
        return wait_stopped(
            self, timeout_s, watchdog_s=self.settings.watchdog_s, pace=pace, on_reading=on_reading
        )

    def _stop_and_wait(self) -> None:
        """Stop smoothly and wait for trajectory complete, for at most the time the chips' ramp
        from ``wheel_speed_max_mps`` at ``stop_decel_mps2`` takes plus ``STOP_MARGIN_S``; the
        motor off comes after it."""
        self.stop_smoothly()
        ramp_s = self.settings.wheel_speed_max_mps / self.settings.stop_decel_mps2
        with contextlib.suppress(BoardError):
            self.wait_stopped(ramp_s + STOP_MARGIN_S)

    def truth(self, *, deadline_s: float | None = None) -> Pose2D | None:
        """SIM_TRUTH as a Pose2D [m, rad], or None when the board is not a simulator
        (``deadline_s`` as for ``cycle``)."""
        reading = self.read_truth(deadline_s=deadline_s)
        return None if reading is None else reading.pose

    def read_truth(self, *, deadline_s: float | None = None) -> TruthReading | None:
        """SIM_TRUTH with the board time of the sample it comes from, or None when the board
        is not a simulator (``deadline_s`` as for ``cycle``)."""
        info = self._info or self.ping()
        if not info.simulator:
            return None
        try:
            reply: SimTruthReply = self._expect(SimTruthRequest(), SimTruthReply, deadline_s)
        except BoardError as err:
            if err.result == Result.UNKNOWN:
                return None
            raise
        pose = Pose2D(reply.x_um * 1e-6, reply.y_um * 1e-6, reply.theta_urad * 1e-6)
        return TruthReading(pose, reply.board_time_us)


class _StopsAndReads(Protocol):
    def read_encoders(self) -> EncoderReading: ...
    def stop_smoothly(self) -> None: ...


SETTLE_COUNTS = 2
"""A wheel that moved at most this much between two readings is still [counts]."""
SETTLE_READINGS = 3
"""Readings in a row with both wheels still that make a stop complete."""


def wait_stopped(
    board: _StopsAndReads,
    timeout_s: float,
    *,
    watchdog_s: float,
    pace: Callable[[], object] | None = None,
    on_reading: Callable[[EncoderReading], object] | None = None,
) -> bool:
    """Poll READ_ENCODERS after a stop until both chips report trajectory complete and both
    wheels have moved at most ``SETTLE_COUNTS`` for ``SETTLE_READINGS`` readings in a row;
    False after ``timeout_s`` of board time (or of the host's clock plus 0.5 s, whichever ends
    first, so an emulator on a virtual clock is not waited for in real time).

    ``pace`` runs before every reading (a control loop's next tick; none: back to back) and
    ``on_reading`` sees each one (odometry following the stop). Reads do not feed the board's
    watchdog (docs/protocol.md section 8), so every half ``watchdog_s`` of board time the smooth
    stop is repeated: the stop is the host's command, and the watchdog would otherwise take over
    in the middle of it.
    """

    def read() -> EncoderReading:
        if pace is not None:
            pace()
        reading = board.read_encoders()
        if on_reading is not None:
            on_reading(reading)
        return reading

    first = reading = read()
    host_deadline_s = time.monotonic() + timeout_s + 0.5
    fed_us, still = first.board_time_us, 0
    done = Status.TRAJECTORY_COMPLETE
    while True:
        if reading.left_status & done and reading.right_status & done and still >= SETTLE_READINGS:
            return True
        elapsed_us = (reading.board_time_us - first.board_time_us) % (1 << 32)
        if elapsed_us > timeout_s * 1e6 or time.monotonic() > host_deadline_s:
            return False
        if (reading.board_time_us - fed_us) % (1 << 32) >= 0.5e6 * watchdog_s:
            board.stop_smoothly()
            fed_us = reading.board_time_us
        previous, reading = reading, read()
        moved = max(
            abs(wrap_i32(reading.left_counts - previous.left_counts)),
            abs(wrap_i32(reading.right_counts - previous.right_counts)),
        )
        still = still + 1 if moved <= SETTLE_COUNTS else 0


_WATCHDOG_EXPIRED = int(BoardFlag.WATCHDOG_EXPIRED)
_RESET = int(BoardFlag.RESET)
_FAULT_BITS = int(Status.COMMAND_ERROR | Status.MOTOR_OFF)
"""Plain ints: ``int & IntFlag`` runs enum's Python ``__and__`` (three per reading, each cycle)."""


def reading_fault(
    reading: EncoderReading, settings: BoardSettings, name: str = "board"
) -> BoardError | None:
    """The fault an encoder reading shows, as the ``BoardError`` to raise, or None: the one
    classification (``Board.cycle`` raises it, ``Board.check`` for any reading, the control loop
    through both). Board flags: watchdog expired, reset (docs/protocol.md section 7); per wheel
    (LM629 status, DS "RDSTAT"): command error (bit 1), the position-error limit with the motor
    turned off (bits 5 and 7: LPES tripped), a motor off the host did not turn off (bit 7). A
    position error with the motor still on (bit 5 alone, after LPEI) is no fault: the chip
    keeps driving. The error carries ``reading``."""
    flags = reading.board_flags
    if flags & _WATCHDOG_EXPIRED:
        return BoardError(
            f"{name}: the board watchdog expired (flags {describe_flags(flags)}): no motion "
            f"command for {settings.watchdog_s:g} s, so it stopped the wheels and turned the "
            "motors off. Keep the loop running faster than board.watchdog_s (or raise it) and "
            "start again (Board.configure() re-arms it)",
            flags=flags,
            reading=reading,
        )
    if flags & _RESET:
        return BoardError(
            f"{name}: the board was reset unexpectedly (flags {describe_flags(flags)}; power dip "
            "or brown-out?) and the chips lost their set-up; check the supply and start again "
            "(Board.configure() sets them up)",
            flags=flags,
            reading=reading,
        )
    for side, axis, status in (
        ("left", settings.wheels.left_axis, reading.left_status),
        ("right", settings.wheels.right_axis, reading.right_status),
    ):
        what = _status_fault(status, settings.position_error_limit)
        if what is not None:
            return BoardError(
                f"{name}: {side} wheel (axis {axis}) {what}, status {describe_status(status)}",
                status=status,
                axis=axis,
                flags=flags,
                reading=reading,
            )
    return None


def _status_fault(status: int, position_error_limit: int) -> str | None:
    """What an LM629 status byte says went wrong with a wheel the host drives, or None."""
    if not status & _FAULT_BITS:
        return None
    if status & Status.COMMAND_ERROR:
        return (
            "LM629 flagged a command error: a command or its data were rejected; start again "
            "(Board.configure() resets the chips)"
        )
    if status & Status.POSITION_ERROR and status & Status.MOTOR_OFF:
        return (
            f"exceeded the position-error limit ({position_error_limit} counts) and the LM629 "
            "turned its motor off: the wheel is blocked or overloaded, the encoder is "
            "disconnected or the acceleration is too high; fix it and start again "
            "(Board.configure() re-arms the chips)"
        )
    if status & Status.MOTOR_OFF:
        return (
            "LM629 motor is off though the host drives it (the chip was reset or told to turn "
            "it off); start again (Board.configure() sets the chips up)"
        )
    return None
