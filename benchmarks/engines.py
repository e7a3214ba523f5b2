"""Engines: co-simulation (16 FMU instances) against the monolithic reference, same scenario and step.

    python benchmarks/engines.py [--seconds S]
"""
import argparse
import time

from _common import scenario, time_cosim

from cdl_fmu.monolithic import simulate_phase


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--seconds", type=float, default=5.0)
    a = ap.parse_args()
    rs = scenario("paper", t_learn=20.0, wbar_window=10.0)
    per_step, _, _ = time_cosim(rs, a.seconds)
    simulate_phase(rs.fleet, 0.1, rs.fleet.references, learning=True)  # warm-up (compiled evaluation)
    t0 = time.perf_counter()
    res = simulate_phase(rs.fleet, a.seconds, rs.fleet.references, learning=True)
    mono = (time.perf_counter() - t0) / res.steps
    print(f"co-simulation: {per_step * 1e6:8.1f} us per step")
    print(f"monolithic:    {mono * 1e6:8.1f} us per step")
    print(f"ratio cosim / monolithic: {per_step / mono:.2f}x")


if __name__ == "__main__":
    main()
