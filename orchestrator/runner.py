"""A whole run: the phases of a scenario on either engine, and everything written to the run's staging folder
(:mod:`orchestrator.run_folder`: ``<out>/incomplete/``, committed into ``<out>`` by the pipeline once complete).

Every output is written as the run goes: each phase's series a block of rows at a time (:mod:`orchestrator.series`),
its metrics and weights when it ends, ``metrics.json`` at the start and after every phase, and checkpoints
(:mod:`orchestrator.checkpoints`) where asked for; the figures at the end, from the series files."""
from __future__ import annotations

import signal
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable, Dict, Optional

import numpy as np

from cdl_fmu.core.metrics import weight_norm1, weight_spread
from cdl_fmu.monolithic import simulate_phase
from cdl_fmu.results import PhaseResult

from .fmi_master.errors import BadInput, RunAborted
from .outputs import write_json, write_toml
from .scenario import ResolvedScenario
from .weights import load_weights, save_weights

__all__ = ["RunOutcome", "run_scenario", "plan_phases", "run_kind", "describe", "StopFlag", "SeriesPlan",
           "FIGURE_VEHICLES", "FIGURE_ROWS", "AGREE_EVERY", "incomplete_message"]


@dataclass
class Phase:
    key: str  # metrics key and CSV stem
    learning: bool
    duration: float
    beta: Optional[float] = None
    weights_from: Optional[str] = None  # key of the learning phase whose W_bar it uses; "zero" for no NN


def plan_phases(rs: ResolvedScenario, have_weights: bool) -> list:
    sim = rs.model.simulation
    phases = []
    if not have_weights and sim.t_learn > 0:
        phases.append(Phase("learning", True, sim.t_learn))
        if rs.model.kind == "ablation":
            phases.append(Phase("learning_noncooperative", True, sim.t_learn, beta=0.0))
    if sim.t_exp > 0:
        src = "learning"
        phases.append(Phase("experience", False, sim.t_exp, weights_from=src))
        if rs.model.kind == "ablation":
            phases.append(Phase("experience_noncooperative", False, sim.t_exp,
                                weights_from="learning_noncooperative"))
            phases.append(Phase("experience_no_nn", False, sim.t_exp, weights_from="zero"))
    return phases


@dataclass
class RunOutcome:
    """What a run gave: its metrics, its exit code (0: complete), the reason it stopped, the phases' results and where
    its files are (``where``: the output folder once committed, else the staging folder that kept them)."""

    metrics: dict
    exit_code: int = 0
    message: str = ""
    phases: Dict[str, PhaseResult] = field(default_factory=dict)
    where: Optional[Path] = None
    #: the output folder held a complete run when this one started (kept, as it was, when this one did not complete)
    previous: bool = False
    #: the run has a checkpoint to resume from
    resumable: bool = False


def incomplete_message(outcome: RunOutcome, out: Path) -> str:
    """The one line of a run that did not complete: why, where its rows are, what was kept, how to continue."""
    where = outcome.where if outcome.where is not None else out
    kept = f"this run's rows so far and metrics.json are in {where}"
    if outcome.previous:
        kept += f"; the previous complete run in {out} is unchanged"
    if outcome.resumable:
        kept += "; --resume continues it from its last checkpoint"
    return f"run incomplete: {outcome.message} ({kept})"


