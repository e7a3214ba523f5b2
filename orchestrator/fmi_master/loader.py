"""Loading FMUs with fmpy: checks, safe extraction, instances with fast bulk get/set.

Knows fmpy (``read_model_description``, ``extract``, ``FMU2Slave``) and nothing about wiring. An FMI 3.0 FMU is
seen element by element (:mod:`orchestrator.fmi_master.arrays`) and instantiated by :mod:`orchestrator.fmi_master.instance3`.
"""
from __future__ import annotations

import atexit
import ctypes
import shutil
import tempfile
import zipfile
from dataclasses import dataclass, field
from functools import lru_cache
from pathlib import Path
from typing import Dict, List, Optional, Sequence

import numpy as np

from .errors import BadInput
from .pythonfmu_compat import EXTRACTED, FATAL, free_instance, keep_library

__all__ = ["FmuLoadError", "FmuCallError", "FmuModel", "Instance", "load_model", "safe_extract"]

_STATUS = ["ok", "warning", "discard", "error", "fatal", "pending"]


class FmuLoadError(BadInput):
    """An FMU file is missing, malformed or not what the scenario needs (a bad input: exit 2)."""


class FmuCallError(RuntimeError):
    """An FMI call failed during a run (exit 1). Carries the instance name and the FMU's log."""

    def __init__(self, instance: str, function: str, status: int, log: Sequence[str] = ()):
        self.instance, self.function, self.status = instance, function, status
        label = _STATUS[status] if 0 <= status < len(_STATUS) else "illegal status"
        # the slave's own message first: PythonFMU's wrapper often reports only "unknown error"
        lines = [" ".join(x.split()) for x in log if x.strip()]
        own = [x for x in lines if not x.startswith("Fatal py exception")]
        pick = (own or lines or [""])[-1]
        detail = f": {pick[:300]}" if pick else ""
        super().__init__(f"{instance}: {function} returned {label}{detail}")


def archive_problem(path: Path, kind: str, member: str) -> Optional[str]:
    """Why ``path`` is not a usable ``kind`` archive (missing, not a zip, no ``member``), or None."""
    if not path.exists():
        return f"no such {kind} file"
    if not zipfile.is_zipfile(path):
        return f"not an {kind} archive (not a zip archive)"
    with zipfile.ZipFile(path) as zf:
        if member not in zf.namelist():
            return f"not an {kind} archive (no {member} in it)"
    return None


def safe_extract(path: Path, dest: Path) -> None:
    """Extract a zip archive only below dest (no absolute paths, drive letters or '..' escapes)."""
    root = dest.resolve()
    with zipfile.ZipFile(path) as zf:
        for info in zf.infolist():
            name = info.filename
            target = (root / name).resolve()
            if "\\" in name or ":" in name or name.startswith("/") or not target.is_relative_to(root):
                raise FmuLoadError(f"{path}: archive member '{name}' would be extracted outside its directory")
        zf.extractall(root)


@dataclass
class FmuModel:
    """One FMU file, read and extracted once; instantiated any number of times."""

    path: Path
    model_description: object
    unzipdir: Path
    vr: Dict[str, int]
    variables: Dict[str, object]
    _tmp: Optional[str] = field(default=None, repr=False)
    #: FMI 3.0: each array element's (array value reference, flat index, size) (orchestrator.fmi_master.arrays)
    elements: Dict[str, tuple] = field(default_factory=dict)
    fmi_version: int = 2

    @property
    def name(self) -> str:
        return self.model_description.modelName

    def require(self, names: Sequence[str], causality: Optional[str] = None) -> None:
        missing = [n for n in names if n not in self.variables]
        if missing:
            raise FmuLoadError(f"{self.path}: FMU '{self.name}' has no variable '{missing[0]}'"
                               + (f" (and {len(missing) - 1} more)" if len(missing) > 1 else ""))
        if causality is not None:
            wrong = [n for n in names if self.variables[n].causality != causality]
            if wrong:
                raise FmuLoadError(f"{self.path}: variable '{wrong[0]}' of '{self.name}' is "
                                   f"{self.variables[wrong[0]].causality}, expected {causality}")

    def vrs(self, names: Sequence[str]) -> List[int]:
        """The value references of an FMI call on ``names`` (FMI 3.0: an array's once for its elements)."""
        if self.fmi_version == 3:
            from .arrays import blocks

            return blocks(self.elements, self.vr, names)
        return [self.vr[n] for n in names]

    def cleanup(self) -> None:
        """Nothing to do before exit: the extraction (and its loaded library) serves the whole
        process and is removed at interpreter exit, after the libraries are unloaded."""

    def _remove(self) -> None:
        if self._tmp:
            shutil.rmtree(self._tmp, ignore_errors=True)
            self._tmp = None


