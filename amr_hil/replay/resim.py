"""``--resim``: run the logged inputs through the same controller and compare every output bit.

The controller, tracker and limits (``MotionController``) are rebuilt from the log's own
``config`` and ``path`` metadata (so in the ``limits.mode`` it was recorded with; a log from
before that key existed is re-run in mode "scale", which is what it ran) and stepped with the
logged clock (``/controller.t``) and ``dt = 1 / loop.rate_hz``. The pose they are fed
depends on the log:

- **encoders** (a board run: ``/wheels/encoder`` present): the logged counts go through
  ``amr_hil.odometry`` from the path's start pose (starting from the counts of the ``start`` event
  when logged, else from the first reading); the re-computed ``/odom`` poses, ``/controller``
  records and ``/wheels/command`` (speeds and LM629 words: the command sent in a cycle is the
  previous cycle's output) are compared with the logged ones.
- **kinematic** (``amr-hil sim``: no encoders): the ideal robot is integrated again
  (``integrate_arc``, zero-order hold) from the start pose; ``/truth`` and ``/controller`` are
  compared. Logged poses are not fed back: theta is stored as a quaternion, whose round trip is
  not exact to the last bit.

Floats are compared by ``repr`` (JSON keeps them exactly), so "identical" means bit for bit.
The first difference is reported with its time, field and both values. Fields that only one side
has (the record layout changed since the log was written) are listed, not compared.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from amr_hil.config import Config, config_from_mapping
from amr_hil.errors import USER_ERRORS
from amr_hil.kinematics import Pose2D, WheelSpeeds, integrate_arc
from amr_hil.log import topics
from amr_hil.log.errors import LogError
from amr_hil.log.reader import RunLog
from amr_hil.settings import wheel_map, wheel_units

LEGACY_LIMITS_MODE = "scale"
"""``limits.mode`` of a log whose config has none: amr-hil before the key scaled v and omega
together (limits.apply_limits)."""


@dataclass(frozen=True)
class Divergence:
    """The first output that differs: where, which field, and both values."""

    t_s: float
    topic: str
    field: str
    logged: Any
    resim: Any

    def __str__(self) -> str:
        return (
            f"first divergence at t = {self.t_s:.6f} s: {self.topic} {self.field}: "
            f"logged {self.logged!r}, re-simulated {self.resim!r}"
        )


@dataclass(frozen=True)
class ResimResult:
    file: str
    source: str  # "encoders" or "kinematic"
    steps: int  # controller steps re-run
    values_compared: int
    divergence: Divergence | None
    warning: str | None  # the log was damaged: compared up to the damage
    unmatched: tuple[str, ...] = ()  # fields only the log or only the re-simulation has

    @property
    def identical(self) -> bool:
        return self.divergence is None

    def describe(self) -> str:
        head = (
            f"resim ({self.source}): {self.steps} controller steps, {self.values_compared} "
            "values compared"
        )
        note = ""
        if self.unmatched:
            note = f" (not compared, only one side has: {', '.join(self.unmatched)})"
        if self.divergence is None:
            return f"{head}: identical to the log, bit for bit{note}"
        return f"{head}: {self.divergence}{note}"


def _same(a: Any, b: Any) -> bool:
    if isinstance(a, float) or isinstance(b, float):
        return isinstance(a, float) and isinstance(b, float) and repr(a) == repr(b)
    return type(a) is type(b) and a == b


def _flat(message: Mapping[str, Any], prefix: str = "") -> dict[str, Any]:
    out: dict[str, Any] = {}
    for key, value in message.items():
        if isinstance(value, Mapping):
            out.update(_flat(value, f"{prefix}{key}."))
        else:
            out[f"{prefix}{key}"] = value
    return out


class _Comparator:
    def __init__(self) -> None:
        self.count = 0
        self.divergence: Divergence | None = None
        self.unmatched: set[str] = set()

    def check(
        self, t_s: float, topic: str, logged: Mapping[str, Any], resim: Mapping[str, Any]
    ) -> None:
        """Compare the fields both sides have; keep the first difference. A field only one side
        has (the record's layout changed since the log was written) is noted, not compared."""
        flat_logged = _flat(logged)
        flat_resim = _flat(resim)
        for key in flat_logged.keys() ^ flat_resim.keys():
            self.unmatched.add(f"{topic} {key}")
        for key, value in flat_resim.items():
            if key not in flat_logged:
                continue
            self.count += 1
            if not _same(flat_logged[key], value):
                self.divergence = Divergence(t_s, topic, key, flat_logged[key], value)
                return


def _build(run: RunLog, overrides: Mapping[str, Mapping[str, Any]]) -> tuple[Config, Any]:
    from amr_hil.path import path_from_mapping

    data = run.metadata_json(topics.META_CONFIG)
    if not data:
        raise LogError(f"log {run.file}: no 'config' metadata, cannot re-simulate")
    merged = {name: dict(table) for name, table in data.items()}
    # A log written before limits.mode existed ran what is now the scale mode: re-run that.
    limits = merged.setdefault("limits", {})
    if isinstance(limits, dict):
        limits.setdefault("mode", LEGACY_LIMITS_MODE)
    for section, table in overrides.items():
        merged.setdefault(section, {}).update(table)
    config = config_from_mapping(merged, f"log {run.file}: config")
    path_data = run.metadata_json(topics.META_PATH)
    if not path_data:
        raise LogError(f"log {run.file}: no 'path' metadata, cannot re-simulate")
    return config, path_from_mapping(path_data, f"log {run.file}: path")


def _pose_message(t_ns: int, pose: Pose2D) -> dict[str, Any]:
    return topics.pose_in_frame(t_ns, pose.x_m, pose.y_m, pose.theta_rad)


def _has_encoders(file: Path) -> bool:
    """Whether the log has an encoder channel; reads only up to its first controller step."""
    for msg in RunLog(file, progress=False).messages():
        if msg.topic == topics.WHEELS_ENCODER:
            return True
        if msg.topic == topics.CONTROLLER:
            return False
    return False


class _Replay:
    """What both modes share: the ``start`` event's counts and the /controller steps, each fed
    the pose the mode gives (``_pose``) and followed by the mode's ``_stepped``."""

    source = ""

    def __init__(self, file: Path, config: Config, path: Any, cmp: _Comparator) -> None:
        from amr_hil.control import MotionController

        self.file = file
        self.path = path
        self.cmp = cmp
        self.controller = MotionController(path, config)
        self.dt = 1.0 / config.loop.rate_hz
        self.steps = 0
        self.done = False
        self.initial: tuple[int, int] | None = None

    def feed(self, msg: Any) -> bool:
        """Take one record; False to stop reading (an output differed before this step)."""
        t_s = msg.run_time_ns * 1e-9
        if msg.topic == topics.EVENTS and msg.data.get("event") == "start":
            if "left_counts" in msg.data and "right_counts" in msg.data:
                self.initial = (int(msg.data["left_counts"]), int(msg.data["right_counts"]))
        elif msg.topic == topics.CONTROLLER:
            if self.done:
                return True
            pose = self._pose(msg, t_s)
            if self.cmp.divergence is not None:
                return False
            self._stepped(self._step(msg, t_s, pose))
        else:
            self._record(msg, t_s)
        return True

    def _step(self, msg: Any, t_s: float, pose: Pose2D) -> Any:
        logged_t = msg.data.get("t")
        if not isinstance(logged_t, float | int) or not math.isfinite(logged_t):
            raise LogError(f"log {self.file}: /controller at {t_s} s has no valid 't'")
        out = self.controller.step(float(logged_t), pose, self.dt)
        self.steps += 1
        self.cmp.check(t_s, msg.topic, msg.data, out.record.to_message())
        self.done = out.done
        return out

    def _record(self, msg: Any, t_s: float) -> None:
        """A record other than /controller and the ``start`` event."""

    def _pose(self, msg: Any, t_s: float) -> Pose2D:
        """The pose the controller is fed at the /controller record ``msg``, after comparing
        what the mode compares at this step."""
        raise NotImplementedError

    def _stepped(self, out: Any) -> None:
        """After the controller's step."""


class _KinematicReplay(_Replay):
    """``amr-hil sim`` logs: the ideal robot integrated again; /truth compared."""

    source = "kinematic"

    def __init__(self, file: Path, config: Config, path: Any, cmp: _Comparator) -> None:
        super().__init__(file, config, path, cmp)
        self.pose = path.start_pose()
        self.last_truth: tuple[int, dict[str, Any]] | None = None

    def _record(self, msg: Any, t_s: float) -> None:
        if msg.topic == topics.TRUTH:
            self.last_truth = (msg.log_time_ns, msg.data)

    def _pose(self, msg: Any, t_s: float) -> Pose2D:
        t_ns = msg.log_time_ns
        if self.last_truth is not None and self.last_truth[0] == t_ns:
            self.cmp.check(t_s, topics.TRUTH, self.last_truth[1], _pose_message(t_ns, self.pose))
        return self.pose

    def _stepped(self, out: Any) -> None:
        self.pose = integrate_arc(self.pose, out.v_mps, out.omega_radps, self.dt)


class _EncoderReplay(_Replay):
    """Board runs: the logged counts through odometry; /odom and /wheels/command compared."""

    source = "encoders"

    def __init__(self, file: Path, config: Config, path: Any, cmp: _Comparator) -> None:
        from amr_hil import odometry

        super().__init__(file, config, path, cmp)
        self.odometry = odometry
        # /wheels/encoder counts are logged forward positive (wheel signs already applied)
        self.params = odometry.OdometryParams.from_config(config, apply_wheel_signs=False)
        self.units = (wheel_units(config, "left"), wheel_units(config, "right"))
        self.wheels = wheel_map(config)
        self.state: Any = None
        self.pending_command: tuple[int, dict[str, Any]] | None = None
        self.previous = WheelSpeeds(0.0, 0.0)

    def _record(self, msg: Any, t_s: float) -> None:
        if msg.topic == topics.WHEELS_COMMAND:
            self.pending_command = (msg.log_time_ns, msg.data)
        elif msg.topic == topics.WHEELS_ENCODER:
            counts = (int(msg.data["left_counts"]), int(msg.data["right_counts"]))
            if self.state is None:
                start = self.initial if self.initial is not None else counts
                self.state = self.odometry.start(self.path.start_pose(), *start)
            self.state = self.odometry.update(self.params, self.state, *counts).state
        elif msg.topic == topics.ODOM and self.state is not None:
            self.cmp.check(
                t_s, msg.topic, msg.data, _pose_message(msg.log_time_ns, self.state.pose)
            )

    def _pose(self, msg: Any, t_s: float) -> Pose2D:
        if self.state is None:
            raise LogError(f"log {self.file}: /controller at {t_s} s before any encoder")
        if self.pending_command is not None and self.pending_command[0] == msg.log_time_ns:
            logged = self.pending_command[1]
            words = (*self.units, self.wheels) if "axis0_velocity_word" in logged else None
            expected = topics.wheels_command(
                msg.data.get("t"),  # the cycle's time, as on /controller
                self.previous.left_mps,
                self.previous.right_mps,
                words,
            )
            self.cmp.check(t_s, topics.WHEELS_COMMAND, logged, expected)
        return self.state.pose

    def _stepped(self, out: Any) -> None:
        self.previous = out.wheels


def resimulate(
    file: Path | str,
    *,
    overrides: Mapping[str, Mapping[str, Any]] | None = None,
    progress: bool | None = None,
    on_warning: Callable[[str], None] | None = None,
) -> ResimResult:
    """Re-run the log's controller inputs and compare; raises LogError when it cannot start."""
    file = Path(file)
    run = RunLog(file, progress=progress, on_warning=on_warning)
    config, path = _build(run, overrides or {})
    cmp = _Comparator()
    mode = _EncoderReplay if _has_encoders(file) else _KinematicReplay
    replay = mode(file, config, path, cmp)
    try:
        for msg in run.messages():
            if cmp.divergence is not None or not replay.feed(msg):
                break
    except (KeyError, TypeError, ValueError) as err:
        raise LogError(f"log {file}: malformed record for --resim ({err!r})") from None
    except USER_ERRORS:
        raise
    if replay.steps == 0 and cmp.divergence is None:
        raise LogError(f"log {file}: no /controller records to re-simulate")
    return ResimResult(
        file=str(file),
        source=replay.source,
        steps=replay.steps,
        values_compared=cmp.count,
        divergence=cmp.divergence,
        warning=None if run.report is None else run.report.warning,
        unmatched=tuple(sorted(cmp.unmatched)),
    )


def parse_overrides(texts: Sequence[str]) -> dict[str, dict[str, Any]]:
    """``--set section.key=value`` texts as nested tables (validated when the config is built)."""
    from amr_hil.config import parse_override

    out: dict[str, dict[str, Any]] = {}
    for text in texts:
        section, key, value = parse_override(text)
        out.setdefault(section, {})[key] = value
    return out
