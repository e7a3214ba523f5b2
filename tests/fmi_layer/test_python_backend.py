"""The Python flavour's fast path: our FMI layer steps a slave and refreshes its feedthrough outputs without the
Python entry points (``TableSlave._fast_path``, ``backend_python.c``), and must answer exactly as they do.

Each FMU here is driven through fmpy at the 1 ms step (no substeps: the fast path) and its slave class is
driven in this process through its Python entry points (``do_step``, ``get_real``, ``set_real``), the same
calls in the same order: same values bit for bit, same failures, same messages.
"""
import math

import numpy as np
import pytest

from cdl_fmu.build import build_script
from orchestrator.fmi_master.errors import FmuCallError
from orchestrator.fmi_master.instances import instance
from orchestrator.fmi_master.loader import load_model

pytestmark = pytest.mark.integration
H = 1e-3

PLANT = '''
import math
from cdl_fmu.slaves.unicycle_plant import UnicyclePlant as Fmi2Slave

FAULT = "{fault}"


class UnicyclePlant(Fmi2Slave):
    """A plant that fails on purpose from t = 0.01 s: {fault}."""

    def _step(self, t, h):
        if t >= 0.01 and FAULT == "raise":
            raise RuntimeError("deliberate failure inside _step")
        super()._step(t, h)
        if t >= 0.01 and FAULT == "nan":
            self._out[:] = math.nan

    def do_step(self, current_time, step_size):
        ok = super().do_step(current_time, step_size)
        return not (FAULT == "discard" and current_time >= 0.01) and ok
'''

CONTROLLER = '''
from cdl_fmu.slaves.cdl_controller import CdlController as Fmi2Slave

FAULT = "{fault}"


class CdlController(Fmi2Slave):
    """A controller whose feedthrough refresh fails on purpose from its 30th call: {fault}."""

    def _refresh(self):
        self.refreshes = getattr(self, "refreshes", 0) + 1
        if FAULT == "refresh" and self.refreshes >= 30:
            raise ValueError("deliberate failure inside _refresh")
        super()._refresh()
'''


def _slave_class(source: str, name: str):
    ns: dict = {}
    exec(compile(source, f"<{name}>", "exec"), ns)
    return ns[name]


@pytest.fixture(scope="module")
def built(tmp_path_factory, fmu_cache):
    d = tmp_path_factory.mktemp("fast_path")
    out = {}
    for kind, source, name, faults in (("plant", PLANT, "UnicyclePlant", ("none", "raise", "nan", "discard")),
                                       ("controller", CONTROLLER, "CdlController", ("none", "refresh"))):
        for fault in faults:
            script = d / f"{kind}_{fault}.py"
            script.write_text(source.format(fault=fault))
            fmu = build_script(script, d / f"{kind}_{fault}.fmu")
            out[kind, fault] = (load_model(fmu, name), source.format(fault=fault), name)
    return out


class _InProcess:
    """The slave class through its Python entry points, as PythonFMU's own wrapper would call them."""

    def __init__(self, source, name, inst_name):
        self.s = _slave_class(source, name)(instance_name=inst_name)
        self.s.setup_experiment(0.0)
        self.s.enter_initialization_mode()
        self.s.exit_initialization_mode()

    def messages(self):
        return [m.msg for m in self.s.log_queue]


