"""Helpers for the host tests: the C test host, its plan file, and the same loop on plain fmpy.

Everything here runs the FMUs the way a user's tool would: extracted archives, no project code
in the host process (the fmpy twin runs in a fresh interpreter with only fmpy imported).
"""
from __future__ import annotations

import os
import subprocess
import sys
import zipfile
from pathlib import Path
from typing import Dict

from orchestrator.fmu_cache import ROLES  # role -> model of the closed loop

#: every FMU we ship: the loop's four and the sensor
ALL = dict(ROLES, sensor="PoseSensor")
#: the FMUs of each flavour, by role
BY_FLAVOUR = {"python": ALL, "native": ALL}
LOOP_VARS = {
    "plant": ["x", "y", "theta", "tau_right", "tau_left"],
    "observer": ["x", "y", "theta", "v_hat", "omega_hat"],
    "controller": ["x", "y", "theta", "v_hat", "omega_hat", "x_r", "y_r", "theta_r", "v_r", "omega_r", "v_r_dot",
                   "omega_r_dot", "tau_right", "tau_left"],
    "reference": ["x_r", "y_r", "theta_r", "v_r", "omega_r", "v_r_dot", "omega_r_dot"],
}
#: a single, non-cooperative vehicle on a circle of radius 1 (v_r = omega_r = 1)
PARAMS = {"controller": {"degree": 0.0}}
HERE = Path(__file__).resolve().parent
#: no Python hints of any kind reach the hosts
CLEAN_ENV = {k: v for k, v in os.environ.items()
             if k not in ("LD_PRELOAD", "PYTHONHOME", "PYTHONPATH", "LD_LIBRARY_PATH", "CDL_FMU_PYTHON")}


def fmi_headers() -> Path:
    import fmpy

    return Path(fmpy.__file__).resolve().parent / "c-code"


def compile_host(out: Path, fmi3: bool = False, cc: str = "cc") -> Path:
    """Compile tests/hosts/c_host.c with the system compiler (-ldl -lpthread only); ``fmi3``: its FMI 3.0 build;
    ``cc``: another compiler (a cross compiler)."""
    cmd = [cc, "-std=c11", "-O2", "-Wall", "-Wno-format-truncation", *(["-DHOST_FMI3"] if fmi3 else []),
           f"-I{fmi_headers()}", "-o", str(out), str(HERE / "c_host.c"), "-ldl", "-lpthread"]
    subprocess.run(cmd, check=True, capture_output=True, text=True)
    return out


def extract(fmu: Path, dest: Path) -> Path:
    dest.mkdir(parents=True, exist_ok=True)
    with zipfile.ZipFile(fmu) as zf:
        zf.extractall(dest)
    for so in (dest / "binaries").glob("*/*.so"):
        so.chmod(0o755)
    return dest


def _size(variable) -> int:
    """How many values a variable holds (FMI 3.0 arrays: the product of their fixed dimensions)."""
    n = 1
    for d in getattr(variable, "dimensions", None) or []:
        n *= int(d.start)
    return n


def model_info(fmu_dir: Path, roles: Dict[str, str] = ALL) -> Dict[str, dict]:
    from fmpy import read_model_description

    out = {}
    for role, name in roles.items():
        md = read_model_description(str(fmu_dir / f"{name}.fmu"))
        out[role] = {"guid": md.guid, "vr": {v.name: v.valueReference for v in md.modelVariables},
                     "nx": sum(_size(d.variable) for d in md.derivatives) if md.modelExchange is not None else 0}
    return out


def write_plan(fmu_dir: Path, work: Path, roles: Dict[str, str] = ALL) -> Path:
    """Extract the FMUs under ``work`` and write the C host's plan file."""
    info = model_info(fmu_dir, roles)
    lines = []
    for role, name in roles.items():
        d = extract(fmu_dir / f"{name}.fmu", work / role)
        lines.append(f"fmu {role} {d} {name} {info[role]['guid']}")
        lines += [f"vr {role} {v} {info[role]['vr'][v]}" for v in LOOP_VARS.get(role, [])]
        lines += [f"param {role} {info[role]['vr'][k]} {v!r}" for k, v in PARAMS.get(role, {}).items()]
        lines.append(f"nx {role} {info[role]['nx']}")
    plan = work / "plan.txt"
    plan.write_text("\n".join(lines) + "\n")
    return plan


