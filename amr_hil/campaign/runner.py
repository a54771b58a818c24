"""One campaign run in the calling process: a lockstep run of the resolved config and its
figures. Top-level functions of picklable values, so any ``Executor`` can run them.

The figures are computed from the records the loop logs, collected as it writes them
(``amr_hil.replay.data.RunColumns`` as the loop's log sink): the same ``RunData`` that reading
the MCAP log back gives, without the JSON and MCAP work when no log is kept (``[sweep] mcap``
false), and without reading it back when one is (tests/test_campaign.py checks that both give
the table's values).

``run_one`` never raises for a failed run: the row carries the error instead (a bad value only
the board refuses, a plant value out of range, a bug), so a campaign outlives its failures.
"""

from __future__ import annotations

import contextlib
import dataclasses
import itertools
import os
import platform
import time
import traceback
import uuid
from collections.abc import Mapping
from pathlib import Path
from typing import Any

from amr_hil.campaign.figures import FIGURES, figures_of
from amr_hil.campaign.spec import RunInput
from amr_hil.config import Config, check_run_timing
from amr_hil.control import MotionController
from amr_hil.errors import USER_ERRORS
from amr_hil.log import RunLogWriter
from amr_hil.loop import ControlLoop, LogSink, LoopOptions
from amr_hil.path import Path as MotionPath
from amr_hil.replay.data import RunColumns, RunData, load_run
from amr_hil.settings import board_settings, check_lm629_words, emulator_settings
from amr_hil_firmware_sim.settings import EmulatorSettings

_names = itertools.count()


def plant_settings(config: Config, plant: dict[str, Any]) -> EmulatorSettings:
    """The emulated board of ``config`` with the ``plant.*`` values of a run over it."""
    settings = emulator_settings(config)
    motor = {k.removeprefix("motor."): v for k, v in plant.items() if k.startswith("motor.")}
    robot = {k: v for k, v in plant.items() if not k.startswith("motor.")}
    return dataclasses.replace(
        settings,
        motor=dataclasses.replace(settings.motor, **motor),
        plant=dataclasses.replace(settings.plant, **robot),
    )


class _Tee:
    """A log sink writing every record to two sinks."""

    def __init__(self, first: LogSink, second: LogSink) -> None:
        self.first, self.second = first, second

    def set_time_origin(self, start_unix_ns: int) -> None:
        self.first.set_time_origin(start_unix_ns)
        self.second.set_time_origin(start_unix_ns)

    def write(self, topic: str, log_time_ns: int, message: Mapping[str, Any]) -> None:
        self.first.write(topic, log_time_ns, message)
        self.second.write(topic, log_time_ns, message)


def lockstep_run(
    config: Config,
    path: MotionPath,
    log_file: Path | None,
    settings: EmulatorSettings,
    duration_s: float | None,
) -> RunData:
    """Drive ``path`` on an in-process lockstep board (as ``amr-hil run --lockstep``), logging
    every cycle to ``log_file`` if given; returns the run's records as ``RunData``."""
    from amr_hil_drivers.board import Board
    from amr_hil_drivers.clock import LockstepLinkClock
    from amr_hil_firmware_sim.lockstep import LockstepBoard

    check_lm629_words(config)
    check_run_timing(config)
    name = f"campaign-{os.getpid()}-{next(_names)}-{uuid.uuid4().hex[:8]}"
    versions = {"python": platform.python_version(), "command": "sweep", "board": name}
    with (
        LockstepBoard(settings).register(name) as lockstep,
        Board.open_serial(
            f"amrsim://{name}", board_settings(config), clock=LockstepLinkClock(lockstep.clock)
        ) as board,
    ):
        board.ping()
        columns = RunColumns(str(log_file) if log_file is not None else f"run {name}")
        with contextlib.ExitStack() as stack:
            sink: LogSink = columns
            if log_file is not None:
                writer = RunLogWriter(
                    log_file,
                    config=config,
                    path=path,
                    versions=versions,
                    queue_size=config.log.queue_size,
                    flush_period_s=config.log.flush_period_s,
                    threaded=False,
                )
                stack.enter_context(writer)
                sink = _Tee(writer, columns)
            board.configure(arm_watchdog=False)  # the loop arms it right before its first CYCLE
            ControlLoop(
                board=board,
                controller=MotionController(path, config),
                clock=lockstep.clock,
                log=sink,
                config=config,
                path=path,
                options=LoopOptions.from_config(config, duration_s=duration_s, truth_every=1),
            ).run()
    return columns.run_data({}, config.to_dict(), path.to_dict())


def run_one(run: RunInput, figures: tuple[str, ...] = tuple(FIGURES)) -> dict[str, Any]:
    """One row: ``run``, ``config_hash``, the parameters, the figures, ``error``, ``mcap``,
    ``wall_s``. A failed run has its figures empty and ``error`` set."""
    row: dict[str, Any] = {"run": run.index, "config_hash": run.config_hash}
    row.update(run.parameters)
    row.update(dict.fromkeys(figures))
    start = time.perf_counter()
    error = ""
    try:
        if run.mcap is not None:
            run.mcap.parent.mkdir(parents=True, exist_ok=True)
        data = lockstep_run(
            run.config, run.path, run.mcap, plant_settings(run.config, run.plant), run.duration_s
        )
        row.update(figures_of(data, figures))
    except USER_ERRORS as err:
        error = str(err)
    except Exception as err:  # a bug: still one row, with where it happened
        where = traceback.extract_tb(err.__traceback__)[-1]
        error = f"{type(err).__name__}: {err} (at {where.filename}:{where.lineno})"
    row["error"] = error
    row["mcap"] = str(run.mcap) if run.mcap is not None and run.mcap.exists() else ""
    row["wall_s"] = round(time.perf_counter() - start, 3)
    return row


def summarize_log(file: str, figures: tuple[str, ...] = tuple(FIGURES)) -> dict[str, Any]:
    """One row of ``amr-hil summarize``: the log's figures, or its error (unreadable log)."""
    row: dict[str, Any] = {"file": file, **dict.fromkeys(figures)}
    start = time.perf_counter()
    warnings: list[str] = []
    try:
        row.update(figures_of(load_run(file, progress=False, on_warning=warnings.append), figures))
        error = "; ".join(warnings)
    except USER_ERRORS as err:
        error = str(err)
    except Exception as err:  # a bug: still one row, with where it happened
        where = traceback.extract_tb(err.__traceback__)[-1]
        error = f"{type(err).__name__}: {err} (at {where.filename}:{where.lineno})"
    row["error"] = error
    row["wall_s"] = round(time.perf_counter() - start, 3)
    return row
