"""One run pipeline for the CLI and the Python API: check the settings, set up MPI, build and load the FMUs, run,
clean up, report. ``cdl-cosim run`` and :func:`orchestrator.api.run` both call :func:`run`; the FMU builds and the
MPI set-up of every command happen here too.

Errors name the settings (:class:`SettingError`: ``engine``, ``weights``, ``fmus``, ``distributed`` and the scenario's
keys such as ``fmus.flavour``), not a command-line flag; the CLI renders them with its flags (:meth:`SettingError.
render`).
"""
from __future__ import annotations

import sys
from dataclasses import dataclass
from pathlib import Path
from typing import Optional

from .fmi_master.errors import BadInput, DistributedError
from .scenario import ResolvedScenario, SettingError

__all__ = ["SettingError", "RunSettings", "run", "check", "check_fleet", "distribution", "mpi_world", "build_fmus",
           "builtin_fmus", "checked_flavour", "ENGINES"]

#: the engines of a run
ENGINES = ("cosim", "monolithic")


@dataclass
class RunSettings:
    """How a scenario runs (beside the scenario itself): ``engine`` (:data:`ENGINES`), ``weights`` (experience
    from a weights.npz), ``fmus`` (a folder with the FMUs; default the build cache), ``distributed`` (over the
    MPI ranks this process is one of), ``figures``, ``progress`` (a progress bar), ``quiet`` (no notes about
    compiling), ``checkpoint_every`` (a checkpoint every this many simulated seconds; None: the scenario's
    ``simulation.checkpoint_every``), ``resume`` (continue from the newest checkpoint in the output folder),
    ``replace`` (a complete run of another kind in the output folder may be replaced)."""

    engine: str = "cosim"
    weights: Optional[Path] = None
    fmus: Optional[Path] = None
    distributed: bool = False
    figures: bool = True
    progress: bool = False
    quiet: bool = True
    checkpoint_every: Optional[float] = None
    resume: bool = False
    replace: bool = False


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
    _check_integrator(rs, s)


def _check_integrator(rs: ResolvedScenario, s: RunSettings) -> None:
    """cvode runs model exchange, in one process, in the compiled loop, where fmpy ships SUNDIALS 7; a sensor that
    samples at every communication step needs the steps of rk4."""
    sim = rs.model.simulation
    if sim.integrator != "cvode":
        return
    if s.engine != "cosim" or rs.model.fmus.interface_type != "me":
        raise SettingError("`simulation.integrator` cvode integrates model-exchange FMUs: it needs "
                           "`fmus.interface_type` me (and `engine` cosim)")
    if s.distributed:
        raise SettingError("`simulation.integrator` cvode takes one step for every state of the fleet at once and "
                           "runs in one process: run it without `distributed`, or with `simulation.integrator` rk4")
    if sim.loop != "compiled":
        raise SettingError("`simulation.integrator` cvode runs in the compiled loop only (`simulation.loop` "
                           "compiled)")
    if rs.sensor is not None and any(float(t["period"]) == 0.0 for t in rs.sensor):
        raise SettingError(f"{rs.source}: sensor.period 0 samples at every communication step, which a "
                           "variable-step integrator does not have: give `simulation.integrator` rk4, or a sensor "
                           "period > 0 (its samples are then time events)")
    from .fmi_master.cvode import cvode_reason

    why = cvode_reason()
    if why is not None:
        raise SettingError(f"`simulation.integrator` cvode: {why}")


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


class DistributedSettingError(SettingError, DistributedError):
    """A distributed run that cannot start here, its setting named (the CLI: ``--distributed``)."""


def mpi_world():
    """MPI's world communicator (mpi4py), or a DistributedSettingError naming what to install."""
    try:
        from mpi4py import MPI
    except ImportError:
        raise DistributedSettingError("`distributed` needs mpi4py and an MPI runtime: pip install 'cdl-fmu[mpi]'") \
            from None
    return MPI.COMM_WORLD


