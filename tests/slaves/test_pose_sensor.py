"""The PoseSensor FMU alone, through fmpy: noise statistics, hold, quantization, latency, determinism, state."""
import math

import numpy as np
import pytest

from cdl_fmu.core.params import ParameterError
from cdl_fmu.core.sensor import PoseSensorModel, SensorParams, quantize
from orchestrator.fmi_master.errors import FmuCallError
from orchestrator.fmi_master.instances import instance
from orchestrator.fmi_master.loader import load_model

pytestmark = pytest.mark.integration
H = 1e-3
OUT = ["x_meas", "y_meas", "theta_meas"]


@pytest.fixture(scope="module")
def sensor(fmu_cache):
    return load_model(fmu_cache / "PoseSensor.fmu", "PoseSensor")


def _start(model, name, params=None, ints=None, pose=(0.0, 0.0, 0.0)):
    inst = instance(model, name)
    inst.instantiate()
    inst.setup(0.0)
    inst.set_values(dict(params or {}, x=pose[0], y=pose[1], theta=pose[2]))
    inst.set_integers(ints or {})
    inst.exit_init()
    return inst


def _run(inst, steps, pose=lambda k: (1.0, -2.0, 0.5), start=0):
    rows = []
    step = inst.stepper()
    for k in range(start, start + steps):
        x, y, th = pose(k)
        inst.set_values({"x": x, "y": y, "theta": th})
        rows.append(inst.get_values(OUT))
        step(k * H, H)
    return np.array(rows)


def test_noise_mean_and_standard_deviation_match_the_parameters(sensor):
    sig = {"noise_std_x": 0.01, "noise_std_y": 0.02, "noise_std_theta": 0.005}
    inst = _start(sensor, "stats", sig, {"seed": 3})
    n = 20000
    y = _run(inst, n)
    inst.terminate_and_free()
    truth = np.array([1.0, -2.0, 0.5])
    s = np.array(list(sig.values()))
    assert np.all(np.abs(y.mean(axis=0) - truth) < 4 * s / math.sqrt(n))  # 4 standard errors
    assert np.all(np.abs(y.std(axis=0, ddof=1) / s - 1) < 0.025)  # the std's standard error is 0.5 %
    # channels and samples independent
    z = (y - truth) / s
    assert abs(np.corrcoef(z[:, 0], z[:, 1])[0, 1]) < 0.03 and abs(np.corrcoef(z[1:, 0], z[:-1, 0])[0, 1]) < 0.03


def test_exact_without_noise_every_step_no_latency(sensor):
    inst = _start(sensor, "exact")
    def pose(k):
        return math.sin(0.01 * k), 0.3 * k * H, 0.1 * k

    y = _run(inst, 300, pose)
    inst.terminate_and_free()
    assert np.array_equal(y, np.array([pose(k) for k in range(300)]))  # bit for bit: the sensor is transparent


def test_sample_and_hold_between_samples(sensor):
    inst = _start(sensor, "hold", {"period": 5 * H})
    y = _run(inst, 50, lambda k: (float(k), 0.0, 0.0))
    inst.terminate_and_free()
    assert np.array_equal(y[:, 0], np.repeat(np.arange(0.0, 50.0, 5.0), 5))  # sampled at t = 0, 5h, 10h, ...


def test_quantization(sensor):
    inst = _start(sensor, "quant", {"quant_x": 0.01, "quant_theta": 0.05})
    def pose(k):
        return 0.0123 * k, 0.777, 0.0314 * k

    y = _run(inst, 100, pose)
    inst.terminate_and_free()
    p = np.array([pose(k) for k in range(100)])
    assert np.allclose(y[:, 0], 0.01 * np.round(p[:, 0] / 0.01), rtol=0, atol=1e-15)
    assert np.allclose(y[:, 2], 0.05 * np.round(p[:, 2] / 0.05), rtol=0, atol=1e-15)
    assert np.array_equal(y[:, 1], p[:, 1])  # not quantized
    assert np.allclose(np.round(y[:, 0] / 0.01), y[:, 0] / 0.01, atol=1e-9)


