"""The pose sensor in scenarios: transparent when ideal, deterministic when noisy, refused where unsupported."""
import csv
import json

import numpy as np
import pytest
import tomli_w

from orchestrator.scenario import builtin

from ..helpers import cli

pytestmark = pytest.mark.integration


def _scenario(tmp_path, name, sensor=None, vehicle_sensor=None, **sim):
    rs = builtin("pair")
    d = rs.to_toml_dict()
    d["simulation"].update({"t_learn": 1.0, "wbar_window": 0.5, "t_exp": 0.5, **sim})
    if sensor is not None:
        d["sensor"] = sensor
    if vehicle_sensor is not None:
        d["vehicles"][1]["sensor"] = vehicle_sensor
    f = tmp_path / f"{name}.toml"
    f.write_text(tomli_w.dumps(d))
    return f


def _csv(path):
    with open(path) as f:
        rows = list(csv.reader(f))
    return rows[0], np.array([[float(x) for x in r] for r in rows[1:]])


@pytest.fixture(scope="module")
def plain(tmp_path_factory, fmu_cache):
    d = tmp_path_factory.mktemp("plain")
    r = cli("run", _scenario(d, "plain"), "--out", d / "out", "--quiet", "--no-figures")
    assert r.returncode == 0, r.stderr
    return d / "out"


@pytest.mark.long
def test_an_ideal_sensor_is_transparent_bit_for_bit(tmp_path, plain):
    """Zero noise, the communication step as the period, no latency: every output of the run without a
    sensor, to the last bit, plus the measured pose (equal to the true one)."""
    for period in (0.0, 0.001):
        out = tmp_path / f"ideal{period}"
        r = cli("run", _scenario(tmp_path, f"ideal{period}", sensor={"period": period}), "--out", out, "--quiet",
                "--no-figures")
        assert r.returncode == 0, r.stderr
        for phase in ("learning", "experience"):
            h0, a = _csv(plain / f"{phase}.csv")
            h1, b = _csv(out / f"{phase}.csv")
            assert [c for c in h1 if c not in h0] == [f"sensor_{i}.{v}" for i in (1, 2) for v in
                                                    ("x_meas", "y_meas", "theta_meas")]
            for c in h0:
                assert np.array_equal(a[:, h0.index(c)], b[:, h1.index(c)]), (phase, c)
            assert np.array_equal(b[:, h1.index("sensor_1.x_meas")], b[:, h1.index("plant_1.x")])


def test_a_noisy_sensor_is_deterministic_and_measured_from_the_true_pose(tmp_path, plain):
    sensor = {"noise_std": 0.002, "period": 0.002, "seed": 7}
    outs = []
    for k in range(2):
        out = tmp_path / f"noisy{k}"
        r = cli("run", _scenario(tmp_path, f"noisy{k}", sensor=sensor), "--out", out, "--quiet", "--no-figures")
        assert r.returncode == 0, r.stderr
        outs.append(out)
    assert (outs[0] / "learning.csv").read_bytes() == (outs[1] / "learning.csv").read_bytes()  # same seed
    h, a = _csv(outs[0] / "learning.csv")
    noise = a[:, h.index("sensor_1.x_meas")] - a[:, h.index("plant_1.x")]
    assert 0.001 < np.std(noise) < 0.004  # the measured pose is noisy
    # the tracking error of the metrics is the true pose's, not the measured one's
    x, y, th = (a[:, h.index(f"plant_1.{v}")] for v in ("x", "y", "theta"))
    xr, yr = a[:, h.index("reference_1.x_r")], a[:, h.index("reference_1.y_r")]
    xe = np.cos(th) * (xr - x) + np.sin(th) * (yr - y)
    ye = -np.sin(th) * (xr - x) + np.cos(th) * (yr - y)
    np.testing.assert_allclose(a[:, h.index("vehicle_1.tracking_error")], np.hypot(xe, ye), rtol=1e-12, atol=1e-14)
    m0 = json.loads((plain / "metrics.json").read_text())
    m1 = json.loads((outs[0] / "metrics.json").read_text())
    assert min(m1["learning"]["observer_rms_v"]) > 1.5 * max(m0["learning"]["observer_rms_v"])
    # each vehicle has its own stream (their independence is tested on the FMU, tests/slaves/test_pose_sensor.py)
    n2 = a[:, h.index("sensor_2.x_meas")] - a[:, h.index("plant_2.x")]
    assert not np.allclose(noise, n2)


