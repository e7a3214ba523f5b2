"""Scale: what a vehicle costs in a fleet of 16 to 16,384, whole processes as a user runs them.

For each fleet size N, ``cdl-cosim run fleet --vehicles N --flavour native`` (the compiled loop, the default series
format: CSV up to 64 vehicles, Parquet above) is run twice, a learning phase of ``--short`` steps and one of
``--work`` / N steps (at least ``--short`` + 500, at most 20 s: about the same stepping work at every size, every
step inside the metrics' window of the last 20 s, so evaluated alike), no experience, no figures, each a process
of its own:

* set-up: the short run's whole-process wall time less its steps (so: the interpreter, imports, the scenario, the
  FMUs loaded and every instance set up and initialised, the outputs written), in total and per vehicle;
* cost per vehicle-step: the two runs' wall times subtracted, over the extra steps and the vehicles (set-up drops
  out); where that difference is not above the rounds' spread of the two runs (or is not positive), the size's
  cost is "too short to measure", printed with the vehicle-steps (``--work``) that would make it measurable;
* peak memory: the short run's peak resident set (``ru_maxrss`` of the child), and per vehicle its growth from
  the next smaller size;

and at ``--mpi N`` vehicles the whole-run time of the long run on 2 MPI ranks (``mpiexec -n 2 ... --distributed``)
against a single process's: the speed-up. Rounds are interleaved; the fastest of each is kept.

    python benchmarks/scale.py [--sizes 16 512 4096 16384] [--short 5] [--work 2000000] [--rounds 2] [--mpi 1024]
                               [--engine cosim|monolithic]
                               [--mpi-steps 10005] [--plot docs/figures/scale.png] [--json FILE]
    python benchmarks/scale.py --replot FILE.json --plot docs/figures/scale.png
"""
from __future__ import annotations

import argparse
import json
import os
import resource
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE.parent))
from cdl_fmu.core.metrics import METRIC_WINDOW  # noqa: E402

STEP = 1e-3
#: the metrics' window (the last METRIC_WINDOW seconds of a phase), in steps
WINDOW_STEPS = int(round(METRIC_WINDOW / STEP))
MPIEXEC = shutil.which("mpiexec", path=str(Path(sys.executable).parent)) or shutil.which("mpiexec")


def cli_command(n: int, steps: int, out: Path, flavour: str, distributed: bool = False, engine: str = "cosim") -> list:
    seconds = steps * STEP
    which = ["--engine", "monolithic"] if engine == "monolithic" else ["--flavour", flavour]
    cmd = [sys.executable, "-m", "orchestrator", "run", "fleet", "--vehicles", str(n), *which,
           "--t-learn", f"{seconds:g}", "--window", f"{seconds:g}", "--t-exp", "0", "--no-figures", "--quiet",
           "--out", str(out)]
    if distributed:
        cmd = [MPIEXEC, "-n", "2", *cmd, "--distributed"]
    return cmd


