"""PoseSensor FMU: the measured pose, sampled, noisy, quantized and delayed (:mod:`cdl_fmu.core.sensor`).

Inputs: the plant's true pose; outputs: what the observer and the controller measure. The outputs
depend directly on the inputs (a sample at t is taken from the pose at t); the generator's state,
the held samples and the sample clock are part of the FMU state.
"""

from cdl_fmu.core.sensor import PoseSensorModel, SensorParams
from cdl_fmu.slaves.base import TableSlave as Fmi2Slave
from cdl_fmu.slaves.interface import SENSOR as VARIABLES
from cdl_fmu.slaves.interface import SENSOR_INTEGERS

_REALS = tuple(v.name for v in VARIABLES if v.causality == "parameter" and v.name not in SENSOR_INTEGERS)


class PoseSensor(Fmi2Slave):
    """Pose sensor with Gaussian noise, sample-and-hold, quantization and latency (FMI 2.0 co-simulation)."""

    description = ("Pose sensor: Gaussian noise, sampling with hold, quantization and latency, a seeded noise stream "
                   "per vehicle (CDL)")
    VARIABLES = VARIABLES

    def _initialize(self):
        p = SensorParams(**{k: self.param(k) for k in _REALS}, **{k: self.integer(k) for k in SENSOR_INTEGERS})
        self.model = PoseSensorModel(p, getattr(self, "start_time", 0.0))
        self._pose = self.view("x", 3)
        self._out = self.view("x_meas", 3)

    def _refresh(self):
        self._out[:] = self.model.measure(self.model.t, self._pose)

    def _step(self, t, h):
        self.model.measure(t, self._pose)  # the sample at t, if a host stepped without reading it
        self.model.advance(t + h)

    def _internal_state(self):
        return {"model": self.model.state()}

    def _restore_internal_state(self, s):
        self._initialize()
        self.model.restore(s["model"])
        self._out[:] = self.model.held