#: the value references the loop scripts below feed through (part of their text)
LOOP_VRS = '''
REF = ["x_r", "y_r", "theta_r", "v_r", "omega_r", "v_r_dot", "omega_r_dot"]
CIN = ["x", "y", "theta", "v_hat", "omega_hat"] + REF
pose = [vr["plant"][k] for k in ("x", "y", "theta")]
ref_out = [vr["reference"][k] for k in REF]
obs_in = [vr["observer"][k] for k in ("x", "y", "theta")]
obs_out = [vr["observer"][k] for k in ("v_hat", "omega_hat")]
ctl_in = [vr["controller"][k] for k in CIN]
ctl_out = [vr["controller"][k] for k in ("tau_right", "tau_left")]
plant_in = [vr["plant"][k] for k in ("tau_right", "tau_left")]
'''

FMPY_LOOP = r'''
import sys
from fmpy import read_model_description, extract
from fmpy.fmi2 import FMU2Slave
ROLES = {roles!r}
PARAMS = {params!r}
steps = {steps}
fmus, vr = {{}}, {{}}
for role, name in ROLES.items():
    path = r"{fmu_dir}/" + name + ".fmu"
    md = read_model_description(path)
    vr[role] = {{v.name: v.valueReference for v in md.modelVariables}}
    f = FMU2Slave(guid=md.guid, unzipDirectory=extract(path), modelIdentifier=name, instanceName=role)
    f.instantiate(); f.setupExperiment(startTime=0.0); f.enterInitializationMode()
    p = PARAMS.get(role, {{}})
    if p:
        f.setReal([vr[role][k] for k in p], list(p.values()))
    f.exitInitializationMode()
    fmus[role] = f
P, O, C, R = (fmus[k] for k in ("plant", "observer", "controller", "reference"))
{loop_vrs}
h = 1e-3
out = []
for k in range(steps):
    t = k * h
    y = P.getReal(pose); ref = R.getReal(ref_out)
    O.setReal(obs_in, y); o = O.getReal(obs_out)
    C.setReal(ctl_in, y + o + ref); tau = C.getReal(ctl_out)
    P.setReal(plant_in, tau)
    if k % 50 == 0:
        out.append(" ".join("%.17g" % v for v in [t] + y + tau))
    for f in (P, O, C, R):
        f.doStep(t, h)
print("\n".join(out))
'''


def fmpy_loop(fmu_dir: Path, steps: int, cwd: Path) -> str:
    """The C host's loop on plain fmpy, in a fresh interpreter; its printed text."""
    script = FMPY_LOOP.format(roles=ROLES, params=PARAMS, steps=steps, fmu_dir=fmu_dir, loop_vrs=LOOP_VRS)
    r = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True, timeout=300, cwd=cwd,
                       env=CLEAN_ENV)
    assert r.returncode == 0, r.stderr[-3000:]
    return r.stdout


