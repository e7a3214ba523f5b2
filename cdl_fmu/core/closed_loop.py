"""The whole fleet's closed loop as one ODE, compiled: the monolithic reference simulator's arithmetic.

State ``z`` of the fleet (one flat float64 vector, so that RK4 is :func:`rk4_combine` on it):
the plants ``[x, y, theta, v, omega]`` of every vehicle (n x 5), then the observers
``[theta_hat, omega_hat, p_x_hat, v_hat]`` (n x 4), then the weights W_hat_i (n x N x 2).

The right-hand side (:func:`fleet_field`) is assembled per vehicle from the very kernels the FMU
slaves step (:func:`~cdl_fmu.core.kernels.reference_outputs`,
:func:`~cdl_fmu.core.kernels.observer_outputs`, :func:`~cdl_fmu.core.kernels.controller_outputs`) and
the core's component equations (`kinematics`, `dynamics_v`, `observer_omega`, `observer_v`,
`weight_updating_law`), but with the torque law evaluated continuously at each RK4 stage (no
sample-and-hold, no communication delay) and the Laplacian term read straight from the neighbours'
states. Parameters arrive as :class:`FleetArrays`: one row per vehicle of each group, in field order
(:func:`~cdl_fmu.core.params.as_array`).

Without Numba the same functions run as Python loops (same results up to rounding, much slower).
"""
from __future__ import annotations

from collections import namedtuple

import numpy as np

from .evaluation import EVAL_SIGNALS, _add_squares, evaluation_signals
from .integrators import rk4_combine
from .jit import jit
from .kernels import (
    all_finite,
    controller,
    controller_outputs,
    friction,
    observer,
    observer_outputs,
    reference_outputs,
    vehicle,
)
from .learning import weight_law_linear_form, window_segment
from .metrics import weight_norm1
from .observer import observer_field
from .unicycle import H_true, unicycle_field, wheel_to_body

__all__ = ["FleetArrays", "ROW_WIDTH", "SIGNALS_AT", "state_views", "fleet_field", "fleet_step", "fleet_sample",
           "fleet_advance"]

#: Parameters of a fleet for the compiled closed loop: ``vehicle``, ``friction`` (plant truth),
#: ``known`` (the constants the controller uses), ``observer``, ``controller`` and ``reference``
#: (ellipse) are (n, fields) arrays; the graph in compressed rows, ``indptr`` (n + 1,), ``indices`` and
#: ``weights`` (the neighbours j of vehicle i, increasing, and a_ij), ``degree`` (n,), the lattice centres
#: ``mu`` (N, 2) and its two columns ``mu_v``, ``mu_w`` (N,), and the width ``sigma``.
FleetArrays = namedtuple("FleetArrays", "vehicle friction known observer controller reference indptr indices weights "
                                        "degree mu mu_v mu_w sigma")

#: Values per vehicle in a recorded row (:func:`fleet_sample`): plant 5 + H 2, observer 4, reference 7,
#: controller 9 (the FMU columns), then the evaluation signals: the per-vehicle block of
#: :func:`cdl_fmu.results.series_columns`.
SIGNALS_AT = 27
ROW_WIDTH = SIGNALS_AT + len(EVAL_SIGNALS)


@jit
def state_views(z, n, N):
    """(plants (n, 5), observers (n, 4), weights (n, N, 2)): views into the fleet state z."""
    return z[:5 * n].reshape((n, 5)), z[5 * n:9 * n].reshape((n, 4)), z[9 * n:].reshape((n, N, 2))


@jit
def _controls(t, i, xp, xo, Wi, P, ref, est, S, u_tilde, out):
    """The reference, the saturated estimates and `input_actual` of vehicle i at time t, written into
    ref (7), est (first two of the observer's outputs, 4), S, u_tilde and out (the controller's 7)."""
    reference_outputs(t, P.reference[i], ref)
    observer_outputs(xo[i], P.observer[i], est)
    controller_outputs(xp[i, :3], est, ref, Wi, P.mu_v, P.mu_w, P.sigma, P.known[i], P.controller[i], S, u_tilde,
                       out)


@jit
def fleet_field(t, z, P, W_const, learning, dz):
    """dz = the closed loop's right-hand side at (t, z).

    Plant: (x', y', theta') = (v cos theta, v sin theta, omega), Mbar u' = J^T B tau - Cbar(u) u - Fbar(u),
    tau = the controller's wheel torques (`input_actual` with the constants it knows).
    Observer: `observer_omega`, `observer_v` driven by the true pose.
    Weights (learning): dW_hat_i/dt = Gamma S(X_i) u_tilde_i^T - gamma W_hat_i - beta sum_j a_ij (W_hat_i - W_hat_j),
    as c - a W_hat_i (:func:`~cdl_fmu.core.learning.weight_law_linear_form`); experience: the weights are
    the constant ``W_const`` (`input_exp`) and their derivative is zero.
    """
    n, N = P.degree.shape[0], P.mu_v.shape[0]
    xp, xo, W = state_views(z, n, N)
    dxp, dxo, dW = state_views(dz, n, N)
    ref, est, out = np.empty(7), np.empty(4), np.empty(7)
    S, u_tilde, nsum = np.empty(N), np.empty(2), np.empty((N, 2))
    for i in range(n):
        Wi = W[i] if learning else W_const[i]
        _controls(t, i, xp, xo, Wi, P, ref, est, S, u_tilde, out)
        p = vehicle(P.vehicle[i])
        tau_v, tau_w = wheel_to_body(out[0], out[1], p)
        d = unicycle_field(xp[i, 2], xp[i, 3], xp[i, 4], tau_v, tau_w, p, friction(P.friction[i]))
        for k in range(5):
            dxp[i, k] = d[k]
        e = observer_field(xo[i, 0], xo[i, 1], xo[i, 2], xo[i, 3], xp[i, 0], xp[i, 1], xp[i, 2],
                           observer(P.observer[i]))
        for k in range(4):
            dxo[i, k] = e[k]
        if learning:
            nsum[:, :] = 0.0
            for q in range(P.indptr[i], P.indptr[i + 1]):  # the neighbours j in increasing order
                nsum += P.weights[q] * W[P.indices[q]]
            c, a = weight_law_linear_form(S, u_tilde, nsum, P.degree[i], controller(P.controller[i]))
            dW[i] = c - a * Wi
        else:
            dW[i] = 0.0


