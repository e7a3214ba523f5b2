"""Each native FMU driven alone through fmpy against its Python twin: the same outputs step for step, the same
refusals with the same messages, the same FMU-state behaviour."""
import math

import numpy as np
import pytest

from orchestrator.fmi_master.errors import FmuCallError
from orchestrator.fmi_master.instances import instance
from orchestrator.fmi_master.loader import load_model
from orchestrator.fmu_cache import ROLES

from ..helpers import start_instance as _start

pytestmark = pytest.mark.integration
H = 1e-3

INPUTS = {
    "plant": {"tau_right": 0.03, "tau_left": 0.01},
    "observer": {"x": 0.2, "y": -0.1, "theta": 0.3},
    "controller": {"x": 0.1, "y": 0.05, "theta": 0.2, "v_hat": 0.8, "omega_hat": 0.6, "x_r": 0.3, "y_r": 0.2,
                   "theta_r": 0.5, "v_r": 1.0, "omega_r": 0.9, "v_r_dot": 0.1, "omega_r_dot": -0.1,
                   "neighbour_sum[3,1]": 0.02, "neighbour_sum[13,2]": -0.01},
    "reference": {},
}
PARAMS = {"plant": {"m": 2.3, "x0": 0.4, "theta0": 0.2}, "observer": {"eps": 0.02},
          "controller": {"degree": 1.0, "wbar_start": 0.01, "wbar_end": 0.04},
          "reference": {"a_x": 2.0, "a_y": 3.0, "phase": 1.0, "rate": -0.8}}


@pytest.fixture(scope="module")
def pairs(fmu_cache, native_fmus):
    """role -> (python model, native model)"""
    out = {role: (load_model(fmu_cache / f"{name}.fmu", name), load_model(native_fmus / f"{name}.fmu", name))
           for role, name in ROLES.items()}
    yield out
    for a, b in out.values():
        a.cleanup(), b.cleanup()


def _outputs(model):
    return [v.name for v in model.model_description.modelVariables if v.causality == "output"
            and v.type == "Real"]


@pytest.mark.parametrize("role", sorted(ROLES))
def test_native_outputs_are_the_python_ones_step_for_step(pairs, role):
    """50 steps of 1 ms and 5 of 10 ms (substeps): every Real output of the native FMU equals the Python one
    within 1e-12 relative (bit-identical where both math libraries agree, as they do here)."""
    py, nat = pairs[role]
    a, b = (_start(m, f"{role}_{k}", PARAMS[role], inputs=INPUTS[role]) for k, m in enumerate((py, nat)))
    names = _outputs(py)
    worst = 0.0
    for k, (t, h) in enumerate([(i * H, H) for i in range(50)] + [(0.05 + i * 0.01, 0.01) for i in range(5)]):
        for inst in (a, b):
            inst.do_step(t, h)
        x, y = a.get_values(names), b.get_values(names)
        np.testing.assert_allclose(y, x, rtol=1e-12, atol=1e-300, err_msg=f"{role} step {k}")
        worst = max(worst, float(np.max(np.abs(y - x))))
    assert np.any(a.get_values(names) != 0.0)
    a.terminate_and_free(), b.terminate_and_free()


@pytest.mark.parametrize("role,params", [
    ("observer", {"eps": 0.0}), ("observer", {"l1": -1.0}), ("observer", {"v_max": math.inf}),
    ("observer", {"eps": 0.01, "solver_step": 0.05}), ("plant", {"m": 0.0}), ("plant", {"d": -0.1}),
    ("plant", {"c_v1": math.nan}), ("plant", {"x0": math.inf}), ("plant", {"solver_step": 0.0}),
    ("controller", {"rbf_sigma": 0.0}), ("controller", {"wbar_start": 10.0, "wbar_end": 5.0}),
    ("controller", {"Ku": -2.0}), ("controller", {"gamma": -1.0}), ("controller", {"rbf_v_max": -1.0}),
    ("controller", {"degree": -1.0}), ("controller", {"W_learned[3,2]": math.nan}),
    ("reference", {"a_x": -1.0}), ("reference", {"rate": 0.0}), ("reference", {"phase": math.nan}),
])
def test_native_refuses_what_python_refuses_with_the_same_message(pairs, role, params):
    messages = []
    for model in pairs[role]:
        inst = instance(model, f"bad_{role}")
        inst.instantiate()
        inst.setup(0.0)
        inst.set_values(params)
        with pytest.raises(FmuCallError) as exc:
            inst.exit_init()
        assert exc.value.status >= 3
        messages.append(str(exc.value))
        inst.terminate_and_free()
    assert messages[0] == messages[1], messages