class _Progress:
    """tqdm bar over simulated time with the real-time factor; silent when stderr is not a terminal."""

    def __init__(self, total: float, enabled: bool):
        self.bar = None
        self.offset = 0.0
        self.name = ""
        self.setup_started = time.perf_counter()
        self.start = time.perf_counter()
        self.last = 0.0
        self.first = None  # where this process's run began (a resumed run: at its checkpoint)
        self.total = round(total, 3)
        if enabled:
            from tqdm import tqdm

            self.bar = tqdm(total=self.total, unit="s sim", dynamic_ncols=True, file=sys.stderr,
                            bar_format="{l_bar}{bar}| {n:.1f}/{total:g} s sim [{elapsed}<{remaining}{postfix}]")

    def phase(self, name: str, offset: float):
        self.offset = offset
        self.name = name
        self.setup_started = time.perf_counter()
        if self.bar is not None:
            self._advance(offset)  # the phases before it are done
            self.bar.set_description(name)

    def _advance(self, now: float) -> None:
        if now > self.last:
            self.bar.update(now - self.last)
            self.last = now

    #: a phase's set-up shows its progress once it has taken this long [s]
    SETUP_SHOWN_AFTER = 2.0

    def setup(self, done: int, total: int) -> None:
        """A phase's set-up, ``done`` of ``total`` instances set up and initialised (shown after about 2 s)."""
        if self.bar is None or time.perf_counter() - self.setup_started < self.SETUP_SHOWN_AFTER:
            return
        self.bar.set_description(f"{self.name}: setting up" if done < total else self.name)
        self.bar.set_postfix_str(f"{done}/{total} instances" if done < total else "")

    def __call__(self, t: float):
        if self.bar is None:
            return
        now = self.offset + t
        if self.first is None:
            self.first = now
            self.start = time.perf_counter()
        if now - self.last >= 0.25:
            self._advance(now)
            elapsed = time.perf_counter() - self.start
            self.bar.set_postfix_str(f"RTF {(now - self.first) / elapsed:.2f}" if elapsed > 0 else "")

    def close(self, complete: bool = False):
        """Close the bar, full when the run completed (the last quarter second is shown too)."""
        if self.bar is not None:
            if complete:
                self._advance(self.total)
            self.bar.close()


#: distributed ranks agree on a stop request every this many steps (10 ms at the default step): an
#: all-reduce every step would add a second synchronisation point per step and cost about 10 %
AGREE_EVERY = 10


class StopFlag:
    """SIGINT, SIGTERM and SIGUSR1 turned into a flag (``flag``: the signal's number, 0: none) that the loops look at
    after every communication point, so that a run stops within one step, between FMI calls (an exception raised
    inside an FMU by a signal handler would cross its C code), at a point where it is at rest: a checkpoint can be
    taken there. Calling it raises RunAborted when a signal came (exit 130 for SIGINT, 143 for SIGTERM and
    SIGUSR1, a batch system's warnings). ``agree``: the processes of a distributed run agree on the flag (they stop
    at the same point)."""

    SIGNALS = (signal.SIGINT, signal.SIGTERM, signal.SIGUSR1)

    def __init__(self, agree: Optional[Callable[[int], int]] = None):
        self.flag = np.zeros(1, dtype=np.int64)
        self.agree = agree
        self._old = {}

    @property
    def received(self) -> Optional[int]:
        return int(self.flag[0]) or None

    def __enter__(self):
        for s in self.SIGNALS:
            try:
                self._old[s] = signal.signal(s, self._handler)
            except ValueError:  # not in the main thread
                pass
        return self

    def _handler(self, signum, frame):
        self.flag[0] = signum

    def __exit__(self, *exc):
        for s, h in self._old.items():
            signal.signal(s, h)

    def __call__(self, t: float) -> None:
        if self.received is not None:
            name = signal.Signals(self.received).name
            raise RunAborted(f"interrupted by {name} at t={t:g} s", t,
                             130 if self.received == signal.SIGINT else 143)


def _phase_metrics(rs, phase: Phase, res: PhaseResult) -> dict:
    m = dict(res.metrics)
    if phase.learning:
        m["weight_spread"] = weight_spread(res.W_final)
        n1 = weight_norm1(res.W_final)
        m["weight_norm1_v"] = n1[:, 0].tolist()
        m["weight_norm1_omega"] = n1[:, 1].tolist()
        if phase.beta is not None:
            m["beta"] = phase.beta
    else:
        m = {"assignment": [a + 1 for a in rs.fleet.assignment], "tracking_rms": m["tracking_rms"],
             "estimation_rms": m["estimation_rms"], "observer_rms_v": m["observer_rms_v"],
             "observer_rms_omega": m["observer_rms_omega"]}
    m["complete"] = res.complete
    return m


