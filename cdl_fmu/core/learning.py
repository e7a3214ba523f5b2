"""Cooperative weight law (`weight_updating_law`) and the W_bar window average (`W_bar`)."""
from __future__ import annotations

import numpy as np

from .jit import compilable
from .params import ControllerParams

__all__ = ["weight_updating_law", "weight_law_linear_form", "window_segment", "WBarAccumulator"]


def weight_updating_law(W, S, u_tilde, neighbour_sum, degree, cp: ControllerParams) -> np.ndarray:
    """dW_hat_i/dt = Gamma S(X_i) u_tilde_i^T - gamma W_hat_i - beta sum_j a_ij (W_hat_i - W_hat_j).

    The Laplacian term is written with the node's own data only:
    sum_j a_ij (W_i - W_j) = degree_i W_i - sum_j a_ij W_j, so a controller needs
    its degree and the neighbour sum ``neighbour_sum = sum_j a_ij W_hat_j``.

    Parameters
    ----------
    W, neighbour_sum : array (..., N, 2)
    S : array (..., N)
    u_tilde : array (..., 2)
    degree : float or array (...,)
    """
    degree = np.asarray(degree, dtype=float)[..., None, None]
    # gains may be per-vehicle arrays (..., ): give them the two trailing axes of W
    Gamma, gamma, beta = (np.asarray(g, dtype=float)[..., None, None] for g in (cp.Gamma, cp.gamma, cp.beta))
    return (
        Gamma * S[..., :, None] * u_tilde[..., None, :]
        - gamma * W
        - beta * (degree * W - neighbour_sum)
    )


@compilable
def weight_law_linear_form(S, u_tilde, neighbour_sum, degree, cp: ControllerParams):
    """`weight_updating_law` written as W_dot = c - a W_hat for held S, u_tilde and neighbour sum:
    c = Gamma S u_tilde^T + beta sum_j a_ij W_hat_j, a = gamma + beta degree (scalars per vehicle)."""
    c = cp.Gamma * S[..., :, None] * u_tilde[..., None, :] + cp.beta * neighbour_sum
    a = cp.gamma + cp.beta * degree
    return c, a


@compilable
def window_segment(integral, t_a, t_b, t0, W0, t1, W1):
    """Add the part of the segment (t0, W0)-(t1, W1) inside [t_a, t_b] to ``integral`` (in place), by the
    trapezoidal rule with linear interpolation at a window end; returns the time covered (0 outside)."""
    lo, hi = max(t0, t_a), min(t1, t_b)
    if hi <= lo or t1 <= t0:
        return 0.0
    a, b = (lo - t0) / (t1 - t0), (hi - t0) / (t1 - t0)
    Wlo = W0 + a * (W1 - W0)
    Whi = W0 + b * (W1 - W0)
    integral += 0.5 * (hi - lo) * (Wlo + Whi)
    return hi - lo


class WBarAccumulator:
    """Running mean of W_hat(t) over a window [t_a, t_b] (`W_bar`), by the trapezoidal rule
    on the communication points (linear interpolation where a step straddles an end).

    Before any part of the window has passed, :attr:`mean` is zero and :attr:`covered` 0.
    """

    def __init__(self, shape, t_a: float, t_b: float):
        if not t_b > t_a:
            raise ValueError(f"W_bar window end ({t_b!r}) must be after its start ({t_a!r})")
        self.t_a, self.t_b = float(t_a), float(t_b)
        self.integral = np.zeros(shape)
        self.covered = 0.0

    def update(self, t0: float, W0: np.ndarray, t1: float, W1: np.ndarray) -> None:
        """Add the segment from (t0, W0) to (t1, W1)."""
        self.covered += window_segment(self.integral, self.t_a, self.t_b, t0, W0, t1, W1)

    @property
    def mean(self) -> np.ndarray:
        return self.mean_into(np.empty_like(self.integral))

    def mean_into(self, out: np.ndarray) -> np.ndarray:
        """Write the mean into ``out`` (e.g. a slave's W_bar outputs) and return it."""
        if self.covered <= 0.0:
            out[...] = 0.0
        else:
            np.divide(self.integral, self.covered, out=out)
        return out

    def get_state(self) -> dict:
        return {"integral": self.integral.copy(), "covered": self.covered}

    def set_state(self, state: dict) -> None:
        self.integral = np.array(state["integral"], dtype=float).reshape(self.integral.shape)
        self.covered = float(state["covered"])
