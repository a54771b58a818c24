"""The C board firmware (firmware/core) in the emulator: its host build bound with ctypes.

``CBoardFirmware(world, settings)`` has ``BoardFirmware``'s interface (``receive``, ``tick``,
``receive_can``, ``next_event_s``, ``stats``, ...), so every front end runs either firmware
(``EmulatorSettings.firmware``, ``amr_hil_firmware_sim.firmwares.make_firmware``). The firmware's
HAL (firmware/core/amr_hal.h) goes to the chips' byte-level bus faces
(``amr_hil_firmware_sim.chip.Lm629Bus``) and to a virtual microsecond clock; the link bytes stay in
C (firmware/ports/host).

Time. A call at ``now_s`` is one poll of the firmware's main loop at ``round(now_s * 1e6)`` us.
The firmware's work takes no emulator time (the world does not advance during it, as with the
Python firmware); its busy waits do move the clock it reads: a status read that sees busy moves
the bus clock to where busy ends (``Lm629Bus``), and the firmware's clock follows, so a chip
stuck busy (``chip.stuck_busy``) times out after the firmware's 5 ms. The firmware stamps
frames with the time it read at the start of the poll, so these waits never show in a reply.

CAN. The C core has no CAN code: this module reassembles requests with
``amr_hil_drivers.can_mapping.CanReassembler``, hands each one to the core's frame handler
(``amr_fw_handle_frame``) and segments the reply with ``amr_hil_drivers.can_mapping.can_frames``,
the same codec ``BoardFirmware`` uses (docs/protocol.md section 10).

The library is built by ``make firmware-host`` (``python -m amr_hil_firmware_sim.c_firmware``), or
on first use, with ``$CC`` (default gcc) into ``build/firmware-host/`` beside firmware/, named by a
hash of its sources and flags; ``AMR_HIL_FIRMWARE_LIB`` names a prebuilt one instead.
"""

from __future__ import annotations

import ctypes
import hashlib
import os
import shutil
import subprocess
import sys
import tempfile
from ctypes import (
    CFUNCTYPE,
    POINTER,
    Structure,
    byref,
    c_int,
    c_int32,
    c_uint8,
    c_uint16,
    c_uint32,
    c_void_p,
)
from functools import cache
from pathlib import Path

from amr_hil_drivers.can_mapping import CanReassembler, can_frames, is_protocol_can_id
from amr_hil_drivers.framing import MAX_PAYLOAD, Frame
from amr_hil_firmware_sim.chip import Lm629Bus
from amr_hil_firmware_sim.errors import EmulatorError
from amr_hil_firmware_sim.firmware import (
    FirmwareStats,
    WatchdogState,
    board_time_us,
    sim_truth_words,
)
from amr_hil_firmware_sim.settings import EmulatorSettings
from amr_hil_firmware_sim.world import EmulatedWorld

FIRMWARE_DIR = Path(__file__).resolve().parent.parent / "firmware"
BUILD_DIR = FIRMWARE_DIR.parent / "build" / "firmware-host"
CFLAGS = ("-std=c99", "-Wall", "-Wextra", "-Werror", "-O2", "-fPIC", "-shared")
LIBRARY_ENV = "AMR_HIL_FIRMWARE_LIB"
_U32 = 0xFFFFFFFF
_WATCHDOG_STATES = (WatchdogState.IDLE, WatchdogState.STOPPING, WatchdogState.STOPPED)


class CFirmwareError(EmulatorError, RuntimeError):
    """The C firmware's host library cannot be built or loaded, or it failed; says why."""


def _sources() -> list[Path]:
    dirs = (FIRMWARE_DIR / "core", FIRMWARE_DIR / "ports" / "host")
    files = sorted(f for d in dirs for f in d.glob("*.[ch]"))
    if not any(f.name == "amr_fw.c" for f in files):
        raise CFirmwareError(
            f"emulator.firmware = 'c': the C firmware sources are not in {FIRMWARE_DIR} (an "
            f"installed, not editable, amr-hil); use an editable install (pip install -e .), set "
            f"{LIBRARY_ENV} to a built library, or set emulator.firmware = 'python'"
        )
    return files


def build_command(output: Path) -> list[str]:
    """The compiler command line that builds the host library into ``output``."""
    compiler = os.environ.get("CC", "gcc")
    sources = [str(f) for f in _sources() if f.suffix == ".c"]
    includes = [f"-I{FIRMWARE_DIR / 'core'}", f"-I{FIRMWARE_DIR / 'ports' / 'host'}"]
    return [compiler, *CFLAGS, *includes, "-o", str(output), *sources]


