"""What a co-simulated system *is*, as plain data: groups of components, connections, functions (the exchange).

libcosim's ``system_structure`` separates this from how the system runs. Here a :class:`SystemStructure` is
built once per phase (from a resolved scenario by :func:`orchestrator.fleet.phase_structure`, or from an SSP
by :func:`orchestrator.ssp.read_ssp_structure`), and :class:`orchestrator.fmi_master.execution.Execution` runs
it; the SSP export serialises it. It is laid out as arrays, so that a fleet of any size is a handful of objects:

* A :class:`Group` is the components of one FMU laid out alike (a fleet's plants): their instance names and, per
  variable, the values set in initialization mode, one per instance. A single component is a group of one.
* :class:`Links` are connections of one pattern, output ``src_vars[k]`` of member ``src[m]`` of one group to
  input ``dst_vars[k]`` of member ``dst[m]`` of another (``plant.x -> observer.x`` for every vehicle); a
  single connection ``"instance.variable" -> "instance.variable"`` (:class:`Connection`) is links of one.
* The Laplacian exchange ``dst_i <- sum_j a_ij src_j`` is a *function*: a stateless element of the connection
  graph (libcosim's ``function``), with the graph as its parameters, in compressed rows (its edges, never an
  n x n matrix). An SSP carries it as the ``LaplacianExchange<n>`` FMU, since other masters have no notion of a
  graph.

It imports nothing of the runtime: the wiring (:mod:`orchestrator.fmi_master.master`) resolves it on a bus.
"""
from __future__ import annotations

from dataclasses import dataclass, field, replace
from typing import Dict, Iterator, List, Optional, Sequence, Tuple

import numpy as np

__all__ = ["Connection", "Component", "Group", "Links", "Exchange", "SystemStructure"]


@dataclass(frozen=True)
class Connection:
    """One connection, named: ``"instance.variable"`` (an output) -> ``"instance.variable"`` (an input)."""

    src: str
    dst: str


@dataclass(frozen=True)
class Component:
    """One FMU instance and the values set in initialization mode (parameters and input start values)."""

    name: str
    model: str
    reals: Dict[str, float] = field(default_factory=dict)
    integers: Dict[str, int] = field(default_factory=dict)
    strings: Dict[str, str] = field(default_factory=dict)


@dataclass
class Group:
    """Instances of one FMU (``model``: a role of the fleet such as ``"plant"``, or an SSP source such as
    ``"resources/UnicyclePlant.fmu"``) laid out alike: ``instances`` their names, and per variable the values
    set in initialization mode, one per instance (``reals``, ``integers``: arrays; ``strings``: sequences)."""

    name: str
    model: str
    instances: List[str]
    reals: Dict[str, np.ndarray] = field(default_factory=dict)
    integers: Dict[str, np.ndarray] = field(default_factory=dict)
    strings: Dict[str, Sequence[str]] = field(default_factory=dict)

    def __len__(self) -> int:
        return len(self.instances)

    def component(self, k: int) -> Component:
        """Member ``k`` as a :class:`Component` (a view for messages, exports and tests; O(variables))."""
        return Component(self.instances[k], self.model, {v: float(a[k]) for v, a in self.reals.items()},
                         {v: int(a[k]) for v, a in self.integers.items()},
                         {v: str(a[k]) for v, a in self.strings.items()})

    def take(self, members: np.ndarray) -> "Group":
        """The group of only these members (indices, in order)."""
        members = np.asarray(members, dtype=np.int64)
        return Group(self.name, self.model, [self.instances[k] for k in members],
                     {v: a[members] for v, a in self.reals.items()},
                     {v: a[members] for v, a in self.integers.items()},
                     {v: [a[k] for k in members] for v, a in self.strings.items()})


@dataclass
class Links:
    """Connections of one pattern: output ``src_vars[k]`` of member ``src[m]`` of group ``src_group`` feeds input
    ``dst_vars[k]`` of member ``dst[m]`` of group ``dst_group``, for every k and m."""

    src_group: str
    src_vars: Tuple[str, ...]
    dst_group: str
    dst_vars: Tuple[str, ...]
    src: np.ndarray
    dst: np.ndarray

    def __post_init__(self):
        self.src_vars, self.dst_vars = tuple(self.src_vars), tuple(self.dst_vars)
        self.src = np.asarray(self.src, dtype=np.int64)
        self.dst = np.asarray(self.dst, dtype=np.int64)
        if len(self.src_vars) != len(self.dst_vars) or self.src.shape != self.dst.shape:
            raise ValueError("links pair as many outputs with inputs, and as many sources with destinations")

    def __len__(self) -> int:
        return len(self.src) * len(self.src_vars)


