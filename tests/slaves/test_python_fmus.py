"""Each FMU driven alone through fmpy, against the core; several instances in one process."""
import math

import numpy as np
import pytest

from cdl_fmu.core.control import input_actual
from cdl_fmu.core.integrators import rk4_step
from cdl_fmu.core.observer import observer_init, observer_rhs
from cdl_fmu.core.params import ControllerParams, FrictionParams, LatticeParams, ObserverParams, VehicleParams
from cdl_fmu.core.rbf import centres
from cdl_fmu.core.reference import PAPER_REFERENCES, ellipse_signals
from cdl_fmu.core.unicycle import H_true, body_to_wheel, unicycle_rhs, wheel_to_body
from orchestrator.fmi_master.errors import FmuCallError
from orchestrator.fmi_master.instances import instance
from orchestrator.fmu_cache import ROLES

from ..helpers import start_instance as _start
from ..hosts.hostlib import HIDE_CDL_FMU, step_each

pytestmark = pytest.mark.integration
H = 1e-3


def test_all_four_validate_clean(fmu_cache):
    from orchestrator.validate import validate_fmu_file

    for f in sorted(fmu_cache.glob("*.fmu")):
        assert validate_fmu_file(f) == [], f


def test_model_description_units_descriptions_dependencies(models):
    md = models["controller"].model_description
    units = {u.name for u in md.unitDefinitions}
    assert {"m", "rad", "N.m", "m/s", "rad/s"} <= units
    assert all(v.description for v in md.modelVariables)
    deps = {u.variable.name: [d.name for d in u.dependencies] for u in md.outputs}
    assert set(deps["tau_right"]) >= {"x", "y", "theta", "v_hat", "omega_hat", "v_r"}
    assert deps["W_hat[1,1]"] == [] and deps["W_bar[25,2]"] == []
    assert not any(d.startswith("neighbour_sum") for d in deps["tau_right"])
    plant = models["plant"].model_description
    assert all(u.dependencies == [] for u in plant.outputs)  # no direct feedthrough: no false loops
    assert plant.modelVariables[0].unit == "N.m"


def test_plant_against_core(models):
    p = _start(models["plant"], "plant_1", {"x0": 0.5, "theta0": 0.3, "v0": 1.0, "m": 2.5})
    vp, fp = VehicleParams(m=2.5), FrictionParams()
    x = np.array([0.5, 0.0, 0.3, 1.0, 0.0])
    tau = np.array([0.02, 0.01])
    for k in range(200):
        p.set_values({"tau_right": tau[0], "tau_left": tau[1]})
        p.do_step(k * H, H)
        tb = np.array(wheel_to_body(*tau, vp))
        x = rk4_step(lambda t, s, tb=tb: unicycle_rhs(s, tb, vp, fp), k * H, x, H)
    out = p.get_values(["x", "y", "theta", "v", "omega", "H_v", "H_omega"])
    np.testing.assert_allclose(out[:5], x, rtol=1e-13, atol=1e-15)
    np.testing.assert_allclose(out[5:], H_true(x[3], x[4], vp, fp), rtol=1e-13)
    p.terminate_and_free()


def test_observer_against_core_and_initialised_from_first_measurement(models):
    o = _start(models["observer"], "observer_1", {"eps": 0.02}, inputs={"x": 1.0, "y": 2.0, "theta": 0.4})
    op = ObserverParams(eps=0.02)
    pose = np.array([1.0, 2.0, 0.4])
    xh = observer_init(pose)
    np.testing.assert_allclose(o.get_values(["theta_hat", "p_x_hat", "v_hat"]), [0.4, xh[2], 0.0])
    for k in range(100):
        pose = np.array([1.0 + 0.001 * k, 2.0, 0.4 + 0.0005 * k])
        o.set_values(dict(zip(("x", "y", "theta"), pose)))
        o.do_step(k * H, H)
        xh = rk4_step(lambda t, s, pose=pose: observer_rhs(s, pose, op), k * H, xh, H)
    np.testing.assert_allclose(o.get_values(["theta_hat", "omega_hat", "p_x_hat", "v_hat"]), xh, rtol=1e-12)
    o.terminate_and_free()


def test_reference_against_core(models):
    ref = PAPER_REFERENCES[2]
    r = _start(models["reference"], "reference_1", {"a_x": ref.a_x, "a_y": ref.a_y, "phase": ref.phase})
    names = ["x_r", "y_r", "theta_r", "v_r", "omega_r", "v_r_dot", "omega_r_dot"]
    np.testing.assert_allclose(r.get_values(names), ellipse_signals(0.0, ref), rtol=1e-14)
    for k in range(50):
        r.do_step(k * H, H)
    np.testing.assert_allclose(r.get_values(names), ellipse_signals(50 * H, ref), rtol=1e-12)
    r.terminate_and_free()