def build_library(output: Path | None = None, *, quiet: bool = True) -> Path:
    """Build the host library (unless one built from the same sources and flags exists); its
    path. ``output`` overrides the hash-named file in ``BUILD_DIR``."""
    digest = hashlib.sha256()
    for part in (*CFLAGS, os.environ.get("CC", "gcc")):
        digest.update(part.encode() + b"\0")
    for source in _sources():
        digest.update(source.name.encode() + b"\0" + source.read_bytes() + b"\0")
    target = output or BUILD_DIR / f"libamr_fw_host-{digest.hexdigest()[:16]}.so"
    if output is None and target.exists():
        return target
    command = build_command(target)
    if shutil.which(command[0]) is None:
        raise CFirmwareError(
            f"emulator.firmware = 'c' needs a C compiler to build firmware/ports/host: "
            f"{command[0]!r} not found (Debian: apt-get install gcc; or set CC), or set "
            "emulator.firmware = 'python'"
        )
    try:
        target.parent.mkdir(parents=True, exist_ok=True)
    except OSError as err:
        raise CFirmwareError(f"cannot create {target.parent} for the host library: {err}") from None
    fd, tmp = tempfile.mkstemp(suffix=".so", dir=target.parent)
    os.close(fd)
    command = build_command(Path(tmp))
    if not quiet:
        print(" ".join(command), file=sys.stderr)
    done = subprocess.run(command, capture_output=True, text=True, check=False)
    if done.returncode != 0:
        Path(tmp).unlink(missing_ok=True)
        first = (done.stderr.strip().splitlines() or ["no output"])[0]
        raise CFirmwareError(f"building the C firmware host library failed: {first}")
    os.replace(tmp, target)
    return target


# -- the C interface (firmware/core/amr_fw.h, amr_hal.h; firmware/ports/host/amr_host.h) -----

_WRITE = CFUNCTYPE(None, c_void_p, c_uint8, c_uint8)
_READ = CFUNCTYPE(c_uint8, c_void_p, c_uint8)
_MICROS = CFUNCTYPE(c_uint32, c_void_p)
_GETC = CFUNCTYPE(c_int, c_void_p)
_PUTC = CFUNCTYPE(None, c_void_p, c_uint8)


class _Hal(Structure):
    _fields_ = (
        ("ctx", c_void_p),
        ("lm_write_command", _WRITE),
        ("lm_write_data", _WRITE),
        ("lm_read_data", _READ),
        ("lm_read_status", _READ),
        ("micros", _MICROS),
        ("link_getc", _GETC),
        ("link_putc", _PUTC),
    )


class _Pose(Structure):
    _fields_ = (("x_um", c_int32), ("y_um", c_int32), ("theta_urad", c_int32))


_SIM_TRUTH = CFUNCTYPE(None, c_void_p, POINTER(_Pose))


class _Config(Structure):
    _fields_ = (
        ("watchdog_ms", c_uint16),
        ("simulator", c_uint8),
        ("sim_truth", _SIM_TRUTH),
        ("sim_ctx", c_void_p),
    )


class _Frame(Structure):
    _fields_ = (
        ("seq", c_uint8),
        ("addr", c_uint8),
        ("op", c_uint8),
        ("len", c_uint8),
        ("payload", c_uint8 * MAX_PAYLOAD),
    )


class _Stats(Structure):
    _fields_ = tuple(
        (name, c_uint32)
        for name in (
            "frames_received",
            "crc_errors",
            "error_replies",
            "ignored_frames",
            "watchdog_trips",
        )
    )


