"""Stream the run log's tee to a rerun viewer over gRPC (rerun-sdk's ``GrpcSink``).

The viewer is the one at ``url`` (``rerun`` started by the user, here or on another machine:
``rerun+http://HOST:9876/proxy``) or, with ``spawn``, one this process starts (needs a
display). Messages are decoded from their channel's own schema (``amr_hil.live.decode``), so
the stream follows whatever encodings the log uses. Entities and timeline are those of
``amr-hil replay --rerun`` (``amr_hil.replay.rerun_export``), plus ``/link/*`` counters and
``/events`` as a text log, in the same REP-103 frame (x forward, y left, z up; y is never
negated); the blueprint (``blueprint()``, also in ``docs/rerun_blueprint.rbl``) is the replay's
with a view for the link counters.

``channel()``/``message()`` only append to a bounded deque (a full one drops and counts); a
thread wakes every ``DRAIN_PERIOD_S`` and sends what came as columns, one call per series.
"""

from __future__ import annotations

import math
import os
import sys
import threading
from collections import defaultdict, deque
from collections.abc import Mapping
from typing import Any

import numpy as np

from amr_hil.errors import AmrHilError
from amr_hil.live.decode import Decoder, decoder
from amr_hil.live.errors import LiveError
from amr_hil.log import topics
from amr_hil.log.writer import ChannelInfo
from amr_hil.replay import rerun_export

DRAIN_PERIOD_S = 0.1
DEFAULT_URL = "rerun+http://127.0.0.1:9876/proxy"
TIMELINE = "time"
TRACK_POINTS = 2_000
_COLORS = {"truth": (31, 119, 180), "odom": (255, 127, 14)}
_POSES = {topics.ODOM: "odom", topics.TRUTH: "truth"}
_SCALARS: dict[str, tuple[tuple[str, str], ...]] = {
    topics.CONTROLLER: (
        ("v", "/controller/speed/v"),
        ("omega", "/controller/speed/omega"),
        ("a", "/controller/errors/a"),
        ("alpha", "/controller/errors/alpha"),
        ("target", "/controller/target"),
    ),
    topics.WHEELS_COMMAND: (
        ("v_left_mps", "/wheels/left/commanded"),
        ("v_right_mps", "/wheels/right/commanded"),
    ),
    topics.LOOP_TIMING: (
        ("period_s", "/loop/period_s"),
        ("compute_s", "/loop/compute_s"),
        ("round_trip_s", "/loop/round_trip_s"),
    ),
    topics.LINK: (
        ("crc_errors", "/link/crc_errors"),
        ("timeouts", "/link/timeouts"),
        ("retries", "/link/retries"),
    ),
}


def blueprint() -> Any:
    """``amr-hil replay --rerun``'s layout (the plane in 3D, REP-103) plus the link counters."""
    return rerun_export.blueprint(extra_series=(("/link", "link errors [-]"),))


def _pose(message: Mapping[str, Any]) -> tuple[float, float, float]:
    pose = message.get("pose", {})
    p, q = pose.get("position", {}), pose.get("orientation", {})
    theta = 2.0 * math.atan2(float(q.get("z", 0.0)), float(q.get("w", 1.0)))
    return float(p.get("x", 0.0)), float(p.get("y", 0.0)), math.remainder(theta, 2 * math.pi)


def _event_text(message: Mapping[str, Any]) -> str:
    if "message" in message:  # foxglove.Log
        return str(message["message"])
    extra = " ".join(f"{k}={v}" for k, v in message.items() if k not in ("t", "event"))
    return f"{message.get('event', '?')} {extra}".strip()


