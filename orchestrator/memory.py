"""Whether a run fits in the memory it has: an estimate from the measured figure per vehicle, checked before
anything is instantiated, so that a fleet too large for the machine is one line (exit 2), not a swapping machine or
an out-of-memory kill an hour later.

The estimate is the process's base (the interpreter, NumPy, the loaded FMUs), plus each vehicle this process runs at
the resident memory one costs (the slope ``python benchmarks/scale.py`` measures between fleet sizes, with a margin),
plus the series the run holds in memory (a CSV series, a monolithic run's, or the figures' vehicles of a Parquet
series). The memory available is the least of the system's (``MemAvailable``) and the control group's (its limit less
its usage), divided among the MPI ranks on the machine; ``CDL_FMU_MEMORY_AVAILABLE`` (bytes, or with ``K``, ``M``,
``G``) sets it instead.

The built-in fleet is checked before it is built (:func:`orchestrator.pipeline.check_fleet`): its estimate needs only
its size, the engine, the flavour and its [simulation] (:class:`Need`), so ten million vehicles are refused in a
moment, not after minutes and gigabytes of resolving them.
"""
from __future__ import annotations

import math
import os
from dataclasses import dataclass
from pathlib import Path
from types import SimpleNamespace
from typing import Optional, Tuple

from .scenario import ResolvedScenario, SettingError, Simulation

__all__ = ["BASE", "PER_VEHICLE", "BUILD_PER_VEHICLE", "Need", "estimate", "available", "check", "check_memory",
           "check_building", "MemoryTooSmall"]

MiB = 1 << 20
#: a process's resident memory before its vehicles: the interpreter, NumPy, Numba, pyarrow, fmpy, the FMUs loaded
#: [bytes]: 216 MiB measured (a warm run of 16 native vehicles peaks at 223 MiB, `/usr/bin/time -f %M python -m
#: orchestrator run fleet --vehicles 16 --flavour native --t-learn 1 --window 0.5 --t-exp 0 --output-interval 0.001
#: --series csv --quiet --no-figures`, less its vehicles, writer and block), with a margin
BASE = 240 * MiB
#: what a Parquet series adds to a process besides its row group: pyarrow's libraries and its memory pool, which keeps
#: what it allocated (a run of 16 native vehicles with `--series parquet` peaks 132 MB above the same run's CSV one,
#: 353 MB against 221 MB, whatever its length; less the 51 MB of its row group)
PARQUET_BASE = 96 * MiB
#: the resident memory of one vehicle's instances, wiring and evaluation by FMU flavour (and the monolithic engine's
#: state), from the slopes benchmarks/scale.py measured (native 31 to 40 KiB, python 400 KiB, docs/benchmarks.md;
#: the monolithic engine 17 KiB: `python benchmarks/scale.py --engine monolithic --sizes 1024 2048 --rounds 1
#: --work 200000`) with a margin of about 1.2x [bytes]
PER_VEHICLE = {"native": 48 * 1024, "python": 480 * 1024, "monolithic": 24 * 1024}
#: the resident memory of one vehicle of the built-in fleet while it is built (its scenario resolved, and a changed
#: copy of it resolved beside it: 8.3 KiB, the slope of the peak resident memory of `builtin("fleet", n)` and a
#: `with_overrides` of it from 20,000 to 80,000 vehicles, /usr/bin/time -f %M), with a margin of about 1.2x; a run's
#: figures above include it [bytes]
BUILD_PER_VEHICLE = 10 * 1024


class MemoryTooSmall(SettingError):
    """The run's estimate exceeds the memory available (bad input: one line, the figures and what to do; the
    settings named as SettingError names them: the CLI by its flags)."""


def _bytes(text: str) -> Optional[int]:
    text = text.strip().upper().removesuffix("B").removesuffix("I")
    scale = {"K": 1 << 10, "M": 1 << 20, "G": 1 << 30, "T": 1 << 40}.get(text[-1:], 1)
    try:
        value = float(text[:-1] if scale != 1 else text)
    except ValueError:
        return None
    return int(value * scale) if value >= 0 else None


def _read(path: str) -> Optional[str]:
    try:
        return Path(path).read_text().strip()
    except OSError:
        return None


