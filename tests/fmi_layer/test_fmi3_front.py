"""The FMI 3.0 native FMUs, as FMI 3.0 hosts use them: fmpy's validation and simulation, plain fmpy scripts in
fresh interpreters (arrays read and written as blocks, bad calls), and the same closed loop as FMI 2.0's, bit for
bit."""
import subprocess
import sys
import zipfile

import pytest

from cdl_fmu import build

from ..hosts import hostlib

pytestmark = pytest.mark.filterwarnings("ignore::DeprecationWarning")


@pytest.fixture(scope="module")
def fmus3(native3_fmus):
    return native3_fmus


@pytest.fixture(scope="module")
def fmus2(native_fmus):
    return native_fmus


def _run(script: str, cwd) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-c", script], capture_output=True, text=True, timeout=300, cwd=cwd,
                          env=hostlib.CLEAN_ENV)


@pytest.mark.parametrize("model", sorted(hostlib.ALL.values()))
def test_every_fmi3_fmu_validates_and_declares_both_interfaces(fmus3, model):
    from fmpy import read_model_description

    path = fmus3 / f"{model}.fmu"
    assert build.validate(path) == []
    md = read_model_description(str(path))
    assert md.fmiVersion == "3.0" and md.coSimulation is not None and md.modelExchange is not None
    assert md.guid  # the instantiationToken, content-derived like FMI 2.0's GUID
    names = zipfile.ZipFile(path).namelist()
    assert any(n.startswith("binaries/x86_64-linux/") for n in names), names  # the others: test_fmi3_platforms
    assert "sources/fmi3_layer.c" in names and "sources/fmi2_layer.c" not in names
    assert "sources/buildDescription.xml" in names
    assert [v for v in md.modelVariables if v.causality == "independent"][0].name == "time"


def test_the_controller_has_arrays_in_row_major_order(fmus3, fmus2):
    from fmpy import read_model_description

    md3 = read_model_description(str(fmus3 / "CdlController.fmu"))
    md2 = read_model_description(str(fmus2 / "CdlController.fmu"))
    v3 = {v.name: v for v in md3.modelVariables}
    for name in ("W_hat", "W_bar", "neighbour_sum", "W_learned", "der(W_hat)"):
        assert [int(d.start) for d in v3[name].dimensions] == [25, 2], name
        assert not [v for v in md3.modelVariables if v.name.startswith(name + "[")]
    v2 = {v.name: v for v in md2.modelVariables}
    # an array's value reference is its first element's; every scalar keeps its FMI 2.0 value reference
    assert v3["W_hat"].valueReference == v2["W_hat[1,1]"].valueReference
    assert all(v3[n].valueReference == v.valueReference for n, v in v2.items() if n in v3)
    assert v3["der(W_hat)"].derivative is v3["W_hat"]
    assert v3["W_hat"].unit is None and "column 1 in N; column 2 in N.m" in v3["W_hat"].description
    assert len(md3.modelVariables) < len(md2.modelVariables) / 3


BLOCKS = r'''
import numpy as np
from fmpy import read_model_description, extract
from fmpy.fmi1 import FMICallException
from fmpy.fmi3 import FMU3Slave
path = r"{fmu}"
md = read_model_description(path)
vr = {{v.name: v.valueReference for v in md.modelVariables}}
log = []
f = FMU3Slave(guid=md.guid, unzipDirectory=extract(path), modelIdentifier="CdlController", instanceName="c")
f.instantiate(logMessage=lambda env, status, category, message: log.append(message.decode()))
f.enterInitializationMode(startTime=0.0)
learned = np.arange(50, dtype=float) / 7.0
f.setFloat64([vr["W_learned"]], list(learned))
f.setString([vr["mode"]], ["experience"])
f.exitInitializationMode()
got = np.array(f.getFloat64([vr["W_hat"]], nValues=50))
assert (got == learned).all(), got
# a block of arrays and scalars in one call, in the order asked
both = f.getFloat64([vr["tau_right"], vr["W_learned"], vr["W_hat_norm1_v"]], nValues=52)
assert both[1:51] == list(learned), both
f.setFloat64([vr["neighbour_sum"]], [1.0] * 50)
for call in (lambda: f.getFloat64([vr["W_hat"]], nValues=49), lambda: f.getFloat64([vr["W_hat"] + 1], nValues=1)):
    try:
        call()
    except FMICallException as e:
        assert e.status == 3, e.status  # fmi3Error
    else:
        raise SystemExit("no error")
print(log[-2]); print(log[-1])
'''