@dataclass
class Exchange:
    """The Laplacian message exchange: dst_i <- sum_j a_ij src_j, for vectors of equal length.

    A *function* of the system (a stateless element of the connection graph, libcosim's ``function``): it reads
    the outputs ``src`` of every member of ``group`` and sets their inputs ``dst``. Member k is the graph's
    vertex ``vertices[k]`` (default k). The graph (``n`` vertices) is in compressed rows: the neighbours of
    vertex i are ``indices[indptr[i]:indptr[i + 1]]``, increasing, with the weights a_ij in ``weights``. When
    some vertices live in other processes, ``remote`` completes the local (members, width) values to the full
    (n, width) matrix in two halves: ``remote.start(W_local)`` returns at once and ``remote.finish()`` returns
    the matrix (see :mod:`orchestrator.fmi_master.distributed`).
    """

    group: str
    src: Sequence[str]  # output names (the same for every member)
    dst: Sequence[str]  # input names
    n: int
    indptr: np.ndarray
    indices: np.ndarray
    weights: np.ndarray
    vertices: Optional[np.ndarray] = None
    remote: Optional[object] = None

    def rows(self, members: int) -> np.ndarray:
        """The vertex of each of the group's ``members`` members."""
        return np.arange(members, dtype=np.int64) if self.vertices is None else np.asarray(self.vertices,
                                                                                            dtype=np.int64)


