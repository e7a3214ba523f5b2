"""One run pipeline for the CLI and the Python API: check the settings, set up MPI, build and load the FMUs, run,
clean up, report. ``cdl-cosim run`` and :func:`orchestrator.api.run` both call :func:`run`; the FMU builds and the
MPI set-up of every command happen here too.

Errors name the settings (:class:`SettingError`: ``engine``, ``weights``, ``fmus``, ``distributed`` and the scenario's
keys such as ``fmus.flavour``), not a command-line flag; the CLI renders them with its flags (:meth:`SettingError.
render`).
"""
from __future__ import annotations

import re
import sys
from dataclasses import dataclass
from pathlib import Path
from typing import Mapping, Optional

from .fmi_master.errors import BadInput
from .scenario import ResolvedScenario, ScenarioError

__all__ = ["SettingError", "RunSettings", "run", "check", "distribution", "mpi_world", "build_fmus", "builtin_fmus",
           "checked_flavour", "ENGINES"]

#: the engines of a run
ENGINES = ("cosim", "monolithic")

_MARK = re.compile(r"`([\w.]+)`")


class SettingError(ScenarioError):
    """Settings of a run that do not go together. The message names each setting (written `name` in the
    template); :meth:`render` names them otherwise (the CLI: by its flags)."""

    def __init__(self, template: str):
        self.template = template
        super().__init__(_MARK.sub(r"\1", template))

    def render(self, names: Mapping[str, str]) -> str:
        return _MARK.sub(lambda m: names.get(m.group(1), m.group(1)), self.template)


@dataclass
class RunSettings:
    """How a scenario runs (beside the scenario itself): ``engine`` (:data:`ENGINES`), ``weights`` (experience
    from a weights.npz), ``fmus`` (a folder with the FMUs; default the build cache), ``distributed`` (over the
    MPI ranks this process is one of), ``figures``, ``progress`` (a progress bar), ``quiet`` (no notes about
    compiling)."""

    engine: str = "cosim"
    weights: Optional[Path] = None
    fmus: Optional[Path] = None
    distributed: bool = False
    figures: bool = True
    progress: bool = False
    quiet: bool = True


def check(rs: ResolvedScenario, s: RunSettings) -> None:
    """Every combination that cannot run, one line (a SettingError) before anything is loaded or instantiated."""
    fm = rs.model.fmus
    if s.engine not in ENGINES:
        raise SettingError(f"`engine` {s.engine!r}: one of {', '.join(repr(e) for e in ENGINES)}")
    if s.weights is not None and rs.model.kind == "ablation":
        raise SettingError("the ablation scenario learns both ways itself; it takes no `weights`")
    if s.distributed and s.engine != "cosim":
        raise SettingError("`distributed` runs the co-simulation engine only (`engine` cosim)")
    if fm.fmi_version == 3:
        if s.engine != "cosim":
            raise SettingError("`fmus.fmi_version` 3 runs FMUs: it applies to `engine` cosim (the monolithic engine "
                               "integrates the built-in models itself)")
        if fm.flavour != "native":
            raise SettingError("`fmus.fmi_version` 3 needs the native FMUs (`fmus.flavour` native): PythonFMU builds "
                               "FMI 2.0")
    if fm.interface_type == "me":
        if s.engine != "cosim":
            raise SettingError("`fmus.interface_type` me runs FMUs: it applies to `engine` cosim (the monolithic "
                               "engine integrates the built-in models itself)")
        from cdl_fmu.slaves import FMU_OF_ROLE

        own = s.fmus or any(rs.fmu_path(r) is not None for r in FMU_OF_ROLE if r != "sensor")
        if fm.flavour != "native" and not own:
            raise SettingError("`fmus.interface_type` me needs the native FMUs (`fmus.flavour` native): the python "
                               "flavour is co-simulation only (PythonFMU has no model exchange)")
        if rs.model.simulation.stepping != "feedthrough":
            raise SettingError(f"`simulation.stepping` {rs.model.simulation.stepping}: a co-simulation algorithm; "
                               "with `fmus.interface_type` me the master integrates every FMU with one RK4")
    if s.engine == "monolithic":
        _check_monolithic(rs, s.fmus)


