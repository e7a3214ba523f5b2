"""The FMUs in hosts that are not our master, judged by the processes' exits and their numbers.

* a C host (``c_host.c``, compiled here with the system compiler; -ldl only) with no LD_PRELOAD,
  PYTHONHOME or PYTHONPATH: one vehicle's closed loop, bit-identical to the same loop on fmpy, in
  several exit and unload orders and with the instances stepped from threads;
* ecos (the ``ecospy`` wheel) on the exported ``pair`` SSP, against our Jacobi stepping;
* the misuse catalogue (``misuse.py``), each case in its own process;
* plain fmpy scripts: exit without freeing, ``simulate_fmu`` in sequence without cdl_fmu installed,
  two builds side by side;
* resident memory over instantiate/free cycles.
"""
import shutil
import subprocess
import sys
import zipfile
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import numpy as np
import pytest

from ..tools import ecos_executable
from . import hostlib
from .hostlib import ALL, CLEAN_ENV, HIDE_CDL_FMU, step_each

pytestmark = pytest.mark.integration
HERE = Path(__file__).resolve().parent
REPO = HERE.parents[1]
STEPS = 400


@pytest.fixture(scope="module")
def c_host(tmp_path_factory):
    if not shutil.which("cc"):
        pytest.fail("no C compiler (cc): the host tests need one, as the FMU build does")
    return hostlib.compile_host(tmp_path_factory.mktemp("host") / "c_host")


@pytest.fixture(scope="module", params=["python", "native"])
def flavoured(request):
    """(flavour, its FMU folder, its FMUs by role): the host tests run on both flavours."""
    name = "fmu_cache" if request.param == "python" else "native_fmus"
    return request.param, request.getfixturevalue(name), hostlib.BY_FLAVOUR[request.param]


@pytest.fixture(scope="module")
def plan(flavoured, tmp_path_factory):
    _, d, roles = flavoured
    return hostlib.write_plan(d, tmp_path_factory.mktemp("plan"), roles)


@pytest.fixture(scope="module")
def fmpy_text(flavoured, tmp_path_factory):
    return hostlib.fmpy_loop(flavoured[1], STEPS, tmp_path_factory.mktemp("fmpy"))


def _run(cmd, timeout=120, env=None, **kw):
    return subprocess.run([str(c) for c in cmd], capture_output=True, text=True, timeout=timeout,
                          env=CLEAN_ENV if env is None else env, **kw)


def test_our_binary_is_in_every_fmu(fmu_cache, tmp_path):
    for f in fmu_cache.glob("*.fmu"):
        with zipfile.ZipFile(f) as zf:
            names = zf.namelist()
            so = zf.read(f"binaries/linux64/{f.stem}.so")
        assert "resources/cdlfmu_layer.txt" in names and "resources/cdlfmu_boot.py" in names
        assert b"cdlfmu_layer.txt" in so and b"pythonfmu" not in so.lower()  # ours, not PythonFMU's wrapper
        (tmp_path / "x.so").write_bytes(so)
        dyn = subprocess.run(["readelf", "-d", str(tmp_path / "x.so")], capture_output=True, text=True).stdout
        needed = [line.split("[")[1].rstrip("]") for line in dyn.splitlines() if "(NEEDED)" in line]
        assert needed and not any("python" in n for n in needed), needed  # loads in any host
        assert "(FLAGS_1)" in dyn and "NODELETE" in dyn


def test_native_fmus_hold_no_python_and_link_only_the_system(native_fmus, tmp_path):
    """A native FMU declares needsExecutionTool="false", carries no Python (no script, no bundle, no PythonFMU)
    and its library needs only the C library and libm."""
    fmus = sorted(native_fmus.glob("*.fmu"))
    assert {f.stem for f in fmus} == set(hostlib.BY_FLAVOUR["native"].values())
    for f in fmus:
        with zipfile.ZipFile(f) as zf:
            names = zf.namelist()
            md = zf.read("modelDescription.xml").decode()
            so = zf.read(f"binaries/linux64/{f.stem}.so")
        assert 'needsExecutionTool="false"' in md
        assert not [n for n in names if n.endswith(".py") or "pythonfmu" in n.lower()], names
        assert b"Py_Initialize" not in so and b"libpython" not in so  # no Python backend inside
        (tmp_path / "x.so").write_bytes(so)
        dyn = subprocess.run(["readelf", "-d", str(tmp_path / "x.so")], capture_output=True, text=True).stdout
        needed = sorted(line.split("[")[1].rstrip("]") for line in dyn.splitlines() if "(NEEDED)" in line)
        assert set(needed) <= {"libc.so.6", "libm.so.6"}, needed