#: content hash -> the model extracted from it: each distinct FMU is extracted (and so loaded) once per
#: process (orchestrator.fmi_master.pythonfmu_compat, workaround 1)
_MODELS: Dict[str, "FmuModel"] = EXTRACTED


def load_model(path: Path, expected_name: Optional[str] = None) -> FmuModel:
    """Read, check and extract an FMI 2.0 or 3.0 co-simulation FMU (once per content per process)."""
    import hashlib

    path = Path(path)
    if path.is_file():
        digest = hashlib.sha256(path.read_bytes()).hexdigest()
        cached = _MODELS.get(digest)
        if cached is not None:
            if expected_name is not None and cached.name != expected_name:
                raise FmuLoadError(f"{path}: FMU is '{cached.name}', expected '{expected_name}'")
            return cached
    model = _load_model(path, expected_name)
    _MODELS[digest] = model
    return model


def _load_model(path: Path, expected_name: Optional[str] = None) -> FmuModel:
    from fmpy import read_model_description

    problem = archive_problem(path, "FMU", "modelDescription.xml")
    if problem:
        raise FmuLoadError(f"{path}: {problem}")
    with zipfile.ZipFile(path) as zf:
        from xml.etree.ElementTree import ParseError, fromstring

        try:
            version = fromstring(zf.read("modelDescription.xml")).get("fmiVersion")
        except ParseError as exc:
            raise FmuLoadError(f"{path}: modelDescription.xml is not well-formed XML ({exc})") from None
    if version not in ("2.0", "3.0"):
        raise FmuLoadError(f"{path}: FMI version {version}; only FMI 2.0 and 3.0 are supported")
    try:
        md = read_model_description(str(path), validate=False)
    except Exception as exc:  # fmpy raises plain Exceptions for unreadable XML
        raise FmuLoadError(f"{path}: unreadable modelDescription.xml: {' '.join(str(exc).split())}") from None
    elements = {}
    if version == "3.0":
        from .arrays import scalar_view

        try:
            md, elements = scalar_view(md)
        except ValueError as exc:
            raise FmuLoadError(f"{path}: {exc}") from None
    if md.coSimulation is None:
        raise FmuLoadError(f"{path}: not a co-simulation FMU (model exchange only)")
    if expected_name is not None and md.modelName != expected_name:
        raise FmuLoadError(f"{path}: FMU is '{md.modelName}', expected '{expected_name}'")
    tmp = tempfile.mkdtemp(prefix=f"cdl_fmu_{md.modelName}_")
    try:
        safe_extract(path, Path(tmp))
    except Exception:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    variables = {v.name: v for v in md.modelVariables}
    return FmuModel(path, md, Path(tmp), {n: v.valueReference for n, v in variables.items()}, variables, tmp,
                    elements, 3 if version == "3.0" else 2)


def _remove_extractions() -> None:
    """Delete the extracted folders at interpreter exit (the libraries in them stay mapped: nothing is
    read from the folders any more)."""
    for model in list(_MODELS.values()):
        model._remove()
    _MODELS.clear()


atexit.register(_remove_extractions)

#: instance name -> its log lines. fmpy's native logger proxy keeps a single Python logger per
#: process, so one logger serves every instance and files each message by the instance name
#: that the FMU passes with it.
_LOGS: Dict[str, List[str]] = {}
#: instance name -> the worst status it logged (error 3, fatal 4)
_ERRORS: Dict[str, int] = {}
_CALLBACKS = None


def _callbacks():
    global _CALLBACKS
    if _CALLBACKS is None:
        from fmpy.fmi1 import calloc, free
        from fmpy.fmi2 import (
            fmi2CallbackAllocateMemoryTYPE,
            fmi2CallbackFreeMemoryTYPE,
            fmi2CallbackFunctions,
            fmi2CallbackLoggerTYPE,
        )

        def logger(env, instance, status, category, message):
            name = instance.decode("utf-8", "replace") if instance else ""
            text = message.decode("utf-8", "replace") if message else ""
            _LOGS.setdefault(name, []).append(text)
            if status >= 3:  # error or fatal, even where the call itself returned OK
                _ERRORS[name] = max(_ERRORS.get(name, 0), int(status))

        cb = fmi2CallbackFunctions()
        cb.logger = fmi2CallbackLoggerTYPE(logger)
        cb.allocateMemory = fmi2CallbackAllocateMemoryTYPE(calloc)
        cb.freeMemory = fmi2CallbackFreeMemoryTYPE(free)
        try:
            from fmpy.logging import addLoggerProxy

            addLoggerProxy(ctypes.byref(cb))
        except Exception:  # pragma: no cover - the proxy only formats varargs
            pass
        _CALLBACKS = (cb, logger)  # keep the C callbacks alive for the process
    return _CALLBACKS[0]


