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


def resimulate(
    file: Path | str,
    *,
    overrides: Mapping[str, Mapping[str, Any]] | None = None,
    progress: bool | None = None,
    on_warning: Callable[[str], None] | None = None,
) -> ResimResult:
    """Re-run the log's controller inputs and compare; raises LogError when it cannot start."""
    from amr_hil import odometry
    from amr_hil.control import MotionController

    file = Path(file)
    run = RunLog(file, progress=progress, on_warning=on_warning)
    config, path = _build(run, overrides or {})
    encoders = _has_encoders(file)
    controller = MotionController(path, config)
    dt = 1.0 / config.loop.rate_hz
    cmp = _Comparator()
    steps = 0
    pose = path.start_pose()
    last_truth: tuple[int, dict[str, Any]] | None = None
    # encoder mode state
    # /wheels/encoder counts are logged forward positive (wheel signs already applied)
    params = (
        odometry.OdometryParams.from_config(config, apply_wheel_signs=False) if encoders else None
    )
    units = (wheel_units(config, "left"), wheel_units(config, "right"))
    wheels = wheel_map(config)
    initial: tuple[int, int] | None = None
    state: Any = None
    pending_command: tuple[int, dict[str, Any]] | None = None
    previous = WheelSpeeds(0.0, 0.0)
    done = False
    try:
        for msg in run.messages():
            if cmp.divergence is not None:
                break
            t_ns, data, topic = msg.log_time_ns, msg.data, msg.topic
            t_s = msg.run_time_ns * 1e-9
            if topic == topics.EVENTS and data.get("event") == "start":
                if "left_counts" in data and "right_counts" in data:
                    initial = (int(data["left_counts"]), int(data["right_counts"]))
            elif topic == topics.TRUTH and not encoders:
                last_truth = (t_ns, data)
            elif topic == topics.WHEELS_COMMAND and encoders:
                pending_command = (t_ns, data)
            elif topic == topics.WHEELS_ENCODER and encoders and params is not None:
                counts = (int(data["left_counts"]), int(data["right_counts"]))
                if state is None:
                    start = initial if initial is not None else counts
                    state = odometry.start(path.start_pose(), *start)
                state = odometry.update(params, state, *counts).state
            elif topic == topics.ODOM and encoders and state is not None:
                cmp.check(t_s, topic, data, _pose_message(t_ns, state.pose))
            elif topic == topics.CONTROLLER and not done:
                if encoders:
                    if state is None:
                        raise LogError(f"log {file}: /controller at {t_s} s before any encoder")
                    pose = state.pose
                    if pending_command is not None and pending_command[0] == t_ns:
                        logged = pending_command[1]
                        words = (*units, wheels) if "axis0_velocity_word" in logged else None
                        expected = topics.wheels_command(
                            data.get("t"),  # the cycle's time, as on /controller
                            previous.left_mps,
                            previous.right_mps,
                            words,
                        )
                        cmp.check(t_s, topics.WHEELS_COMMAND, logged, expected)
                        if cmp.divergence is not None:
                            break
                elif last_truth is not None and last_truth[0] == t_ns:
                    cmp.check(t_s, topics.TRUTH, last_truth[1], _pose_message(t_ns, pose))
                    if cmp.divergence is not None:
                        break
                logged_t = data.get("t")
                if not isinstance(logged_t, float | int) or not math.isfinite(logged_t):
                    raise LogError(f"log {file}: /controller at {t_s} s has no valid 't'")
                out = controller.step(float(logged_t), pose, dt)
                steps += 1
                cmp.check(t_s, topic, data, out.record.to_message())
                previous = out.wheels
                done = out.done
                if not encoders:
                    pose = integrate_arc(pose, out.v_mps, out.omega_radps, dt)
    except (KeyError, TypeError, ValueError) as err:
        raise LogError(f"log {file}: malformed record for --resim ({err!r})") from None
    except USER_ERRORS:
        raise
    if steps == 0 and cmp.divergence is None:
        raise LogError(f"log {file}: no /controller records to re-simulate")
    return ResimResult(
        file=str(file),
        source="encoders" if encoders else "kinematic",
        steps=steps,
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