def _ablation_summary(rs, metrics: dict) -> dict:
    """Ratios averaged over the vehicles that follow another vehicle's reference."""
    others = [i for i, a in enumerate(rs.fleet.assignment) if a != i]
    out = {"vehicles_on_other_references": [i + 1 for i in others]}
    try:
        coop = np.array(metrics["experience"]["tracking_rms"])[others]
        non = np.array(metrics["experience_noncooperative"]["tracking_rms"])[others]
        nonn = np.array(metrics["experience_no_nn"]["tracking_rms"])[others]
    except KeyError:
        return out
    out["no_nn_over_cooperative"] = float(np.mean(nonn / coop))
    out["noncooperative_over_cooperative"] = float(np.mean(non / coop))
    out["mean_tracking_rms"] = {"cooperative": float(coop.mean()), "noncooperative": float(non.mean()),
                                "no_nn": float(nonn.mean())}
    return out


def _phase_inputs(rs: ResolvedScenario, ph: Phase, W_file, W_bars: Dict[str, np.ndarray]):
    """(references, weights) of a phase: the learning references and no weights, or the experience references
    and the weights it reuses (zero for the no-NN ablation, the weights file, or a learning phase's W_bar)."""
    if ph.learning:
        return rs.reference, None
    refs = [rs.experience_reference(i) for i in range(rs.n)]
    if ph.weights_from == "zero":
        return refs, np.zeros((rs.n, rs.fleet.lattice.N, 2))
    return refs, W_file if W_file is not None else W_bars[ph.weights_from]


#: the vehicles a large fleet's figures show
FIGURE_VEHICLES = 16
#: the most rows of a phase a figure draws (a longer series is read every few rows): the figures' memory does not
#: grow with the run (the paper's 20,001 rows are drawn whole)
FIGURE_ROWS = 25_000


class SeriesPlan:
    """How a run writes its phases' series (:mod:`orchestrator.series`) into the staging folder: CSV or Parquet,
    streamed by every process of the run (a distributed CSV series as one part per process, joined when the phase
    ends; a Parquet series as each process's segments)."""

    def __init__(self, rs: ResolvedScenario, stage: Path, engine: str, dist=None):
        from .series import series_format

        self.stage, self.dist = Path(stage), dist
        self.format = series_format(rs.model.simulation.series, rs.n)
        self.sensor = rs.sensor is not None
        self.n = rs.n
        n = rs.n
        self.figure_vehicles = sorted(set(np.linspace(0, n - 1, min(n, FIGURE_VEHICLES)).round().astype(int).tolist()))

    @property
    def rank(self) -> int:
        return 0 if self.dist is None else self.dist.rank

    def path(self, key: str) -> Path:
        """The phase's series in the staging folder."""
        return self.stage / f"{key}.{self.format}"

    def writer(self, key: str, local, position=None):
        """This process's writer of its vehicles ``local`` (0-based) for a phase; ``position`` continues the series
        a checkpoint left (a CSV's bytes, a Parquet series' next segment)."""
        from cdl_fmu.results import series_columns, vehicle_columns

        from .series import CsvSeries, ParquetSeries, csv_part

        local = list(local)
        if self.format == "parquet":
            return ParquetSeries(self.path(key), [v + 1 for v in local], vehicle_columns(self.sensor), rank=self.rank,
                                 segment=position or 0)
        if self.dist is None:
            return CsvSeries(self.path(key), series_columns(self.n, local, sensor=self.sensor), resume_at=position)
        return CsvSeries(csv_part(self.path(key), self.rank), series_columns(self.n, local, sensor=self.sensor),
                         time=self.rank == 0, header=False, resume_at=position)

    def finish(self, key: str, complete: bool = True) -> None:
        """Process 0, once every process has closed its writer: a distributed CSV series' parts joined (and kept
        when the phase did not complete: a resumed run continues them)."""
        if self.format == "csv" and self.dist is not None and self.dist.root:
            from cdl_fmu.results import series_columns

            from .series import csv_part, join_csv_parts

            join_csv_parts(self.path(key), series_columns(self.n, sensor=self.sensor),
                           [csv_part(self.path(key), r) for r in range(self.dist.size)], remove=complete)

    def figure_series(self, key: str) -> dict:
        """The figures' vehicles of a phase, read back from its file (at most FIGURE_ROWS rows)."""
        from .series import read_series

        return read_series(self.path(key)).vehicles_of([v + 1 for v in self.figure_vehicles], max_rows=FIGURE_ROWS)


