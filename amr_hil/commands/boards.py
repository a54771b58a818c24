"""Which board a command drives (``run``, ``check``): the arguments, opening it, stopping it.

No ``--port`` / ``--can`` starts the emulated board on a pty in a subprocess
(``python -m amr_hil emulate --pty`` with the same ``--config`` / ``--set``) and stops it on
every exit path. ``--port URL`` (any pyserial URL) or ``--can INTERFACE:CHANNEL`` (any python-can
interface) use a real board or an external emulator. ``--lockstep`` runs the emulated board
in-process on a virtual clock (``amrsim://`` serial, or with ``--can amrsim[:NAME]`` the
``amrsim`` python-can interface).
"""

from __future__ import annotations

import argparse
import contextlib
import ctypes
import itertools
import os
import signal
import subprocess
import sys
import threading
from collections import deque
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import IO, Any

from amr_hil.config import Config, check_run_timing
from amr_hil.errors import USER_ERRORS, AmrHilError
from amr_hil.safety import StopReason, StopRequest
from amr_hil.settings import board_settings, check_lm629_words, emulator_settings
from amr_hil_drivers.clock import Clock, LockstepLinkClock, WallClock
from amr_hil_drivers.errors import BoardError, LinkFault, LinkTimeout, ProtocolError

PACKAGE_ROOT = Path(__file__).resolve().parents[2]
EMULATOR_START_TIMEOUT_S = 15.0
EMULATOR_STOP_TIMEOUT_S = 5.0

_lockstep_names = itertools.count()


def add_board_arguments(parser: argparse.ArgumentParser) -> None:
    """``--port URL`` | ``--can INTERFACE:CHANNEL``, and ``--lockstep``; none of them: the
    embedded emulated board on a pty (``open_board``)."""
    where = parser.add_mutually_exclusive_group()
    where.add_argument(
        "--port", metavar="URL", help="serial port or pyserial URL of the board (/dev/ttyUSB0, ...)"
    )
    where.add_argument(
        "--can",
        metavar="INTERFACE:CHANNEL",
        help="python-can interface:channel (socketcan:can0)",
    )
    parser.add_argument(
        "--lockstep",
        action="store_true",
        help="in-process emulated board on a virtual clock (with --can: --can amrsim[:NAME])",
    )


def _set_parent_death_signal() -> None:
    """Linux: the emulator gets SIGTERM if this host process dies (even by SIGKILL)."""
    with contextlib.suppress(Exception):
        libc = ctypes.CDLL(None, use_errno=True)
        libc.prctl(1, signal.SIGTERM)  # PR_SET_PDEATHSIG


class EmbeddedEmulator:
    """``python -m amr_hil emulate --pty`` as a child in its own session (Ctrl-C is ours).

    Its stdout gives the pty path (first line); its stderr is kept quiet and shown only when it
    fails to start. On Linux it is sent SIGTERM should this process die, even by SIGKILL.
    """

    def __init__(self, config_file: Path | None, overrides: list[str]) -> None:
        command = [sys.executable, "-m", "amr_hil", "emulate", "--pty"]
        if config_file is not None:
            command += ["--config", str(config_file)]
        for text in overrides:
            command += ["--set", text]
        self.command = command
        env = dict(os.environ)
        env["PYTHONPATH"] = os.pathsep.join(
            p for p in (str(PACKAGE_ROOT), env.get("PYTHONPATH", "")) if p
        )
        self.process = subprocess.Popen(
            command,
            stdin=subprocess.DEVNULL,
            stdout=subprocess.PIPE,
            stderr=subprocess.PIPE,
            start_new_session=True,
            preexec_fn=_set_parent_death_signal if sys.platform.startswith("linux") else None,
            env=env,
        )
        self.stderr_tail: deque[str] = deque(maxlen=5)
        assert self.process.stderr is not None
        threading.Thread(
            target=_keep_tail,
            args=(self.process.stderr, self.stderr_tail),
            name="emulator-stderr",
            daemon=True,
        ).start()
        self.port = self._first_line()
        assert self.process.stdout is not None
        threading.Thread(
            target=_drain, args=(self.process.stdout,), name="emulator-stdout", daemon=True
        ).start()

    def _first_line(self) -> str:
        assert self.process.stdout is not None
        line: list[bytes] = []
        reader = threading.Thread(
            target=lambda: line.append(self.process.stdout.readline()),  # type: ignore[union-attr]
            daemon=True,
        )
        reader.start()
        reader.join(EMULATOR_START_TIMEOUT_S)
        text = line[0].decode(errors="replace").strip() if line else ""
        if not text:
            status = self.process.poll()
            self.stop()
            how = (
                f"exited with status {status}"
                if status is not None
                else f"printed no pty path within {EMULATOR_START_TIMEOUT_S:g} s"
            )
            said = " | ".join(self.stderr_tail)
            raise AmrHilError(
                f"the emulated board ({' '.join(self.command[1:])}) {how}"
                + (f": {said}" if said else "")
            )
        return text

    def stop(self) -> None:
        """SIGTERM, wait, then SIGKILL; safe to call twice."""
        if self.process.poll() is None:
            with contextlib.suppress(ProcessLookupError):
                self.process.send_signal(signal.SIGTERM)
            try:
                self.process.wait(EMULATOR_STOP_TIMEOUT_S)
            except subprocess.TimeoutExpired:
                self.process.kill()
                self.process.wait()