def _check_monolithic(rs: ResolvedScenario, fmus: Optional[Path]) -> None:
    """The monolithic engine integrates the built-in models only: a sensor or user FMUs are refused (one line),
    never ignored."""
    from cdl_fmu.slaves import FMU_OF_ROLE
    from cdl_fmu.slaves.interface import BY_ROLE, changed_optional

    if rs.sensor is not None:
        raise SettingError(f"{rs.source}: [sensor]: `engine` monolithic has no sensor model (it integrates the "
                           "exact, continuous measurement); run it with `engine` cosim")
    if rs.model.fmus.flavour != "python":
        raise SettingError(f"`engine` monolithic integrates the built-in models, not FMUs: the "
                           f"{rs.model.fmus.flavour} flavour (`fmus.flavour`) applies to `engine` cosim")
    for group in ("plant", "observer", "controller"):
        changed = sorted({k for t in getattr(rs, group) for k in changed_optional(BY_ROLE[group], t)})
        if changed:
            raise SettingError(f"{rs.source}: {group}.{changed[0]}: `engine` monolithic integrates the closed loop "
                               "at the communication step and has no internal step of the FMUs to set; run it "
                               "with `engine` cosim")
    given = [r for r in FMU_OF_ROLE if r != "sensor" and rs.fmu_path(r) is not None]
    if given or fmus:
        what = f"`fmus` {fmus}" if fmus else "the scenario's [fmus] (" + ", ".join(given) + ")"
        raise SettingError(f"`engine` monolithic simulates the built-in models only and cannot use {what}; "
                           "run it with `engine` cosim, or without the FMUs to get the reference")


def mpi_world():
    """MPI's world communicator (mpi4py), or a DistributedError naming what to install."""
    from .fmi_master.errors import DistributedError

    try:
        from mpi4py import MPI
    except ImportError:
        raise DistributedError("`distributed` needs mpi4py and an MPI runtime: pip install 'cdl-fmu[mpi]'") from None
    return MPI.COMM_WORLD


def distribution(rs: ResolvedScenario):
    """The fleet's vehicles over the MPI ranks (:class:`~orchestrator.fmi_master.distributed.Distribution`)."""
    from cdl_fmu.slaves.interface import N

    from .fmi_master.distributed import Distribution

    g = rs.fleet.graph
    return Distribution(g.n, g.indptr, g.indices, 2 * N)


def build_fmus(out: Path, flavour: str = "python", fmi_version: int = 2) -> list:
    """Build every FMU of a flavour and FMI version into ``out`` (``cdl-cosim build``); a flavour or version that
    does not exist is bad input."""
    from cdl_fmu.build import NoNativeFlavour, build_all

    try:
        return build_all(out, flavour=flavour, fmi_version=fmi_version)
    except NoNativeFlavour as exc:
        raise BadInput(str(exc)) from None


def checked_flavour(flavour: str = "python", fmi_version: int = 2) -> None:
    """A flavour and FMI version of the built-in FMUs that does not exist is bad input."""
    from cdl_fmu.build import NoNativeFlavour, check_flavour

    try:
        check_flavour(flavour, fmi_version=fmi_version)
    except NoNativeFlavour as exc:
        raise BadInput(str(exc)) from None


def builtin_fmus(flavour: str = "python", fmi_version: int = 2, quiet: bool = True) -> Path:
    """The build cache's folder of the built-in FMUs of a flavour and FMI version (built first if needed)."""
    from .fmu_cache import ensure_built

    checked_flavour(flavour, fmi_version)
    return ensure_built(quiet=quiet, flavour=flavour, fmi_version=fmi_version)


def _load_models(rs: ResolvedScenario, fmus: Optional[Path], dist, quiet: bool) -> dict:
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
            raise SettingError(f"{lacking[0].path}: declares no ModelExchange, which `fmus.interface_type` me needs "
                               "(run it with `fmus.interface_type` cs)")
    packages = {bundle_package(m.unzipdir) for m in models.values()} - {None}
    if not quiet and any(first_compile(p) for p in packages):
        print("cdl-cosim: compiling the slaves' kernels with Numba (once per version, about 15 s)", file=sys.stderr)
    return models


def run(rs: ResolvedScenario, out: Path, s: RunSettings):
    """Check, set up MPI, load the FMUs (or check the monolithic engine's case), run every phase into ``out`` and
    clean up: a :class:`~orchestrator.runner.RunOutcome` (exit code 0 when complete; the outputs of an incomplete
    run are kept). Bad input raises before anything is instantiated."""
    from .memory import check_memory
    from .runner import run_scenario
    from .series import series_format

    check(rs, s)
    dist = distribution(rs) if s.distributed else None
    check_memory(rs, s.engine, series_format(rs.model.simulation.series, rs.n) == "parquet" and s.engine == "cosim",
                 dist)
    models = None
    if s.engine == "monolithic":
        from cdl_fmu.core.jit import first_compile

        if not s.quiet and first_compile(module="closed_loop"):
            print("cdl-cosim: compiling the monolithic engine's closed loop with Numba (once per version, about 30 s)",
                  file=sys.stderr)
    else:
        models = _load_models(rs, s.fmus, dist, s.quiet or (dist is not None and not dist.root))
    try:
        return run_scenario(rs, Path(out), engine=s.engine, weights=s.weights, figures=s.figures,
                            progress=s.progress and (dist is None or dist.root), models=models, dist=dist)
    except (BadInput, KeyboardInterrupt):
        raise
    except Exception as exc:  # a rank that fails unexpectedly ends the whole job (the others would wait for it)
        if dist is None:
            raise
        dist.abort(f"{type(exc).__name__}: {exc}")
        raise
    finally:
        for m in (models or {}).values():
            m.cleanup()