def check_fleet(vehicles: int, s: RunSettings, **overrides) -> None:
    """The built-in fleet of ``vehicles`` checked before it is built, for a run with these settings and overrides
    (:func:`~orchestrator.scenario.with_overrides`' keywords): its size (:func:`~orchestrator.scenario.fleet_size`)
    and the memory it needs, from the count and the per-vehicle figures (:class:`~orchestrator.memory.Need`), the
    same one line as the run's own check would give after building it. A setting that is not valid is left to the
    checks after the fleet is built (the scenario's, :func:`check`)."""
    from .fmi_master.distributed import Distribution
    from .memory import Need
    from .memory import check as check_need
    from .scenario import Fmus, fleet_simulation, fleet_size

    vehicles = fleet_size(vehicles)
    flavour = overrides.pop("flavour", None) or Fmus.model_fields["flavour"].default
    for key in ("interface_type", "fmi_version"):
        overrides.pop(key, None)
    sim = fleet_simulation(**overrides)
    if sim is None or s.engine not in ENGINES or flavour not in ("python", "native"):
        return
    comm = None
    if s.distributed and s.engine == "cosim":
        comm = mpi_world()
        Distribution.check_ranks(comm.Get_size(), vehicles)
    local = vehicles if comm is None else Distribution.block(vehicles, comm.Get_size(), comm.Get_rank())
    check_need(Need.of_run(vehicles, s.engine, flavour, sim), local, comm)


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
    """The FMUs of every role (built into the cache first if needed; on MPI ranks, by rank 0 alone), refused inside
    load_models' clean-up when model exchange needs what one lacks (nothing left extracted). Says so when their
    kernels are about to be compiled."""
    from cdl_fmu.core.jit import first_compile
    from cdl_fmu.fmi_layer import bundle_package

    from .fmu_cache import load_models

    def model_exchange(models: dict) -> None:
        lacking = [m for m in models.values() if m.model_description.modelExchange is None]
        if lacking:
            raise SettingError(f"{lacking[0].path}: declares no ModelExchange, which `fmus.interface_type` me needs "
                               "(run it with `fmus.interface_type` cs)")

    if dist is not None and not dist.root:
        dist.comm.barrier()  # rank 0 builds the FMU cache first
    try:
        models = load_models(rs, fmus, quiet=quiet,
                             check=model_exchange if rs.model.fmus.interface_type == "me" else None)
    finally:  # the other ranks go on even when rank 0's FMUs are refused: they find the same and say it alike
        if dist is not None and dist.root:
            dist.comm.barrier()
    packages = {bundle_package(m.unzipdir) for m in models.values()} - {None}
    if not quiet and any(first_compile(p) for p in packages):
        print("cdl-cosim: compiling the slaves' kernels with Numba (once per version, about 15 s)", file=sys.stderr)
    return models


def _checkpoint_every(rs: ResolvedScenario, s: RunSettings) -> Optional[float]:
    every = s.checkpoint_every if s.checkpoint_every is not None else rs.model.simulation.checkpoint_every
    if every is not None:
        if not (every > 0 and every < float("inf")):
            raise SettingError(f"`simulation.checkpoint_every` {every!r}: a positive number of simulated seconds")
        if s.engine == "monolithic":
            raise SettingError("`simulation.checkpoint_every`: the monolithic engine is a reference of a few minutes "
                               "and takes no checkpoints; run it without, or with `engine` cosim")
    return every


def _single_process_check(s: RunSettings) -> None:
    """Several processes started by mpiexec without ``distributed`` would each run the whole fleet into one folder:
    one line, exit 2 (each finds it: no MPI is needed to tell)."""
    import os

    if s.distributed:
        return
    for var in ("OMPI_COMM_WORLD_SIZE", "PMI_SIZE", "MPI_LOCALNRANKS"):  # Open MPI's, MPICH's (Hydra, srun's PMI)
        value = os.environ.get(var, "")
        if value.isdigit() and int(value) > 1:
            raise SettingError(f"this is one of {value} processes ({var}={value}) but not a `distributed` run: each "
                               "would run the whole fleet into the same folder; add `distributed`, or start one "
                               "process")


