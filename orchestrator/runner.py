"""A whole run: the phases of a scenario on either engine, and everything written to the output directory."""
from __future__ import annotations

import signal
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Dict, Optional

import numpy as np

from cdl_fmu.core.metrics import weight_norm1, weight_spread
from cdl_fmu.monolithic import simulate_phase
from cdl_fmu.results import PhaseResult

from .fmi_master.errors import BadInput, RunAborted
from .outputs import clear_own_outputs, write_csv, write_json, write_parquet, write_toml
from .scenario import ResolvedScenario
from .weights import load_weights, save_weights

__all__ = ["RunOutcome", "run_scenario", "plan_phases", "run_kind", "describe"]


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
    metrics: dict
    exit_code: int = 0
    message: str = ""
    phases: Dict[str, PhaseResult] = field(default_factory=dict)


class _Progress:
    """tqdm bar over simulated time with the real-time factor; silent when stderr is not a terminal."""

    def __init__(self, total: float, enabled: bool):
        self.bar = None
        self.offset = 0.0
        self.name = ""
        self.setup_started = time.perf_counter()
        self.start = time.perf_counter()
        self.last = 0.0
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
        if now - self.last >= 0.25:
            self._advance(now)
            elapsed = time.perf_counter() - self.start
            self.bar.set_postfix_str(f"RTF {now / elapsed:.2f}" if elapsed > 0 else "")

    def close(self, complete: bool = False):
        """Close the bar, full when the run completed (the last quarter second is shown too)."""
        if self.bar is not None:
            if complete:
                self._advance(self.total)
            self.bar.close()


class StopFlag:
    """SIGINT/SIGTERM turned into a flag that the engines check once per step, so a run stops
    within one step, between FMI calls (an exception raised inside a PythonFMU slave by a
    signal handler would cross its C++ wrapper)."""

    def __init__(self):
        self.received: Optional[int] = None
        self._old = {}

    def __enter__(self):
        for s in (signal.SIGINT, signal.SIGTERM):
            try:
                self._old[s] = signal.signal(s, self._handler)
            except ValueError:  # not in the main thread
                pass
        return self

    def _handler(self, signum, frame):
        self.received = signum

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


#: the vehicles a large fleet's figures show (and whose series a Parquet run keeps in memory for them)
FIGURE_VEHICLES = 16


class SeriesPlan:
    """How a run records its phases' series (:mod:`orchestrator.series`): as CSV, written from memory at a phase's
    end, or as Parquet, streamed into ``<phase>.parquet`` by every process of the run (one file, or one per rank in
    a folder), with only the figures' vehicles kept in memory."""

    def __init__(self, rs: ResolvedScenario, out_dir: Path, engine: str, dist=None):
        from .series import series_format

        self.out_dir, self.dist = Path(out_dir), dist
        self.format = series_format(rs.model.simulation.series, rs.n)
        self.stream = self.format == "parquet" and engine == "cosim"
        self.sensor = rs.sensor is not None
        n = rs.n
        self.figure_vehicles = sorted(set(np.linspace(0, n - 1, min(n, FIGURE_VEHICLES)).round().astype(int).tolist()))

    def keep(self, local) -> Optional[list]:
        """The vehicles of ``local`` (0-based, this process's) whose series are kept in memory (None: all)."""
        if not self.stream:
            return None
        figures = set(self.figure_vehicles)
        return [v for v in local if v in figures]

    def sink(self, key: str, local):
        """The Parquet writer of this process's vehicles ``local`` for a phase (None: the series is written from
        memory)."""
        if not self.stream:
            return None
        from cdl_fmu.results import vehicle_columns

        from .series import ParquetSeries

        path = self.out_dir / f"{key}.parquet"
        if self.dist is not None:  # a dataset: one file per rank
            path = path / f"part-{self.dist.rank:05d}.parquet"
        return ParquetSeries(path, [v + 1 for v in local], vehicle_columns(self.sensor))


