"""Exchange wait: how long each rank waits for its neighbours' weights per step under --distributed.

Runs the fleet under ``mpiexec -n 2`` with :meth:`orchestrator.distributed.Distribution.finish`
timed (the half of the exchange that waits for the messages), and prints the mean per step on
each rank.

    python benchmarks/exchange_wait.py [--vehicles 16] [--seconds 8]
"""
import argparse
import os
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path


def inner(cli_args):
    import orchestrator.distributed as D
    from orchestrator.cli import main

    finish, acc = D.Distribution.finish, [0.0, 0]

    def timed(self):
        t = time.perf_counter()
        out = finish(self)
        acc[0] += time.perf_counter() - t
        acc[1] += 1
        return out

    D.Distribution.finish = timed
    rc = main(cli_args)
    from mpi4py import MPI

    print(f"rank {MPI.COMM_WORLD.Get_rank()}: {acc[1]} exchanges, waiting {acc[0] / max(acc[1], 1) * 1e6:.1f} us "
          f"per step on average", flush=True)
    return rc


def main():
    if sys.argv[1:2] == ["--inner"]:
        sys.exit(inner(sys.argv[2:]))
    ap = argparse.ArgumentParser()
    ap.add_argument("--vehicles", type=int, default=16)
    ap.add_argument("--seconds", type=float, default=8.0, help="learning seconds (experience: half)")
    a = ap.parse_args()
    mpiexec = shutil.which("mpiexec", path=str(Path(sys.executable).parent)) or shutil.which("mpiexec")
    with tempfile.TemporaryDirectory() as tmp:
        args = ["run", "fleet", "--vehicles", str(a.vehicles), "--t-learn", str(a.seconds), "--window",
                str(a.seconds / 2), "--t-exp", str(a.seconds / 2), "--quiet", "--no-figures", "--distributed",
                "--out", str(Path(tmp) / "o")]
        r = subprocess.run([mpiexec, "-n", "2", sys.executable, os.path.abspath(__file__), "--inner"] + args,
                           capture_output=True, text=True, check=True)
    for line in sorted(x for x in r.stdout.splitlines() if x.startswith("rank ")):
        print(line)


if __name__ == "__main__":
    main()