def run(rs: ResolvedScenario, out: Path, s: RunSettings):
    """Check, set up MPI, load the FMUs (or check the monolithic engine's case), run every phase into the staging
    folder of ``out`` and, once complete, commit it into ``out`` (:mod:`orchestrator.run_folder`); clean up. A
    :class:`~orchestrator.runner.RunOutcome` (exit code 0 when complete; the outputs of an incomplete run are kept
    in ``out``'s staging folder, a previous complete run in ``out`` as it was). Bad input raises before anything
    is instantiated."""
    from .checkpoints import Checkpoints, identity
    from .memory import check_memory
    from .run_folder import RunFolder
    from .runner import run_scenario
    from .weights import load_weights

    check(rs, s)
    _single_process_check(s)
    every = _checkpoint_every(rs, s)
    W_file = load_weights(s.weights, rs.fleet.n, rs.fleet.lattice) if s.weights is not None else None
    dist = distribution(rs) if s.distributed else None
    root = dist is None or dist.root
    folder = RunFolder(Path(out), "scenario", replace=s.replace)
    _collective(dist, folder.check if root else None)
    check_memory(rs, s.engine, dist)
    models = None
    try:
        if s.engine == "monolithic":
            from cdl_fmu.core.jit import first_compile

            if not s.quiet and first_compile(module="closed_loop"):
                print("cdl-cosim: compiling the monolithic engine's closed loop with Numba (once per version, about "
                      "30 s)", file=sys.stderr)
        else:
            models = _load_models(rs, s.fmus, dist, s.quiet or not root)
            if every is not None:
                _check_serialisable(models)
        _collective(dist, folder.acquire if root else None)  # the lock: one run into a folder at a time
        try:
            ident = identity(rs, s.engine, models, dist, s.weights, every=every)
            stage = folder.staging
            checkpoints = Checkpoints(stage, every, ident, dist, enabled=every is not None)
            resumed = None
            if s.resume and root and folder.previous is not None and not folder.staging.exists() and \
                    folder.previous.get("identity") == checkpoints.digest:
                _note(f"cdl-cosim: the run in {out} is complete: nothing to resume")
                from .runner import RunOutcome

                return RunOutcome(folder.previous, 0, "", where=Path(out), previous=True)
            if s.resume:
                resumed = _collective(dist, lambda: checkpoints.load(note=_note), all_ranks=True)
                if resumed is not None and root:
                    _note(_resuming(resumed, checkpoints))
                    note = checkpoints.machine_note()
                    if note:
                        _note(note)
            _collective(dist, (lambda: folder.prepare(resume=resumed is not None)) if root else None)
            if root and folder.replaced and resumed is None and not s.quiet:
                _note(f"cdl-cosim: {folder.staging}: an earlier run that did not complete was there; this run starts "
                      "afresh" + (" (--resume would have continued it)" if folder.had_checkpoints else ""))
            try:
                outcome = run_scenario(rs, stage, engine=s.engine, W_file=W_file, figures=s.figures,
                                       progress=s.progress and root, models=models, dist=dist,
                                       checkpoints=checkpoints, resumed=resumed, identity=checkpoints.digest)
            except BadInput:  # found while the instances were set up: nothing was run, nothing is left
                if root:
                    folder.abandon()
                raise
            outcome.previous = folder.previous is not None
            if outcome.exit_code == 0:
                if dist is not None:
                    dist.comm.barrier()  # every rank's files closed
                _collective(dist, folder.commit if root else None)
                outcome.where = Path(out)
            else:
                outcome.where = stage
            return outcome
        finally:
            if root:
                folder.close()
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


def _note(line: str) -> None:
    print(line, file=sys.stderr)


def _resuming(resumed, checkpoints) -> str:
    where = checkpoints.folder / f"{resumed.seq:06d}"
    if resumed.k < 0:
        return f"cdl-cosim: resuming from the checkpoint before the {resumed.phase} phase ({where})"
    return (f"cdl-cosim: resuming from the checkpoint at t={resumed.meta['t']:g} s of the {resumed.phase} phase "
            f"({where})")


def _collective(dist, fn, all_ranks: bool = False):
    """``fn()`` on this process (rank 0 alone unless ``all_ranks``: pass None elsewhere), a BadInput it raises raised
    on every rank of a distributed run alike (one line from rank 0, exit 2 everywhere); returns its value."""
    error, value = None, None
    try:
        if fn is not None:
            value = fn()
    except BadInput as exc:
        error = exc
    if dist is None:
        if error is not None:
            raise error
        return value
    errors = [e for e in dist.comm.allgather(error) if e is not None]
    if errors:
        raise errors[0]
    return value


