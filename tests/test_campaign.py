"""`amr-hil sweep` and `amr-hil summarize` (amr_hil/campaign): specs, runs on a process pool and
on a Dask LocalCluster started here, failed runs as rows, resume, the report, fleet tables.

The runs are real lockstep runs of a 0.3 m straight path (about 1.5 s of robot time each).
"""

from __future__ import annotations

import csv
import os
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
from helpers.paths import ROOT, SHORT_PATH

from amr_hil.campaign.figures import FIGURES
from amr_hil.campaign.spec import SpecError, load_spec, resolve_runs
from amr_hil.cli import main

SPEC = """
[sweep]
path = "short.toml"
duration_s = 5.0
mcap = {mcap}

[grid]
"controller.gamma" = [1.0, 2.0]
"limits.wheel_speed_max" = {speeds}

[sample]
method = "random"
n = 1
seed = 5
"plant.motor.rotor_inertia" = {{ low = 4e-5, high = 6e-5 }}
"""

VARYING = ("wall_s", "mcap")
"""Columns that differ between two executions of the same sweep."""


def write_spec(folder: Path, *, speeds: str = "[0.6, 0.8]", mcap: bool = False) -> Path:
    (folder / "short.toml").write_text(SHORT_PATH)
    spec = folder / "spec.toml"
    spec.write_text(SPEC.format(speeds=speeds, mcap=str(mcap).lower()))
    return spec


def rows(table: Path) -> list[dict[str, str]]:
    with table.open(newline="") as fh:
        return list(csv.DictReader(fh))


def comparable(table: Path) -> list[dict[str, str]]:
    return [{k: v for k, v in r.items() if k not in VARYING} for r in rows(table)]


# ---------------------------------------------------------------------------------- specs


def test_a_grid_times_samples_gives_every_combination_with_seeded_draws(tmp_path: Path) -> None:
    spec_file = tmp_path / "s.toml"
    spec_file.write_text(
        '[grid]\n"controller.gamma" = { start = 1.0, stop = 2.0, num = 3 }\n'
        '"controller.delta" = [4.0, 5.0]\n'
        '[sample]\nmethod = "latin-hypercube"\nn = 2\nseed = 9\n'
        '"plant.motor.rotor_inertia" = { low = 4e-5, high = 6e-5 }\n'
        '"emulator.seed" = { low = 0, high = 9, integer = true }\n'
    )
    spec = load_spec(spec_file, ROOT / "config" / "paths" / "paper_3_1.toml")
    runs = resolve_runs(spec)
    assert len(runs) == 3 * 2 * 2  # grid 3 x 2, 2 draws per point
    gammas = [r.parameters["controller.gamma"] for r in runs]
    assert gammas == [1.0] * 4 + [1.5] * 4 + [2.0] * 4
    assert [r.config.controller.gamma for r in runs] == gammas
    inertia = [r.plant["motor.rotor_inertia"] for r in runs]
    assert all(4e-5 <= v <= 6e-5 for v in inertia)
    # Latin hypercube over the 12 runs: one draw in each twelfth of the range
    assert sorted(int((v - 4e-5) / 2e-5 * 12) for v in inertia) == list(range(12))
    assert all(isinstance(r.config.emulator.seed, int) for r in runs)
    # the same seed gives the same runs; the config hash tells runs apart
    again = resolve_runs(load_spec(spec_file, ROOT / "config" / "paths" / "paper_3_1.toml"))
    assert [r.parameters for r in again] == [r.parameters for r in runs]
    assert len({r.config_hash for r in runs}) == len(runs)


