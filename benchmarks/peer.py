"""Peer: our master against libcosim (OSP, C++) on the same system: the paper fleet exported as SSP.

Both run the identical SSP archive (16 FMU instances + the exchange FMU) for the same simulated
time and step; the ratio is measured in this run.

    python benchmarks/peer.py [--seconds S]
"""
import argparse
import tempfile
import time
from pathlib import Path

from _common import scenario

from orchestrator.fmu_cache import ensure_built
from orchestrator.ssp import export_ssp, run_ssp


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--seconds", type=float, default=5.0)
    a = ap.parse_args()
    from libcosimpy.CosimExecution import CosimExecution
    from libcosimpy.CosimLogging import CosimLogLevel, log_output_level

    log_output_level(CosimLogLevel.ERROR)
    rs = scenario("paper", t_learn=a.seconds, wbar_window=a.seconds / 2)
    with tempfile.TemporaryDirectory() as tmp:
        ssp = export_ssp(rs, Path(tmp) / "paper.ssp", ensure_built(quiet=True), "learning")
        steps = int(round(a.seconds / 1e-3))
        t0 = time.perf_counter()
        run_ssp(ssp, Path(tmp) / "ours", stepping="jacobi")
        ours_j = (time.perf_counter() - t0) / steps
        t0 = time.perf_counter()
        run_ssp(ssp, Path(tmp) / "ours_ft")
        ours = (time.perf_counter() - t0) / steps
        ex = CosimExecution.from_ssp_file(str(ssp), step_size=int(1e6))
        t0 = time.perf_counter()
        ex.simulate_until(int(a.seconds * 1e9))
        lc = (time.perf_counter() - t0) / steps
    print(f"libcosim (fixed-step, Jacobi):        {lc * 1e6:8.1f} us per step")
    print(f"our master, feedthrough-first:        {ours * 1e6:8.1f} us per step  ({lc / ours:.2f}x faster)")
    print(f"our master, Jacobi (same algorithm):  {ours_j * 1e6:8.1f} us per step  ({lc / ours_j:.2f}x faster)")


if __name__ == "__main__":
    main()
