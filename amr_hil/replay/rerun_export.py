"""``--rerun FILE.rrd`` / ``--spawn``: the run as a rerun-sdk recording.

The plane is a 3D view of ``/world`` in the log's own frame (REP-103: x forward, y left, z up,
right-handed; ``ViewCoordinates.RIGHT_HAND_Z_UP``), so a robot at y = +0.9 is drawn at +0.9.
Entities: ``/world/path`` (motions, headings, the polyline; static), ``/world/truth`` and
``/world/odom`` (the moving pose as a point and a heading arrow, and the whole track, faint),
``/controller/{speed,errors,target}/*``, ``/wheels/{left,right}/{commanded,measured}``,
``/loop/*`` scalars and ``/events`` as a TextLog. The blueprint has a view for every one of them:
the plane on the left; speeds, errors, target, wheels and loop timing stacked on the right with
the events below them.

Two timelines: ``time`` (the run clock from 0, a duration) and ``log_time`` (Unix time, the run's
real date, where the log says it: schema version 2). Time series are sent as columns
(``send_columns``), so a long log costs one call per series, not one per sample. The recording
id is new for every export (two ``run.mcap`` from different folders never merge in a viewer);
the recording's name is the log's file name.

rerun-sdk is an optional dependency (``pip install 'amr-hil[rerun]'``); without it the command
says so in one line.
"""

from __future__ import annotations

import contextlib
import os
import shutil
import socket
import subprocess
import sys
import time
import uuid
from pathlib import Path
from typing import Any

import numpy as np

from amr_hil.errors import AmrHilError
from amr_hil.log import topics
from amr_hil.replay.data import Columns, RunData
from amr_hil.replay.summary import measured_wheel_speeds, wheel_speeds

TIMELINE = "time"
WALL_TIMELINE = "log_time"
APPLICATION_ID = "amr_hil_replay"
INSTALL_HINT = (
    "--rerun and --spawn need rerun-sdk, which is not installed here: pip install "
    "'amr-hil[rerun]' (or pip install rerun-sdk). amr-hil installs it by itself only where "
    "rerun publishes wheels (x86_64, aarch64/arm64); on a 32-bit ARM robot computer copy the "
    "log to such a machine and export it there"
)
_TRACK_COLORS = {"truth": (31, 119, 180), "odom": (255, 127, 14)}
_TEXT_LOG_LEVEL = {"ERROR": "ERROR", "WARNING": "WARN", "INFO": "INFO"}
VIEW_ORIGINS = (
    "/world",
    "/controller/speed",
    "/controller/errors",
    "/controller/target",
    "/wheels",
    "/loop",
    "/events",
)
"""Every entity the export logs is under one of these (the blueprint's views)."""


def _rerun() -> Any:
    """The ``rerun`` module; ``AmrHilError`` with ``INSTALL_HINT`` when it is not installed."""
    try:
        import rerun
    except ImportError:
        raise AmrHilError(INSTALL_HINT) from None
    return rerun


def require() -> None:
    """Check that rerun-sdk is there before any work is done (``AmrHilError`` if not)."""
    _rerun()


def blueprint(extra_series: tuple[tuple[str, str], ...] = ()) -> Any:
    """Plane (3D, z up) on the left; the time series and the event log stacked on the right;
    ``extra_series`` (origin, name) add time-series views below the loop timing."""
    _rerun()
    import rerun.blueprint as rrb

    extra = [rrb.TimeSeriesView(origin=origin, name=name) for origin, name in extra_series]

    return rrb.Blueprint(
        rrb.Horizontal(
            rrb.Spatial3DView(origin="/world", name="plane, REP-103 (x forward, y left, z up) [m]"),
            rrb.Vertical(
                rrb.TimeSeriesView(origin="/controller/speed", name="v [m/s], ω [rad/s]"),
                rrb.TimeSeriesView(origin="/controller/errors", name="a [m], α [rad]"),
                rrb.TimeSeriesView(origin="/controller/target", name="target motion [-]"),
                rrb.TimeSeriesView(origin="/wheels", name="wheel rim speeds [m/s]"),
                rrb.TimeSeriesView(origin="/loop", name="loop timing [s]"),
                *extra,
                rrb.TextLogView(origin="/events", name="events"),
                row_shares=[1.0, 1.0, 0.6, 1.0, 1.0, *(0.8 for _ in extra), 0.8],
            ),
            column_shares=[1.2, 1.0],
        ),
        collapse_panels=True,
    )


