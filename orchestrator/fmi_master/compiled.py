"""The compiled stepping loop: a stepping algorithm's :class:`~orchestrator.fmi_master.master.Plan` run outside the
interpreter, a block of communication points at a time (``loop.c``).

:class:`CompiledLoop` compiles a :class:`~orchestrator.fmi_master.master.Wiring` once into the plain arrays the C loop
takes: each instance's component and its ``fmi2GetReal``, ``fmi2SetReal`` and ``fmi2DoStep`` (the very
functions fmpy loaded), the plan's actions with their value references and bus offsets, the copy index pairs,
and per Laplacian exchange its slots and its graph in compressed rows. :meth:`CompiledLoop.run` then does what
:func:`~orchestrator.fmi_master.master.run_loop` does, with the same calls in the same order on the same bus, so the
series and the weights are the same bit for bit:

* points k0 .. k1-1 run in C: the step from t_{k-1}, the communication at t_k, the bus checked finite, and
  the slots the observers watch copied into a row wherever one of them wants the point;
* the observers get the block (:class:`Block`): :meth:`observe_block` of each, vectorised over its rows;
* a block is at most :data:`BLOCK_SECONDS` of simulated time, so a stop request (SIGINT) ends the run
  within that; a remote exchange (MPI ranks) runs its two halves in C on the persistent MPI request
  (MPI_Start, MPI_Wait), or, where there is none, calls back into Python for them every step.

An FMI status above warning, a non-finite value or an observer's stop raise
:class:`~orchestrator.fmi_master.errors.RunAborted` as in the interpreted loop, after the observers have seen every
point done. The library is compiled on first use into the cache (``$CDL_FMU_CACHE`` or ``~/.cache/cdl-fmu``);
:func:`library` is None where no C compiler exists, and the interpreted loop runs instead.
"""
from __future__ import annotations

import ctypes
import gc
import hashlib
import os
import subprocess
from dataclasses import dataclass, field
from functools import lru_cache
from pathlib import Path
from typing import Dict, Optional, Sequence

import numpy as np

from cdl_fmu.toolchain import BIT_IDENTICAL, cache_root, find_compiler

from . import crash
from .errors import FmuCallError, RunAborted
from .master import BoundExchange

__all__ = ["BLOCK_SECONDS", "Block", "CompiledLoop", "compiled_reason", "library", "supports"]

SOURCE = Path(__file__).resolve().with_name("loop.c")
#: compiled with it into the same library: every instance's FMU state at once (checkpoints,
#: orchestrator.fmi_master.snapshot), and the handler that names a crash inside an FMU (crash.py)
SOURCES = (SOURCE, SOURCE.with_name("states.c"), SOURCE.with_name("crash.c"))
#: the headers they include (in the cache key too)
HEADERS = (SOURCE.with_name("crash.h"),)
CFLAGS = ("-std=c99", "-O2", *BIT_IDENTICAL, "-fPIC", "-shared", "-Wall", "-Wextra")
#: the longest stretch of simulated time run without returning to the master [s]
BLOCK_SECONDS = 0.1
#: the most memory a block's captured rows may take [bytes]: a large fleet's blocks still hold tens of points
#: (4,096 vehicles: 11), so that the observers' work per block, and what it allocates, is shared by many steps
#: (`python benchmarks/scale.py --sizes 512 4096` with this set to 1 << 18 and as it is: 32 MiB ran 4,096
#: vehicles 9 % faster per step than 256 KiB, 512 vehicles 5 %)
BLOCK_BYTES = 1 << 25

_KIND = {"read": 1, "write": 2, "copy": 3, "step": 4, "start": 5, "finish": 6, "time": 7, "states": 8, "derivs": 9,
         "stage": 10, "combine": 11, "clock": 12, "completed": 13, "events": 14}
