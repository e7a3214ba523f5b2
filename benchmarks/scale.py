"""Scale: wall time per vehicle-step of the fleet scenario at 4, 16, 64 and 256 vehicles.

The sizes are timed in interleaved rounds (the same four FMUs, loaded once), and the fastest
round of each size is kept; RSS is read after each size's first round.

    python benchmarks/scale.py [--seconds S] [--sizes 4 16 64 256] [--rounds 3] [--flavour F] [--loop L] [--no-gc]

``--no-gc`` disables Python's garbage collector after the FMUs are loaded (whether its passes over many Python
slaves are what grows with the fleet).
"""
import argparse
import gc

from _common import rss_mib, scenario, time_cosim

from orchestrator.fmi_master.execution import FORMER_LOOP_NAMES, LOOPS
from orchestrator.fmu_cache import load_models
from orchestrator.scenario import with_overrides


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--seconds", type=float, default=1.0)
    ap.add_argument("--sizes", type=int, nargs="+", default=[4, 16, 64, 256])
    ap.add_argument("--rounds", type=int, default=3)
    ap.add_argument("--flavour", choices=("python", "native"), default="python")
    ap.add_argument("--loop", choices=LOOPS, type=lambda s: FORMER_LOOP_NAMES.get(s, s), default="compiled",
                    help="compiled (default) or interpreted (formerly python)")
    ap.add_argument("--no-gc", action="store_true", help="disable the garbage collector for the timed runs")
    a = ap.parse_args()
    scenarios = {n: with_overrides(scenario("fleet", n, t_learn=20.0, wbar_window=10.0), flavour=a.flavour)
                 for n in a.sizes}
    models = load_models(scenarios[a.sizes[0]], quiet=True)
    if a.no_gc:
        gc.disable()
    best, rss, rounds = {}, {}, {n: [] for n in a.sizes}
    for k in range(a.rounds):  # interleaved, so a slow spell of the machine hits every size
        for n in a.sizes:
            per_step = time_cosim(scenarios[n], a.seconds, models, warm_up=(k == 0), loop=a.loop)[0]
            rounds[n].append(per_step / n)
            best[n] = min(best.get(n, per_step), per_step)
            rss.setdefault(n, rss_mib())
    base = best[a.sizes[0]] / a.sizes[0]
    print(f"{'vehicles':>8} {'us/step':>10} {'us/vehicle-step':>16} {'ratio to 4':>10} {'RSS MiB':>8}  rounds "
          f"(us/vehicle-step)")
    for n in a.sizes:
        pv = best[n] / n
        print(f"{n:>8} {best[n] * 1e6:>10.1f} {pv * 1e6:>16.1f} {pv / base:>10.2f} {rss[n]:>8.0f}  "
              f"{', '.join(f'{x * 1e6:.1f}' for x in rounds[n])}")
    print(f"({a.flavour} FMUs, {a.loop} loop{', no garbage collector' if a.no_gc else ''}; fastest of {a.rounds} rounds per size, {a.seconds:g} s simulated "
          f"each)")


if __name__ == "__main__":
    main()