def test_latency_in_samples(sensor):
    inst = _start(sensor, "late", {"period": 2 * H}, {"latency": 3})
    y = _run(inst, 40, lambda k: (float(k), 0.0, 0.0))
    inst.terminate_and_free()
    # samples at k = 0, 2, 4, ...; the output is the sample taken 3 samples (6 steps) earlier; the first one
    # is held until three more exist
    want = [0.0 if k < 6 else float(2 * (k // 2) - 6) for k in range(40)]
    assert y[:, 0].tolist() == want


def test_seeds_streams_and_determinism(sensor):
    def noise(name, seed, stream=0):
        inst = _start(sensor, name, {"noise_std_x": 0.1}, {"seed": seed, "stream": stream})
        y = _run(inst, 200)[:, 0]
        inst.terminate_and_free()
        return y

    a, b = noise("a", 11), noise("b", 11)
    assert np.array_equal(a, b)  # the same seed: bit-identical
    assert not np.allclose(a, noise("c", 12))  # another seed
    assert not np.allclose(a, noise("d", 11, stream=1))  # another vehicle's stream


def test_common_random_numbers_across_noise_levels(sensor):
    """Every sample draws its normals whatever sigma is: two noise levels see the same draws, scaled."""
    ys = []
    for k, s in enumerate((0.01, 0.03)):
        inst = _start(sensor, f"crn{k}", {"noise_std_x": s}, {"seed": 5})
        ys.append(_run(inst, 100)[:, 0] - 1.0)
        inst.terminate_and_free()
    assert np.allclose(ys[1], 3 * ys[0], rtol=1e-12, atol=1e-15)


def test_state_restore_continues_the_same_random_stream(sensor):
    params, ints = {"noise_std_x": 0.05, "noise_std_theta": 0.01, "period": 3 * H, "quant_y": 0.01}, {"seed": 9,
                                                                                                      "latency": 2}
    def pose(k):
        return 0.01 * k, 0.002 * k, 0.0

    inst = _start(sensor, "st", params, ints)
    _run(inst, 100, pose)
    state = inst.get_state()
    first = _run(inst, 100, pose, start=100)
    inst.set_state(state)
    again = _run(inst, 100, pose, start=100)
    assert np.array_equal(first, again)
    blob = inst.serialize_state(state)
    fresh = _start(sensor, "fresh", params, ints)
    fresh.set_state(fresh.deserialize_state(blob))
    assert np.array_equal(_run(fresh, 100, pose, start=100), first)  # through bytes, into another instance
    inst.free_state(state)
    inst.terminate_and_free()
    fresh.terminate_and_free()


@pytest.mark.parametrize("params,ints,needle", [({"noise_std_x": -1.0}, {}, "noise_std_x"),
                                                ({"period": math.nan}, {}, "period"),
                                                ({"quant_theta": -0.1}, {}, "quant_theta"),
                                                ({}, {"latency": -1}, "latency")])
def test_bad_parameters_are_refused_at_initialization(sensor, params, ints, needle):
    with pytest.raises(FmuCallError, match=needle) as exc:
        _start(sensor, "bad", params, ints)
    assert exc.value.status == 3


def test_core_model_and_quantize():
    assert quantize(np.array([0.014, -0.016, 3.0]), np.array([0.01, 0.01, 0.0])).tolist() == [0.01, -0.02, 3.0]
    with pytest.raises(ParameterError, match="seed"):
        SensorParams(seed=1.5).validate()
    m = PoseSensorModel(SensorParams(noise_std_x=1.0, seed=1))
    first = m.measure(0.0, [0.0, 0.0, 0.0]).copy()
    assert np.array_equal(m.measure(0.0, [0.0, 0.0, 0.0]), first)  # reading twice draws nothing new
    assert m.measure(0.0, [1.0, 0.0, 0.0])[0] == first[0] + 1.0  # a new input at the same instant: same noise
