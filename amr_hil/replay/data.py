"""One streaming pass over a run log into compact numeric columns (numpy arrays per topic).

Only numbers the analyses need are kept (8 bytes per field per record): a 1-hour log at 100 Hz
with every topic fits in about 100 MB, and the decoded JSON is never held for more than one chunk.
"""

from __future__ import annotations

import math
from array import array
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from amr_hil.log import topics
from amr_hil.log.errors import LogError
from amr_hil.log.reader import ReadReport, RunLog

POSE_FIELDS = ("t", "x", "y", "theta")
CONTROLLER_FIELDS = (
    "t",
    "xe",
    "ye",
    "theta_e",
    "a",
    "alpha",
    "b1",
    "b2",
    "v",
    "omega",
    "target",
)
CONTROLLER_OPTIONAL = ("v_ref", "omega_ref", "scale")
COMMAND_FIELDS = ("t", "v_left_mps", "v_right_mps")
ENCODER_FIELDS = ("t", "left_counts", "right_counts", "board_time_us")
STATUS_FIELDS = ("t", "left_status", "right_status", "board_flags")
TIMING_FIELDS = ("t", "period_s", "compute_s", "round_trip_s", "deadline_miss")

Columns = dict[str, np.ndarray]


class _Table:
    """Append-only float64 columns."""

    def __init__(self, names: tuple[str, ...]) -> None:
        self.names = names
        self.cols = {n: array("d") for n in names}

    def add(self, values: tuple[float, ...]) -> None:
        for col, value in zip(self.cols.values(), values, strict=True):
            col.append(value)

    def arrays(self) -> Columns:
        return {
            n: np.frombuffer(c, dtype=np.float64) if len(c) else np.zeros(0)
            for n, c in self.cols.items()
        }


def _f(value: Any) -> float:
    if isinstance(value, bool):
        return 1.0 if value else 0.0
    if isinstance(value, int | float):
        return float(value)
    return math.nan


@dataclass(frozen=True)
class RunData:
    """Everything replay needs from one log, as arrays (time ``t`` in s of the run clock)."""

    file: str
    metadata: dict[str, dict[str, str]]
    config: dict[str, Any]
    path: dict[str, Any]
    truth: Columns
    odom: Columns
    controller: Columns
    command: Columns
    encoder: Columns
    status: Columns
    timing: Columns
    link: dict[str, Any]
    events: tuple[dict[str, Any], ...]
    flags_seen: dict[str, float]  # board flag name -> first time seen [s]
    controller_modes: tuple[str, ...] = field(default=(), repr=False)
    report: ReadReport | None = None
    time_origin_ns: int = 0  # Unix time of run time 0 (metadata ``clock``); 0 in old logs

    @property
    def label(self) -> str:
        return Path(self.file).stem

    def motions(self) -> list[dict[str, float]]:
        """The path's motions as {x, y, theta, v, eps} dicts (eps 0 for the start)."""
        out = []
        for m in self.path.get("motion", []):
            out.append({k: float(m.get(k, 0.0)) for k in ("x", "y", "theta", "v", "eps")})
        return out

    def pose(self) -> Columns:
        """The best pose track: ground truth where logged, else odometry."""
        return self.truth if len(self.truth["t"]) else self.odom

    @property
    def pose_source(self) -> str:
        return "truth" if len(self.truth["t"]) else "odom" if len(self.odom["t"]) else "none"


