"""Whether a run fits in the memory it has: an estimate from the measured figure per vehicle, checked before
anything is instantiated, so that a fleet too large for the machine is one line (exit 2), not a swapping machine or
an out-of-memory kill an hour later.

The estimate is the process's base (the interpreter, NumPy, the loaded FMUs), plus each vehicle this process runs at
the resident memory one costs (the slope ``python benchmarks/scale.py`` measures between fleet sizes, with a margin),
plus the series the run holds in memory (a CSV series, a monolithic run's, or the figures' vehicles of a Parquet
series). The memory available is the least of the system's (``MemAvailable``) and the control group's (its limit less
its usage), divided among the MPI ranks on the machine; ``CDL_FMU_MEMORY_AVAILABLE`` (bytes, or with ``K``, ``M``,
``G``) sets it instead.
"""
from __future__ import annotations

import math
import os
from pathlib import Path
from typing import Optional, Tuple

from .fmi_master.errors import BadInput
from .scenario import ResolvedScenario

__all__ = ["BASE", "PER_VEHICLE", "estimate", "available", "check_memory", "MemoryTooSmall"]

MiB = 1 << 20
#: a process's resident memory before its vehicles: the interpreter, NumPy, fmpy, the FMUs loaded [bytes]
BASE = 200 * MiB
#: the resident memory of one vehicle's instances, wiring and evaluation by FMU flavour (and the monolithic engine's
#: state), from the slopes benchmarks/scale.py measured (native 31 to 40 KiB, python 400 KiB, docs/benchmarks.md;
#: the monolithic engine 17 KiB: `python benchmarks/scale.py --engine monolithic --sizes 1024 2048 --rounds 1
#: --work 200000`) with a margin of about 1.2x [bytes]
PER_VEHICLE = {"native": 48 * 1024, "python": 480 * 1024, "monolithic": 24 * 1024}


class MemoryTooSmall(BadInput):
    """The run's estimate exceeds the memory available (bad input: one line, the figures and what to do)."""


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


def estimate(rs: ResolvedScenario, engine: str, vehicles: int, stream: bool) -> int:
    """The resident memory a process running ``vehicles`` of the fleet needs [bytes]: its base, the vehicles, and the
    series it holds (every vehicle's, or with ``stream`` (a Parquet cosim run) the figures' only)."""
    from cdl_fmu.results import vehicle_columns

    from .runner import FIGURE_VEHICLES, plan_phases

    sim = rs.model.simulation
    kind = "monolithic" if engine == "monolithic" else rs.model.fmus.flavour
    held = min(vehicles, FIGURE_VEHICLES) if stream else vehicles
    columns = len(vehicle_columns(rs.sensor is not None))
    rows = sum(math.floor(p.duration / sim.output_interval + 1e-9) + 1 for p in plan_phases(rs, False))
    return BASE + vehicles * PER_VEHICLE[kind] + held * columns * rows * 8


def _gib(b: float) -> str:
    return f"{b / (1 << 30):.1f} GiB" if b >= 1 << 30 else f"{b / MiB:.0f} MiB"


def check_memory(rs: ResolvedScenario, engine: str, stream: bool, dist=None) -> None:
    """MemoryTooSmall (one line) when this process's estimate exceeds its share of the memory available. With
    ``dist`` every rank checks its own part and all of them raise the first rank's message, or none does."""
    vehicles = rs.n if dist is None else len(dist.local)
    need = estimate(rs, engine, vehicles, stream)
    series = need - estimate(rs, engine, vehicles, True) if not stream else 0
    have, source = available()
    message = None
    if have is not None:
        ranks_here = 1
        if dist is not None:
            ranks_here = dist.comm.Split_type(dist.MPI.COMM_TYPE_SHARED).Get_size()
        share = have / ranks_here
        if need > share:
            kind = "monolithic engine" if engine == "monolithic" else f"{rs.model.fmus.flavour} FMUs"
            where = f"{vehicles:,} of the fleet's {rs.n:,} vehicles on this rank" if dist is not None else \
                f"a fleet of {rs.n:,} vehicles"
            per = PER_VEHICLE["monolithic" if engine == "monolithic" else rs.model.fmus.flavour]
            message = (f"{where} needs about {_gib(need)} of memory (estimated: {_gib(BASE)} and {per // 1024} KiB "
                       f"per vehicle with the {kind}, measured by benchmarks/scale.py, and the series held in "
                       f"memory), {_gib(share)} is available ({source}"
                       f"{f', shared by {ranks_here} ranks' if ranks_here > 1 else ''}); to fit: "
                       + ("a shorter run or the Parquet series (--series parquet), " if series > need / 4 else "")
                       + "fewer vehicles or more MPI ranks (--distributed); CDL_FMU_MEMORY_AVAILABLE sets the "
                       "memory available")
    if dist is not None:
        messages = [m for m in dist.comm.allgather(message) if m]
        message = messages[0] if messages else None
    if message:
        raise MemoryTooSmall(message)