@jit
def fleet_step(t, z, h, P, W_const, learning):
    """One classical RK4 step (:func:`~cdl_fmu.core.integrators.rk4_step`, stages written out) of the
    closed loop from t to t + h, the references evaluated at the stage times; returns the new state."""
    k1, k2, k3, k4 = np.empty_like(z), np.empty_like(z), np.empty_like(z), np.empty_like(z)
    fleet_field(t, z, P, W_const, learning, k1)
    fleet_field(t + 0.5 * h, z + 0.5 * h * k1, P, W_const, learning, k2)
    fleet_field(t + 0.5 * h, z + 0.5 * h * k2, P, W_const, learning, k3)
    fleet_field(t + h, z + h * k3, P, W_const, learning, k4)
    return rk4_combine(z, h, k1, k2, k3, k4)


@jit
def fleet_sample(t, z, P, W_const, learning, row):
    """The recorded values of every vehicle at (t, z), written into row (n, ROW_WIDTH), per vehicle:
    plant (x, y, theta, v, omega, H_v, H_omega); observer (sat v_hat, sat omega_hat, theta_hat, p_x_hat);
    reference (7 signals); controller (tau_R, tau_L, x_e, y_e, th_e, nn_v, nn_omega, |W_v|_1, |W_omega|_1);
    then the :data:`~cdl_fmu.core.evaluation.EVAL_SIGNALS` (by :func:`evaluation_signals`)."""
    n, N = P.degree.shape[0], P.mu_v.shape[0]
    xp, xo, W = state_views(z, n, N)
    Wall = W if learning else W_const
    ref, est, out = np.empty(7), np.empty(4), np.empty(7)
    S, u_tilde = np.empty(N), np.empty(2)
    x_e, y_e, v_hat, w_hat, Hv, Hw = np.empty(n), np.empty(n), np.empty(n), np.empty(n), np.empty(n), np.empty(n)
    for i in range(n):
        _controls(t, i, xp, xo, Wall[i], P, ref, est, S, u_tilde, out)
        H = H_true(xp[i, 3], xp[i, 4], vehicle(P.vehicle[i]), friction(P.friction[i]))
        norms = weight_norm1(Wall[i])
        row[i, 0:5] = xp[i]
        row[i, 5], row[i, 6] = H[0], H[1]
        row[i, 7:11] = est
        row[i, 11:18] = ref
        row[i, 18:25] = out
        row[i, 25], row[i, 26] = norms[0], norms[1]
        x_e[i], y_e[i], v_hat[i], w_hat[i], Hv[i], Hw[i] = out[2], out[3], est[0], est[1], H[0], H[1]
    sig = evaluation_signals(x_e, y_e, xp[:, 3].copy(), xp[:, 4].copy(), v_hat, w_hat, Hv, Hw, Wall, P.mu, P.sigma)
    row[:, SIGNALS_AT:] = sig.T


@jit
def fleet_advance(z, k0, k1, h, P, W_const, learning, integral, t_a, t_b, sumsq, t_metrics):
    """Advance the fleet from step k0 to step k1 (time k h), in place.

    Along the way: adds each step's segment of W_hat inside [t_a, t_b] to ``integral`` (the W_bar window,
    learning only), and the squared metric signals of every step that ends at or after ``t_metrics`` to
    ``sumsq``. Returns (steps done, window time covered, metric samples added); fewer steps than asked
    when the state stops being finite (z then holds the first non-finite state)."""
    n, N = P.degree.shape[0], P.mu_v.shape[0]
    row = np.empty((n, ROW_WIDTH))
    covered, added = 0.0, 0
    for k in range(k0, k1):
        t, t1 = k * h, (k + 1) * h
        z1 = fleet_step(t, z, h, P, W_const, learning)
        if not all_finite(z1):
            z[:] = z1
            return k - k0, covered, added
        if learning:
            covered += window_segment(integral, t_a, t_b, t, state_views(z, n, N)[2], t1, state_views(z1, n, N)[2])
        z[:] = z1
        if t1 >= t_metrics:
            fleet_sample(t1, z, P, W_const, learning, row)
            _add_squares(sumsq, row[:, SIGNALS_AT:].T)
            added += 1
    return k1 - k0, covered, added
