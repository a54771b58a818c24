"""A sweep spec (TOML) and the runs it stands for: pure, no I/O beyond reading the spec's files.

A spec names the base config and path, what to vary and how, and which figures to collect::

    [sweep]
    config = "my.toml"            # base config (relative to the spec; default: built-in)
    path = "../config/paths/paper_3_2.toml"   # default: the section 3.2 path of the checkout
    set = ["emulator.model_link_delay=true"]  # fixed overrides, as --set
    duration_s = 60.0             # cap of each run's (virtual) time [s]
    mcap = false                  # keep each run's MCAP log in OUT/runs/
    figures = ["completed", "final_position_error_m"]   # default: all (campaign/figures.py)

    [grid]                        # every combination, in this order
    "controller.gamma" = [1.0, 1.35, 2.0]
    "controller.delta" = { start = 2.0, stop = 6.0, num = 5 }    # evenly spaced, ends included

    [sample]                      # per grid point, ``n`` draws
    method = "random"             # or "latin-hypercube" (scipy.stats.qmc over all the runs)
    n = 2
    seed = 1
    "motor.rotor_inertia" = { low = 4e-5, high = 6e-5 }        # uniform; log = true: log-uniform
    "emulator.seed" = { low = 0, high = 999, integer = true }  # integers, both ends included
    "path" = { choice = ["a.toml", "b.toml"] }                 # one of the values

A parameter is any config key (``section.key``, checked against ``amr_hil.config``), ``path`` (a
path file, relative to the spec), or a value of the emulated plant only (``plant.<field>`` of
``PlantParams``, ``plant.motor.<field>`` of ``MotorParams``): the robot as built differs from
the config the controller and the driver use. The runs are the grid points (one run if there is
no grid) times ``n`` samples (1 without ``[sample]``).

Everything a worker needs is resolved here, in the submitting process: the config (a ``Config``),
the path (a ``Path`` read from its file) and the plant values, so workers need only the
installed package, not the spec's files.
"""

from __future__ import annotations

import dataclasses
import hashlib
import itertools
import json
import math
import pathlib
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from amr_hil.config import SECTIONS, Config, config_from_mapping, parse_override, read_toml
from amr_hil.errors import ConfigError
from amr_hil.path import Path, load_path
from amr_hil_firmware_sim.settings import MotorParams, PlantParams

METHODS = ("random", "latin-hypercube")
PLANT_FIELDS = frozenset(f.name for f in dataclasses.fields(PlantParams))
MOTOR_FIELDS = frozenset(f.name for f in dataclasses.fields(MotorParams))
_SWEEP_KEYS = frozenset({"config", "path", "set", "duration_s", "mcap", "figures"})
_SAMPLE_KEYS = frozenset({"method", "n", "seed"})


class SpecError(ConfigError):
    """A sweep spec that cannot be used; the message names the file and the key."""


@dataclass(frozen=True)
class Distribution:
    """How a ``[sample]`` parameter is drawn from a uniform number ``u`` in [0, 1)."""

    low: float = 0.0
    high: float = 1.0
    log: bool = False
    integer: bool = False
    choice: tuple[Any, ...] = ()

    def value(self, u: float) -> Any:
        if self.choice:
            return self.choice[min(int(u * len(self.choice)), len(self.choice) - 1)]
        if self.integer:
            span = int(self.high) - int(self.low) + 1
            return int(self.low) + min(int(u * span), span - 1)
        if self.log:
            return math.exp(math.log(self.low) + u * (math.log(self.high) - math.log(self.low)))
        return self.low + u * (self.high - self.low)


@dataclass(frozen=True)
class RunInput:
    """One run, resolved: what a worker gets (picklable, no file names needed)."""

    index: int
    parameters: dict[str, Any]  # the varied values, by parameter name (path: the file as given)
    config: Config
    path: Path
    plant: dict[str, Any] = field(default_factory=dict)  # plant.* values over the config's
    duration_s: float | None = None
    mcap: pathlib.Path | None = None  # keep the run's log here (else a temporary file)

    @property
    def config_hash(self) -> str:
        """SHA-256 (first 16 hex digits) of everything that decides the run: the resolved
        config, the path's motions and the plant values, and the duration cap."""
        blob = json.dumps(
            {
                "config": self.config.to_dict(),
                "path": self.path.to_dict()["motion"],
                "plant": self.plant,
                "duration_s": self.duration_s,
            },
            sort_keys=True,
            default=repr,
        )
        return hashlib.sha256(blob.encode()).hexdigest()[:16]