FMPY_ME_LOOP = r'''
import ctypes
import numpy as np
from fmpy import read_model_description, extract
from fmpy.fmi2 import FMU2Model
ROLES = {roles!r}
PARAMS = {params!r}
steps = {steps}
fmus, vr, nx, nxt = {{}}, {{}}, {{}}, {{}}
LOOP = ("plant", "observer", "controller", "reference")


def event(role, f, initial=False):
    if not initial:
        f.enterEventMode()
    needed = True
    while needed:
        needed, terminate, _, _, defined, at = f.newDiscreteStates()
        assert not terminate
    f.enterContinuousTimeMode()
    nxt[role] = at if defined else float("inf")


for role in LOOP:
    name = ROLES[role]
    path = r"{fmu_dir}/" + name + ".fmu"
    md = read_model_description(path)
    vr[role] = {{v.name: v.valueReference for v in md.modelVariables}}
    nx[role] = len(md.derivatives)
    f = FMU2Model(guid=md.guid, unzipDirectory=extract(path), modelIdentifier=name, instanceName=role)
    f.instantiate(); f.setupExperiment(startTime=0.0); f.enterInitializationMode()
    p = PARAMS.get(role, {{}})
    if p:
        f.setReal([vr[role][k] for k in p], list(p.values()))
    f.exitInitializationMode()
    event(role, f, initial=True)
    fmus[role] = f
P, O, C, R = (fmus[k] for k in LOOP)
{loop_vrs}
sl, at = {{}}, 0
for role in LOOP:
    sl[role] = slice(at, at + nx[role])
    at += nx[role]
Z, K = np.zeros(at), np.zeros((4, at))
ptr = lambda a: a.ctypes.data_as(ctypes.POINTER(ctypes.c_double))  # noqa: E731
for role in LOOP:
    if nx[role]:
        fmus[role].getContinuousStates(ptr(Z[sl[role]]), nx[role])


def feed():
    y = P.getReal(pose); ref = R.getReal(ref_out)
    O.setReal(obs_in, y); o = O.getReal(obs_out)
    C.setReal(ctl_in, y + o + ref); tau = C.getReal(ctl_out)
    P.setReal(plant_in, tau)
    return y, tau


def derivatives(k):
    for role in LOOP:
        if nx[role]:
            d = np.zeros(nx[role])
            fmus[role].getDerivatives(ptr(d), nx[role])
            K[k, sl[role]] = d


def stage(t, Zs, k):
    for role in LOOP:
        fmus[role].setTime(t)
        if nx[role]:
            x = np.ascontiguousarray(Zs[sl[role]])
            fmus[role].setContinuousStates(ptr(x), nx[role])
    feed()
    derivatives(k)


h = 1e-3
out = []
y, tau = feed()
for k in range(steps):
    t = k * h
    if k % 50 == 0:
        out.append(" ".join("%.17g" % v for v in [t] + y + tau))
    derivatives(0)
    stage(t + 0.5 * h, Z + 0.5 * h * K[0], 1)
    stage(t + 0.5 * h, Z + 0.5 * h * K[1], 2)
    stage(t + h, Z + h * K[2], 3)
    Z = Z + (h / 6.0) * (K[0] + 2.0 * K[1] + 2.0 * K[2] + K[3])
    for role in LOOP:
        f = fmus[role]
        f.setTime(t + h)
        if nx[role]:
            x = np.ascontiguousarray(Z[sl[role]])
            f.setContinuousStates(ptr(x), nx[role])
        enter, _ = f.completedIntegratorStep()
        if enter or t + h >= nxt[role]:
            event(role, f)
    y, tau = feed()
print("\n".join(out))
'''


def fmpy_me_loop(fmu_dir: Path, steps: int, cwd: Path) -> str:
    """The C host's model-exchange loop on plain fmpy (``FMU2Model``, RK4 at 1 ms, in a fresh interpreter); its
    printed text."""
    script = FMPY_ME_LOOP.format(roles=ROLES, params=PARAMS, steps=steps, fmu_dir=fmu_dir, loop_vrs=LOOP_VRS)
    r = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True, timeout=300, cwd=cwd,
                       env=CLEAN_ENV)
    assert r.returncode == 0, r.stderr[-3000:]
    return r.stdout


#: Python source that hides this checkout's cdl_fmu (the editable install's finder and the repository on
#: sys.path), so that a script sees only what the FMUs bring; format with repo=...
HIDE_CDL_FMU = """
import os, sys
sys.meta_path = [f for f in sys.meta_path if "editable" not in type(f).__name__.lower()
                 and "editable" not in getattr(f, "__module__", "")]
repo = os.path.realpath(r"{repo}")
sys.path = [p for p in sys.path if p not in ("", ".") and os.path.realpath(p) != repo]
import importlib.util
assert importlib.util.find_spec("cdl_fmu") is None, "cdl_fmu is still importable"
"""


def step_each(fmu_dir: Path, names, terminate: bool) -> str:
    """Python source of a plain fmpy script: each FMU of ``names`` in ``fmu_dir`` instantiated, initialized and
    stepped 10 times by 1 ms, then terminated if ``terminate``; never freed (the process exit does that)."""
    return f"""
from fmpy import read_model_description, extract
from fmpy.fmi2 import FMU2Slave
for name in {tuple(names)!r}:
    path = r"{fmu_dir}/" + name + ".fmu"
    md = read_model_description(path)
    f = FMU2Slave(guid=md.guid, unzipDirectory=extract(path), modelIdentifier=name, instanceName=name)
    f.instantiate(); f.setupExperiment(startTime=0.0); f.enterInitializationMode(); f.exitInitializationMode()
    for k in range(10):
        f.doStep(k * 1e-3, 1e-3)
    {"f.terminate()" if terminate else "pass"}
"""