def _check_serialisable(models: dict) -> None:
    """Checkpoints need every FMU to serialise its state: one line naming the one that cannot."""
    from .fmi_master.snapshot import unserialisable

    lacking = unserialisable(models.values())
    if lacking:
        raise SettingError(f"{lacking[0]}: cannot serialise its state (its modelDescription has no "
                           "canGetAndSetFMUstate and canSerializeFMUstate), which `simulation.checkpoint_every` "
                           "needs; run it without checkpoints")


@dataclass
class SspSettings:
    """How an SSP archive runs: the stepping algorithm and loop, the step and stop time (None: the archive's), the
    recording interval."""

    stepping: str = "feedthrough"
    loop: str = "compiled"
    step: Optional[float] = None
    t_stop: Optional[float] = None
    output_interval: float = 0.02
    #: "cs", or "me": the archive's FMUs as model exchange, integrated by the master with ``integrator`` ("rk4" at
    #: the step, or "cvode" with ``rtol``, ``atol`` and ``cvode_method``; None: CVODE's defaults)
    interface: str = "cs"
    integrator: str = "rk4"
    rtol: Optional[float] = None
    atol: Optional[float] = None
    cvode_method: Optional[str] = None

    def integrator_options(self) -> dict:
        if self.integrator != "cvode":
            return {}
        given = {"rtol": self.rtol, "atol": self.atol, "method": self.cvode_method}
        return {k: v for k, v in given.items() if v is not None}


def _ssp_run_state(metrics: dict, started: float):
    """An SSP run's record for its checkpoints: its metrics so far and its wall time."""
    import time

    return lambda: {"record": {"metrics": metrics, "done": {},
                               "wall": metrics.get("wall_before", 0.0) + time.perf_counter() - started},
                    "arrays": {}}


