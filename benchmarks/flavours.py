"""Flavours: the paper co-simulation with the Python FMUs and with the native FMUs, side by side in one run.

    python benchmarks/flavours.py [--seconds S] [--rounds R]

1. Per communication step of the stepping loop (16 FMU instances, inside the metric window, instantiation
   excluded), python and native interleaved for R rounds (default 3), the fastest of each, with the compiled
   monolithic engine's step beside them as the floor of the same equations.
2. The whole paper run, ``cdl-cosim run paper --no-figures`` in each flavour, its ``wall_time_s``, and how far
   the two runs' tracking RMS and W_bar are apart (relative).
"""
import argparse
import sys
import tempfile
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from _common import scenario, time_cosim  # noqa: E402
from claims import rel_gap, run  # noqa: E402 (the same runs and the same comparison as the CI claims)

from orchestrator.fmu_cache import load_models  # noqa: E402
from orchestrator.scenario import with_overrides  # noqa: E402


def per_step(seconds: float, rounds: int):
    from cdl_fmu.monolithic import simulate_phase

    rs = {fl: with_overrides(scenario("paper", t_learn=20.0, wbar_window=10.0), flavour=fl)
          for fl in ("python", "native")}
    models = {fl: load_models(rs[fl], quiet=True) for fl in rs}
    best = {fl: float("inf") for fl in rs}
    for k in range(rounds):
        for fl in rs:
            t, _, _ = time_cosim(rs[fl], seconds, models=models[fl])
            best[fl] = min(best[fl], t)
            print(f"  round {k + 1}: {fl:6s} {t * 1e6:8.1f} us per step", flush=True)
    simulate_phase(rs["python"].fleet, 0.1, rs["python"].fleet.references, learning=True)
    t0 = time.perf_counter()
    res = simulate_phase(rs["python"].fleet, seconds, rs["python"].fleet.references, learning=True)
    mono = (time.perf_counter() - t0) / res.steps
    for m in models.values():
        for x in m.values():
            x.cleanup()
    return best, mono


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seconds", type=float, default=5.0)
    ap.add_argument("--rounds", type=int, default=3)
    a = ap.parse_args()
    best, mono = per_step(a.seconds, a.rounds)
    print(f"per step: python {best['python'] * 1e6:.1f} us, native {best['native'] * 1e6:.1f} us "
          f"(native / python {best['native'] / best['python']:.3f}); monolithic engine {mono * 1e6:.1f} us "
          f"(native / monolithic {best['native'] / mono:.2f}x)")
    with tempfile.TemporaryDirectory(prefix="cdl_flavours_") as tmp:
        runs = {fl: Path(tmp) / fl for fl in ("python", "native")}
        m = {fl: run("paper", "--flavour", fl, "--out", out) for fl, out in runs.items()}
        gap = rel_gap(m["native"], m["python"], runs["native"], runs["python"])
    wp, wn = m["python"]["wall_time_s"], m["native"]["wall_time_s"]
    print(f"paper run (260,000 steps): python {wp:.1f} s, native {wn:.1f} s (native / python {wn / wp:.3f}); "
          f"tracking RMS and W_bar apart by {gap:.1e} relative at most")


if __name__ == "__main__":
    main()
