"""The one-vehicle step of each FMU slave, compiled (see :mod:`cdl_fmu.core.jit`).

Each kernel is one FMI communication step (or one output refresh) of one component,
assembled from the core's equations, on flat float64 arrays: the slave's internal state
and views into its FMU value table. A parameter group arrives as its values in field
order (:func:`cdl_fmu.core.params.as_array`) and is rebuilt here as its named-tuple twin,
so the equations read ``p.m`` as they do from the dataclass in the array code. Inputs are
held over the step, as in the slaves' contract; the monolithic simulator runs the same
equations on all vehicles at once.
"""
from __future__ import annotations

import numpy as np

from .control import body_frame_error, nn_output, torque_law, uc, uc_dot
from .integrators import rk4_combine, rk4_step_linear
from .jit import jit
from .learning import weight_law_linear_form, window_segment
from .metrics import weight_norm1
from .observer import observer_field, saturate
from .params import ControllerRecord, FrictionRecord, ObserverRecord, VehicleRecord
from .rbf import gaussian
from .reference import EllipseRecord, ellipse_signals_arrays
from .unicycle import H_true, body_to_wheel, unicycle_field, wheel_to_body

__all__ = ["all_finite", "plant_step", "plant_outputs", "observer_step", "observer_outputs", "reference_outputs",
           "controller_outputs", "controller_learn", "RECORD_MAKERS"]


# ------------------------------------------------------------------ parameter records
@jit
def vehicle(a):
    return VehicleRecord(a[0], a[1], a[2], a[3], a[4])


@jit
def friction(a):
    return FrictionRecord(a[0], a[1], a[2], a[3])


@jit
def observer(a):
    return ObserverRecord(a[0], a[1], a[2], a[3], a[4])


@jit
def controller(a):
    return ControllerRecord(a[0], a[1], a[2], a[3], a[4], a[5], a[6])


@jit
def ellipse(a):
    return EllipseRecord(a[0], a[1], a[2], a[3], a[4], a[5])


#: record type -> the kernel that rebuilds it from its array (tests hold each to its fields)
RECORD_MAKERS = {VehicleRecord: vehicle, FrictionRecord: friction, ObserverRecord: observer,
                 ControllerRecord: controller, EllipseRecord: ellipse}


@jit
def all_finite(a):
    """Whether every entry of ``a`` is finite."""
    return np.isfinite(a).all()


# ----------------------------------------------------------------------------- plant
@jit
def _plant_rhs(s, tau_v, tau_w, p, f):
    return np.array(unicycle_field(s[2], s[3], s[4], tau_v, tau_w, p, f))


@jit
def plant_outputs(s, vp, fp, out):
    """out = (x, y, theta, v, omega, H_v, H_omega) of the plant state s = [x, y, theta, v, omega]."""
    Hv, Hw = H_true(s[3], s[4], vehicle(vp), friction(fp))
    for i in range(5):
        out[i] = s[i]
    out[5] = Hv
    out[6] = Hw


@jit
def plant_step(s, tau, out, vp, fp, h):
    """RK4 (:func:`~cdl_fmu.core.integrators.rk4_step`) of `kinematics` and `dynamics_v` over h with
    the wheel torques tau = (tau_R, tau_L) held (taubar = J^T B tau); s in place, then the outputs."""
    p, f = vehicle(vp), friction(fp)
    tau_v, tau_w = wheel_to_body(tau[0], tau[1], p)
    k1 = _plant_rhs(s, tau_v, tau_w, p, f)
    k2 = _plant_rhs(s + 0.5 * h * k1, tau_v, tau_w, p, f)
    k3 = _plant_rhs(s + 0.5 * h * k2, tau_v, tau_w, p, f)
    k4 = _plant_rhs(s + h * k3, tau_v, tau_w, p, f)
    s[:] = rk4_combine(s, h, k1, k2, k3, k4)
    plant_outputs(s, vp, fp, out)


# -------------------------------------------------------------------------- observer
@jit
def _observer_rhs(s, x, y, th, p):
    return np.array(observer_field(s[0], s[1], s[2], s[3], x, y, th, p))


@jit
def observer_outputs(x_hat, op, out):
    """out = (sat v_hat, sat omega_hat, theta_hat, p_x_hat) of x_hat = [theta_hat, omega_hat, p_x_hat, v_hat]."""
    p = observer(op)
    out[0] = saturate(x_hat[3], p.v_max)
    out[1] = saturate(x_hat[1], p.omega_max)
    out[2] = x_hat[0]
    out[3] = x_hat[2]


