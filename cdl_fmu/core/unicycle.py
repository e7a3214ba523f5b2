"""Unicycle plant: kinematics (`kinematics`) and reduced dynamics (`dynamics_v`).

State of one vehicle: ``x = [x, y, theta, v, omega]`` (theta unwrapped). All
functions broadcast over a leading vehicle axis: ``x`` may be ``(5,)`` or ``(n, 5)``.
"""
from __future__ import annotations

import numpy as np

from .jit import compilable
from .params import FrictionParams, VehicleParams

__all__ = [
    "JTB",
    "JTB_inv",
    "wheel_to_body",
    "body_to_wheel",
    "Cbar_u",
    "Fbar",
    "H_true",
    "unicycle_field",
    "unicycle_rhs",
]


def JTB(p: VehicleParams) -> np.ndarray:
    """Input matrix J^T B = [[1/r, 1/r], [R/r, -R/r]] (`dynamics_v`), taubar = J^T B tau."""
    return np.array([[1.0 / p.r, 1.0 / p.r], [p.R / p.r, -p.R / p.r]])


def JTB_inv(p: VehicleParams) -> np.ndarray:
    """(J^T B)^-1 = (r/2) [[1, 1/R], [1, -1/R]]: wheel torques from taubar."""
    return 0.5 * p.r * np.array([[1.0, 1.0 / p.R], [1.0, -1.0 / p.R]])


@compilable
def wheel_to_body(tau_R, tau_L, p: VehicleParams):
    """taubar = J^T B tau: (tau_v, tau_omega) = ((tau_R + tau_L)/r, R (tau_R - tau_L)/r)."""
    return (tau_R + tau_L) / p.r, p.R * (tau_R - tau_L) / p.r


@compilable
def body_to_wheel(tau_v, tau_omega, p: VehicleParams):
    """tau = (J^T B)^-1 taubar: (tau_R, tau_L) = r/2 (tau_v +- tau_omega / R)."""
    return 0.5 * p.r * (tau_v + tau_omega / p.R), 0.5 * p.r * (tau_v - tau_omega / p.R)


@compilable
def Cbar_u(v, omega, p: VehicleParams):
    """Cbar(u) u with Cbar = [[0, -m d omega], [m d omega, 0]]: (-m d omega^2, m d v omega)."""
    return -p.m * p.d * omega * omega, p.m * p.d * v * omega


@compilable
def Fbar(v, omega, p: VehicleParams, f: FrictionParams):
    """Unknown friction Fbar = [c_v1 m v + c_v2 m v^2, c_w1 I omega + c_w2 I omega^2]."""
    return (
        f.c_v1 * p.m * v + f.c_v2 * p.m * v * v,
        f.c_w1 * p.I * omega + f.c_w2 * p.I * omega * omega,
    )


@compilable
def H_true(v, omega, p: VehicleParams, f: FrictionParams):
    """Unknown dynamics H(u) = Cbar(u) u + Fbar(u) (`unknown_dynamics`), as (H_v, H_omega)."""
    cv, cw = Cbar_u(v, omega, p)
    fv, fw = Fbar(v, omega, p, f)
    return cv + fv, cw + fw


@compilable
def unicycle_field(theta, v, omega, tau_v, tau_omega, p: VehicleParams, f: FrictionParams) -> tuple:
    """Component form of `kinematics` and `dynamics_v`, for floats or arrays:

    (x', y', theta') = (v cos(theta), v sin(theta), omega);
    Mbar u' = taubar - Cbar(u) u - Fbar(u), Mbar = diag(m, m d^2 + I).
    """
    Hv, Hw = H_true(v, omega, p, f)
    return (v * np.cos(theta), v * np.sin(theta), omega,
            (tau_v - Hv) / p.m, (tau_omega - Hw) / (p.m * p.d * p.d + p.I))


def unicycle_rhs(x: np.ndarray, tau_bar: np.ndarray, p: VehicleParams, f: FrictionParams) -> np.ndarray:
    """Right-hand side of `kinematics` and `dynamics_v` on arrays (see :func:`unicycle_field`).

    Parameters
    ----------
    x : array (..., 5)
        [x, y, theta, v, omega].
    tau_bar : array (..., 2)
        Transformed torque taubar = J^T B tau.
    """
    d = unicycle_field(x[..., 2], x[..., 3], x[..., 4], tau_bar[..., 0], tau_bar[..., 1], p, f)
    return np.stack(np.broadcast_arrays(*d), axis=-1)
