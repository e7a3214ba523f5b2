"""Distributed: the fleet scenario in one process against mpiexec -n 2 (--distributed), same outputs.

Prints the wall time of each (the whole run, set-up included, as metrics.json records it), the
speedup, and whether the CSVs and weights are bit-identical.

    python benchmarks/distributed.py [--vehicles 16] [--seconds 8]
"""
import argparse
import filecmp
import json
import shutil
import subprocess
import sys
import tempfile
from pathlib import Path


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--vehicles", type=int, default=16)
    ap.add_argument("--seconds", type=float, default=8.0, help="learning seconds (experience: half)")
    ap.add_argument("--ranks", type=int, default=2)
    a = ap.parse_args()
    mpiexec = shutil.which("mpiexec", path=str(Path(sys.executable).parent)) or shutil.which("mpiexec")
    args = ["run", "fleet", "--vehicles", str(a.vehicles), "--t-learn", str(a.seconds), "--window",
            str(a.seconds / 2), "--t-exp", str(a.seconds / 2), "--quiet", "--no-figures"]
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        base = [sys.executable, "-m", "orchestrator"]
        subprocess.run(base + args + ["--out", str(tmp / "one")], check=True, capture_output=True)
        subprocess.run([mpiexec, "-n", str(a.ranks)] + base + args + ["--out", str(tmp / "dist"), "--distributed"],
                       check=True, capture_output=True)
        w1 = json.loads((tmp / "one" / "metrics.json").read_text())["wall_time_s"]
        w2 = json.loads((tmp / "dist" / "metrics.json").read_text())["wall_time_s"]
        import numpy as np

        same = all(filecmp.cmp(tmp / "one" / f, tmp / "dist" / f, shallow=False)
                   for f in ("learning.csv", "experience.csv"))
        with np.load(tmp / "one" / "weights.npz") as x, np.load(tmp / "dist" / "weights.npz") as y:
            same = same and np.array_equal(x["W_bar"], y["W_bar"]) and np.array_equal(x["W_final"], y["W_final"])
    print(f"fleet of {a.vehicles}, {a.seconds * 1.5:g} s simulated at 1 ms:")
    print(f"  1 process:            {w1:8.2f} s")
    print(f"  {a.ranks} ranks (--distributed): {w2:8.2f} s   speedup {w1 / w2:.2f}x")
    print(f"  outputs bit-identical: {same}")


if __name__ == "__main__":
    main()
