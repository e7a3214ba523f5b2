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
from dataclasses import dataclass, field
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
    """A scenario (a built-in or a TOML file), immutable: :meth:`set` returns a changed copy. The built-in fleet is
    built when first needed (``resolved``), after the checks of what needs it: a run checks the memory its fleet
    needs from the fleet's size before a vehicle of it exists, as ``cdl-cosim run`` does."""

    _resolved: Optional[ResolvedScenario] = field(default=None, repr=False)
    #: the built-in fleet's size, until it is built
    _fleet: Optional[int] = field(default=None, kw_only=True, repr=False)

    def __repr__(self) -> str:
        return f"Scenario({self.name!r})"

    @property
    def resolved(self) -> ResolvedScenario:
        """The resolved scenario (:class:`~orchestrator.scenario.ResolvedScenario`); the built-in fleet is built
        here, once, after the check that building it fits in memory."""
        if self._resolved is None:
            from .memory import check_building
            from .scenario import builtin

            check_building(self._fleet)
            object.__setattr__(self, "_resolved", builtin("fleet", self._fleet))
        return self._resolved

    @property
    def name(self) -> str:
        if self._resolved is None:
            from .scenario import fleet_name

            return fleet_name(self._fleet)
        return self._resolved.model.name

    def set(self, values: Mapping[str, object]) -> "Scenario":
        """The scenario with keys changed. ``simulation.<step|t_learn|t_exp|wbar_window|output_interval>``,
        ``plant.<p>``, ``observer.<p>``, ``controller.<p>`` (for every vehicle) and ``sensor.<s>`` (every
        vehicle's sensor, enabling it) are the keys of ``cdl-cosim sweep --set``, checked the same way, each value
        as the flag that sets it is (``simulation.step``: a finite number > 0, as ``--step``); ``simulation.series``,
        ``stepping`` and ``loop`` (and ``fmus.flavour``, ``interface_type``, ``fmi_version``) are the choices of
        ``--series``, ``--stepping``, ``--loop`` (``--flavour``, ...); any other key is a
        dotted path into the scenario file's tables (``fmus.flavour``, ``graph.edges``, ``experience.assignment``,
        ``vehicles.0.parameters.plant.m``: a number indexes a list). The result is checked as a scenario file is."""
        from .scenario import CVODE_KEYS, PARAMETERS, parse
        from .sweep import SIMULATION_KEYS, apply_values, check_key

        data = self.resolved.to_toml_dict()
        swept = {}
        for key, v in values.items():
            group, _, name = key.partition(".")
            if (group, name) in _CHOICE_KEYS:  # a setting of the run or of the FMUs: one of its choices
                _set_path(data, key, _checked(key, v, f"set({key!r})"))
            elif group == "simulation" and (name in data.get("simulation", {}) or name in CVODE_KEYS) \
                    and name not in SIMULATION_KEYS:
                _set_path(data, key, v)  # a setting of the run (rtol, atol): checked as the file is
            elif group in ("simulation", "sensor", *PARAMETERS):
                check_key(key, f"set({key!r})")
                swept[key] = _checked(key, v, f"set({key!r})")
            else:
                _set_path(data, key, v)
        try:
            data = apply_values(data, swept)
        except (TypeError, ValueError) as exc:
            raise ScenarioError(f"set({swept!r}): {exc}") from None
        label = ", ".join(f"{k}={v!r}" for k, v in values.items())
        return Scenario(parse(data, f"{self.name} with {label}", self.resolved.base_dir))


def _choices() -> dict:
    from cdl_fmu.slaves import FLAVOURS

    from .fmi_master.execution import FORMER_LOOP_NAMES, LOOPS
    from .series import FORMATS

    return {"series": FORMATS, "stepping": ("feedthrough", "jacobi"), "loop": LOOPS + tuple(FORMER_LOOP_NAMES),
            "flavour": FLAVOURS, "interface_type": ("cs", "me"), "fmi_version": (2, 3), "integrator": ("rk4", "cvode"),
            "cvode_method": ("adams", "bdf")}


#: the [simulation] settings that are a choice (``--series``, ``--stepping``, ``--loop``, ``--integrator``,
#: ``--cvode-method``)
_SETTING_CHOICES = ("series", "stepping", "loop", "integrator", "cvode_method")
#: the keys whose value is one of a few (those of [simulation], and the FMUs' of :func:`run`'s keywords)
_CHOICE_KEYS = {("simulation", k) for k in _SETTING_CHOICES} | {("fmus", k) for k in ("flavour", "interface_type",
                                                                                     "fmi_version")}