def available() -> Tuple[Optional[int], str]:
    """(bytes available to this machine's processes, where the figure comes from), or (None, why unknown)."""
    given = os.environ.get("CDL_FMU_MEMORY_AVAILABLE")
    if given:
        value = _bytes(given)
        if value is None:
            raise MemoryTooSmall(f"CDL_FMU_MEMORY_AVAILABLE={given!r}: not a size (bytes, or a number with K, M or G)")
        return value, "CDL_FMU_MEMORY_AVAILABLE"
    found = []
    meminfo = _read("/proc/meminfo")
    if meminfo:
        for line in meminfo.splitlines():
            if line.startswith("MemAvailable:"):
                found.append((int(line.split()[1]) * 1024, "MemAvailable"))
    v1 = "/sys/fs/cgroup/memory/memory."
    for limit, usage in (("/sys/fs/cgroup/memory.max", "/sys/fs/cgroup/memory.current"),
                         (v1 + "limit_in_bytes", v1 + "usage_in_bytes")):
        lim, use = _read(limit), _read(usage)
        if lim and use and lim.isdigit() and use.isdigit() and int(lim) < 1 << 60:
            found.append((max(0, int(lim) - int(use)), "the control group's limit"))
            break
    if not found:
        return None, "unknown here"
    return min(found)


@dataclass(frozen=True)
class Need:
    """What a run's estimate depends on, and nothing more: so the built-in fleet is checked from its size and
    [simulation] before it is built (:meth:`of_run`), and a resolved scenario the same way (:meth:`of`)."""

    vehicles: int  #: the fleet's
    kind: str  #: a key of PER_VEHICLE: the FMUs' flavour, or "monolithic"
    parquet: bool  #: the series' format is Parquet (else CSV)
    columns: int  #: a vehicle's series columns
    rows: Tuple[int, ...]  #: the recorded times of each phase
    block_points: int  #: the points of a block a CSV writer gets at once

    @classmethod
    def of_run(cls, vehicles: int, engine: str, flavour: str, simulation: Simulation, kind: str = "standard",
               sensor: bool = False) -> "Need":
        """A run of ``vehicles`` with this engine, flavour, [simulation], scenario kind and sensor."""
        from cdl_fmu.results import vehicle_columns

        from .runner import plan_phases
        from .series import series_format

        sim = simulation
        # the phases a scenario of this kind and [simulation] runs (plan_phases reads only these of a scenario)
        header = SimpleNamespace(model=SimpleNamespace(simulation=sim, kind=kind))
        rows = tuple(math.floor(p.duration / sim.output_interval + 1e-9) + 1 for p in plan_phases(header, False))
        step = sim.output_interval if engine == "monolithic" else sim.step
        points = max(1, int(round(0.1 / step)))  # a block: at most 0.1 s of simulated time
        return cls(vehicles, "monolithic" if engine == "monolithic" else flavour,
                   series_format(sim.series, vehicles) == "parquet", len(vehicle_columns(sensor)), rows, points)

    @classmethod
    def of(cls, rs: ResolvedScenario, engine: str) -> "Need":
        """The run of a resolved scenario with this engine."""
        return cls.of_run(rs.n, engine, rs.model.fmus.flavour, rs.model.simulation, rs.model.kind,
                          rs.sensor is not None)

    def bytes(self, vehicles: Optional[int] = None) -> int:
        """The resident memory a process running ``vehicles`` of the fleet (default all) needs: its base, the
        vehicles, what its writers hold (a CSV writer a block of rows, a Parquet writer a row group), the block of
        rows the loop hands its observers, and at the end the figures' vehicles read back from the files (at most
        FIGURE_ROWS rows a phase). None of it grows with the run's length."""
        from .fmi_master.compiled import BLOCK_BYTES
        from .runner import FIGURE_ROWS, FIGURE_VEHICLES
        from .series import ROW_GROUP_ROWS

        vehicles = self.vehicles if vehicles is None else vehicles
        c = self.columns
        if self.parquet:  # pyarrow, and a row group held, copied and made Arrow arrays
            writer = PARQUET_BASE + min(ROW_GROUP_ROWS, max(self.rows, default=0) * vehicles) * (c + 2) * 8 * 3
        else:  # a block's rows formatted (about 24 characters a value), and the text written
            writer = self.block_points * vehicles * c * 24 * 2
        if self.kind == "monolithic":  # the 256 rows it holds before it hands them to its writer
            block = 256 * vehicles * c * 8
        else:  # the compiled loop's captured rows: the watched slots (about 128 a vehicle), at most BLOCK_BYTES
            block = min(BLOCK_BYTES, self.block_points * vehicles * 128 * 8)
        figures = min(self.vehicles, FIGURE_VEHICLES) * c * sum(min(r, FIGURE_ROWS) for r in self.rows) * 8 * 2
        return BASE + vehicles * PER_VEHICLE[self.kind] + writer + block + figures