def _keep_tail(stream: IO[bytes], tail: deque[str]) -> None:
    """Keep the emulator's last stderr lines (shown only if it fails to start)."""
    with contextlib.suppress(OSError, ValueError):
        for line in stream:
            tail.append(line.decode(errors="replace").strip())


def _drain(stream: IO[bytes]) -> None:
    with contextlib.suppress(OSError, ValueError):
        while stream.read(4096):
            pass


@dataclass(frozen=True)
class Target:
    """Where the run goes: the board's description, the clock, and whether it has ground truth."""

    description: str
    clock: Clock
    realtime: bool


def _split_can(text: str) -> tuple[str, str]:
    interface, sep, channel = text.partition(":")
    if not interface or (sep and not channel):
        raise AmrHilError(f"--can {text!r}: expected INTERFACE:CHANNEL, e.g. socketcan:can0")
    return interface, channel


def _lockstep_can(text: str) -> tuple[str, str]:
    """(interface, NAME) of ``--lockstep --can``: ``amrsim[:NAME]``, or ``faulty:`` options in
    front of ``bus=amrsim:NAME``."""
    from amr_hil_firmware_sim.can_faulty import parse_channel

    interface, _, channel = text.partition(":")
    if interface == "faulty":
        _, inner, name = parse_channel(channel)
        if inner == "amrsim":
            return interface, name
    elif interface == "amrsim":
        return interface, channel
    raise AmrHilError(
        f"--lockstep --can {text!r}: the in-process board is the python-can interface 'amrsim'; "
        "use --can amrsim, --can amrsim:NAME or --can 'faulty:?OPTIONS&bus=amrsim:NAME'"
    )


def _lockstep_port(url: str) -> str:
    """NAME of ``--lockstep --port``: ``amrsim://NAME``, or a ``faulty://`` URL in front of it."""
    from amr_hil_firmware_sim.urlhandler.protocol_faulty import SCHEME, parse_url

    inner = parse_url(url)[1] if url.lower().startswith(SCHEME) else url
    if not inner.startswith("amrsim://") or inner == "amrsim://":
        raise AmrHilError(
            f"--lockstep --port {url!r}: the in-process board is amrsim://NAME; leave --port "
            "out, or use amrsim://NAME or faulty://?OPTIONS&url=amrsim://NAME"
        )
    return inner.removeprefix("amrsim://")


