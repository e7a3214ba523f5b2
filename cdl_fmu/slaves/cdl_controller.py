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
from cdl_fmu.slaves.base import TableSlave as Fmi2Slave
from cdl_fmu.slaves.interface import CONTROLLER as VARIABLES
from cdl_fmu.slaves.interface import MODES, N_OMEGA, N_V, N  # noqa: F401 (N_V, N_OMEGA: the lattice of this FMU)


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