#: the actions whose FMI 3.0 functions have other signatures, and their kinds in loop.c
_KIND3 = {"read": 15, "write": 16, "step": 17, "completed": 18}
#: an op's kind -> the role of the FMI function it calls (orchestrator.fmi_master.loader.Instance.POINTERS)
_ROLE = {"read": "get", "write": "set", "step": "step", "time": "time", "states": "states", "derivs": "derivs",
         "completed": "completed", "events": "events"}
#: the model-exchange functions of every instance, by role, in the order of loop.c's Me
_ME_ROLES = ("time", "states", "derivs", "completed", "enter_event", "events", "enter_cont")
_NOT_FINITE, _FMI_FAILED, _REMOTE_FAILED, _STOPPED, _PY_RAISED = 2, 1, 3, 4, 5


class _Op(ctypes.Structure):
    _fields_ = [(f, ctypes.c_int64) for f in ("kind", "who", "n", "a", "b")]


_P = ctypes.c_void_p
_I64 = ctypes.c_int64
REMOTE_FN = ctypes.CFUNCTYPE(ctypes.c_int, ctypes.c_int64, ctypes.c_int64)
AGREE_FN = ctypes.CFUNCTYPE(ctypes.c_int64, ctypes.c_int64)


class _Mpi(ctypes.Structure):
    _fields_ = [("start", _P), ("wait", _P), ("request", _P), ("status", _P), ("sendbuf", _P), ("send_idx", _P),
                ("n_send", _I64), ("recvbuf", _P), ("recv_idx", _P), ("n_recv", _I64), ("local_idx", _P),
                ("pending", _P), ("error", _I64), ("waits", _I64), ("wait_ns", _I64)]


class _Exchange(ctypes.Structure):
    _fields_ = [("rows", _I64), ("width", _I64), ("src", _P), ("dst", _P), ("indptr", _P), ("indices", _P),
                ("weights", _P), ("W_local", _P), ("W_full", _P), ("remote", _I64), ("mpi", _P)]


class _Me(ctypes.Structure):
    _fields_ = [(f, _P) for f in ("set_time", "set_states", "get_derivs", "completed", "enter_event", "new_discrete",
                                  "enter_cont", "Z", "Zs", "K", "tmp")] + \
               [("nx", _I64), ("next_event", _P), ("pending", _P), ("clock", _P)]


class _Loop(ctypes.Structure):
    _fields_ = [("n_instances", _I64), ("components", _P), ("get_real", _P), ("set_real", _P), ("do_step", _P),
                ("ops", _P), ("program", (_I64 * 2) * 3), ("vr", _P), ("copy_src", _P), ("copy_dst", _P),
                ("bus", _P), ("bus_len", _I64), ("exchanges", _P), ("n_exchanges", _I64), ("remote", REMOTE_FN),
                ("py_error", _P), ("py_clear", _P), ("py_check", _P), ("watched", _P), ("n_watched", _I64),
                ("started", _I64),
                ("fail_kind", _I64), ("fail_op", _I64), ("fail_who", _I64), ("fail_status", _I64),
                ("fail_slot", _I64), ("fail_k", _I64), ("me", _P), ("fmi3", _P),
                ("stop", _P), ("py_signals", _P), ("agree", AGREE_FN), ("agree_every", _I64), ("steps", _I64),
                ("crumb", _P)]


def _abi() -> int:
    return (ctypes.sizeof(_Loop) * 1000000000 + ctypes.sizeof(_Exchange) * 1000000 + ctypes.sizeof(_Mpi) * 1000
            + ctypes.sizeof(_Op) + ctypes.sizeof(_Me) * 100000)


def _compiler() -> Optional[str]:
    return find_compiler()


def _cache_root() -> Path:
    return cache_root()


