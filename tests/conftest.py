"""Shared test set-up: hypothesis profiles, the ``firmware`` fixture, the session's run logs.

Emulator tests take ``firmware`` and run once per board firmware (python, c). Speed is measured
in ``bench/``, never asserted by a test; hypothesis's default 200 ms deadline per example is such
an assertion and failed whenever the shared machine stalled a test (seen at a load of 15 on 2
cores), so the profiles drop it. "amr-hil" (loaded by default, what ``make test`` runs) keeps
every other default; "amr-hil-fast" (``make test-fast`` passes ``--hypothesis-profile``) tries
25 examples per property instead of 100, for the inner loop.

Constants (paths, the CLI command) are in ``helpers.paths``, test doubles in ``helpers``.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import pytest
from helpers.firmwares import FIRMWARES
from hypothesis import settings

settings.register_profile("amr-hil", deadline=None)
settings.register_profile("amr-hil-fast", deadline=None, max_examples=25)
settings.load_profile("amr-hil")


@pytest.fixture(params=FIRMWARES)
def firmware(request: pytest.FixtureRequest) -> str:
    """``emulator.firmware`` of the emulated board under test."""
    return str(request.param)


@pytest.fixture(scope="session")
def sim_file(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, Any]:
    """One ``amr-hil sim`` log of the 3.2 path and its SimResult (``helpers.run_logs.sim_log``),
    shared by the session: read it, do not change it."""
    from helpers.run_logs import sim_log

    file = tmp_path_factory.mktemp("sim") / "sim.mcap"
    return file, sim_log(file)


@pytest.fixture(scope="session")
def board_file(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """One synthetic board-run log of the 3.2 path (``helpers.run_logs.board_log``), shared by
    the session: read it, do not change it."""
    from helpers.run_logs import board_log

    file = tmp_path_factory.mktemp("board") / "board.mcap"
    board_log(file)
    return file


def pytest_collection_finish(session: pytest.Session) -> None:
    """Move everything collection made (modules, test items) out of the garbage collector's
    sight: each full collection otherwise walks it again, and the allocation-heavy tests (chip
    models, hypothesis) trigger hundreds. make test-fast: 51 -> 34 s wall at load 2."""
    import gc

    gc.collect()
    gc.freeze()
