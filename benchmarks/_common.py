"""Shared helpers of the benchmarks: load the FMUs once, time a co-simulation phase."""
from __future__ import annotations

import time
from pathlib import Path

from orchestrator.fleet import run_cosim_phase
from orchestrator.fmu_cache import load_models
from orchestrator.scenario import builtin, with_overrides


def scenario(name="paper", vehicles=None, **sim):
    return with_overrides(builtin(name, vehicles), **sim)


def time_cosim(rs, duration, models=None, stepping=None):
    """Wall time per communication step of a learning phase of the given duration."""
    models = models or load_models(rs, quiet=True)
    t0 = time.perf_counter()
    res = run_cosim_phase(rs, models, duration, learning=True, references=rs.reference, algorithm=stepping)
    wall = time.perf_counter() - t0
    return wall / res.steps, res, models


def rss_mib() -> float:
    for line in Path("/proc/self/status").read_text().splitlines():
        if line.startswith("VmRSS:"):
            return int(line.split()[1]) / 1024.0
    return float("nan")