def test_controller_feedthrough_and_learning_against_core(models):
    c = _start(models["controller"], "controller_1", {"degree": 0.0})
    cp, vp, lat = ControllerParams(), VehicleParams(), LatticeParams()
    mu = centres(lat)
    inp = {"x": 0.1, "y": -0.2, "theta": 0.3, "v_hat": 1.4, "omega_hat": 0.9, "x_r": 0.5, "y_r": 0.4,
           "theta_r": 0.6, "v_r": 1.5, "omega_r": 0.8, "v_r_dot": 0.1, "omega_r_dot": -0.2}
    c.set_values(inp)
    out = input_actual(np.array([0.1, -0.2, 0.3]), 1.4, 0.9, (0.5, 0.4, 0.6, 1.5, 0.8, 0.1, -0.2),
                       np.zeros((25, 2)), vp, cp, mu, lat.sigma)
    np.testing.assert_allclose(c.get_values(["tau_right", "tau_left"]), body_to_wheel(*out.tau_bar, vp), rtol=1e-13)
    # one learning step: W = H * Gamma S u_tilde^T (exact for W0 = 0 to first order)
    c.do_step(0.0, H)
    W = c.get_values([f"W_hat[{i},{j}]" for i in range(1, 26) for j in (1, 2)]).reshape(25, 2)
    expect = H * cp.Gamma * out.S[:, None] * out.u_tilde[None, :]
    np.testing.assert_allclose(W, expect, rtol=2e-3)
    assert c.get_values(["W_hat_norm1_v"])[0] == pytest.approx(np.abs(W[:, 0]).sum())
    c.terminate_and_free()


def test_experience_mode_uses_constant_learned_weights(models):
    Wl = np.arange(50, dtype=float).reshape(25, 2) / 100
    params = {f"W_learned[{i},{j}]": Wl[i - 1, j - 1] for i in range(1, 26) for j in (1, 2)}
    c = _start(models["controller"], "controller_x", params, {"mode": "experience"},
               {"v_hat": 1.0, "omega_hat": 1.0, "v_r": 1.0})
    names = [f"W_hat[{i},{j}]" for i in range(1, 26) for j in (1, 2)]
    for k in range(10):
        c.do_step(k * H, H)
    np.testing.assert_array_equal(c.get_values(names).reshape(25, 2), Wl)
    S = np.exp(-((centres(LatticeParams()) - [1.0, 1.0]) ** 2).sum(1) / 0.49)
    np.testing.assert_allclose(c.get_values(["nn_v", "nn_omega"]), Wl.T @ S, rtol=1e-13)
    c.terminate_and_free()


#: per role: two parameter sets and an input signal of (k, instance index); the outputs compared
TWINS = {
    "plant": ([{"x0": 1.0}, {"m": 2.5, "theta0": 0.4}],
              lambda k, j: {"tau_right": 0.02 + 0.01 * j, "tau_left": 0.01 * math.cos(0.01 * k)}, ["x", "y", "v"]),
    "observer": ([{}, {"eps": 0.02}],
                 lambda k, j: {"x": 0.001 * k, "y": 0.0005 * k * j, "theta": 0.002 * k}, ["v_hat", "omega_hat"]),
    "controller": ([{}, {"Gamma": 5.0}],
                   lambda k, j: {"x": 0.001 * k, "theta": 0.1 * j, "v_hat": 0.5, "omega_hat": 0.2 + 0.1 * j,
                                 "x_r": 1.0, "y_r": 0.5, "v_r": 1.0, "omega_r": 0.5},
                   ["tau_right", "W_hat_norm1_v", "W_hat[13,1]"]),
    "reference": ([{}, {"a_x": 2.0, "rate": 0.5}], lambda k, j: {}, ["x_r", "y_r", "theta_r", "v_r"]),
}


def _trajectory(model, role, j, steps, name, twin=None):
    params, signal, outs = TWINS[role]
    insts = [_start(model, name, params[j])] + ([_start(model, f"{name}_twin", params[1 - j])] if twin else [])
    rows = []
    for k in range(steps):
        for i, inst in enumerate(insts):
            u = signal(k, j if i == 0 else 1 - j)
            if u:
                inst.set_values(u)
            inst.stepper()(k * H, H)
        rows.append(insts[0].get_values(outs))
    for inst in insts:
        inst.terminate_and_free()
    return np.array(rows)


@pytest.mark.parametrize("role", list(TWINS))
def test_two_instances_of_each_in_one_process(models, role):
    """Two instances of one FMU, with different parameters and inputs, stepped in turn for 200 steps:
    each follows exactly the trajectory it follows alone (shared state would show)."""
    for j in (0, 1):
        alone = _trajectory(models[role], role, j, 200, f"{role}_alone{j}")
        together = _trajectory(models[role], role, j, 200, f"{role}_pair{j}", twin=True)
        assert np.array_equal(alone, together), role
        assert np.ptp(alone, axis=0).max() > 0  # it did move
    a = _trajectory(models[role], role, 0, 50, f"{role}_a")
    b = _trajectory(models[role], role, 1, 50, f"{role}_b")
    assert not np.array_equal(a, b)  # and the two set-ups are different


