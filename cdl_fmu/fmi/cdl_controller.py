"""CdlController FMU: backstepping torque law with an RBF network and cooperative learning.

Learning mode: `input_actual` with `weight_updating_law`; the neighbour term enters
as the input ``neighbour_sum = sum_j a_ij W_hat_j`` and the parameter ``degree =
sum_j a_ij``. Experience mode: `input_exp` with the constant weights ``W_learned``.
Weights are a 25 x 2 matrix (5 x 5 lattice; column 1 for v, column 2 for omega),
exposed element-wise as ``W_hat[i,j]``.
"""
import math

import numpy as np

from cdl_fmu.core.kernels import controller_learn, controller_outputs
from cdl_fmu.core.learning import WBarAccumulator
from cdl_fmu.core.metrics import weight_norm1
from cdl_fmu.core.params import ControllerParams, LatticeParams, ParameterError, VehicleParams, as_array
from cdl_fmu.core.rbf import centres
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
        mu = centres(self.lat)
        self._mu_v, self._mu_w = np.ascontiguousarray(mu[:, 0]), np.ascontiguousarray(mu[:, 1])
        self._vp, self._cp = as_array(self.vp), as_array(self.cp)
        self._pose = self.view("x", 3)
        self._est = self.view("v_hat", 2)
        self._ref = self.view("x_r", 7)
        self._nsum = self.view("neighbour_sum[1,1]", 2 * N).reshape(N, 2)
        self._ft = self.view("tau_right", 7)
        self._norms = self.view("W_hat_norm1_v", 2)
        self._W_bar = self.view("W_bar[1,1]", 2 * N).reshape(N, 2)
        self._covered = self.view("wbar_covered", 1)
        W_learned = self.view("W_learned[1,1]", 2 * N).reshape(N, 2)
        if not np.isfinite(W_learned).all():
            raise ParameterError("W_learned must be finite")
        t_a, t_b = self.param("wbar_start"), self.param("wbar_end")
        if not (math.isfinite(t_a) and math.isfinite(t_b) and t_b > t_a):
            raise ParameterError(f"wbar_end must be > wbar_start (got {t_a!r}, {t_b!r})")
        # the weights live in the W_hat outputs of the value table: no copy per step
        self.W = self.view("W_hat[1,1]", 2 * N).reshape(N, 2)
        self.W[:] = 0.0 if self.learning else W_learned
        self.wbar = WBarAccumulator((N, 2), t_a, t_b)
        self.S = np.zeros(N)  # S(X) and u_tilde of the last output refresh, held over the step
        self.u_tilde = np.zeros(2)
        self._norms[:] = weight_norm1(self.W)
        self._publish_wbar()

    def _refresh(self):
        controller_outputs(self._pose, self._est, self._ref, self.W, self._mu_v, self._mu_w, self.lat.sigma,
                           self._vp, self._cp, self.S, self.u_tilde, self._ft)

    def _publish_wbar(self):
        self._covered[0] = self.wbar.covered
        self.wbar.mean_into(self._W_bar)

    def _step(self, t, h):
        if self.learning:
            if self._dirty:
                self._refresh()  # S(X) and u_tilde at the current inputs, held over the step
            wb = self.wbar
            covered = controller_learn(self.W, self.S, self.u_tilde, self._nsum, self.degree, self._cp, t, h,
                                       wb.integral, wb.t_a, wb.t_b, self._norms)
            if covered > 0.0:  # the mean only moves while the window is open
                wb.covered += covered
                self._publish_wbar()

    def _internal_state(self):
        return {"W": self.W.copy(), "wbar": self.wbar.get_state()}

    def _restore_internal_state(self, s):
        self._initialize()
        self.W[:] = np.asarray(s["W"], dtype=float).reshape(N, 2)
        self.wbar.set_state(s["wbar"])
        self._norms[:] = weight_norm1(self.W)
        self._publish_wbar()
