"""``cdl-cosim compare A B``: how two runs of the same scenario differ (e.g. cosim vs monolithic)."""
from __future__ import annotations

from pathlib import Path

import numpy as np

from .outputs import PHASES, read_metrics
from .scenario import ScenarioError
from .series import read_series, series_files
from .weights import read_npz

__all__ = ["compare_runs"]


def compare_runs(a: Path, b: Path) -> dict:
    """Per-vehicle relative differences of the tracking RMS of every common phase, the largest gap between the two
    runs' tracking errors over the phase's common recorded times (from their series, CSV or Parquet), and the
    relative L2 difference of each vehicle's W_bar, ||W_a - W_b|| / ||W_b||."""
    ma, mb = read_metrics(a), read_metrics(b)
    from .runner import describe

    out = {"a": str(a), "b": str(b), "engines": [ma.get("engine"), mb.get("engine")],
           "kinds": [describe(ma), describe(mb)]}
    for phase in PHASES:
        if phase in ma and phase in mb:
            ra, rb = np.array(ma[phase]["tracking_rms"]), np.array(mb[phase]["tracking_rms"])
            out[f"{phase}.tracking_rms_rel_diff"] = (np.abs(ra - rb) / rb).tolist()
    sa, sb = series_files(a), series_files(b)
    for phase in sorted(set(sa) & set(sb)):
        ea, eb = read_series(sa[phase]), read_series(sb[phase])
        ta, tb = ea["time"], eb["time"]
        common, ia, ib = np.intersect1d(ta, tb, return_indices=True)
        fa, fb = ea.field("tracking_error"), eb.field("tracking_error")
        if len(common) and fa.shape[1] == fb.shape[1]:
            out[f"{phase}.tracking_error_max_gap_m"] = np.abs(fa[ia] - fb[ib]).max(axis=0).tolist()
    wa, wb = Path(a) / "weights.npz", Path(b) / "weights.npz"
    if wa.exists() and wb.exists():
        Wa, Wb = read_npz(wa)["W_bar"], read_npz(wb)["W_bar"]
        if Wa.shape != Wb.shape:
            raise ScenarioError(f"{wa}: W_bar shape {Wa.shape} differs from {wb}'s {Wb.shape}")
        n = Wa.shape[0]
        out["W_bar_rel_l2_diff"] = [float(np.linalg.norm(Wa[i] - Wb[i]) / np.linalg.norm(Wb[i])) for i in range(n)]
    return out
