"""Per-step evaluation shared by both engines: derived signals, phase metrics, series buffers."""
from __future__ import annotations

import numpy as np

from .jit import ENABLED, jit
from .metrics import METRIC_WINDOW, estimation_error, tracking_error_norm
from .rbf import gaussian

__all__ = ["EVAL_SIGNALS", "evaluation_signals", "evaluation_rows", "PhaseEvaluator", "SeriesBuffer", "sample_steps"]

#: Derived per-vehicle signals, recorded as ``vehicle_<i>.<name>``.
EVAL_SIGNALS = (
    "tracking_error",
    "observer_error_v",
    "observer_error_omega",
    "estimation_error_v",
    "estimation_error_omega",
)


@jit
def evaluation_signals(x_e, y_e, v, omega, v_hat, omega_hat, H_v, H_omega, W, mu, sigma):
    """The :data:`EVAL_SIGNALS` of every vehicle, shape (5, n), from arrays (n,), W (n, N, 2),
    the centres mu (N, 2) and the width sigma (compiled: one call per step for the whole fleet)."""
    est_v, est_w = estimation_error(H_v, H_omega, v, omega, W, mu, sigma)
    out = np.empty((5, x_e.shape[0]))
    out[0] = tracking_error_norm(x_e, y_e)
    out[1] = v - v_hat
    out[2] = omega - omega_hat
    out[3] = est_v
    out[4] = est_w
    return out


@jit
def _add_squares_compiled(sumsq, sig):
    """sumsq += the squared metric signals of one sample: tracking, observer v, observer omega and
    estimation error (its two components summed)."""
    for i in range(sig.shape[1]):
        sumsq[0, i] += sig[0, i] * sig[0, i]
        sumsq[1, i] += sig[1, i] * sig[1, i]
        sumsq[2, i] += sig[2, i] * sig[2, i]
        sumsq[3, i] += sig[3, i] * sig[3, i] + sig[4, i] * sig[4, i]


def _add_squares_arrays(sumsq, sig):
    """:func:`_add_squares_compiled` without Numba, over every vehicle at once (the same operations on each vehicle's
    values, so the same sums)."""
    sumsq[0] += sig[0] * sig[0]
    sumsq[1] += sig[1] * sig[1]
    sumsq[2] += sig[2] * sig[2]
    sumsq[3] += sig[3] * sig[3] + sig[4] * sig[4]


_add_squares = _add_squares_compiled if ENABLED else _add_squares_arrays


@jit
def _evaluation_rows_compiled(x_e, y_e, v, omega, v_hat, omega_hat, H_v, H_omega, W, mu, sigma, out):
    """:func:`evaluation_rows` compiled: vehicle by vehicle, with no array made. S(X) is :func:`~cdl_fmu.core.rbf.
    gaussian` itself on one neuron's floats, and W^T S of :func:`~cdl_fmu.core.control.nn_output` is formed one neuron
    at a time in the same operations and order as the array form (each product added to a sum that starts at 0, neuron
    by neuron), so every value is :func:`evaluation_signals`' bit for bit (tested), without its (n, N) temporaries: a
    large fleet's evaluation stays in the cache and allocates nothing."""
    for r in range(x_e.shape[0]):
        for i in range(x_e.shape[1]):
            vi, wi = v[r, i], omega[r, i]
            nn_v = 0.0
            nn_w = 0.0
            for j in range(mu.shape[0]):
                S = gaussian(vi, wi, mu[j, 0], mu[j, 1], sigma)
                nn_v += W[r, i, j, 0] * S
                nn_w += W[r, i, j, 1] * S
            out[r, 0, i] = np.hypot(x_e[r, i], y_e[r, i])
            out[r, 1, i] = vi - v_hat[r, i]
            out[r, 2, i] = wi - omega_hat[r, i]
            out[r, 3, i] = H_v[r, i] - nn_v
            out[r, 4, i] = H_omega[r, i] - nn_w
    return out