class PhaseCheckpoint:
    """The checkpoints of one phase in one process, a scenario's phase or an SSP run: at its checkpoint points and
    where a stop request ends it, the series cut and synced, then everything committed with every other process.
    ``run_state``: the run's record at that moment (its finished phases, its metrics so far)."""

    def __init__(self, checkpoints, index: int, key: str, sink, run_state: Callable[[], Optional[dict]]):
        self.checkpoints, self.index, self.key, self.sink, self.run_state = checkpoints, index, key, sink, run_state

    def points(self, K: int, h: float):
        return self.checkpoints.points(K, h)

    def save(self, k: int, h: float, ex, evaluation=None) -> None:
        """A checkpoint at step ``k``: the execution's state and, in a scenario's phase, the evaluation's sums."""
        from .series import WriteFailed

        try:
            sync = self.sink.at_checkpoint()
            arrays = ex.snapshot().arrays("state.")
            meta = {"phase": self.key, "phase_index": self.index, "k": int(k), "t": k * h,
                    "writer": int(self.sink.position()), "rows": int(self.sink.rows_written)}
            if evaluation is not None:
                arrays["eval.sumsq"] = evaluation.evaluator.sumsq
                meta["eval_count"] = int(evaluation.evaluator.count)
            self.checkpoints.commit(meta, arrays, self.run_state(), sync=sync)
        except WriteFailed as exc:  # this one's, or the one before's (written in the background): the run is at k
            raise WriteFailed(str(exc), k * h) from None

    def at_stop(self, stopped: RunAborted, h: float, ex, evaluation=None) -> Optional[str]:
        """Where a stop request (SIGINT, SIGTERM, SIGUSR1) ended the run, at rest: a checkpoint there. Another end
        (a failure) takes none. Why it could not be written (a full disk), or None."""
        if stopped.exit_code not in (130, 143):
            return None
        try:
            self.save(int(round(stopped.time / h)), h, ex, evaluation)
        except RunAborted as failed:
            return str(failed)
        return None


def _resume_point(resumed, index: int):
    """(k, arrays, meta) where phase ``index`` continues (None: it starts from the beginning)."""
    if resumed is None or resumed.phase_index != index or resumed.k < 0:
        return None
    return resumed


def _cosim_phase(rs, models, ph, index, refs, W0, stop, bar, plan: SeriesPlan, checkpoints, resumed, run_state,
                 local=None, remote=None) -> PhaseResult:
    """One phase of this process's vehicles by co-simulation, its series streamed to the plan's writer (closed
    whatever the outcome: an interrupted run keeps every row written)."""
    from .fleet import PhaseResume, run_cosim_phase

    local = list(range(rs.n)) if local is None else list(local)
    at = _resume_point(resumed, index)
    sink = plan.writer(ph.key, local, at.meta["writer"] if at is not None else None)
    hook = PhaseCheckpoint(checkpoints, index, ph.key, sink, run_state) if checkpoints is not None and \
        checkpoints.enabled else None
    resume = None
    if at is not None:
        from .fmi_master.snapshot import ExecutionState

        resume = PhaseResume(at.k, ExecutionState.of(at.arrays, "state."), at.arrays["eval.sumsq"],
                             at.meta["eval_count"])
        sink.rows_written = at.meta.get("rows", 0)
    try:
        res = run_cosim_phase(rs, models, ph.duration, learning=ph.learning, references=refs, W_learned=W0,
                              beta=ph.beta, progress=bar, stop=stop, setup_progress=bar and bar.setup,
                              local=local if remote is not None else None, remote=remote, sink=sink, keep=[],
                              checkpoint=hook, resume=resume)
        if hook is not None:
            try:
                checkpoints.wait()  # the phase's last checkpoint (a stop's) committed before the phase ends
            except RunAborted as exc:
                res.complete = False
                res.reason = f"{res.reason}; {exc}" if res.reason else str(exc)
                if res.aborted is None:
                    res.aborted = exc
        return res
    except BaseException:
        _settle(checkpoints)
        if at is None and sink.rows_written == 0:  # nothing ran (bad input found at set-up): no file
            sink.discard()
            sink = None
        raise
    finally:
        if sink is not None:
            sink.close()


