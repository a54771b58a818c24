"""amr-hil compare: trajectory distance at equal progress and differences at motion switches."""

from __future__ import annotations

import json
import math
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from helpers.run_logs import FakePath, sim_log

from amr_hil.cli import main as cli_main
from amr_hil.config import Config, load_config
from amr_hil.log import RunLogWriter
from amr_hil.replay.compare import compare_pair, trajectory_distance
from amr_hil.replay.data import load_run
from amr_hil.replay.summary import summarize


def track(x: np.ndarray, y: np.ndarray) -> dict[str, np.ndarray]:
    return {"t": np.arange(len(x), dtype=float), "x": x, "y": y, "theta": np.zeros(len(x))}


def test_trajectory_distance_at_equal_progress() -> None:
    s = np.linspace(0.0, 2.0, 401)
    a = track(s, np.zeros_like(s))
    b = track(s, np.full_like(s, 0.1))  # parallel, 0.1 m to the left
    la, lb, length, dmax, _, mean = trajectory_distance(a, b)  # type: ignore[misc]
    assert (la, lb, length) == pytest.approx((2.0, 2.0, 2.0))
    assert dmax == pytest.approx(0.1) and mean == pytest.approx(0.1)
    # the same line sampled at other instants (a robot that pauses): zero distance
    c = track(np.concatenate([s[:100], np.full(50, s[99]), s[100:]]), np.zeros(451))
    assert trajectory_distance(a, c)[3] == pytest.approx(0.0, abs=1e-12)  # type: ignore[index]
    # a lagging run compared by time would differ; by progress, a 3-4-5 detour is 0.3 m off
    d = track(np.array([0.0, 0.4, 0.8]), np.array([0.0, 0.3, 0.0]))
    e = track(np.array([0.0, 0.8]), np.array([0.0, 0.0]))
    _, _, length, dmax, at, _ = trajectory_distance(d, e)  # type: ignore[misc]
    assert length == pytest.approx(0.8) and at == pytest.approx(0.5, abs=2e-3)
    assert dmax == pytest.approx(math.hypot(0.4 - 0.5, 0.3), abs=1e-3)


@pytest.mark.slow
def test_compare_two_sims(tmp_path: Path, capsys: pytest.CaptureFixture) -> None:
    a, b, c = tmp_path / "a.mcap", tmp_path / "b.mcap", tmp_path / "gamma2.mcap"
    sim_log(a)
    sim_log(b)
    result_c = sim_log(c, load_config(None, ["controller.gamma=2.0"]))
    same = compare_pair(load_run(a), load_run(b))
    assert same.max_distance_m == 0.0
    assert all(s.d_peak_omega == 0.0 and s.d_peak_wheel_accel == 0.0 for s in same.switches)
    run_a, run_c = load_run(a), load_run(c)
    diff = compare_pair(run_a, run_c)
    assert diff.max_distance_m is not None and 0.0 < diff.max_distance_m < 0.05
    assert [s.index for s in diff.switches] == [1, 2, 3, 4, 5, 6]
    first = diff.switches[0]
    assert first.t_b_s == pytest.approx(result_c.reached[0].t_s)
    # peak |omega| within 0.5 s of the first switch, computed here from the columns
    ctrl = run_c.controller
    sel = np.abs(ctrl["t"] - result_c.reached[0].t_s) <= 0.5
    assert first.peak_omega_b == pytest.approx(np.max(np.abs(ctrl["omega"][sel])))
    assert first.d_peak_omega == pytest.approx(first.peak_omega_b - first.peak_omega_a)

    plot = tmp_path / "figs"
    assert cli_main(["compare", str(a), str(c), "--plot", str(plot), "--json"]) == 0
    out = json.loads(capsys.readouterr().out)
    assert out["comparisons"][0]["max_distance_m"] == pytest.approx(diff.max_distance_m)
    assert out["comparisons"][0]["switches"][0]["d_peak_omega"] == pytest.approx(
        first.d_peak_omega
    )
    assert len(out["runs"]) == 2 and len(out["figures"]) == 5
    assert (plot / "trajectory.png").stat().st_size > 20_000
    assert cli_main(["compare", str(a), str(c)]) == 0
    assert "max distance at equal progress" in capsys.readouterr().out


def test_compare_needs_two_logs(
    sim_file: tuple[Path, Any], capsys: pytest.CaptureFixture
) -> None:
    a = sim_file[0]  # read only
    assert cli_main(["compare", str(a)]) == 2
    assert capsys.readouterr().err == (
        "amr-hil compare: error: needs at least two logs to compare, got 1\n"
    )
    assert cli_main(["compare", str(a), str(a), "--window", "inf"]) == 2
    assert "--window must be a finite time" in capsys.readouterr().err
    assert cli_main(["compare", str(a), str(a), "--set", "controller.gamma=2"]) == 0
    assert "--config/--set change nothing here" in capsys.readouterr().err


def test_lengths_are_kept_when_one_run_has_no_track(
    sim_file: tuple[Path, Any], tmp_path: Path
) -> None:
    a = sim_file[0]  # read only
    empty = tmp_path / "empty.mcap"
    with RunLogWriter(empty, config=Config(), path=FakePath(), versions={}, threaded=False):
        pass
    run_a = load_run(a)
    pair = compare_pair(run_a, load_run(empty))
    assert pair.max_distance_m is None and pair.compared_length_m == 0.0
    assert pair.length_a_m == pytest.approx(summarize(run_a).distance_m)
    assert pair.length_b_m == 0.0