class RerunStream:
    """The rerun side of ``--live``; ``start()`` connects or spawns, ``close()`` flushes."""

    def __init__(
        self,
        *,
        url: str | None,
        spawn: bool,
        motions: list[tuple[float, float, float]],
        counts_per_m: float,
        recording: str = "amr_hil_live",
        queue_size: int = 10_000,
    ) -> None:
        self.url = url or DEFAULT_URL
        self.spawn = spawn
        self.motions = motions
        self.counts_per_m = counts_per_m
        self.recording = recording
        self._queue_size = queue_size
        self._feed: deque[tuple[ChannelInfo | None, str, int, bytes]] = deque()
        self.dropped = 0
        self.sent = 0
        self._decoders: dict[str, Decoder] = {}
        self._t0_ns: int | None = None
        self._tracks: dict[str, list[tuple[float, float, float]]] = {"odom": [], "truth": []}
        self._last_encoder: tuple[float, int, int] | None = None
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self._rec: Any = None
        self.error: str | None = None

    def channel(self, info: ChannelInfo) -> None:
        self._feed.append((info, info.topic, 0, b""))

    def message(self, topic: str, log_time_ns: int, data: bytes) -> None:
        if len(self._feed) >= self._queue_size:
            self.dropped += 1
            return
        self._feed.append((None, topic, log_time_ns, data))

    @property
    def where(self) -> str:
        return "a spawned rerun viewer" if self.spawn else f"the rerun viewer at {self.url}"

    def start(self) -> RerunStream:
        try:
            import rerun as rr
        except ImportError:
            raise LiveError("--live rerun needs rerun-sdk: pip install rerun-sdk") from None

        rec = rr.RecordingStream(self.recording)
        try:
            if self.spawn:
                if sys.platform.startswith("linux") and not (
                    os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY")
                ):
                    raise LiveError(
                        "--live rerun: no display to spawn a viewer on; start `rerun` where "
                        "there is one and pass --live-rerun-url rerun+http://HOST:9876/proxy"
                    )
                rerun_export.start_viewer()
                sink = rr.GrpcSink(rerun_export.viewer_url())
            else:
                sink = rr.GrpcSink(self.url)
            rec.set_sinks(sink, default_blueprint=blueprint())
        except LiveError:
            raise
        except AmrHilError as err:
            raise LiveError(f"--live rerun: {err}") from None
        except Exception as err:
            first = str(err).strip().splitlines()[0] if str(err).strip() else type(err).__name__
            raise LiveError(f"--live rerun: cannot reach {self.where}: {first}") from None
        self._rec = rec
        self._static_path()
        self._thread = threading.Thread(target=self._drain_loop, name="live-rerun", daemon=True)
        self._thread.start()
        return self

    def close(self) -> None:
        if self._thread is not None:
            self._stop.set()
            self._thread.join(timeout=10.0)
        if self._rec is not None:
            try:
                self._rec.flush(timeout_sec=2.0)
            except Exception as err:
                self.error = self.error or str(err)
            finally:
                self._rec.disconnect()

    def describe(self) -> str:
        text = f"{self.sent} messages handed to {self.where}, {self.dropped} dropped (queue full)"
        return text if self.error is None else f"{text}; failed: {self.error}"

    # -- the stream's thread ---------------------------------------------------------------

    def _static_path(self) -> None:
        import rerun as rr

        if not self.motions:
            return
        xyz = np.array([[x, y, 0.0] for x, y, _ in self.motions])
        th = np.array([theta for _, _, theta in self.motions])
        rec = self._rec
        rec.log("/world", rr.ViewCoordinates.RIGHT_HAND_Z_UP, static=True)
        labels = [str(i) for i in range(len(self.motions))]
        rec.log(
            "/world/path/motions",
            rr.Points3D(xyz, radii=0.03, colors=[(0, 0, 0)], labels=labels),
            static=True,
        )
        rec.log(
            "/world/path/headings",
            rr.Arrows3D(
                vectors=np.column_stack([np.cos(th), np.sin(th), np.zeros(len(th))]) * 0.3,
                origins=xyz,
                colors=[(60, 60, 60)],
            ),
            static=True,
        )
        rec.log("/world/path/polyline", rr.LineStrips3D([xyz], colors=[(160, 160, 160)]),
                static=True)  # fmt: skip

    def _drain_loop(self) -> None:
        try:
            while True:
                stopping = self._stop.wait(DRAIN_PERIOD_S)
                self._drain()
                if stopping:
                    return
        except Exception as err:  # a viewer-side failure never reaches the run
            self.error = f"{type(err).__name__}: {err}"
            self._feed.clear()

    def _drain(self) -> None:
        import rerun as rr

        scalars: dict[str, tuple[list[float], list[float]]] = defaultdict(lambda: ([], []))
        poses: dict[str, tuple[list[float], list[tuple[float, float, float]], list[float]]] = (
            defaultdict(lambda: ([], [], []))
        )
        events: list[tuple[float, str]] = []
        feed = self._feed
        while feed:
            info, topic, log_time_ns, data = feed.popleft()
            if info is not None:
                self._decoders[topic] = decoder(info)
                continue
            decode = self._decoders.get(topic)
            message = decode(data) if decode is not None else None
            if message is None:
                continue
            self.sent += 1
            if self._t0_ns is None:
                self._t0_ns = log_time_ns
            t = (log_time_ns - self._t0_ns) * 1e-9
            if topic in _POSES:
                x, y, theta = _pose(message)
                times, xy, th = poses[_POSES[topic]]
                times.append(t)
                xy.append((x, y, 0.0))
                th.append(theta)
            elif topic in _SCALARS:
                for field, entity in _SCALARS[topic]:
                    if field in message:
                        series = scalars[entity]
                        series[0].append(t)
                        series[1].append(float(message[field]))
            elif topic == topics.WHEELS_ENCODER:
                self._measured(t, message, scalars)
            elif topic == topics.EVENTS:
                events.append((t, _event_text(message)))
        rec = self._rec
        for entity, (times, values) in scalars.items():
            rec.send_columns(
                entity,
                indexes=[rr.TimeColumn(TIMELINE, duration=np.asarray(times))],
                columns=rr.Scalars.columns(scalars=np.asarray(values)),
            )
        for name, (times, xy, th) in poses.items():
            arr = np.asarray(xy)
            index = [rr.TimeColumn(TIMELINE, duration=np.asarray(times))]
            rec.send_columns(
                f"/world/{name}/pose",
                indexes=index,
                columns=rr.Points3D.columns(positions=arr, radii=np.full(len(arr), 0.04)),
            )
            angle = np.asarray(th)
            heading = np.column_stack([np.cos(angle), np.sin(angle), np.zeros(len(angle))]) * 0.25
            rec.send_columns(
                f"/world/{name}/heading",
                indexes=index,
                columns=rr.Arrows3D.columns(vectors=heading, origins=arr),
            )
            track = self._tracks[name]
            track.extend(xy)
            if len(track) > 2 * TRACK_POINTS:
                del track[::2]
            rec.log(
                f"/world/{name}/track",
                rr.LineStrips3D([track], colors=[(*_COLORS[name], 90)], radii=[0.005]),
                static=True,
            )
        for t, text in events:
            rec.set_time(TIMELINE, duration=t)
            rec.log("/events", rr.TextLog(text))

    def _measured(
        self, t: float, message: Mapping[str, Any], scalars: dict[str, tuple[list, list]]
    ) -> None:
        """Measured rim speeds from successive encoder readings (board time)."""
        try:
            now = (float(message["board_time_us"]) * 1e-6, int(message["left_counts"]),
                   int(message["right_counts"]))  # fmt: skip
        except (KeyError, TypeError, ValueError):
            return
        last, self._last_encoder = self._last_encoder, now
        if last is None or now[0] <= last[0]:
            return
        dt = now[0] - last[0]
        half = 1 << 31
        for i, side in ((1, "left"), (2, "right")):
            step = ((now[i] - last[i] + half) % (1 << 32)) - half
            series = scalars[f"/wheels/{side}/measured"]
            series[0].append(t)
            series[1].append(step / self.counts_per_m / dt)


__all__ = ["DEFAULT_URL", "RerunStream", "blueprint"]
