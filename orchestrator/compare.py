"""``cdl-cosim compare A B``: how two runs of the same scenario differ (e.g. cosim vs monolithic)."""
from __future__ import annotations

from pathlib import Path

import numpy as np

from .fmi_master.errors import BadInput
from .outputs import PHASES, read_metrics
from .scenario import ScenarioError
from .series import read_series, series_files
from .weights import read_npz

__all__ = ["compare_runs", "CompareError"]


class CompareError(BadInput):
    """Two runs that cannot be compared (bad input: one line naming why)."""


def _phases(run: Path) -> dict:
    """A run folder's series of the scenario's phases (:data:`PHASES`), by phase; CompareError when it has none."""
    found = series_files(run)
    phases = {p: f for p, f in found.items() if p in PHASES}
    if not phases:
        what = f"only {', '.join(f.name for f in found.values())}, not a scenario run's phases" if found else \
            "no series at all"
        raise CompareError(f"{run}: no series of a phase to compare ({' or '.join(PHASES[:2])} .csv or .parquet): "
                           f"it holds {what}")
    return phases


def _vehicles(metrics: dict, phases: dict) -> int:
    """How many vehicles a run had: from its metrics.json (a phase's per-vehicle tracking RMS), else from a phase's
    series (its tracking errors' columns)."""
    for p in phases:
        rms = metrics.get(p, {}).get("tracking_rms") if isinstance(metrics.get(p), dict) else None
        if isinstance(rms, list):
            return len(rms)
    return read_series(next(iter(phases.values()))).field("tracking_error").shape[1]


def compare_runs(a: Path, b: Path) -> dict:
    """Per-vehicle relative differences of the tracking RMS of every common phase, the largest gap between the two
    runs' tracking errors over the phase's common recorded times (from their series, CSV or Parquet), and the
    relative L2 difference of each vehicle's W_bar, ||W_a - W_b|| / ||W_b||. Two runs it cannot compare are a
    CompareError naming why: a folder without a phase's series (an SSP run's, one with only metrics.json), fleets of
    different sizes, no phase in common."""
    ma, mb = read_metrics(a), read_metrics(b)
    sa, sb = _phases(a), _phases(b)
    na, nb = _vehicles(ma, sa), _vehicles(mb, sb)
    if na != nb:
        raise CompareError(f"{a} is a run of {na:,} vehicles and {b} of {nb:,}: compare compares two runs of one "
                           "fleet, vehicle by vehicle")
    shared = [p for p in PHASES if p in sa and p in sb]
    if not shared:
        raise CompareError(f"{a} ({', '.join(sa)}) and {b} ({', '.join(sb)}) have no phase in common")
    from .runner import describe

    out = {"a": str(a), "b": str(b), "engines": [ma.get("engine"), mb.get("engine")],
           "kinds": [describe(ma), describe(mb)]}
    for phase in PHASES:
        if phase in ma and phase in mb:
            ra, rb = np.array(ma[phase]["tracking_rms"]), np.array(mb[phase]["tracking_rms"])
            out[f"{phase}.tracking_rms_rel_diff"] = (np.abs(ra - rb) / rb).tolist()
    for phase in sorted(shared):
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
