"""Any communication step: the FMUs that integrate split a host's step into equal substeps no longer than
their ``solver_step`` (1 ms by default), with the inputs held, as a co-simulation FMU with its own solver does."""
import math
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from orchestrator.fmi_master.errors import FmuCallError
from orchestrator.fmi_master.instances import instance

from ..hosts.hostlib import HIDE_CDL_FMU

pytestmark = pytest.mark.integration
REPO = Path(__file__).resolve().parents[2]

INPUTS = {
    "plant": {"tau_right": 0.03, "tau_left": 0.01},
    "observer": {"x": 0.2, "y": -0.1, "theta": 0.3},
    "controller": {"x": 0.1, "y": 0.05, "theta": 0.2, "v_hat": 0.8, "omega_hat": 0.6, "x_r": 0.3, "y_r": 0.2,
                   "theta_r": 0.5, "v_r": 1.0, "omega_r": 0.9, "v_r_dot": 0.1, "omega_r_dot": -0.1,
                   "neighbour_sum[3,1]": 0.02},
}
OUTPUTS = {
    "plant": ["x", "y", "theta", "v", "omega"],
    "observer": ["v_hat", "omega_hat", "theta_hat", "p_x_hat"],
    "controller": ["W_hat[1,1]", "W_hat[13,1]", "W_hat[13,2]", "W_hat_norm1_v", "tau_right", "W_bar[13,1]"],
}


def _start(model, params=None, inputs=None, name="i"):
    inst = instance(model, name)
    inst.instantiate()
    inst.setup(0.0)
    inst.set_values(params or {})
    inst.set_values(inputs or {})
    inst.exit_init()
    return inst


@pytest.mark.parametrize("role", sorted(INPUTS))
def test_one_long_step_is_its_substeps_bit_for_bit(models, role):
    """A 10 ms host step = ten 1 ms host steps with the same inputs, to the last bit (substeps t0 + j dt)."""
    params = {"wbar_start": 0.0, "wbar_end": 1.0} if role == "controller" else {}
    one, ten = _start(models[role], params, INPUTS[role], "one"), _start(models[role], params, INPUTS[role], "ten")
    for k in range(5):
        one.do_step(k * 0.01, 0.01)
        for j in range(10):
            ten.do_step(k * 0.01 + j * 0.001, 0.001)
    a, b = one.get_values(OUTPUTS[role]), ten.get_values(OUTPUTS[role])
    assert np.array_equal(a, b), (a, b)
    assert np.all(np.isfinite(a)) and np.any(a != 0.0)
    one.terminate_and_free(), ten.terminate_and_free()


def test_a_step_not_a_multiple_is_split_into_equal_substeps(models):
    """h = 2.5 ms with solver_step = 1 ms: three substeps of h/3 (the inputs held)."""
    a, b = _start(models["plant"], inputs=INPUTS["plant"], name="a"), _start(models["plant"], inputs=INPUTS["plant"],
                                                                                name="b")
    a.do_step(0.0, 0.0025)
    dt = 0.0025 / 3
    for j in range(3):
        b.do_step(j * dt, dt)
    assert np.array_equal(a.get_values(OUTPUTS["plant"]), b.get_values(OUTPUTS["plant"]))
    a.terminate_and_free(), b.terminate_and_free()


def test_a_step_equal_to_the_solver_step_is_one_step(models):
    """At h = solver_step nothing is split: a plant with solver_step = 10 ms stepping 10 ms differs from the
    default (ten substeps), and equals a solver_step of 1 s (no split either)."""
    outs = []
    for hs in (0.01, 1.0, 0.001):
        p = _start(models["plant"], {"solver_step": hs}, INPUTS["plant"], name=f"p{hs}")
        for k in range(20):
            p.do_step(k * 0.01, 0.01)
        outs.append(p.get_values(OUTPUTS["plant"]))
        p.terminate_and_free()
    assert np.array_equal(outs[0], outs[1])
    assert not np.array_equal(outs[0], outs[2]) and np.allclose(outs[0], outs[2], rtol=1e-4)


def test_the_observer_refuses_a_solver_step_beyond_its_stability_limit(models):
    inst = instance(models["observer"], "o")
    inst.instantiate()
    inst.setup(0.0)
    inst.set_values({"eps": 0.01, "solver_step": 0.05})
    with pytest.raises(FmuCallError) as e:
        inst.exit_init()
    assert "stability limit 0.0262 s" in str(e.value) and "solver_step" in str(e.value)
    inst.terminate_and_free()
    inst = instance(models["plant"], "p")
    inst.instantiate()
    inst.setup(0.0)
    inst.set_values({"solver_step": 0.0})
    with pytest.raises(FmuCallError, match="solver_step must be a finite number > 0"):
        inst.exit_init()
    inst.terminate_and_free()


SIMULATE = """
import json, math, sys
from fmpy import simulate_fmu
out = {}
for path in sys.argv[2:]:
    r = simulate_fmu(path, stop_time=0.5, output_interval=float(sys.argv[1]))
    names = [n for n in r.dtype.names if n != "time"]
    out[path] = [len(r), r["time"][-1], all(math.isfinite(float(r[n][-1])) for n in names)]
print(json.dumps(out))
"""


@pytest.mark.parametrize("flavour", ["python", "native"])
@pytest.mark.parametrize("interval", [0.1, 0.01])
def test_fmpy_simulate_fmu_runs_every_fmu_at_a_hosts_step(request, interval, flavour):
    """``fmpy.simulate_fmu`` picks the communication step from the output interval: 0.1 s and 0.01 s run every
    FMU of both flavours to the end with finite outputs (a plain fmpy process, no project code)."""
    import json

    d = request.getfixturevalue("fmu_cache" if flavour == "python" else "native_fmus")
    paths = [str(p) for p in sorted(d.glob("*.fmu"))]
    assert len(paths) == 5
    script = HIDE_CDL_FMU.format(repo=REPO) + SIMULATE
    r = subprocess.run([sys.executable, "-c", script, str(interval), *paths], capture_output=True, text=True,
                       timeout=300, cwd=REPO.parent)
    assert r.returncode == 0, r.stderr[-2000:]
    got = json.loads(r.stdout)
    for p in paths:
        rows, t_end, finite = got[p]
        assert rows == round(0.5 / interval) + 1 and math.isclose(t_end, 0.5) and finite, (p, got[p])
