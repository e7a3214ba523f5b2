"""Shared helpers of the benchmarks: load the FMUs once, time a co-simulation phase."""
from __future__ import annotations

import time
from pathlib import Path

from orchestrator.fleet import run_cosim_phase
from orchestrator.fmu_cache import load_models
from orchestrator.scenario import builtin, with_overrides


def scenario(name="paper", vehicles=None, **sim):
    return with_overrides(builtin(name, vehicles), **sim)


def time_cosim(rs, duration, models=None, stepping=None, warm_up=True):
    """Wall time per communication step of the stepping loop of a learning phase of the given duration
    (instantiation and initialisation excluded: timed from the end of the first step to the end of the
    last). A short untimed run comes first: the first run in a process loads the compiled kernels."""
    models = models or load_models(rs, quiet=True)
    if warm_up:
        run_cosim_phase(rs, models, 0.1, learning=True, references=rs.reference, algorithm=stepping)
    marks = []

    def progress(_t):
        marks.append(time.perf_counter())

    res = run_cosim_phase(rs, models, duration, learning=True, references=rs.reference, algorithm=stepping,
                          progress=progress)
    return (marks[-1] - marks[0]) / (len(marks) - 1), res, models


def rss_mib() -> float:
    for line in Path("/proc/self/status").read_text().splitlines():
        if line.startswith("VmRSS:"):
            return int(line.split()[1]) / 1024.0
    return float("nan")
