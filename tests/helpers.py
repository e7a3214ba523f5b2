"""What tests in several folders share: the CLI run as a user runs it (a real subprocess), its one-line errors,
a short run's flags and a two-vehicle scenario, ``mpiexec``, and an FMU instance started through the master's
loader."""
from __future__ import annotations

import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

__all__ = ["SHORT", "QUICK", "GOOD", "FAULTY", "faulty_scenario", "cli", "assert_bad", "assert_cli_error", "MPIEXEC",
           "unserialisable_fmu",
           "needs_mpi", "mpirun", "start_instance"]

#: a short paper-like run: 1 s of learning, a 0.5 s W_bar window, 0.5 s of experience, 2 ms steps
SHORT = ["--t-learn", "1", "--window", "0.5", "--t-exp", "0.5", "--step", "0.002", "--quiet"]
#: a shorter one, at the scenario's own step, without figures: for what only needs a run to happen
QUICK = ["--t-learn", "0.4", "--window", "0.2", "--t-exp", "0.2", "--quiet", "--no-figures"]

#: a valid two-vehicle scenario file, for tests that change one thing in it
GOOD = """
name = "t"
[simulation]
step = 0.002
t_learn = 1.0
t_exp = 0.5
wbar_window = 0.5
[graph]
edges = [[1, 2]]
[[vehicles]]
reference = { a_x = 1.0, a_y = 2.0 }
[[vehicles]]
reference = { a_x = 2.0, a_y = 1.0 }
"""


#: a plant slave that fails on purpose at 0.05 s (``fault``: raise, nan or discard), to build with
#: ``cdl_fmu.build.build_script``
FAULTY = '''
import math
from cdl_fmu.slaves.unicycle_plant import UnicyclePlant as Fmi2Slave

FAULT = "{fault}"
T_FAULT = 0.05


class UnicyclePlant(Fmi2Slave):
    """A plant that fails on purpose at T_FAULT: {fault}."""

    def _step(self, t, h):
        if t >= T_FAULT:
            if FAULT == "raise":
                raise RuntimeError("deliberate failure inside do_step")
            if FAULT == "nan":
                self.state[0] = math.nan
        super()._step(t, h)
        if t >= T_FAULT and FAULT == "nan":
            self._out[:] = math.nan

    def do_step(self, current_time, step_size):
        ok = super().do_step(current_time, step_size)
        return not (FAULT == "discard" and current_time >= T_FAULT) and ok
'''


def faulty_scenario(tmp_path, extra="", t_learn=1.0):
    """GOOD as a file named "faulty", with this learning length, a 10 ms recording interval and ``extra``."""
    f = tmp_path / "s.toml"
    f.write_text(GOOD.replace('name = "t"', 'name = "faulty"').replace("t_learn = 1.0", f"t_learn = {t_learn}")
                 .replace("wbar_window = 0.5", "wbar_window = 0.5\noutput_interval = 0.01") + extra)
    return f


def without_times(d):
    """A metrics.json's dict without CVODE's time split (``work.time_s``, per phase: measured times, as
    ``wall_time_s`` is): what two runs of one scenario must agree on."""
    if isinstance(d, dict):
        return {k: without_times(v) for k, v in d.items() if k != "time_s"}
    return d


def cli(*args, cwd=None, timeout=300):
    """``python -m orchestrator ARGS`` in a fresh process, its output captured."""
    env = dict(os.environ)
    return subprocess.run([sys.executable, "-m", "orchestrator", *map(str, args)], capture_output=True, text=True,
                          cwd=cwd, env=env, timeout=timeout)


def assert_bad(r, *needles):
    """Bad input as the CLI must answer it: exit 2, one line on stderr holding every needle, no traceback."""
    assert r.returncode == 2, (r.returncode, r.stdout, r.stderr)
    lines = [x for x in r.stderr.splitlines() if x.strip()]
    assert len(lines) == 1, r.stderr
    assert "Traceback" not in r.stderr
    for n in needles:
        assert n in lines[0], lines[0]


def assert_cli_error(r, *needles):
    """``assert_bad``, the line being the CLI's own error ("cdl-cosim: error: ...")."""
    assert_bad(r, *needles)
    assert r.stderr.strip().startswith("cdl-cosim: error: "), r.stderr


MPIEXEC = shutil.which("mpiexec", path=str(Path(sys.executable).parent)) or shutil.which("mpiexec")
needs_mpi = pytest.mark.skipif(MPIEXEC is None, reason="no mpiexec (pip install 'cdl-fmu[mpi]': mpi4py and mpich)")


def mpirun(n, *args, timeout=300):
    """``mpiexec -n N python -m orchestrator ARGS``, its output captured."""
    return subprocess.run([MPIEXEC, "-n", str(n), sys.executable, "-m", "orchestrator", *map(str, args)],
                          capture_output=True, text=True, timeout=timeout, env=dict(os.environ))


def start_instance(model, name, params=None, strings=None, inputs=None):
    """An instance of a loaded model (``orchestrator.fmi_master.loader``), set up at t = 0 with these values and
    out of initialization."""
    from orchestrator.fmi_master.instances import instance

    inst = instance(model, name)
    inst.instantiate()
    inst.setup(0.0)
    inst.set_values(params or {})
    inst.set_strings(strings or {})
    inst.set_values(inputs or {})
    inst.exit_init()
    return inst


def unserialisable_fmu(fmu: Path, out: Path) -> Path:
    """A copy of an FMU whose modelDescription says it cannot serialise its state (a third-party FMU's way)."""
    import re
    import zipfile

    with zipfile.ZipFile(fmu) as src, zipfile.ZipFile(out, "w", zipfile.ZIP_DEFLATED) as dst:
        for info in src.infolist():
            data = src.read(info)
            if info.filename == "modelDescription.xml":
                data = re.sub(rb'canSerializeFMU[sS]tate="true"', b'canSerializeFMUstate="false"', data)
            dst.writestr(info, data)
    return out
