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
:class:`orchestrator.fmi_master.errors.BadInput` (:class:`~orchestrator.scenario.ScenarioError` and its like); a run that
stops early raises :class:`RunIncomplete`.
"""
from __future__ import annotations

import json
import sys
import tempfile
from dataclasses import dataclass
from pathlib import Path
from typing import Dict, Mapping, Optional, Sequence, Union

import numpy as np

from .scenario import ResolvedScenario, ScenarioError

__all__ = ["Scenario", "Result", "SweepResult", "RunIncomplete", "scenario", "run", "sweep", "check_interface",
           "check_monolithic", "load_cosim_models"]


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
        vehicle's sensor, enabling it) are the keys of ``cdl-cosim sweep --set``, checked the same way; any other
        key is a dotted path into the scenario file's tables (``fmus.flavour``, ``graph.edges``,
        ``experience.assignment``, ``vehicles.0.parameters.plant.m``: a number indexes a list). The result is
        checked as a scenario file is."""
        from .scenario import PARAMETERS, parse
        from .sweep import apply_values, check_key

        data = self.resolved.to_toml_dict()
        swept = {}
        for key, v in values.items():
            group = key.partition(".")[0]
            if group in ("simulation", "sensor", *PARAMETERS):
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
    ``series`` (each phase's CSV as a NumPy structured array with its columns), and ``out`` (the folder, or None
    when it was a temporary one)."""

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
    series = {f.stem: np.genfromtxt(f, delimiter=",", names=True, deletechars="", dtype=float)
              for f in sorted(out.glob("*.csv"))}
    return metrics, weights, series


def run(s: Union[Scenario, str] = "paper", *, engine: str = "cosim", flavour: Optional[str] = None,
        interface: Optional[str] = None, fmi_version: Optional[int] = None, stepping: Optional[str] = None,
        weights: Optional[Path] = None, fmus: Optional[Path] = None, out: Optional[Path] = None,
        figures: bool = False, progress: bool = False) -> Result:
    """Run a scenario as ``cdl-cosim run`` does: ``engine`` ``"cosim"`` or ``"monolithic"``; ``flavour``
    (``"python"``, ``"native"``), ``interface`` (``"cs"``, ``"me"``), ``fmi_version`` (2, 3) and ``stepping``
    (``"feedthrough"``, ``"jacobi"``) override the scenario's; ``weights``: experience from a weights.npz;
    ``fmus``: a folder with the FMUs; ``out``: where to write the outputs (None: a temporary folder, removed once
    read); ``figures``: draw the figures there too."""
    from .runner import run_scenario
    from .scenario import with_overrides

    if not isinstance(s, Scenario):
        s = scenario(s)
    if engine not in ("cosim", "monolithic"):
        raise ScenarioError(f"engine {engine!r}: one of 'cosim', 'monolithic'")
    rs = with_overrides(s.resolved, flavour=flavour, interface_type=interface, fmi_version=fmi_version,
                        stepping=stepping)
    check_interface(rs, engine, fmus, stepping)
    if weights is not None and rs.model.kind == "ablation":
        raise ScenarioError("the ablation scenario learns both ways itself; it takes no --weights")
    models = None
    if engine == "monolithic":
        check_monolithic(rs, fmus, quiet=not progress)
    else:
        models = load_cosim_models(rs, fmus, None, quiet=not progress)
    with tempfile.TemporaryDirectory(prefix="cdl_api_") as tmp:
        where = Path(out) if out is not None else Path(tmp)
        try:
            outcome = run_scenario(rs, where, engine=engine, weights=weights, figures=figures, progress=progress,
                                   models=models)
        finally:
            for m in (models or {}).values():
                m.cleanup()
        if outcome.exit_code:
            kept = f" (recorded series and metrics.json kept in {out})" if out is not None else ""
            raise RunIncomplete(f"run incomplete: {outcome.message}{kept}", outcome.exit_code)
        return Result(*_read(where), Path(out) if out is not None else None)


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


# ------------------------------------------------------------------ what a run checks and loads (the CLI's too)
def check_interface(rs: ResolvedScenario, engine: str, fmus: Optional[Path], stepping: Optional[str]) -> None:
    """Model exchange and FMI 3.0 run the native FMUs in the co-simulation engine: any other combination is one
    line (a ScenarioError), before anything is instantiated."""
    if rs.model.fmus.fmi_version == 3:
        if engine != "cosim":
            raise ScenarioError("--fmi-version 3 runs FMUs: it applies to --engine cosim (the monolithic engine "
                                "integrates the built-in models itself)")
        if rs.model.fmus.flavour != "native":
            raise ScenarioError("--fmi-version 3 needs the native FMUs (--flavour native): PythonFMU builds FMI 2.0")
    if rs.model.fmus.interface_type != "me":
        return
    if engine != "cosim":
        raise ScenarioError("--interface-type me runs FMUs: it applies to --engine cosim (the monolithic engine "
                            "integrates the built-in models itself)")
    from cdl_fmu.slaves import FMU_OF_ROLE

    own = fmus or any(rs.fmu_path(r) is not None for r in FMU_OF_ROLE if r != "sensor")
    if rs.model.fmus.flavour != "native" and not own:
        raise ScenarioError("--interface-type me needs the native FMUs (--flavour native): the python flavour is "
                            "co-simulation only (PythonFMU has no model exchange)")
    if stepping is not None:
        raise ScenarioError(f"--stepping {stepping}: a co-simulation algorithm; with --interface-type me the "
                            "master integrates every FMU with one RK4")


def check_monolithic(rs: ResolvedScenario, fmus: Optional[Path], quiet: bool) -> None:
    """The monolithic engine integrates the built-in models only: a sensor or user FMUs are refused (one line),
    never ignored. Says so when its closed loop is about to be compiled."""
    from cdl_fmu.core.jit import first_compile
    from cdl_fmu.slaves import FMU_OF_ROLE
    from cdl_fmu.slaves.interface import BY_ROLE, changed_optional

    if rs.sensor is not None:
        raise ScenarioError(f"{rs.source}: [sensor]: --engine monolithic has no sensor model (it integrates the "
                            "exact, continuous measurement); run it with --engine cosim")
    if rs.model.fmus.flavour != "python":
        raise ScenarioError(f"--engine monolithic integrates the built-in models, not FMUs: the {rs.model.fmus.flavour} "
                            "flavour applies to --engine cosim")
    for group in ("plant", "observer", "controller"):
        changed = sorted({k for t in getattr(rs, group) for k in changed_optional(BY_ROLE[group], t)})
        if changed:
            raise ScenarioError(f"{rs.source}: {group}.{changed[0]}: --engine monolithic integrates the closed loop "
                                "at the communication step and has no internal step of the FMUs to set; run it "
                                "with --engine cosim")
    given = [r for r in FMU_OF_ROLE if r != "sensor" and rs.fmu_path(r) is not None]
    if given or fmus:
        what = f"--fmus {fmus}" if fmus else "the scenario's [fmus] (" + ", ".join(given) + ")"
        raise ScenarioError(f"--engine monolithic simulates the built-in models only and cannot use {what}; "
                            "run it with --engine cosim, or without the FMUs to get the reference")
    if not quiet and first_compile(module="closed_loop"):
        print("cdl-cosim: compiling the monolithic engine's closed loop with Numba (once per version, about 30 s)",
              file=sys.stderr)


def load_cosim_models(rs: ResolvedScenario, fmus: Optional[Path], dist, quiet: bool) -> dict:
    """The FMUs of every role (built into the cache first if needed; on MPI ranks, by rank 0 alone). Says so
    when their kernels are about to be compiled."""
    from cdl_fmu.core.jit import first_compile
    from cdl_fmu.fmi_layer import bundle_package

    from .fmu_cache import load_models

    if dist is not None and not dist.root:
        dist.comm.barrier()  # rank 0 builds the FMU cache first
    models = load_models(rs, fmus, quiet=quiet)
    if dist is not None and dist.root:
        dist.comm.barrier()
    if rs.model.fmus.interface_type == "me":
        lacking = [m for m in models.values() if m.model_description.modelExchange is None]
        if lacking:
            for m in models.values():
                m.cleanup()
            raise ScenarioError(f"{lacking[0].path}: declares no ModelExchange, which --interface-type me needs "
                                "(run it with --interface-type cs)")
    packages = {bundle_package(m.unzipdir) for m in models.values()} - {None}
    if not quiet and any(first_compile(p) for p in packages):
        print("cdl-cosim: compiling the slaves' kernels with Numba (once per version, about 15 s)", file=sys.stderr)
    return models