def estimate(rs: ResolvedScenario, engine: str, vehicles: int, stream: bool = True) -> int:
    """The resident memory a process running ``vehicles`` of the fleet needs [bytes] (:meth:`Need.bytes`).
    (``stream`` is that of the earlier form: every series streams now.)"""
    return Need.of(rs, engine).bytes(vehicles)


def _gib(b: float) -> str:
    return f"{b / (1 << 30):.1f} GiB" if b >= 1 << 30 else f"{b / MiB:.0f} MiB"


def _share(comm) -> Tuple[Optional[float], str, int]:
    """(this process's share of the memory available, where the figure comes from, the ranks sharing it)."""
    have, source = available()
    ranks_here = 1
    if comm is not None:
        from mpi4py import MPI

        ranks_here = comm.Split_type(MPI.COMM_TYPE_SHARED).Get_size()
    return (None if have is None else have / ranks_here), source, ranks_here


def check(need: Need, vehicles: Optional[int] = None, comm=None) -> None:
    """MemoryTooSmall (one line) when a process running ``vehicles`` of the fleet (default all) needs more than its
    share of the memory available. With ``comm`` (MPI ranks, each running its own part) every rank checks its own
    part and all of them raise the first rank's message, or none does."""
    vehicles = need.vehicles if vehicles is None else vehicles
    total = need.bytes(vehicles)
    share, source, ranks_here = _share(comm)
    message = None
    if share is not None and total > share:
        kind = "monolithic engine" if need.kind == "monolithic" else f"{need.kind} FMUs"
        where = f"{vehicles:,} of the fleet's {need.vehicles:,} vehicles on this rank" if comm is not None else \
            f"a fleet of {need.vehicles:,} vehicles"
        message = (f"{where} needs about {_gib(total)} of memory (estimated: {_gib(BASE)} and "
                   f"{PER_VEHICLE[need.kind] // 1024} KiB per vehicle with the {kind}, measured by "
                   f"benchmarks/scale.py, and what the series' writers and the figures hold), {_gib(share)} is "
                   f"available ({source}{f', shared by {ranks_here} ranks' if ranks_here > 1 else ''}); to fit: "
                   "fewer vehicles or more MPI ranks (`distributed`); CDL_FMU_MEMORY_AVAILABLE sets the memory "
                   "available")
    if comm is not None:
        messages = [m for m in comm.allgather(message) if m]
        message = messages[0] if messages else None
    if message:
        raise MemoryTooSmall(message)


#: the resident memory of one FMU instance of an SSP archive, whose FMUs may be anyone's: the Python flavour's per
#: vehicle (four instances) [bytes]
PER_INSTANCE = PER_VEHICLE["python"] // 4


def check_components(components: int, what: str) -> None:
    """MemoryTooSmall (one line) when a system of ``components`` FMU instances (an SSP archive's, ``what``) would not
    fit in the memory available."""
    need = BASE + components * PER_INSTANCE
    have, source = available()
    if have is not None and need > have:
        raise MemoryTooSmall(f"{what}: {components:,} FMU instances need about {_gib(need)} of memory (estimated: "
                             f"{_gib(BASE)} and {PER_INSTANCE // 1024} KiB per instance), {_gib(have)} is available "
                             f"({source}); CDL_FMU_MEMORY_AVAILABLE sets the memory available")


def check_memory(rs: ResolvedScenario, engine: str, dist=None) -> None:
    """:func:`check` of a resolved scenario's run with this engine (``dist``: this rank's part of a distributed run)."""
    check(Need.of(rs, engine), None if dist is None else len(dist.local), None if dist is None else dist.comm)


def check_building(vehicles: int) -> None:
    """MemoryTooSmall (one line) when building the fleet scenario of ``vehicles`` (resolving it) needs more than the
    memory available: checked before it is built, where no run's settings are known yet (a run checks its own
    need, which includes this)."""
    share, source, _ = _share(None)
    need = BASE + vehicles * BUILD_PER_VEHICLE
    if share is not None and need > share:
        raise MemoryTooSmall(f"the fleet scenario of {vehicles:,} vehicles needs about {_gib(need)} of memory to be "
                             f"built (estimated: {_gib(BASE)} and {BUILD_PER_VEHICLE // 1024} KiB per vehicle), "
                             f"{_gib(share)} is available ({source}); to fit: fewer vehicles; "
                             "CDL_FMU_MEMORY_AVAILABLE sets the memory available")