@cache
def load_library() -> ctypes.CDLL:
    """The host library (``AMR_HIL_FIRMWARE_LIB``, else built or found by ``build_library``)."""
    named = os.environ.get(LIBRARY_ENV)
    path = Path(named) if named else build_library()
    try:
        lib = ctypes.CDLL(str(path))
    except OSError as err:
        raise CFirmwareError(f"cannot load the C firmware host library {path}: {err}") from None
    for name, restype, argtypes in (
        ("amr_host_new", c_void_p, (POINTER(_Hal), POINTER(_Config))),
        ("amr_host_delete", None, (c_void_p,)),
        ("amr_host_fw", c_void_p, (c_void_p,)),
        ("amr_host_poll", c_int, (c_void_p, ctypes.c_char_p, ctypes.c_size_t)),
        ("amr_host_output_len", ctypes.c_size_t, (c_void_p,)),
        ("amr_host_take_output", ctypes.c_size_t, (c_void_p, ctypes.c_char_p, ctypes.c_size_t)),
        ("amr_fw_handle_frame", c_int, (c_void_p, POINTER(_Frame), POINTER(_Frame))),
        ("amr_fw_ignore_frame", None, (c_void_p,)),
        ("amr_fw_next_event", c_int, (c_void_p, POINTER(c_int32))),
        ("amr_fw_flags", c_uint8, (c_void_p,)),
        ("amr_fw_watchdog_ms", c_uint16, (c_void_p,)),
        ("amr_fw_watchdog_state", c_uint8, (c_void_p,)),
        ("amr_fw_pending", c_uint8, (c_void_p,)),
        ("amr_fw_get_stats", None, (c_void_p, POINTER(_Stats))),
        ("amr_crc16", c_uint16, (ctypes.c_char_p, c_uint16, c_uint16)),
    ):
        function = getattr(lib, name)
        function.restype = restype
        function.argtypes = argtypes
    return lib