@lru_cache(maxsize=None)
def _load() -> tuple:
    """(library, None) or (None, why not)."""
    cc = _compiler()
    if cc is None:
        return None, "no C compiler found (set CC)"
    missing = [p for p in SOURCES if not p.is_file()]
    if missing:
        return None, f"{missing[0]} is not installed"
    import fmpy

    headers = Path(fmpy.__file__).resolve().parent / "c-code"  # the FMI 2.0 and 3.0 function types loop.c uses
    h = hashlib.sha256(b"".join(p.read_bytes() for p in (*SOURCES, *HEADERS)))
    h.update(" ".join((cc, *CFLAGS)).encode())
    for header in sorted(headers.glob("fmi[23]*.h")):
        h.update(header.read_bytes())
    out = _cache_root() / f"loop-{h.hexdigest()[:16]}" / "cdl_loop.so"
    if not out.exists():
        out.parent.mkdir(parents=True, exist_ok=True)
        tmp = out.with_name(f"cdl_loop.{os.getpid()}.so")  # concurrent builds (MPI ranks) each rename their own
        r = subprocess.run([cc, *CFLAGS, f"-I{headers}", "-o", str(tmp), *map(str, SOURCES), "-lm"],
                           capture_output=True, text=True)
        if r.returncode != 0:
            last = (r.stderr.strip().splitlines() or ["no message"])[-1]
            return None, f"compiling {SOURCE.name} with {cc} failed: {last}"
        os.replace(tmp, out)
    # the GIL stays held: Python-flavour slaves take it on every call anyway (cheaply, when it is held)
    lib = ctypes.PyDLL(str(out))
    lib.cdl_loop_block.restype = ctypes.c_int64
    lib.cdl_loop_block.argtypes = [ctypes.POINTER(_Loop), _I64, _I64, ctypes.c_double, _P, _P]
    lib.cdl_loop_abi.restype = ctypes.c_int64
    if lib.cdl_loop_abi() != _abi():
        return None, f"{out} does not match this master's layout"
    return lib, None


def library():
    """The compiled loop's library, or None (no compiler: the interpreted loop runs)."""
    return _load()[0]


def compiled_reason() -> Optional[str]:
    """Why the compiled loop cannot run here (None: it can)."""
    return _load()[1]


def supports(algo, observers: Sequence) -> Optional[str]:
    """Why this algorithm and these observers cannot run compiled (None: they can)."""
    why = compiled_reason()
    if why is not None:
        return why
    if not hasattr(algo, "plan"):
        return f"the stepping algorithm {type(algo).__name__} has no plan"
    if any(op.kind not in _KIND for op in (*algo.plan.prologue, *algo.plan.communicate, *algo.plan.step)):
        return "an action the compiled loop does not know"
    if any(not isinstance(f, BoundExchange) for f in algo.w.functions):
        return "a function other than the Laplacian exchange"
    lacking = [type(o).__name__ for o in observers if not hasattr(o, "observe_block")]
    if lacking:
        return f"observer {lacking[0]} sees one point at a time"
    return None


