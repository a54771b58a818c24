"""The real AVR board firmware run in simavr, with its two LM629s modelled at its pins.

``firmware/ports/avr`` builds the ATmega2560 image (``make firmware``) and the harness that runs
it (``firmware/ports/avr/sim``: simavr 1.6 plus a pin-level LM629 model, a shared library bound
here with ctypes). Every byte goes through the firmware that would be flashed: host bytes are
put on USART0's receive line at the host's baud rate, the firmware's bytes come back with the
time their stop bit ended, and every LM629 bus access is timed on the pins against the chip's
AC table (TI SNVS781C pp3-4; ``BoardCounters.violations``).

    from amr_hil_firmware_sim.simavr_board import SimavrBoard, build_firmware

    paths = build_firmware()                      # make -C firmware/ports/avr all sim
    with SimavrBoard(paths) as board:             # boots the firmware, chips reset
        exchange = board.exchange(request_bytes)  # one request, run until its reply
        board.chip(1).position = -200             # the model's registers and faults
        board.counters()                          # cycles, bus timing violations and margins

The host driver can talk to it like to a real board, on simulated time: ``board.register(NAME)``
makes it the pyserial URL ``simavr://NAME`` (``urlhandler/protocol_simavr.py``), and
``Board.open_serial("simavr://NAME", settings, clock=board.now_s)`` puts the driver's reply
deadlines on the AVR's clock. A port read runs the AVR until its bytes have arrived or the read
timeout has passed in simulated time; bytes written leave at the port's baud rate, and a rate
the AVR's receiver cannot follow (ATmega2560 "Asynchronous Operational Range") arrives as
garbage, as on a real wire.

Time is the AVR's cycle count (16 MHz); ``now_s`` converts. Nothing here reads the wall clock.
"""

from __future__ import annotations

import ctypes
import ctypes.util
import shutil
import subprocess
from dataclasses import dataclass
from pathlib import Path

from amr_hil_drivers.framing import Frame, FrameDecoder
from amr_hil_firmware_sim.errors import EmulatorError
from amr_hil_firmware_sim.registry import BoardRegistry
from amr_hil_firmware_sim.urlhandler import install_url_handler

ROOT = Path(__file__).resolve().parent.parent
PORT_DIR = ROOT / "firmware" / "ports" / "avr"
BUILD_DIR = ROOT / "build" / "avr"
LM629_CLOCK_HZ = 8_000_000
"""The chips' clock (LM629N-8): sample period 2048 / f = 256 us (DS p3)."""
_RULES = 13
_NEVER = 2**31 - 1
"""avrsim_counters.min_interval_cycles of a rule never exercised (INT32_MAX)."""


class SimavrError(EmulatorError):
    """The simavr board cannot be built, loaded or run; the message names the file or tool."""


def missing_tools() -> str | None:
    """None when the AVR tool chain and simavr are installed, else which ones are missing and
    the Debian packages that bring them."""
    missing = []
    tools = (
        ("avr-gcc", "gcc-avr"),
        ("avr-objcopy", "binutils-avr"),
        ("avr-size", "binutils-avr"),
        ("cc", "gcc"),
        ("make", "make"),
    )
    for tool, package in tools:
        if shutil.which(tool) is None:
            missing.append(f"{tool} ({package})")
    if not Path("/usr/lib/avr/include/avr/io.h").exists():
        missing.append("avr-libc headers (avr-libc)")
    if not Path("/usr/include/simavr/sim_avr.h").exists():
        missing.append("simavr headers (libsimavr-dev)")
    if ctypes.util.find_library("simavr") is None:
        missing.append("libsimavr (libsimavr-dev)")
    return ", ".join(missing) or None


@dataclass(frozen=True)
class FirmwarePaths:
    elf: Path
    hex: Path
    harness: Path


def build_firmware(build_dir: Path = BUILD_DIR) -> FirmwarePaths:
    """``make -C firmware/ports/avr all sim``: the firmware image (within its flash and RAM
    budget) and the harness library. ``SimavrError`` with make's last lines if it fails."""
    reason = missing_tools()
    if reason:
        raise SimavrError(f"cannot build the AVR firmware: missing {reason}")
    command = ["make", "-s", "-C", str(PORT_DIR), f"BUILD={build_dir}", "all", "sim"]
    done = subprocess.run(command, capture_output=True, text=True, check=False)
    if done.returncode != 0:
        tail = "\n".join((done.stdout + done.stderr).strip().splitlines()[-15:])
        raise SimavrError(f"{' '.join(command)} failed (exit {done.returncode}):\n{tail}")
    return FirmwarePaths(
        build_dir / "amr_board.elf", build_dir / "amr_board.hex", build_dir / "libavrsim.so"
    )


