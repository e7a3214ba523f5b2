"""Elliptic reference trajectories with exact derivatives.

x_r = c_x + a_x cos(s), y_r = c_y + a_y sin(s), s = rate t + phase.

theta_r = atan2(y_r_dot, x_r_dot) made continuous, v_r = sqrt(x_r_dot^2 + y_r_dot^2),
omega_r = (x_r_dot y_r_ddot - x_r_ddot y_r_dot) / v_r^2 (paper, section 5), and the
exact time derivatives v_r_dot, omega_r_dot.
"""
from __future__ import annotations

import math
from collections import namedtuple
from dataclasses import dataclass, fields

import numpy as np

from .jit import compilable
from .params import ParameterError

__all__ = ["EllipseParams", "EllipseRecord", "ellipse_signals", "ellipse_signals_arrays", "PAPER_REFERENCES", "SIGNALS"]

#: Names of the seven reference signals, in output order.
SIGNALS = ("x_r", "y_r", "theta_r", "v_r", "omega_r", "v_r_dot", "omega_r_dot")


@dataclass(frozen=True)
class EllipseParams:
    """An ellipse traversed at constant parameter rate.

    c_x, c_y : centre [m]; a_x, a_y : semi-axes [m]; phase : s(0) [rad];
    rate : ds/dt [rad/s] (> 0 counter-clockwise, < 0 clockwise).
    """

    c_x: float = 0.0
    c_y: float = 0.0
    a_x: float = 1.0
    a_y: float = 1.0
    phase: float = 0.0
    rate: float = 1.0

    def validate(self) -> "EllipseParams":
        for name in ("c_x", "c_y", "phase"):
            if not math.isfinite(getattr(self, name)):
                raise ParameterError(f"{name} must be finite (got {getattr(self, name)!r})")
        for name in ("a_x", "a_y"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value > 0):
                raise ParameterError(f"{name} must be a finite number > 0 (got {value!r})")
        if not (math.isfinite(self.rate) and self.rate != 0.0):
            raise ParameterError(f"rate must be finite and non-zero (got {self.rate!r})")
        return self


#: Named-tuple twin of :class:`EllipseParams`, for compiled kernels.
EllipseRecord = namedtuple("EllipseRecord", [f.name for f in fields(EllipseParams)])


#: The four learning references of the paper: (-sin t, 2 cos t), (2 cos t, sin t),
#: (-2 sin t, 3 cos t), (3 cos t, 2 sin t).
PAPER_REFERENCES = (
    EllipseParams(a_x=1.0, a_y=2.0, phase=math.pi / 2),
    EllipseParams(a_x=2.0, a_y=1.0, phase=0.0),
    EllipseParams(a_x=2.0, a_y=3.0, phase=math.pi / 2),
    EllipseParams(a_x=3.0, a_y=2.0, phase=0.0),
)


@compilable
def _heading(s, a, b, w):
    """Continuous heading of the tangent (-a w sin s, b w cos s).

    Rotating the tangent by -(s + sign(w) pi/2) leaves a vector whose first
    component (a sin^2 s + b cos^2 s) is positive, so the remainder
    delta = atan2((a - b) sin s cos s, a sin^2 s + b cos^2 s) lies in (-pi/2, pi/2)
    and theta = s + sign(w) pi/2 + delta is continuous in s.
    """
    sn, cs = np.sin(s), np.cos(s)
    delta = np.arctan2((a - b) * sn * cs, a * sn * sn + b * cs * cs)
    return s + np.copysign(np.pi / 2, w) + delta


def ellipse_signals(t, p: EllipseParams) -> tuple:
    """The seven reference signals at time ``t`` (scalar or array), see :data:`SIGNALS`."""
    return ellipse_signals_arrays(t, p.c_x, p.c_y, p.a_x, p.a_y, p.phase, p.rate)


@compilable
def ellipse_signals_arrays(t, c_x, c_y, a_x, a_y, phase, rate) -> tuple:
    """:func:`ellipse_signals` with the parameters as floats or (broadcastable) float arrays, e.g. one per vehicle.

    With s = w t + phase, D(s) = a^2 sin^2 s + b^2 cos^2 s:
    v_r = |w| sqrt(D), omega_r = a b w / D,
    v_r_dot = |w| w (a^2 - b^2) sin s cos s / sqrt(D),
    omega_r_dot = -2 a b w^2 (a^2 - b^2) sin s cos s / D^2.
    theta_r is continuous in t, on the branch where theta_r(0) lies in (-pi, pi].
    """
    a, b, w = a_x, a_y, rate
    s = w * t + phase
    sn, cs = np.sin(s), np.cos(s)
    D = a * a * sn * sn + b * b * cs * cs
    k = (a * a - b * b) * sn * cs
    x_r = c_x + a * cs
    y_r = c_y + b * sn
    th0 = _heading(phase, a, b, w)
    # a whole number of turns (the quotient is an integer up to rounding, so floor(q + 1/2) is exact)
    offset = 2.0 * np.pi * np.floor((th0 - np.arctan2(np.sin(th0), np.cos(th0))) / (2.0 * np.pi) + 0.5)
    theta_r = _heading(s, a, b, w) - offset
    sqrtD = np.sqrt(D)
    v_r = np.abs(w) * sqrtD
    omega_r = a * b * w / D
    v_r_dot = np.abs(w) * w * k / sqrtD
    omega_r_dot = -2.0 * a * b * w * w * k / (D * D)
    return x_r, y_r, theta_r, v_r, omega_r, v_r_dot, omega_r_dot