def run_ssp(path: Path, out: Path, s: Optional[RunSettings] = None, ssp: Optional[SspSettings] = None):
    """Run an SSP archive through the one pipeline: the output folder checked and locked, the memory checked, the
    archive's FMUs loaded, ``ssp.csv`` (every output but the exchange's) streamed into the staging folder with
    ``metrics.json``, checkpoints where asked for, the folder committed once complete. A
    :class:`~orchestrator.runner.RunOutcome`; bad input raises before anything is instantiated."""
    import time

    from cdl_fmu.files import file_sha256

    from .checkpoints import Checkpoints, identity
    from .fmi_master.errors import RunAborted
    from .memory import check_components
    from .outputs import write_json
    from .run_folder import RunFolder
    from .runner import PhaseCheckpoint, RunOutcome, _Progress, _settle
    from .series import CsvSeries
    from .ssp import SspSystem, run_ssp_phase

    s = s or RunSettings(figures=False)
    ssp = ssp or SspSettings()
    path = Path(path)
    _single_process_check(s)
    if s.distributed:
        raise SettingError("`distributed`: an SSP archive runs in one process (its FMUs are anyone's; a fleet's "
                           "scenario runs distributed)")
    every = s.checkpoint_every
    if every is not None and not (every > 0 and every < float("inf")):
        raise SettingError(f"`simulation.checkpoint_every` {every!r}: a positive number of simulated seconds")
    if ssp.interface != "me" and (ssp.integrator != "rk4" or ssp.rtol is not None or ssp.atol is not None or
                                  ssp.cvode_method is not None):
        raise SettingError("`simulation.integrator`, `simulation.rtol`, `simulation.atol` and "
                           "`simulation.cvode_method` are model exchange's: add `fmus.interface_type` me")
    if ssp.integrator != "cvode" and (ssp.rtol is not None or ssp.atol is not None or ssp.cvode_method is not None):
        raise SettingError("`simulation.rtol`, `simulation.atol` and `simulation.cvode_method` are cvode's: add "
                           "`simulation.integrator` cvode")
    folder = RunFolder(Path(out), "ssp", replace=s.replace)
    folder.check()
    with SspSystem(path, ssp.step, ssp.t_stop, interface=ssp.interface) as system:
        check_components(system.n_components, str(path))
        if every is not None:
            _check_serialisable(system.models)
        folder.acquire()
        try:
            archive = {"sha256": file_sha256(path), "stepping": ssp.stepping, "loop": ssp.loop, "step": system.h,
                       "t_stop": system.T, "output_interval": ssp.output_interval, "interface": ssp.interface,
                       "integrator": ssp.integrator if ssp.interface == "me" else None,
                       "integrator_options": ssp.integrator_options(),
                       # CVODE restarts at every checkpoint's point: there the interval is part of the run
                       "restarts_every": every if ssp.interface == "me" and ssp.integrator == "cvode" else None}
            # the archive's digest covers its FMUs' bytes (extracted into a temporary folder): their GUIDs beside it
            archive["guids"] = {name: m.model_description.guid for name, m in sorted(system.models.items())}
            ident = identity(None, "cosim", None, None, None, kind="ssp", extra={"ssp": archive})
            checkpoints = Checkpoints(folder.staging, every, ident, None, enabled=every is not None)
            if s.resume and folder.previous is not None and not folder.staging.exists() and \
                    folder.previous.get("identity") == checkpoints.digest:
                _note(f"cdl-cosim: the run in {out} is complete: nothing to resume")
                return RunOutcome(folder.previous, 0, "", where=Path(out), previous=True)
            resumed = checkpoints.load(note=_note) if s.resume else None
            if resumed is not None:
                _note(_resuming(resumed, checkpoints))
            stage = folder.prepare(resume=resumed is not None)
            metrics = resumed.run["metrics"] if resumed is not None else {
                "source": str(path), "run": "ssp", "engine": "cosim", "interface": ssp.interface,
                "fmi_versions": system.fmi_versions(),
                "stepping": ssp.integrator if ssp.interface == "me" else ssp.stepping, "loop": ssp.loop,
                "step": system.h,
                "steps": 0, "wall_time_s": 0.0, "complete": False, "reason": "running",
                "identity": checkpoints.digest}
            wall_before = float(resumed.run.get("wall", 0.0)) if resumed is not None else 0.0
            metrics["wall_before"] = wall_before
            started = time.perf_counter()
            sink = CsvSeries(stage / "ssp.csv", system.columns(),
                             resume_at=resumed.meta["writer"] if resumed is not None else None)
            hook = PhaseCheckpoint(checkpoints, 0, "ssp", sink, _ssp_run_state(metrics, started)) \
                if checkpoints.enabled else None
            resume = None
            if resumed is not None:
                from .fmi_master.snapshot import ExecutionState

                resume = (resumed.k, ExecutionState.of(resumed.arrays, "state."))
                sink.rows_written = resumed.meta.get("rows", 0)
            bar = _Progress(system.T, s.progress)
            outcome = RunOutcome(metrics, previous=folder.previous is not None)
            from .runner import StopFlag

            def record(steps, reason=""):
                metrics.pop("wall_before", None)
                if system.work is not None:  # model exchange's integrator and its work
                    metrics["work"] = system.work
                    if system.work.get("integrator") == "cvode":
                        metrics.update(integrator="cvode", cvode_method=system.work["method"],
                                       rtol=system.work["rtol"], atol=system.work["atol"])
                metrics["steps"], metrics["complete"], metrics["reason"] = steps, not reason, reason
                metrics["wall_time_s"] = wall_before + time.perf_counter() - started
                write_json(stage / "metrics.json", metrics)

            try:
                write_json(stage / "metrics.json", {k: v for k, v in metrics.items() if k != "wall_before"})
                with StopFlag() as stop:
                    try:
                        try:
                            steps = run_ssp_phase(system, stepping=ssp.stepping, loop=ssp.loop,
                                                  output_interval=ssp.output_interval, sink=sink, progress=bar,
                                                  stop=stop, checkpoint=hook, resume=resume,
                                                  integrator=ssp.integrator,
                                                  integrator_options=ssp.integrator_options())
                        except BaseException:  # what stopped the run is what is reported
                            _settle(checkpoints)
                            raise
                        checkpoints.wait()  # the last checkpoint written in the background, committed
                    except RunAborted as exc:
                        sink.close()
                        record(int(round(exc.time / system.h)), str(exc))
                        outcome.exit_code, outcome.message = exc.exit_code, str(exc)
                        outcome.where, outcome.resumable = stage, bool(checkpoints.count or resumed is not None)
                        return outcome
                sink.close()
                record(steps)
            except BadInput:  # found while the instances were set up: nothing was run, nothing is left
                sink.discard()
                if resumed is None:
                    folder.abandon()
                raise
            finally:
                bar.close(complete=outcome.exit_code == 0)
            folder.commit()
            outcome.where = Path(out)
            return outcome
        finally:
            folder.close()
