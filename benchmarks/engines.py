"""Engines: co-simulation (16 FMU instances) against the monolithic reference, same scenario and step.

    python benchmarks/engines.py [--seconds S] [--rounds R]

The co-simulation runs the default loop (compiled) with the default (Python) FMUs; the two engines are timed in
interleaved rounds and the fastest of each is kept.
"""
import argparse
import time

from _common import scenario, time_cosim

from cdl_fmu.monolithic import simulate_phase
from orchestrator.fmu_cache import load_models


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--seconds", type=float, default=5.0)
    ap.add_argument("--rounds", type=int, default=3)
    a = ap.parse_args()
    rs = scenario("paper", t_learn=20.0, wbar_window=10.0)
    models = load_models(rs, quiet=True)
    simulate_phase(rs.fleet, 0.1, rs.fleet.references, learning=True)  # warm-up (compiled evaluation)
    cosim, mono = [], []
    for k in range(a.rounds):
        cosim.append(time_cosim(rs, a.seconds, models, warm_up=(k == 0))[0])
        t0 = time.perf_counter()
        res = simulate_phase(rs.fleet, a.seconds, rs.fleet.references, learning=True)
        mono.append((time.perf_counter() - t0) / res.steps)
    c, m = min(cosim), min(mono)
    print(f"co-simulation: {c * 1e6:8.1f} us per step (rounds: {', '.join(f'{x * 1e6:.0f}' for x in cosim)})")
    print(f"monolithic:    {m * 1e6:8.1f} us per step (rounds: {', '.join(f'{x * 1e6:.0f}' for x in mono)})")
    print(f"ratio cosim / monolithic: {c / m:.2f}x (fastest of {a.rounds} rounds each)")


if __name__ == "__main__":
    main()