@dataclass
class SystemStructure:
    """Groups of components, links, functions (stateless elements of the connection graph: a fleet's Laplacian
    exchange), the outputs the run reads (``recorded``: written to the series as they are; ``observed``: read
    every step by an evaluation; each a list of (group, variables), for every member of the group) and, from an
    SSP, its default experiment (fixed step and stop time)."""

    groups: List[Group]
    links: List[Links]
    functions: List[object] = field(default_factory=list)
    recorded: List[Tuple[str, Tuple[str, ...]]] = field(default_factory=list)
    observed: List[Tuple[str, Tuple[str, ...]]] = field(default_factory=list)
    step: Optional[float] = None  # the default experiment, when the source gives one [s]
    stop_time: Optional[float] = None

    def __eq__(self, other) -> bool:
        """The same system: the same components with the same values, connections, functions, reads and default
        experiment (compared by name, whatever the grouping)."""
        if not isinstance(other, SystemStructure):
            return NotImplemented
        return (list(self.components()) == list(other.components())
                and list(self.connections()) == list(other.connections())
                and self.references(self.recorded) == other.references(other.recorded)
                and self.references(self.observed) == other.references(other.observed)
                and len(self.functions) == len(other.functions) and (self.step, self.stop_time) == (other.step,
                                                                                                      other.stop_time))

    __hash__ = None

    # ------------------------------------------------------------------ named views
    @classmethod
    def of(cls, components: Sequence[Component], connections: Sequence[Connection], functions=(),
           recorded: Sequence[str] = (), observed: Sequence[str] = (), step=None, stop_time=None) -> "SystemStructure":
        """The structure of named components and connections (an SSP's, a test's): a group of one per component,
        links of one per connection, ``recorded`` and ``observed`` as ``"instance.variable"``."""
        groups = [Group(c.name, c.model, [c.name], {v: np.array([float(x)]) for v, x in c.reals.items()},
                        {v: np.array([int(x)], dtype=np.int64) for v, x in c.integers.items()},
                        {v: [str(x)] for v, x in c.strings.items()}) for c in components]
        names = {c.name for c in components}

        def split(ref: str) -> Tuple[str, str]:
            inst, _, var = ref.partition(".")
            if inst not in names:
                raise ValueError(f"{ref}: no instance '{inst}'")
            return inst, var

        links = []
        for c in connections:
            (a, x), (b, y) = split(c.src), split(c.dst)
            links.append(Links(a, (x,), b, (y,), np.zeros(1), np.zeros(1)))

        def reads(refs):
            out: List[Tuple[str, Tuple[str, ...]]] = []
            for ref in refs:
                inst, var = split(ref)
                if out and out[-1][0] == inst:
                    out[-1] = (inst, out[-1][1] + (var,))
                else:
                    out.append((inst, (var,)))
            return out

        return cls(groups, links, list(functions), reads(recorded), reads(observed), step, stop_time)

    def group(self, name: str) -> Group:
        return next(g for g in self.groups if g.name == name)

    def components(self) -> Iterator[Component]:
        """Every component, group by group (O(components x variables): for exports and tests)."""
        for g in self.groups:
            for k in range(len(g)):
                yield g.component(k)

    def component(self, name: str) -> Component:
        for g in self.groups:
            if name in g.instances:
                return g.component(g.instances.index(name))
        raise KeyError(name)

    def connections(self) -> Iterator[Connection]:
        """Every connection by name, links by links (O(connections): for exports and tests)."""
        groups = {g.name: g for g in self.groups}
        for lk in self.links:
            a, b = groups[lk.src_group].instances, groups[lk.dst_group].instances
            for s, d in zip(lk.src, lk.dst):
                for x, y in zip(lk.src_vars, lk.dst_vars):
                    yield Connection(f"{a[s]}.{x}", f"{b[d]}.{y}")

    def references(self, reads) -> List[str]:
        """``recorded`` or ``observed`` as ``"instance.variable"``, member by member of each group."""
        groups = {g.name: g for g in self.groups}
        return [f"{inst}.{v}" for name, vars_ in reads for inst in groups[name].instances for v in vars_]

    @property
    def n_components(self) -> int:
        return sum(len(g) for g in self.groups)

    @property
    def exchange(self) -> Optional[Exchange]:
        """The Laplacian exchange among the functions (the graph a partition divides), or None."""
        return next((f for f in self.functions if isinstance(f, Exchange)), None)

    # ------------------------------------------------------------------ a rank's part
    def partition(self, vertices: Sequence[int], remote=None) -> "SystemStructure":
        """The part of the system that runs the exchange's graph ``vertices`` (e.g. one MPI rank's vehicles):
        each vertex's exchange instance with everything connected to it, the links among them, and the exchange
        restricted to those vertices, completed by ``remote`` (the other parts' values; see :class:`Exchange`).
        Only the exchange may join two parts: a connection between a kept and a dropped component is refused
        (ValueError). O(components + connections), in arrays."""
        ex = self.exchange
        if ex is None:
            raise ValueError("a system without an exchange function has no graph to partition")
        groups = {g.name: g for g in self.groups}
        gex = groups[ex.group]
        rows = ex.rows(len(gex))
        wanted = np.unique(np.asarray(vertices, dtype=np.int64))
        chosen = np.isin(rows, wanted)
        missing = np.setdiff1d(wanted, rows)
        if len(missing):
            raise ValueError(f"vertices {missing.tolist()} are not in the exchange's graph")
        keep = {g.name: np.zeros(len(g), dtype=bool) for g in self.groups}
        keep[ex.group] |= chosen
        changed = True
        while changed:  # the connected parts of the chosen vertices, links by links
            changed = False
            for lk in self.links:
                ks, kd = keep[lk.src_group], keep[lk.dst_group]
                both = ks[lk.src] | kd[lk.dst]
                if (both & ~(ks[lk.src] & kd[lk.dst])).any():
                    ks[lk.src[both]] = True
                    kd[lk.dst[both]] = True
                    changed = True
        stray = np.flatnonzero(keep[ex.group] & ~chosen)
        if len(stray):
            k = int(stray[0])
            raise ValueError(f"{gex.instances[k]} (vertex {rows[k]}) is connected to the part of vertices "
                             f"{wanted.tolist()}")
        kept_names = {g.instances[k] for g in self.groups for k in np.flatnonzero(keep[g.name])}
        functions = []
        for f in self.functions:
            if f is ex:
                continue
            where = {ref.partition(".")[0] in kept_names for ref in [*f.sources(), *f.targets()]}
            if where == {True, False}:
                raise ValueError(f"function {type(f).__name__} joins this part to another; only the exchange may")
            if where == {True}:
                functions.append(f)
        index = {name: np.cumsum(m) - 1 for name, m in keep.items()}  # old member -> new member
        links = []
        for lk in self.links:
            inside = keep[lk.src_group][lk.src]
            if inside.any():
                links.append(Links(lk.src_group, lk.src_vars, lk.dst_group, lk.dst_vars,
                                   index[lk.src_group][lk.src[inside]], index[lk.dst_group][lk.dst[inside]]))
        kept_groups = [g.take(np.flatnonzero(keep[g.name])) for g in self.groups]
        exchange = replace(ex, vertices=rows[chosen], remote=remote)
        names = {g.name for g, k in zip(self.groups, kept_groups) if len(k)}

        def inside_reads(reads):
            return [(g, v) for g, v in reads if g in names]

        return SystemStructure([g for g in kept_groups if len(g)],
                               [lk for lk in links if lk.src_group in names and lk.dst_group in names],
                               [exchange] + functions, inside_reads(self.recorded), inside_reads(self.observed),
                               step=self.step, stop_time=self.stop_time)
