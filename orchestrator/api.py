"""The Python API: load a scenario, change any of its keys, run it, and get the metrics, the learned weights and the
time series as arrays.

    from orchestrator import api

    s = api.scenario("paper").set({"controller.Kx": 2.0, "simulation.t_learn": 20.0, "simulation.wbar_window": 10.0})
    r = api.run(s, flavour="native")
    r.metrics["learning"]["tracking_rms"]      # per vehicle [m]
    r.series["learning"]["plant_1.x"]          # the columns of learning.csv, as a NumPy structured array
    r.weights["W_bar"]                         # (vehicles, 25, 2)

A run is the CLI's ``cdl-cosim run``: the same checks, the same engine and the same numbers, bit for bit; with
``out=None`` its files go to a temporary folder that is removed once they are read. Bad input (an unknown key, a
value of the wrong type, an impossible combination) raises the CLI's one-line error, a
:class:`orchestrator.fmi_master.errors.BadInput` (:class:`~orchestrator.scenario.ScenarioError` and its like); a run
that stops early raises :class:`RunIncomplete`.
"""
from __future__ import annotations

import json
import tempfile
from dataclasses import dataclass
from pathlib import Path
from typing import Dict, Mapping, Optional, Sequence, Union

import numpy as np

from .scenario import ResolvedScenario, ScenarioError

__all__ = ["scenario", "Scenario", "run", "Result", "sweep", "SweepResult", "RunIncomplete"]


class RunIncomplete(RuntimeError):
    """A run that stopped before its end (an FMU failed, a value went non-finite, it was interrupted); what was
    recorded is in ``out``, when one was given."""

    def __init__(self, message: str, exit_code: int):
        super().__init__(message)
        self.exit_code = exit_code


@dataclass(frozen=True)
class Scenario:
    """A resolved scenario (a built-in or a TOML file), immutable: :meth:`set` returns a changed copy."""

    resolved: ResolvedScenario

    @property
    def name(self) -> str:
        return self.resolved.model.name

    def set(self, values: Mapping[str, object]) -> "Scenario":
        """The scenario with keys changed. ``simulation.<step|t_learn|t_exp|wbar_window|output_interval>``,
        ``plant.<p>``, ``observer.<p>``, ``controller.<p>`` (for every vehicle) and ``sensor.<s>`` (every
        vehicle's sensor, enabling it) are the keys of ``cdl-cosim sweep --set``, checked the same way; the other
        ``simulation`` settings (``series``, ``stepping``, ``loop``) and any other key are a dotted path into the
        scenario file's tables (``fmus.flavour``, ``graph.edges``, ``experience.assignment``,
        ``vehicles.0.parameters.plant.m``: a number indexes a list). The result is checked as a scenario file is."""
        from .scenario import PARAMETERS, parse
        from .sweep import SIMULATION_KEYS, apply_values, check_key

        data = self.resolved.to_toml_dict()
        swept = {}
        for key, v in values.items():
            group, _, name = key.partition(".")
            if group == "simulation" and name in data.get("simulation", {}) and name not in SIMULATION_KEYS:
                _set_path(data, key, v)  # a setting of the run (series, stepping, loop): checked as the file is
            elif group in ("simulation", "sensor", *PARAMETERS):
                check_key(key, f"set({key!r})")
                swept[key] = v
            else:
                _set_path(data, key, v)
        try:
            data = apply_values(data, swept)
        except (TypeError, ValueError) as exc:
            raise ScenarioError(f"set({swept!r}): {exc}") from None
        label = ", ".join(f"{k}={v!r}" for k, v in values.items())
        return Scenario(parse(data, f"{self.name} with {label}", self.resolved.base_dir))


def _set_path(data: dict, key: str, value) -> None:
    """``data[a][b]... = value`` for the dotted key ``a.b...`` (tables made as needed, numbers index lists)."""
    parts = key.split(".")
    node = data
    for i, part in enumerate(parts):
        last = i == len(parts) - 1
        if isinstance(node, list):
            if not part.isdigit() or int(part) >= len(node):
                raise ScenarioError(f"set({key!r}): '{part}' is not an index of its list (0..{len(node) - 1})")
            if last:
                node[int(part)] = value
            else:
                node = node[int(part)]
        elif isinstance(node, dict):
            if last:
                node[part] = value
            else:
                node = node.setdefault(part, {})
        else:
            raise ScenarioError(f"set({key!r}): '{'.'.join(parts[:i])}' is a value, not a table")


def scenario(name: Union[str, Path] = "paper", vehicles: Optional[int] = None) -> Scenario:
    """A built-in scenario (``paper``, ``ablation``, ``fleet`` with ``vehicles``, ``pair``) or a TOML file."""
    from .scenario import BUILTINS, builtin, load_scenario

    if isinstance(name, str) and name in BUILTINS:
        return Scenario(builtin(name, vehicles))
    if vehicles is not None:
        raise ScenarioError("vehicles applies to the built-in 'fleet' scenario only")
    return Scenario(load_scenario(Path(name)))