def test_native_refuses_a_bad_mode_and_a_nan_input_like_python(pairs):
    got = []
    for model in pairs["controller"]:
        inst = instance(model, "bad_mode")
        inst.instantiate()
        inst.setup(0.0)
        inst.set_strings({"mode": "sleepy"})
        with pytest.raises(FmuCallError) as exc:
            inst.exit_init()
        got.append(str(exc.value))
        inst.terminate_and_free()
    for model in pairs["plant"]:
        p = _start(model, "plant_nan")
        p.set_values({"tau_right": math.nan})
        with pytest.raises(FmuCallError) as exc:
            p.stepper()(0.0, H)
        got.append(str(exc.value))
        p.terminate_and_free()
    assert got[0] == got[1] and "mode must be 'learning' or 'experience'" in got[0]
    assert got[2] == got[3] and "non-finite input tau_right at t=0" in got[2]


def test_native_state_save_restore_and_serialise(pairs):
    """Save at t1, run to t2, restore and run to t2 again, and serialise into a fresh instance: bit-identical,
    as for the Python flavour (tests/slaves/test_fmu_state.py)."""
    _, nat = pairs["controller"]
    a = _start(nat, "a", PARAMS["controller"], inputs=INPUTS["controller"])
    names = _outputs(nat)
    for k in range(10):
        a.do_step(k * H, H)
    s = a.get_state()
    for k in range(10, 30):
        a.do_step(k * H, H)
    first = a.get_values(names)
    a.set_state(s)
    for k in range(10, 30):
        a.do_step(k * H, H)
    assert np.array_equal(a.get_values(names), first)
    blob = a.serialize_state(s)
    b = _start(nat, "b", PARAMS["controller"], inputs=INPUTS["controller"])
    b.set_state(b.deserialize_state(blob))
    for k in range(10, 30):
        b.do_step(k * H, H)
    assert np.array_equal(b.get_values(names), first)
    a.free_state(s)
    a.terminate_and_free(), b.terminate_and_free()


def test_native_pose_sensor_is_the_python_one_and_keeps_its_generator_in_the_state(fmu_cache, native_fmus):
    """Noise, sampling with hold, quantization and latency: the native sensor's outputs equal the Python ones
    bit for bit, step by step; its generator state is part of the FMU state (restore, and the same draws
    follow)."""
    py, nat = (load_model(d / "PoseSensor.fmu", "PoseSensor") for d in (fmu_cache, native_fmus))
    reals = {"noise_std_x": 0.01, "noise_std_y": 0.02, "noise_std_theta": 0.005, "period": 0.003, "quant_x": 0.001}
    ints = {"latency": 2, "seed": 5, "stream": 4}
    insts = []
    for k, m in enumerate((py, nat)):
        i = instance(m, f"sensor_{k}")
        i.instantiate()
        i.setup(0.0)
        i.set_values(reals)
        i.set_integers(ints)
        i.set_values({"x": 0.3, "y": 0.1, "theta": 0.2})
        i.exit_init()
        insts.append(i)
    names = ["x_meas", "y_meas", "theta_meas"]
    seen = []
    for k in range(60):
        for i in insts:
            i.set_values({"x": 0.3 + 0.01 * k, "y": 0.1, "theta": 0.2 - 0.001 * k})
        a, b = (i.get_values(names) for i in insts)
        assert np.array_equal(a, b), k
        seen.append(a.copy())
        if k == 20:
            saved = insts[1].get_state()
        for i in insts:
            i.do_step(k * H, H)
    assert len({tuple(s) for s in seen}) > 10  # sampled, noisy, moving
    insts[1].set_state(saved)  # back to iteration 20: the same draws and holds follow
    for k in range(20, 60):
        insts[1].set_values({"x": 0.3 + 0.01 * k, "y": 0.1, "theta": 0.2 - 0.001 * k})
        assert np.array_equal(insts[1].get_values(names), seen[k]), k
        insts[1].do_step(k * H, H)
    insts[1].free_state(saved)
    for i in insts:
        i.terminate_and_free()
    py.cleanup(), nat.cleanup()


