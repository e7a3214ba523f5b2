"""Evaluation signals and metrics of ``conventions.md`` (pure NumPy)."""
from __future__ import annotations

import numpy as np

from .control import nn_output
from .rbf import rbf_regressor

__all__ = [
    "tracking_error_norm",
    "estimation_error",
    "weight_spread",
    "weight_norm1",
    "WindowRms",
    "METRIC_WINDOW",
]

#: Metrics are taken over the last 20 s of a phase.
METRIC_WINDOW = 20.0


def tracking_error_norm(x_e, y_e):
    """e_i = sqrt(x_e^2 + y_e^2) [m]."""
    return np.hypot(x_e, y_e)


def estimation_error(H_v, H_omega, v, omega, W, mu, sigma) -> np.ndarray:
    """H(X) - W^T S(X) along the true velocities X = (v, omega); (..., 2)."""
    S = rbf_regressor(np.stack([v, omega], axis=-1), mu, sigma)
    return np.stack([H_v, H_omega], axis=-1) - nn_output(W, S)


def weight_spread(W: np.ndarray) -> float:
    """max_i max |W_i - mean_j W_j| over vehicles i (axis 0) and all entries."""
    W = np.asarray(W, dtype=float)
    return float(np.max(np.abs(W - W.mean(axis=0))))


def weight_norm1(W: np.ndarray) -> np.ndarray:
    """Sum of |entries| per column (v, omega): (..., N, 2) -> (..., 2)."""
    return np.abs(W).sum(axis=-2)


class WindowRms:
    """RMS of per-vehicle signals over samples with t >= t_start (the last 20 s of a phase)."""

    def __init__(self, n: int, t_start: float):
        self.t_start = float(t_start)
        self.sumsq = np.zeros(n)
        self.count = 0

    def add(self, t: float, value_sq: np.ndarray) -> None:
        """Add one sample of the squared signal (already summed over components)."""
        if t >= self.t_start - 1e-9:
            self.sumsq += value_sq
            self.count += 1

    @property
    def rms(self) -> np.ndarray:
        if self.count == 0:
            return np.full_like(self.sumsq, np.nan)
        return np.sqrt(self.sumsq / self.count)
