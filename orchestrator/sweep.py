"""``cdl-cosim sweep``: a grid of scenario variants, each point a separate ``cdl-cosim run`` process.

    cdl-cosim sweep SCENARIO --set observer.eps=0.005,0.01 --set simulation.step=linspace(0.001,0.002,3)
                    [--jobs N] [--out DIR] [--metric NAME] [--distributed]

* ``--set KEY=VALUES``: ``KEY`` is ``plant.<p>``, ``observer.<p>``, ``controller.<p>`` (a parameter of
  that FMU, set for every vehicle) or ``simulation.<s>`` (step, t_learn, t_exp, wbar_window,
  output_interval). ``VALUES`` is a comma list, ``linspace(a,b,n)`` or ``logspace(a,b,n)`` (10^a to
  10^b). Every combination is a point. Every point's scenario is built and checked before anything
  runs: a bad name, value or range is exit 2 with one line.
* Points run ``--jobs`` at a time (default: the cores), each in ``DIR/p<k>/`` with its input
  ``sweep_point.toml`` and the run's outputs. A point whose folder already holds a complete run of
  the same input is not run again, so repeating an interrupted command runs only what is missing.
* ``DIR/sweep.csv``: a row per point (``point``, the values set, then the headline metrics of both
  phases); ``DIR/sweep_<metric>.png``: the metric against the first swept value, one line per value
  of the second, and a heat map over the first two.
* SIGINT (or SIGTERM): running points are stopped (they keep what they recorded, as any run does),
  finished points are kept and written to ``sweep.csv``; exit 130 (143).
* ``--distributed`` (under ``mpiexec -n P``): rank r runs the points k with k mod P = r; rank 0
  writes ``sweep.csv`` and the figures, the same rows as a local sweep.
"""
from __future__ import annotations

import csv
import itertools
import json
import os
import re
import signal
import subprocess
import sys
import threading
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass
from pathlib import Path
from typing import Dict, List, Optional, Sequence, Tuple

import numpy as np

from cdl_fmu.slaves.interface import SENSOR_INTEGERS

from . import checks
from .fmi_master.errors import BadInput
from .outputs import read_metrics
from .scenario import MASTER_OWNED, PARAMETERS, SENSOR_KEYS, ResolvedScenario, parse

__all__ = ["SweepError", "parse_set", "plan_sweep", "run_sweep", "METRICS"]

SIMULATION_KEYS = ("step", "t_learn", "t_exp", "wbar_window", "output_interval")
#: the headline metrics of a point, as sweep.csv columns: (column, phase, metric, reduction over vehicles)
METRICS = (("learning_tracking_rms_max", "learning", "tracking_rms", max),
           ("learning_tracking_rms_mean", "learning", "tracking_rms", np.mean),
           ("learning_weight_spread", "learning", "weight_spread", None),
           ("learning_observer_rms_v_max", "learning", "observer_rms_v", max),
           ("learning_observer_rms_omega_max", "learning", "observer_rms_omega", max),
           ("experience_tracking_rms_max", "experience", "tracking_rms", max),
           ("experience_tracking_rms_mean", "experience", "tracking_rms", np.mean))
POINT_FILE = "sweep_point.toml"


class SweepError(BadInput):
    """A bad --set name, value or range, or a sweep that cannot run (exit 2)."""


_RANGE = re.compile(r"^(linspace|logspace)\(\s*([^,]+),\s*([^,]+),\s*([^,)]+)\)$")


def _number(text: str, spec: str, check=checks.finite):
    """A value of ``--set`` (text) by the shared check (:mod:`orchestrator.checks`) of its key."""
    try:
        return checks.from_text(check, text)
    except checks.BadValue as exc:
        raise SweepError(f"--set {spec}: {exc}") from None


def check_key(key: str, where: str) -> None:
    """That a key names what a sweep (or the API's Scenario.set) may change; SweepError naming ``where`` if not."""
    group, _, name = key.partition(".")
    if group == "sensor":
        if name not in SENSOR_KEYS:
            raise SweepError(f"{where}: the sensor has no '{name}' (one of: {', '.join(SENSOR_KEYS)})")
    elif group == "simulation":
        if name not in SIMULATION_KEYS:
            raise SweepError(f"{where}: simulation has no '{name}' to sweep (one of: {', '.join(SIMULATION_KEYS)})")
    elif group in PARAMETERS:
        if name in MASTER_OWNED:
            raise SweepError(f"{where}: {group}.{name} is set by the master (from the graph and the phases)")
        if name not in PARAMETERS[group]:
            raise SweepError(f"{where}: {group} has no parameter '{name}' "
                             f"(e.g. {', '.join(list(PARAMETERS[group])[:6])}, ...)")
    else:
        raise SweepError(f"{where}: '{group}' is not one of simulation, sensor, {', '.join(PARAMETERS)}")