@dataclass(frozen=True)
class SweepSpec:
    file: pathlib.Path
    base: dict[str, dict[str, Any]]  # the base config's tables, then the fixed overrides
    path_file: pathlib.Path
    duration_s: float | None
    mcap: bool
    figures: tuple[str, ...]
    grid: dict[str, tuple[Any, ...]]
    method: str | None
    n: int
    seed: int
    sample: dict[str, Distribution]

    @property
    def parameters(self) -> tuple[str, ...]:
        return (*self.grid, *self.sample)

    @property
    def runs(self) -> int:
        return math.prod(len(v) for v in self.grid.values()) * self.n


def _where(file: pathlib.Path, key: str) -> str:
    return f"sweep spec {file}: {key}"


def _check_parameter(file: pathlib.Path, table: str, name: str) -> None:
    where = _where(file, f"[{table}] {name!r}")
    if name == "path":
        return
    section, dot, key = name.partition(".")
    if section == "plant":
        if key.startswith("motor."):
            if key.removeprefix("motor.") not in MOTOR_FIELDS:
                known = ", ".join(sorted(MOTOR_FIELDS))
                raise SpecError(f"{where}: no motor value {key!r} (known: plant.motor.{known})")
        elif key not in PLANT_FIELDS:
            raise SpecError(
                f"{where}: no plant value {key!r} (known: {', '.join(sorted(PLANT_FIELDS))}, "
                "motor.<field>)"
            )
        return
    if not dot or section not in SECTIONS:
        raise SpecError(
            f"{where}: expected a config key section.key (sections: {', '.join(SECTIONS)}), "
            "'path', or plant.<field>"
        )
    fields = {f.name for f in dataclasses.fields(SECTIONS[section])}
    if key not in fields:
        raise SpecError(f"{where}: unknown key (known in [{section}]: {', '.join(sorted(fields))})")


def _number(file: pathlib.Path, key: str, value: Any, *, integer: bool = False) -> Any:
    ok = isinstance(value, int) if integer else isinstance(value, int | float)
    if isinstance(value, bool) or not ok or not math.isfinite(value):
        what = "an integer" if integer else "a finite number"
        raise SpecError(f"{_where(file, key)}: expected {what}, got {value!r}")
    return value


def _grid_values(file: pathlib.Path, name: str, raw: Any) -> tuple[Any, ...]:
    key = f"[grid] {name!r}"
    if isinstance(raw, list):
        values = tuple(raw)
    elif isinstance(raw, Mapping) and set(raw) == {"start", "stop", "num"}:
        start = _number(file, f"{key}.start", raw["start"])
        stop = _number(file, f"{key}.stop", raw["stop"])
        num = _number(file, f"{key}.num", raw["num"], integer=True)
        if num < 1:
            raise SpecError(f"{_where(file, key)}.num must be >= 1, got {num}")
        values = tuple(float(v) for v in np.linspace(start, stop, num))
    else:
        raise SpecError(
            f"{_where(file, key)}: expected a list of values or {{ start, stop, num }}, got {raw!r}"
        )
    if not values:
        raise SpecError(f"{_where(file, key)}: no values")
    return values


def _distribution(file: pathlib.Path, name: str, raw: Any) -> Distribution:
    key = f"[sample] {name!r}"
    if not isinstance(raw, Mapping):
        raise SpecError(
            f"{_where(file, key)}: expected {{ low, high }} (with log / integer) or "
            f"{{ choice = [...] }}, got {raw!r}"
        )
    if "choice" in raw:
        if set(raw) != {"choice"} or not isinstance(raw["choice"], list) or not raw["choice"]:
            raise SpecError(f"{_where(file, key)}: choice must be a non-empty list, alone")
        return Distribution(choice=tuple(raw["choice"]))
    unknown = set(raw) - {"low", "high", "log", "integer"}
    if unknown or not {"low", "high"} <= set(raw):
        raise SpecError(
            f"{_where(file, key)}: expected keys low, high (and log, integer), got "
            f"{', '.join(sorted(raw))}"
        )
    integer = raw.get("integer", False)
    log = raw.get("log", False)
    if not isinstance(integer, bool) or not isinstance(log, bool):
        raise SpecError(f"{_where(file, key)}: log and integer are true or false")
    low = _number(file, f"{key}.low", raw["low"], integer=integer)
    high = _number(file, f"{key}.high", raw["high"], integer=integer)
    if not low <= high or (log and low <= 0.0):
        bound = "0 < low <= high" if log else "low <= high"
        raise SpecError(f"{_where(file, key)}: expected {bound}, got {low!r}, {high!r}")
    return Distribution(low, high, log, integer)


