"""The one fixed-step integrator used by every component and by the monolithic simulator."""
from __future__ import annotations

__all__ = ["rk4_step", "rk4_step_linear"]


def rk4_step(rhs, t: float, x, h: float, *args):
    """Classical 4th-order Runge-Kutta step of x' = rhs(t, x, *args) from t to t + h.

    ``x`` is an array, or a tuple of floats (a slave's state, where NumPy's per-call
    overhead would dominate); ``rhs`` returns the same kind. The FMU slaves hold their
    inputs over the step (rhs ignores t); the monolithic simulator evaluates the
    references at the stage times.
    """
    if isinstance(x, tuple):
        k1 = rhs(t, x, *args)
        k2 = rhs(t + 0.5 * h, tuple(a + 0.5 * h * b for a, b in zip(x, k1)), *args)
        k3 = rhs(t + 0.5 * h, tuple(a + 0.5 * h * b for a, b in zip(x, k2)), *args)
        k4 = rhs(t + h, tuple(a + h * b for a, b in zip(x, k3)), *args)
        return tuple(a + (h / 6.0) * (b1 + 2.0 * b2 + 2.0 * b3 + b4) for a, b1, b2, b3, b4 in zip(x, k1, k2, k3, k4))
    k1 = rhs(t, x, *args)
    k2 = rhs(t + 0.5 * h, x + 0.5 * h * k1, *args)
    k3 = rhs(t + 0.5 * h, x + 0.5 * h * k2, *args)
    k4 = rhs(t + h, x + h * k3, *args)
    return x + (h / 6.0) * (k1 + 2.0 * k2 + 2.0 * k3 + k4)


def rk4_step_linear(x, c, a, h: float):
    """:func:`rk4_step` applied to the linear system x' = c - a x with c, a held over the step,
    in closed form: x + h (c - a x) (1 - z/2 + z^2/6 - z^3/24), z = a h.

    Identical (up to rounding) to four stage evaluations of the right-hand side; used
    for the weight law, which is linear in W_hat once S(X), u_tilde and the neighbour
    sum are held over the communication step.
    """
    z = a * h
    return x + h * (c - a * x) * (1.0 - z / 2.0 + z * z / 6.0 - z * z * z / 24.0)
