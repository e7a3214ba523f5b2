"""A crash inside an FMU named in one line: the breadcrumb the master leaves before each FMI call, and the names the
signal handler (``crash.c``, compiled into the compiled loop's library) reads.

A segmentation fault, bus error, abort, floating-point trap or illegal instruction inside an FMU the master called
prints, on stderr::

    cdl-cosim: error: the FMU crashed (SIGSEGV, segmentation fault) in fmi2DoStep of plant_7 (/p/Plant.fmu) at t=0.05 s

and the process ends by that signal (its default action restored and the signal raised again: the exit status says
it, a core is dumped where the system dumps one). :func:`install` puts the handler in place, once per process, before
the master makes instances (:class:`~orchestrator.fmi_master.execution.Execution`); where the library cannot be
built (no C compiler) it enables Python's :mod:`faulthandler` instead, whose traceback shows the master's Python
frames but not the instance.

The breadcrumb (``crash.h``'s ``CdlCrumb``) lives here, in memory the C side is given the address of: the compiled
loop stores its op and point in it before each call (:class:`Plan`: which instance and FMI function each op is,
made once when its plan is compiled); the calls the Python side makes (set-up, FMU states, the interpreted loop) store
one code (:func:`site`) before the call and 0 after it. The names of instances, FMU files and FMI functions are
copied into C memory when they are made (:func:`instance`), never in the handler.
"""
from __future__ import annotations

import ctypes
import faulthandler
import sys
from typing import Dict, List, Sequence, Tuple

__all__ = ["PREFIX", "FUNCTIONS", "CALL", "STEP", "ADDRESS", "install", "installed", "instance", "site",
           "function", "active", "Plan", "setting_up", "run_step", "line"]

#: how the line begins (the application names itself: ``orchestrator`` sets ``cdl-cosim: error: ``)
PREFIX = "error: "
#: the FMI functions the handler can name (crash.h's CDL_CRASH_FUNCTIONS)
FUNCTIONS = 128

# the breadcrumb, crash.h's CdlCrumb: call, k, h, op, plan, event_who, event_fn (8 bytes each); a memoryview holds
# the buffer, so its address never changes
_CRUMB = bytearray(8 * 7)
#: the breadcrumb as int64: [0] the Python side's call under way (:func:`site`; 0: none), [1] the point k
CALL = memoryview(_CRUMB).cast("q")
#: the breadcrumb as float64: [2] the communication step h (t = k h)
STEP = memoryview(_CRUMB).cast("d")
#: the breadcrumb's address, for the C side
ADDRESS = ctypes.addressof(ctypes.c_char.from_buffer(_CRUMB))
_K, _H, _OP, _PLAN = 1, 2, 3, 4

_lib = None  # the library once installed
_attempted = False
_ids = 0  # instance ids given
_files: Dict[str, int] = {}
_functions: Dict[str, int] = {}
#: FMI function name -> its index + 1: a call's code is ``instance id * FUNCTIONS + CODES[name]`` (:func:`site`)
CODES: Dict[str, int] = {}
_pending: List[Tuple[str, tuple]] = []  # names made before the handler was installed, copied when it is


def _tell(kind: str, *args) -> None:
    if _lib is not None:
        getattr(_lib, f"cdl_crash_{kind}")(*args)
    else:
        _pending.append((kind, args))


def install(lib) -> bool:
    """The handler in place for this process (once; again it only puts the handler back where another replaced it,
    and gives the calling thread its alternate stack), over the compiled loop's library ``lib``; where ``lib`` is None
    (no C compiler) or the platform has no signals (Windows), Python's faulthandler. True when the handler is ours."""
    global _lib, _attempted
    if lib is not None and _lib is None and not hasattr(lib, "cdl_crash_install"):
        lib = None  # a library without the handler (built by another version): faulthandler's report then
    if lib is not None and _lib is None:
        f = lib.cdl_crash_install
        f.restype, f.argtypes = ctypes.c_int64, [ctypes.c_void_p, ctypes.c_char_p]
        for kind, argtypes in (("name", [ctypes.c_int64, ctypes.c_char_p, ctypes.c_int64]),
                               ("file", [ctypes.c_int64, ctypes.c_char_p]),
                               ("function", [ctypes.c_int64, ctypes.c_char_p])):
            g = getattr(lib, f"cdl_crash_{kind}")
            g.restype, g.argtypes = ctypes.c_int64, argtypes
        lib.cdl_crash_line.restype = ctypes.c_int64
        lib.cdl_crash_line.argtypes = [ctypes.c_int64, ctypes.c_char_p, ctypes.c_int64]
        lib.cdl_crash_installed.restype = ctypes.c_int64
        lib.cdl_crash_installed.argtypes = [ctypes.c_int64]
    ours = lib is not None and lib.cdl_crash_install(ADDRESS, PREFIX.encode("utf-8", "replace")) == 1
    if ours and _lib is None:
        _lib = lib
        for kind, args in _pending:
            _tell(kind, *args)
        _pending.clear()
    if not ours and _lib is None and not _attempted and not faulthandler.is_enabled():
        try:  # the fallback: Python's own report of a fatal signal (the Python frames, not the instance)
            faulthandler.enable(file=sys.__stderr__, all_threads=False)
        except Exception:  # no usable stderr (pythonw): nothing to report to
            pass
    _attempted = True
    return _lib is not None


def installed() -> bool:
    """Whether a crash inside an FMU is named (the handler of crash.c is installed)."""
    return _lib is not None


def active(sig: int) -> bool:
    """Whether the handler of signal ``sig`` is ours now (another may have been installed in front of it)."""
    return _lib is not None and _lib.cdl_crash_installed(sig) == 1


