"""Live viewers (``--live``): what the run log writes, served while it is written.

The log writer's tee (``RunLogWriter(tee=...)``) hands every channel and every message, as the
bytes that go into the file, to ``LiveSession.tee``, which passes them on to a Foxglove
WebSocket server (``foxglove_ws``) and/or a rerun stream (``rerun_stream``). Both only append
to a bounded queue on the caller's thread and serve from their own: the loop never waits for a
viewer. The Foxglove server listens on loopback unless ``--live-bind`` says otherwise; clients
can only watch (publishing, services and parameters are refused).
"""

from __future__ import annotations

import argparse
import ipaddress
import os
import sys
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import Any

from amr_hil.live.errors import LiveError
from amr_hil.log.writer import ChannelInfo, LogTee

LIVE_CHOICES = ("foxglove", "rerun", "both")
DEFAULT_PORT = 8765
DEFAULT_BIND = "127.0.0.1"


def _port(text: str) -> int:
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a TCP port number, got {text!r}") from None
    if not 0 <= value <= 65535:
        raise argparse.ArgumentTypeError(f"must be 0..65535 (0: any free port), got {text!r}")
    return value


def add_live_arguments(parser: argparse.ArgumentParser, *, default_choice: str) -> None:
    """``--live [foxglove|rerun|both]``, ``--live-port``, ``--live-bind``, ``--live-rerun-url``."""
    parser.add_argument(
        "--live",
        nargs="?",
        const=default_choice,
        choices=LIVE_CHOICES,
        help=f"serve the run live to Foxglove and/or rerun (default: {default_choice})",
    )
    parser.add_argument(
        "--live-port",
        type=_port,
        default=DEFAULT_PORT,
        metavar="PORT",
        help=f"Foxglove WebSocket port (default {DEFAULT_PORT}; 0 = any free port)",
    )
    parser.add_argument(
        "--live-bind",
        default=DEFAULT_BIND,
        metavar="ADDRESS",
        help=f"address the Foxglove server listens on (default {DEFAULT_BIND}: this machine "
        "only; 0.0.0.0 exposes the run to every network this machine is on)",
    )
    parser.add_argument(
        "--live-rerun-url",
        metavar="URL",
        help="rerun viewer to stream to, e.g. rerun+http://HOST:9876/proxy (default: spawn one "
        "when a display is present, else rerun+http://127.0.0.1:9876/proxy)",
    )


def is_loopback(host: str) -> bool:
    """Whether ``host`` is a loopback address (or ``localhost``)."""
    if host == "localhost":
        return True
    try:
        return ipaddress.ip_address(host).is_loopback
    except ValueError:
        return False


def exposure_warning(host: str, port: int) -> str:
    """The warning printed when the server listens beyond loopback: who can connect."""
    if host in ("0.0.0.0", "::", ""):
        who = f"anyone who can reach this machine on TCP port {port}, on every network it is on"
    else:
        who = f"anyone who can reach {host} on TCP port {port}"
    return (
        f"the live server listens on {host}:{port}: {who}, can connect and watch the run "
        "(no password, no encryption); they cannot command the robot (requests are refused)"
    )


def _say(text: str) -> None:
    """Where the live servers are: stderr, so stdout stays the run's summary (``run --json``)."""
    print(text, file=sys.stderr, flush=True)  # at once: a viewer (or a test) waits for it


def _warn(text: str) -> None:
    print(f"amr-hil: warning: {text}", file=sys.stderr, flush=True)


class _Fanout:
    """A ``LogTee`` that passes everything to several."""

    def __init__(self, tees: Sequence[LogTee]) -> None:
        self._tees = tuple(tees)

    def channel(self, info: ChannelInfo) -> None:
        for tee in self._tees:
            tee.channel(info)

    def message(self, topic: str, log_time_ns: int, data: bytes) -> None:
        for tee in self._tees:
            tee.message(topic, log_time_ns, data)


@dataclass
class LiveSession:
    """The live servers of one run or replay: ``start()``, the ``tee``, ``close()``."""

    choice: str
    host: str = DEFAULT_BIND
    port: int = DEFAULT_PORT
    rerun_url: str | None = None
    motions: list[tuple[float, float, float]] = field(default_factory=list)
    counts_per_m: float = 1.0
    say: Callable[[str], None] = _say
    warn: Callable[[str], None] = _warn
    foxglove: Any = None
    rerun: Any = None
    tee: LogTee | None = None
    closed_lines: list[str] = field(default_factory=list)

    @classmethod
    def from_args(cls, args: argparse.Namespace, **kwargs: Any) -> LiveSession | None:
        if getattr(args, "live", None) is None:
            return None
        return cls(
            args.live,
            host=args.live_bind,
            port=args.live_port,
            rerun_url=args.live_rerun_url,
            **kwargs,
        )

    def start(self) -> LiveSession:
        tees: list[LogTee] = []
        try:
            if self.choice in ("foxglove", "both"):
                from amr_hil.live.foxglove_ws import FoxgloveServer

                self.foxglove = FoxgloveServer(self.host, self.port).start()
                tees.append(self.foxglove)
                self.say(f"live: Foxglove WebSocket server on {self.foxglove.url} (read-only)")
                if not is_loopback(self.host):
                    self.warn(exposure_warning(self.host, self.foxglove.port))
            if self.choice in ("rerun", "both"):
                from amr_hil.live.rerun_stream import RerunStream

                spawn = self.rerun_url is None and bool(
                    os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY")
                )
                self.rerun = RerunStream(
                    url=self.rerun_url,
                    spawn=spawn,
                    motions=self.motions,
                    counts_per_m=self.counts_per_m,
                ).start()
                tees.append(self.rerun)
                self.say(f"live: streaming to {self.rerun.where}")
        except BaseException:
            self.close()
            raise
        self.tee = tees[0] if len(tees) == 1 else _Fanout(tees)
        return self

    def waiting_for_subscriber(self) -> bool:
        return self.foxglove is not None and not self.foxglove.has_subscriber()

    def close(self) -> list[str]:
        """Stop serving; the end-of-run lines (what was served, what was lost)."""
        lines: list[str] = []
        if self.foxglove is not None:
            stats = self.foxglove.close()
            line = f"live foxglove {self.foxglove.url}: {stats.describe()}"
            if self.foxglove.failure is not None:
                line += f"; the server stopped early: {self.foxglove.failure}"
            lines.append(line)
            self.foxglove = None
        if self.rerun is not None:
            self.rerun.close()
            lines.append(f"live rerun: {self.rerun.describe()}")
            self.rerun = None
        self.closed_lines += lines
        return lines


__all__ = [
    "LIVE_CHOICES",
    "LiveError",
    "LiveSession",
    "add_live_arguments",
    "exposure_warning",
    "is_loopback",
]