def _drive(model, source, name, inputs, outputs, steps, seed=1):
    """The same calls on the FMU (fast path) and in process: per step, set ``inputs`` (random values), read
    ``outputs``, step. Returns for each side the outputs read, the step it stopped at and how."""
    rng = np.random.default_rng(seed)
    values = rng.uniform(-0.5, 0.5, size=(steps, len(inputs)))
    fmu = instance(model, "subject")
    fmu.instantiate()
    fmu.setup(0.0)
    fmu.exit_init()
    ref = _InProcess(source, name, "subject")
    vr_in, vr_out = model.vrs(inputs), model.vrs(outputs)
    step = fmu.stepper()
    got = {"fmu": [], "python": []}
    end = {"fmu": None, "python": None}
    for k in range(steps):
        t = k * H
        if end["fmu"] is None:
            try:
                fmu.set_values(dict(zip(inputs, values[k])))
                got["fmu"].append(fmu.get_values(outputs))
                step(t, H)
            except FmuCallError as exc:
                end["fmu"] = (k, exc.status, list(fmu.log))
        if end["python"] is None:
            ref.s.set_real(vr_in, values[k].tolist())
            before = len(ref.s.log_queue)
            row = np.array(ref.s.get_real(vr_out))
            if len(ref.s.log_queue) > before:  # get_real failed: zeros, and an error logged
                got["python"].append(row)
                end["python"] = (k, 3, ref.messages())
                continue
            got["python"].append(row)
            if not ref.s.do_step(t, H):
                end["python"] = (k, 2, ref.messages())
    fmu.terminate_and_free()
    return got, end


PLANT_IO = (["tau_right", "tau_left"], ["x", "y", "theta", "v", "omega"])
CONTROLLER_IO = (["x", "y", "theta", "v_hat", "omega_hat", "x_r", "y_r", "theta_r"],
                 ["tau_right", "tau_left", "x_e", "y_e", "theta_e", "nn_v", "nn_omega"])


@pytest.mark.parametrize("kind,io", [("plant", PLANT_IO), ("controller", CONTROLLER_IO)])
def test_values_bit_for_bit_with_the_python_entry_points(built, kind, io):
    model, source, name = built[kind, "none"]
    got, end = _drive(model, source, name, *io, steps=300)
    assert end == {"fmu": None, "python": None}
    assert np.array_equal(np.array(got["fmu"]), np.array(got["python"]))
    assert np.isfinite(np.array(got["fmu"])).all() and np.ptp(np.array(got["fmu"]), axis=0).max() > 0


@pytest.mark.parametrize("kind,fault,status,needle", [
    ("plant", "raise", 2, "RuntimeError: deliberate failure inside _step (t=0.01)"),
    ("plant", "nan", 2, "not finite after the step from t=0.01 with h=0.001"),
    ("plant", "discard", 2, None),  # a subclass's own do_step is honoured: the layer does not step around it
    ("controller", "refresh", 3, "ValueError: deliberate failure inside _refresh"),
])
def test_failures_as_the_python_entry_points_report_them(built, kind, fault, status, needle):
    io = PLANT_IO if kind == "plant" else CONTROLLER_IO
    model, source, name = built[kind, fault]
    got, end = _drive(model, source, name, *io, steps=60)
    assert end["fmu"] is not None and end["python"] is not None, end
    (k_f, st_f, log_f), (k_p, st_p, msgs) = end["fmu"], end["python"]
    assert (k_f, st_f) == (k_p, status) == (k_p, st_p), (end["fmu"][:2], end["python"][:2])
    assert np.array_equal(np.array(got["fmu"]), np.array(got["python"][:len(got["fmu"])]))
    if needle is None:
        return
    assert msgs and needle in msgs[-1], msgs
    assert any(msgs[-1] in line for line in log_f), (msgs[-1], log_f)


def test_a_failed_instance_keeps_refusing_steps(built):
    """After a failure on the fast path the instance is failed for good, as do_step makes it: a host that carries
    on gets fmi2Discard or fmi2Error with the first failure's message, never a step."""
    model, source, name = built["plant", "raise"]
    fmu = instance(model, "again")
    fmu.instantiate()
    fmu.setup(0.0)
    fmu.exit_init()
    step = fmu.stepper()
    with pytest.raises(FmuCallError):
        for k in range(20):
            step(k * H, H)
    assert math.isclose(k * H, 0.01)
    with pytest.raises(FmuCallError):
        step(k * H, H)  # the layer refuses a step after a failed one (FMI 2.0: step failed)
    fmu.terminate_and_free()