def _cosim_phase(rs, models, ph, refs, W0, check, bar, plan: SeriesPlan, local=None, remote=None) -> PhaseResult:
    """One phase of this process's vehicles by co-simulation, its series streamed to the plan's writer (closed
    whatever the outcome: an interrupted run keeps every row written)."""
    from .fleet import run_cosim_phase

    local = list(range(rs.n)) if local is None else list(local)
    sink = plan.sink(ph.key, local)
    try:
        return run_cosim_phase(rs, models, ph.duration, learning=ph.learning, references=refs, W_learned=W0,
                               beta=ph.beta, progress=bar, stop=check, setup_progress=bar and bar.setup,
                               local=local if remote is not None else None, remote=remote, sink=sink,
                               keep=plan.keep(local))
    except BaseException:
        if sink is not None:  # nothing ran (bad input found at set-up): no file
            sink.discard()
            sink = None
        raise
    finally:
        if sink is not None:
            sink.close()


def _run_phase(rs: ResolvedScenario, ph: Phase, refs, W0, engine: str, models, dist, check, bar,
               plan: SeriesPlan) -> PhaseResult:
    """One phase on the chosen engine (rank 0 of a distributed run gets the whole fleet's result); a phase that
    stops early comes back incomplete, with what it recorded."""
    if engine == "monolithic":
        from cdl_fmu.core.reference import EllipseParams

        return simulate_phase(rs.fleet, ph.duration, [EllipseParams(**r) for r in refs], learning=ph.learning,
                              W0=W0, beta=ph.beta, record_interval=rs.model.simulation.output_interval,
                              progress=bar, stop=check)
    if dist is not None:
        return _distributed_phase(rs, models, ph, refs, W0, dist, check, bar, plan)
    return _cosim_phase(rs, models, ph, refs, W0, check, bar, plan)


def run_kind(rs: ResolvedScenario, engine: str) -> dict:
    """What runs a scenario, as metrics.json names it: the engine, and for the co-simulation the FMUs' interface
    ("cs", "me"), FMI version, flavour, the stepping algorithm and the loop."""
    if engine != "cosim":
        return {"engine": engine}
    fm, sim = rs.model.fmus, rs.model.simulation
    return {"engine": engine, "interface": fm.interface_type, "fmi_version": fm.fmi_version, "flavour": fm.flavour,
            "stepping": "rk4" if fm.interface_type == "me" else sim.stepping, "loop": sim.loop}


def describe(m: dict) -> str:
    """A run's kind in a few words, from its metrics.json: "cosim, cs, FMI 2.0, python FMUs, compiled loop"."""
    if m.get("engine") != "cosim" or "interface" not in m:
        return str(m.get("engine"))
    return (f"cosim, {m['interface']}, FMI {m['fmi_version']}.0, {m['flavour']} FMUs, {m['stepping']}, "
            f"{m['loop']} loop")


class _RunRecord:
    """What a run writes into its output folder: the scenario, each phase's series, metrics and weights, and
    ``metrics.json``. The folder is (re)made only once every input has been checked; a previous run's files
    are replaced, never a user's."""

    def __init__(self, rs: ResolvedScenario, out_dir: Path, engine: str, plan: SeriesPlan):
        self.rs, self.out_dir, self.engine, self.plan = rs, out_dir, engine, plan
        self.created = not out_dir.exists()
        if not self.created:
            clear_own_outputs(out_dir)
        out_dir.mkdir(parents=True, exist_ok=True)
        write_toml(out_dir / "scenario.toml", rs.to_toml_dict())
        self.metrics: dict = {"scenario": rs.model.name, **run_kind(rs, engine), "step": rs.fleet.step, "steps": 0,
                              "wall_time_s": 0.0, "complete": False, "reason": "running"}
        self.results: Dict[str, PhaseResult] = {}

    def phase(self, ph: Phase, res: PhaseResult) -> None:
        """A phase's series and metrics (complete or not); a complete learning phase's weights."""
        self.results[ph.key] = res
        if res.loop is not None:  # the loop that ran (the interpreted one where the compiled one could not)
            self.metrics["loop"] = res.loop
        self.metrics["steps"] += res.steps
        self.metrics[ph.key] = _phase_metrics(self.rs, ph, res)
        if self.plan.format == "csv":
            write_csv(self.out_dir / f"{ph.key}.csv", res.series, rows=res.csv_rows)
        elif not self.plan.stream:  # the monolithic engine's Parquet series, from memory
            write_parquet(self.out_dir / f"{ph.key}.parquet", res.series, self.rs.n, self.plan.sensor)
        if ph.learning and res.complete:
            fleet = self.rs.fleet
            name = "weights.npz" if ph.key == "learning" else f"weights_{ph.key.split('_', 1)[1]}.npz"
            save_weights(self.out_dir / name, res.W_bar, res.W_final, fleet.lattice, fleet.graph, fleet.step,
                         ph.duration, fleet.window, self.engine)

    def end(self, wall: float, reason: str = "") -> None:
        """metrics.json, whatever the outcome."""
        m = self.metrics
        m["complete"], m["reason"] = not reason, reason
        m["wall_time_s"] = wall
        if self.rs.model.kind == "ablation":
            m["ablation"] = _ablation_summary(self.rs, m)
        write_json(self.out_dir / "metrics.json", m)

    def discard(self) -> None:
        """Nothing was run: leave nothing behind."""
        clear_own_outputs(self.out_dir)
        if self.created:
            try:
                self.out_dir.rmdir()
            except OSError:
                pass


