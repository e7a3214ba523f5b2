"""Complete FMU state: save at t1, run to t2, restore, run to t2 again: bit-identical; and the same
after serialising into a fresh instance. The state covers the integrator state, observer estimates,
NN weights and the W_bar accumulator, not only registered variables."""
import numpy as np
import pytest

from orchestrator.fmi_master.instances import instance

pytestmark = pytest.mark.integration
H = 1e-3

CASES = {
    "plant": ({"v0": 0.5}, lambda k: {"tau_right": 0.02 + 0.001 * np.sin(k), "tau_left": 0.01}),
    "observer": ({}, lambda k: {"x": 0.01 * k, "y": 0.002 * k * k, "theta": 0.3 + 0.01 * k}),
    "reference": ({"a_x": 2.0, "a_y": 3.0}, lambda k: {}),
    # the W_bar window opens inside the run so the accumulator is part of the state
    "controller": ({"wbar_start": 0.005, "wbar_end": 1.0, "degree": 1.0},
                   lambda k: {"v_hat": 1.0 + 0.01 * k, "omega_hat": 0.8, "v_r": 1.2, "x_r": 0.3,
                              "neighbour_sum[3,1]": 0.01 * k}),
}


def _outputs(model):
    return [v.name for v in model.model_description.modelVariables if v.causality == "output"]


def _run(inst, drive, k0, k1):
    step = inst.stepper()
    for k in range(k0, k1):
        inst.set_values(drive(k))
        step(k * H, H)


@pytest.mark.parametrize("role", list(CASES))
def test_state_restore_and_serialize_are_bit_identical(models, role):
    model = models[role]
    assert model.model_description.coSimulation.canGetAndSetFMUstate
    assert model.model_description.coSimulation.canSerializeFMUstate
    params, drive = CASES[role]
    outs = _outputs(model)
    a = instance(model, f"state_{role}_a")
    a.instantiate()
    a.setup(0.0)
    a.set_values(params)
    a.exit_init()
    _run(a, drive, 0, 20)
    saved = a.get_state()
    _run(a, drive, 20, 40)
    first = a.get_values(outs)
    a.set_state(saved)
    _run(a, drive, 20, 40)
    np.testing.assert_array_equal(a.get_values(outs), first)

    blob = a.serialize_state(saved)
    b = instance(model, f"state_{role}_b")
    b.instantiate()
    b.setup(0.0)
    b.set_values(params)
    b.exit_init()
    b.set_state(b.deserialize_state(blob))
    _run(b, drive, 20, 40)
    np.testing.assert_array_equal(b.get_values(outs), first)
    a.free_state(saved)
    a.terminate_and_free()
    b.terminate_and_free()
