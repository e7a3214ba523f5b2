"""Hosts: microseconds per FMU-step in a C host and in fmpy, our FMI binary against PythonFMU's.

One FMU-step is what a master does at the least: one fmi2SetReal, one fmi2DoStep, one
fmi2GetReal. Measured, all in this run:

* a trivial slave (one input, one output, ``y = u``), built twice from the same script: once
  by plain PythonFMU (its C++ wrapper), once with our binary (``cdl_fmu.build.build_script``);
* our UnicyclePlant in both flavours, Python (the slave's own work included) and native (the equations in C).

Hosts: ``host_bench.c`` (a plain C program, -ldl only) and a Python loop over fmpy's raw
ctypes functions (as our master calls them). PythonFMU's binary cannot load in a C host
without its recipe (LD_PRELOAD of libpython, PYTHONHOME, PYTHONPATH), which is given to it
here, and only to it. Each configuration runs in a fresh process, 3 rounds interleaved; the
fastest round is reported, every round is printed, and the process's exit status too.

    python benchmarks/hosts.py [--steps N] [--rounds R]
"""
import argparse
import os
import subprocess
import sys
import sysconfig
import tempfile
import textwrap
import zipfile
from pathlib import Path

HERE = Path(__file__).resolve().parent

from _common import TRIVIAL  # noqa: E402 (the floor's slave, built twice here)

FMPY = textwrap.dedent('''
    import ctypes, sys, time
    from fmpy import read_model_description, extract
    from fmpy.fmi2 import FMU2Slave
    path, name, vin, vout, steps = sys.argv[1], sys.argv[2], int(sys.argv[3]), int(sys.argv[4]), int(sys.argv[5])
    md = read_model_description(path)
    f = FMU2Slave(guid=md.guid, unzipDirectory=extract(path), modelIdentifier=name, instanceName="bench")
    f.instantiate(); f.setupExperiment(startTime=0.0); f.enterInitializationMode(); f.exitInitializationMode()
    get, set_, step = (f._functions[k] for k in ("fmi2GetReal", "fmi2SetReal", "fmi2DoStep"))
    c = f.component
    vi, vo = (ctypes.c_uint * 1)(vin), (ctypes.c_uint * 1)(vout)
    u, y = (ctypes.c_double * 1)(), (ctypes.c_double * 1)()
    warm = steps // 10
    for k in range(warm + steps):
        if k == warm:
            t0 = time.perf_counter()
        u[0] = 1e-3 * (k % 7)
        if set_(c, vi, 1, u) > 1 or step(c, k * 1e-3, 1e-3, 1) > 1 or get(c, vo, 1, y) > 1:
            raise SystemExit(f"call failed at {k}")
    print("us_per_step %.3f last_output %.17g" % ((time.perf_counter() - t0) / steps * 1e6, y[0]))
''')


def build(tmp: Path):
    """(label, fmu, model, input vr, output vr) of the four FMUs."""
    from fmpy import read_model_description
    from pythonfmu.builder import FmuBuilder

    from cdl_fmu.build import build_fmu, build_script

    script = tmp / "trivial_host.py"
    script.write_text(TRIVIAL)
    theirs = Path(FmuBuilder.build_FMU(script, dest=tmp / "pythonfmu"))
    ours = build_script(script, tmp / "ours" / "Trivial.fmu")
    plant = build_fmu("UnicyclePlant", tmp / "ours")
    native = build_fmu("UnicyclePlant", tmp / "native", flavour="native", quiet=True)
    out = []
    for label, fmu, model, vin, vout in (("trivial, PythonFMU's binary", theirs, "Trivial", "u", "y"),
                                         ("trivial, our binary", ours, "Trivial", "u", "y"),
                                         ("UnicyclePlant, our binary", plant, "UnicyclePlant", "tau_right", "x"),
                                         ("UnicyclePlant, native", native, "UnicyclePlant", "tau_right", "x")):
        vr = {v.name: v.valueReference for v in read_model_description(str(fmu)).modelVariables}
        out.append((label, fmu, model, vr[vin], vr[vout]))
    return out


