"""Pure description of a fleet run, shared by the monolithic simulator and the co-simulation master."""
from __future__ import annotations

import math
from dataclasses import dataclass, field, fields, replace

import numpy as np

from .graph import Graph, check_assumption1
from .params import (
    ControllerParams,
    FrictionParams,
    LatticeParams,
    ObserverParams,
    ParameterError,
    VehicleParams,
)

__all__ = ["InitialState", "VehicleSetup", "FleetSetup", "whole_steps"]


def whole_steps(duration: float, step: float):
    """The number of steps of ``step`` in ``duration``, or None when duration is not a multiple of step
    (to 1e-9 relative)."""
    k = round(duration / step)
    return int(k) if abs(k * step - duration) <= 1e-9 * max(1.0, duration) else None


@dataclass(frozen=True)
class InitialState:
    """Initial pose [m, m, rad] and velocities [m/s, rad/s] of a plant."""

    x: float = 0.0
    y: float = 0.0
    theta: float = 0.0
    v: float = 0.0
    omega: float = 0.0

    def validate(self) -> "InitialState":
        for f in fields(self):
            if not math.isfinite(getattr(self, f.name)):
                raise ParameterError(f"initial {f.name} must be finite (got {getattr(self, f.name)!r})")
        return self

    def as_array(self) -> np.ndarray:
        return np.array([self.x, self.y, self.theta, self.v, self.omega])


@dataclass(frozen=True)
class VehicleSetup:
    """Everything that belongs to one vehicle: plant truth, what its controller knows, gains."""

    plant: VehicleParams = field(default_factory=VehicleParams)
    friction: FrictionParams = field(default_factory=FrictionParams)
    known: VehicleParams = field(default_factory=VehicleParams)  # constants the controller uses
    observer: ObserverParams = field(default_factory=ObserverParams)
    controller: ControllerParams = field(default_factory=ControllerParams)
    initial: InitialState = field(default_factory=InitialState)

    def validate(self) -> "VehicleSetup":
        for f in fields(self):
            getattr(self, f.name).validate()
        return self


@dataclass(frozen=True)
class FleetSetup:
    """A fleet: vehicles, references, graph (its edges: :class:`~cdl_fmu.core.graph.Graph`), lattice and the
    phase timing.

    ``assignment[i]`` is the (0-based) index of the learning reference that vehicle i
    follows in the experience phase. ``window`` is the length of the W_bar window,
    which ends with the learning phase.
    """

    vehicles: tuple
    references: tuple
    graph: Graph
    lattice: LatticeParams = field(default_factory=LatticeParams)
    step: float = 1e-3
    t_learn: float = 200.0
    t_exp: float = 60.0
    window: float = 6.0 * math.pi
    assignment: tuple = ()

    @property
    def n(self) -> int:
        return len(self.vehicles)

    def validate(self) -> "FleetSetup":
        if self.n < 1:
            raise ParameterError("a fleet needs at least one vehicle")
        for v in self.vehicles:
            v.validate()
        if len(self.references) != self.n:
            raise ParameterError(f"{self.n} vehicles but {len(self.references)} references")
        for r in self.references:
            r.validate()
        g = check_assumption1(self.graph)
        if g.n != self.n:
            raise ParameterError(f"graph has {g.n} vertices but the fleet {self.n} vehicles")
        self.lattice.validate()
        if not (math.isfinite(self.step) and self.step > 0):
            raise ParameterError(f"step must be a finite number > 0 (got {self.step!r})")
        for name in ("t_learn", "t_exp"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value >= 0):
                raise ParameterError(f"{name} must be a finite number >= 0 (got {value!r})")
        if not (math.isfinite(self.window) and self.window > 0):
            raise ParameterError(f"window must be a finite number > 0 (got {self.window!r})")
        if self.t_learn > 0 and self.window > self.t_learn:
            raise ParameterError(
                f"the W_bar window ({self.window:g} s) is longer than the learning phase ({self.t_learn:g} s)"
            )
        if len(self.assignment) != self.n:
            raise ParameterError(f"assignment has {len(self.assignment)} entries for {self.n} vehicles")
        for i, a in enumerate(self.assignment):
            if not (isinstance(a, (int, np.integer)) and 0 <= a < self.n):
                raise ParameterError(f"assignment of vehicle {i + 1} is {a!r}; it must name a reference 1..{self.n}")
        return self

    def steps(self, duration: float) -> int:
        """Number of communication steps in a phase (duration must be a multiple of step)."""
        k = whole_steps(duration, self.step)
        if k is None:
            raise ParameterError(f"phase duration {duration:g} s is not a multiple of the step {self.step:g} s")
        return k

    def with_(self, **changes) -> "FleetSetup":
        return replace(self, **changes)