def _settle(checkpoints) -> None:
    """A checkpoint written in the background, finished (on the way out of a failure, which is what is reported)."""
    if checkpoints is not None:
        try:
            checkpoints.wait()
        except Exception:
            pass


def _monolithic_phase(rs, ph, refs, W0, stop, bar, plan: SeriesPlan) -> PhaseResult:
    from cdl_fmu.core.reference import EllipseParams

    sink = plan.writer(ph.key, range(rs.n))
    try:
        return simulate_phase(rs.fleet, ph.duration, [EllipseParams(**r) for r in refs], learning=ph.learning,
                              W0=W0, beta=ph.beta, record_interval=rs.model.simulation.output_interval,
                              progress=bar, stop=stop, sink=sink)
    finally:
        sink.close()


def run_kind(rs: ResolvedScenario, engine: str) -> dict:
    """What runs a scenario, as metrics.json names it: the engine, and for the co-simulation the FMUs' interface
    ("cs", "me"), FMI version, flavour, the stepping algorithm and the loop."""
    if engine != "cosim":
        return {"engine": engine}
    fm, sim = rs.model.fmus, rs.model.simulation
    kind = {"engine": engine, "interface": fm.interface_type, "fmi_version": fm.fmi_version, "flavour": fm.flavour,
            "stepping": "rk4" if fm.interface_type == "me" else sim.stepping, "loop": sim.loop}
    if fm.interface_type == "me":
        kind.update(integrator_kind(sim))
    return kind


def integrator_kind(sim) -> dict:
    """Model exchange's integrator as metrics.json names it: rk4 (its step is the run's), or cvode with its method
    and tolerances."""
    if sim.integrator != "cvode":
        return {"integrator": "rk4"}
    return {"stepping": "cvode", "integrator": "cvode", "cvode_method": sim.cvode_method, "rtol": sim.rtol,
            "atol": sim.atol}


def work_line(w: dict) -> str:
    """CVODE's work in a phase in a few words, from its metrics.json."""
    rhs = w["rhs"] + w.get("rhs_linear_solver", 0)
    line = (f"cvode {w['steps']:,} steps ({w['error_test_failures']:,} rejected by the error test, "
            f"{w['convergence_failures']:,} by the corrector), {rhs:,} right-hand sides, {w['restarts']:,} restarts, "
            f"{w['events']:,} events")
    t = w.get("time_s")
    if t:
        line += (f"; {t['model']:.2f} s in the FMUs' right-hand sides, {t['solver']:.2f} s in CVODE's own work, "
                 f"{t['points']:.2f} s at the {w['points']:,} points visited")
        if w.get("light_points"):
            line += f" ({w['light_points']:,} of them light: the state outputs alone)"
    return line


def describe(m: dict) -> str:
    """A run's kind in a few words, from its metrics.json: "cosim, cs, FMI 2.0, python FMUs, compiled loop"."""
    if m.get("engine") != "cosim" or "interface" not in m:
        return str(m.get("engine"))
    integrator = m["stepping"]
    if m.get("integrator") == "cvode":
        integrator = f"cvode ({m['cvode_method']}, rtol {m['rtol']:g}, atol {m['atol']:g})"
    if m.get("run") == "ssp":
        versions = ", ".join(f"FMI {v}.0" for v in m.get("fmi_versions", [])) or "FMUs"
        return f"cosim, {m['interface']}, {versions}, {integrator}, {m['loop']} loop"
    return (f"cosim, {m['interface']}, FMI {m['fmi_version']}.0, {m['flavour']} FMUs, {integrator}, "
            f"{m['loop']} loop")