def run_scenario(rs: ResolvedScenario, out_dir: Path, *, engine: str = "cosim", weights: Optional[Path] = None,
                 figures: bool = True, progress: bool = False, models=None, dist=None) -> RunOutcome:
    """Run every phase, write the outputs into out_dir, return the metrics and the exit code.

    With ``dist`` (an :class:`orchestrator.fmi_master.distributed.Distribution`) every rank runs its vehicles
    and rank 0 gathers and writes; the other ranks write nothing.
    """
    W_file = load_weights(weights, rs.fleet.n, rs.fleet.lattice) if weights is not None else None
    phases = plan_phases(rs, W_file is not None)
    if dist is not None and not dist.root:
        return _run_worker(rs, phases, W_file, models, dist, SeriesPlan(rs, out_dir, engine, dist))
    plan = SeriesPlan(rs, out_dir, engine, dist)
    record = _RunRecord(rs, Path(out_dir), engine, plan)
    bar = _Progress(sum(p.duration for p in phases), progress)
    t_start = time.perf_counter()
    reason, exit_code = "stopped by an unexpected error", 1
    try:
        with StopFlag() as stop:
            exit_code, reason = _run_phases(rs, phases, W_file, record, engine, models, dist, stop, bar, plan)
    except BadInput as exc:  # found while instances were set up
        if not record.results:  # nothing was run: exit 2, one line
            reason = None
            record.discard()
            raise
        exit_code, reason = 1, f"{_failed_phase(phases, record)} phase: {exc}"
    finally:
        bar.close(complete=exit_code == 0)
        if reason is not None:
            record.end(time.perf_counter() - t_start, reason)
    if figures and record.results:
        from .figures import make_figures

        make_figures(rs, record.results, record.out_dir / "figures")
    return RunOutcome(record.metrics, exit_code, reason, record.results)


def _failed_phase(phases, record) -> str:
    """The first phase without a result."""
    return next(ph.key for ph in phases if ph.key not in record.results)


def _phase_sequence(rs, phases, W_file, run, shared_W_bar):
    """The phases in turn, each from the W_bar of the learning phases before it: ``run(ph, refs, W0)`` gives a
    phase's result, ``shared_W_bar(res)`` the W_bar every process goes on with. Returns the first phase that did
    not complete and its result, or (None, None)."""
    W_bars: Dict[str, np.ndarray] = {}
    for ph in phases:
        refs, W0 = _phase_inputs(rs, ph, W_file, W_bars)
        res = run(ph, refs, W0)
        if not res.complete:
            return ph, res
        if ph.learning:
            W_bars[ph.key] = shared_W_bar(res)
    return None, None


def _run_phases(rs, phases, W_file, record: _RunRecord, engine, models, dist, stop, bar, plan):
    """Every phase in turn, each recorded as it ends; returns (exit code, reason): (0, "") when all complete."""
    check = stop if dist is None else AgreedStop(stop, dist)
    offsets = dict(zip((ph.key for ph in phases), np.cumsum([0.0] + [ph.duration for ph in phases]).tolist()))

    def run(ph, refs, W0):
        bar.phase(ph.key, offsets[ph.key])
        res = _run_phase(rs, ph, refs, W0, engine, models, dist, check, bar, plan)
        record.phase(ph, res)
        return res

    def shared(res):
        return res.W_bar if dist is None else dist.comm.bcast(res.W_bar, root=0)

    ph, res = _phase_sequence(rs, phases, W_file, run, shared)
    return (0, "") if ph is None else (res.exit_code, f"{ph.key} phase: {res.reason}")


#: distributed ranks agree on a stop request every this many steps (10 ms at the default step): an
#: all-reduce every step would add a second synchronisation point per step and cost about 10 %
AGREE_EVERY = 10