def _evaluation_rows_arrays(x_e, y_e, v, omega, v_hat, omega_hat, H_v, H_omega, W, mu, sigma, out):
    """:func:`evaluation_rows` without Numba: :func:`evaluation_signals` (the array form) point by point, each over
    the whole fleet at once."""
    for r in range(x_e.shape[0]):
        out[r] = evaluation_signals(x_e[r], y_e[r], v[r], omega[r], v_hat[r], omega_hat[r], H_v[r], H_omega[r], W[r],
                                    mu, sigma)
    return out


#: :func:`evaluation_signals` at R points at once into ``out`` (R, 5, n): arrays (R, n), W (R, n, N, 2); compiled
#: (:func:`_evaluation_rows_compiled`: vehicle by vehicle, no array made) or, without Numba (``CDL_FMU_JIT=0``), the
#: array form point by point (:func:`_evaluation_rows_arrays`); the same values either way as evaluation_signals'
evaluation_rows = _evaluation_rows_compiled if ENABLED else _evaluation_rows_arrays


@jit
def _add_squares_rows(sumsq, sig, t, t_from):
    """:func:`_add_squares` of every point r of sig (R, 5, n) with t[r] >= t_from, in order; returns how many."""
    count = 0
    for r in range(sig.shape[0]):
        if t[r] >= t_from:
            _add_squares(sumsq, sig[r])
            count += 1
    return count


class PhaseEvaluator:
    """Accumulates the metrics of ``conventions.md`` (RMS over the last 20 s of a phase,
    sampled at every communication step)."""

    def __init__(self, n: int, t_end: float):
        self.t_start = t_end - METRIC_WINDOW
        self.sumsq = np.zeros((4, n))
        self.count = 0

    @property
    def t_from(self) -> float:
        """The first time a sample counts (the window's start, less a rounding margin)."""
        return self.t_start - 1e-9

    def add(self, t: float, sig: np.ndarray) -> None:
        """Add the (5, n) output of :func:`evaluation_signals` at time t."""
        if t < self.t_from:
            return
        _add_squares(self.sumsq, sig)
        self.count += 1

    def add_rows(self, t: np.ndarray, sig: np.ndarray) -> None:
        """:meth:`add` at the times ``t`` (R,) of the signals ``sig`` (R, 5, n), in order."""
        self.count += int(_add_squares_rows(self.sumsq, sig, t, self.t_from))

    def result(self) -> dict:
        rms = np.sqrt(self.sumsq / self.count) if self.count else np.full_like(self.sumsq, np.nan)
        return {
            "tracking_rms": rms[0].tolist(),
            "observer_rms_v": rms[1].tolist(),
            "observer_rms_omega": rms[2].tolist(),
            "estimation_rms": rms[3].tolist(),
        }


def sample_steps(steps: int, h: float, interval: float):
    """(every, rows): record every ``every``-th of ``steps`` steps of h (``interval`` apart, at least every
    step) and the last one; ``rows`` bounds the number of rows that makes."""
    every = max(1, int(round(interval / h)))
    return every, steps // every + 2


class SeriesBuffer:
    """Preallocated time series: ``time`` plus named columns, filled row by row."""

    def __init__(self, columns, n_rows: int):
        self.columns = list(columns)
        self.data = np.full((n_rows, len(self.columns)), np.nan)
        self.time = np.full(n_rows, np.nan)
        self.rows = 0

    def append(self, t: float, values) -> None:
        self.time[self.rows] = t
        self.data[self.rows] = values
        self.rows += 1

    def extend(self, t: np.ndarray, values: np.ndarray) -> None:
        """:meth:`append` of each row of ``values`` (R, columns) at the times ``t`` (R,)."""
        r = len(t)
        self.time[self.rows:self.rows + r] = t
        self.data[self.rows:self.rows + r] = values
        self.rows += r

    def as_dict(self) -> dict:
        out = {"time": self.time[: self.rows]}
        for j, c in enumerate(self.columns):
            out[c] = self.data[: self.rows, j]
        return out
