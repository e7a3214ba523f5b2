"""Model exchange against the monolithic engine: the paper run, whole, side by side in one invocation.

    python benchmarks/model_exchange.py [--rounds R]

Runs ``cdl-cosim run paper --flavour native --interface-type me`` (the master integrating the native FMUs with one
RK4 across their states, compiled loop), ``cdl-cosim run paper --engine monolithic`` and, beside them,
``cdl-cosim run paper --flavour native`` (co-simulation), interleaved for R rounds (default 3), each in its own
process; compares the fastest ``wall_time_s`` of each (a shared machine's slow spells otherwise decide a ratio)
and prints every round, the per-step times (260,000 steps), the ratio the issue targets (model exchange <= the
monolithic engine) and how far model exchange's tracking RMS and W_bar are from the monolithic engine's.
"""
import argparse
import sys
import tempfile
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))
sys.path.insert(0, str(Path(__file__).resolve().parent))

from claims import rel_gap, run  # noqa: E402 (the same runs and comparison as the CI claims)

SIDES = {"model exchange": ("--flavour", "native", "--interface-type", "me"),
         "monolithic engine": ("--engine", "monolithic"),
         "native co-simulation": ("--flavour", "native")}


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--rounds", type=int, default=3)
    a = ap.parse_args()
    best = {k: float("inf") for k in SIDES}
    with tempfile.TemporaryDirectory(prefix="cdl_me_") as tmp:
        out = {k: Path(tmp) / k.replace(" ", "-") for k in SIDES}
        metrics = {}
        for r in range(a.rounds):
            for k, args in SIDES.items():
                metrics[k] = run("paper", *args, "--out", out[k])
                best[k] = min(best[k], metrics[k]["wall_time_s"])
                print(f"  round {r + 1}: {k:21s} {metrics[k]['wall_time_s']:6.1f} s", flush=True)
        gap = rel_gap(metrics["model exchange"], metrics["monolithic engine"], out["model exchange"],
                      out["monolithic engine"])
        steps = metrics["model exchange"]["steps"]
    for k in SIDES:
        print(f"{k}: {best[k]:.1f} s ({best[k] / steps * 1e6:.1f} us per step), fastest of {a.rounds}")
    ratio = best["model exchange"] / best["monolithic engine"]
    print(f"model exchange / monolithic engine {ratio:.2f}x (target <= 1); model exchange / native co-simulation "
          f"{best['model exchange'] / best['native co-simulation']:.2f}x; tracking RMS and W_bar {gap:.1e} relative "
          f"from the monolithic engine")
    return 0


if __name__ == "__main__":
    sys.exit(main())
