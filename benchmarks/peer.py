"""Peer: our master against libcosim (OSP, C++) on the same system: the paper fleet exported as SSP.

Both run the identical SSP archive (16 FMU instances + the exchange FMU) for the same simulated
time and step; the ratio is measured in this run, and so is the agreement of the final positions
and weights (libcosim against our Jacobi and our feedthrough-first orders).

    python benchmarks/peer.py [--seconds S]
"""
import argparse
import tempfile
import time
from pathlib import Path

from _common import scenario

from orchestrator.fmu_cache import ensure_built
from orchestrator.pipeline import SspSettings, run_ssp
from orchestrator.ssp import export_ssp


def agreement(ex, obs, csv_path, n):
    """(largest |position| gap [m], relative L2 gap of all W_hat) between libcosim and one of our runs."""
    import csv

    import numpy as np

    with open(csv_path) as f:
        header = next(csv.reader(f))
    last = dict(zip(header, np.loadtxt(csv_path, delimiter=",", skiprows=1, ndmin=2)[-1]))
    infos = {s.name.decode(): s.index for s in ex.slave_infos()}
    wn = [f"W_hat[{k},{j}]" for k in range(1, 26) for j in (1, 2)]
    dp, W_lc, W_us = 0.0, [], []
    for i in range(1, n + 1):
        for comp, names in ((f"plant_{i}", ["x", "y"]), (f"controller_{i}", wn)):
            idx = infos[comp]
            vr = {v.name.decode(): v.reference for v in ex.slave_variables(idx)}
            vals = obs.last_real_values(idx, [vr[m] for m in names])
            ours = [last[f"{comp}.{m}"] for m in names]
            if comp.startswith("plant"):
                dp = max(dp, max(abs(x - y) for x, y in zip(vals, ours)))
            else:
                W_lc += vals
                W_us += ours
    W_lc, W_us = np.array(W_lc), np.array(W_us)
    return dp, float(np.linalg.norm(W_us - W_lc) / np.linalg.norm(W_lc))


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--seconds", type=float, default=10.0)
    a = ap.parse_args()
    from libcosimpy.CosimExecution import CosimExecution
    from libcosimpy.CosimLogging import CosimLogLevel, log_output_level
    from libcosimpy.CosimObserver import CosimObserver

    log_output_level(CosimLogLevel.ERROR)
    rs = scenario("paper", t_learn=a.seconds, wbar_window=a.seconds / 2)
    with tempfile.TemporaryDirectory() as tmp:
        ssp = export_ssp(rs, Path(tmp) / "paper.ssp", ensure_built(quiet=True), "learning")
        steps = int(round(a.seconds / 1e-3))
        t0 = time.perf_counter()
        run_ssp(ssp, Path(tmp) / "ours", ssp=SspSettings(stepping="jacobi"))
        ours_j = (time.perf_counter() - t0) / steps
        t0 = time.perf_counter()
        run_ssp(ssp, Path(tmp) / "ours_ft")
        ours = (time.perf_counter() - t0) / steps
        ex = CosimExecution.from_ssp_file(str(ssp), step_size=int(1e6))
        obs = CosimObserver.create_last_value()
        ex.add_observer(obs)
        t0 = time.perf_counter()
        ex.simulate_until(int(a.seconds * 1e9))
        lc = (time.perf_counter() - t0) / steps
        gaps = {name: agreement(ex, obs, Path(tmp) / name / "ssp.csv", rs.n) for name in ("ours", "ours_ft")}
    print(f"libcosim (fixed-step, Jacobi):        {lc * 1e6:8.1f} us per step")
    print(f"our master, feedthrough-first:        {ours * 1e6:8.1f} us per step  ({lc / ours:.2f}x faster)")
    print(f"our master, Jacobi (same algorithm):  {ours_j * 1e6:8.1f} us per step  ({lc / ours_j:.2f}x faster)")
    for name, label in (("ours", "Jacobi"), ("ours_ft", "feedthrough-first")):
        dp, dw = gaps[name]
        print(f"after {a.seconds:g} s, libcosim vs our {label}: max position gap {dp * 1e3:.3g} mm, "
              f"W_hat relative L2 gap {dw * 100:.3g} %")


if __name__ == "__main__":
    main()