@dataclass
class Result:
    """What a run wrote, read back: ``metrics`` (metrics.json), ``weights`` (weights.npz: W_bar, W_final, ...),
    ``series`` (each phase's series, CSV or Parquet, as a :class:`~orchestrator.series.Series`: its columns by name
    as NumPy arrays, ``series["learning"]["plant_1.x"]``; ``.table()`` all of them as one structured array), and
    ``out`` (the folder, or None when it was a temporary one)."""

    metrics: dict
    weights: Dict[str, np.ndarray]
    series: Dict[str, np.ndarray]
    out: Optional[Path]


def _read(out: Path) -> tuple:
    metrics = json.loads((out / "metrics.json").read_text())
    weights = {}
    for f in sorted(out.glob("weights*.npz")):
        with np.load(f) as z:
            prefix = "" if f.name == "weights.npz" else f.stem[len("weights_"):] + "."
            weights.update({prefix + k: z[k] for k in z.files})
    from .series import read_series, series_files

    series = {phase: read_series(f) for phase, f in series_files(out).items()}
    return metrics, weights, series


def run(s: Union[Scenario, str] = "paper", *, engine: str = "cosim", flavour: Optional[str] = None,
        interface: Optional[str] = None, fmi_version: Optional[int] = None, stepping: Optional[str] = None,
        weights: Optional[Path] = None, fmus: Optional[Path] = None, out: Optional[Path] = None,
        figures: bool = False, progress: bool = False) -> Result:
    """Run a scenario as ``cdl-cosim run`` does: ``engine`` ``"cosim"`` or ``"monolithic"``; ``flavour``
    (``"python"``, ``"native"``), ``interface`` (``"cs"``, ``"me"``), ``fmi_version`` (2, 3) and ``stepping``
    (``"feedthrough"``, ``"jacobi"``) override the scenario's; ``weights``: experience from a weights.npz;
    ``fmus``: a folder with the FMUs; ``out``: where to write the outputs (None: a temporary folder, removed once
    read, the series read whole into memory; with a folder, a Parquet series is read a column at a time, when
    asked for); ``figures``: draw the figures there too."""
    from .pipeline import RunSettings
    from .pipeline import run as run_pipeline
    from .scenario import with_overrides

    if not isinstance(s, Scenario):
        s = scenario(s)
    rs = with_overrides(s.resolved, flavour=flavour, interface_type=interface, fmi_version=fmi_version,
                        stepping=stepping)
    settings = RunSettings(engine=engine, weights=weights, fmus=fmus, figures=figures, progress=progress,
                           quiet=not progress)
    with tempfile.TemporaryDirectory(prefix="cdl_api_") as tmp:
        where = Path(out) if out is not None else Path(tmp)
        outcome = run_pipeline(rs, where, settings)
        if outcome.exit_code:
            kept = f" (recorded series and metrics.json kept in {out})" if out is not None else ""
            raise RunIncomplete(f"run incomplete: {outcome.message}{kept}", outcome.exit_code)
        metrics, weights, series = _read(where)
        if out is None:  # the folder goes: every series read whole now
            series = {phase: s.load() for phase, s in series.items()}
        return Result(metrics, weights, series, Path(out) if out is not None else None)


@dataclass
class SweepResult:
    """A sweep's table (sweep.csv as a NumPy structured array: the point, its keys' values, its metrics) and its
    folder (None when it was a temporary one)."""

    table: np.ndarray
    out: Optional[Path]


def sweep(s: Union[Scenario, str], grid: Mapping[str, Sequence[float]], *, out: Optional[Path] = None,
          jobs: Optional[int] = None, metric: str = "learning_tracking_rms_max", progress: bool = False) -> SweepResult:
    """Run every combination of ``grid`` (key -> values, the keys of :meth:`Scenario.set`, as ``cdl-cosim sweep
    --set``), each point a separate process; raises :class:`RunIncomplete` when a point did not complete."""
    from .sweep import run_sweep

    if not isinstance(s, Scenario):
        s = scenario(s)
    sets = [f"{k}=" + ",".join(repr(float(v)) for v in values) for k, values in grid.items()]
    with tempfile.TemporaryDirectory(prefix="cdl_api_sweep_") as tmp:
        where = Path(out) if out is not None else Path(tmp)
        code = run_sweep(s.resolved, sets, where, jobs=jobs, metric=metric, progress=progress)
        if code:
            raise RunIncomplete(f"sweep incomplete (exit {code})", code)
        table = np.genfromtxt(where / "sweep.csv", delimiter=",", names=True, deletechars="", dtype=float)
        return SweepResult(table, Path(out) if out is not None else None)