def load_spec(
    file: pathlib.Path,
    default_path: pathlib.Path,
    config_file: pathlib.Path | None = None,
    overrides: Sequence[str] = (),
) -> SweepSpec:
    """Read and check a sweep spec; every mistake is one SpecError naming file and key.
    ``config_file`` replaces the spec's base config, ``overrides`` (``--set``) come after its
    ``set``; the grid and samples go over both."""
    sweep, grid_raw, sample_raw = _tables(file, read_toml(file, "sweep spec"))
    here = file.parent
    if config_file is None and "config" in sweep:
        config_file = here / str(sweep["config"])
    base = _base_config(file, config_file, sweep.get("set", []), overrides)
    path_file = here / str(sweep["path"]) if "path" in sweep else default_path
    duration, mcap, figures = _sweep_options(file, sweep)
    grid: dict[str, tuple[Any, ...]] = {}
    for name, raw in grid_raw.items():
        _check_parameter(file, "grid", name)
        grid[name] = _grid_values(file, name, raw)
    method, n, seed, sample = _sampling(file, sample_raw, grid)
    return SweepSpec(
        file=file,
        base=base,
        path_file=path_file,
        duration_s=None if duration is None else float(duration),
        mcap=mcap,
        figures=figures,
        grid=grid,
        method=method,
        n=n,
        seed=seed,
        sample=sample,
    )


def _tables(
    file: pathlib.Path, data: Mapping[str, Any]
) -> tuple[Mapping[str, Any], Mapping[str, Any], dict[str, Any]]:
    """The spec's [sweep], [grid] and [sample] tables (empty when absent), checked to be
    tables, with no other table and no unknown [sweep] key."""
    unknown = set(data) - {"sweep", "grid", "sample"}
    if unknown:
        raise SpecError(
            f"sweep spec {file}: unknown table(s) {', '.join(sorted(unknown))} "
            "(known: [sweep], [grid], [sample])"
        )
    sweep = data.get("sweep", {})
    grid_raw = data.get("grid", {})
    sample_raw = dict(data.get("sample", {}))
    for name, table in (("sweep", sweep), ("grid", grid_raw), ("sample", sample_raw)):
        if not isinstance(table, Mapping):
            raise SpecError(f"sweep spec {file}: [{name}] must be a table")
    bad = set(sweep) - _SWEEP_KEYS
    if bad:
        raise SpecError(
            f"sweep spec {file}: unknown key(s) in [sweep]: {', '.join(sorted(bad))} "
            f"(known: {', '.join(sorted(_SWEEP_KEYS))})"
        )
    return sweep, grid_raw, sample_raw


def _base_config(
    file: pathlib.Path, config_file: pathlib.Path | None, fixed: Any, overrides: Sequence[str]
) -> dict[str, dict[str, Any]]:
    """The base config's tables (none: the built-in config), then [sweep] ``set`` (``fixed``)
    and the ``--set`` overrides over them."""
    base: dict[str, dict[str, Any]] = {}
    if config_file is not None:
        for name, table in read_toml(config_file, "config").items():
            base[name] = dict(table) if isinstance(table, Mapping) else table
    if not isinstance(fixed, list) or not all(isinstance(t, str) for t in fixed):
        raise SpecError(f"{_where(file, '[sweep] set')}: expected a list of 'section.key=value'")
    for text in [*fixed, *overrides]:
        section, key, value = parse_override(text)
        _check_parameter(file, "sweep] set", f"{section}.{key}")
        base.setdefault(section, {})[key] = value
    return base


def _sweep_options(
    file: pathlib.Path, sweep: Mapping[str, Any]
) -> tuple[Any, bool, tuple[str, ...]]:
    """[sweep] ``duration_s`` (None: uncapped), ``mcap`` and ``figures`` (default: all)."""
    from amr_hil.campaign.figures import FIGURES

    duration = sweep.get("duration_s")
    if duration is not None and (_number(file, "[sweep] duration_s", duration) <= 0):
        raise SpecError(f"{_where(file, '[sweep] duration_s')}: must be > 0, got {duration!r}")
    mcap = sweep.get("mcap", False)
    if not isinstance(mcap, bool):
        raise SpecError(f"{_where(file, '[sweep] mcap')}: expected true or false, got {mcap!r}")
    figures = sweep.get("figures", list(FIGURES))
    if not isinstance(figures, list) or not figures:
        raise SpecError(f"{_where(file, '[sweep] figures')}: expected a non-empty list of names")
    for name in figures:
        if name not in FIGURES:
            raise SpecError(
                f"{_where(file, '[sweep] figures')}: unknown figure {name!r} "
                f"(known: {', '.join(FIGURES)})"
            )
    return duration, mcap, tuple(figures)