def test_bundle_is_the_sources_under_the_build_name(fmu_cache, models):
    """Each FMU ships cdl_fmu/core and cdl_fmu/slaves as ``cdl_fmu_<hash>``: the sources, with only their
    ``cdl_fmu`` imports renamed, so no installed copy and no other build can stand in for them."""
    import cdl_fmu
    from cdl_fmu.build import bundle_name, rename_imports

    name = bundle_name()
    src = __import__("pathlib").Path(cdl_fmu.__file__).parent
    bundled = models["controller"].unzipdir / "resources" / name
    assert not (models["controller"].unzipdir / "resources" / "cdl_fmu").exists()
    for sub in ("core", "slaves"):
        for f in (src / sub).glob("*.py"):
            text = f.read_text()
            assert (bundled / sub / f.name).read_text() == rename_imports(text, name), f
    assert "from cdl_fmu." not in (bundled / "slaves" / "base.py").read_text()
    assert rename_imports("from cdl_fmu.core import x\nimport cdl_fmu.slaves\ncdl_fmu_x = 1", "P") == \
        "from P.core import x\nimport P.slaves\ncdl_fmu_x = 1"


@pytest.mark.parametrize("role,params,match", [
    ("observer", {"eps": 0.0}, "eps"),
    ("observer", {"l1": -1.0}, "Hurwitz"),
    ("plant", {"m": 0.0}, "m must be"),
    ("controller", {"rbf_sigma": 0.0}, "sigma"),
    ("controller", {"wbar_start": 10.0, "wbar_end": 5.0}, "wbar_end"),
    ("reference", {"a_x": -1.0}, "a_x"),
])
def test_bad_parameter_is_an_fmi_error_with_a_message(models, role, params, match):
    inst = instance(models[role], f"bad_{role}")
    inst.instantiate()
    inst.setup(0.0)
    inst.set_values(params)
    with pytest.raises(FmuCallError, match=match) as exc:
        inst.exit_init()
    assert exc.value.status >= 3
    inst.terminate_and_free()


def test_bad_mode_string(models):
    inst = instance(models["controller"], "bad_mode")
    inst.instantiate()
    inst.setup(0.0)
    inst.set_strings({"mode": "sleepy"})
    with pytest.raises(FmuCallError, match="mode"):
        inst.exit_init()
    inst.terminate_and_free()


def test_nan_input_is_an_error_not_a_nan_output(models):
    p = _start(models["plant"], "plant_nan")
    p.set_values({"tau_right": math.nan})
    with pytest.raises(FmuCallError, match="non-finite input tau_right"):
        p.stepper()(0.0, H)
    p.terminate_and_free()


def test_setting_an_output_is_refused(models):
    p = _start(models["plant"], "plant_out")
    with pytest.raises(FmuCallError, match="cannot be set"):
        p.set_values({"x": 1.0})
    p.terminate_and_free()


def test_many_failures_leave_the_process_healthy(fmu_cache, tmp_path):
    """PythonFMU 0.7 over-releases the slave and its class on every Python exception; the base slave
    balances the references. Dozens of failing instances, then normal work, in a fresh process."""
    import subprocess
    import sys

    script = f"""
import math
from orchestrator.fmi_master.errors import FmuCallError
from orchestrator.fmi_master.instances import instance
from orchestrator.fmi_master.loader import load_model
m = load_model(r"{fmu_cache / 'UnicyclePlant.fmu'}")
for k in range(40):
    i = instance(m, f"bad{{k}}"); i.instantiate(); i.setup(0.0)
    if k % 2:
        i.set_values({{"m": -1.0}})
        try: i.exit_init()
        except FmuCallError: pass
    else:
        i.exit_init(); i.set_values({{"tau_right": math.nan}})
        try: i.stepper()(0.0, 1e-3)
        except FmuCallError: pass
    i.terminate_and_free()
ok = []
for k in range(5):
    i = instance(m, f"good{{k}}"); i.instantiate(); i.setup(0.0); i.set_values({{"v0": 1.0}}); i.exit_init()
    s = i.stepper()
    for n in range(100): s(n * 1e-3, 1e-3)
    ok.append(i.get_values(["x"])[0]); i.terminate_and_free()
print("OK", ok)
"""
    r = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True, timeout=120)
    assert r.returncode == 0, r.stderr[-2000:]
    assert r.stdout.startswith("OK")


def test_fmus_run_without_an_installed_cdl_fmu(fmu_cache, tmp_path):
    """Only Python, NumPy (and fmpy as the host) and the FMU: the installed package is hidden, so
    the FMU must import the core it bundles under resources/."""
    import subprocess
    import sys
    from pathlib import Path

    repo = Path(__file__).resolve().parents[2]
    script = HIDE_CDL_FMU.format(repo=repo) + step_each(fmu_cache, ROLES.values(), terminate=True) + """
assert importlib.util.find_spec("cdl_fmu") is None  # the FMUs did not put one on the path
print("OK", [m.__file__ for k, m in sys.modules.items() if k.startswith("cdl_fmu_")][0])
"""
    r = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True, timeout=120, cwd=tmp_path)
    assert r.returncode == 0, r.stderr[-2000:]
    assert r.stdout.startswith("OK") and "/resources/cdl_fmu_" in r.stdout