class _Export:
    """One recording stream and the run's two timelines."""

    def __init__(self, rec: Any, run: RunData) -> None:
        self.rr = _rerun()
        self.rec = rec
        self.run = run

    def indexes(self, t: np.ndarray) -> list[Any]:
        rr = self.rr
        out = [rr.TimeColumn(TIMELINE, duration=t)]
        if self.run.time_origin_ns:
            stamps = self.run.time_origin_ns + np.round(t * 1e9).astype(np.int64)
            out.append(rr.TimeColumn(WALL_TIMELINE, timestamp=stamps.astype("datetime64[ns]")))
        return out

    def scalar(self, entity: str, t: np.ndarray, values: np.ndarray) -> None:
        if len(t):
            self.rec.send_columns(
                entity, indexes=self.indexes(t), columns=self.rr.Scalars.columns(scalars=values)
            )

    def track(self, name: str, track: Columns) -> None:
        rr = self.rr
        t = track["t"]
        if not len(t):
            return
        xyz = np.column_stack([track["x"], track["y"], np.zeros(len(t))])
        color = _TRACK_COLORS[name]
        step = max(1, len(t) // 20_000)
        self.rec.log(
            f"/world/{name}/track",
            rr.LineStrips3D([xyz[::step]], colors=[(*color, 90)], radii=[0.005]),
            static=True,
        )
        self.rec.send_columns(
            f"/world/{name}/pose",
            indexes=self.indexes(t),
            columns=rr.Points3D.columns(positions=xyz, radii=np.full(len(t), 0.04)),
        )
        heading = np.column_stack(
            [np.cos(track["theta"]), np.sin(track["theta"]), np.zeros(len(t))]
        )
        self.rec.send_columns(
            f"/world/{name}/heading",
            indexes=self.indexes(t),
            columns=rr.Arrows3D.columns(vectors=heading * 0.25, origins=xyz),
        )

    def path(self) -> None:
        rr = self.rr
        motions = self.run.motions()
        if not motions:
            return
        xyz = np.array([[m["x"], m["y"], 0.0] for m in motions])
        th = np.array([m["theta"] for m in motions])
        labels = [str(i) for i in range(len(motions))]
        self.rec.log("/world/path/motions",
                     rr.Points3D(xyz, radii=0.03, colors=[(0, 0, 0)], labels=labels),
                     static=True)  # fmt: skip
        headings = np.column_stack([np.cos(th), np.sin(th), np.zeros(len(th))]) * 0.3
        self.rec.log("/world/path/headings",
                     rr.Arrows3D(vectors=headings, origins=xyz, colors=[(60, 60, 60)]),
                     static=True)  # fmt: skip
        self.rec.log("/world/path/polyline", rr.LineStrips3D([xyz], colors=[(160, 160, 160)]),
                     static=True)  # fmt: skip

    def events(self) -> None:
        events = [e for e in self.run.events if isinstance(e.get("t"), int | float)]
        if not events:
            return
        t = np.array([float(e["t"]) for e in events])
        texts = [topics.event_text(e) for e in events]
        levels = [_TEXT_LOG_LEVEL.get(topics.event_level(e), "INFO") for e in events]
        self.rec.send_columns(
            "/events",
            indexes=self.indexes(t),
            columns=self.rr.TextLog.columns(text=texts, level=levels),
        )

    def build(self) -> None:
        self.rec.log("/world", self.rr.ViewCoordinates.RIGHT_HAND_Z_UP, static=True)
        self.path()
        self.track("truth", self.run.truth)
        self.track("odom", self.run.odom)
        c = self.run.controller
        for name in ("v", "omega"):
            self.scalar(f"/controller/speed/{name}", c["t"], c[name])
        for name in ("a", "alpha"):
            self.scalar(f"/controller/errors/{name}", c["t"], c[name])
        self.scalar("/controller/target", c["t"], c["target"])
        t, left, right, _ = wheel_speeds(self.run)
        self.scalar("/wheels/left/commanded", t, left)
        self.scalar("/wheels/right/commanded", t, right)
        measured = measured_wheel_speeds(self.run)
        if measured is not None:
            self.scalar("/wheels/left/measured", measured[0], measured[1])
            self.scalar("/wheels/right/measured", measured[0], measured[2])
        timing = self.run.timing
        for name in ("period_s", "compute_s", "round_trip_s"):
            self.scalar(f"/loop/{name}", timing["t"], timing[name])
        self.events()


VIEWER_HOST = "127.0.0.1"
VIEWER_PORT = 9876
"""rerun's default port; the viewer ``--spawn`` starts listens on loopback only."""
VIEWER_START_S = 15.0


def viewer_url(port: int = VIEWER_PORT) -> str:
    """The gRPC address of the viewer ``start_viewer(port)`` starts (loopback)."""
    return f"rerun+http://{VIEWER_HOST}:{port}/proxy"


def _viewer_executable() -> str:
    """rerun-sdk installs the viewer next to this interpreter; else it is on PATH."""
    here = os.path.join(os.path.dirname(sys.executable), "rerun")
    found = here if os.path.exists(here) else shutil.which("rerun")
    if found is None:
        raise AmrHilError(
            "--spawn: the rerun viewer is not installed (pip install rerun-sdk); or write "
            "--rerun FILE.rrd and open it elsewhere"
        )
    return found


def _listening(port: int) -> bool:
    with contextlib.suppress(OSError), socket.create_connection((VIEWER_HOST, port), 0.2):
        return True
    return False


def start_viewer(port: int = VIEWER_PORT, extra_args: tuple[str, ...] = ()) -> int | None:
    """Start the rerun viewer listening on loopback only (``--bind 127.0.0.1``: rerun's own
    default is every interface, 0.0.0.0, which would expose the recording to the network), and
    wait until it accepts connections; None when a viewer already listens on ``port`` (it is
    used as it is). Returns the viewer's pid. ``extra_args`` go to the viewer's command line."""
    if _listening(port):
        return None
    command = [_viewer_executable(), "--port", str(port), "--bind", VIEWER_HOST, *extra_args]
    try:
        process = subprocess.Popen(
            command,
            stdin=subprocess.DEVNULL,
            stdout=subprocess.DEVNULL,
            stderr=subprocess.DEVNULL,
            start_new_session=True,  # detached: it outlives this command, as rerun's spawn()
            env=dict(os.environ, RERUN_APP_ONLY="true"),
        )
    except OSError as err:
        raise AmrHilError(f"--spawn: cannot start the rerun viewer ({err.strerror})") from None
    deadline = time.monotonic() + VIEWER_START_S
    while not _listening(port):
        status = process.poll()
        if status is not None or time.monotonic() > deadline:
            how = f"exited with status {status}" if status is not None else "is not listening"
            raise AmrHilError(
                f"--spawn: the rerun viewer {how} (port {port}); write --rerun FILE.rrd instead"
            )
        time.sleep(0.05)
    return process.pid


def recording(run: RunData) -> Any:
    """A new recording stream for ``run``: a fresh id, named by the log's file name."""
    rr = _rerun()
    rec = rr.RecordingStream(APPLICATION_ID, recording_id=uuid.uuid4())
    rec.send_recording_name(Path(run.file).name)
    if run.time_origin_ns:
        rec.send_recording_start_time_nanos(run.time_origin_ns)
    return rec


def export(run: RunData, file: Path | None, *, spawn: bool = False) -> None:
    """Write ``file`` (.rrd) and/or stream to a spawned viewer; AmrHilError if that fails."""
    rr = _rerun()
    sinks: list[Any] = []
    if file is not None:
        try:
            file.parent.mkdir(parents=True, exist_ok=True)
        except OSError as err:
            raise AmrHilError(
                f"--rerun {file}: cannot create its folder ({err.strerror})"
            ) from None
        try:  # here, not in rerun's sink, which logs a warning of its own and a Rust error
            with file.open("wb"):
                pass
        except OSError as err:
            raise AmrHilError(f"--rerun {file}: cannot be written ({err.strerror})") from None
        sinks.append(rr.FileSink(str(file)))
    if (
        spawn
        and sys.platform.startswith("linux")
        and not (os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY"))
    ):
        raise AmrHilError(
            "--spawn: no display (DISPLAY and WAYLAND_DISPLAY unset); write --rerun FILE.rrd "
            "and open it with `rerun FILE.rrd` where a display is available"
        )
    if not sinks and not spawn:
        return
    rec = recording(run)
    if spawn:
        start_viewer()
        sinks.append(rr.GrpcSink(viewer_url()))
    try:
        rec.set_sinks(*sinks, default_blueprint=blueprint())
        _Export(rec, run).build()
        rec.flush()
    except RuntimeError as err:
        first = str(err).strip().splitlines()[0] if str(err).strip() else type(err).__name__
        raise AmrHilError(f"rerun export failed: {first}") from None
    finally:
        rec.disconnect()