@contextlib.contextmanager
def open_board(args: argparse.Namespace, config: Config) -> Iterator[tuple[Any, Target]]:
    """Open the board the arguments name; everything started here is stopped on exit.

    First the limits must be LM629 words at this config (``check_lm629_words``), so no speed
    or acceleration the loop may command is out of the chip's range or rounds to another, and
    the loop rate, ``board.link_loss_s`` and the watchdog must fit (``check_run_timing``)."""
    from amr_hil_drivers.board import Board

    check_lm629_words(config)
    check_run_timing(config)
    settings = board_settings(config)
    with contextlib.ExitStack() as stack:
        if args.lockstep:
            from amr_hil_firmware_sim.lockstep import LockstepBoard

            name = f"run{os.getpid()}-{next(_lockstep_names)}"
            if args.can is not None:
                interface, channel = _lockstep_can(args.can)
                name = channel or name
                channel = args.can.partition(":")[2] if interface == "faulty" else name
            elif args.port is not None:
                name = _lockstep_port(args.port)
            lockstep = stack.enter_context(LockstepBoard(emulator_settings(config)).register(name))
            link_clock = LockstepLinkClock(lockstep.clock)  # deterministic reply deadlines
            if args.can is not None:
                board = Board.open_can(interface, channel, settings, clock=link_clock)
                description = f"lockstep board over CAN ({interface}:{channel})"
            else:
                url = args.port if args.port is not None else f"amrsim://{name}"
                board = Board.open_serial(url, settings, clock=link_clock)
                description = f"lockstep board over serial ({url})"
            description += f", {config.emulator.firmware} firmware"
            target = Target(description, lockstep.clock, realtime=False)
        elif args.can is not None:
            interface, channel = _split_can(args.can)
            kwargs: dict[str, Any] = {"sleep_after_open": 0} if interface == "slcan" else {}
            board = Board.open_can(interface, channel, settings, **kwargs)
            target = Target(f"CAN {interface}:{channel}", WallClock(), realtime=True)
        elif args.port is not None:
            if args.port.lower().startswith("faulty://"):
                from amr_hil_firmware_sim.urlhandler import install_url_handler

                install_url_handler()  # the package that holds protocol_faulty
            board = Board.open_serial(args.port, settings)
            target = Target(f"serial {args.port}", WallClock(), realtime=True)
        else:
            emulator = EmbeddedEmulator(args.config, list(args.overrides))
            stack.callback(emulator.stop)
            board = Board.open_serial(emulator.port, settings)
            target = Target(f"emulated board on {emulator.port}", WallClock(), realtime=True)
        guard = BoardGuard(board)
        stack.push(guard.exit)
        yield guard, target


class BoardGuard:
    """The opened board for the run; on exit its context manager stops the motors again.

    The loop has already ramped down and turned the motors off (or found the link dead, when
    ``Board.__exit__`` makes one short zero-velocity attempt), so after a clean body exit a
    failure of this second, best-effort stop does not replace the run's own reported outcome.
    """

    def __init__(self, board: Any) -> None:
        self.board = board

    def __getattr__(self, name: str) -> Any:
        return getattr(self.board, name)

    def exit(self, *exc_info: Any) -> bool:
        try:
            self.board.__exit__(*exc_info)
        except USER_ERRORS:
            if exc_info[0] is not None:
                raise
        return False


class Interrupted(Exception):
    """A stop was requested (SIGINT / SIGTERM / SIGHUP) while a command drove the wheels."""


DRIVE_FAILURES = (Interrupted, BoardError, LinkFault, LinkTimeout, ProtocolError)
"""What ends a board command's drive early: ``failed_drive`` turns each into its exit."""


def failed_drive(
    command: str, err: BaseException, board: Any, request: StopRequest, where: str = ""
) -> int:
    """One line on stderr for a drive that ``err`` ended, and the exit status: a stop request
    (the wheels are stopped smoothly first), a board fault, or a lost link (``where`` says
    which wheel, if the command drives one at a time)."""
    prefix = f"amr-hil {command}: {where}: " if where else f"amr-hil {command}: "
    if isinstance(err, Interrupted):
        stop = request.stop
        assert stop is not None
        board.stop_smoothly()
        print(f"amr-hil {command}: {stop.message}; wheels stopped", file=sys.stderr)
        return stop.reason.exit_status
    if isinstance(err, BoardError):
        print(f"{prefix}{err}", file=sys.stderr)
        return StopReason.BOARD_ERROR.exit_status
    print(f"{prefix}link lost: {err}", file=sys.stderr)
    return StopReason.LINK_FAULT.exit_status
