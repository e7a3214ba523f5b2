"""UnicyclePlant FMU: kinematics (`kinematics`) and reduced dynamics (`dynamics_v`) with the unknown friction.

Inputs: the wheel torques; outputs: the measured pose (theta unwrapped) and, for
evaluation only, the true velocities and the true unknown dynamics H = Cbar u + Fbar.
"""
from cdl_fmu.core.fleet import InitialState
from cdl_fmu.core.integrators import rk4_step
from cdl_fmu.core.params import FrictionParams, VehicleParams
from cdl_fmu.core.unicycle import H_true, unicycle_field, wheel_to_body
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
        self.state = tuple(init.as_array().tolist())  # floats: the scalar path of the core
        self._tau = self.block("tau_right", 2)
        self._out = self.block("x", 7)

    def _refresh(self):
        x, y, th, v, w = self.state
        Hv, Hw = H_true(v, w, self.p, self.f)
        self._values[self._out] = (x, y, th, v, w, Hv, Hw)

    def _step(self, t, h):
        tau_R, tau_L = self._values[self._tau].tolist()
        tau_v, tau_w = wheel_to_body(tau_R, tau_L, self.p)
        p, f = self.p, self.f
        self.state = rk4_step(lambda _t, s: unicycle_field(s[2], s[3], s[4], tau_v, tau_w, p, f), t, self.state, h)
        self._refresh()

    def _internal_state(self):
        return {"state": list(self.state)}

    def _restore_internal_state(self, s):
        self._initialize()
        self.state = tuple(float(v) for v in s["state"])