def function(name: str) -> int:
    """The index of an FMI function's name (given to the C side once)."""
    i = _functions.get(name)
    if i is None:
        if len(_functions) >= FUNCTIONS:  # (the master names the 61 of library.py's tables)
            raise ValueError(f"more than {FUNCTIONS} FMI functions to name: raise CDL_CRASH_FUNCTIONS (crash.h)")
        i = _functions[name] = len(_functions)
        CODES[name] = i + 1
        _tell("function", i, name.encode("utf-8", "replace"))
    return i



def instance(name: str, path) -> int:
    """A new instance's id, its name and FMU file given to the C side (before any of its calls). One call per
    instance, whatever the fleet (its file's index looked up, not recomputed)."""
    global _ids
    i = _ids
    _ids += 1
    path = str(path)
    f = _files.get(path)
    if f is None:
        f = _files[path] = len(_files)
        _tell("file", f, path.encode("utf-8", "replace"))
    if _lib is not None:
        _lib.cdl_crash_name(i, name.encode("utf-8", "replace"), f)
    else:
        _pending.append(("name", (i, name.encode("utf-8", "replace"), f)))
    return i


def site(instance_id: int, fn: str) -> int:
    """The breadcrumb's code of a call of FMI function ``fn`` on an instance: what a caller stores in ``CALL[0]``
    before the call (and 0 after it)."""
    return instance_id * FUNCTIONS + function(fn) + 1


def line(sig: int) -> str:
    """The line the handler would print for signal ``sig`` now ('' when it would print none, or is not installed)."""
    if _lib is None:
        return ""
    buf = ctypes.create_string_buffer(4096)
    n = _lib.cdl_crash_line(sig, buf, len(buf))
    return buf.raw[:n].decode("utf-8", "replace")


class _CPlan(ctypes.Structure):
    _fields_ = [("ops", ctypes.c_void_p), ("op_size", ctypes.c_int64), ("n_ops", ctypes.c_int64),
                ("site", ctypes.c_void_p), ("step_first", ctypes.c_int64), ("step_n", ctypes.c_int64),
                ("ids", ctypes.c_void_p), ("n_ids", ctypes.c_int64), ("fmi3", ctypes.c_void_p),
                ("event_fn", (ctypes.c_int64 * 3) * 2)]


class Plan:
    """A compiled loop's calls as the handler names them (crash.h's ``CdlCrashPlan``), made once with its plan:
    ``ops`` the loop's rows (kind, who, ...), ``kind`` each row's action as an index into ``actions`` (their names:
    ``read``, ``step``, ...), ``roles`` action -> the role of the FMI function it calls (the instances' ``POINTERS``),
    ``members`` the loop's instances in its order, ``fmi3`` per instance whether its functions are FMI 3.0's,
    ``step`` (first row, rows) of the step program. Vector operations over the rows: O(rows + instances)."""

    #: an event's calls, by their roles in ``POINTERS``
    EVENT_ROLES = ("enter_event", "events", "enter_cont")

    def __init__(self, ops, kind, actions: Sequence[str], roles: Dict[str, str], members: Sequence, fmi3,
                 step: Tuple[int, int]):
        import numpy as np  # here: importing the application (its PREFIX) costs no NumPy

        classes = {type(m): m for m in members[:1]}
        ids = np.zeros(max(1, len(members)), dtype=np.int64)
        for k, m in enumerate(members):
            ids[k] = m.cid
            if type(m) not in classes:
                classes[type(m)] = m
        pointers = {m.FMI_VERSION: m.POINTERS for m in classes.values()}
        self.ids = ids
        self.fmi3 = np.zeros(len(ids), dtype=np.uint8)
        self.fmi3[:len(fmi3)] = fmi3
        table = np.full((len(actions), 2), -1, dtype=np.int64)  # action, FMI 3.0 -> the index of its function
        for a, name in enumerate(actions):
            for version, p in pointers.items():
                if name in roles and name != "events" and p.get(roles[name]):
                    table[a, int(version == 3)] = function(p[roles[name]])
        kind = np.asarray(kind, dtype=np.int64)
        who = np.asarray(ops[:len(kind), 1], dtype=np.int64)
        fn = table[kind, self.fmi3[who]]
        site = np.where(fn >= 0, self.ids[who] * FUNCTIONS + fn + 1, 0)
        if "events" in actions:
            site[kind == list(actions).index("events")] = -1
        self.site = np.ascontiguousarray(site if len(site) else np.zeros(1), dtype=np.int64)
        self.c = _CPlan(ops=ops.ctypes.data, op_size=ops.strides[0], n_ops=len(kind), site=self.site.ctypes.data,
                        step_first=step[0], step_n=step[1], ids=self.ids.ctypes.data, n_ids=len(members),
                        fmi3=self.fmi3.ctypes.data)
        for version, p in pointers.items():
            for j, role in enumerate(self.EVENT_ROLES):
                if p.get(role):
                    self.c.event_fn[int(version == 3)][j] = function(p[role])
        self._ops = ops  # the rows the plan points into

    def running(self, h: float) -> None:
        """This plan's loop runs with step h: the handler names its ops."""
        STEP[_H] = h
        CALL[_OP] = 0
        CALL[_PLAN] = ctypes.addressof(self.c)

    @staticmethod
    def between() -> None:
        """Back in the master between two blocks: no op is under way."""
        CALL[_OP] = 0

    @staticmethod
    def stopped() -> None:
        """The loop returned for good."""
        CALL[_OP] = 0
        CALL[_PLAN] = 0


def setting_up() -> None:
    """Instances are made and set up: their calls' time is the start, 0."""
    CALL[_K] = 0
    STEP[_H] = 0.0


def run_step(h: float) -> None:
    """A run of the interpreted loop starts with communication step h (its point is stored as it goes, ``CALL[1]``)."""
    STEP[_H] = h