def parse_set(spec: str) -> Tuple[str, List[float]]:
    """``KEY=VALUES`` -> (KEY, values, as floats); checks the key's name, the values' syntax and each value's domain
    (:func:`orchestrator.checks.key_check`: the flags' and the API's checks)."""
    key, eq, values = spec.partition("=")
    key, values = key.strip(), values.strip()
    if not eq or not key or not values:
        raise SweepError(f"--set {spec}: expected KEY=VALUES, e.g. observer.eps=0.005,0.01")
    check_key(key, f"--set {spec}")
    m = _RANGE.match(values)
    if m:
        kind, a, b, n = m.groups()
        a, b, nf = _number(a, spec), _number(b, spec), _number(n, spec)
        if nf != int(nf) or nf < 1:
            raise SweepError(f"--set {spec}: the number of values must be a whole number >= 1 (got {n.strip()})")
        vals = (np.linspace if kind == "linspace" else np.logspace)(a, b, int(nf)).tolist()
        vals = [float(_number(f"{v!r}", spec, checks.key_check(key))) for v in vals]
    elif "(" in values:
        raise SweepError(f"--set {spec}: unknown range '{values}' (use a,b,c or linspace(a,b,n) or logspace(a,b,n))")
    else:
        vals = [float(_number(v, spec, checks.key_check(key))) for v in values.split(",")]
    if len(set(vals)) != len(vals):
        raise SweepError(f"--set {spec}: a value is repeated")
    return key, vals


@dataclass
class Point:
    index: int
    values: Dict[str, float]  # KEY -> value
    data: dict  # the point's resolved scenario, as TOML data

    @property
    def folder(self) -> str:
        return f"p{self.index:03d}"


def apply_values(base: dict, values: Dict[str, object]) -> dict:
    """A scenario's TOML data with keys (:func:`check_key`) set: a parameter for every vehicle, a sensor setting
    for every vehicle's sensor (enabling it), a simulation setting."""
    d = json.loads(json.dumps(base))  # a deep copy of plain data
    for key, v in values.items():
        group, _, name = key.partition(".")
        if group == "simulation":
            d["simulation"][name] = v
        elif group == "sensor":  # sets (and so enables) the sensor of every vehicle
            names = [f"noise_std_{c}" for c in ("x", "y", "theta")] if name == "noise_std" else [name]
            value = int(v) if name in SENSOR_INTEGERS else v
            for table in [d.setdefault("sensor", {})] + [veh["sensor"] for veh in d["vehicles"] if "sensor" in veh]:
                for q in names:
                    table[q] = value
        else:  # the fleet-wide value, and every vehicle's own where it has one
            d["parameters"][group][name] = v
            for veh in d["vehicles"]:
                own = veh.get("parameters", {}).get(group, {})
                if name in own:
                    own[name] = v
    return d


def plan_sweep(rs: ResolvedScenario, sets: Sequence[str]) -> Tuple[List[str], List[Point]]:
    """The keys and every point of the grid, each point's scenario built and checked (SweepError or a
    ScenarioError naming the point, before anything runs)."""
    if not sets:
        raise SweepError("give at least one --set KEY=VALUES")
    parsed = [parse_set(s) for s in sets]
    keys = [k for k, _ in parsed]
    if len(set(keys)) != len(keys):
        raise SweepError(f"--set: '{next(k for k in keys if keys.count(k) > 1)}' is given twice")
    base = rs.to_toml_dict()
    points = []
    for index, combo in enumerate(itertools.product(*(v for _, v in parsed))):
        values = dict(zip(keys, combo))
        data = apply_values(base, values)
        label = ", ".join(f"{k}={v:g}" for k, v in values.items())
        parse(json.loads(json.dumps(data)), f"{rs.model.name} sweep point {index} ({label})", rs.base_dir)
        points.append(Point(index, values, data))
    return keys, points