class _RunRecord:
    """What a run writes into its staging folder besides the series: the scenario, each phase's metrics and weights,
    and ``metrics.json`` (at the start, after every phase and at the end)."""

    def __init__(self, rs: ResolvedScenario, stage: Path, engine: str, plan: SeriesPlan, resumed=None,
                 identity: Optional[str] = None):
        self.rs, self.stage, self.engine, self.plan = rs, stage, engine, plan
        self.results: Dict[str, PhaseResult] = {}
        self.wall_before = 0.0  # the wall time of the run before the checkpoint it resumed from
        if resumed is not None and resumed.run is not None:
            self.metrics = resumed.run["metrics"]
            self.wall_before = float(resumed.run.get("wall", 0.0))
            for key, d in resumed.done.items():
                self.results[key] = PhaseResult(series=None, W_final=d["W_final"], W_bar=d.get("W_bar"),
                                                metrics=d["metrics"], steps=d["steps"], complete=True,
                                                loop=d.get("loop"))
            return
        write_toml(stage / "scenario.toml", rs.to_toml_dict())
        self.metrics: dict = {"scenario": rs.model.name, "run": "scenario", **run_kind(rs, engine),
                              "step": rs.fleet.step, "steps": 0, "wall_time_s": 0.0, "complete": False,
                              "reason": "running"}
        if identity is not None:  # what --resume compares (orchestrator.checkpoints.identity, its digest)
            self.metrics["identity"] = identity
        write_json(stage / "metrics.json", self.metrics)

    def phase(self, ph: Phase, res: PhaseResult) -> None:
        """A phase's metrics (complete or not); a complete learning phase's weights."""
        self.results[ph.key] = res
        if res.loop is not None:  # the loop that ran (the interpreted one where the compiled one could not)
            self.metrics["loop"] = res.loop
        self.metrics["steps"] += res.steps
        self.metrics[ph.key] = _phase_metrics(self.rs, ph, res)
        if res.work is not None:  # model exchange's integrator and its work
            self.metrics[ph.key]["work"] = res.work
        if ph.learning and res.complete:
            fleet = self.rs.fleet
            name = "weights.npz" if ph.key == "learning" else f"weights_{ph.key.split('_', 1)[1]}.npz"
            save_weights(self.stage / name, res.W_bar, res.W_final, fleet.lattice, fleet.graph, fleet.step,
                         ph.duration, fleet.window, self.engine)

    def state(self, elapsed: float) -> dict:
        """The record as a checkpoint keeps it: the metrics so far and the phases done (their arrays apart)."""
        done, arrays = {}, {}
        for key, r in self.results.items():
            if not r.complete:
                continue
            done[key] = {"metrics": r.metrics, "steps": int(r.steps), "loop": r.loop}
            arrays[f"{key}.W_final"] = r.W_final
            if r.W_bar is not None:
                arrays[f"{key}.W_bar"] = r.W_bar
        return {"record": {"metrics": self.metrics, "done": done, "wall": self.wall_before + elapsed},
                "arrays": arrays}

    def write(self, wall: float) -> None:
        self.metrics["wall_time_s"] = self.wall_before + wall
        write_json(self.stage / "metrics.json", self.metrics)

    def end(self, wall: float, reason: str = "") -> None:
        """metrics.json, whatever the outcome."""
        m = self.metrics
        m["complete"], m["reason"] = not reason, reason
        if self.rs.model.kind == "ablation":
            m["ablation"] = _ablation_summary(self.rs, m)
        self.write(wall)