def test_arrays_are_read_and_written_as_blocks_and_a_wrong_count_is_an_error(fmus3, tmp_path):
    r = _run(BLOCKS.format(fmu=fmus3 / "CdlController.fmu"), tmp_path)
    assert r.returncode == 0, r.stderr[-3000:] + r.stdout
    wrong_count, element = r.stdout.strip().splitlines()
    assert wrong_count == "fmi3GetFloat64: nValues = 49, but the 1 value reference address 50 values"
    assert element.startswith("fmi3GetFloat64: no Float64 variable has value reference 73")


FMPY3_LOOP = hostlib.FMPY_LOOP.replace("from fmpy.fmi2 import FMU2Slave", "from fmpy.fmi3 import FMU3Slave").replace(
    "f = FMU2Slave(", "f = FMU3Slave(").replace(
    "f.instantiate(); f.setupExperiment(startTime=0.0); f.enterInitializationMode()",
    "f.instantiate(); f.enterInitializationMode(startTime=0.0)").replace(
    "f.setReal(", "f.setFloat64(").replace(".getReal(", ".getFloat64(").replace(".setReal(", ".setFloat64(")


def test_the_fmi3_closed_loop_gives_the_fmi2_bits(fmus3, fmus2, tmp_path):
    """One vehicle's four FMUs, 5 s at 1 ms, on plain fmpy: FMI 3.0 (FMU3Slave) against FMI 2.0 (FMU2Slave)."""
    assert "FMU2" not in FMPY3_LOOP and "getReal" not in FMPY3_LOOP
    steps = 5000
    text2 = hostlib.fmpy_loop(fmus2, steps, tmp_path)
    script = FMPY3_LOOP.format(roles=hostlib.ROLES, params=hostlib.PARAMS, steps=steps, fmu_dir=fmus3,
                               loop_vrs=hostlib.LOOP_VRS)
    r = _run(script, tmp_path)
    assert r.returncode == 0, r.stderr[-3000:]
    assert r.stdout == text2
    assert len(text2.splitlines()) == steps // 50 and float(text2.splitlines()[-1].split()[1]) != 0.0


@pytest.mark.parametrize("fmi_type", ["CoSimulation", "ModelExchange"])
@pytest.mark.parametrize("model", ["UnicyclePlant", "EllipseReference", "PoseSensor"])
def test_fmpy_simulates_every_fmi3_fmu_as_fmi2(fmus3, fmus2, model, fmi_type):
    """fmpy.simulate_fmu on the FMI 3.0 and the FMI 2.0 FMU, the same solver: the same results (the plant with a
    torque, so that it moves)."""
    import numpy as np
    from fmpy import simulate_fmu

    kw = dict(fmi_type=fmi_type, stop_time=2.0, output_interval=0.01)
    kw.update(step_size=1e-3) if fmi_type == "CoSimulation" else kw.update(solver="CVode")
    if model == "UnicyclePlant":
        kw["start_values"] = {"tau_right": 0.3, "tau_left": 0.2}
    r3 = simulate_fmu(str(fmus3 / f"{model}.fmu"), **kw)
    r2 = simulate_fmu(str(fmus2 / f"{model}.fmu"), **kw)
    assert r3.dtype.names == r2.dtype.names
    for name in r2.dtype.names:
        assert np.array_equal(r3[name], r2[name]), name
    assert np.ptp(r3[r3.dtype.names[1]]) > 0 or model == "PoseSensor"


@pytest.mark.parametrize("fmi_type", ["CoSimulation", "ModelExchange"])
@pytest.mark.parametrize("model", ["HighGainObserver", "CdlController"])
def test_fmpy_simulates_the_fmi3_observer_and_controller(fmus3, model, fmi_type):
    import numpy as np
    from fmpy import simulate_fmu

    kw = dict(fmi_type=fmi_type, stop_time=2.0, output_interval=0.01)
    kw.update(step_size=1e-3) if fmi_type == "CoSimulation" else kw.update(solver="CVode")
    r = simulate_fmu(str(fmus3 / f"{model}.fmu"), **kw)
    assert r["time"][-1] == pytest.approx(2.0) and all(np.isfinite(r[n]).all() for n in r.dtype.names)