class _Counters(ctypes.Structure):
    _fields_ = [  # the layout of avrsim_counters, sim/avrsim.h
        ("cycle", ctypes.c_uint64),
        ("marker_cycles", ctypes.c_uint64),
        ("masked_cycles", ctypes.c_uint64),
        ("avr_resets", ctypes.c_uint32),
        ("stack_bytes", ctypes.c_uint32),
        ("log_errors", ctypes.c_uint32),
        ("tx_bytes", ctypes.c_uint32),
        ("rx_bytes", ctypes.c_uint32),
        ("violations", ctypes.c_uint32 * _RULES),
        ("min_interval_cycles", ctypes.c_int32 * _RULES),
    ]


@dataclass(frozen=True)
class BoardCounters:
    """Since power-on or ``clear_counters``: cycles, the work marker, the bus timing rules."""

    cycle: int
    marker_cycles: int
    """Cycles with PB7 high: the firmware working on received bytes (a frame's CPU time)."""
    masked_cycles: int
    """Cycles with interrupts disabled: interrupt handlers and critical sections."""
    avr_resets: int
    stack_bytes: int
    """The deepest the stack has been since power-on (RAMEND - lowest SP)."""
    log_errors: int
    tx_bytes: int
    rx_bytes: int
    violations: dict[str, int]
    min_interval_cycles: dict[str, int | None]
    """Per timed rule: the shortest interval seen, None if never exercised."""
    required_cycles: dict[str, int]
    """Per timed rule: the shortest interval the LM629 (and the AVR's input) allow."""

    @property
    def total_violations(self) -> int:
        return sum(self.violations.values())


@dataclass(frozen=True)
class Exchange:
    """One request and its reply, timed on the wire in AVR cycles."""

    request: bytes
    reply: bytes
    frames: tuple[Frame, ...]
    sent_cycle: int
    """The first request byte's start bit."""
    request_end_cycle: int
    """The last request byte's stop bit ends."""
    reply_end_cycle: int | None
    """The last reply byte's stop bit ends (None: no complete frame came back)."""
    reply_start_cycle: int | None
    """The first reply byte's start bit (None: nothing came back)."""
    frequency_hz: int

    @property
    def round_trip_s(self) -> float | None:
        if self.reply_end_cycle is None:
            return None
        return (self.reply_end_cycle - self.sent_cycle) / self.frequency_hz


class _Library:
    """The harness's C functions, with their types."""

    def __init__(self, path: Path) -> None:
        try:
            lib = ctypes.CDLL(str(path))
        except OSError as err:
            raise SimavrError(f"{path}: cannot load the simavr harness: {err}") from None
        u8p = ctypes.POINTER(ctypes.c_uint8)
        u64p = ctypes.POINTER(ctypes.c_uint64)
        sigs = {
            "avrsim_open": (ctypes.c_void_p, [ctypes.c_char_p, ctypes.c_int, ctypes.c_uint32,
                                              ctypes.c_char_p, ctypes.c_int]),
            "avrsim_close": (None, [ctypes.c_void_p]),
            "avrsim_run": (ctypes.c_int, [ctypes.c_void_p, ctypes.c_uint64, ctypes.c_uint32]),
            "avrsim_cycle": (ctypes.c_uint64, [ctypes.c_void_p]),
            "avrsim_frequency": (ctypes.c_uint32, [ctypes.c_void_p]),
            "avrsim_reset": (None, [ctypes.c_void_p]),
            "avrsim_send": (ctypes.c_uint64, [ctypes.c_void_p, u8p, ctypes.c_uint32,
                                              ctypes.c_uint32]),
            "avrsim_receive": (ctypes.c_uint32, [ctypes.c_void_p, u8p, u64p, ctypes.c_uint32]),
            "avrsim_uart_byte_cycles": (ctypes.c_uint32, [ctypes.c_void_p]),
            "avrsim_uart_ubrr": (ctypes.c_uint32, [ctypes.c_void_p]),
            "avrsim_uart_u2x": (ctypes.c_int, [ctypes.c_void_p]),
            "avrsim_chip_get": (ctypes.c_int64, [ctypes.c_void_p, ctypes.c_int, ctypes.c_int]),
            "avrsim_chip_set": (ctypes.c_int, [ctypes.c_void_p, ctypes.c_int, ctypes.c_int,
                                               ctypes.c_int64]),
            "avrsim_counters_get": (None, [ctypes.c_void_p, ctypes.POINTER(_Counters)]),
            "avrsim_counters_clear": (None, [ctypes.c_void_p]),
            "avrsim_data": (ctypes.c_int, [ctypes.c_void_p, ctypes.c_uint16]),
            "avrsim_last_error": (ctypes.c_char_p, [ctypes.c_void_p]),
            "avrsim_rule_name": (ctypes.c_char_p, [ctypes.c_int]),
            "avrsim_rule_required": (ctypes.c_int32, [ctypes.c_void_p, ctypes.c_int]),
            "avrsim_chip_field_name": (ctypes.c_char_p, [ctypes.c_int]),
        }  # fmt: skip
        for name, (restype, argtypes) in sigs.items():
            function = getattr(lib, name)
            function.restype = restype
            function.argtypes = argtypes
        self.lib = lib
        self.rules = self._names(lib.avrsim_rule_name)
        if len(self.rules) != _RULES:
            raise SimavrError(f"{path}: {len(self.rules)} bus rules, this binding knows {_RULES}")
        self.fields = {name: index for index, name in enumerate(self._names(
            lib.avrsim_chip_field_name))}  # fmt: skip

    @staticmethod
    def _names(function: ctypes._CFuncPtr) -> list[str]:
        names = []
        while (name := function(len(names))) is not None:
            names.append(name.decode())
        return names


