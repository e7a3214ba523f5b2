"""Per-step evaluation shared by both engines: derived signals, phase metrics, series buffers."""
from __future__ import annotations

import numpy as np

from .metrics import METRIC_WINDOW, WindowRms, estimation_error, tracking_error_norm

__all__ = ["EVAL_SIGNALS", "evaluation_signals", "PhaseEvaluator", "SeriesBuffer"]

#: Derived per-vehicle signals, recorded as ``vehicle_<i>.<name>``.
EVAL_SIGNALS = (
    "tracking_error",
    "observer_error_v",
    "observer_error_omega",
    "estimation_error_v",
    "estimation_error_omega",
)


def evaluation_signals(x_e, y_e, v, omega, v_hat, omega_hat, H_v, H_omega, W, mu, sigma) -> np.ndarray:
    """The :data:`EVAL_SIGNALS` of every vehicle, shape (5, n)."""
    est = estimation_error(H_v, H_omega, v, omega, W, mu, sigma)
    return np.stack(
        [tracking_error_norm(x_e, y_e), v - v_hat, omega - omega_hat, est[..., 0], est[..., 1]]
    )


class PhaseEvaluator:
    """Accumulates the metrics of ``conventions.md`` over the last 20 s of a phase,
    sampled at every communication step."""

    def __init__(self, n: int, t_end: float):
        t0 = t_end - METRIC_WINDOW
        self.tracking = WindowRms(n, t0)
        self.obs_v = WindowRms(n, t0)
        self.obs_w = WindowRms(n, t0)
        self.estimation = WindowRms(n, t0)

    def add(self, t: float, sig: np.ndarray) -> None:
        """Add the (5, n) output of :func:`evaluation_signals` at time t."""
        if t < self.tracking.t_start - 1e-9:
            return
        self.tracking.add(t, sig[0] ** 2)
        self.obs_v.add(t, sig[1] ** 2)
        self.obs_w.add(t, sig[2] ** 2)
        self.estimation.add(t, sig[3] ** 2 + sig[4] ** 2)

    def result(self) -> dict:
        return {
            "tracking_rms": self.tracking.rms.tolist(),
            "observer_rms_v": self.obs_v.rms.tolist(),
            "observer_rms_omega": self.obs_w.rms.tolist(),
            "estimation_rms": self.estimation.rms.tolist(),
        }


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

    def as_dict(self) -> dict:
        out = {"time": self.time[: self.rows]}
        for j, c in enumerate(self.columns):
            out[c] = self.data[: self.rows, j]
        return out