BAD_INSTANCE = r'''
import os, shutil
from fmpy import read_model_description, extract
from fmpy.fmi3 import FMU3Slave
path = r"{fmu}"
md = read_model_description(path)
log = []
for token, drop in (("{{00000000-0000-0000-0000-000000000000}}", False), (md.guid, True)):
    where = extract(path)
    if drop:  # the resource path fmpy passes does not exist
        shutil.rmtree(os.path.join(where, "resources"))
    f = FMU3Slave(guid=token, unzipDirectory=where, modelIdentifier="UnicyclePlant", instanceName="p")
    try:
        f.instantiate(logMessage=lambda env, status, category, message: log.append(message.decode()))
    except Exception as e:
        print(type(e).__name__)
print("\n".join(log))
'''


def test_a_wrong_token_or_resource_path_is_refused_with_a_line(fmus3, tmp_path):
    r = _run(BAD_INSTANCE.format(fmu=fmus3 / "UnicyclePlant.fmu"), tmp_path)
    assert r.returncode == 0, r.stderr[-3000:]
    lines = r.stdout.strip().splitlines()
    assert lines[:2] == ["Exception", "Exception"], lines
    assert lines[2].startswith("fmi3InstantiateCoSimulation: instantiationToken "
                               "'{00000000-0000-0000-0000-000000000000}' is not this FMU's"), lines
    assert lines[3].startswith("fmi3InstantiateCoSimulation: the resource location '/") and \
        lines[3].endswith("/resources/' is not a folder"), lines


@pytest.mark.long
def test_the_fmi3_archive_is_reproducible(fmus3, tmp_path):
    again = build.build_fmu("HighGainObserver", tmp_path, flavour="native", fmi_version=3, quiet=True)
    assert again.read_bytes() == (fmus3 / "HighGainObserver.fmu").read_bytes()


def test_fmi3_with_the_python_flavour_is_one_line(tmp_path):
    from orchestrator.cli import main

    assert main(["build", "--fmi-version", "3", "--out", str(tmp_path)]) == 2


@pytest.mark.parametrize("model", sorted(hostlib.ALL.values()))
def test_every_fmi3_fmu_carries_its_reference_results_and_reproduces_them(fmus3, model, tmp_path):
    """FMI-LS-REF: the manifest and the CSV of the default experiment, made by running the FMU at build time; a
    rerun of the FMU (fmpy, a fresh extraction) gives the same text."""
    from xml.etree import ElementTree

    from cdl_fmu.fmi_layer.fmi3 import LS_REF, reference_csv

    path = fmus3 / f"{model}.fmu"
    with zipfile.ZipFile(path) as zf:
        manifest = ElementTree.fromstring(zf.read(f"{LS_REF}/fmi-ls-manifest.xml"))
        related = manifest.find("Related")
        assert manifest.get("{http://fmi-standard.org/fmi-ls-manifest}fmi-ls-name") == "org.fmi-standard.fmi-ls-ref"
        stored = zf.read(f"{LS_REF}/{related.get('source')}").decode()
    assert related.get("type") == "text/csv" and related.get("role") == "result"
    rows = stored.splitlines()
    assert rows[0].startswith('"time",') and len(rows) == 102, rows[:2]  # 0 .. 10 s every 0.1 s, and the header
    assert reference_csv(str(path)) == stored


@pytest.mark.long
def test_the_exchange_builds_as_fmi3(tmp_path):
    from fmpy import read_model_description

    from orchestrator.ssp import build_exchange_fmu

    exchange = build_exchange_fmu(3, tmp_path / "LaplacianExchange3.fmu", "native", 3)
    assert build.validate(exchange) == []
    e = {x.name: x for x in read_model_description(str(exchange)).modelVariables}
    assert [int(d.start) for d in e["a"].dimensions] == [3, 3]
    assert [int(d.start) for d in e["W_1"].dimensions] == [25, 2]
    assert [int(d.start) for d in e["neighbour_sum_3"].dimensions] == [25, 2]


