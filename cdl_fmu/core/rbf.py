"""Gaussian RBF network on a regular lattice (paper, section 2.2)."""
from __future__ import annotations

import numpy as np

from .jit import compilable
from .params import LatticeParams

__all__ = ["centres", "gaussian", "rbf_regressor"]


def centres(lat: LatticeParams) -> np.ndarray:
    """Lattice centres mu_i, shape (N, 2): evenly over [v_min, v_max] x [omega_min, omega_max].

    Ordering: the omega index runs fastest, i = i_v * n_omega + i_omega.
    """
    cv = np.linspace(lat.v_min, lat.v_max, int(lat.n_v))
    cw = np.linspace(lat.omega_min, lat.omega_max, int(lat.n_omega))
    V, W = np.meshgrid(cv, cw, indexing="ij")
    return np.column_stack([V.ravel(), W.ravel()])


@compilable
def gaussian(v, omega, mu_v, mu_omega, sigma):
    """s_i = exp(-((v - mu_i,v)^2 + (omega - mu_i,omega)^2) / sigma^2), broadcasting (one vehicle: floats
    v, omega against the centre arrays)."""
    dv = v - mu_v
    dw = omega - mu_omega
    return np.exp(-(dv * dv + dw * dw) / (sigma * sigma))


def rbf_regressor(X: np.ndarray, mu: np.ndarray, sigma: float) -> np.ndarray:
    """S(X) = [exp(-||X - mu_i||^2 / sigma^2)]_i.

    Parameters
    ----------
    X : array (..., 2)
        NN input (v, omega).
    mu : array (N, 2) or (..., N, 2)
        Centres from :func:`centres`.
    sigma : float or array (...,)

    Returns
    -------
    array (..., N)
    """
    X = np.asarray(X, dtype=float)
    sigma = np.asarray(sigma, dtype=float)[..., None]  # scalar or per-vehicle (...,)
    return gaussian(X[..., 0, None], X[..., 1, None], mu[..., 0], mu[..., 1], sigma)