@pytest.mark.parametrize(
    ("text", "message"),
    [
        ('[grid]\n"controller.gama" = [1.0]\n', "unknown key"),
        ('[grid]\n"nothing" = [1.0]\n', "expected a config key"),
        ('[grid]\n"plant.motor.mass" = [1.0]\n', "no motor value 'motor.mass'"),
        ('[grid]\n"controller.gamma" = 1.0\n', "expected a list of values"),
        ('[grid]\n"controller.gamma" = [-1.0]\n', "controller.gamma: must be greater than 0"),
        ('[sample]\nmethod = "sobol"\n"controller.gamma" = { low = 1, high = 2 }\n', "sobol"),
        ('[sample]\n"controller.gamma" = { low = 2.0, high = 1.0 }\n', "low <= high"),
        ('[sweep]\nfigures = ["speed"]\n', "unknown figure 'speed'"),
        ('[sweep]\nruns = 3\n', "unknown key(s) in [sweep]: runs"),
        ("[grid\n", "not valid TOML"),
    ],
)
def test_a_bad_spec_is_one_line_naming_the_key(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], text: str, message: str
) -> None:
    spec = tmp_path / "bad.toml"
    spec.write_text(text)
    assert main(["sweep", str(spec), "--out", str(tmp_path / "out")]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and message in err and str(spec) in err
    assert not (tmp_path / "out" / "table.csv").exists()


def test_spec_errors_are_config_errors(tmp_path: Path) -> None:
    spec = tmp_path / "bad.toml"
    spec.write_text("[grid]\n")
    assert issubclass(SpecError, Exception)
    assert len(resolve_runs(load_spec(spec, ROOT / "config" / "paths" / "paper_3_1.toml"))) == 1


# ---------------------------------------------------------------------------------- runs


@pytest.fixture(scope="module")
def swept(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, Path]:
    """(spec, out) of one 4-run sweep on a 2-process pool, with its MCAP logs."""
    folder = tmp_path_factory.mktemp("swept")
    spec = write_spec(folder, mcap=True)
    out = folder / "pool"
    assert main(["sweep", str(spec), "--out", str(out), "--workers", "2", "--no-progress"]) == 0
    return spec, out


@pytest.mark.slow
def test_a_sweep_gives_the_same_table_on_a_process_pool_and_a_dask_cluster(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], swept: tuple[Path, Path]
) -> None:
    distributed = pytest.importorskip("distributed")
    spec, pool_out = swept
    dask_out = tmp_path / "dask"
    with distributed.LocalCluster(
        n_workers=2, threads_per_worker=1, processes=True, dashboard_address=None
    ) as cluster:
        url = "dask://" + cluster.scheduler_address.removeprefix("tcp://")
        assert main(["sweep", str(spec), "--out", str(dask_out), "--executor", url]) == 0
    out = capsys.readouterr().out
    assert "Dask scheduler" in out and "4 of 4 runs" in out
    pool, dask = comparable(pool_out / "table.csv"), comparable(dask_out / "table.csv")
    assert pool == dask
    assert [r["run"] for r in pool] == ["0", "1", "2", "3"]
    for row in pool:
        assert row["error"] == "" and row["completed"] == "True"
        assert float(row["final_position_error_m"]) < 0.02
        assert float(row["peak_wheel_accel_cmd_mps2"]) <= 2.0 + 1e-9
        assert float(row["time_s"]) > 0.5
    # what varied is what the table says
    assert [r["controller.gamma"] for r in pool] == ["1.0", "1.0", "2.0", "2.0"]
    assert len({r["config_hash"] for r in pool}) == 4


@pytest.mark.slow
def test_a_failed_run_is_a_row_with_its_error_and_the_others_finish(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    # 2000 m/s is no LM629 velocity word at this encoder, gear and clock: the board refuses it
    spec = write_spec(tmp_path, speeds="[2000.0]")
    spec.write_text(spec.read_text().replace("[1.0, 2.0]", "[1.0]").replace("[2000.0]",
                                                                          "[0.8, 2000.0]"))
    out = tmp_path / "out"
    assert main(["sweep", str(spec), "--out", str(out), "--workers", "2"]) == 1
    table = rows(out / "table.csv")
    assert len(table) == 2
    failed = [r for r in table if r["error"]]
    assert [r["limits.wheel_speed_max"] for r in failed] == ["2000.0"]
    assert "limits.wheel_speed_max" in failed[0]["error"]
    assert failed[0]["completed"] == ""
    assert all(r["completed"] == "True" for r in table if not r["error"])
    assert "1 failed" in capsys.readouterr().out


@pytest.mark.slow
def test_resume_runs_only_what_the_table_lacks(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], swept: tuple[Path, Path]
) -> None:
    spec = write_spec(tmp_path, mcap=True)
    out = tmp_path / "out"
    out.mkdir()
    shutil.copy(swept[1] / "table.csv", out / "table.csv")
    full = comparable(out / "table.csv")
    lines = (out / "table.csv").read_text().splitlines(keepends=True)
    # as if killed while writing the third row: two rows and half a line
    (out / "table.csv").write_text("".join(lines[:3]) + lines[3][:25])
    assert main(["sweep", str(spec), "--out", str(out)]) == 2  # no silent overwrite
    assert "--resume" in capsys.readouterr().err
    assert main(["sweep", str(spec), "--out", str(out), "--resume", "--workers", "2"]) == 0
    assert "4 runs (2 already in" in capsys.readouterr().out
    assert comparable(out / "table.csv") == full
    # a changed spec does not reuse the table
    write_spec(tmp_path, speeds="[0.5, 0.8]", mcap=True)
    assert main(["sweep", str(spec), "--out", str(out), "--resume"]) == 2
    assert "spec changed" in capsys.readouterr().err