@jit
def observer_step(x_hat, pose, out, op, h):
    """RK4 of `observer_omega` and `observer_v` over h with the measured pose held; x_hat in place."""
    p = observer(op)
    x, y, th = pose[0], pose[1], pose[2]
    k1 = _observer_rhs(x_hat, x, y, th, p)
    k2 = _observer_rhs(x_hat + 0.5 * h * k1, x, y, th, p)
    k3 = _observer_rhs(x_hat + 0.5 * h * k2, x, y, th, p)
    k4 = _observer_rhs(x_hat + h * k3, x, y, th, p)
    x_hat[:] = rk4_combine(x_hat, h, k1, k2, k3, k4)
    observer_outputs(x_hat, op, out)


# ------------------------------------------------------------------------- reference
@jit
def reference_outputs(t, ep, out):
    """out = the seven reference signals of the ellipse ep at time t."""
    e = ellipse(ep)
    x_r, y_r, th_r, v_r, w_r, vd, wd = ellipse_signals_arrays(t, e.c_x, e.c_y, e.a_x, e.a_y, e.phase, e.rate)
    out[0] = x_r
    out[1] = y_r
    out[2] = th_r
    out[3] = v_r
    out[4] = w_r
    out[5] = vd
    out[6] = wd


# ------------------------------------------------------------------------ controller
@jit
def controller_outputs(pose, est, ref, W, mu_v, mu_w, sigma, vp, cp, S, u_tilde, out):
    """`input_actual` (with W = W_bar: `input_exp`) of one vehicle.

    pose = (x, y, theta), est = (v_hat, omega_hat), ref = the seven reference signals,
    (mu_v, mu_w) the lattice centres. Writes out = (tau_R, tau_L, x_e, y_e, th_e, nn_v, nn_omega)
    and keeps S(X), X = u_hat, and u_tilde = u_c - u_hat in ``S`` and ``u_tilde`` for the weight law.
    """
    p, c = vehicle(vp), controller(cp)
    v_hat, omega_hat = est[0], est[1]
    x_e, y_e, th_e = body_frame_error(pose[0], pose[1], pose[2], ref[0], ref[1], ref[2])
    v_c, w_c = uc(x_e, y_e, th_e, ref[3], ref[4], c)
    vc_dot, wc_dot = uc_dot(x_e, y_e, th_e, ref[3], ref[4], ref[5], ref[6], v_hat, omega_hat, c)
    S[:] = gaussian(v_hat, omega_hat, mu_v, mu_w, sigma)
    u_tilde[0] = v_c - v_hat
    u_tilde[1] = w_c - omega_hat
    nn = nn_output(W, S)
    tau_v, tau_w = torque_law(vc_dot, wc_dot, nn[0], nn[1], v_c, w_c, v_hat, omega_hat, x_e, th_e, p, c)
    tau_R, tau_L = body_to_wheel(tau_v, tau_w, p)
    out[0] = tau_R
    out[1] = tau_L
    out[2] = x_e
    out[3] = y_e
    out[4] = th_e
    out[5] = nn[0]
    out[6] = nn[1]


@jit
def controller_learn(W, S, u_tilde, nsum, degree, cp, t, h, integral, t_a, t_b, norms):
    """One step of `weight_updating_law` (RK4, closed form) with S, u_tilde and the neighbour sum held;
    W (N, 2) in place. Adds the step to the W_bar window integral and returns the time it covered;
    norms = the 1-norms of W's two columns."""
    c, a = weight_law_linear_form(S, u_tilde, nsum, degree, controller(cp))
    W1 = rk4_step_linear(W, c, a, h)
    covered = window_segment(integral, t_a, t_b, t, W, t + h, W1)
    W[:, :] = W1
    n1 = weight_norm1(W)
    norms[0] = n1[0]
    norms[1] = n1[1]
    return covered


@jit
def body_errors(x, y, th, x_r, y_r, th_r, x_e, y_e):
    """Body-frame tracking errors (x_e, y_e) of every vehicle from its true pose, by the same compiled
    :func:`~cdl_fmu.core.control.body_frame_error` as the controller's (so they are the controller's
    own when it measures the true pose); written into x_e, y_e."""
    for i in range(x.shape[0]):
        e = body_frame_error(x[i], y[i], th[i], x_r[i], y_r[i], th_r[i])
        x_e[i] = e[0]
        y_e[i] = e[1]


@jit
def body_errors_rows(x, y, th, x_r, y_r, th_r, x_e, y_e):
    """:func:`body_errors` at R points at once (arrays (R, n))."""
    for r in range(x.shape[0]):
        body_errors(x[r], y[r], th[r], x_r[r], y_r[r], th_r[r], x_e[r], y_e[r])