def _toml_text(data: dict) -> str:
    import tomli_w

    return tomli_w.dumps(data)


def _complete(folder: Path, text: str) -> bool:
    """The folder holds a complete run of exactly this input."""
    try:
        return (folder / POINT_FILE).read_text() == text and read_metrics(folder).get("complete") is True
    except (OSError, BadInput):
        return False


def _row(point: Point, keys: List[str], folder: Path) -> dict:
    row = {"point": point.index, **{k: point.values[k] for k in keys}}
    from .run_folder import STAGING

    try:  # the point's last attempt: an incomplete run's staging folder, else the run committed in the folder
        m = read_metrics(folder / STAGING) if (folder / STAGING / "metrics.json").exists() else read_metrics(folder)
    except BadInput:  # the point failed before writing its metrics: an empty row, marked incomplete
        m = {}
    for col, phase, metric, reduce in METRICS:
        value = m.get(phase, {}).get(metric)
        row[col] = float(value if reduce is None or value is None else reduce(value)) if value is not None else ""
    row["complete"] = bool(m.get("complete"))
    return row


#: the variables by which MPI launchers (Open MPI, MPICH's Hydra, PMIx, SLURM's PMI) tell a process it is one rank
#: of several: a point is one process of its own, even when the sweep's ranks run under mpiexec
_MPI_PREFIXES = ("OMPI_", "PMI_", "PMIX_", "HYDI_", "HYDRA_", "MPI_LOCAL")


def _point_env() -> dict:
    return {k: v for k, v in os.environ.items() if not k.startswith(_MPI_PREFIXES)}


class _Runner:
    """Runs points as ``cdl-cosim run`` processes, ``jobs`` at a time; stoppable from the main thread."""

    def __init__(self, out: Path, jobs: int, progress: bool, total: int, checkpoint_every: Optional[float] = None):
        self.out, self.jobs = out, max(1, jobs)
        #: each point checkpoints every this many simulated seconds, and continues from its last checkpoint
        self.checkpoint = [] if checkpoint_every is None else ["--checkpoint-every", repr(float(checkpoint_every)),
                                                                "--resume"]
        self.procs: Dict[int, subprocess.Popen] = {}
        self.lock = threading.Lock()
        self.stopping = False
        from tqdm import tqdm

        self.bar = tqdm(total=total, unit="point", desc="sweep", disable=not progress, file=sys.stderr)

    def one(self, point: Point) -> int:
        folder = self.out / point.folder
        with self.lock:
            if self.stopping:
                return -1
            folder.mkdir(parents=True, exist_ok=True)
            (folder / POINT_FILE).write_text(_toml_text(point.data))
            p = subprocess.Popen([sys.executable, "-m", "orchestrator", "run", str(folder / POINT_FILE), "--out",
                                  str(folder), "--quiet", "--no-figures", *self.checkpoint], stdout=subprocess.DEVNULL,
                                 stderr=open(folder / "run.log", "a" if self.checkpoint else "w"), env=_point_env())
            self.procs[point.index] = p
        code = p.wait()
        with self.lock:
            self.procs.pop(point.index, None)
        self.bar.update(1)
        return code

    def stop(self, sig: int) -> None:
        with self.lock:
            self.stopping = True
            for p in self.procs.values():
                p.send_signal(sig)  # the run stops within a step and keeps what it recorded
        for p in list(self.procs.values()):
            p.wait()


