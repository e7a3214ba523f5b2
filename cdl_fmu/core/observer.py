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
           "saturate_estimates", "observer_eigenvalues", "rk4_stable_step"]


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


def observer_eigenvalues(p: ObserverParams) -> np.ndarray:
    """Eigenvalues of the linear error dynamics of each channel (`observer_omega`, `observer_v`):
    d/dt [e_1, e_2] = [[-l1/eps, 1], [-l2/eps^2, 0]] [e_1, e_2], i.e. lambda = (-l1 +- sqrt(l1^2 - 4 l2)) / (2 eps)."""
    disc = np.sqrt(complex(p.l1 * p.l1 - 4.0 * p.l2))
    return np.array([(-p.l1 + disc) / (2.0 * p.eps), (-p.l1 - disc) / (2.0 * p.eps)])


def rk4_stable_step(p: ObserverParams) -> float:
    """The largest step h for which classical RK4 is stable on the observer's error dynamics:
    |R(h lambda)| <= 1 for both eigenvalues, R(z) = 1 + z + z^2/2 + z^3/6 + z^4/24 (by bisection).

    With the default l1 = l2 = 1 it is about 2.6 eps; beyond it the estimation error grows by a
    factor |R| each step, whatever the measurements, so a step that long is refused."""
    lam = observer_eigenvalues(p)

    def stable(h):
        z = h * lam
        return bool(np.all(np.abs(1 + z + z**2 / 2 + z**3 / 6 + z**4 / 24) <= 1.0))

    lo, hi = 0.0, 10.0 * p.eps
    while stable(hi):  # (not reached for Hurwitz gains, whose limit is a few eps)
        lo, hi = hi, 2 * hi
    for _ in range(60):
        mid = 0.5 * (lo + hi)
        lo, hi = (mid, hi) if stable(mid) else (lo, mid)
    return lo