def run_scenario(rs: ResolvedScenario, stage: Path, *, engine: str = "cosim", weights: Optional[Path] = None,
                 figures: bool = True, progress: bool = False, models=None, dist=None, checkpoints=None,
                 resumed=None, identity: Optional[str] = None, W_file: Optional[np.ndarray] = None) -> RunOutcome:
    """Run every phase, write the outputs into the staging folder ``stage``, return the metrics and the exit code.

    With ``dist`` (an :class:`orchestrator.fmi_master.distributed.Distribution`) every rank runs its vehicles and
    writes its part of each series; rank 0 gathers the weights and metrics and writes the rest. ``checkpoints``
    (:class:`~orchestrator.checkpoints.Checkpoints`) commits checkpoints as the run goes; ``resumed`` (a verified
    checkpoint) continues the run from it. ``W_file``: the weights of ``weights`` already loaded.
    """
    stage = Path(stage)
    if W_file is None and weights is not None:
        W_file = load_weights(weights, rs.fleet.n, rs.fleet.lattice)
    phases = plan_phases(rs, W_file is not None)
    plan = SeriesPlan(rs, stage, engine, dist)
    root = dist is None or dist.root
    record = _RunRecord(rs, stage, engine, plan, resumed, identity) if root else None
    bar = _Progress(sum(p.duration for p in phases), progress and root)
    t_start = time.perf_counter()
    reason, exit_code = "stopped by an unexpected error", 1
    outcome = RunOutcome({} if record is None else record.metrics)

    def run_state():
        return record.state(time.perf_counter() - t_start) if record is not None else None

    try:
        with StopFlag(dist.agree if dist is not None else None) as stop:
            exit_code, reason = _run_phases(rs, phases, W_file, record, engine, models, dist, stop, bar, plan,
                                            checkpoints, resumed, run_state)
    except BadInput as exc:  # found while instances were set up
        if record is None or not record.results:
            reason = None
            raise
        exit_code, reason = 1, f"{_failed_phase(phases, record)} phase: {exc}"
    finally:
        _settle(checkpoints)
        bar.close(complete=exit_code == 0)
        if record is not None and reason is not None:
            try:
                record.end(time.perf_counter() - t_start, reason)
            except OSError as exc:  # the disk that stopped the run cannot take metrics.json either
                from cdl_fmu.files import describe_os_error

                if exit_code == 0:
                    exit_code, reason = 1, f"writing {describe_os_error(exc)}"
    if root and figures and exit_code == 0:
        from .figures import make_figures

        try:
            for key, res in record.results.items():
                res.series = plan.figure_series(key)
            make_figures(rs, record.results, stage / "figures")
        except OSError as exc:
            from cdl_fmu.files import describe_os_error

            exit_code, reason = 1, f"the figures: writing {describe_os_error(exc)}"
            record.end(time.perf_counter() - t_start, reason)
    outcome.metrics = record.metrics if record is not None else {}
    outcome.exit_code, outcome.message = exit_code, reason or ""
    outcome.phases = record.results if record is not None else {}
    outcome.resumable = bool(checkpoints is not None and checkpoints.enabled and checkpoints.count
                             or resumed is not None)
    return outcome


def _failed_phase(phases, record) -> str:
    """The first phase without a result."""
    return next(ph.key for ph in phases if ph.key not in record.results)


