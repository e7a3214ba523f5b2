"""EllipseReference FMU: an elliptic reference trajectory and its exact derivatives."""
from cdl_fmu.core.kernels import reference_outputs
from cdl_fmu.core.params import as_array
from cdl_fmu.core.reference import EllipseParams
from cdl_fmu.fmi.base import TableSlave as Fmi2Slave
from cdl_fmu.fmi.base import Var

VARIABLES = (
    Var("x_r", "output", "Reference position x = c_x + a_x cos(rate t + phase)", "m"),
    Var("y_r", "output", "Reference position y = c_y + a_y sin(rate t + phase)", "m"),
    Var("theta_r", "output", "Reference heading atan2(dy_r/dt, dx_r/dt), continuous", "rad"),
    Var("v_r", "output", "Reference linear velocity", "m/s"),
    Var("omega_r", "output", "Reference angular velocity", "rad/s"),
    Var("v_r_dot", "output", "Time derivative of v_r", "m/s2"),
    Var("omega_r_dot", "output", "Time derivative of omega_r", "rad/s2"),
    Var("c_x", "parameter", "Centre x of the ellipse", "m", 0.0),
    Var("c_y", "parameter", "Centre y of the ellipse", "m", 0.0),
    Var("a_x", "parameter", "Semi-axis along x", "m", 1.0),
    Var("a_y", "parameter", "Semi-axis along y", "m", 1.0),
    Var("phase", "parameter", "Ellipse parameter at t = 0", "rad", 0.0),
    Var("rate", "parameter", "Rate of the ellipse parameter (> 0 counter-clockwise)", "rad/s", 1.0),
)


class EllipseReference(Fmi2Slave):
    """Source of the seven reference signals of one vehicle."""

    description = "Elliptic reference trajectory with theta_r, v_r, omega_r and their derivatives (CDL paper)"
    VARIABLES = VARIABLES
    start_time = 0.0

    def _initialize(self):
        self.p = self.params(EllipseParams).validate()
        self._ep = as_array(self.p)
        self._out = self.view("x_r", 7)
        self.t = self.start_time

    def _refresh(self):
        reference_outputs(self.t, self._ep, self._out)

    def _step(self, t, h):
        self.t = t + h
        self._refresh()

    def _internal_state(self):
        return {"t": self.t}

    def _restore_internal_state(self, s):
        self._initialize()
        self.t = float(s["t"])