MISUSE = r'''
import ctypes, math, sys
from ctypes import POINTER, c_bool, c_double, c_int, c_size_t, c_uint32, c_void_p
from fmpy import read_model_description, extract
from fmpy.fmi1 import FMICallException
from fmpy.fmi3 import FMU3Model, FMU3Slave
path, case = sys.argv[1], sys.argv[2]
md = read_model_description(path)
where = extract(path)
log = []
def keep(env, status, category, message):
    log.append(message.decode())
def make(cls=FMU3Slave, **kw):
    f = cls(guid=md.guid, unzipDirectory=where, modelIdentifier="UnicyclePlant", instanceName="p")
    f.instantiate(logMessage=keep, **kw)
    return f
def init(f):
    f.enterInitializationMode(startTime=0.0)
    f.exitInitializationMode()
    return f
def raw(f, name, argtypes, *args):  # the call as a C host makes it, NULL pointers and all
    fn = getattr(f.dll, name)
    fn.argtypes, fn.restype = [c_void_p] + argtypes, c_int
    return fn(f.component, *args)
D = POINTER(c_double)
vr = (c_uint32 * 1)(2)
x5 = (c_double * 5)()
status = None
try:
    if case == "step_before_initialization":
        status = raw(make(), "fmi3DoStep", [c_double, c_double, c_bool, POINTER(c_bool), POINTER(c_bool),
                     POINTER(c_bool), D], 0.0, 1e-3, True, ctypes.byref(c_bool()), ctypes.byref(c_bool()),
                     ctypes.byref(c_bool()), ctypes.byref(c_double()))
    elif case == "null_values":
        status = raw(init(make()), "fmi3GetFloat64", [POINTER(c_uint32), c_size_t, D, c_size_t], vr, 1, None, 1)
    elif case == "null_value_references":
        status = raw(init(make()), "fmi3GetFloat64", [POINTER(c_uint32), c_size_t, D, c_size_t], None, 1, x5, 1)
    elif case == "unknown_value_reference":
        status = raw(init(make()), "fmi3GetFloat64", [POINTER(c_uint32), c_size_t, D, c_size_t],
                     (c_uint32 * 1)(9999), 1, x5, 1)
    elif case == "float32_of_a_float64":
        status = raw(init(make()), "fmi3GetFloat32", [POINTER(c_uint32), c_size_t, POINTER(ctypes.c_float), c_size_t],
                     vr, 1, (ctypes.c_float * 1)(), 1)
    elif case == "model_exchange_call_on_co_simulation":
        status = raw(init(make()), "fmi3SetTime", [c_double], 0.5)
    elif case == "co_simulation_call_on_model_exchange":
        status = raw(init(make(FMU3Model)), "fmi3DoStep", [c_double, c_double, c_bool, POINTER(c_bool),
                     POINTER(c_bool), POINTER(c_bool), D], 0.0, 1e-3, True, ctypes.byref(c_bool()),
                     ctypes.byref(c_bool()), ctypes.byref(c_bool()), ctypes.byref(c_double()))
    elif case == "wrong_number_of_states":
        status = raw(init(make(FMU3Model)), "fmi3GetContinuousStates", [D, c_size_t], x5, 3)
    elif case == "nan_state":
        f = init(make(FMU3Model))
        f.enterContinuousTimeMode()
        x = (c_double * 5)(0.0, 0.0, math.nan, 0.0, 0.0)
        status = raw(f, "fmi3SetContinuousStates", [D, c_size_t], x, 5)
    elif case == "nan_time":
        status = raw(init(make(FMU3Model)), "fmi3SetTime", [c_double], math.nan)
    elif case == "update_in_continuous_time_mode":
        f = init(make(FMU3Model))
        f.enterContinuousTimeMode()
        b = [ctypes.byref(c_bool()) for _ in range(5)]
        status = raw(f, "fmi3UpdateDiscreteStates", [POINTER(c_bool)] * 5 + [D], *b, ctypes.byref(c_double()))
    elif case == "garbage_state":
        blob = (ctypes.c_uint8 * 64)(*range(64))
        status = raw(init(make()), "fmi3DeserializeFMUState", [POINTER(ctypes.c_uint8), c_size_t, POINTER(c_void_p)],
                     blob, 64, ctypes.byref(c_void_p()))
    elif case == "event_mode_used":
        try:
            make(eventModeUsed=True)
            status = 0
        except Exception:
            status = -1  # NULL instance
    elif case == "null_instance":
        fn = make().dll.fmi3DoStep
        fn.restype = c_int
        status = fn(None, c_double(0.0), c_double(1e-3), c_bool(True), None, None, None, None)
except FMICallException as e:
    status = e.status
print("status", status)
print(log[-1] if log else "")
'''

#: case -> the status FMI 3.0 asks for (-1: no instance)
MISUSE_CASES = {"step_before_initialization": 3, "null_values": 3, "null_value_references": 3,
                "unknown_value_reference": 3, "float32_of_a_float64": 3, "model_exchange_call_on_co_simulation": 3,
                "co_simulation_call_on_model_exchange": 3, "wrong_number_of_states": 3, "nan_state": 2,
                "nan_time": 3, "update_in_continuous_time_mode": 3, "garbage_state": 3, "event_mode_used": -1,
                "null_instance": 3}