def _run_phases(rs, phases, W_file, record, engine, models, dist, stop, bar, plan, checkpoints, resumed,
                run_state):
    """Every phase in turn, each recorded as it ends (a checkpoint after it); returns (exit code, reason): (0, "")
    when all complete."""
    offsets = dict(zip((ph.key for ph in phases), np.cumsum([0.0] + [ph.duration for ph in phases]).tolist()))
    root = dist is None or dist.root
    W_bars: Dict[str, np.ndarray] = {}
    first = 0
    if resumed is not None:
        first = resumed.phase_index
        for ph in phases[:first]:  # done before the checkpoint: their W_bar, from process 0's record
            if ph.learning:
                W = record.results[ph.key].W_bar if root else None
                W_bars[ph.key] = W if dist is None else dist.comm.bcast(W, root=0)
    t_start = time.perf_counter()
    for index, ph in enumerate(phases):
        if index < first:
            continue
        refs, W0 = _phase_inputs(rs, ph, W_file, W_bars)
        bar.phase(ph.key, offsets[ph.key])
        res = _run_phase(rs, ph, index, refs, W0, engine, models, dist, stop, bar, plan, checkpoints, resumed,
                         run_state)
        try:
            plan.finish(ph.key, res.complete)
            if root:
                record.phase(ph, res)
                record.write(time.perf_counter() - t_start)
        except OSError as exc:  # a full or failing disk at the phase's end
            from cdl_fmu.files import describe_os_error

            return 1, f"{ph.key} phase: writing {describe_os_error(exc)}"
        if not res.complete:
            return res.exit_code, f"{ph.key} phase: {res.reason}"
        if ph.learning:
            W_bars[ph.key] = res.W_bar if dist is None else dist.comm.bcast(res.W_bar if root else None, root=0)
        if checkpoints is not None and checkpoints.enabled and index + 1 < len(phases):
            nxt = phases[index + 1]
            try:
                checkpoints.commit({"phase": nxt.key, "phase_index": index + 1, "k": -1, "t": 0.0}, {}, run_state())
            except RunAborted as exc:  # the checkpoint could not be written (a full disk)
                return exc.exit_code, f"{ph.key} phase: {exc}"
    return 0, ""


def _run_phase(rs: ResolvedScenario, ph: Phase, index, refs, W0, engine: str, models, dist, stop, bar,
               plan: SeriesPlan, checkpoints, resumed, run_state) -> PhaseResult:
    """One phase on the chosen engine (rank 0 of a distributed run gets the whole fleet's result, the other ranks
    their own); a phase that stops early comes back incomplete, with what it recorded."""
    if engine == "monolithic":
        return _monolithic_phase(rs, ph, refs, W0, stop, bar, plan)
    if dist is None:
        return _cosim_phase(rs, models, ph, index, refs, W0, stop, bar, plan, checkpoints, resumed, run_state)
    local = _cosim_phase(rs, models, ph, index, refs, W0, stop, bar if dist.root else None, plan, checkpoints,
                         resumed, run_state, local=dist.local, remote=dist)
    if local.exit_code not in (0, 130, 143):  # a failure, not a stop request: the whole job ends (no checkpoint)
        _mark_failed(plan.stage, f"{ph.key} phase: {local.reason}")
        dist.abort(f"{ph.key} phase: {local.reason}")
    full = _gather_result(dist, local)
    return full if dist.root else local


def _mark_failed(stage: Path, reason: str) -> None:
    """A rank that is about to abort the job records why in the run's metrics.json (rank 0, which keeps it, ends
    with the job), as a single process's failure does."""
    import json

    try:
        m = json.loads((stage / "metrics.json").read_text())
        m["complete"], m["reason"] = False, reason
        write_json(stage / "metrics.json", m)
    except (OSError, ValueError):
        pass


def _gather_result(dist, res):
    """The fleet's PhaseResult on rank 0 (None elsewhere), gathered over a Distribution's communicator: the weights
    and metrics of every vehicle (each rank has written its own series)."""
    parts = dist.comm.gather((dist.local, res), root=0)
    if not dist.root:
        return None
    n = dist.n
    W_final = np.zeros((n,) + parts[0][1].W_final.shape[1:])
    W_bar = None if parts[0][1].W_bar is None else np.zeros_like(W_final)
    metrics = {k: np.zeros(n) for k in parts[0][1].metrics}
    for local, p in parts:
        W_final[local] = p.W_final
        if W_bar is not None:
            W_bar[local] = p.W_bar
        for k, v in p.metrics.items():
            metrics[k][local] = v
    metrics = {k: v.tolist() for k, v in metrics.items()}
    return PhaseResult(series=None, W_final=W_final, W_bar=W_bar, metrics=metrics,
                       steps=min(p.steps for _, p in parts), complete=all(p.complete for _, p in parts),
                       loop=parts[0][1].loop,
                       reason="; ".join(dict.fromkeys(p.reason for _, p in parts if p.reason)),
                       aborted=next((p.aborted for _, p in parts if p.aborted is not None), None))

