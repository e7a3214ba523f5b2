"""UnicyclePlant FMU: kinematics (`kinematics`) and reduced dynamics (`dynamics_v`) with the unknown friction.

Inputs: the wheel torques; outputs: the measured pose (theta unwrapped) and, for
evaluation only, the true velocities and the true unknown dynamics H = Cbar u + Fbar.
"""
from cdl_fmu.core.fleet import InitialState
from cdl_fmu.core.kernels import plant_outputs, plant_step
from cdl_fmu.core.params import FrictionParams, VehicleParams, as_array
from cdl_fmu.fmi.base import TableSlave as Fmi2Slave
from cdl_fmu.fmi.base import Var

VARIABLES = (
    Var("tau_right", "input", "Torque on the right wheel", "N.m"),
    Var("tau_left", "input", "Torque on the left wheel", "N.m"),
    Var("x", "output", "Measured position x of the axle centre", "m"),
    Var("y", "output", "Measured position y of the axle centre", "m"),
    Var("theta", "output", "Measured heading (unwrapped, continuous)", "rad"),
    Var("v", "output", "True linear velocity (evaluation only; not measured)", "m/s"),
    Var("omega", "output", "True angular velocity (evaluation only; not measured)", "rad/s"),
    Var("H_v", "output", "True unknown dynamics H = Cbar u + Fbar, v component (evaluation only)", "N"),
    Var("H_omega", "output", "True unknown dynamics H = Cbar u + Fbar, omega component (evaluation only)", "N.m"),
    Var("m", "parameter", "Vehicle mass", "kg", 2.0),
    Var("I", "parameter", "Moment of inertia about the centre of mass", "kg.m2", 0.2),
    Var("d", "parameter", "Distance from the axle centre to the centre of mass", "m", 0.05),
    Var("R", "parameter", "Half the distance between the driving wheels", "m", 0.15),
    Var("r", "parameter", "Wheel radius", "m", 0.05),
    Var("c_v1", "parameter", "Friction: linear coefficient of c_v1 m v", "1/s", 0.1),
    Var("c_v2", "parameter", "Friction: quadratic coefficient of c_v2 m v^2", "1/m", 0.05),
    Var("c_w1", "parameter", "Friction: linear coefficient of c_w1 I omega", "1/s", 0.2),
    Var("c_w2", "parameter", "Friction: quadratic coefficient of c_w2 I omega^2", "1", 0.1),
    Var("x0", "parameter", "Initial position x", "m", 0.0),
    Var("y0", "parameter", "Initial position y", "m", 0.0),
    Var("theta0", "parameter", "Initial heading", "rad", 0.0),
    Var("v0", "parameter", "Initial linear velocity", "m/s", 0.0),
    Var("omega0", "parameter", "Initial angular velocity", "rad/s", 0.0),
)


class UnicyclePlant(Fmi2Slave):
    """Nonholonomic unicycle UGV with unknown friction (FMI 2.0 co-simulation)."""

    description = "Unicycle UGV: kinematics and reduced dynamics with unknown friction (CDL paper)"
    VARIABLES = VARIABLES

    def _initialize(self):
        self.p = self.params(VehicleParams).validate()
        self.f = self.params(FrictionParams).validate()
        init = InitialState(*(self.param(k) for k in ("x0", "y0", "theta0", "v0", "omega0"))).validate()
        self.state = init.as_array().astype(float)  # [x, y, theta, v, omega]
        self._vp, self._fp = as_array(self.p), as_array(self.f)
        self._tau = self.view("tau_right", 2)
        self._out = self.view("x", 7)

    def _refresh(self):
        plant_outputs(self.state, self._vp, self._fp, self._out)

    def _step(self, t, h):
        plant_step(self.state, self._tau, self._out, self._vp, self._fp, h)

    def _internal_state(self):
        return {"state": self.state.copy()}

    def _restore_internal_state(self, s):
        self._initialize()
        self.state[:] = s["state"]