@pytest.mark.parametrize("model", ["UnicyclePlant", "HighGainObserver", "CdlController", "EllipseReference",
                                   "PoseSensor"])
def test_the_native_model_description_is_the_python_one(fmu_cache, native_fmus, model):
    """The same declarations: variables (names, value references, causality, variability, units, start values),
    units, dependencies and the default experiment are equal element for element; the native one differs only in
    needsExecutionTool="false", its SourceFiles, its GUID and what model exchange adds: ``<ModelExchange>``, the
    continuous states and their ``der(...)`` variables appended as locals (no existing value reference moves),
    their units, ``ModelStructure/Derivatives`` and those locals in ``InitialUnknowns``."""
    import zipfile
    from xml.etree import ElementTree

    from cdl_fmu.slaves.interface import me_states

    def md(d):
        with zipfile.ZipFile(d / f"{model}.fmu") as zf:
            return ElementTree.fromstring(zf.read("modelDescription.xml"))

    def xml(el):
        return ElementTree.tostring(el)

    py, nat = md(fmu_cache), md(native_fmus)
    for tag in ("DefaultExperiment", "LogCategories"):
        assert xml(py.find(tag)) == xml(nat.find(tag)), tag
    pv, nv = list(py.find("ModelVariables")), list(nat.find("ModelVariables"))
    assert [xml(v).strip() for v in pv] == [xml(v).strip() for v in nv[:len(pv)]]
    states = me_states(model)
    extra = [v.name for v in states.locals] + [f"der({s})" for s in states.states]
    assert [v.get("name") for v in nv[len(pv):]] == extra
    assert all(v.get("causality") == "local" for v in nv[len(pv):])
    assert xml(py.find("ModelStructure/Outputs")) == xml(nat.find("ModelStructure/Outputs"))
    derivatives = nat.find("ModelStructure/Derivatives")
    assert [int(u.get("index")) for u in (derivatives if derivatives is not None else [])] == \
           list(range(len(pv) + len(states.locals) + 1, len(nv) + 1))
    assert {u.get("name") for u in py.find("UnitDefinitions")} <= {u.get("name") for u in nat.find("UnitDefinitions")}
    assert {k: v for k, v in py.attrib.items() if k != "guid"} == {k: v for k, v in nat.attrib.items() if k != "guid"}
    assert py.get("guid") != nat.get("guid")
    assert py.find("ModelExchange") is None
    me = nat.find("ModelExchange")
    assert me.get("modelIdentifier") == nat.find("CoSimulation").get("modelIdentifier")
    cs_py, cs_nat = py.find("CoSimulation"), nat.find("CoSimulation")
    assert cs_py.get("needsExecutionTool") == "true" and cs_nat.get("needsExecutionTool") == "false"
    assert {k: v for k, v in cs_py.attrib.items() if k != "needsExecutionTool"} == \
           {k: v for k, v in cs_nat.attrib.items() if k != "needsExecutionTool"}
    assert [f.get("name") for f in cs_nat.find("SourceFiles")] == [
        "layer.c", "calls.c", "fmi2_layer.c", "slave.c", "backend_native.c", "models.c", "plant.c", "observer.c",
        "reference.c", "controller.c", "sensor.c", "exchange.c", "cdl_core.c"]
