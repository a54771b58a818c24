"""The ``amr-hil`` command line: one subcommand per module in ``amr_hil.commands``.

Each command module exposes ``add_arguments(parser)`` and ``main(args) -> int``. A user's mistake
(``amr_hil.errors.USER_ERRORS``: the application's and the driver's) is printed as one line and
exits with status 2; a lost link (``LINK_LOST``) before a run's loop took over, e.g. during
``configure()``, is one line and status 3, as a link lost mid-run; nothing else is caught here.

Only the module of the command being run is imported (``amr-hil --help`` imports none of them,
``amr-hil run --help`` only ``amr_hil.commands.run``), and process-wide settings are made here,
for the commands that need them, before their modules load (``SINGLE_BLAS_THREAD``).
"""

from __future__ import annotations

import argparse
import importlib
import math
import os
import sys
from collections.abc import Iterable, Sequence
from pathlib import Path
from typing import TYPE_CHECKING

from amr_hil import __version__
from amr_hil.errors import LINK_LOST, USER_ERRORS

if TYPE_CHECKING:
    from amr_hil.config import Config

COMMANDS: dict[str, str] = {
    "sim": "kinematic simulation of a path under the controller, no board",
    "run": "drive a path on a board: the emulated one by default, or --port / --can",
    "check": "bring-up check: drive each wheel alone and compare with config.wheels",
    "identify": "fit the emulator's motor model to the wheels (off the ground), write an overlay",
    "calibrate": "UMBmark squares: corrected wheel radii and half track, write an overlay",
    "tune": "LM629 filter values for a velocity-loop bandwidth and overshoot, from the motor model",
    "emulate": "serve the emulated LM629 + DME60 board on a pty or as an slcan adapter",
    "replay": "summarise, plot, export or re-simulate an MCAP run log",
    "compare": "overlay and quantify several run logs",
    "sweep": "a campaign of lockstep runs from a spec (grid / random / Latin hypercube); --report",
    "summarize": "the replay summary of many run logs as one table, in parallel",
}

SINGLE_BLAS_THREAD = frozenset(
    {"run", "check", "emulate", "sweep", "identify", "calibrate", "tune", "summarize"}
)
"""Commands that run the emulated board, the loop, the motor model or parallel workers: OpenBLAS
(numpy, scipy) gets one thread unless the environment says otherwise. The stack's matrices are
5 x 5 at most, and after each BLAS call the idle worker threads spin on the other core, which the
emulator and the log writer need (``bench/emulator.py`` measured CPU time at twice the wall time
for a short lockstep run without this). OpenBLAS reads the variable when numpy loads, so it is
set before the command's module is imported; a sweep's workers (forked or spawned) inherit it: a
lockstep run of the 3.1 path took 0.35-0.53 s in a worker with OpenBLAS's threads, 0.21-0.24 s
with one; `identify --lockstep` took the same 13 s of wall time either way but 25.6 s of CPU
with the threads, 13.4 s with one."""


def add_config_arguments(parser: argparse.ArgumentParser) -> None:
    """``--config FILE`` and repeatable ``--set section.key=value``, shared by every command."""
    parser.add_argument("--config", type=Path, help="TOML configuration file (default: built-in)")
    parser.add_argument(
        "--set",
        dest="overrides",
        action="append",
        default=[],
        metavar="SECTION.KEY=VALUE",
        help="override one configuration value; repeatable",
    )


def seconds(text: str) -> float:
    """An argparse type: a finite duration > 0 s (``--duration``)."""
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a number of seconds, got {text!r}") from None
    if not (value > 0.0 and math.isfinite(value)):
        raise argparse.ArgumentTypeError(f"must be a finite time > 0 s, got {text!r}")
    return value


def config_from_args(args: argparse.Namespace) -> Config:
    from amr_hil.config import load_config

    return load_config(args.config, args.overrides)


def build_parser(commands: Iterable[str] | None = None) -> argparse.ArgumentParser:
    """The parser; only the subcommands in ``commands`` (default: all) get their arguments,
    which imports their modules. The others are listed by name and help text only."""
    wanted = set(COMMANDS) if commands is None else set(commands)
    parser = argparse.ArgumentParser(
        prog="amr-hil", description="Path tracking for a differential-drive robot on LM629 boards."
    )
    parser.add_argument("--version", action="version", version=f"amr-hil {__version__}")
    sub = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")
    for name, help_text in COMMANDS.items():
        cmd = sub.add_parser(name, help=help_text, description=help_text)
        if name in wanted:
            module = importlib.import_module(f"amr_hil.commands.{name}")
            add_config_arguments(cmd)
            module.add_arguments(cmd)
            cmd.set_defaults(handler=module.main)
    return parser


def command_named(argv: Sequence[str]) -> str | None:
    """The subcommand ``argv`` names: its first argument that is not an option, if a command."""
    first = next((arg for arg in argv if not arg.startswith("-")), None)
    return first if first in COMMANDS else None


def main(argv: Sequence[str] | None = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    command = command_named(argv)
    if command in SINGLE_BLAS_THREAD:
        os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
    parser = build_parser(() if command is None else (command,))
    args = parser.parse_args(argv)
    try:
        return int(args.handler(args))
    except LINK_LOST as err:  # before the run's loop (PING, configure): a link fault, not a user's
        from amr_hil.safety import StopReason

        print(f"amr-hil {args.command}: link to the board lost: {err}", file=sys.stderr)
        return StopReason.LINK_FAULT.exit_status
    except USER_ERRORS as err:
        print(f"amr-hil {args.command}: error: {err}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print(f"amr-hil {args.command}: interrupted", file=sys.stderr)
        return 130
    except BrokenPipeError:
        # The reader of stdout left (``amr-hil replay LOG | head``): no traceback, and none at
        # interpreter exit either when Python flushes stdout once more.
        devnull = os.open(os.devnull, os.O_WRONLY)
        os.dup2(devnull, sys.stdout.fileno())
        return 1


if __name__ == "__main__":
    sys.exit(main())
