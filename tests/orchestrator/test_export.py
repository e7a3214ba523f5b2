"""The trained-controller FMU: validates clean, carries W_bar as start values, and closes the loop
in a plain fmpy loop (no project code on the loop) exactly as the master's experience phase does."""

import numpy as np
import pytest

from ..helpers import assert_bad, cli

pytestmark = pytest.mark.integration
SHORT = ["--step", "0.002", "--quiet", "--no-figures"]


@pytest.fixture(scope="module")
def learned(tmp_path_factory, fmu_cache):
    d = tmp_path_factory.mktemp("learned")
    r = cli("run", "paper", "--engine", "monolithic", "--t-learn", "6", "--window", "3", "--t-exp", "0",
            "--out", d / "learn", *SHORT)
    assert r.returncode == 0, r.stderr
    w = d / "learn" / "weights.npz"
    r = cli("run", "paper", "--weights", w, "--t-exp", "4", "--output-interval", "0.002", "--out", d / "exp", *SHORT)
    assert r.returncode == 0, r.stderr
    return w, d / "exp"


def _fmpy_closed_loop(fmus, controller_fmu, ref, T=4.0, h=0.002):
    """Plant + observer + reference + trained controller wired by hand with fmpy's API."""
    from fmpy import extract, read_model_description
    from fmpy.fmi2 import FMU2Slave

    def inst(path, name, params=None):
        md = read_model_description(str(path))
        f = FMU2Slave(guid=md.guid, unzipDirectory=extract(str(path)),
                      modelIdentifier=md.coSimulation.modelIdentifier, instanceName=name)
        vr = {v.name: v.valueReference for v in md.modelVariables}
        f.instantiate()
        f.setupExperiment(startTime=0.0)
        f.enterInitializationMode()
        if params:
            f.setReal([vr[k] for k in params], list(params.values()))
        return f, vr

    plant, pv = inst(fmus / "UnicyclePlant.fmu", "p")
    obs, ov = inst(fmus / "HighGainObserver.fmu", "o")
    refi, rv = inst(fmus / "EllipseReference.fmu", "r", ref)
    ctl, cv = inst(controller_fmu, "c")
    for f in (plant, obs, refi, ctl):
        f.exitInitializationMode()
    pose, est = ["x", "y", "theta"], ["v_hat", "omega_hat"]
    refs = ["x_r", "y_r", "theta_r", "v_r", "omega_r", "v_r_dot", "omega_r_dot"]
    xs = []
    for k in range(int(round(T / h)) + 1):
        q = plant.getReal([pv[n] for n in pose])
        e = obs.getReal([ov[n] for n in est])
        r = refi.getReal([rv[n] for n in refs])
        xs.append((k * h, q[0], q[1]))
        ctl.setReal([cv[n] for n in pose + est + refs], q + e + r)
        tau = ctl.getReal([cv["tau_right"], cv["tau_left"]])
        obs.setReal([ov[n] for n in pose], q)
        plant.setReal([pv["tau_right"], pv["tau_left"]], tau)
        if k * h >= T - 1e-12:
            break
        for f in (plant, obs, refi, ctl):
            f.doStep(k * h, h)
    for f in (plant, obs, refi, ctl):
        f.terminate()
        f.fmi2FreeInstance(f.component)
    return np.array(xs)


def test_trained_controller_closes_the_loop_like_the_master(tmp_path, learned, fmu_cache):
    from fmpy import read_model_description

    weights, exp_dir = learned
    out = tmp_path / "Trained.fmu"
    r = cli("export-controller", "--weights", weights, "--vehicle", "1", "--out", out)
    assert r.returncode == 0, r.stderr
    assert "zero problems" in r.stdout
    md = read_model_description(str(out))
    start = {v.name: v.start for v in md.modelVariables}
    with np.load(weights) as z:
        W = z["W_bar"][0]
    assert float(start["W_learned[7,2]"]) == W[6, 1]
    assert start["mode"] == "experience"
    # vehicle 1 follows reference 3 in experience (paper assignment)
    ref3 = {"a_x": 2.0, "a_y": 3.0, "phase": 1.5707963267948966}
    loop = _fmpy_closed_loop(fmu_cache, out, ref3)
    master = np.genfromtxt(exp_dir / "experience.csv", delimiter=",", names=True, deletechars="")
    np.testing.assert_allclose(loop[:, 0], master["time"], atol=1e-12)
    np.testing.assert_allclose(loop[:, 1], master["plant_1.x"], atol=1e-9)
    np.testing.assert_allclose(loop[:, 2], master["plant_1.y"], atol=1e-9)


@pytest.mark.long
def test_trained_controller_as_fmi3_carries_w_bar_as_one_array(tmp_path, learned):
    from fmpy import read_model_description

    weights, _ = learned
    out = tmp_path / "Trained3.fmu"
    r = cli("export-controller", "--weights", weights, "--vehicle", "2", "--out", out, "--flavour", "native",
            "--fmi-version", "3")
    assert r.returncode == 0, r.stderr
    assert "zero problems" in r.stdout
    v = {x.name: x for x in read_model_description(str(out)).modelVariables}
    with np.load(weights) as z:
        W = z["W_bar"][1]
    assert [float(x) for x in v["W_learned"].start.split()] == W.ravel().tolist()  # row-major, as FMI 3.0
    assert v["mode"].start == "experience" and md_version(out) == "3.0"
    assert_bad(cli("export-controller", "--weights", weights, "--vehicle", "2", "--out", tmp_path / "p.fmu",
                    "--fmi-version", "3"), "FMI 3.0 FMUs are native only")


def md_version(fmu) -> str:
    from fmpy import read_model_description

    return read_model_description(str(fmu)).fmiVersion


def test_export_controller_bad_input(tmp_path, learned):
    weights, _ = learned
    r = cli("export-controller", "--weights", weights, "--vehicle", "9", "--out", tmp_path / "x.fmu")
    assert_bad(r, "vehicle 9 is out of range")
    assert not (tmp_path / "x.fmu").exists()
    bad = tmp_path / "bad.npz"
    bad.write_bytes(b"nope")
    r = cli("export-controller", "--weights", bad, "--vehicle", "1", "--out", tmp_path / "y.fmu")
    assert_bad(r, "not a readable")
    assert not (tmp_path / "y.fmu").exists()


@pytest.mark.long
def test_trained_controller_instantiates_repeatedly(tmp_path, learned):
    import subprocess
    import sys

    weights, _ = learned
    out = tmp_path / "T.fmu"
    assert cli("export-controller", "--weights", weights, "--vehicle", "2", "--out", out).returncode == 0
    script = f"""
from orchestrator.fmi_master.instances import instance
from orchestrator.fmi_master.loader import load_model
m = load_model(r"{out}")
for k in range(4):
    i = instance(m, "t"); i.instantiate(); i.setup(0.0); i.exit_init(); i.stepper()(0.0, 1e-3); i.terminate_and_free()
print("OK", m.name)
"""
    r = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True, timeout=120)
    assert r.returncode == 0, r.stderr[-2000:]
    assert r.stdout.strip() == "OK TrainedCdlController"