def run_process(cmd: list) -> tuple:
    """(wall time [s], peak resident set of the child and its children [MiB]) of one process."""
    with tempfile.TemporaryFile(mode="w+") as err:  # a file, not a pipe: a long stderr cannot block the child
        t0 = time.perf_counter()
        p = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=err, text=True,
                             env={**os.environ, "PYTHONPATH": str(HERE.parent)})
        _, status, usage = os.wait4(p.pid, 0)
        wall = time.perf_counter() - t0
        p.returncode = os.waitstatus_to_exitcode(status)
        if p.returncode != 0:
            err.seek(0)
            raise SystemExit(f"scale: {' '.join(cmd)} failed ({p.returncode}): {err.read()[-1500:]}")
    return wall, usage.ru_maxrss / 1024.0


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--sizes", type=int, nargs="+", default=[16, 512, 4096, 16384])
    ap.add_argument("--short", type=int, default=5, help="steps of the short run")
    ap.add_argument("--work", type=float, default=2e6, help="vehicle-steps of the long run (its steps: WORK / N)")
    ap.add_argument("--rounds", type=int, default=2)
    ap.add_argument("--flavour", choices=("python", "native"), default="native")
    ap.add_argument("--engine", choices=("cosim", "monolithic"), default="cosim",
                    help="monolithic: the reference simulator instead of the FMUs (no MPI comparison)")
    ap.add_argument("--mpi", type=int, default=1024, help="fleet size of the 2-rank speed-up (0: none)")
    ap.add_argument("--mpi-steps", type=int, default=10005, help="steps of the MPI comparison's runs")
    ap.add_argument("--plot", type=Path, help="write the log-log figure of cost per vehicle against fleet size")
    ap.add_argument("--json", type=Path, help="write the figures as JSON")
    ap.add_argument("--replot", type=Path, metavar="JSON", help="only draw --plot from an earlier run's --json")
    a = ap.parse_args()
    if a.engine == "monolithic":
        a.mpi = 0
    if a.mpi and MPIEXEC is None:
        raise SystemExit("scale: --mpi needs mpiexec (pip install 'cdl-fmu[mpi]'), or give --mpi 0")
    if a.replot:
        data = json.loads(a.replot.read_text())
        plot(data["rows"], a.plot or Path("scale.png"), data.get("flavour", "native"))
        return
    best: dict = {}
    walls: dict = {}  # every round's wall time of each run: their spread is the noise a difference must exceed

    def long_steps(n: int) -> int:
        """The long run's steps: about WORK / N, at least 500 more than the short run's, and no more than 20 s
        (METRIC_WINDOW), so that every step of every size is evaluated alike (inside the metric window)."""
        return min(max(a.short + 500, int(round(a.work / n / 1000)) * 1000 + a.short), WINDOW_STEPS + a.short)

    with tempfile.TemporaryDirectory(prefix="cdl_scale_") as tmp:
        tmp = Path(tmp)
        run_process(cli_command(16, a.short, tmp / "warm", a.flavour, engine=a.engine))  # caches built first
        for r in range(a.rounds):
            for n in a.sizes:
                for steps in (a.short, long_steps(n)):
                    wall, rss = run_process(cli_command(n, steps, tmp / f"{n}-{steps}", a.flavour, engine=a.engine))
                    key = (n, steps)
                    w0, r0 = best.get(key, (wall, rss))
                    best[key] = (min(w0, wall), min(r0, rss))
                    walls.setdefault(key, []).append(wall)
                    print(f"round {r + 1}: {n:>6} vehicles, {steps:>4} steps: {wall:7.2f} s, {rss:7.0f} MiB",
                          flush=True)
            if a.mpi:
                for ranks in (1, 2):
                    wall, _ = run_process(cli_command(a.mpi, a.mpi_steps, tmp / f"mpi{ranks}", a.flavour, ranks == 2))
                    best[("mpi", ranks)] = min(best.get(("mpi", ranks), wall), wall)
                    print(f"round {r + 1}: {a.mpi} vehicles on {ranks} rank(s), {a.mpi_steps} steps: {wall:7.2f} s",
                          flush=True)
    rows = []
    previous = None
    for n in a.sizes:
        (ws, rss), (wl, _) = best[(n, a.short)], best[(n, long_steps(n))]
        difference, noise = wl - ws, spread(walls[(n, a.short)]) + spread(walls[(n, long_steps(n))])
        measured = difference > noise  # and so > 0
        per_step = difference / (long_steps(n) - a.short) if measured else None
        setup = ws - a.short * per_step if measured else ws  # unmeasured: the short run's few steps left in
        rows.append({"vehicles": n, "steps": long_steps(n), "setup_s": setup, "setup_ms_per_vehicle": 1e3 * setup / n,
                     "us_per_vehicle_step": 1e6 * per_step / n if measured else None, "peak_mib": rss,
                     "kib_per_vehicle": (rss - previous[1]) * 1024 / (n - previous[0]) if previous else None,
                     "difference_s": difference, "spread_s": noise})
        previous = (n, rss)
    print()
    print("| vehicles | set-up [s] | set-up per vehicle [ms] | cost per vehicle-step [us] | peak memory [MiB] | "
          "memory per vehicle [KiB] |")
    print("|---|---|---|---|---|---|")
    for row in rows:
        kib = f"{row['kib_per_vehicle']:.0f}" if row["kib_per_vehicle"] is not None else "-"
        cost = f"{row['us_per_vehicle_step']:.1f}" if row["us_per_vehicle_step"] is not None else "too short to measure"
        print(f"| {row['vehicles']:,} | {row['setup_s']:.2f} | {row['setup_ms_per_vehicle']:.3f} | "
              f"{cost} | {row['peak_mib']:.0f} | {kib} |")
    for row in rows:
        if row["us_per_vehicle_step"] is None:
            print(too_short(row, rows, a.short, a.rounds))
        elif row["difference_s"] < MARGIN * row["spread_s"]:
            print(f"{row['vehicles']:,} vehicles: cost per vehicle-step {row['us_per_vehicle_step']:.1f} us, uncertain "
                  f"by up to {100 * row['spread_s'] / row['difference_s']:.0f} % (the runs differ by "
                  f"{row['difference_s']:.3f} s, the rounds' spread is {row['spread_s']:.3f} s)")
    first = rows[0]
    by_n = {row["vehicles"]: row for row in rows}
    for row in rows[1:]:
        if first["us_per_vehicle_step"] is not None and row["us_per_vehicle_step"] is not None:
            print(f"cost per vehicle-step at {row['vehicles']:,} / at {first['vehicles']:,}: "
                  f"{row['us_per_vehicle_step'] / first['us_per_vehicle_step']:.2f}x")
    if 512 in by_n and 4096 in by_n and None not in (by_n[512]["us_per_vehicle_step"],
                                                     by_n[4096]["us_per_vehicle_step"]):
        print(f"cost per vehicle-step at 4,096 / at 512: "
              f"{by_n[4096]['us_per_vehicle_step'] / by_n[512]['us_per_vehicle_step']:.2f}x")
        print(f"set-up per vehicle at 4,096 / at 512: "
              f"{by_n[4096]['setup_ms_per_vehicle'] / by_n[512]['setup_ms_per_vehicle']:.2f}x")
    result = {"rows": rows, "short": a.short, "work": a.work, "flavour": a.flavour, "rounds": a.rounds}
    if a.engine != "cosim":
        result["engine"] = a.engine
    if a.mpi:
        one, two = best[("mpi", 1)], best[("mpi", 2)]
        result["mpi"] = {"vehicles": a.mpi, "steps": a.mpi_steps, "one_process_s": one, "two_ranks_s": two,
                         "speedup": one / two}
        print(f"{a.mpi:,} vehicles, {a.mpi_steps} steps: 1 process {one:.2f} s, 2 ranks {two:.2f} s, speed-up "
              f"{one / two:.2f}x")
    what = "the monolithic engine" if a.engine == "monolithic" else f"{a.flavour} FMUs, compiled loop"
    print(f"({what}, whole processes; fastest of {a.rounds} rounds; cost per vehicle-step "
          f"from runs of {a.short} steps and of about {a.work:g} vehicle-steps"
          f"{'; one round: no spread to hold a difference against' if a.rounds == 1 else ''})")
    if a.json:
        a.json.write_text(json.dumps(result, indent=2) + "\n")
    if a.plot:
        plot(rows, a.plot, a.flavour)


