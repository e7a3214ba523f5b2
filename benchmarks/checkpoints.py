"""Checkpoints: what they cost a long run of a large fleet, and what a resume costs, measured.

1. **Whole runs, paired.** ``cdl-cosim run fleet --vehicles N --flavour native`` (Parquet series) for ``--seconds``
   of learning, without checkpoints and with ``--checkpoint-every --every``, each a process of its own, the two
   interleaved for ``--rounds`` rounds; the cost is the ratio of the fastest wall times (set-up included in both).
2. **One checkpoint, timed in one process**, with the project's own classes at the same size: the execution's
   snapshot (every FMU state serialised in C, the bus), what the run itself spends handing it to the writing
   thread (the arrays copied), and the thread's time writing and flushing the files (the rank's file, its SHA-256,
   the manifest) while the run would step on; the checkpoint's size per vehicle.
3. **A resume against a set-up**: a new execution set up (instantiation, values, initialisation) against the
   checkpoint loaded and verified (read, SHA-256) and restored (every FMU state set, the state outputs read back
   and compared).

    python benchmarks/checkpoints.py [--vehicles 4096] [--seconds 5] [--every 1] [--rounds 2] [--json FILE]
"""
from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE.parent))


def _whole_run(n: int, seconds: float, every, out: Path) -> float:
    cmd = [sys.executable, "-m", "orchestrator", "run", "fleet", "--vehicles", str(n), "--flavour", "native",
           "--t-learn", f"{seconds:g}", "--window", f"{min(seconds, 1.0):g}", "--t-exp", "0", "--no-figures",
           "--quiet", "--out", str(out)]
    if every is not None:
        cmd += ["--checkpoint-every", f"{every:g}"]
    t0 = time.perf_counter()
    r = subprocess.run(cmd, capture_output=True, text=True)
    wall = time.perf_counter() - t0
    if r.returncode != 0:
        raise SystemExit(f"benchmarks/checkpoints.py: {' '.join(cmd)} failed: {r.stderr.strip()[-500:]}")
    return wall


def _in_process(n: int) -> dict:
    """One checkpoint and one resume at n vehicles, timed with the project's own classes."""
    import numpy as np

    from orchestrator.checkpoints import Checkpoints, identity
    from orchestrator.fleet import phase_structure
    from orchestrator.fmi_master.execution import Execution
    from orchestrator.fmi_master.snapshot import ExecutionState
    from orchestrator.fmu_cache import load_models
    from orchestrator.scenario import builtin, with_overrides

    rs = with_overrides(builtin("fleet", n), flavour="native", t_learn=1.0, wbar_window=0.5, t_exp=0.0)
    models = load_models(rs, quiet=True)
    structure = phase_structure(rs, 1.0, learning=True, references=rs.reference)
    out = {}
    with tempfile.TemporaryDirectory() as tmp:
        t0 = time.perf_counter()
        with Execution(structure, models) as ex:
            out["setup_s"] = time.perf_counter() - t0
            algo = ex.algorithm("feedthrough")
            ex.run(algo, 10, rs.fleet.step, [])
            t0 = time.perf_counter()
            state = ex.snapshot()
            out["snapshot_s"] = time.perf_counter() - t0
            ck = Checkpoints(Path(tmp), 1.0, identity(rs, "cosim", models, None, None))
            arrays = state.arrays("state.")
            arrays["eval.sumsq"] = np.zeros((4, n))
            t0 = time.perf_counter()
            ck.commit({"phase": "learning", "phase_index": 0, "k": 10, "t": 0.01, "writer": 0, "eval_count": 0,
                       "rows": 0}, arrays, {"record": {"metrics": {}, "done": {}, "wall": 0.0}, "arrays": {}})
            out["commit_s"] = time.perf_counter() - t0  # the run's part: the arrays copied, the thread started
            ck.wait()
            out["written_s"] = ck.written  # the thread's: the file, its digest, the manifest, flushed
            f = next(Path(tmp).glob("checkpoints/*/rank-00000.npz"))
            out["bytes"] = f.stat().st_size
            out["fmu_state_bytes"] = int(state.fmu.size)
        t0 = time.perf_counter()
        with Execution(structure, models) as ex:
            setup = time.perf_counter() - t0
            t0 = time.perf_counter()
            resumed = Checkpoints(Path(tmp), 1.0, identity(rs, "cosim", models, None, None)).load(note=lambda s: None)
            loaded = time.perf_counter() - t0
            t0 = time.perf_counter()
            wrong = ex.restore(ExecutionState.of(resumed.arrays, "state."), ex.algorithm("feedthrough"))
            restored = time.perf_counter() - t0
            assert not wrong, wrong[:3]
        out.update(setup_again_s=setup, load_verify_s=loaded, restore_verify_s=restored)
    for m in models.values():
        m.cleanup()
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--vehicles", type=int, default=4096)
    ap.add_argument("--seconds", type=float, default=5.0, help="simulated seconds of learning in the whole runs")
    ap.add_argument("--every", type=float, default=1.0, help="--checkpoint-every of the runs with checkpoints")
    ap.add_argument("--rounds", type=int, default=2)
    ap.add_argument("--json", type=Path)
    a = ap.parse_args()
    n = a.vehicles
    print(f"in one process, {n} native vehicles:", flush=True)
    one = _in_process(n)
    print(f"  a checkpoint: {one['bytes'] / n:,.0f} B a vehicle ({one['bytes'] / 2**20:.1f} MiB; FMU states "
          f"{one['fmu_state_bytes'] / n:,.0f} B a vehicle); snapshot {one['snapshot_s'] * 1e3:.0f} ms, handed to "
          f"the writing thread {one['commit_s'] * 1e3:.0f} ms, files written and flushed there "
          f"{one['written_s'] * 1e3:.0f} ms (while the run steps on)")
    print(f"  a resume: set-up {one['setup_again_s']:.2f} s, then the checkpoint loaded and verified "
          f"{one['load_verify_s'] * 1e3:.0f} ms and restored and checked {one['restore_verify_s'] * 1e3:.0f} ms")
    walls = {"off": [], "on": []}
    if a.rounds < 1:  # the in-process figures only
        return
    with tempfile.TemporaryDirectory() as tmp:
        for r in range(a.rounds):
            for key, every in (("off", None), ("on", a.every)) if r % 2 == 0 else (("on", a.every), ("off", None)):
                walls[key].append(_whole_run(n, a.seconds, every, Path(tmp) / f"{key}{r}"))
                print(f"  round {r + 1}, checkpoints {key}: {walls[key][-1]:.1f} s", flush=True)
    off, on = min(walls["off"]), min(walls["on"])
    checkpoints = int(a.seconds / a.every - 1e-9)
    print(f"whole runs of {a.seconds:g} s ({checkpoints} checkpoints, every {a.every:g} s): {on:.1f} s against "
          f"{off:.1f} s without: {on / off:.3f}x ({(on / off - 1) * 100:+.1f} %)")
    if a.json:
        a.json.write_text(json.dumps({"vehicles": n, "seconds": a.seconds, "every": a.every, "in_process": one,
                                      "walls": walls, "ratio": on / off, "load": os.getloadavg()}, indent=1))


if __name__ == "__main__":
    main()
