"""CdlController FMU: backstepping torque law with an RBF network and cooperative learning.

Learning mode: `input_actual` with `weight_updating_law`; the neighbour term enters
as the input ``neighbour_sum = sum_j a_ij W_hat_j`` and the parameter ``degree =
sum_j a_ij``. Experience mode: `input_exp` with the constant weights ``W_learned``.
Weights are a 25 x 2 matrix (5 x 5 lattice; column 1 for v, column 2 for omega),
exposed element-wise as ``W_hat[i,j]``.
"""
import math

import numpy as np

from cdl_fmu.core.control import input_actual
from cdl_fmu.core.integrators import rk4_step_linear
from cdl_fmu.core.learning import WBarAccumulator, weight_law_linear_form
from cdl_fmu.core.metrics import weight_norm1
from cdl_fmu.core.params import ControllerParams, LatticeParams, ParameterError, VehicleParams
from cdl_fmu.core.rbf import centres
from cdl_fmu.core.unicycle import body_to_wheel
from cdl_fmu.fmi.base import TableSlave as Fmi2Slave
from cdl_fmu.fmi.base import Var, array_vars

N_V = N_OMEGA = 5
N = N_V * N_OMEGA
COLS = ("v", "omega")
W_UNITS = ("N", "N.m")
POSE = ("x", "y", "theta")
EST = ("v_hat", "omega_hat")
REF = ("x_r", "y_r", "theta_r", "v_r", "omega_r", "v_r_dot", "omega_r_dot")
MODES = ("learning", "experience")

VARIABLES = tuple(
    [
        Var("x", "input", "Measured position x", "m"),
        Var("y", "input", "Measured position y", "m"),
        Var("theta", "input", "Measured heading", "rad"),
        Var("v_hat", "input", "Estimated linear velocity (observer)", "m/s"),
        Var("omega_hat", "input", "Estimated angular velocity (observer)", "rad/s"),
        Var("x_r", "input", "Reference position x", "m"),
        Var("y_r", "input", "Reference position y", "m"),
        Var("theta_r", "input", "Reference heading", "rad"),
        Var("v_r", "input", "Reference linear velocity", "m/s"),
        Var("omega_r", "input", "Reference angular velocity", "rad/s"),
        Var("v_r_dot", "input", "Time derivative of v_r", "m/s2"),
        Var("omega_r_dot", "input", "Time derivative of omega_r", "rad/s2"),
    ]
    + array_vars("neighbour_sum", N, 2, "input",
                 "Neighbour term sum_j a_ij W_hat_j of the weight law", W_UNITS, COLS)
    + [
        Var("tau_right", "output", "Torque command of the right wheel", "N.m", depends=POSE + EST + REF),
        Var("tau_left", "output", "Torque command of the left wheel", "N.m", depends=POSE + EST + REF),
        Var("x_e", "output", "Tracking error along the body x axis", "m", depends=POSE + ("x_r", "y_r")),
        Var("y_e", "output", "Tracking error along the body y axis", "m", depends=POSE + ("x_r", "y_r")),
        Var("theta_e", "output", "Heading error, wrapped to (-pi, pi]", "rad", depends=("theta", "theta_r")),
        Var("nn_v", "output", "NN output W^T S(X), v component", "N", depends=EST),
        Var("nn_omega", "output", "NN output W^T S(X), omega component", "N.m", depends=EST),
        Var("W_hat_norm1_v", "output", "1-norm of the v column of W_hat", "N"),
        Var("W_hat_norm1_omega", "output", "1-norm of the omega column of W_hat", "N.m"),
        Var("wbar_covered", "output", "Time of the W_bar window covered so far", "s"),
    ]
    + array_vars("W_hat", N, 2, "output", "NN weight W_hat", W_UNITS, COLS)
    + array_vars("W_bar", N, 2, "output", "Mean of W_hat over the window [wbar_start, wbar_end]", W_UNITS, COLS)
    + [
        Var("Kx", "parameter", "Virtual-control gain K_x", "1/s", 1.0),
        Var("Ky", "parameter", "Virtual-control gain K_y", "1/m2", 1.0),
        Var("Kth", "parameter", "Virtual-control gain K_theta", "1/s", 1.0),
        Var("Ku", "parameter", "Velocity-error gain K_u", "kg/s", 2.0),
        Var("Gamma", "parameter", "Learning rate Gamma of the weight law", "1", 10.0),
        Var("gamma", "parameter", "Leakage gamma of the weight law", "1/s", 0.001),
        Var("beta", "parameter", "Consensus gain beta of the weight law", "1/s", 10.0),
        Var("degree", "parameter", "Node degree sum_j a_ij in the communication graph", "1", 2.0),
        Var("m", "parameter", "Vehicle mass known to the controller", "kg", 2.0),
        Var("I", "parameter", "Moment of inertia known to the controller", "kg.m2", 0.2),
        Var("d", "parameter", "Axle centre to centre of mass, known to the controller", "m", 0.05),
        Var("R", "parameter", "Half wheel track known to the controller", "m", 0.15),
        Var("r", "parameter", "Wheel radius known to the controller", "m", 0.05),
        Var("rbf_v_min", "parameter", "Lowest lattice centre in v", "m/s", 0.0),
        Var("rbf_v_max", "parameter", "Highest lattice centre in v", "m/s", 4.0),
        Var("rbf_omega_min", "parameter", "Lowest lattice centre in omega", "rad/s", 0.0),
        Var("rbf_omega_max", "parameter", "Highest lattice centre in omega", "rad/s", 4.0),
        Var("rbf_sigma", "parameter", "RBF width sigma in exp(-||X - mu||^2 / sigma^2)", "1", 0.7),
        Var("wbar_start", "parameter", "Start of the W_bar averaging window", "s", 200.0 - 6.0 * math.pi),
        Var("wbar_end", "parameter", "End of the W_bar averaging window", "s", 200.0),
    ]
    + array_vars("W_learned", N, 2, "parameter",
                 "Constant weight used in experience mode (W_bar of a learning run)", W_UNITS, COLS)
    + [
        Var("mode", "parameter", "learning: weights adapt; experience: constant weights W_learned",
            start="learning", type="String"),
    ]
)