class RunColumns:
    """The columns of one run, filled record by record: from a log (``load_run``), or from the
    loop directly as a log sink (``write``), which gives the same ``RunData`` without writing
    and reading the log back (``amr-hil sweep``)."""

    def __init__(self, file: str) -> None:
        self.file = file
        self.truth, self.odom = _Table(POSE_FIELDS), _Table(POSE_FIELDS)
        self.ctrl = _Table(CONTROLLER_FIELDS + CONTROLLER_OPTIONAL)
        self.cmd, self.enc = _Table(COMMAND_FIELDS), _Table(ENCODER_FIELDS)
        self.status, self.timing = _Table(STATUS_FIELDS), _Table(TIMING_FIELDS)
        self.link: dict[str, Any] = {}
        self.events: list[dict[str, Any]] = []
        self.flags: dict[str, float] = {}
        self.modes: list[str] = []
        self._mode_index: dict[str, str] = {}
        self.time_origin_ns = 0

    def set_time_origin(self, start_unix_ns: int) -> None:
        """The Unix time of run time 0 (the log sink interface): log times less it are the
        run clock."""
        self.time_origin_ns = int(start_unix_ns)

    def write(self, topic: str, log_time_ns: int, d: Any) -> None:
        """One record (the log sink interface of ``RunLogWriter``); LogError if it is not of
        its topic's schema."""
        t = (log_time_ns - self.time_origin_ns) * 1e-9
        try:
            if topic == topics.TRUTH or topic == topics.ODOM:
                x, y, theta = topics.pose_from_message(d)
                (self.truth if topic == topics.TRUTH else self.odom).add((t, x, y, theta))
            elif topic == topics.CONTROLLER:
                target = d.get("target")
                if not isinstance(target, int) or isinstance(target, bool):
                    raise ValueError(f"'target' is {target!r}, expected a motion index")
                self.ctrl.add(tuple(_f(d.get(k)) for k in self.ctrl.names))
                mode = d.get("mode")
                if isinstance(mode, str):
                    self.modes.append(self._mode_index.setdefault(mode, mode))
            elif topic == topics.WHEELS_COMMAND:
                self.cmd.add(tuple(_f(d.get(k)) for k in COMMAND_FIELDS))
            elif topic == topics.WHEELS_ENCODER:
                self.enc.add(tuple(_f(d.get(k)) for k in ENCODER_FIELDS))
            elif topic == topics.BOARD_STATUS:
                self.status.add(tuple(_f(d.get(k)) for k in STATUS_FIELDS))
                for name in d.get("flags", ()):
                    self.flags.setdefault(str(name), _f(d.get("t", t)))
            elif topic == topics.LOOP_TIMING:
                self.timing.add(tuple(_f(d.get(k)) for k in TIMING_FIELDS))
            elif topic == topics.LINK:
                self.link = dict(d)
            elif topic == topics.EVENTS:
                self.events.append(dict(d))
        except (KeyError, TypeError, ValueError, AttributeError) as err:
            raise LogError(
                f"log {self.file}: malformed {topic} record at t = {t:.3f} s ({err!r})"
            ) from None

    def run_data(
        self,
        metadata: dict[str, dict[str, str]],
        config: dict[str, Any],
        path: dict[str, Any],
        report: ReadReport | None = None,
    ) -> RunData:
        return RunData(
            file=self.file,
            metadata=metadata,
            config=config,
            path=path,
            truth=self.truth.arrays(),
            odom=self.odom.arrays(),
            controller=self.ctrl.arrays(),
            command=self.cmd.arrays(),
            encoder=self.enc.arrays(),
            status=self.status.arrays(),
            timing=self.timing.arrays(),
            link=self.link,
            events=tuple(self.events),
            flags_seen=self.flags,
            controller_modes=tuple(self.modes),
            report=report,
            time_origin_ns=self.time_origin_ns,
        )


def load_run(
    file: Path | str,
    *,
    progress: bool | None = None,
    on_warning: Callable[[str], None] | None = None,
) -> RunData:
    """Read a run log in one streaming pass; damage ends the pass with a warning (see RunLog).

    A record that is valid JSON but not of its topic's schema (missing pose, a /controller
    without an integer ``target``) raises one LogError naming the topic and time.
    """
    log = RunLog(file, progress=progress, on_warning=on_warning)
    columns = RunColumns(str(file))
    columns.set_time_origin(log.time_origin_ns)
    for msg in log.messages():
        columns.write(msg.topic, msg.log_time_ns, msg.data)
    return columns.run_data(
        log.metadata,
        log.metadata_json(topics.META_CONFIG),
        log.metadata_json(topics.META_PATH),
        log.report,
    )