#: per FMU library (its path): the library and the FMI functions fmpy loaded for its first instance
_FUNCTIONS: Dict[str, tuple] = {}


#: the interface types of an FMU instance (fmusim's names): co-simulation, model exchange
INTERFACES = ("cs", "me")


@lru_cache(maxsize=None)
def _slave_class(interface: str = "cs"):
    """fmpy's FMU2Slave (``"cs"``) or FMU2Model (``"me"``), loading a library's FMI functions once per process
    rather than once per instance.

    fmpy's ``_loadFunctions`` inspects the signature of every FMI method of the instance to set each function's
    argument types. Every instance of a model loads the same library, whose functions are stateless pointers, so
    the later instances take the first one's."""
    from fmpy.fmi2 import FMU2Model, FMU2Slave

    base = FMU2Model if interface == "me" else FMU2Slave

    class FMU2SharedFunctions(base):  # fmpy picks the FMI version by this prefix
        def _loadFunctions(self) -> None:
            key = (self.dll._name, interface)
            first = _FUNCTIONS.get(key)
            if first is None:
                super()._loadFunctions()
                _FUNCTIONS[key] = (self.dll, dict(self._functions))
            else:
                self.dll, functions = first
                self._functions.update(functions)

    return FMU2SharedFunctions


class Instance:
    """One FMU instance: the FMI lifecycle with status checks, and bulk get/set on
    preallocated ctypes buffers that share memory with NumPy rows (no per-step allocation). An FMI 3.0 FMU's
    instance is an :class:`orchestrator.fmi_master.instance3.Instance3`, with the same methods."""

    def __new__(cls, model: FmuModel, name: str, interface: str = "cs"):
        if cls is Instance and model.fmi_version == 3:
            from .instance3 import Instance3

            return super().__new__(Instance3)
        return super().__new__(cls)

    def __init__(self, model: FmuModel, name: str, interface: str = "cs"):
        self.model, self.name, self.interface = model, name, interface
        self.log: List[str] = []
        _LOGS[name] = self.log
        _ERRORS.pop(name, None)
        md = model.model_description
        kind = md.modelExchange if interface == "me" else md.coSimulation
        self.fmu = self._fmpy_class(interface)(guid=md.guid, unzipDirectory=str(model.unzipdir),
                                               modelIdentifier=kind.modelIdentifier, instanceName=name)
        keep_library(self.fmu.dll)
        self._load_functions()
        #: model exchange: the number of continuous states
        self.nx = len(md.derivatives) if interface == "me" else 0
        self.component = None
        self.state = "loaded"
        self.failed = [False]  # set when a call returned error/fatal: then only fmi2FreeInstance is allowed

    #: the FMI version of the C functions behind :meth:`pointer` (the compiled loop calls each version's way)
    FMI_VERSION = 2
    #: what the compiled loop calls, by role, and the FMI functions that are
    POINTERS = {"get": "fmi2GetReal", "set": "fmi2SetReal", "step": "fmi2DoStep", "time": "fmi2SetTime",
                "states": "fmi2SetContinuousStates", "derivs": "fmi2GetDerivatives",
                "completed": "fmi2CompletedIntegratorStep", "enter_event": "fmi2EnterEventMode",
                "events": "fmi2NewDiscreteStates", "enter_cont": "fmi2EnterContinuousTimeMode",
                "get_states": "fmi2GetContinuousStates"}

    @staticmethod
    def _fmpy_class(interface: str):
        """fmpy's class for an instance of this interface."""
        return _slave_class(interface)

    def _load_functions(self) -> None:
        """The fast path's FMI functions (fmpy loaded them)."""
        f = self.fmu._functions
        self._get, self._set = f["fmi2GetReal"], f["fmi2SetReal"]
        self._step = f.get("fmi2DoStep")

    def _functions(self) -> dict:
        """The FMU's FMI functions by name (ctypes functions): as fmpy loaded them."""
        return self.fmu._functions

    def pointer(self, role: str):
        """The FMI function of a role (:data:`POINTERS`) as a C function pointer (None: the FMU has none)."""
        f = self._functions().get(self.POINTERS[role])
        return None if f is None else ctypes.cast(f, ctypes.c_void_p).value

    # ----------------------------------------------------------- lifecycle
    def _wrap(self, function: str, call, *args):
        """Call an FMI function; fail on an error status, and on an error the FMU only logged
        (PythonFMU slaves cannot return an error status from every function)."""
        from fmpy.fmi1 import FMICallException

        try:
            result = call(*args)
            logged = _ERRORS.get(self.name, 0)
            if logged >= 3:
                self.failed[0] = True
                raise FmuCallError(self.name, function, logged, self.log)
            return result
        except FMICallException as exc:
            if exc.status >= 3:
                self.failed[0] = True
            raise FmuCallError(self.name, function, exc.status, self.log) from None
        except SystemError:  # a Python error left set (orchestrator.fmi_master.pythonfmu_compat, workaround 4)
            self.failed[0] = True
            raise FmuCallError(self.name, function, FATAL, self.log) from None

    #: the lifecycle's FMI functions, for messages
    INSTANTIATE, EXIT_INIT = "fmi2Instantiate", "fmi2ExitInitializationMode"

    def instantiate(self) -> None:
        try:
            self._instantiate()
        except Exception:
            raise FmuCallError(self.name, self.INSTANTIATE, 4, self.log) from None
        self.component = self.fmu.component
        self.state = "instantiated"

    def _instantiate(self) -> None:
        self.fmu.instantiate(callbacks=_callbacks(), loggingOn=True)

    def setup(self, start_time: float = 0.0) -> None:
        self._enter_initialization(start_time)
        self.state = "initializing"

    def _enter_initialization(self, start_time: float) -> None:
        self._wrap("fmi2SetupExperiment", self.fmu.setupExperiment, None, start_time)
        self._wrap("fmi2EnterInitializationMode", self.fmu.enterInitializationMode)

    def exit_init(self) -> None:
        self._wrap(self.EXIT_INIT, self.fmu.exitInitializationMode)
        self.state = "running"

    #: the setters by kind: the FMI function (for messages) and fmpy's method
    SETTERS = {"real": ("fmi2SetReal", "setReal"), "integer": ("fmi2SetInteger", "setInteger"),
               "string": ("fmi2SetString", "setString")}

    def _set_named(self, kind: str, values: dict, convert) -> None:
        if values:
            names = list(values)
            fname, method = self.SETTERS[kind]
            self._wrap(fname, getattr(self.fmu, method), self.model.vrs(names), [convert(values[n]) for n in names])

    def set_values(self, values: Dict[str, float]) -> None:
        """Set Real values by name (parameters in initialization mode)."""
        self._set_named("real", values, float)

    def set_integers(self, values: Dict[str, int]) -> None:
        self._set_named("integer", values, int)

    def set_strings(self, values: Dict[str, str]) -> None:
        self._set_named("string", values, str)

    def get_values(self, names: Sequence[str]) -> np.ndarray:
        return np.array(self._wrap("fmi2GetReal", self.fmu.getReal, self.model.vrs(names)))

    def terminate_and_free(self) -> None:
        """Terminate (if running) and free; safe on every exit path, never raises."""
        if self.component is None:
            return
        try:
            if self.state in ("running", "initializing") and not self.failed[0]:
                self.fmu.fmi2Terminate(self.component)
        except Exception:
            pass
        try:
            free_instance(self.fmu, self.component)  # never dlclose (pythonfmu_compat, workaround 2)
        except Exception:
            pass
        self.component = None
        self.state = "freed"

    # ----------------------------------------------------------- fast path
    def reader(self, names: Sequence[str], out: np.ndarray):
        """A callable that fmi2GetReal's ``names`` straight into the contiguous float64 array ``out``."""
        return self._bulk(self._get, "fmi2GetReal", names, out)

    def writer(self, names: Sequence[str], src: np.ndarray):
        """A callable that fmi2SetReal's ``names`` from the contiguous float64 array ``src``."""
        return self._bulk(self._set, "fmi2SetReal", names, src)

    def _bulk(self, func, fname, names, buf):
        if self.component is None:
            raise RuntimeError(f"{self.name}: bulk accessors need an instantiated FMU")
        if not (buf.dtype == np.float64 and buf.flags.c_contiguous and buf.size == len(names)):
            raise ValueError("bulk buffers must be contiguous float64 of the right size")
        n = len(names)
        vr = (ctypes.c_uint * n)(*self.model.vrs(names))
        ptr = buf.ctypes.data_as(ctypes.POINTER(ctypes.c_double))
        comp = self.component
        name, log, failed = self.name, self.log, self.failed

        def call():
            try:  # a Python error left set is fatal (pythonfmu_compat, workaround 4)
                status = func(comp, vr, n, ptr)
            except SystemError:
                status = FATAL
            if status > 1:
                failed[0] = status >= 3
                raise FmuCallError(name, fname, int(status), log)

        call.keep = (vr, buf)  # keep the buffers alive with the closure
        return call

    # ----------------------------------------------------------- model exchange
    def _checked(self, fname: str, status) -> None:
        if status > 1:  # discard, error, fatal
            self.failed[0] = status >= 3
            raise FmuCallError(self.name, fname, int(status), self.log)

    def _fn(self, role: str):
        """The FMI function of a role (:data:`POINTERS`), a ctypes function."""
        return self._functions()[self.POINTERS[role]]

    def timer(self):
        """A callable doing fmi2SetTime(t) with the status checked."""
        func, comp, check, fname = self._fn("time"), self.component, self._checked, self.POINTERS["time"]

        def set_time(t: float):
            check(fname, func(comp, t))

        return set_time

    def states_setter(self, src: np.ndarray):
        """A callable doing fmi2SetContinuousStates from ``src`` (a contiguous float64 view of nx values)."""
        return self._vector("states", src)

    def states_getter(self, out: np.ndarray):
        """A callable doing fmi2GetContinuousStates into ``out``."""
        return self._vector("get_states", out)

    def derivatives_reader(self, out: np.ndarray):
        """A callable doing fmi2GetDerivatives into ``out``."""
        return self._vector("derivs", out)

    def _vector(self, role: str, buf: np.ndarray):
        if not (buf.dtype == np.float64 and buf.flags.c_contiguous and buf.size == self.nx):
            raise ValueError("state buffers must be contiguous float64 of nx values")
        func, comp, check, n, fname = self._fn(role), self.component, self._checked, self.nx, self.POINTERS[role]
        ptr = buf.ctypes.data_as(ctypes.POINTER(ctypes.c_double))

        def call():
            check(fname, func(comp, ptr, n))

        call.keep = buf
        return call

    def completer(self):
        """A callable doing fmi2CompletedIntegratorStep; returns whether the FMU asks for an event (a step
        event)."""
        from fmpy.fmi2 import fmi2Boolean, fmi2True

        func, comp, check = self.fmu._functions["fmi2CompletedIntegratorStep"], self.component, self._checked
        enter, terminate = fmi2Boolean(), fmi2Boolean()

        def completed() -> bool:
            check("fmi2CompletedIntegratorStep", func(comp, fmi2True, ctypes.byref(enter), ctypes.byref(terminate)))
            if terminate.value:  # as the compiled loop: the run ends there
                check("fmi2CompletedIntegratorStep (terminateSimulation)", 2)
            return bool(enter.value)

        return completed

    def event_handler(self):
        """A callable that handles an event at the time set: fmi2EnterEventMode (unless ``initial``: an instance
        leaves initialization in event mode), fmi2NewDiscreteStates until no new discrete states are needed,
        fmi2EnterContinuousTimeMode; returns the next time event (inf: none)."""
        from fmpy.fmi2 import fmi2EventInfo

        f, comp, check = self.fmu._functions, self.component, self._checked
        enter, new, cont = f["fmi2EnterEventMode"], f["fmi2NewDiscreteStates"], f["fmi2EnterContinuousTimeMode"]
        info = fmi2EventInfo()

        def event(initial: bool = False) -> float:
            if not initial:
                check("fmi2EnterEventMode", enter(comp))
            info.newDiscreteStatesNeeded = 1
            while info.newDiscreteStatesNeeded:
                check("fmi2NewDiscreteStates", new(comp, ctypes.byref(info)))
                if info.terminateSimulation:
                    raise FmuCallError(self.name, "fmi2NewDiscreteStates (terminateSimulation)", 2, self.log)
            check("fmi2EnterContinuousTimeMode", cont(comp))
            return info.nextEventTime if info.nextEventTimeDefined else float("inf")

        return event

    def stepper(self):
        """A callable doing fmi2DoStep(t, h) with the status checked."""
        if self.component is None:
            raise RuntimeError(f"{self.name}: a stepper needs an instantiated FMU")
        func, comp, name, log, failed = self._step, self.component, self.name, self.log, self.failed

        def step(t: float, h: float):
            try:  # a Python error left set is fatal (pythonfmu_compat, workaround 4)
                status = func(comp, t, h, 1)
            except SystemError:
                status = FATAL
            if status > 1:  # discard, error, fatal
                failed[0] = status >= 3
                raise FmuCallError(name, "fmi2DoStep", int(status), log)

        return step
