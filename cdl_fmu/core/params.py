"""Parameter groups of the CDL closed loop, with their units and domain checks.

Defaults are those of the paper's simulation section and of ``conventions.md``.
Every ``validate()`` raises :class:`ValueError` naming the parameter and the
constraint it violates, so that FMU slaves and the master report the same text.
"""
from __future__ import annotations

import math
from collections import namedtuple
from dataclasses import dataclass, fields

import numpy as np

__all__ = [
    "VehicleParams",
    "FrictionParams",
    "ObserverParams",
    "ControllerParams",
    "LatticeParams",
    "ParameterError",
    "as_array",
    "VehicleRecord",
    "FrictionRecord",
    "ObserverRecord",
    "ControllerRecord",
]


class ParameterError(ValueError):
    """A parameter is outside its domain."""


def _positive(obj, *names):
    for name in names:
        value = getattr(obj, name)
        if not (math.isfinite(value) and value > 0.0):
            raise ParameterError(f"{name} must be a finite number > 0 (got {value!r})")


def _finite(obj, *names):
    for name in names:
        value = getattr(obj, name)
        if not math.isfinite(value):
            raise ParameterError(f"{name} must be finite (got {value!r})")


def _nonnegative(obj, *names):
    for name in names:
        value = getattr(obj, name)
        if not (math.isfinite(value) and value >= 0.0):
            raise ParameterError(f"{name} must be a finite number >= 0 (got {value!r})")


@dataclass(frozen=True)
class VehicleParams:
    """Physical constants of the unicycle (paper, section 5; d from the conventions).

    m : mass [kg]; I : inertia about the centre of mass [kg m^2];
    d : axle centre to centre of mass [m]; R : half the wheel track [m];
    r : wheel radius [m].
    """

    m: float = 2.0
    I: float = 0.2
    d: float = 0.05
    R: float = 0.15
    r: float = 0.05

    def validate(self) -> "VehicleParams":
        _positive(self, "m", "I", "R", "r")
        _nonnegative(self, "d")
        return self

    @property
    def Mbar(self) -> np.ndarray:
        """Reduced inertia matrix Mbar = J^T M J = diag(m, m d^2 + I)."""
        return np.diag([self.m, self.m * self.d**2 + self.I])


@dataclass(frozen=True)
class FrictionParams:
    """Unknown friction Fbar = [c_v1 m v + c_v2 m v^2, c_w1 I w + c_w2 I w^2] (paper, section 5)."""

    c_v1: float = 0.1
    c_v2: float = 0.05
    c_w1: float = 0.2
    c_w2: float = 0.1

    def validate(self) -> "FrictionParams":
        _finite(self, "c_v1", "c_v2", "c_w1", "c_w2")
        return self


@dataclass(frozen=True)
class ObserverParams:
    """High-gain observer (`observer_omega`, `observer_v`).

    eps : high-gain parameter delta [s]; l1, l2 : gains, [[-l1, 1], [-l2, 0]] Hurwitz;
    v_max, omega_max : saturation of the estimates handed to the controller.
    """

    eps: float = 0.01
    l1: float = 1.0
    l2: float = 1.0
    v_max: float = 6.0
    omega_max: float = 4.0

    def validate(self) -> "ObserverParams":
        _positive(self, "eps", "v_max", "omega_max")
        _finite(self, "l1", "l2")
        # characteristic polynomial s^2 + l1 s + l2: Hurwitz iff l1 > 0 and l2 > 0
        if not (self.l1 > 0.0 and self.l2 > 0.0):
            raise ParameterError(
                f"l1, l2 must make [[-l1, 1], [-l2, 0]] Hurwitz, i.e. l1 > 0 and l2 > 0 "
                f"(got l1={self.l1!r}, l2={self.l2!r})"
            )
        return self


@dataclass(frozen=True)
class LatticeParams:
    """Regular RBF lattice: n_v x n_omega centres over [v_min, v_max] x [omega_min, omega_max].

    s_i(X) = exp(-||X - mu_i||^2 / sigma^2) (the paper's form, not 2 sigma^2).
    """

    n_v: int = 5
    n_omega: int = 5
    v_min: float = 0.0
    v_max: float = 4.0
    omega_min: float = 0.0
    omega_max: float = 4.0
    sigma: float = 0.7

    def validate(self) -> "LatticeParams":
        for name in ("n_v", "n_omega"):
            value = getattr(self, name)
            if int(value) != value or value < 1:
                raise ParameterError(f"{name} must be an integer >= 1 (got {value!r})")
        _positive(self, "sigma")
        _finite(self, "v_min", "v_max", "omega_min", "omega_max")
        if self.n_v > 1 and not self.v_max > self.v_min:
            raise ParameterError(f"v_max must be > v_min (got {self.v_min!r}, {self.v_max!r})")
        if self.n_omega > 1 and not self.omega_max > self.omega_min:
            raise ParameterError(
                f"omega_max must be > omega_min (got {self.omega_min!r}, {self.omega_max!r})"
            )
        return self

    @property
    def N(self) -> int:
        """Number of neurons."""
        return int(self.n_v) * int(self.n_omega)


@dataclass(frozen=True)
class ControllerParams:
    """Gains of `uc`, `input_actual` and `weight_updating_law` (paper, section 5)."""

    Kx: float = 1.0
    Ky: float = 1.0
    Kth: float = 1.0
    Ku: float = 2.0
    Gamma: float = 10.0
    gamma: float = 0.001
    beta: float = 10.0

    def validate(self) -> "ControllerParams":
        _positive(self, "Kx", "Ky", "Kth", "Ku", "Gamma")
        _nonnegative(self, "gamma", "beta")
        return self


def as_dict(params) -> dict:
    """Field name -> value of a parameter dataclass."""
    return {f.name: getattr(params, f.name) for f in fields(params)}


def as_array(params) -> np.ndarray:
    """A parameter group's values in field order, as float64: the form compiled kernels take
    (they rebuild the group as a named tuple, e.g. :data:`VehicleRecord`, and read ``p.m`` from it
    as the array code reads it from the dataclass)."""
    return np.array([float(getattr(params, f.name)) for f in fields(params)])


#: Named-tuple twins of the parameter groups (same fields, same order), for compiled kernels.
VehicleRecord = namedtuple("VehicleRecord", [f.name for f in fields(VehicleParams)])
FrictionRecord = namedtuple("FrictionRecord", [f.name for f in fields(FrictionParams)])
ObserverRecord = namedtuple("ObserverRecord", [f.name for f in fields(ObserverParams)])
ControllerRecord = namedtuple("ControllerRecord", [f.name for f in fields(ControllerParams)])