@pytest.mark.long
def test_c_host_closed_loop_is_bit_identical_to_fmpy_every_run(c_host, plan, fmpy_text, flavoured):
    """20 runs (the native flavour, which starts no interpreter: 10) with no environment hints, exiting without
    freeing anything: exit 0, the same bits."""
    def one(_):
        return _run([c_host, plan, "loop", STEPS])

    with ThreadPoolExecutor(2) as pool:
        runs = list(pool.map(one, range(20 if flavoured[0] == "python" else 10)))
    for r in runs:
        assert r.returncode == 0, (r.returncode, r.stderr[-2000:])
        assert r.stdout == fmpy_text
    assert len(fmpy_text.splitlines()) == STEPS // 50


def test_model_exchange_loop_in_a_c_host_is_fmpys_and_our_masters(c_host, plan, flavoured, tmp_path):
    """One vehicle's closed loop as model exchange, integrated by the host with RK4 at 1 ms through
    fmi2GetDerivatives: the C host, a plain fmpy script (FMU2Model calls only) and our master's
    ``--interface-type me`` run of the same single vehicle print the same numbers, bit for bit. A python-flavour
    FMU refuses model exchange at fmi2Instantiate (the host exits 3, nothing crashes)."""
    r = _run([c_host, plan, "me-loop", STEPS])
    if flavoured[0] == "python":
        assert r.returncode == 3 and "returned NULL" in r.stderr, (r.returncode, r.stderr[-2000:])
        assert "co-simulation only" in r.stderr
        return
    assert r.returncode == 0, (r.returncode, r.stderr[-2000:])
    assert r.stdout == hostlib.fmpy_me_loop(flavoured[1], STEPS, tmp_path)
    host = np.array([[float(x) for x in line.split()] for line in r.stdout.splitlines()])
    assert host.shape == (STEPS // 50, 6) and np.max(np.abs(host[:, 1:3])) > 0.05  # the vehicle moved
    sc = tmp_path / "one.toml"  # the loop's vehicle: alone (degree 0), on the unit circle
    sc.write_text('name = "one"\n[graph]\nedges = []\n[[vehicles]]\nreference = { a_x = 1.0, a_y = 1.0 }\n')
    m = subprocess.run([sys.executable, "-m", "orchestrator", "run", str(sc), "--flavour", "native",
                        "--interface-type", "me", "--t-learn", str(STEPS * 1e-3), "--window", "0.1", "--t-exp",
                        "0.05", "--output-interval", "0.05", "--out", str(tmp_path / "run"), "--quiet",
                        "--no-figures"], capture_output=True, text=True, timeout=300)
    assert m.returncode == 0, m.stderr
    d = np.genfromtxt(tmp_path / "run" / "learning.csv", delimiter=",", names=True, deletechars="")
    cols = ["time", "plant_1.x", "plant_1.y", "plant_1.theta", "controller_1.tau_right", "controller_1.tau_left"]
    ours = np.array([d[c] for c in cols]).T[:len(host)]
    assert np.array_equal(ours, host)


@pytest.mark.parametrize("flags", [["--free"], ["--free", "--dlclose"], ["--dlclose"], ["--open-close-first"],
                                   ["--open-close-first", "--free", "--dlclose"], ["--threads"],
                                   ["--threads", "--free", "--dlclose"]],
                         ids=lambda f: "".join(f) or "plain")
@pytest.mark.long
def test_c_host_any_free_and_unload_order(c_host, plan, fmpy_text, flags):
    """Freed or not, unloaded or not, opened and closed first (as FMU-inspecting tools do), stepped from
    four threads (as thread-pool masters do): exit 0 and the same bits, 3 runs each."""
    for _ in range(3):
        r = _run([c_host, plan, "loop", STEPS, *flags])
        assert r.returncode == 0, (flags, r.returncode, r.stderr[-2000:])
        assert r.stdout == fmpy_text


@pytest.mark.long
def test_each_fmu_alone_in_sequence_in_a_c_host(c_host, plan, flavoured):
    roles = flavoured[2]
    for role in roles:
        for flags in ([], ["--free", "--dlclose"]):
            r = _run([c_host, plan, "alone", role, 200, *flags])
            assert r.returncode == 0, (role, r.stderr[-2000:])
            assert r.stdout.strip() == f"{roles[role]} stepped 200"


@pytest.mark.long
def test_instantiate_free_cycles_keep_memory_flat(c_host, plan, flavoured):
    """200 instantiate/step/free cycles of each FMU: resident memory grows by less than 2 MiB."""
    for role in flavoured[2]:
        r = _run([c_host, plan, "cycles", role, 200])
        assert r.returncode == 0, r.stderr[-2000:]
        before, after = map(int, r.stdout.split()[1:3])
        assert after - before < 2048, (role, before, after)


def test_no_usable_python_is_one_line_and_null(c_host, plan, flavoured, tmp_path):
    """With CDL_FMU_PYTHON pointing at no Python, fmi2Instantiate logs one line and returns NULL (the
    Python flavour); the native flavour does not look for a Python at all."""
    env = dict(CLEAN_ENV, CDL_FMU_PYTHON=str(tmp_path / "no-python"))
    if flavoured[0] == "native":
        r = subprocess.run([str(c_host), str(plan), "alone", "controller", "50"], capture_output=True, text=True,
                           env=env, timeout=60)
        assert r.returncode == 0 and r.stdout.strip() == "CdlController stepped 50", r.stderr
        return
    r = subprocess.run([str(c_host), str(plan), "alone", "plant", "1"], capture_output=True, text=True, env=env,
                       timeout=60)
    assert r.returncode == 3
    lines = [x for x in r.stderr.splitlines() if "status 3" in x]
    assert len(lines) == 1 and "CDL_FMU_PYTHON" in lines[0], r.stderr
    env["CDL_FMU_PYTHON"] = sys.executable  # an explicit Python works
    r = subprocess.run([str(c_host), str(plan), "alone", "plant", "5"], capture_output=True, text=True, env=env,
                       timeout=60)
    assert r.returncode == 0, r.stderr


# ------------------------------------------------------------------ misuse, one process per case
def _cases():
    sys.path.insert(0, str(HERE))
    try:
        import misuse
    finally:
        sys.path.remove(str(HERE))
    return sorted(misuse.CASES)


@pytest.mark.parametrize("case", _cases())
def test_misuse_is_answered_not_crashed(flavoured, tmp_path, case):
    r = _run([sys.executable, HERE / "misuse.py", case, flavoured[1], tmp_path], cwd=tmp_path)
    assert r.returncode == 0, (case, r.returncode, r.stdout[-1000:], r.stderr[-3000:])
    assert r.stdout.strip().endswith(f"PASS {case}")


# ------------------------------------------------------------------ plain fmpy scripts


@pytest.mark.long
def test_plain_fmpy_script_exits_cleanly_without_freeing_10_runs(flavoured, tmp_path):
    """10 fmpy processes that exit with every instance alive, in the default run (the soak test below does 100)."""
    _exit_without_freeing(flavoured, tmp_path, 10)


@pytest.mark.soak
def test_plain_fmpy_script_exits_cleanly_without_freeing_100_runs(flavoured, tmp_path):
    """100 fmpy processes that exit with every instance alive (the Python flavour's interpreter is never torn
    down under them); the native flavour, with no interpreter to tear down, 20."""
    _exit_without_freeing(flavoured, tmp_path, 100 if flavoured[0] == "python" else 20)


def _exit_without_freeing(flavoured, tmp_path, runs):
    script = tmp_path / "no_free.py"
    script.write_text(step_each(flavoured[1], flavoured[2].values(), terminate=False) + "print('OK')\n")

    def one(_):
        return _run([sys.executable, script], cwd=tmp_path)

    with ThreadPoolExecutor(2) as pool:
        results = list(pool.map(one, range(runs)))
    bad = [(r.returncode, r.stderr[-500:]) for r in results if r.returncode != 0 or r.stdout.strip() != "OK"]
    assert not bad, bad[:3]




def test_simulate_fmu_in_sequence_without_cdl_fmu(flavoured, tmp_path):
    """fmpy.simulate_fmu extracts, runs and deletes each FMU in turn; every one must run its own code."""
    names = (*flavoured[2].values(), "UnicyclePlant")
    script = HIDE_CDL_FMU.format(repo=REPO) + f"""
from fmpy import simulate_fmu
for name in {names!r}:
    r = simulate_fmu(r"{flavoured[1]}/" + name + ".fmu", stop_time=0.2, step_size=1e-3, output_interval=0.01)
    assert len(r) > 10, name
print("OK")
"""
    r = _run([sys.executable, "-c", script], cwd=tmp_path, timeout=300)
    assert r.returncode == 0 and r.stdout.strip() == "OK", r.stderr[-3000:]


@pytest.mark.long
def test_two_builds_side_by_side_each_run_their_own_code(fmu_cache, tmp_path):
    """A second build from changed sources (the plant's x moves 1 m further each step) is loaded in one
    process with the first; each runs its own code, whichever is loaded first."""
    src = tmp_path / "src"
    shutil.copytree(REPO / "cdl_fmu", src / "cdl_fmu", ignore=shutil.ignore_patterns("__pycache__"))
    plant = src / "cdl_fmu" / "slaves" / "unicycle_plant.py"
    text = plant.read_text()
    assert "plant_step(self.state, self._tau, self._out, self._vp, self._fp, h)" in text
    plant.write_text(text.replace("plant_step(self.state, self._tau, self._out, self._vp, self._fp, h)",
                                  "plant_step(self.state, self._tau, self._out, self._vp, self._fp, h)\n"
                                  "        self.state[0] += 1.0\n        self._out[0] = self.state[0]"))
    build = f"import sys; sys.path.insert(0, r'{src}'); from cdl_fmu.build import build_fmu; " \
            f"print(build_fmu('UnicyclePlant', r'{tmp_path / 'b'}'))"
    r = subprocess.run([sys.executable, "-c", build], capture_output=True, text=True, timeout=300, cwd=tmp_path)
    assert r.returncode == 0, r.stderr[-2000:]
    other = tmp_path / "b" / "UnicyclePlant.fmu"
    for first, second in ((fmu_cache / "UnicyclePlant.fmu", other), (other, fmu_cache / "UnicyclePlant.fmu")):
        script = HIDE_CDL_FMU.format(repo=REPO) + f"""
from fmpy import read_model_description, extract
from fmpy.fmi2 import FMU2Slave
xs = []
for path in (r"{first}", r"{second}"):
    md = read_model_description(path)
    vr = {{v.name: v.valueReference for v in md.modelVariables}}
    f = FMU2Slave(guid=md.guid, unzipDirectory=extract(path), modelIdentifier="UnicyclePlant", instanceName=path)
    f.instantiate(); f.setupExperiment(startTime=0.0); f.enterInitializationMode(); f.exitInitializationMode()
    for k in range(3):
        f.doStep(k * 1e-3, 1e-3)
    xs.append(f.getReal([vr["x"]])[0])
print(xs)
"""
        r = _run([sys.executable, "-c", script], cwd=tmp_path)
        assert r.returncode == 0, r.stderr[-2000:]
        xs = dict(zip((str(first), str(second)), eval(r.stdout)))
        assert xs[str(fmu_cache / "UnicyclePlant.fmu")] == 0.0
        assert xs[str(other)] == 3.0


# ------------------------------------------------------------------ ecos
def _ecos(tmp_path):
    """ecos's executable from the ecospy wheel, and the clean environment plus the tbb wheel's libraries."""
    return ecos_executable(tmp_path, CLEAN_ENV)


@pytest.fixture(scope="module", params=["python", "native"])
def pair_ssp(request, fmu_cache, tmp_path_factory):
    """The pair scenario as an SSP with the FMUs of either flavour, and our master's Jacobi run of it."""
    if request.param == "native":
        request.getfixturevalue("native_fmus")
    d = tmp_path_factory.mktemp("ssp")
    r = subprocess.run([sys.executable, "-m", "orchestrator", "export-ssp", "pair", "--out", str(d / "pair.ssp"),
                        "--flavour", request.param], capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stderr
    r = subprocess.run([sys.executable, "-m", "orchestrator", "run", str(d / "pair.ssp"), "--stepping", "jacobi",
                        "--t-learn", "2", "--out", str(d / "ours"), "--quiet"], capture_output=True, text=True,
                       timeout=300)
    assert r.returncode == 0, r.stderr
    return d / "pair.ssp", d / "ours" / "ssp.csv"


def _ours(csv_path):
    import csv

    with open(csv_path) as f:
        rows = list(csv.reader(f))
    head, data = rows[0], rows[1:]
    col = {n: np.array([float(r[head.index(n)]) for r in data]) for n in head if n.startswith(("time", "plant_"))}
    return col


@pytest.mark.long
def test_ecos_command_line_runs_the_exported_ssp(pair_ssp, tmp_path):
    """ecos's own executable (a C++ master with a thread pool), no environment hints: exit 0, and its CSV
    (6 decimals) holds our positions."""
    exe, env = _ecos(tmp_path)
    ssp, ours_csv = pair_ssp
    r = _run([exe, "simulate", "--path", ssp, "--stepSize", "0.001", "--stopTime", "2", "--parameterSet", "learning"],
             cwd=tmp_path, timeout=300, env=env)
    assert r.returncode == 0, (r.returncode, r.stdout[-1000:], r.stderr[-2000:])
    with open(tmp_path / "pair.csv") as f:  # ecos joins names with ", " and does not quote "W_hat[1,2]"
        head = f.readline().rstrip("\n").split(", ")
        rows = [line.rstrip("\n").split(", ") for line in f]
    assert {len(x) for x in rows} == {len(head)}
    te = np.array([float(x[head.index("time")]) for x in rows])
    ours = _ours(ours_csv)
    idx = np.searchsorted(te, ours["time"] - 1e-9)
    for i in (1, 2):
        for v in ("x", "y"):
            theirs = np.array([float(x[head.index(f"plant_{i}::{v}[REAL]")]) for x in rows])[idx]
            assert np.max(np.abs(theirs - ours[f"plant_{i}.{v}"])) <= 5.1e-7  # the CSV's rounding


ECOS_API = """
import sys, json
from ecospy import EcosSimulation
sim = EcosSimulation(step_size=1e-3, ssp_path=sys.argv[1])
sim.init(parameter_set="learning")
out = []
for k in range(2000):
    sim.step()
    if (k + 1) % 20 == 0:
        out.append([sim.get_time()] + [sim.get_real(f"plant_{i}::{v}") for i in (1, 2) for v in ("x", "y")])
sim.terminate(); sim.free()
print(json.dumps(out))
"""


def test_ecos_agrees_with_our_jacobi_stepping_to_a_nanometre(pair_ssp, tmp_path):
    """The same ecos engine through its C API (full precision): positions within 1e-9 m of
    ``cdl-cosim run pair.ssp --stepping jacobi`` over 2 s."""
    _, env = _ecos(tmp_path)
    import json

    ssp, ours_csv = pair_ssp
    r = _run([sys.executable, "-c", ECOS_API, ssp], cwd=tmp_path, timeout=300, env=env)
    assert r.returncode == 0, r.stderr[-2000:]
    theirs = np.array(json.loads(r.stdout))
    ours = _ours(ours_csv)
    idx = [int(np.argmin(np.abs(ours["time"] - t))) for t in theirs[:, 0]]
    assert np.max(np.abs(ours["time"][idx] - theirs[:, 0])) < 1e-9
    mine = np.stack([ours[f"plant_{i}.{v}"][idx] for i in (1, 2) for v in ("x", "y")], axis=1)
    assert np.max(np.abs(mine - theirs[:, 1:])) < 1e-9
    assert np.max(np.abs(mine)) > 0.1  # the vehicles did move


@pytest.mark.parametrize("model", sorted(ALL.values()))
def test_ecos_runs_every_fmi3_fmu_alone_and_agrees_with_its_reference_results(native3_fmus, model, tmp_path):
    """ecos (FMI 3.0 through fmi4c) simulates each FMI 3.0 FMU alone for 1 s at 1 ms; its outputs at the reference
    instants are the FMU's own reference results (FMI-LS-REF) to ecos's six decimals."""
    import csv
    import zipfile

    from cdl_fmu.fmi_layer.fmi3 import LS_REF

    exe, env = _ecos(tmp_path)
    r = subprocess.run([str(exe), "simulate", "--path", str(native3_fmus / f"{model}.fmu"), "--stepSize", "0.001",
                        "--stopTime", "1"], capture_output=True, text=True, env=env, cwd=tmp_path, timeout=120)
    assert r.returncode == 0, r.stdout[-2000:] + r.stderr[-2000:]
    with open(tmp_path / f"{model}.csv") as f:
        rows = [[x.strip() for x in row] for row in csv.reader(f)]
    head = [h.split("::")[-1].split("[")[0] for h in rows[0]]
    ecos = {round(float(row[1]), 6): dict(zip(head, row)) for row in rows[1:]}
    with zipfile.ZipFile(native3_fmus / f"{model}.fmu") as zf:
        ref = list(csv.reader(zf.read(f"{LS_REF}/{model}_ref.csv").decode().splitlines()))
    names = [n for n in ref[0][1:] if n in head]
    assert names, (ref[0], head)
    compared = 0
    for row in ref[1:]:
        t = float(row[0])
        if t > 0.95:  # ecos's last row is its last step's start (0.999 s)
            break
        for n, v in zip(ref[0][1:], row[1:]):
            if n in names:
                assert abs(float(ecos[round(t, 6)][n]) - float(v)) <= 5e-7 + 1e-9 * abs(float(v)), (t, n)
                compared += 1
    assert compared >= 10 * len(names)