def run_sweep(rs: ResolvedScenario, sets: Sequence[str], out: Path, *, jobs: Optional[int] = None,
              metric: str = "learning_tracking_rms_max", progress: bool = False, dist=None,
              checkpoint_every: Optional[float] = None) -> int:
    """Plan, run the missing points, write sweep.csv and the figures; returns the exit code. With
    ``checkpoint_every`` each point checkpoints as it runs, and a point a stopped sweep left incomplete continues
    from its last checkpoint when the sweep is run again."""
    keys, points = plan_sweep(rs, sets)
    cols = [c for c, *_ in METRICS]
    if metric not in cols:
        raise SweepError(f"--metric {metric}: not one of {', '.join(cols)}")
    out = Path(out)
    rank, size = (dist.Get_rank(), dist.Get_size()) if dist is not None else (0, 1)
    mine = [p for p in points if p.index % size == rank]
    todo = [p for p in mine if not _complete(out / p.folder, _toml_text(p.data))]
    out.mkdir(parents=True, exist_ok=True)
    runner = _Runner(out, jobs or os.cpu_count() or 1, progress and rank == 0, len(todo), checkpoint_every)
    code = 0
    stop_sig = {}

    def on_signal(sig, frame):
        stop_sig["sig"] = sig
        raise KeyboardInterrupt

    old = {s: signal.signal(s, on_signal) for s in (signal.SIGINT, signal.SIGTERM, signal.SIGUSR1)}
    try:
        with ThreadPoolExecutor(runner.jobs) as pool:
            futures = [pool.submit(runner.one, p) for p in todo]
            try:
                for f in futures:
                    f.result()
            except KeyboardInterrupt:
                runner.stop(stop_sig.get("sig", signal.SIGINT))
                code = 130 if stop_sig.get("sig", signal.SIGINT) == signal.SIGINT else 143
    finally:
        for s, h in old.items():
            signal.signal(s, h)
        runner.bar.close()
    rows = [_row(p, keys, out / p.folder) for p in mine]
    if dist is not None:
        gathered = dist.gather(rows, root=0)
        code = max(dist.allgather(code))
        if rank != 0:
            return code
        rows = sorted((r for part in gathered for r in part), key=lambda r: r["point"])
    _write_csv(out / "sweep.csv", keys, rows)
    _figures(out, keys, rows, metric)
    failed = [r["point"] for r in rows if not r["complete"]]
    if failed and code == 0:
        print(f"cdl-cosim: sweep: {len(failed)} point(s) did not complete: "
              + ", ".join(f"p{i:03d}" for i in failed[:8]) + f" (see their run.log and metrics.json in {out})",
              file=sys.stderr)
        code = 1
    return code


def _write_csv(path: Path, keys: List[str], rows: List[dict]) -> None:
    from .outputs import atomic_path

    cols = ["point", *keys, *(c for c, *_ in METRICS), "complete"]
    with atomic_path(path) as tmp:
        with open(tmp, "w", newline="") as f:
            w = csv.writer(f)
            w.writerow(cols)
            for r in rows:
                w.writerow([repr(r[c]) if isinstance(r[c], float) else r[c] for c in cols])


def _figures(out: Path, keys: List[str], rows: List[dict], metric: str) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    done = [r for r in rows if r["complete"] and r[metric] != ""]
    keys = [k for k in keys if len({r[k] for r in rows}) > 1]  # the swept ones, not the settings held fixed
    if not done or not keys:
        return
    x = keys[0]
    xs = sorted({r[x] for r in done})
    groups = sorted({r[keys[1]] for r in done}) if len(keys) > 1 else [None]
    ncols = 2 if len(keys) > 1 else 1
    fig, axes = plt.subplots(1, ncols, figsize=(5.5 * ncols, 4.2), squeeze=False)
    ax = axes[0, 0]
    for g in groups:
        pts = sorted((r[x], r[metric]) for r in done if g is None or r[keys[1]] == g)
        ax.plot([p[0] for p in pts], [p[1] for p in pts], "o-", label=None if g is None else f"{keys[1]} = {g:g}")
    if min(xs) > 0 and max(xs) / min(xs) >= 10:
        from matplotlib.ticker import NullFormatter

        ax.set_xscale("log")
        ax.xaxis.set_minor_formatter(NullFormatter())
    ax.set_xticks(xs, [f"{v:g}" for v in xs])
    ys_all = [r[metric] for r in done]
    if min(ys_all) > 0 and max(ys_all) / min(ys_all) > 20:
        ax.set_yscale("log")  # the minimum is what matters
    ax.set_xlabel(x)
    ax.set_ylabel(metric)
    ax.grid(True, alpha=0.3)
    if groups != [None]:
        ax.legend(fontsize=8)
    if len(keys) > 1:
        ys = groups
        grid = np.full((len(ys), len(xs)), np.nan)
        for r in done:
            grid[ys.index(r[keys[1]]), xs.index(r[x])] = r[metric]
        ax2 = axes[0, 1]
        from matplotlib.colors import LogNorm

        log = min(ys_all) > 0 and max(ys_all) / min(ys_all) > 20
        im = ax2.imshow(grid, origin="lower", aspect="auto", cmap="viridis", norm=LogNorm() if log else None)
        ax2.set_xticks(range(len(xs)), [f"{v:g}" for v in xs], rotation=45, fontsize=8)
        ax2.set_yticks(range(len(ys)), [f"{v:g}" for v in ys], fontsize=8)
        ax2.set_xlabel(x)
        ax2.set_ylabel(keys[1])
        fig.colorbar(im, ax=ax2, label=metric)
    fig.tight_layout()
    fig.savefig(out / f"sweep_{metric}.png", dpi=120)
    plt.close(fig)