@pytest.mark.parametrize("sensor,vehicle,needle", [
    (None, {"seed": 1}, "needs a [sensor] table"),
    ({"period": 0.0015}, None, "not a multiple of the step"),
    ({"noise_std": -1.0}, None, "noise_std"),
    ({"colour": 1}, None, "colour"),
])
def test_bad_sensor_tables(tmp_path, sensor, vehicle, needle):
    r = cli("run", _scenario(tmp_path, "bad", sensor=sensor, vehicle_sensor=vehicle), "--out", tmp_path / "o")
    assert r.returncode == 2 and needle in r.stderr and len(r.stderr.strip().splitlines()) == 1, r.stderr
    assert not (tmp_path / "o").exists()


def test_where_the_sensor_is_not_supported_it_is_refused_in_one_line(tmp_path, fmu_cache):
    f = _scenario(tmp_path, "s", sensor={"noise_std": 0.001})
    r = cli("run", f, "--engine", "monolithic", "--out", tmp_path / "m")
    assert r.returncode == 2 and "no sensor model" in r.stderr and not (tmp_path / "m").exists(), r.stderr


@pytest.mark.long
def test_the_ssp_export_carries_the_sensor(tmp_path, fmu_cache):
    """A noisy, held, delayed sensor exported to SSP (its Integer parameters as ssv:Integer) and run from the
    archive gives the scenario's learning phase: same noise draws, same closed loop."""
    from orchestrator.ssp import read_ssp_structure

    f = _scenario(tmp_path, "s", sensor={"noise_std": 0.002, "period": 0.004, "latency": 1, "seed": 5},
                  vehicle_sensor={"seed": 9})
    r = cli("run", f, "--out", tmp_path / "run", "--quiet", "--no-figures", "--t-exp", "0")
    assert r.returncode == 0, r.stderr
    r = cli("export-ssp", f, "--out", tmp_path / "s.ssp")
    assert r.returncode == 0, r.stderr
    st = read_ssp_structure(tmp_path / "s.ssp")
    assert st.component("sensor_2").integers["seed"] == 9 and st.component("sensor_1").integers["latency"] == 1
    assert st.component("sensor_1").model == "resources/PoseSensor.fmu"
    r = cli("run", tmp_path / "s.ssp", "--out", tmp_path / "ssp", "--quiet")
    assert r.returncode == 0, r.stderr
    h_run, run = _csv(tmp_path / "run" / "learning.csv")
    h_ssp, ssp = _csv(tmp_path / "ssp" / "ssp.csv")
    np.testing.assert_array_equal(run[:, 0], ssp[:, 0])
    for col in ("plant_1.x", "plant_2.theta", "sensor_2.x_meas", "controller_1.tau_right"):
        np.testing.assert_allclose(ssp[:, h_ssp.index(col)], run[:, h_run.index(col)], rtol=0, atol=1e-12, err_msg=col)
    noise = run[:, h_run.index("sensor_1.x_meas")] - run[:, h_run.index("plant_1.x")]
    assert np.abs(noise).max() > 1e-3  # the sensor is in the loop, not bypassed


def test_a_sweep_over_the_sensor(tmp_path, fmu_cache):
    out = tmp_path / "sw"
    r = cli("sweep", "pair", "--set", "sensor.noise_std=0,0.003", "--set", "simulation.t_learn=0.4",
            "--set", "simulation.wbar_window=0.2", "--set", "simulation.t_exp=0.2", "--out", out, "--quiet")
    assert r.returncode == 0, r.stderr
    with open(out / "sweep.csv") as f:
        rows = list(csv.DictReader(f))
    assert [float(x["sensor.noise_std"]) for x in rows] == [0.0, 0.003]
    assert float(rows[1]["learning_observer_rms_v_max"]) > float(rows[0]["learning_observer_rms_v_max"])
