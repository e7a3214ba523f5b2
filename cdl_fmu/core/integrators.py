"""The one fixed-step integrator used by every component and by the monolithic simulator."""
from __future__ import annotations

from .jit import compilable

__all__ = ["rk4_step", "rk4_combine", "rk4_step_linear"]


def rk4_step(rhs, t, x, h, *args):
    """Classical 4th-order Runge-Kutta step of x' = rhs(t, x, *args) from t to t + h.

    ``x`` is an array; ``rhs`` returns an array of its shape. The FMU slaves hold their
    inputs over the step (rhs ignores t); the monolithic simulator evaluates the
    references at the stage times.

    Compiled kernels (which cannot take a function argument and still be cached) write the
    four stages out: k1 = f(x), k2 = f(x + h/2 k1), k3 = f(x + h/2 k2), k4 = f(x + h k3), then
    :func:`rk4_combine`; a test holds them equal to this function.
    """
    k1 = rhs(t, x, *args)
    k2 = rhs(t + 0.5 * h, x + 0.5 * h * k1, *args)
    k3 = rhs(t + 0.5 * h, x + 0.5 * h * k2, *args)
    k4 = rhs(t + h, x + h * k3, *args)
    return rk4_combine(x, h, k1, k2, k3, k4)


@compilable
def rk4_combine(x, h, k1, k2, k3, k4):
    """The RK4 update x + h/6 (k1 + 2 k2 + 2 k3 + k4) from the four stage slopes."""
    return x + (h / 6.0) * (k1 + 2.0 * k2 + 2.0 * k3 + k4)


@compilable
def rk4_step_linear(x, c, a, h):
    """:func:`rk4_step` applied to the linear system x' = c - a x with c, a held over the step,
    in closed form: x + h (c - a x) (1 - z/2 + z^2/6 - z^3/24), z = a h.

    Identical (up to rounding) to four stage evaluations of the right-hand side; used
    for the weight law, which is linear in W_hat once S(X), u_tilde and the neighbour
    sum are held over the communication step.
    """
    z = a * h
    return x + h * (c - a * x) * (1.0 - z / 2.0 + z * z / 6.0 - z * z * z / 24.0)