class CdlController(Fmi2Slave):
    """Observer-based CDL controller of one vehicle (learning or experience mode)."""

    description = "Cooperative deterministic learning controller with RBF NN (CDL paper)"
    VARIABLES = VARIABLES

    def _initialize(self):
        mode = self._strings["mode"]
        if mode not in MODES:
            raise ParameterError(f"mode must be 'learning' or 'experience' (got {mode!r})")
        self.learning = mode == "learning"
        self.cp = self.params(ControllerParams).validate()
        self.vp = self.params(VehicleParams).validate()
        self.lat = LatticeParams(N_V, N_OMEGA, self.param("rbf_v_min"), self.param("rbf_v_max"),
                                 self.param("rbf_omega_min"), self.param("rbf_omega_max"),
                                 self.param("rbf_sigma")).validate()
        degree = self.param("degree")
        if not (math.isfinite(degree) and degree >= 0):
            raise ParameterError(f"degree must be a finite number >= 0 (got {degree!r})")
        self.degree = degree
        self.mu = centres(self.lat)
        self._pose = self.block("x", 3)
        self._est = self.block("v_hat", 2)
        self._ref = self.block("x_r", 7)
        self._nsum = self.block("neighbour_sum[1,1]", 2 * N)
        self._ft = self.block("tau_right", 7)
        self._so = self.block("W_hat_norm1_v", 3)
        self._W_hat = self.block("W_hat[1,1]", 2 * N)
        self._W_bar = self.block("W_bar[1,1]", 2 * N)
        W_learned = self._values[self.block("W_learned[1,1]", 2 * N)].reshape(N, 2).copy()
        if not np.isfinite(W_learned).all():
            raise ParameterError("W_learned must be finite")
        t_a, t_b = self.param("wbar_start"), self.param("wbar_end")
        if not (math.isfinite(t_a) and math.isfinite(t_b) and t_b > t_a):
            raise ParameterError(f"wbar_end must be > wbar_start (got {t_a!r}, {t_b!r})")
        self.W = W_learned if not self.learning else np.zeros((N, 2))
        self.wbar = WBarAccumulator((N, 2), t_a, t_b)
        self.ctl = None
        self._wbar_published = None
        self._state_outputs()

    def _refresh(self):
        v = self._values
        v_hat, omega_hat = v[self._est].tolist()
        self.ctl = ctl = input_actual(v[self._pose], v_hat, omega_hat, tuple(v[self._ref].tolist()), self.W,
                                      self.vp, self.cp, self.mu, self.lat.sigma)
        tau_R, tau_L = body_to_wheel(ctl.tau_bar[0], ctl.tau_bar[1], self.vp)
        v[self._ft] = (tau_R, tau_L, ctl.x_e, ctl.y_e, ctl.th_e, ctl.nn[0], ctl.nn[1])

    def _state_outputs(self):
        v = self._values
        n1 = weight_norm1(self.W)
        covered = self.wbar.covered
        v[self._so] = (n1[0], n1[1], covered)
        v[self._W_hat] = self.W.ravel()
        if covered != self._wbar_published:  # the mean only moves while the window is open
            v[self._W_bar] = self.wbar.mean.ravel()
            self._wbar_published = covered

    def _step(self, t, h):
        if self.learning:
            if self._dirty or self.ctl is None:
                self._refresh()  # S(X) and u_tilde at the current inputs, held over the step
            S, u_tilde = self.ctl.S, self.ctl.u_tilde
            nsum = self._values[self._nsum].reshape(N, 2)
            W0 = self.W
            c, a = weight_law_linear_form(S, u_tilde, nsum, self.degree, self.cp)
            self.W = rk4_step_linear(W0, c, a, h)  # RK4 of the weight law, in closed form
            self.wbar.update(t, W0, t + h, self.W)
            self._state_outputs()

    def _internal_state(self):
        return {"W": self.W, "wbar": self.wbar.get_state()}

    def _restore_internal_state(self, s):
        self._initialize()
        self.W = np.array(s["W"], dtype=float).reshape(N, 2)
        self.wbar.set_state(s["wbar"])
        self._wbar_published = None