@dataclass
class Block:
    """Points ``k0`` .. ``k1 - 1`` of a run of step ``h``, as one compiled block left them: ``ks`` are the
    points some observer wanted, ``rows`` the watched bus slots at each of them (``col``: bus slot -> column,
    -1 for a slot nobody watches). ``lookups`` (shared by a run's blocks) keeps what depends only on an observer's
    slots: their columns and whether they are one run of the rows, found once per read-only slot array (an
    observer that passes the same arrays every block makes them read-only: FleetEvaluation, Recorder)."""

    k0: int
    k1: int
    h: float
    steps: int
    ks: np.ndarray
    rows: np.ndarray
    col: np.ndarray
    lookups: Dict[int, tuple] = field(default_factory=dict, repr=False)
    #: the loop ended the block at a stop request (agreed by every process of a distributed run)
    stopped: bool = False
    _masked: Optional[tuple] = field(default=None, repr=False)

    @property
    def last(self) -> int:
        return self.k1 - 1

    def times(self, ks: np.ndarray) -> np.ndarray:
        """t = k h for points ``ks`` (the same floats as the interpreted loop's ``k * h``)."""
        return ks * self.h

    def values(self, slots, where: Optional[np.ndarray] = None) -> np.ndarray:
        """The bus values at ``slots`` (any shape) at every captured point (or those ``where`` is true):
        shape (points, *slots.shape). Slots an observer watches together, in its order, come back as a view of the
        block's rows (no copy); others are gathered."""
        cols, span, shape = self._lookup(slots)
        rows = self._points(where)
        if span is not None:
            return rows[:, span[0]:span[1]].reshape((len(rows),) + shape)
        return rows[:, cols]

    def _lookup(self, slots) -> tuple:
        """(the slots' columns, (first, end) when they are consecutive columns in order, else None, their shape);
        kept in ``lookups`` for a read-only slot array (it cannot change; the entry holds it, so its id stays its)."""
        fixed = isinstance(slots, np.ndarray) and not slots.flags.writeable
        if fixed:
            hit = self.lookups.get(id(slots))
            if hit is not None and hit[0] is slots:
                return hit[1:]
        slots = np.asarray(slots)
        cols = self.col[slots]
        if cols.size and cols.min() < 0:  # an observer reads a slot it did not declare in watch()
            raise ValueError("a bus slot that no observer watches was read from a block")
        flat = cols.ravel()
        span = None
        if flat.size and flat[-1] - flat[0] == flat.size - 1 and (np.diff(flat) == 1).all():
            span = (int(flat[0]), int(flat[-1]) + 1)
        if fixed:
            self.lookups[id(slots)] = (slots, cols, span, slots.shape)
        return cols, span, slots.shape

    def _points(self, where: Optional[np.ndarray]) -> np.ndarray:
        """The rows of the points ``where`` is true (all: the rows themselves); the rows of a mask made once per
        block (an observer reads many slot arrays at the same points)."""
        if where is None or where.all():
            return self.rows
        if self._masked is not None and np.array_equal(self._masked[0], where):
            return self._masked[1]
        rows = self.rows[where]
        self._masked = (where.copy(), rows)
        return rows


def _native_halves(remote):
    """(the C loop's ``Mpi``, the Distribution's arrays it points into) for a remote exchange whose halves can run
    in C (:meth:`orchestrator.fmi_master.distributed.Distribution.native_halves`), else None."""
    get = getattr(remote, "native_halves", None)
    d = get() if get is not None else None
    if d is None:
        return None
    m = _Mpi(start=d["start"], wait=d["wait"], request=d["request"], status=d["status"],
             sendbuf=d["sendbuf"].ctypes.data, send_idx=d["send_idx"].ctypes.data, n_send=len(d["send_idx"]),
             recvbuf=d["recvbuf"].ctypes.data, recv_idx=d["recv_idx"].ctypes.data, n_recv=len(d["recv_idx"]),
             local_idx=d["local_idx"].ctypes.data, pending=d["pending"].ctypes.data, error=0)
    return m, d


