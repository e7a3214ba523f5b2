"""Stepping order and step size: largest position gap to the monolithic engine over 2 s
(two vehicles, start-up transient included), feedthrough-first against Jacobi.

    python benchmarks/stepping_order.py
"""
import numpy as np

from cdl_fmu.monolithic import simulate_phase
from orchestrator.fleet import run_cosim_phase
from orchestrator.fmu_cache import load_models
from orchestrator.scenario import builtin, with_overrides


def two(step, stepping):
    return with_overrides(builtin("pair"), step=step, t_learn=2.0, t_exp=0.0, wbar_window=1.0, stepping=stepping)


def main():
    models = None
    print(f"{'step [ms]':>9} {'feedthrough [mm]':>17} {'jacobi [mm]':>12} {'jacobi/ft':>10}")
    for h in (4e-3, 2e-3, 1e-3, 5e-4):
        gaps = []
        for st in ("feedthrough", "jacobi"):
            rs = two(h, st)
            models = models or load_models(rs, quiet=True)
            co = run_cosim_phase(rs, models, 2.0, learning=True, references=rs.reference)
            mono = simulate_phase(rs.fleet, 2.0, rs.fleet.references, learning=True, record_interval=0.02)
            gaps.append(max(np.max(np.abs(co.series[f"plant_{i}.{v}"] - mono.series[f"plant_{i}.{v}"]))
                            for i in (1, 2) for v in ("x", "y")))
        print(f"{h * 1e3:>9.1f} {gaps[0] * 1e3:>17.3f} {gaps[1] * 1e3:>12.3f} {gaps[1] / gaps[0]:>10.2f}")


if __name__ == "__main__":
    main()
