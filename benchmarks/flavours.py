"""Flavours and loops: the paper co-simulation with the Python FMUs and with the native FMUs, each stepped by the
compiled loop and by the interpreted loop, against the compiled monolithic engine, side by side in one run.

    python benchmarks/flavours.py [--seconds S] [--rounds R]

1. Per communication step of the stepping loop (16 FMU instances, inside the metric window, instantiation
   excluded): both flavours in both loops interleaved for R rounds (default 3), the fastest of each, with the
   compiled monolithic engine's step beside them.
2. The whole paper run, ``cdl-cosim run paper --no-figures`` for each flavour and loop and with
   ``--engine monolithic``, each its ``wall_time_s``; the ratios the README claims (native FMUs in the compiled
   loop against the monolithic engine, the compiled loop against the interpreted loop with the Python FMUs); and how
   far the runs' tracking RMS and W_bar are apart (relative). Model exchange against the monolithic engine is
   ``benchmarks/model_exchange.py``.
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

SIDES = [(fl, loop) for fl in ("python", "native") for loop in ("compiled", "interpreted")]


def per_step(seconds: float, rounds: int):
    from cdl_fmu.monolithic import simulate_phase

    rs = {fl: with_overrides(scenario("paper", t_learn=20.0, wbar_window=10.0), flavour=fl)
          for fl in ("python", "native")}
    models = {fl: load_models(rs[fl], quiet=True) for fl in rs}
    best = {side: float("inf") for side in SIDES}
    mono = float("inf")
    simulate_phase(rs["python"].fleet, 0.1, rs["python"].fleet.references, learning=True)
    for k in range(rounds):
        for fl, loop in SIDES:
            t, _, _ = time_cosim(rs[fl], seconds, models=models[fl], loop=loop, warm_up=(k == 0))
            best[(fl, loop)] = min(best[(fl, loop)], t)
            print(f"  round {k + 1}: {fl:6s} FMUs, {loop:11s} loop {t * 1e6:8.1f} us per step", flush=True)
        t0 = time.perf_counter()
        res = simulate_phase(rs["python"].fleet, seconds, rs["python"].fleet.references, learning=True)
        mono = min(mono, (time.perf_counter() - t0) / res.steps)
        print(f"  round {k + 1}: monolithic engine     {mono * 1e6:8.1f} us per step", flush=True)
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
    print("per step: " + ", ".join(f"{fl} FMUs {loop} loop {best[(fl, loop)] * 1e6:.1f} us" for fl, loop in SIDES)
          + f"; monolithic engine {mono * 1e6:.1f} us")
    print(f"  native compiled / monolithic {best[('native', 'compiled')] / mono:.2f}x; python FMUs compiled / "
          f"interpreted loop {best[('python', 'compiled')] / best[('python', 'interpreted')]:.2f}x; native FMUs "
          f"compiled / interpreted loop {best[('native', 'compiled')] / best[('native', 'interpreted')]:.2f}x")
    with tempfile.TemporaryDirectory(prefix="cdl_flavours_") as tmp:
        runs = {side: Path(tmp) / f"{side[0]}-{side[1]}" for side in SIDES}
        m = {side: run("paper", "--flavour", side[0], "--loop", side[1], "--out", out) for side, out in runs.items()}
        mm = run("paper", "--engine", "monolithic", "--out", Path(tmp) / "mono")
        ref = ("python", "interpreted")
        gap = max(rel_gap(m[side], m[ref], runs[side], runs[ref]) for side in SIDES if side != ref)
    w = {side: m[side]["wall_time_s"] for side in SIDES}
    print("paper run (260,000 steps): " + ", ".join(f"{fl} FMUs {loop} loop {w[(fl, loop)]:.1f} s"
                                                   for fl, loop in SIDES)
          + f"; monolithic engine {mm['wall_time_s']:.1f} s")
    print(f"  native compiled / monolithic {w[('native', 'compiled')] / mm['wall_time_s']:.2f}x (claim <= 2); python "
          f"FMUs compiled / interpreted loop {w[('python', 'compiled')] / w[('python', 'interpreted')]:.2f}x "
          f"(claim <= 0.6); "
          f"native FMUs compiled / interpreted loop {w[('native', 'compiled')] / w[('native', 'interpreted')]:.2f}x")
    print(f"  tracking RMS and W_bar of every run apart from the python FMUs' interpreted-loop run by {gap:.1e} "
          f"relative at most")


if __name__ == "__main__":
    main()