class AgreedStop:
    """A stop check all ranks agree on every AGREE_EVERY steps (the interpreted loop checks every point, the compiled
    one every block of ``points``), so they stop at the same step."""

    def __init__(self, flag: StopFlag, dist):
        self.flag, self.dist, self.calls = flag, dist, 0

    def __call__(self, t: float, points: int = 1) -> None:
        self.calls += points
        if self.calls < AGREE_EVERY:
            return
        self.calls = 0
        sig = self.dist.agree(self.flag.received or 0)
        if sig:
            self.flag.received = sig
            self.flag(t)


def _distributed_phase(rs, models, ph, refs, W0, dist, check, bar, plan):
    """This rank's vehicles of one phase; the whole fleet's result on rank 0, this rank's own elsewhere.
    A failure (not a stop request) on any rank aborts the job with that rank's message."""
    local = _cosim_phase(rs, models, ph, refs, W0, check, bar, plan, local=dist.local, remote=dist)
    if local.exit_code not in (0, 130, 143):
        dist.abort(f"{ph.key} phase: {local.reason}")
    full = _gather_result(dist, local, csv=plan.format == "csv")
    return full if dist.root else local


def _run_worker(rs, phases, W_file, models, dist, plan) -> RunOutcome:
    """A rank other than 0: the same phases on its vehicles, nothing written."""
    check_flag = StopFlag()
    check = AgreedStop(check_flag, dist)
    with check_flag:
        ph, local = _phase_sequence(rs, phases, W_file,
                                    lambda ph, refs, W0: _distributed_phase(rs, models, ph, refs, W0, dist, check, None,
                                                                            plan),
                                    lambda res: dist.comm.bcast(None, root=0))
    if ph is not None:  # a stop request, agreed by every rank (a failure aborted the job)
        return RunOutcome({}, local.exit_code, local.reason)
    return RunOutcome({}, 0, "")


def _gather_result(dist, res, csv: bool = True):
    """The fleet's PhaseResult on rank 0 (None elsewhere), gathered over a Distribution's communicator: the weights
    and metrics of every vehicle, and the series each rank kept (every vehicle's for a CSV series, the figures' for a
    Parquet one, which every rank has written itself). For a CSV series each rank also formats its own vehicles'
    columns as CSV rows before the gathering, all ranks at once (the columns of a vehicle block are consecutive in
    the file): rank 0 then only joins them."""
    from cdl_fmu.results import series_columns

    from .outputs import csv_rows
    from .series import vehicles_in

    sensor = any(c.startswith("sensor_") for c in res.series)
    text = csv_rows([res.series[c] for c in series_columns(dist.n, dist.local, sensor=sensor)]) if csv else None
    parts = dist.comm.gather((dist.local, res, text), root=0)
    if not dist.root:
        return None
    n = dist.n
    series = {"time": parts[0][1].series["time"]}
    kept = sorted({g - 1 for _, p, _ in parts for g in vehicles_in(p.series)})
    for g in kept:
        for c in series_columns(n, [g], sensor=sensor):
            series[c] = parts[int(dist.owner[g])][1].series[c]
    W_final = np.zeros((n,) + parts[0][1].W_final.shape[1:])
    W_bar = None if parts[0][1].W_bar is None else np.zeros_like(W_final)
    metrics = {k: np.zeros(n) for k in parts[0][1].metrics}
    for local, p, _ in parts:
        W_final[local] = p.W_final
        if W_bar is not None:
            W_bar[local] = p.W_bar
        for k, v in p.metrics.items():
            metrics[k][local] = v
    metrics = {k: v.tolist() for k, v in metrics.items()}
    rows = None
    if csv:
        texts = [p[2] for p in parts]  # in rank order, which is vehicle order
        rows = [",".join(r) for r in zip(*texts)] if all(len(t) == len(series["time"]) for t in texts) else None
    return PhaseResult(series=series, W_final=W_final, W_bar=W_bar, metrics=metrics, csv_rows=rows,
                       steps=min(p.steps for _, p, _ in parts), complete=all(p.complete for _, p, _ in parts),
                       loop=parts[0][1].loop,
                       reason="; ".join(dict.fromkeys(p.reason for _, p, _ in parts if p.reason)),
                       aborted=next((p.aborted for _, p, _ in parts if p.aborted is not None), None))
