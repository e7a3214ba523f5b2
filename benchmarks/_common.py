"""Shared helpers of the benchmarks: load the FMUs once, time a co-simulation phase."""
from __future__ import annotations

import textwrap
import time
from pathlib import Path

from orchestrator.fleet import run_cosim_phase
from orchestrator.fmu_cache import load_models
from orchestrator.scenario import builtin, with_overrides

#: a trivial PythonFMU slave (one input, one output, a do_step that copies one to the other): the
#: FMI-call floor of floor.py, and the per-call cost of hosts.py
TRIVIAL = textwrap.dedent('''
    from pythonfmu import Fmi2Causality, Fmi2Slave, Real


    class Trivial(Fmi2Slave):
        def __init__(self, **kwargs):
            super().__init__(**kwargs)
            self.u = 0.0
            self.y = 0.0
            self.register_variable(Real("u", causality=Fmi2Causality.input))
            self.register_variable(Real("y", causality=Fmi2Causality.output))

        def do_step(self, current_time, step_size):
            self.y = self.u
            return True
''')

def scenario(name="paper", vehicles=None, **sim):
    return with_overrides(builtin(name, vehicles), **sim)


def time_cosim(rs, duration, models=None, stepping=None, warm_up=True, loop=None):
    """Wall time per communication step of the stepping loop of a learning phase of the given duration
    (instantiation and initialisation excluded: timed from the end of the first step to the end of the
    last; the compiled loop reports once a block). A short untimed run comes first: the first run in a process
    loads the compiled kernels."""
    models = models or load_models(rs, quiet=True)
    if warm_up:
        run_cosim_phase(rs, models, 0.1, learning=True, references=rs.reference, algorithm=stepping, loop=loop)
    marks = []

    def progress(t):
        marks.append((t, time.perf_counter()))

    res = run_cosim_phase(rs, models, duration, learning=True, references=rs.reference, algorithm=stepping,
                          progress=progress, loop=loop)
    (t0, w0), (t1, w1) = marks[0], marks[-1]  # one mark per point (interpreted loop) or per block (compiled loop)
    return (w1 - w0) / round((t1 - t0) / rs.fleet.step), res, models


def rss_mib() -> float:
    for line in Path("/proc/self/status").read_text().splitlines():
        if line.startswith("VmRSS:"):
            return int(line.split()[1]) / 1024.0
    return float("nan")
