"""Evaluation signals and metrics of ``conventions.md`` (pure NumPy)."""
from __future__ import annotations

import numpy as np

from .control import nn_output
from .jit import compilable
from .rbf import gaussian

__all__ = [
    "tracking_error_norm",
    "estimation_error",
    "weight_spread",
    "weight_norm1",
    "METRIC_WINDOW",
]

#: Metrics are taken over the last 20 s of a phase.
METRIC_WINDOW = 20.0


@compilable
def tracking_error_norm(x_e, y_e):
    """e_i = sqrt(x_e^2 + y_e^2) [m]."""
    return np.hypot(x_e, y_e)


@compilable
def estimation_error(H_v, H_omega, v, omega, W, mu, sigma):
    """H(X) - W^T S(X) along the true velocities X = (v, omega), per vehicle: v, omega, H_v, H_omega (n,),
    W (n, N, 2), mu (N, 2), sigma a float; returns the (v, omega) components, each (n,)."""
    S = gaussian(v[:, None], omega[:, None], mu[:, 0], mu[:, 1], sigma)
    nn = nn_output(W, S)
    return H_v - nn[:, 0], H_omega - nn[:, 1]


def weight_spread(W: np.ndarray) -> float:
    """max_i max |W_i - mean_j W_j| over vehicles i (axis 0) and all entries."""
    W = np.asarray(W, dtype=float)
    return float(np.max(np.abs(W - W.mean(axis=0))))


@compilable
def weight_norm1(W: np.ndarray) -> np.ndarray:
    """Sum of |entries| per column (v, omega): (..., N, 2) -> (..., 2)."""
    return np.abs(W).sum(axis=-2)
