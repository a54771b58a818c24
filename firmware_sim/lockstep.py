"""An in-process emulated board on a virtual clock: tests and runs faster than real time.

The board (``EmulatedWorld`` + the firmware ``settings.firmware`` names, ``BoardFirmware`` or
the C firmware's ``CBoardFirmware``, the same bytes through the same decoder as on the pty)
advances only when its clock does; nothing here reads the wall clock, so the same commands at
the same virtual times give bit-identical encoder readings.

Use, e.g. in the loop or a test::

    from amr_hil.clock import Ticker

    from amr_hil_drivers.clock import LockstepLinkClock
    from amr_hil_drivers.board import Board
    from amr_hil_firmware_sim.lockstep import LockstepBoard

    with LockstepBoard(emulator).register("left") as lockstep:  # EmulatorSettings, unused name
        clock = lockstep.clock                                 # amr_hil_drivers.clock.VirtualClock
        link_clock = LockstepLinkClock(clock)                  # reply deadlines, virtual time
        with Board.open_serial("amrsim://left", settings, clock=link_clock) as board:
            board.configure()
            ticker = Ticker(clock, period_s)
            while ...:
                ticker.wait()                                  # runs the chips up to the tick
                reply = board.cycle(v_left, v_right)           # reading it may move the clock
    # leaving the with unregisters the name (or call lockstep.unregister())

The same board over CAN: ``Board.open_can("amrsim", "left", settings, clock=link_clock)``
(python-can interface ``amrsim``, ``amr_hil_firmware_sim.can_plugin.EmulatedBoardBus``, channel =
the registered name); plain ``serial.serial_for_url("amrsim://left")`` and
``can.Bus(interface="amrsim", channel="left")`` work too. ``Board`` without ``clock=`` keeps
its deadlines on the wall clock, which works as long as every request is answered.

Time. ``lockstep.clock`` is an ``amr_hil_drivers.clock.VirtualClock`` whose ``on_advance`` is this
board's ``advance_to``: ``clock.sleep_until(t)`` (or ``clock.advance_to(t)``) runs the chips
sample by sample (2048 / ``lm629.clock_hz``) up to ``t``, delivering requests and running the
watchdog at their exact times on the way. Never call ``advance_to`` on the board directly; the
clock is the one time line.

Link delay (``emulator.model_link_delay``, default on). A request written at clock time ``t``
reaches the firmware after its bytes' time on the wire, 10 bits a byte (8N1) at
``board.baudrate``, after any bytes still being sent; the reply becomes readable only once its
last byte has crossed back. On CAN each frame takes ``47 + 8 * len(data)`` bit times at
``can_bitrate`` (no stuff bits) on one shared bus. A host that reads a reply that is still on the
wire waits for it: the read moves the virtual clock to the moment the reply is complete (and runs
the board up to it). Without the delay, the firmware answers at the clock's current time and the
reply is readable at once.

Reading when nothing is on its way returns what is there at once without moving the clock: no
reply is coming, and waiting would only burn virtual time (a host retrying on a timeout does so
at zero virtual cost; ``LockstepLinkClock`` ends such a wait after ``stall_s`` of wall time). A
read timeout shorter than a reply's remaining wire time moves the clock by the timeout and
returns what has arrived. The firmware answers every complete frame, so in practice only
garbage goes unanswered.

The board's own state is public for tests and benches: ``lockstep.world`` (chips, motors,
robot: ``EmulatedWorld``) and ``lockstep.firmware`` (``BoardFirmware`` or ``CBoardFirmware``).

Names: ``register`` puts the board in ``BOARDS`` (``amr_hil_firmware_sim.registry``) and installs
the pyserial hook (``amr_hil_firmware_sim.urlhandler.install_url_handler``); importing this module
installs nothing.
"""

from __future__ import annotations

import math
import threading
from collections import deque
from collections.abc import Callable

from amr_hil_drivers.clock import VirtualClock
from amr_hil_firmware_sim.errors import EmulatorError
from amr_hil_firmware_sim.firmwares import make_firmware
from amr_hil_firmware_sim.registry import BoardRegistry
from amr_hil_firmware_sim.settings import EmulatorSettings
from amr_hil_firmware_sim.urlhandler import install_url_handler
from amr_hil_firmware_sim.world import EmulatedWorld

SERIAL_BITS_PER_BYTE = 10
"""8N1: start bit, 8 data bits, stop bit."""
CAN_FRAME_OVERHEAD_BITS = 47
"""Standard (11-bit) data frame without data and stuff bits: SOF..EOF plus interframe space."""


class LockstepError(EmulatorError, LookupError):
    """A lockstep board name that is not registered or already taken, or a misuse of a board."""


