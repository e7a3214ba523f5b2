"""Neighbour wait: how long each rank waits for its neighbouring ranks' weights per step under --distributed.

Runs the fleet under ``mpiexec -n 2`` and prints, per rank, the mean time per step spent waiting in the half of
the exchange that completes it: MPI_Wait in the compiled loop's C halves (their own count, ``loop.c``), or
:meth:`orchestrator.fmi_master.distributed.Distribution.finish`, timed, where the halves are Python's
(``--loop interpreted``).

    python benchmarks/neighbour_wait.py [--vehicles 16] [--seconds 8] [--loop L]
"""
import argparse
import os
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from orchestrator.fmi_master.execution import FORMER_LOOP_NAMES, LOOPS


def inner(cli_args):
    import orchestrator.fmi_master.distributed as D
    from orchestrator.cli import main

    finish, acc = D.Distribution.finish, [0.0, 0]

    def timed(self):
        t = time.perf_counter()
        out = finish(self)
        acc[0] += time.perf_counter() - t
        acc[1] += 1
        return out

    D.Distribution.finish = timed
    import orchestrator.fmi_master.compiled as C

    native, halves = C._native_halves, []

    def kept(*args):  # the C halves' own counters
        out = native(*args)
        if out is not None:
            halves.append(out[0])
        return out

    C._native_halves = kept
    rc = main(cli_args)
    from mpi4py import MPI

    waits, seconds = acc[1] + sum(m.waits for m in halves), acc[0] + sum(m.wait_ns for m in halves) * 1e-9
    where = "MPI_Wait in the compiled loop" if halves else "Distribution.finish"
    print(f"rank {MPI.COMM_WORLD.Get_rank()}: {waits} exchanges, waiting {seconds / max(waits, 1) * 1e6:.1f} us "
          f"per step on average ({where})", flush=True)
    return rc


def main():
    if sys.argv[1:2] == ["--inner"]:
        sys.exit(inner(sys.argv[2:]))
    ap = argparse.ArgumentParser()
    ap.add_argument("--vehicles", type=int, default=16)
    ap.add_argument("--seconds", type=float, default=8.0, help="learning seconds (experience: half)")
    ap.add_argument("--loop", choices=LOOPS, type=lambda s: FORMER_LOOP_NAMES.get(s, s), default="compiled",
                    help="compiled (default) or interpreted (formerly python)")
    a = ap.parse_args()
    mpiexec = shutil.which("mpiexec", path=str(Path(sys.executable).parent)) or shutil.which("mpiexec")
    with tempfile.TemporaryDirectory() as tmp:
        args = ["run", "fleet", "--vehicles", str(a.vehicles), "--t-learn", str(a.seconds), "--window",
                str(a.seconds / 2), "--t-exp", str(a.seconds / 2), "--quiet", "--no-figures", "--distributed",
                "--loop", a.loop,
                "--out", str(Path(tmp) / "o")]
        r = subprocess.run([mpiexec, "-n", "2", sys.executable, os.path.abspath(__file__), "--inner"] + args,
                           capture_output=True, text=True, check=True)
    for line in sorted(x for x in r.stdout.splitlines() if x.startswith("rank ")):
        print(line)


if __name__ == "__main__":
    main()
