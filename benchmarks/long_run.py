"""Long run: the paper fleet for 2,000 simulated seconds, resident memory sampled along the way.

Passes when the RSS after the first simulated minute grows by at most 5 %.

    python benchmarks/long_run.py [--seconds 2000]
"""
import argparse
import sys
import time

from _common import rss_mib, scenario

from orchestrator.fleet import run_cosim_phase
from orchestrator.fmu_cache import load_models


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--seconds", type=float, default=2000.0)
    ap.add_argument("--every", type=float, default=100.0, help="sample interval, simulated seconds")
    a = ap.parse_args()
    rs = scenario("paper", t_learn=a.seconds)
    models = load_models(rs, quiet=True)
    samples = []
    t_wall = time.perf_counter()

    def progress(t):
        if not samples or t - samples[-1][0] >= a.every - 1e-9:
            samples.append((t, rss_mib()))

    run_cosim_phase(rs, models, a.seconds, learning=True, references=rs.reference, progress=progress)
    wall = time.perf_counter() - t_wall
    print(f"{'sim time [s]':>12} {'RSS [MiB]':>10}")
    for t, r in samples:
        print(f"{t:>12.0f} {r:>10.1f}")
    print(f"after the run (series returned, instances freed): {rss_mib():.1f} MiB")
    ref = next(r for t, r in samples if t >= 60.0)
    peak = max(r for t, r in samples if t >= 60.0)
    growth = (peak - ref) / ref
    print(f"wall {wall:.0f} s; RSS growth after the first minute (peak during the run): {growth * 100:+.2f} % "
          f"(limit +5 %)")
    sys.exit(0 if growth <= 0.05 else 1)


if __name__ == "__main__":
    main()