@pytest.mark.parametrize("case", sorted(MISUSE_CASES))
def test_fmi3_misuse_gives_the_status_the_standard_asks_for(fmus3, case, tmp_path):
    """Each case in its own process on the plant, called as a C host would (NULL pointers included): the status,
    a log line naming the call (where there is an instance to log to), and a clean exit."""
    r = subprocess.run([sys.executable, "-c", MISUSE, str(fmus3 / "UnicyclePlant.fmu"), case], capture_output=True,
                       text=True, timeout=120, cwd=tmp_path, env=hostlib.CLEAN_ENV)
    assert r.returncode == 0, r.stderr[-3000:]
    status, line = (r.stdout.splitlines() + ["", ""])[:2]
    assert status == f"status {MISUSE_CASES[case]}", (status, line)
    if case != "null_instance":
        assert line.startswith("fmi3"), line


STATES = r'''
from fmpy import read_model_description, extract
from fmpy.fmi3 import FMU3Model, FMU3Slave
path = r"{fmu}"
md = read_model_description(path)
vr = {{v.name: v.valueReference for v in md.modelVariables}}
where = extract(path)
f = FMU3Slave(guid=md.guid, unzipDirectory=where, modelIdentifier="UnicyclePlant", instanceName="p")
f.instantiate()
f.enterInitializationMode(startTime=0.0)
f.exitInitializationMode()
f.setFloat64([vr["tau_right"], vr["tau_left"]], [0.3, 0.2])
for k in range(100):
    event, terminate, early, last = f.doStep(k * 1e-3, 1e-3)
    assert not event and not terminate and not early and last == k * 1e-3 + 1e-3, (event, terminate, early, last)
saved = f.getFMUState()
blob = f.serializeFMUState(saved)
pose = f.getFloat64([vr["x"], vr["y"], vr["theta"]])
for k in range(100, 200):
    f.doStep(k * 1e-3, 1e-3)
f.setFMUState(f.deserializeFMUState(blob))  # back to 0.1 s, from the serialised form
assert f.getFloat64([vr["x"], vr["y"], vr["theta"]]) == pose
assert f.getFloat64([vr["time"]]) == [99 * 1e-3 + 1e-3]
f.reset()  # to the instantiated state: initialised again, the plant is back at its start
f.enterInitializationMode(startTime=0.0)
f.exitInitializationMode()
assert f.getFloat64([vr["x"], vr["y"]]) == [0.0, 0.0]
f.terminate(); f.freeInstance()
m = FMU3Model(guid=md.guid, unzipDirectory=where, modelIdentifier="UnicyclePlant", instanceName="m")
m.instantiate()
print(m.getNumberOfContinuousStates(), m.getNumberOfEventIndicators())
'''


def test_fmi3_states_serialisation_reset_and_counts(fmus3, tmp_path):
    """fmi3DoStep's outputs, an FMU state through its serialised form, fmi3Reset, and the counts of continuous
    states and event indicators, as an FMI 3.0 host uses them."""
    r = _run(STATES.format(fmu=fmus3 / "UnicyclePlant.fmu"), tmp_path)
    assert r.returncode == 0, r.stderr[-3000:]
    assert r.stdout.split() == ["5", "0"]


PERCENT = r'''
import shutil
from fmpy import read_model_description, extract
from fmpy.fmi3 import FMU3Slave
path = r"{fmu}"
md = read_model_description(path)
where = r"{folder}"
shutil.copytree(extract(path), where)
f = FMU3Slave(guid=md.guid, unzipDirectory=where, modelIdentifier="EllipseReference", instanceName="r")
f.instantiate()
f.enterInitializationMode(startTime=0.0)
f.exitInitializationMode()
print(f.getFloat64([md.modelVariables[1].valueReference]))
'''


def test_an_fmi3_resource_path_is_a_path_not_a_uri(fmus3, tmp_path):
    """FMI 3.0 passes resourcePath as a native path: a '%' in it is a file-name character, not an escape."""
    r = _run(PERCENT.format(fmu=fmus3 / "EllipseReference.fmu", folder=tmp_path / "Cdl%41dir"), tmp_path)
    assert r.returncode == 0, r.stderr[-3000:]
