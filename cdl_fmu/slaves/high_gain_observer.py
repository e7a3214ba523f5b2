"""HighGainObserver FMU: velocity estimates from the measured pose (`observer_omega`, `observer_v`)."""
from cdl_fmu.core.kernels import observer_outputs, observer_step
from cdl_fmu.core.observer import observer_init, rk4_stable_step
from cdl_fmu.core.params import ObserverParams, as_array
from cdl_fmu.slaves.base import FmuInputError
from cdl_fmu.slaves.base import TableSlave as Fmi2Slave
from cdl_fmu.slaves.interface import OBSERVER as VARIABLES


class HighGainObserver(Fmi2Slave):
    """Khalil high-gain observer of (v, omega) from the pose; initialised from the first measurement."""

    description = "High-gain observer of linear and angular velocity from the measured pose (CDL paper)"
    VARIABLES = VARIABLES

    def _initialize(self):
        self.p = self.params(ObserverParams).validate()
        self._op = as_array(self.p)
        self._pose = self.view("x", 3)
        self._out = self.view("v_hat", 4)
        # theta_hat(0) = theta(0), p_x_hat(0) = p_x(0), v_hat = omega_hat = 0 (avoids peaking)
        self.x_hat = observer_init(self._pose.copy())
        self.h_max = rk4_stable_step(self.p)
        if self._solver_step > self.h_max:
            raise ValueError(f"solver_step = {self._solver_step:g} s is beyond the observer's RK4 stability limit "
                             f"{self.h_max:.3g} s (about 2.6 eps, eps = {self.p.eps:g} s): its estimates would "
                             "diverge; set solver_step below the limit, or a larger eps")

    def _refresh(self):
        observer_outputs(self.x_hat, self._op, self._out)

    def _step(self, t, h):
        if h > self.h_max:
            raise FmuInputError(f"{self.instance_name}: the step h = {h:g} s is beyond the observer's RK4 stability "
                                f"limit {self.h_max:.3g} s (about 2.6 eps, eps = {self.p.eps:g} s): its estimates "
                                "would diverge; use a shorter communication step or a larger eps")
        observer_step(self.x_hat, self._pose, self._out, self._op, h)

    def _internal_state(self):
        return {"x_hat": self.x_hat.copy()}

    def _restore_internal_state(self, s):
        self._initialize()
        self.x_hat[:] = s["x_hat"]