def _checked(key: str, value, where: str):
    """``value`` of a key of :meth:`Scenario.set` (or a keyword of :func:`run`), by the check of the flag that sets it
    (:mod:`orchestrator.checks`); ScenarioError ``where: <the flag's words>`` if it fails."""
    from . import checks

    group, _, name = key.partition(".")
    try:
        if (group, name) in _CHOICE_KEYS:
            return checks.choice(value, _choices()[name])
        return checks.key_check(key)(value)
    except checks.BadValue as exc:
        raise ScenarioError(f"{where}: {exc}") from None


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
    """A built-in scenario (``paper``, ``ablation``, ``fleet`` with ``vehicles``, ``pair``) or a TOML file.
    ``vehicles`` is checked as ``--vehicles`` is (an integer >= 1: ``vehicles: must be >= 1 (got 0)``); the fleet of
    that size is built when first needed (:attr:`Scenario.resolved`), after the checks of a run of it."""
    from .scenario import BUILTINS, SettingError, builtin, fleet_size, load_scenario

    if isinstance(name, str) and name in BUILTINS:
        if vehicles is not None and name == "fleet":
            return Scenario(_fleet=fleet_size(vehicles))
        return Scenario(builtin(name, vehicles))
    if vehicles is not None:
        raise SettingError("`vehicles` applies to the built-in 'fleet' scenario only")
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
        figures: bool = False, progress: bool = False, checkpoint_every: Optional[float] = None,
        resume: bool = False, integrator: Optional[str] = None, rtol: Optional[float] = None,
        atol: Optional[float] = None, cvode_method: Optional[str] = None) -> Result:
    """Run a scenario as ``cdl-cosim run`` does: ``engine`` ``"cosim"`` or ``"monolithic"``; ``flavour``
    (``"python"``, ``"native"``), ``interface`` (``"cs"``, ``"me"``), ``fmi_version`` (2, 3) and ``stepping``
    (``"feedthrough"``, ``"jacobi"``) override the scenario's, and so do model exchange's ``integrator``
    (``"rk4"``, ``"cvode"``), ``rtol``, ``atol`` and ``cvode_method`` (``"adams"``, ``"bdf"``); ``weights``: experience
    from a weights.npz;
    ``fmus``: a folder with the FMUs; ``out``: where to write the outputs (None: a temporary folder, removed once
    read, the series read whole into memory; with a folder, a series is read a column at a time, when asked for);
    ``figures``: draw the figures there too; ``checkpoint_every``: a checkpoint every this many simulated seconds
    (into ``out``), and ``resume``: continue the run in ``out`` from its newest checkpoint. A run that does not
    complete raises :class:`RunIncomplete` with the CLI's line (its files are in ``out``'s ``incomplete/`` folder, a
    previous complete run in ``out`` as it was)."""
    from .pipeline import RunSettings, check_fleet
    from .pipeline import run as run_pipeline
    from .scenario import builtin, with_overrides

    if not isinstance(s, Scenario):
        s = scenario(s)
    given = (("flavour", "fmus.flavour", flavour), ("interface", "fmus.interface_type", interface),
             ("fmi_version", "fmus.fmi_version", fmi_version), ("stepping", "simulation.stepping", stepping),
             ("integrator", "simulation.integrator", integrator),
             ("cvode_method", "simulation.cvode_method", cvode_method))
    overrides = {key.partition(".")[2]: _checked(key, v, keyword) for keyword, key, v in given if v is not None}
    for name, v in (("rtol", rtol), ("atol", atol)):  # checked with the scenario (a finite number > 0)
        if v is not None:
            overrides[name] = v
    if (checkpoint_every is not None or resume) and out is None:
        from .pipeline import SettingError

        raise SettingError("`checkpoint_every` and `resume` need an `out` folder (the checkpoints are kept there)")
    if checkpoint_every is not None:
        checkpoint_every = _checked("simulation.checkpoint_every", checkpoint_every, "checkpoint_every")
    settings = RunSettings(engine=engine, weights=weights, fmus=fmus, figures=figures, progress=progress,
                           quiet=not progress, checkpoint_every=checkpoint_every, resume=resume)
    if s._resolved is None:  # the built-in fleet: its size and memory checked for this run before it is built
        check_fleet(s._fleet, settings, **overrides)
        object.__setattr__(s, "_resolved", builtin("fleet", s._fleet))
    rs = with_overrides(s.resolved, **overrides)
    given = [k for k, v in (("rtol", rtol), ("atol", atol), ("cvode_method", cvode_method)) if v is not None]
    if given and not (rs.model.fmus.interface_type == "me" and rs.model.simulation.integrator == "cvode"):
        raise ScenarioError(f"{', '.join(given)}: cvode's settings; add integrator='cvode' (with interface='me')")
    with tempfile.TemporaryDirectory(prefix="cdl_api_") as tmp:
        where = Path(out) if out is not None else Path(tmp)
        outcome = run_pipeline(rs, where, settings)
        if outcome.exit_code:
            from .runner import incomplete_message

            line = incomplete_message(outcome, where) if out is not None else f"run incomplete: {outcome.message}"
            raise RunIncomplete(line, outcome.exit_code)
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
          jobs: Optional[int] = None, metric: str = "learning_tracking_rms_max", progress: bool = False,
          checkpoint_every: Optional[float] = None) -> SweepResult:
    """Run every combination of ``grid`` (key -> values, the keys of :meth:`Scenario.set`, as ``cdl-cosim sweep
    --set``), each point a separate process; raises :class:`RunIncomplete` when a point did not complete."""
    from .sweep import run_sweep

    if not isinstance(s, Scenario):
        s = scenario(s)
    from .sweep import check_key

    for k, values in grid.items():
        check_key(k, f"sweep({k!r})")
        for v in values:
            _checked(k, v, f"sweep({k!r})")
    sets = [f"{k}=" + ",".join(repr(float(v)) for v in values) for k, values in grid.items()]
    with tempfile.TemporaryDirectory(prefix="cdl_api_sweep_") as tmp:
        where = Path(out) if out is not None else Path(tmp)
        code = run_sweep(s.resolved, sets, where, jobs=jobs, metric=metric, progress=progress,
                         checkpoint_every=checkpoint_every)
        if code:
            raise RunIncomplete(f"sweep incomplete (exit {code})", code)
        table = np.genfromtxt(where / "sweep.csv", delimiter=",", names=True, deletechars="", dtype=float)
        return SweepResult(table, Path(out) if out is not None else None)
