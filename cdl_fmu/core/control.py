"""Backstepping tracking controller: tracking error, `uc`, its derivative, `input_actual`, `input_exp`.

All functions broadcast over a leading vehicle axis.
"""
from __future__ import annotations

from typing import NamedTuple

import numpy as np

from .jit import compilable
from .observer import wrap
from .params import ControllerParams, VehicleParams
from .rbf import rbf_regressor

__all__ = ["tracking_error", "body_frame_error", "uc", "uc_dot", "torque_law", "ControlOutput", "input_actual",
           "nn_output"]


def tracking_error(pose: np.ndarray, x_r, y_r, theta_r):
    """:func:`body_frame_error` of a pose array (..., 3)."""
    return body_frame_error(pose[..., 0], pose[..., 1], pose[..., 2], x_r, y_r, theta_r)


@compilable
def body_frame_error(x, y, th, x_r, y_r, theta_r):
    """Body-frame tracking error (paper, section 3.2).

    [x_e, y_e, th_e] = [[cos th, sin th, 0], [-sin th, cos th, 0], [0, 0, 1]] (q_r - q),
    with th_e wrapped as atan2(sin e, cos e).
    """
    dx, dy = x_r - x, y_r - y
    c, s = np.cos(th), np.sin(th)
    return c * dx + s * dy, -s * dx + c * dy, wrap(theta_r - th)


@compilable
def uc(x_e, y_e, th_e, v_r, omega_r, cp: ControllerParams):
    """Virtual control (`uc`): v_c = v_r cos th_e + Kx x_e; omega_c = omega_r + v_r Ky y_e + Kth sin th_e."""
    return v_r * np.cos(th_e) + cp.Kx * x_e, omega_r + v_r * cp.Ky * y_e + cp.Kth * np.sin(th_e)


@compilable
def uc_dot(x_e, y_e, th_e, v_r, omega_r, v_r_dot, omega_r_dot, v, omega, cp: ControllerParams):
    """Analytic time derivative of `uc` along the error dynamics (`error_dynamics_q`).

    x_e' = v_r cos th_e + omega y_e - v, y_e' = v_r sin th_e - omega x_e, th_e' = omega_r - omega;
    v_c'  = v_r' cos th_e - v_r sin th_e th_e' + Kx x_e';
    omega_c' = omega_r' + Ky (v_r' y_e + v_r y_e') + Kth cos th_e th_e'.
    The controller evaluates it with (v, omega) = (v_hat, omega_hat).
    """
    c, s = np.cos(th_e), np.sin(th_e)
    xe_dot = v_r * c + omega * y_e - v
    ye_dot = v_r * s - omega * x_e
    th_dot = omega_r - omega
    vc_dot = v_r_dot * c - v_r * s * th_dot + cp.Kx * xe_dot
    wc_dot = omega_r_dot + cp.Ky * (v_r_dot * y_e + v_r * ye_dot) + cp.Kth * c * th_dot
    return vc_dot, wc_dot


@compilable
def torque_law(vc_dot, wc_dot, nn_v, nn_w, v_c, w_c, v_hat, omega_hat, x_e, th_e, vp, cp):
    """taubar = Mbar u_c' + W^T S(X) + Ku (u_c - u_hat) + [x_e, sin(th_e) / Ky] (`input_actual`),
    Mbar = diag(m, m d^2 + I), in components (tau_v, tau_omega)."""
    tau_v = vp.m * vc_dot + nn_v + cp.Ku * (v_c - v_hat) + x_e
    tau_w = (vp.m * vp.d * vp.d + vp.I) * wc_dot + nn_w + cp.Ku * (w_c - omega_hat) + np.sin(th_e) / cp.Ky
    return tau_v, tau_w


@compilable
def nn_output(W: np.ndarray, S: np.ndarray) -> np.ndarray:
    """W^T S(X): W (..., N, 2), S (..., N) -> (..., 2)."""
    return (W * S[..., :, None]).sum(axis=-2)


class ControlOutput(NamedTuple):
    tau_bar: np.ndarray  # (..., 2) transformed torque [tau_v, tau_omega] (a pair of floats for one vehicle)
    u_tilde: np.ndarray  # (..., 2) u_c - u_hat
    S: np.ndarray  # (..., N) regressor at X = u_hat
    nn: np.ndarray  # (..., 2) W^T S(X)
    x_e: np.ndarray
    y_e: np.ndarray
    th_e: np.ndarray


def input_actual(pose, v_hat, omega_hat, ref, W, vp: VehicleParams, cp: ControllerParams, mu, sigma) -> ControlOutput:
    """Torque law (`input_actual`; with W = W_bar it is `input_exp`).

    taubar = Mbar u_c' + W^T S(X) + Ku (u_c - u_hat) + [x_e, sin(th_e) / Ky],
    X = u_hat = (v_hat, omega_hat), Mbar = diag(m, m d^2 + I).

    Parameters
    ----------
    pose : array (..., 3)
        Measured [x, y, theta].
    ref : sequence of 7 arrays
        (x_r, y_r, theta_r, v_r, omega_r, v_r_dot, omega_r_dot).
    W : array (..., N, 2)
        NN weights (column 0 for v, column 1 for omega).
    """
    x_r, y_r, theta_r, v_r, omega_r, v_r_dot, omega_r_dot = ref
    x_e, y_e, th_e = tracking_error(pose, x_r, y_r, theta_r)
    v_c, w_c = uc(x_e, y_e, th_e, v_r, omega_r, cp)
    vc_dot, wc_dot = uc_dot(x_e, y_e, th_e, v_r, omega_r, v_r_dot, omega_r_dot, v_hat, omega_hat, cp)
    u_tilde = np.stack(np.broadcast_arrays(v_c - v_hat, w_c - omega_hat), axis=-1)
    X = np.stack(np.broadcast_arrays(v_hat, omega_hat), axis=-1)
    S = rbf_regressor(X, mu, sigma)
    nn = nn_output(W, S)
    tau_v, tau_w = torque_law(vc_dot, wc_dot, nn[..., 0], nn[..., 1], v_c, w_c, v_hat, omega_hat, x_e, th_e, vp, cp)
    tau = np.stack(np.broadcast_arrays(tau_v, tau_w), axis=-1)
    return ControlOutput(tau, u_tilde, S, nn, x_e, y_e, th_e)
