"""Sweep: an 8-point sweep on 2 jobs against the same sweep on 1 job, in one run (target: >= 1.8x).

    python benchmarks/sweep.py [--t-learn S]

Both sweeps are the same grid of the pair scenario (observer.eps x controller.Ku, 4 x 2), each point
a separate ``cdl-cosim run`` process; wall times of whole sweeps, start-up included. The two sweep.csv
files must be identical.
"""
import argparse
import subprocess
import sys
import tempfile
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]


def sweep(out: Path, jobs: int, t_learn: float) -> float:
    args = [sys.executable, "-m", "orchestrator", "sweep", "pair", "--set", "observer.eps=0.005,0.01,0.02,0.04",
            "--set", "controller.Ku=1,2", "--set", f"simulation.t_learn={t_learn}",
            "--set", f"simulation.wbar_window={min(1.0, t_learn / 2)}", "--set", "simulation.t_exp=1",
            "--jobs", str(jobs),
            "--out", str(out), "--quiet"]
    t0 = time.perf_counter()
    r = subprocess.run(args, capture_output=True, text=True, cwd=REPO)
    if r.returncode != 0:
        raise SystemExit(r.stderr)
    return time.perf_counter() - t0


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--t-learn", type=float, default=30.0, help="learning phase of each point [s]")
    args = ap.parse_args()
    with tempfile.TemporaryDirectory(prefix="cdl_sweep_bench_") as tmp:
        tmp = Path(tmp)
        sweep(tmp / "warm", 2, 0.2)  # builds/loads the FMU and JIT caches once
        one = sweep(tmp / "one", 1, args.t_learn)
        two = sweep(tmp / "two", 2, args.t_learn)
        same = (tmp / "one" / "sweep.csv").read_text() == (tmp / "two" / "sweep.csv").read_text()
    print(f"8 points, pair, {args.t_learn:g} s learning + 1 s experience each")
    print(f"1 job:  {one:6.1f} s")
    print(f"2 jobs: {two:6.1f} s   speed-up {one / two:.2f}x (target >= 1.8x); sweep.csv identical: {same}")


if __name__ == "__main__":
    main()
