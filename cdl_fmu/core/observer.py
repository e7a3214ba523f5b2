"""High-gain observer (`observer_omega`, `observer_v`) after Khalil.

Observer state of one vehicle: ``x_hat = [theta_hat, omega_hat, p_x_hat, v_hat]``.
Measurements: the pose ``(x, y, theta)``; from it the rotating-frame coordinates
(`p_rotatry_frame`) p_x = x cos(theta) + y sin(theta), p_y = y cos(theta) - x sin(theta).
"""
from __future__ import annotations

import numpy as np

from .jit import compilable
from .params import ObserverParams

__all__ = ["wrap", "rotating_frame", "observer_field", "observer_rhs", "observer_init", "saturate",
           "saturate_estimates"]


@compilable
def wrap(angle):
    """Wrap an angle to (-pi, pi] as atan2(sin e, cos e)."""
    return np.arctan2(np.sin(angle), np.cos(angle))


@compilable
def rotating_frame(x, y, theta):
    """(p_x, p_y) = (x cos th + y sin th, y cos th - x sin th) (`p_rotatry_frame`)."""
    c, s = np.cos(theta), np.sin(theta)
    return x * c + y * s, y * c - x * s


@compilable
def observer_field(theta_hat, omega_hat, p_x_hat, v_hat, x, y, theta, p: ObserverParams) -> tuple:
    """Observer dynamics in component form, for floats or arrays.

    theta_hat' = omega_hat + (l1/eps) e_th,      omega_hat' = (l2/eps^2) e_th,
    p_x_hat'   = v_hat + p_y omega_hat + (l1/eps) e_p,  v_hat' = (l2/eps^2) e_p,

    with e_th = wrap(theta - theta_hat) (a wrapped innovation, so a wrapped
    measurement never kicks omega_hat) and e_p = p_x - p_x_hat.
    """
    px, py = rotating_frame(x, y, theta)
    e_th = wrap(theta - theta_hat)
    e_p = px - p_x_hat
    k1 = p.l1 / p.eps
    k2 = p.l2 / (p.eps * p.eps)
    return (omega_hat + k1 * e_th, k2 * e_th, v_hat + py * omega_hat + k1 * e_p, k2 * e_p)


def observer_rhs(x_hat: np.ndarray, pose: np.ndarray, p: ObserverParams) -> np.ndarray:
    """:func:`observer_field` on arrays.

    Parameters
    ----------
    x_hat : array (..., 4)
        [theta_hat, omega_hat, p_x_hat, v_hat].
    pose : array (..., 3)
        Measured [x, y, theta].
    """
    d = observer_field(x_hat[..., 0], x_hat[..., 1], x_hat[..., 2], x_hat[..., 3],
                       pose[..., 0], pose[..., 1], pose[..., 2], p)
    return np.stack(np.broadcast_arrays(*d), axis=-1)


def observer_init(pose: np.ndarray) -> np.ndarray:
    """Initial estimate: theta_hat = theta, p_x_hat = p_x, v_hat = omega_hat = 0 (no peaking)."""
    pose = np.asarray(pose, dtype=float)
    px, _ = rotating_frame(pose[..., 0], pose[..., 1], pose[..., 2])
    x_hat = np.zeros(pose.shape[:-1] + (4,))
    x_hat[..., 0] = pose[..., 2]
    x_hat[..., 2] = px
    return x_hat


@compilable
def saturate(value, bound):
    """clip(value, -bound, bound), for floats or arrays."""
    return np.minimum(np.maximum(value, -bound), bound)


def saturate_estimates(x_hat, p: ObserverParams):
    """Estimates handed to the controller: (clip(v_hat, +-v_max), clip(omega_hat, +-omega_max)),
    from an observer state array (..., 4)."""
    return saturate(x_hat[..., 3], p.v_max), saturate(x_hat[..., 1], p.omega_max)