@pytest.mark.slow
def test_ctrl_c_keeps_the_finished_runs_and_resume_does_the_rest(tmp_path: Path) -> None:
    # 20 runs: a run of the short path takes ~0.2 s, so the sweep is still busy when the first
    # row appears and the signal comes (with 6 runs it once finished all of them first).
    speeds = ", ".join(f"{0.5 + 0.03 * i:.2f}" for i in range(10))
    spec = write_spec(tmp_path, speeds=f"[{speeds}]")
    out = tmp_path / "out"
    command = [sys.executable, "-m", "amr_hil", "sweep", str(spec), "--out", str(out),
               "--workers", "1", "--no-progress"]  # fmt: skip
    sweep = subprocess.Popen(command, cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                             text=True, start_new_session=True)  # fmt: skip
    table = out / "table.csv"
    deadline = time.monotonic() + 120
    while time.monotonic() < deadline and (not table.exists() or len(rows(table)) < 1):
        time.sleep(0.2)
    os.killpg(sweep.pid, signal.SIGINT)  # the terminal's Ctrl-C: the whole process group
    stdout, stderr = sweep.communicate(timeout=120)
    assert sweep.returncode == 130, stderr
    assert "interrupted" in stdout and "Traceback" not in stderr
    kept = rows(table)
    assert 1 <= len(kept) < 20 and all(r["error"] == "" for r in kept)
    assert main(["sweep", str(spec), "--out", str(out), "--resume", "--workers", "2",
                 "--no-progress"]) == 0  # fmt: skip
    assert [r["run"] for r in rows(table)] == [str(i) for i in range(20)]


@pytest.mark.slow
def test_the_report_draws_each_figure_and_a_heat_map(swept: tuple[Path, Path]) -> None:
    out = swept[1]
    assert main(["sweep", "--report", str(out)]) == 0
    report = out / "report"
    for name in ("final_position_error_m", "peak_wheel_accel_meas_mps2", "completed"):
        assert (report / f"{name}.png").stat().st_size > 5000
        assert (report / f"heatmap_{name}.png").stat().st_size > 5000


def test_executor_mistakes_are_one_line(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], monkeypatch: pytest.MonkeyPatch
) -> None:
    spec = write_spec(tmp_path)
    assert main(["sweep", str(spec), "--out", str(tmp_path / "a"), "--executor", "ray://x"]) == 2
    assert "expected dask://HOST:PORT or local-dask" in capsys.readouterr().err
    monkeypatch.setitem(sys.modules, "distributed", None)  # not installed
    assert main(["sweep", str(spec), "--out", str(tmp_path / "b"), "--executor", "local-dask"]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "pip install 'amr-hil[campaign]'" in err


# ---------------------------------------------------------------------------------- fleet logs


@pytest.mark.slow
def test_summarize_gives_the_sweep_figures_of_its_logs_and_a_row_for_a_bad_log(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], swept: tuple[Path, Path]
) -> None:
    sweep = rows(swept[1] / "table.csv")
    assert all(Path(r["mcap"]).is_file() for r in sweep)
    logs = tmp_path / "logs"
    shutil.copytree(swept[1] / "runs", logs)
    (logs / "broken.mcap").write_bytes(b"not an mcap file")
    fleet = tmp_path / "fleet.csv"
    assert main(["summarize", str(logs), "--out", str(fleet), "--workers", "2"]) == 1
    table = {Path(r["file"]).name: r for r in rows(fleet)}
    assert "broken.mcap" in table["broken.mcap"]["error"]
    for row in sweep:
        logged = table[Path(row["mcap"]).name]
        assert logged["error"] == ""
        # the sweep's figures (from the records as the loop wrote them) are the log's, exactly
        assert {f: logged[f] for f in FIGURES} == {f: row[f] for f in FIGURES}
    assert "5 logs" in capsys.readouterr().out
