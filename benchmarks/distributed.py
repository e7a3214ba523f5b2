"""Distributed: the fleet scenario in one process against mpiexec -n 2 (--distributed), same outputs.

Prints the wall time of each (the whole run, set-up included, as metrics.json records it) in
interleaved rounds, the speedup of the fastest of each, and whether the CSVs and weights are
bit-identical.

    python benchmarks/distributed.py [--vehicles 16] [--seconds 16] [--rounds 3] [--flavour F] [--loop L] [--marginal]

Every run also gets compared with a one-process run in the interpreted loop (``--loop interpreted``) of the first round:
the same bits, whichever loop and however many processes.

``--marginal`` also runs twice the simulated time in every round and reports the speedup of the difference: the
stepping of the extra time alone, without what a run pays once whatever its length (starting the interpreter's
libraries, loading the compiled kernels, writing the outputs), and that fixed part of each side.
"""
import argparse
import json
import shutil
import subprocess
import sys
import tempfile
from pathlib import Path

from claims import same_run as _same  # the CSVs byte for byte, W_bar and W_final bit for bit

from orchestrator.fmi_master.execution import FORMER_LOOP_NAMES, LOOPS


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--vehicles", type=int, default=16)
    ap.add_argument("--seconds", type=float, default=16.0, help="learning seconds (experience: half)")
    ap.add_argument("--ranks", type=int, default=2)
    ap.add_argument("--rounds", type=int, default=3, help="interleaved rounds; the fastest of each side is kept")
    ap.add_argument("--flavour", choices=("python", "native"), default="python")
    ap.add_argument("--loop", choices=LOOPS, type=lambda s: FORMER_LOOP_NAMES.get(s, s), default="compiled",
                    help="compiled (default) or interpreted (formerly python)")
    ap.add_argument("--marginal", action="store_true", help="also twice the time: the speedup of the difference")
    a = ap.parse_args()
    mpiexec = shutil.which("mpiexec", path=str(Path(sys.executable).parent)) or shutil.which("mpiexec")

    def args(seconds):
        return ["run", "fleet", "--vehicles", str(a.vehicles), "--t-learn", str(seconds), "--window", str(seconds / 2),
                "--t-exp", str(seconds / 2), "--quiet", "--no-figures", "--flavour", a.flavour]

    lengths = (a.seconds, 2 * a.seconds) if a.marginal else (a.seconds,)
    one, dist, same = {s: [] for s in lengths}, {s: [] for s in lengths}, True
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        base = [sys.executable, "-m", "orchestrator"]
        ref = tmp / "reference"
        subprocess.run(base + args(a.seconds) + ["--out", str(ref), "--loop", "interpreted"], check=True,
                       capture_output=True)
        for k in range(a.rounds):  # interleaved, so a slow spell of the machine hits both sides
            for s in lengths:
                o, d = tmp / f"one{k}_{s}", tmp / f"dist{k}_{s}"
                run = args(s) + ["--loop", a.loop]
                subprocess.run(base + run + ["--out", str(o)], check=True, capture_output=True)
                subprocess.run([mpiexec, "-n", str(a.ranks)] + base + run + ["--out", str(d), "--distributed"],
                               check=True, capture_output=True)
                one[s].append(json.loads((o / "metrics.json").read_text())["wall_time_s"])
                dist[s].append(json.loads((d / "metrics.json").read_text())["wall_time_s"])
                same = same and _same(o, d) and (s != a.seconds or _same(o, ref))
    if a.marginal:
        _marginal(a, one, dist)
    one, dist = one[a.seconds], dist[a.seconds]
    w1, w2 = min(one), min(dist)
    print(f"fleet of {a.vehicles}, {a.seconds * 1.5:g} s simulated at 1 ms, {a.flavour} FMUs, {a.loop} loop (whole "
          f"runs, set-up included; fastest of {a.rounds} rounds):")
    print(f"  1 process:            {w1:8.2f} s   (rounds: {', '.join(f'{x:.2f}' for x in one)})")
    print(f"  {a.ranks} ranks (--distributed): {w2:8.2f} s   (rounds: {', '.join(f'{x:.2f}' for x in dist)})")
    print(f"  speedup {w1 / w2:.2f}x (per round: {', '.join(f'{x / y:.2f}' for x, y in zip(one, dist))})")
    print(f"  outputs bit-identical in every round, and to one process in the interpreted loop: {same}")


def _marginal(a, one, dist):
    """The speedup of the extra simulated time alone (fastest of each), and the fixed part of a run on each side."""
    s1, s2 = a.seconds, 2 * a.seconds
    d1 = min(one[s2]) - min(one[s1])
    d2 = min(dist[s2]) - min(dist[s1])
    print(f"twice the time ({s2 * 1.5:g} s simulated): 1 process {min(one[s2]):.2f} s, {a.ranks} ranks "
          f"{min(dist[s2]):.2f} s, speedup {min(one[s2]) / min(dist[s2]):.2f}x")
    print(f"  the extra {s1 * 1.5:g} s alone: 1 process {d1:.2f} s, {a.ranks} ranks {d2:.2f} s, "
          f"speedup {d1 / d2:.2f}x; "
          f"what a run pays once: 1 process {min(one[s1]) - d1:.2f} s, {a.ranks} ranks {min(dist[s1]) - d2:.2f} s")


if __name__ == "__main__":
    main()
