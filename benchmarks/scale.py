"""Scale: wall time per vehicle-step of the fleet scenario at 4, 16 and 64 vehicles.

    python benchmarks/scale.py [--seconds S]
"""
import argparse

from _common import rss_mib, scenario, time_cosim


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--seconds", type=float, default=1.0)
    ap.add_argument("--sizes", type=int, nargs="+", default=[4, 16, 64])
    a = ap.parse_args()
    base = None
    print(f"{'vehicles':>8} {'us/step':>10} {'us/vehicle-step':>16} {'ratio to 4':>10} {'RSS MiB':>8}")
    for n in a.sizes:
        rs = scenario("fleet", n, t_learn=20.0, wbar_window=10.0)
        per_step, _, models = time_cosim(rs, a.seconds)
        for m in models.values():
            m.cleanup()
        pv = per_step / n
        base = base or pv
        print(f"{n:>8} {per_step * 1e6:>10.1f} {pv * 1e6:>16.1f} {pv / base:>10.2f} {rss_mib():>8.0f}")


if __name__ == "__main__":
    main()