def spread(walls: list) -> float:
    """The rounds' spread of one run's wall times (0 for a single round, whose noise is not known)."""
    return max(walls) - min(walls)


#: how many times the rounds' spread a difference of wall times should be, for a figure within about 10 %
MARGIN = 10


def too_short(row: dict, rows: list, short: int, rounds: int) -> str:
    """Why a size's cost per vehicle-step was not measured, and what would make it measurable: extra steps that
    take MARGIN times the noise, as vehicle-steps (``--work``) at the cost measured at the run's other sizes."""
    n, extra = row["vehicles"], row["steps"] - short
    difference, noise = row["difference_s"], row["spread_s"]
    if difference <= 0:
        why = f"{difference:+.3f} s, not positive"
    else:
        why = f"{difference:+.3f} s, within the {rounds} rounds' spread of {noise:.3f} s"
    floor = max(noise, abs(difference), 1e-3)  # one round has no spread: its difference is the noise's size then
    text = (f"{n:,} vehicle{'s' if n != 1 else ''}: cost per vehicle-step too short to measure: the long run "
            f"({row['steps']:,} steps) and the short one ({short} steps) differ by {why}. Measurable when the extra "
            f"steps take {MARGIN}x that noise, {MARGIN * floor:.2f} s")
    known = sorted(r["us_per_vehicle_step"] for r in rows if r["us_per_vehicle_step"] is not None)
    if known:
        cost = known[len(known) // 2] * 1e-6  # the median of the measured sizes
        need = MARGIN * floor / cost
        text += f": about {need:,.0f} vehicle-steps at {cost * 1e6:.1f} us each (--work {need:.2g})"
        if need / n > WINDOW_STEPS:
            text += (f", more than the {WINDOW_STEPS:,} steps a long run may have at this size: measure "
                     f"{need / WINDOW_STEPS:,.0f} vehicles or more")
    else:
        text += (f" (no size of this run was measured to turn that into --work; {extra:,} extra steps took less "
                 "than that)")
    if rounds == 1:
        text += "; one round has no spread to compare with: give --rounds 2 or more"
    return text


def plot(rows, path: Path, flavour: str = "native") -> None:
    """Log-log: per vehicle, the cost of a step and of the set-up (beyond the smallest fleet's: the process's own
    start-up excluded), against fleet size; beside it, the resident memory per added vehicle."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    measured = [r for r in rows if r.get("us_per_vehicle_step") is not None]  # too short to measure: left out
    first = rows[0]
    fig, (ax, bx) = plt.subplots(1, 2, figsize=(9.0, 3.6), layout="constrained")
    ax.loglog([r["vehicles"] for r in measured], [r["us_per_vehicle_step"] for r in measured], "o-",
              label="a step [us per vehicle-step]")
    added = [(r["vehicles"], 1e6 * (r["setup_s"] - first["setup_s"]) / (r["vehicles"] - first["vehicles"]))
             for r in rows[1:]]
    ax.loglog([a for a, _ in added], [b for _, b in added], "s-",
              label=f"set-up [us per vehicle beyond {first['vehicles']}]")
    ax.set_xlabel("vehicles")
    ax.set_ylabel("cost per vehicle [us]")
    ax.set_title("What a vehicle costs")
    ax.grid(True, which="both", alpha=0.3)
    ax.legend()
    kib = [(r["vehicles"], r["kib_per_vehicle"]) for r in rows if r["kib_per_vehicle"] is not None]
    bx.semilogx([a for a, _ in kib], [b for _, b in kib], "o-", label="peak resident memory per added vehicle")
    bx.axhline(64, color="0.5", ls="--", lw=1, label="64 KiB")
    bx.set_xlabel("vehicles")
    bx.set_ylabel("KiB per vehicle (from the next smaller fleet)")
    bx.set_title("What a vehicle holds")
    bx.set_ylim(0, max(200, max(b for _, b in kib) * 1.1))
    bx.grid(True, which="both", alpha=0.3)
    bx.legend()
    fig.suptitle(f"{flavour} FMUs, compiled loop, whole processes (benchmarks/scale.py)", fontsize=9)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=150)


if __name__ == "__main__":
    resource.setrlimit(resource.RLIMIT_CORE, (0, 0))
    main()