class CBoardFirmware:
    """The C firmware in front of ``world``'s two LM629 chips, as ``BoardFirmware`` is.

    ``simulator=False`` builds it as a real board would be (docs/protocol.md section 7): no
    simulator flags, SIM_TRUTH answered 0x03."""

    def __init__(
        self, world: EmulatedWorld, settings: EmulatorSettings, *, simulator: bool = True
    ) -> None:
        self._host: int | None = None  # set last: close() and __del__ work on a failed init
        self.world = world
        self.settings = settings
        self.buses = tuple(
            Lm629Bus(
                chip,
                busy_us=round(settings.lm629_busy_s * 1e6),
                reset_busy_us=round(settings.lm629_reset_busy_s * 1e6),
            )
            for chip in world.chips
        )
        self._lib = load_library()
        self._can = CanReassembler()
        self._t_us = 0
        self._last_now_us = 0
        self._error: BaseException | None = None
        self._callbacks = self._make_callbacks()
        hal = _Hal(None, *self._callbacks[:4], self._callbacks[4], _GETC(), _PUTC())
        sim_truth = self._callbacks[5] if simulator else _SIM_TRUTH()
        c_config = _Config(round(settings.watchdog_s * 1000.0), int(simulator), sim_truth, None)
        self._host = self._lib.amr_host_new(byref(hal), byref(c_config))
        if not self._host:
            raise CFirmwareError("the C firmware host library could not allocate a board")
        self._fw = self._lib.amr_host_fw(self._host)

    def _make_callbacks(self) -> tuple[object, ...]:
        """The HAL's bus and clock functions, and SIM_TRUTH's. ctypes cannot pass an exception
        through C: one raised inside is kept and raised when the firmware call returns."""
        buses = self.buses

        def keep(err: BaseException) -> None:
            if self._error is None:
                self._error = err

        def write_command(_ctx: object, chip: int, byte: int) -> None:
            try:
                buses[chip].write_command(byte, self._t_us)
            except BaseException as err:
                keep(err)

        def write_data(_ctx: object, chip: int, byte: int) -> None:
            try:
                buses[chip].write_data(byte, self._t_us)
            except BaseException as err:
                keep(err)

        def read_data(_ctx: object, chip: int) -> int:
            try:
                return buses[chip].read_data(self._t_us)
            except BaseException as err:
                keep(err)
                return 0

        def read_status(_ctx: object, chip: int) -> int:
            try:
                bus = buses[chip]
                status = bus.read_status(self._t_us)
                if bus.t_us > self._t_us:
                    self._t_us = bus.t_us  # the firmware waited on busy that long
                return status
            except BaseException as err:
                keep(err)
                return 0

        def micros(_ctx: object) -> int:
            return self._t_us & _U32

        def sim_truth(_ctx: object, pose: ctypes._Pointer[_Pose]) -> None:
            try:
                pose[0] = _Pose(*sim_truth_words(self.world))
            except BaseException as err:
                keep(err)

        return (
            _WRITE(write_command),
            _WRITE(write_data),
            _READ(read_data),
            _READ(read_status),
            _MICROS(micros),
            _SIM_TRUTH(sim_truth),
        )

    def close(self) -> None:
        """Free the C board (the object is unusable afterwards)."""
        if self._host:
            self._lib.amr_host_delete(self._host)
            self._host = None

    def __del__(self) -> None:
        self.close()

    def _at(self, now_s: float) -> None:
        if not self._host:
            raise CFirmwareError("the C firmware was closed")
        self._t_us = self._last_now_us = board_time_us(now_s)

    def _raise_pending(self) -> None:
        if self._error is not None:
            err, self._error = self._error, None
            raise err

    def _poll(self, data: bytes, now_s: float) -> bytes:
        self._at(now_s)
        failed = self._lib.amr_host_poll(self._host, data, len(data))
        self._raise_pending()
        if failed:
            raise CFirmwareError("the C firmware host library ran out of memory for its output")
        n = self._lib.amr_host_output_len(self._host)
        if not n:
            return b""
        out = ctypes.create_string_buffer(n)
        self._lib.amr_host_take_output(self._host, out, n)
        return out.raw

    # -- BoardFirmware's interface ----------------------------------------------------------

    def receive(self, data: bytes, now_s: float) -> bytes:
        """Bytes from the host at board time ``now_s``; returns the reply bytes (maybe none)."""
        return self._poll(bytes(data), now_s)

    def tick(self, now_s: float) -> bytes:
        """The main loop without new bytes at ``now_s`` (stale partial frame, watchdog)."""
        return self._poll(b"", now_s)

    def receive_can(
        self, arbitration_id: int, data: bytes, now_s: float
    ) -> list[tuple[int, bytes]]:
        """One CAN frame from the host (docs/protocol.md section 10); returns reply frames."""
        if not is_protocol_can_id(arbitration_id):
            self._lib.amr_fw_ignore_frame(self._fw)
            return []
        frame = self._can.feed(arbitration_id, bytes(data), now_s)
        if frame is None:
            return []
        self._at(now_s)
        request = _Frame(frame.seq, frame.addr, frame.op, len(frame.payload))
        ctypes.memmove(request.payload, frame.payload, len(frame.payload))
        reply = _Frame()
        answered = self._lib.amr_fw_handle_frame(self._fw, byref(request), byref(reply))
        self._raise_pending()
        if not answered:
            return []
        out = Frame(reply.seq, reply.addr, reply.op, bytes(reply.payload[: reply.len]))
        return [(f.arbitration_id, f.data) for f in can_frames(out)]

    def next_event_s(self) -> float | None:
        """When ``tick`` has something to do next (watchdog expiry or a stop poll), if ever."""
        due = c_int32()
        if not self._lib.amr_fw_next_event(self._fw, byref(due)):
            return None
        return (self._last_now_us + due.value) / 1e6

    @property
    def flags(self) -> int:
        return int(self._lib.amr_fw_flags(self._fw))

    @property
    def watchdog(self) -> WatchdogState:
        return _WATCHDOG_STATES[self._lib.amr_fw_watchdog_state(self._fw)]

    @property
    def watchdog_ms(self) -> int:
        return int(self._lib.amr_fw_watchdog_ms(self._fw))

    @property
    def watchdog_s(self) -> float:
        return self.watchdog_ms / 1000.0

    @property
    def pending(self) -> int:
        return int(self._lib.amr_fw_pending(self._fw))

    @property
    def stats(self) -> FirmwareStats:
        stats = _Stats()
        self._lib.amr_fw_get_stats(self._fw, byref(stats))
        return FirmwareStats(
            stats.frames_received,
            stats.crc_errors,
            stats.error_replies,
            stats.ignored_frames,
            stats.watchdog_trips,
        )

    @property
    def frames_received(self) -> int:
        return self.stats.frames_received

    @property
    def crc_errors(self) -> int:
        return self.stats.crc_errors

    @property
    def error_replies(self) -> int:
        return self.stats.error_replies

    @property
    def ignored_frames(self) -> int:
        return self.stats.ignored_frames

    @property
    def watchdog_trips(self) -> int:
        return self.stats.watchdog_trips


def main(argv: list[str] | None = None) -> int:
    """``python -m amr_hil_firmware_sim.c_firmware [OUTPUT]``: build the host library, print
    its path."""
    args = sys.argv[1:] if argv is None else argv
    try:
        path = build_library(Path(args[0]) if args else None, quiet=False)
        ctypes.CDLL(str(path))
    except OSError as err:
        print(f"amr-hil: the built host library does not load: {err}", file=sys.stderr)
        return 2
    except CFirmwareError as err:
        print(f"amr-hil: {err}", file=sys.stderr)
        return 2
    print(path)
    return 0


if __name__ == "__main__":
    sys.exit(main())