# ------------------------------------------------------------------ the built-in noise study
#: ``cdl-cosim sweep noise-study``: the paper's remark that decreasing epsilon "will be limited by practical
#: factors such as measurement noise and sampling rates", measured on the pair scenario (40 s of learning)
NOISE_STUDY = {
    "base": ["--set", "simulation.t_learn=40", "--set", "simulation.wbar_window=10", "--set", "simulation.t_exp=0"],
    "noise": ["--set", "observer.eps=0.002,0.005,0.01,0.02,0.05", "--set", "sensor.noise_std=0,0.0001,0.001"],
    "sampling": ["--set", "observer.eps=0.002,0.005,0.01,0.02,0.05", "--set", "sensor.period=0.001,0.002,0.005,0.01"],
}
STUDY_METRIC = "learning_tracking_rms_max"


def _table(rows: List[dict], row_key: str, col_key: str, metric: str) -> str:
    xs = sorted({r[row_key] for r in rows})
    cs = sorted({r[col_key] for r in rows})
    best = {c: min((r for r in rows if r[col_key] == c and r[metric] != ""), key=lambda r: r[metric])[row_key]
            for c in cs if any(r[col_key] == c and r[metric] != "" for r in rows)}
    out = [f"| {row_key} | " + " | ".join(f"{col_key} = {c:g}" for c in cs) + " |",
           "|---|" + "---|" * len(cs)]
    for x in xs:
        cells = []
        for c in cs:
            r = next(r for r in rows if r[row_key] == x and r[col_key] == c)
            v = r[metric]
            cells.append("-" if v == "" else (f"**{v:.4f}**" if best.get(c) == x else f"{v:.4f}"))
        out.append(f"| {x:g} | " + " | ".join(cells) + " |")
    return "\n".join(out)


def run_noise_study(rs: ResolvedScenario, out: Path, *, jobs: Optional[int] = None, progress: bool = False,
                    dist=None) -> int:
    """Both grids of :data:`NOISE_STUDY` into out/noise and out/sampling, and out/noise-study.md: the worst
    vehicle's learning tracking RMS [m] per eps and noise level (or sampling period), the best eps in bold."""
    out = Path(out)
    code = 0
    tables = []
    for part, title in (("noise", "against the noise standard deviation (x, y [m] and theta [rad])"),
                        ("sampling", "against the sampling period [s] (no noise)")):
        sets = NOISE_STUDY["base"] + NOISE_STUDY[part]
        c = run_sweep(rs, [s for s in sets if s != "--set"], out / part, jobs=jobs, metric=STUDY_METRIC,
                      progress=progress, dist=dist)
        code = max(code, c)
        if dist is not None and dist.Get_rank() != 0:
            continue
        with open(out / part / "sweep.csv") as f:
            rows = [{k: (float(v) if k not in ("complete",) and v not in ("", "True", "False") else v)
                     for k, v in r.items()} for r in csv.DictReader(f)]
        col = "sensor.noise_std" if part == "noise" else "sensor.period"
        tables.append(f"### Tracking RMS [m] {title}\n\n" + _table(rows, "observer.eps", col, STUDY_METRIC))
    if dist is None or dist.Get_rank() == 0:
        from .outputs import atomic_path

        text = ("# Noise study: the observer's epsilon against measurement noise and sampling\n\n"
                f"Scenario '{rs.model.name}', {NOISE_STUDY['base'][1]}, {NOISE_STUDY['base'][3]}; the worst "
                "vehicle's learning tracking RMS over the last 20 s (bold: the best epsilon of each column). "
                "Figures: noise/sweep_*.png, sampling/sweep_*.png.\n\n" + "\n\n".join(tables) + "\n")
        with atomic_path(out / "noise-study.md") as tmp:
            tmp.write_text(text)
    return code