class CompiledLoop:
    """A wiring and a stepping algorithm's plan compiled into the C loop's arrays (``algo``: a
    :class:`~orchestrator.fmi_master.master.Algorithm` whose :func:`supports` is None). Every array is made group by
    group with vector operations: O(instances + connections), whatever the fleet's size."""

    def __init__(self, algo, observers: Sequence):
        self.lib = library()
        self.algo, self.w = algo, algo.w
        self.observers = list(observers)
        self._pauses = [o for o in self.observers if hasattr(o, "next_point")]
        self._wanting = [o for o in self.observers if hasattr(o, "wants")]
        self.groups = [g for g in self.w.groups if len(self.w.groups[g])]
        #: the instances in the loop's order (its instance index i)
        self.members = [i for g in self.groups for i in self.w.system.members[g]]
        self._compile_instances()
        programs = self._compile_programs()
        self._exchanges, self._keep = self._compile_exchanges(self.w.functions)
        self._remote_error: Optional[BaseException] = None
        self._remote = REMOTE_FN(self._remote_half)
        self._compile_watch()
        self.L = self._loop(programs)
        self._crash = crash.Plan(self._ops, self._op_kind, list(_KIND), _ROLE, self.members, self._fmi3, programs[2])

    def _compile_instances(self) -> None:
        """Each instance's component and the FMI functions of its group's binary, as arrays by instance."""
        w = self.w
        members = w.system.members
        comps = [getattr(i.component, "value", i.component) for i in self.members]
        self._components = np.array(comps or [0], dtype=np.uint64)
        sizes = [len(w.groups[g]) for g in self.groups]
        first = [members[g][0] for g in self.groups]
        table = self.functions
        self._get, self._set, self._step = (table(role) for role in ("get", "set", "step"))
        #: per instance: its functions are FMI 3.0's (called with their own signatures)
        self._fmi3 = np.repeat(np.array([i.FMI_VERSION == 3 for i in first], dtype=np.uint8), sizes)
        #: a Python error left set is checked for after the calls of an FMU that can leave one (PythonFMU's binary)
        self._py_check = np.repeat(np.array([i.lib.pythonfmu for i in first], dtype=np.uint8), sizes)
        self._me = None
        if hasattr(self.algo, "Z"):  # model exchange: the functions and the algorithm's own RK4 arrays
            a = self.algo
            self._me_tables = [table(role) for role in _ME_ROLES]
            self._me = _Me(*[t.ctypes.data for t in self._me_tables],
                           a.Z.ctypes.data, a.Zs.ctypes.data, a.K.ctypes.data, a._tmp.ctypes.data, len(a.Z),
                           a.next_event.ctypes.data, a.pending.ctypes.data, a.clock.ctypes.data)

    def _compile_programs(self) -> list:
        """The plan's three programs as rows of ``Op`` (an op on a group becomes one row per member), with the value
        references and copy pairs they use; returns each program's (first op, number of ops)."""
        w = self.w
        rows, kinds, programs = [], [], []
        vr: list = []
        vr_at: dict = {}
        count = 0

        def vr_offset(group, names):
            """Where the value references of a read or write of ``names`` of a group start in ``vr`` (once per
            group and names: every member passes the same)."""
            key = (group, tuple(names))
            if key not in vr_at:
                model = w.models[group]
                refs = model.vrs(names)
                vr_at[key] = len(vr)
                if model.fmi_version == 3:  # FMI 3.0: the number of value references first (an array's one)
                    vr.append(len(refs))
                vr.extend(refs)
            return vr_at[key]

        plan = self.algo.plan
        for program in (plan.prologue, plan.communicate, plan.step, *getattr(plan, "extra", ())):
            start = count
            for op in program:
                if not op.group:  # one row: the system's (start, finish, stage, combine, clock, events)
                    a = n = 0
                    if op.kind == "stage":
                        a = int(op.segment)
                    elif op.kind == "events":
                        a, n = int(op.segment == "initial"), op.n
                    block = np.array([[_KIND[op.kind], 0, n, a, 0]], dtype=np.int64)
                    rows.append(block)
                    kinds.append((op.kind, np.zeros(1, dtype=np.int64)))
                    count += 1
                    continue
                lay = w.layouts[op.group]
                m = lay.m
                k = np.arange(m, dtype=np.int64)
                who = w.offset[op.group] + k
                a = np.zeros(m, dtype=np.int64)
                b = np.zeros(m, dtype=np.int64)
                n = np.zeros(m, dtype=np.int64)
                if op.kind in ("read", "write"):
                    segment = op.segment if op.kind == "read" else "in"
                    names = lay.vars[segment]
                    if op.kind == "read" and op.n:  # the leading op.n outputs (model exchange's stages)
                        names = names[:op.n]
                    a[:] = vr_offset(op.group, names)
                    b = lay.start[segment] + k * lay.width(segment)
                    n[:] = len(names)
                elif op.kind == "copy":
                    a, n = w.copy_start[who], w.copy_count[who]
                elif op.kind == "time":
                    a[:] = {"1/2": 1, "1": 2}[op.segment]
                elif op.kind in ("states", "derivs"):
                    first, nx = self.algo.offsets[op.group]
                    a = first + k * nx
                    n[:] = nx
                    b[:] = (op.segment == "stage") if op.kind == "states" else int(op.segment)
                kind = _KIND[op.kind]
                if w.models[op.group].fmi_version == 3 and op.kind in _KIND3:  # FMI 3.0's signatures, chosen once
                    kind = _KIND3[op.kind]
                rows.append(np.column_stack([np.full(m, kind, dtype=np.int64), who, n, a, b]))
                kinds.append((op.kind, who))
                count += m
            programs.append((start, count - start))
        self._ops = np.ascontiguousarray(np.concatenate(rows) if rows else np.zeros((1, 5), dtype=np.int64))
        #: per op row: what it does (for the message of a failure)
        self._op_kind = np.concatenate([np.full(len(who), list(_KIND).index(k)) for k, who in kinds]) \
            if kinds else np.zeros(1, dtype=np.int64)
        self._vr = np.array(vr or [0], dtype=np.uint32)
        #: every program's (first op, number of ops): the plan's three, then its extra ones
        self.programs = programs
        self._csrc = np.ascontiguousarray(w.copy_src if len(w.copy_src) else np.zeros(1, dtype=np.int64))
        self._cdst = np.ascontiguousarray(w.copy_dst if len(w.copy_dst) else np.zeros(1, dtype=np.int64))
        return programs

    def _compile_watch(self) -> None:
        """The bus slots any observer reads, in the order the observers give them (each slot once, where first
        named), and each slot's column in a block's rows."""
        watched = [np.asarray(o.watch(), dtype=np.int64).ravel() for o in self.observers if hasattr(o, "watch")]
        if watched:
            every = np.concatenate(watched)
            _, first = np.unique(every, return_index=True)
            self.watched = np.ascontiguousarray(every[np.sort(first)])
        else:
            self.watched = np.zeros(0, dtype=np.int64)
        self.col = np.full(len(self.w.bus), -1, dtype=np.intp)
        self.col[self.watched] = np.arange(len(self.watched))

    def _loop(self, programs) -> _Loop:
        """The C loop's ``Loop``, pointing into the arrays above (kept alive by this object)."""
        L = _Loop()
        L.n_instances = self.w.n_instances
        L.components = self._components.ctypes.data
        L.get_real, L.set_real, L.do_step = (x.ctypes.data for x in (self._get, self._set, self._step))
        L.ops = self._ops.ctypes.data
        for i, (first, count) in enumerate(programs[:3]):
            L.program[i][0], L.program[i][1] = first, count
        L.vr, L.copy_src, L.copy_dst = self._vr.ctypes.data, self._csrc.ctypes.data, self._cdst.ctypes.data
        L.bus, L.bus_len = self.w.bus.ctypes.data, len(self.w.bus)
        L.exchanges = ctypes.cast(self._exchanges, _P) if self._exchanges is not None else None
        L.n_exchanges = len(self.w.functions)
        L.remote = self._remote
        L.py_error = ctypes.cast(ctypes.pythonapi.PyErr_Occurred, _P).value
        L.py_clear = ctypes.cast(ctypes.pythonapi.PyErr_Clear, _P).value
        L.py_check = self._py_check.ctypes.data if len(self._py_check) else None
        L.watched, L.n_watched = self.watched.ctypes.data, len(self.watched)
        L.me = ctypes.cast(ctypes.pointer(self._me), _P) if self._me is not None else None
        L.fmi3 = self._fmi3.ctypes.data if self._fmi3.any() else None
        L.crumb = crash.ADDRESS
        return L

    def _compile_exchanges(self, functions):
        if not functions:
            return None, []
        arr = (_Exchange * len(functions))()
        keep = []
        for e, f in zip(arr, functions):
            width = f.src.shape[1]
            parts = dict(src=np.ascontiguousarray(f.src, dtype=np.int64),
                         dst=np.ascontiguousarray(f.dst, dtype=np.int64),
                         indptr=np.ascontiguousarray(f.indptr, dtype=np.int64),
                         indices=np.ascontiguousarray(f.indices, dtype=np.int64),
                         weights=np.ascontiguousarray(f.weights, dtype=np.float64),
                         W_local=np.zeros(f.src.shape))
            native = _native_halves(f.remote)
            if native is not None:  # the halves run in C, on the Distribution's own buffers
                parts["mpi"], parts["native"] = native
                parts["W_full"] = native[1]["W_full"]
            elif f.remote is not None:
                parts["W_full"] = np.zeros((f.full_rows, width))
            keep.append(parts)
            e.rows, e.width = f.src.shape[0], width
            for k in ("src", "dst", "indptr", "indices", "weights", "W_local"):
                setattr(e, k, parts[k].ctypes.data)
            e.W_full = parts["W_full"].ctypes.data if "W_full" in parts else None
            e.remote = int(f.remote is not None)
            e.mpi = ctypes.cast(ctypes.pointer(parts["mpi"]), _P) if "mpi" in parts else None
        return arr, keep

    def _remote_half(self, e: int, phase: int) -> int:
        """A remote exchange's half, called from the C loop: send this process's weights (0), or fill the whole
        matrix with what the other processes sent (1)."""
        try:
            f, parts = self.w.functions[e], self._keep[e]
            if phase == 0:
                f.remote.start(parts["W_local"])
            else:
                np.copyto(parts["W_full"], f.remote.finish())
            return 0
        except BaseException as exc:  # raised again by run(), once the C loop has returned
            self._remote_error = exc
            return 1

    # ------------------------------------------------------------------ running
    def run(self, steps: int, h: float, start: int = 0) -> int:
        """Step ``steps`` times by h (t = k h), every observer seeing every block; see the module docstring.
        ``start`` > 0 continues a run at rest at point start - 1 (restored from a checkpoint): the first block steps
        from there. A :class:`~orchestrator.fmi_master.observers.Pause` observer's points end blocks."""
        rows = self._rows(steps, h)
        self._watch_stops(steps)
        lookups: Dict[int, tuple] = {}  # the observers' slot look-ups, once for the run (Block)
        self.L.started = int(self.algo.started)
        k0 = start
        collecting = gc.isenabled()
        gc.disable()  # stepping makes no reference cycles: the collector has nothing to do until the run ends
        self._crash.running(h)
        try:
            while k0 <= steps:
                ks, mask = self._block(k0, len(rows), steps)
                k1 = int(ks[-1]) + 1
                mask8 = mask.view(np.uint8)
                done = int(self.lib.cdl_loop_block(ctypes.byref(self.L), k0, k1, h, mask8.ctypes.data,
                                                   rows.ctypes.data))
                self._crash.between()
                stopped = self.L.fail_kind == _STOPPED
                got = ks[:done][mask[:done]]
                if done:
                    block = Block(k0, k0 + done, h, steps, got, rows[:len(got)], self.col, lookups, stopped)
                    for o in self.observers:
                        o.observe_block(block)
                if done < k1 - k0 and not stopped or self.L.fail_kind in (_REMOTE_FAILED, _PY_RAISED):
                    self._raise(h)
                k0 += done
        finally:
            self._crash.stopped()
            self.algo.started = bool(self.L.started)
            if collecting:
                gc.enable()
        return steps

    def _rows(self, steps: int, h: float) -> np.ndarray:
        """The rows a block records into: at most BLOCK_SECONDS of points and BLOCK_BYTES of values."""
        B = max(1, min(int(BLOCK_SECONDS / h + 1e-9), BLOCK_BYTES // (8 * max(1, len(self.watched))), steps + 1))
        return np.empty((B, max(1, len(self.watched))))

    def _block(self, k0: int, B: int, steps: int):
        """The next block's points from k0 (at most B; a Pause observer's point is the last of its block) and
        where the observers want rows (``wants``)."""
        k1 = min(k0 + B, steps + 1)
        for o in self._pauses:
            at = o.next_point(k0, k1)
            if at is not None:
                k1 = at + 1
        ks = np.arange(k0, k1)
        mask = np.zeros(k1 - k0, dtype=bool)
        #: each wanting observer's mask of this block (CVODE's visits read them again)
        self._wants = [o.wants(ks) for o in self._wanting]
        for want in self._wants:
            mask |= want
        return ks, mask

    def _watch_stops(self, steps: int) -> None:
        """The stop request the C loop looks at between points: a StopCheck's flag (and its processes'
        agreement), else none (blocks end where they would)."""
        check = next((o for o in self.observers if getattr(o, "flag", None) is not None), None)
        self.L.steps = steps
        if check is None:
            self.L.stop = None
            return
        self._stop_flag = np.ascontiguousarray(check.flag, dtype=np.int64)
        if self._stop_flag is not check.flag:  # the C loop writes the flag the observer reads
            check.flag = self._stop_flag
        self.L.stop = self._stop_flag.ctypes.data
        self.L.py_signals = ctypes.cast(ctypes.pythonapi.PyErr_CheckSignals, _P).value
        if check.agree is not None:
            agree = check.agree

            def agreed(local: int) -> int:
                try:
                    return int(agree(int(local)))
                except BaseException as exc:  # raised again by run(), once the C loop has returned
                    self._remote_error = exc
                    return -1

            self._agree = AGREE_FN(agreed)
            self.L.agree = self._agree
            self.L.agree_every = check.every
        else:
            self.L.agree = AGREE_FN()

    def _raise(self, h: float) -> None:
        L = self.L
        t = L.fail_k * h
        if L.fail_kind == _NOT_FINITE:
            raise RunAborted(f"{self.w.slot_name(int(L.fail_slot))} is not finite at t={t:g} s", t)
        if L.fail_kind == _PY_RAISED:  # a signal handler raised (ctypes raises its exception first, as a rule)
            raise KeyboardInterrupt
        if L.fail_kind == _REMOTE_FAILED:
            exc, self._remote_error = self._remote_error, None
            if exc is None:  # a half that ran in C: its MPI error code
                f, parts = next((f, p) for f, p in zip(self.w.functions, self._keep) if p.get("mpi") and p["mpi"].error)
                exc = f.remote.error(int(parts["mpi"].error))
                parts["mpi"].error = 0
            raise exc
        inst, status = self._instance(int(L.fail_who)), int(L.fail_status)
        if status >= 3:
            inst.failed[0] = True
        kind = list(_KIND)[int(self._op_kind[L.fail_op])]
        exc = FmuCallError(inst.name, inst.POINTERS[_ROLE.get(kind, "events")], status, inst.log)
        raise RunAborted.of(exc, t) from None

    def functions(self, role: str) -> np.ndarray:
        """Per instance (the loop's order) the address of its FMU's function of a role (``POINTERS``), its group's
        binary's; 0 (NULL) where the FMU has none (the step of model exchange)."""
        first = [self.w.system.members[g][0] for g in self.groups]
        sizes = [len(self.w.groups[g]) for g in self.groups]
        ptrs = [(i.pointer(role) if role in i.POINTERS else None) or 0 for i in first]
        return np.repeat(np.array(ptrs, dtype=np.uint64), sizes) if self.members else np.zeros(1, dtype=np.uint64)

    def _instance(self, i: int):
        """The instance of global index i (the loop's order: group by group)."""
        return self.members[i]