def _sampling(
    file: pathlib.Path, sample_raw: dict[str, Any], grid: Mapping[str, Any]
) -> tuple[str | None, int, int, dict[str, Distribution]]:
    """[sample]'s ``method`` (None without the table), ``n``, ``seed`` and the distribution
    of each parameter drawn (none of them also in ``grid``); takes the keys out of
    ``sample_raw``."""
    method = sample_raw.pop("method", "random") if sample_raw else None
    n = sample_raw.pop("n", 1)
    seed = sample_raw.pop("seed", 0)
    if method is not None and method not in METHODS:
        raise SpecError(
            f"{_where(file, '[sample] method')}: expected one of {', '.join(METHODS)}, "
            f"got {method!r}"
        )
    if _number(file, "[sample] n", n, integer=True) < 1:
        raise SpecError(f"{_where(file, '[sample] n')}: must be >= 1, got {n}")
    if _number(file, "[sample] seed", seed, integer=True) < 0:
        raise SpecError(f"{_where(file, '[sample] seed')}: must be >= 0, got {seed}")
    sample: dict[str, Distribution] = {}
    for name, raw in sample_raw.items():
        _check_parameter(file, "sample", name)
        if name in grid:
            raise SpecError(f"{_where(file, f'[sample] {name!r}')}: is also in [grid]")
        sample[name] = _distribution(file, name, raw)
    if method is not None and not sample:
        raise SpecError(f"sweep spec {file}: [sample] names no parameter to draw")
    return method, n, seed, sample


def _uniforms(spec: SweepSpec, count: int) -> np.ndarray:
    """``count`` x len(spec.sample) numbers in [0, 1), from the spec's seed."""
    d = len(spec.sample)
    if d == 0:
        return np.zeros((count, 0))
    if spec.method == "latin-hypercube":
        from scipy.stats import qmc

        return qmc.LatinHypercube(d=d, seed=spec.seed).random(count)
    return np.random.default_rng(spec.seed).random((count, d))


def _set_value(data: dict[str, dict[str, Any]], name: str, value: Any) -> None:
    section, _, key = name.partition(".")
    data.setdefault(section, {})[key] = value


def _parameter_values(spec: SweepSpec) -> list[dict[str, Any]]:
    points = list(itertools.product(*spec.grid.values())) if spec.grid else [()]
    u = _uniforms(spec, len(points) * spec.n)
    out = []
    for g, point in enumerate(points):
        for k in range(spec.n):
            values = dict(zip(spec.grid, point, strict=True))
            row = u[g * spec.n + k]
            for (name, dist), x in zip(spec.sample.items(), row, strict=True):
                values[name] = dist.value(float(x))
            out.append(values)
    return out


def resolve_runs(spec: SweepSpec, out_dir: pathlib.Path | None = None) -> list[RunInput]:
    """Every run of the spec, resolved (config checked, path files read); SpecError naming the
    run and the key for a value the config refuses."""
    paths: dict[pathlib.Path, Path] = {}

    def path_of(file: pathlib.Path) -> Path:
        if file not in paths:
            paths[file] = load_path(file)
        return paths[file]

    runs = []
    for index, values in enumerate(_parameter_values(spec)):
        data = {name: dict(table) for name, table in spec.base.items()}
        plant: dict[str, Any] = {}
        path_file = spec.path_file
        for name, value in values.items():
            if name == "path":
                path_file = spec.file.parent / str(value)
            elif name.startswith("plant."):
                plant[name.removeprefix("plant.")] = value
            else:
                _set_value(data, name, value)
        try:
            config = config_from_mapping(data, f"sweep spec {spec.file}, run {index}")
        except ConfigError as err:
            raise SpecError(str(err)) from None
        mcap = None
        if spec.mcap and out_dir is not None:
            mcap = out_dir / "runs" / f"run-{index:05d}.mcap"
        runs.append(
            RunInput(index, values, config, path_of(path_file), plant, spec.duration_s, mcap)
        )
    return runs


def parameter_columns(spec: SweepSpec) -> Sequence[str]:
    return spec.parameters