BOARDS: BoardRegistry[LockstepBoard] = BoardRegistry(
    "lockstep board",
    LockstepError,
    lookup_hint="; create one with LockstepBoard(settings).register(name)",
)
"""The registered lockstep boards: what ``amrsim://NAME`` and CAN channel ``NAME`` open."""


class LockstepBoard:
    """World + firmware on a virtual clock, with a serial and a CAN side for the host.

    Host side (used by the URL handler and the CAN plugin, not by the loop directly):
    ``write``/``read``/``in_waiting``/``wait_for_serial`` and ``send_can``/``recv_can``/
    ``wait_for_can``. All methods are guarded by one lock, so a reader thread on the host
    side is safe, though the board is only deterministic when driven from one thread.
    """

    def __init__(
        self,
        settings: EmulatorSettings,
        *,
        link_delay: bool | None = None,
        can_bitrate: int = 1_000_000,
    ) -> None:
        if isinstance(can_bitrate, bool) or not isinstance(can_bitrate, int) or can_bitrate <= 0:
            raise LockstepError(f"can_bitrate must be a positive integer, got {can_bitrate!r}")
        self.settings = settings
        self.world = EmulatedWorld(settings)
        self.firmware = make_firmware(self.world, settings)  # settings.firmware: python or c
        self.link_delay = settings.model_link_delay if link_delay is None else link_delay
        self.byte_time_s = SERIAL_BITS_PER_BYTE / settings.baudrate
        self.can_bit_time_s = 1.0 / can_bitrate
        self.name: str | None = None
        self._lock = threading.RLock()
        self._board_s = 0.0
        # Requests on the wire to the board: (arrival time, "serial" | "can", payload).
        self._requests: deque[tuple[float, str, bytes, int]] = deque()
        self._serial_flight: deque[tuple[float, bytes]] = deque()
        self._serial_ready = bytearray()
        self._can_flight: deque[tuple[float, int, bytes]] = deque()
        self._can_ready: deque[tuple[int, bytes]] = deque()
        self._tx_free_s = 0.0
        self._rx_free_s = 0.0
        self._can_free_s = 0.0
        self.clock = VirtualClock(0.0, on_advance=self.advance_to)

    # -- registry -------------------------------------------------------------------------

    def register(self, name: str) -> LockstepBoard:
        """Make this board openable as ``amrsim://NAME`` and CAN channel ``NAME``; returns self."""
        install_url_handler()
        BOARDS.add(name, self, current=self.name)
        self.name = name
        return self

    @property
    def registered(self) -> bool:
        """False once unregistered: ports and buses opened on it then fail (closed board)."""
        return self.name is not None

    def unregister(self) -> None:
        BOARDS.remove(self.name, self)
        self.name = None

    @staticmethod
    def lookup(name: str) -> LockstepBoard:
        """The board registered as ``name``; ``LockstepError`` naming the known ones if none."""
        return BOARDS.lookup(name)

    def __enter__(self) -> LockstepBoard:
        return self

    def __exit__(self, *exc: object) -> None:
        self.unregister()

    # -- time -----------------------------------------------------------------------------

    def now_s(self) -> float:
        return self.clock.now_s()

    def advance_to(self, t_s: float) -> None:
        """The clock's ``on_advance``: run requests, watchdog and samples in time order to t_s."""
        if not math.isfinite(t_s):
            raise LockstepError(f"lockstep clock: cannot advance to {t_s!r}, only to a finite time")
        with self._lock:
            while True:
                t_request = self._requests[0][0] if self._requests else None
                t_firmware = self.firmware.next_event_s()
                # The earlier of the two due by t_s (the request on a tie), not before the board.
                t_event = t_request if t_request is not None and t_request <= t_s else None
                if t_firmware is not None and t_firmware <= t_s and (
                    t_event is None or t_firmware < t_event
                ):
                    t_event = t_firmware
                if t_event is None:
                    break
                if t_event < self._board_s:
                    t_event = self._board_s
                self._run_to(t_event)
                if t_request is not None and t_request <= t_event:
                    self._deliver(*self._requests.popleft()[1:], t_event)
                else:
                    self._serial_reply(self.firmware.tick(t_event), t_event)
                    if self.firmware.next_event_s() == t_firmware:
                        break
            self._run_to(t_s)
            self._serial_reply(self.firmware.tick(t_s), t_s)
            self._land(t_s)

    def _run_to(self, t_s: float) -> None:
        if t_s > self._board_s:
            self.world.advance_to(t_s)
            self._board_s = t_s

    def _land(self, t_s: float) -> None:
        """Replies whose last bit has arrived by ``t_s`` become readable."""
        while self._serial_flight and self._serial_flight[0][0] <= t_s:
            self._serial_ready += self._serial_flight.popleft()[1]
        while self._can_flight and self._can_flight[0][0] <= t_s:
            _, arbitration_id, data = self._can_flight.popleft()
            self._can_ready.append((arbitration_id, data))

    def _deliver(self, kind: str, payload: bytes, arbitration_id: int, t_s: float) -> None:
        """The firmware handles a request at board time ``t_s``; its reply goes on the wire."""
        if kind == "serial":
            self._serial_reply(self.firmware.receive(payload, t_s), t_s)
            return
        for reply_id, data in self.firmware.receive_can(arbitration_id, payload, t_s):
            if self.link_delay:
                start = max(t_s, self._can_free_s)
                self._can_free_s = start + self._can_frame_s(data)
                self._can_flight.append((self._can_free_s, reply_id, data))
            else:
                self._can_ready.append((reply_id, data))

    def _serial_reply(self, reply: bytes, t_s: float) -> None:
        """Board -> host bytes sent at board time ``t_s``."""
        if not reply:
            return
        if self.link_delay:
            start = max(t_s, self._rx_free_s)
            self._rx_free_s = start + len(reply) * self.byte_time_s
            self._serial_flight.append((self._rx_free_s, reply))
        else:
            self._serial_ready += reply

    def _can_frame_s(self, data: bytes) -> float:
        return (CAN_FRAME_OVERHEAD_BITS + 8 * len(data)) * self.can_bit_time_s

    def _wait(
        self,
        has_input: Callable[[], bool],
        flight: Callable[[], list[float]],
        deadline_s: float | None,
    ) -> None:
        """Move the clock until input is readable, nothing more is on its way, or deadline."""
        while not has_input():
            pending = flight() + [t for t, *_ in self._requests]
            if not pending:
                return
            now = self.clock.now_s()
            t_next = max(min(pending), math.nextafter(now, math.inf))
            if deadline_s is not None and t_next > deadline_s:
                self.clock.advance_to(deadline_s)
                return
            self.clock.advance_to(t_next)

    # -- serial side (amr_hil_firmware_sim.urlhandler.protocol_amrsim) ----------

    def write(self, data: bytes) -> None:
        """Host -> board bytes, sent at the clock's current time."""
        if not data:
            return
        with self._lock:
            now = self.clock.now_s()
            if not self.link_delay:
                self._deliver("serial", bytes(data), 0, now)
                return
            start = max(now, self._tx_free_s)
            self._tx_free_s = start + len(data) * self.byte_time_s
            self._requests.append((self._tx_free_s, "serial", bytes(data), 0))

    @property
    def in_waiting(self) -> int:
        """Reply bytes readable now."""
        with self._lock:
            return len(self._serial_ready)

    def read(self, size: int) -> bytes:
        """Up to ``size`` reply bytes readable now (never moves the clock)."""
        with self._lock:
            out = bytes(self._serial_ready[:size])
            del self._serial_ready[:size]
            return out

    def wait_for_serial(self, timeout_s: float | None) -> None:
        """Wait (in virtual time) for reply bytes: see the module docstring."""
        with self._lock:
            deadline = None if timeout_s is None else self.clock.now_s() + timeout_s
            self._wait(
                lambda: bool(self._serial_ready),
                lambda: [t for t, _ in self._serial_flight],
                deadline,
            )

    def discard_serial_input(self) -> None:
        with self._lock:
            self._serial_ready.clear()

    # -- CAN side (amr_hil_firmware_sim.can_plugin) ------------------------------

    def send_can(self, arbitration_id: int, data: bytes) -> None:
        """One standard data frame host -> board at the clock's current time."""
        with self._lock:
            now = self.clock.now_s()
            if not self.link_delay:
                self._deliver("can", bytes(data), arbitration_id, now)
                return
            start = max(now, self._can_free_s)
            self._can_free_s = start + self._can_frame_s(bytes(data))
            self._requests.append((self._can_free_s, "can", bytes(data), arbitration_id))

    def recv_can(self) -> tuple[int, bytes] | None:
        """The oldest board -> host frame readable now, or None (never moves the clock)."""
        with self._lock:
            return self._can_ready.popleft() if self._can_ready else None

    def wait_for_can(self, timeout_s: float | None) -> None:
        """Wait (in virtual time) for a reply frame: see the module docstring."""
        with self._lock:
            deadline = None if timeout_s is None else self.clock.now_s() + timeout_s
            self._wait(
                lambda: bool(self._can_ready),
                lambda: [t for t, _, _ in self._can_flight],
                deadline,
            )