def pythonfmu_recipe() -> dict:
    """What PythonFMU's binary needs in a non-Python host (fmus/README.md of earlier versions)."""
    import numpy

    lib = os.path.join(sysconfig.get_config_var("LIBDIR"), sysconfig.get_config_var("LDLIBRARY"))
    site = os.path.dirname(os.path.dirname(numpy.__file__))
    return {"LD_PRELOAD": lib, "PYTHONHOME": sys.base_prefix, "PYTHONPATH": site}


def c_run(host: Path, fmu: Path, model: str, vin: int, vout: int, steps: int, work: Path, recipe: bool):
    d = work / f"{fmu.stem}-{fmu.parent.name}-x"
    if not d.exists():
        with zipfile.ZipFile(fmu) as zf:
            zf.extractall(d)
    so = d / "binaries" / "linux64" / f"{model}.so"
    so.chmod(0o755)
    from fmpy import read_model_description

    guid = read_model_description(str(fmu)).guid
    env = {k: v for k, v in os.environ.items() if k not in ("LD_PRELOAD", "PYTHONHOME", "PYTHONPATH")}
    if recipe:
        env.update(pythonfmu_recipe())
    r = subprocess.run([str(host), str(so), guid, (d / "resources").as_uri(), str(vin), str(vout), str(steps)],
                       capture_output=True, text=True, env=env, timeout=600)
    return r


def py_run(fmu: Path, model: str, vin: int, vout: int, steps: int):
    return subprocess.run([sys.executable, "-c", FMPY, str(fmu), model, str(vin), str(vout), str(steps)],
                          capture_output=True, text=True, timeout=600)


def parse(r):
    if r.returncode != 0 or not r.stdout.startswith("us_per_step"):
        return None
    return float(r.stdout.split()[1])


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--steps", type=int, default=100_000)
    ap.add_argument("--rounds", type=int, default=3)
    args = ap.parse_args()
    from fmpy import __file__ as fmpy_file

    with tempfile.TemporaryDirectory(prefix="cdl_hosts_") as tmp:
        tmp = Path(tmp)
        host = tmp / "host_bench"
        subprocess.run(["cc", "-O2", f"-I{Path(fmpy_file).parent / 'c-code'}", "-o", str(host),
                        str(HERE / "host_bench.c"), "-ldl"], check=True)
        fmus = build(tmp)
        best, exits = {}, {}
        for rnd in range(1, args.rounds + 1):
            for label, fmu, model, vin, vout in fmus:
                recipe = "PythonFMU" in label
                for hname in ("C host", "fmpy"):
                    if hname == "C host":
                        r = c_run(host, fmu, model, vin, vout, args.steps, tmp, recipe)
                    else:
                        r = py_run(fmu, model, vin, vout, args.steps)
                    us = parse(r)
                    key = (label, hname)
                    exits.setdefault(key, []).append(r.returncode)
                    if us is not None:
                        best[key] = min(best.get(key, us), us)
                    print(f"round {rnd}: {label:28s} {hname:7s} "
                          + (f"{us:8.2f} us/FMU-step" if us is not None else f"failed ({r.stderr.strip()[-120:]})")
                          + f"  exit {r.returncode}", flush=True)
        print()
        print("| FMU | C host [us/FMU-step] | fmpy [us/FMU-step] | C host / fmpy | exit statuses (C host; fmpy) |")
        print("|---|---|---|---|---|")
        def fmt(v):
            return f"{v:.2f}" if v is not None else "failed"

        for label, *_ in fmus:
            c, p = best.get((label, "C host")), best.get((label, "fmpy"))
            ratio = f"{c / p:.2f}" if c and p else "-"
            env = " (with LD_PRELOAD, PYTHONHOME, PYTHONPATH in the C host)" if "PythonFMU" in label else ""
            print(f"| {label}{env} "
                  f"| {fmt(c)} | {fmt(p)} | {ratio} | {exits[(label, 'C host')]}; {exits[(label, 'fmpy')]} |")


if __name__ == "__main__":
    main()
