"""What a co-simulated system *is*, as plain data: components, connections, the exchange function.

libcosim's ``system_structure`` separates this from how the system runs. Here a
:class:`SystemStructure` is built once per phase (from a resolved scenario by
:func:`orchestrator.fleet.phase_structure`, or from an SSP by :func:`orchestrator.ssp.read_ssp_structure`),
and :class:`orchestrator.execution.Execution` runs it; the SSP export serialises it.

* A :class:`Component` names an FMU (``model``: a role of the fleet such as ``"plant"``, or an SSP
  source such as ``"resources/UnicyclePlant.fmu"``) and the values set in initialization mode.
* Connections are ``"instance.variable" -> "instance.variable"``.
* The Laplacian exchange ``dst_i <- sum_j a_ij src_j`` is a *function*: a stateless element of the
  connection graph (libcosim's ``function``), with the adjacency as its parameters. An SSP carries it
  as the ``LaplacianExchange<n>`` FMU, since other masters have no notion of a graph.
"""
from __future__ import annotations

from dataclasses import dataclass, field
from typing import Dict, List, Optional

from .master import Connection, Exchange

__all__ = ["Component", "SystemStructure"]


@dataclass(frozen=True)
class Component:
    """One FMU instance and the values set in initialization mode (parameters and input start values)."""

    name: str
    model: str
    reals: Dict[str, float] = field(default_factory=dict)
    integers: Dict[str, int] = field(default_factory=dict)
    strings: Dict[str, str] = field(default_factory=dict)


@dataclass
class SystemStructure:
    """Components, connections, at most one exchange function, and the outputs the run reads: ``recorded``
    (written to the series as they are) and ``observed`` (read every step by an evaluation)."""

    components: List[Component]
    connections: List[Connection]
    exchange: Optional[Exchange] = None
    recorded: List[str] = field(default_factory=list)
    observed: List[str] = field(default_factory=list)

    def component(self, name: str) -> Component:
        return next(c for c in self.components if c.name == name)