class ChipView:
    """One modelled LM629: ``chip.position = 12345``, ``chip.status``, ``chip.stuck_busy = 1``,
    ``chip.command_count(0x1F)``; the names are the harness's (sim/avrsim.h)."""

    def __init__(self, board: SimavrBoard, index: int) -> None:
        object.__setattr__(self, "_board", board)
        object.__setattr__(self, "_index", index)

    def __getattr__(self, name: str) -> int:
        return self._board._chip_get(self._index, name)

    def __setattr__(self, name: str, value: int) -> None:
        self._board._chip_set(self._index, name, value)

    def command_count(self, code: int) -> int:
        """Completed commands with this code."""
        return self._board._chip_get(self._index, "command_count", offset=code)


def receiver_range(u2x: int, data_bits: int = 8) -> tuple[float, float]:
    """(R_slow, R_fast): the incoming / own baud rate ratios the ATmega2560's receiver accepts
    (datasheet, USART "Asynchronous Operational Range"; also firmware/ports/avr/baud.py)."""
    s, s_f, s_m = (8, 4, 5) if u2x else (16, 8, 9)
    d = data_bits
    return (d + 1) * s / (s - 1 + d * s + s_f), (d + 2) * s / ((d + 1) * s + s_m)


class SimavrBoard:
    """The AVR firmware in simavr (a context manager; ``close`` frees the simulator)."""

    def __init__(
        self,
        paths: FirmwarePaths,
        *,
        jumper_115200: bool = False,
        lm629_clock_hz: int = LM629_CLOCK_HZ,
        boot: bool = True,
    ) -> None:
        self._lib = _Library(paths.harness)
        error = ctypes.create_string_buffer(512)
        handle = self._lib.lib.avrsim_open(
            str(paths.elf).encode(), int(jumper_115200), lm629_clock_hz, error, len(error)
        )
        if not handle:
            raise SimavrError(error.value.decode(errors="replace"))
        self._handle: int | None = handle
        self.frequency_hz = int(self._lib.lib.avrsim_frequency(handle))
        self._decoder = FrameDecoder()
        self._host_rx = bytearray()
        self.name: str | None = None
        if boot:
            try:
                self.boot()
            except BaseException:
                self.close()
                raise

    # -- life cycle -----------------------------------------------------------------------

    def close(self) -> None:
        self.unregister()
        if self._handle is not None:
            self._lib.lib.avrsim_close(self._handle)
            self._handle = None

    def register(self, name: str) -> SimavrBoard:
        """Make this board the serial port ``simavr://NAME``; returns self."""
        install_url_handler()
        BOARDS.add(name, self)
        self.name = name
        return self

    def unregister(self) -> None:
        BOARDS.remove(self.name, self)
        self.name = None

    @classmethod
    def lookup(cls, name: str) -> SimavrBoard:
        return BOARDS.lookup(name)

    def __enter__(self) -> SimavrBoard:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    @property
    def _h(self) -> int:
        if self._handle is None:
            raise SimavrError("the simavr board is closed")
        return self._handle

    def boot(self, timeout_s: float = 0.05) -> None:
        """Run until the firmware has reset both chips and set up its UART."""
        deadline = self.cycle + self.cycles(timeout_s)
        while self.cycle < deadline:
            self.run_until(min(deadline, self.cycle + self.cycles(100e-6)))
            if all(self.chip(i).hardware_resets > 0 and not self.chip(i).in_reset for i in (0, 1)):
                self.run_until(self.cycle + self.cycles(200e-6))
                return
        raise SimavrError(f"the firmware did not reset the LM629s within {timeout_s * 1e3:g} ms")

    def reset(self) -> None:
        """An external reset of the AVR (its pins float, the RST pull-down resets the chips)."""
        self._lib.lib.avrsim_reset(self._h)
        self._decoder = FrameDecoder()

    # -- time -----------------------------------------------------------------------------

    @property
    def cycle(self) -> int:
        return int(self._lib.lib.avrsim_cycle(self._h))

    def now_s(self) -> float:
        return self.cycle / self.frequency_hz

    def cycles(self, seconds: float) -> int:
        return round(seconds * self.frequency_hz)

    def run_until(self, cycle: int, *, stop_tx: int = 0) -> None:
        """Run the AVR to ``cycle`` (or until ``stop_tx`` reply bytes have arrived)."""
        state = self._lib.lib.avrsim_run(self._h, cycle, stop_tx)
        if state:
            error = self._lib.lib.avrsim_last_error(self._h) or b""
            raise SimavrError(
                f"the AVR stopped (simavr cpu state {state}) at cycle {self.cycle}: "
                f"{error.decode(errors='replace').strip() or 'no message'}"
            )

    def run_for(self, seconds: float) -> None:
        self.run_until(self.cycle + self.cycles(seconds))

    # -- the wire -------------------------------------------------------------------------

    @property
    def uart_byte_cycles(self) -> int:
        """Cycles per 10-bit byte at the rate the firmware set (UBRR0, U2X0)."""
        return int(self._lib.lib.avrsim_uart_byte_cycles(self._h))

    @property
    def uart_setting(self) -> tuple[int, int]:
        """(UBRR0, U2X0) as the firmware wrote them."""
        return int(self._lib.lib.avrsim_uart_ubrr(self._h)), int(
            self._lib.lib.avrsim_uart_u2x(self._h)
        )

    def send(self, data: bytes, *, host_baud: int | None = None) -> int:
        """Put bytes on the board's receive line now (after any still being sent), at
        ``host_baud`` (default: the board's own rate); at a rate outside the receiver's range
        they arrive as 0x00 (framing errors). Returns the cycle the last one ends."""
        if host_baud and self.uart_byte_cycles:
            own_baud = 10 * self.frequency_hz / self.uart_byte_cycles
            slow, fast = receiver_range(self.uart_setting[1])
            if not slow <= host_baud / own_baud <= fast:
                data = bytes(len(data))
        buf = (ctypes.c_uint8 * len(data)).from_buffer_copy(data)
        return int(self._lib.lib.avrsim_send(self._h, buf, len(data), host_baud or 0))

    # -- the host's end of the wire (the simavr:// serial port) ------------------------------

    @property
    def host_in_waiting(self) -> int:
        """Reply bytes that have arrived at the host by now."""
        self._host_rx += bytes(b for b, _ in self.receive())
        return len(self._host_rx)

    def host_read(self, size: int, timeout_s: float | None) -> bytes:
        """Up to ``size`` arrived bytes, running the AVR for at most ``timeout_s`` (simulated)
        until there are ``size`` (None: until then, 1 s at most: a board that went quiet)."""
        deadline = self.cycle + self.cycles(1.0 if timeout_s is None else timeout_s)
        while self.host_in_waiting < size and self.cycle < deadline:
            self.run_until(deadline, stop_tx=1)
        out = bytes(self._host_rx[:size])
        del self._host_rx[:size]
        return out

    def host_discard(self) -> None:
        self.host_in_waiting  # noqa: B018 (pulls what has arrived, to drop it)
        self._host_rx.clear()

    def receive(self) -> list[tuple[int, int]]:
        """Board bytes whose stop bit has ended by now: (byte, end cycle)."""
        out: list[tuple[int, int]] = []
        data = (ctypes.c_uint8 * 256)()
        ends = (ctypes.c_uint64 * 256)()
        while n := self._lib.lib.avrsim_receive(self._h, data, ends, 256):
            out += [(data[i], int(ends[i])) for i in range(n)]
        return out

    def exchange(
        self, request: bytes, *, timeout_s: float = 0.05, host_baud: int | None = None
    ) -> Exchange:
        """Send ``request`` now and run until a whole reply frame has arrived, or for
        ``timeout_s`` after the request's last byte (then ``reply_end_cycle`` is None). Bytes
        that arrived before are dropped. (This and the ``simavr://`` port both take the board's
        bytes: use one of them at a time.)"""
        self._decoder.feed(bytes(b for b, _ in self.receive()))
        sent = self.cycle
        end = self.send(request, host_baud=host_baud)
        deadline = end + self.cycles(timeout_s)
        reply = bytearray()
        frames: list[Frame] = []
        first_start: int | None = None
        last_end: int | None = None
        while not frames and self.cycle < deadline:
            self.run_until(deadline, stop_tx=1)
            for byte, byte_end in self.receive():
                if first_start is None:
                    first_start = byte_end - self.uart_byte_cycles
                reply.append(byte)
                frames += self._decoder.feed(bytes([byte]), byte_end / self.frequency_hz)
                if frames and last_end is None:
                    last_end = byte_end
        return Exchange(
            bytes(request), bytes(reply), tuple(frames), sent, end, last_end, first_start,
            self.frequency_hz,
        )  # fmt: skip

    # -- the chips and the counters ----------------------------------------------------------

    def chip(self, index: int) -> ChipView:
        if index not in (0, 1):
            raise SimavrError(f"chip {index!r}: the board has chips 0 and 1")
        return ChipView(self, index)

    def _field(self, name: str) -> int:
        try:
            return self._lib.fields[name]
        except KeyError:
            known = ", ".join(self._lib.fields)
            raise SimavrError(f"LM629 model has no field {name!r} (fields: {known})") from None

    def _chip_get(self, index: int, name: str, *, offset: int = 0) -> int:
        value = int(self._lib.lib.avrsim_chip_get(self._h, index, self._field(name) + offset))
        if value == -(1 << 63):
            raise SimavrError(f"chip {index}: no value {name}{f' {offset:#x}' if offset else ''}")
        return value

    def _chip_set(self, index: int, name: str, value: int) -> None:
        if self._lib.lib.avrsim_chip_set(self._h, index, self._field(name), int(value)) != 0:
            raise SimavrError(f"chip {index}: {name} cannot be set")

    def counters(self) -> BoardCounters:
        raw = _Counters()
        self._lib.lib.avrsim_counters_get(self._h, ctypes.byref(raw))
        rules = self._lib.rules
        return BoardCounters(
            cycle=raw.cycle,
            marker_cycles=raw.marker_cycles,
            masked_cycles=raw.masked_cycles,
            avr_resets=raw.avr_resets,
            stack_bytes=raw.stack_bytes,
            log_errors=raw.log_errors,
            tx_bytes=raw.tx_bytes,
            rx_bytes=raw.rx_bytes,
            violations={rules[i]: raw.violations[i] for i in range(_RULES)},
            min_interval_cycles={
                rules[i]: None
                if raw.min_interval_cycles[i] == _NEVER
                else raw.min_interval_cycles[i]
                for i in range(_RULES)
            },
            required_cycles={
                rules[i]: int(self._lib.lib.avrsim_rule_required(self._h, i)) for i in range(_RULES)
            },
        )

    def clear_counters(self) -> None:
        self._lib.lib.avrsim_counters_clear(self._h)

    def data(self, address: int) -> int:
        """A byte of the AVR's data space (I/O registers at 0x20-0x1FF, SRAM from 0x200)."""
        value = int(self._lib.lib.avrsim_data(self._h, address))
        if value < 0:
            raise SimavrError(f"data address 0x{address:04X} is outside the ATmega2560's")
        return value


BOARDS: BoardRegistry[SimavrBoard] = BoardRegistry("simavr board", SimavrError)
"""The boards ``simavr://NAME`` opens (``SimavrBoard.register``)."""
