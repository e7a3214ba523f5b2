"""FMU instances: the FMI life cycle, status checks, and bulk get and set on preallocated buffers.

An instance is one ``fmi2Instantiate`` (``fmi3Instantiate...``) on its FMU's :class:`~orchestrator.fmi_master.library.
Library`, loaded once per process, and one component pointer: no per-instance wrapper of the FMI functions, so a
fleet of thousands costs what the FMUs themselves cost. :func:`instance` is the factory; :class:`Instance2` (FMI
2.0) and :class:`Instance3` (FMI 3.0) stand side by side over :class:`Instance`, which holds what the two versions
share. An FMI 3.0 FMU is seen element by element (:mod:`orchestrator.fmi_master.arrays`), so names are the same
for both versions; a call passes the arrays' value references with nValues the number of names.

Every call's status is checked: above warning, or an error the FMU only logged (PythonFMU slaves cannot return
an error status from every function), it is an :class:`~orchestrator.fmi_master.errors.FmuCallError`, and after
an error or fatal status only freeing is allowed. Every call stores its breadcrumb before it and clears it after
(:mod:`orchestrator.fmi_master.crash`), so that a crash inside the FMU names the instance, the function and the
time.
"""
from __future__ import annotations

import ctypes
from ctypes import POINTER, byref, c_bool, c_char, c_char_p, c_double, c_int, c_size_t, c_uint, c_uint32, c_void_p
from typing import Dict, List, Sequence

import numpy as np

from . import crash
from .errors import FATAL, FmuCallError
from .library import FMI2, FMI3

__all__ = ["Instance", "Instance2", "Instance3", "instance", "INTERFACES"]

#: the interface types of an FMU instance (fmusim's names): co-simulation, model exchange
INTERFACES = ("cs", "me")
_D = POINTER(c_double)

#: instance name -> its log lines. FMI 2.0's logger is one callback for every instance (the FMU passes the
#: instance's name); FMI 3.0's gets the instance's environment, which is its index in _NAMES3.
_LOGS: Dict[str, List[str]] = {}
#: instance name -> the worst status it logged (error 3, fatal 4)
_ERRORS: Dict[str, int] = {}
_NAMES3: List[str] = []
_CALLBACKS = {}
#: the breadcrumb: CALL[0] holds the code of the call under way (crash.site), 0 between calls
_CRUMB = crash.CALL
#: every FMI function the master calls has its code (crash.CODES) before any instance exists
for _name in (*FMI2, *FMI3):
    crash.function(_name)
_CODES, _F = crash.CODES, crash.FUNCTIONS


def _record(name: str, status: int, text: str) -> None:
    _LOGS.setdefault(name, []).append(text)
    if status >= 3:  # error or fatal, even where the call itself returned OK
        _ERRORS[name] = max(_ERRORS.get(name, 0), int(status))


def _callbacks2():
    """The FMI 2.0 callbacks every instance shares (fmpy's logger proxy formats the variadic message)."""
    if "fmi2" not in _CALLBACKS:
        from fmpy import calloc, free
        from fmpy.fmi2 import (
            fmi2CallbackAllocateMemoryTYPE,
            fmi2CallbackFreeMemoryTYPE,
            fmi2CallbackFunctions,
            fmi2CallbackLoggerTYPE,
        )

        def logger(env, instance, status, category, message):
            _record(instance.decode("utf-8", "replace") if instance else "", status,
                    message.decode("utf-8", "replace") if message else "")

        cb = fmi2CallbackFunctions()
        cb.logger = fmi2CallbackLoggerTYPE(logger)
        cb.allocateMemory = fmi2CallbackAllocateMemoryTYPE(calloc)
        cb.freeMemory = fmi2CallbackFreeMemoryTYPE(free)
        try:
            from fmpy.logging import addLoggerProxy

            addLoggerProxy(byref(cb))
        except Exception:  # pragma: no cover - the proxy only formats varargs
            pass
        _CALLBACKS["fmi2"] = (cb, logger)  # kept alive for the process
    return _CALLBACKS["fmi2"][0]


def _log_message3():
    """The FMI 3.0 logMessage callback every instance shares (its environment: the instance's index)."""
    if "fmi3" not in _CALLBACKS:
        from fmpy.fmi3 import fmi3LogMessageCallback

        def message(env, status, category, text):
            _record(_NAMES3[env or 0] if _NAMES3 else "", status, text.decode("utf-8", "replace") if text else "")

        _CALLBACKS["fmi3"] = fmi3LogMessageCallback(message)
    return _CALLBACKS["fmi3"]


class Instance:
    """One FMU instance: the life cycle with status checks, and bulk accessors on preallocated buffers that share
    memory with NumPy (no per-step allocation). What FMI 2.0 and 3.0 share; see :class:`Instance2`,
    :class:`Instance3`."""

    __slots__ = ("model", "name", "interface", "lib", "component", "state", "failed", "log", "nx", "env", "cid")

    #: the FMI version of the functions behind :meth:`pointer` (the compiled loop calls each version's way)
    FMI_VERSION = 0
    #: what the compiled loop calls, by role, and the FMI functions that are
    POINTERS: Dict[str, str] = {}
    #: the life cycle's FMI functions, for messages
    INSTANTIATE = EXIT_INIT = TERMINATE = FREE = ""
    #: the function that instantiates, by interface
    INSTANTIATES: Dict[str, str] = {}
    #: set_values, set_integers, set_strings: the FMI function of each kind
    SETTERS: Dict[str, str] = {}

    def __init__(self, model, name: str, interface: str = "cs"):
        self.model, self.name, self.interface = model, name, interface
        self.lib = model.library(interface)
        self.log: List[str] = []
        _LOGS[name] = self.log
        _ERRORS.pop(name, None)
        self.nx = model.nx if interface == "me" else 0  # model exchange: the number of continuous states
        self.component = None
        self.state = "loaded"
        self.failed = [False]  # set when a call returned error/fatal: then only freeing is allowed
        self.env = 0
        #: the instance's id for the crash handler (its name and FMU file, given to it now)
        self.cid = crash.instance(name, model.path)

    # ----------------------------------------------------------- calls
    def _fail(self, function: str, status: int):
        if status >= 3:
            self.failed[0] = True
        raise FmuCallError(self.name, function, int(status), self.log)

    def _site(self, function: str) -> int:
        """The breadcrumb's code of a call of ``function`` on this instance (:func:`crash.site`)."""
        return self.cid * _F + _CODES[function]

    def _call(self, function: str, *args) -> int:
        """Call an FMI function by name; fail on a status above warning, and on an error the FMU only logged."""
        f = self.lib[function]
        _CRUMB[0] = self.cid * _F + _CODES[function]  # (no call: set-up makes a few per instance)
        try:
            status = f(*args)
        except SystemError:  # a Python error left set (pythonfmu_compat, workaround 4)
            status = FATAL
        finally:
            _CRUMB[0] = 0
        if status is not None and status > 1:
            self._fail(function, status)
        logged = _ERRORS.get(self.name, 0)
        if logged >= 3:
            self._fail(function, logged)
        return status

    def pointer(self, role: str):
        """The FMI function of a role (:data:`POINTERS`) as a C address (None: the FMU has none)."""
        return self.lib.address(self.POINTERS[role])

    # ----------------------------------------------------------- life cycle
    def instantiate(self) -> None:
        _CRUMB[0] = self.cid * _F + _CODES[self.INSTANTIATES[self.interface]]
        try:
            comp = self._instantiate()
        except Exception:
            comp = None
        finally:
            _CRUMB[0] = 0
        if not comp:
            raise FmuCallError(self.name, self.INSTANTIATE, FATAL, self.log)
        self.component = comp
        self.state = "instantiated"

    def _instantiate(self):
        raise NotImplementedError

    def setup(self, start_time: float = 0.0) -> None:
        self._enter_initialization(start_time)
        self.state = "initializing"

    def _enter_initialization(self, start_time: float) -> None:
        raise NotImplementedError

    def exit_init(self) -> None:
        self._call(self.EXIT_INIT, self.component)
        self.state = "running"

    def terminate_and_free(self) -> None:
        """Terminate (if running) and free; safe on every exit path, never raises. The library stays loaded
        (pythonfmu_compat, workaround 2)."""
        if self.component is None:
            return
        try:
            if self.state in ("running", "initializing") and not self.failed[0]:
                _CRUMB[0] = self.cid * _F + _CODES[self.TERMINATE]
                self.lib[self.TERMINATE](self.component)
        except Exception:
            pass
        try:
            _CRUMB[0] = self.cid * _F + _CODES[self.FREE]
            self.lib[self.FREE](self.component)
        except Exception:
            pass
        _CRUMB[0] = 0
        self.component = None
        self.state = "freed"

    # ----------------------------------------------------------- values by name
    def _set_named(self, kind: str, values: dict, convert) -> None:
        if values:
            names = list(values)
            self.set_block(kind, self.model.vrs(names), [convert(values[n]) for n in names], len(names))

    def set_values(self, values: Dict[str, float]) -> None:
        """Set Real values by name (parameters and inputs in initialization mode)."""
        self._set_named("real", values, float)

    def set_integers(self, values: Dict[str, int]) -> None:
        self._set_named("integer", values, int)

    def set_strings(self, values: Dict[str, str]) -> None:
        self._set_named("string", values, str)

    def set_block(self, kind: str, vrs, values, n: int) -> None:
        """Set ``n`` values of a kind (``real``, ``integer``, ``string``) at the value references ``vrs`` (a
        ctypes array or a list; FMI 3.0: an array's once for its elements); ``values`` a list or a ctypes
        pointer to them."""
        raise NotImplementedError

    def get_values(self, names: Sequence[str]) -> np.ndarray:
        """Real values by name, read now."""
        out = np.zeros(len(names))
        self.reader(names, out)()
        return out

    def do_step(self, t: float, h: float) -> None:
        """One co-simulation step from t over h, checked (as :meth:`stepper`'s callable)."""
        self.stepper()(t, h)

    # ----------------------------------------------------------- fast path
    def _bulk_args(self, names: Sequence[str], buf: np.ndarray):
        if self.component is None:
            raise RuntimeError(f"{self.name}: bulk accessors need an instantiated FMU")
        if not (buf.dtype == np.float64 and buf.flags.c_contiguous and buf.size == len(names)):
            raise ValueError("bulk buffers must be contiguous float64 of the right size")
        return self.model.vrs(names), buf.ctypes.data_as(_D)

    def reader(self, names: Sequence[str], out: np.ndarray):
        """A callable that reads the Real values ``names`` straight into the contiguous float64 array ``out``."""
        return self._bulk(self.POINTERS["get"], names, out)

    def writer(self, names: Sequence[str], src: np.ndarray):
        """A callable that writes the Real values ``names`` from the contiguous float64 array ``src``."""
        return self._bulk(self.POINTERS["set"], names, src)

    def _bulk(self, fname: str, names, buf):
        raise NotImplementedError

    def _checked(self, fname: str, status) -> None:
        if status > 1:  # discard, error, fatal
            self._fail(fname, status)

    def _fn(self, role: str):
        """The FMI function of a role (:data:`POINTERS`), a ctypes function."""
        return self.lib[self.POINTERS[role]]

    def timer(self):
        """A callable setting the time t (fmi2SetTime, fmi3SetTime) with the status checked."""
        func, comp, check, fname = self._fn("time"), self.component, self._checked, self.POINTERS["time"]
        crumb, here = _CRUMB, self._site(fname)

        def set_time(t: float):
            crumb[0] = here
            status = func(comp, t)
            crumb[0] = 0
            check(fname, status)

        return set_time

    def states_setter(self, src: np.ndarray):
        """A callable setting the continuous states from ``src`` (a contiguous float64 view of nx values)."""
        return self._vector("states", src)

    def states_getter(self, out: np.ndarray):
        """A callable reading the continuous states into ``out``."""
        return self._vector("get_states", out)

    def derivatives_reader(self, out: np.ndarray):
        """A callable reading the state derivatives into ``out``."""
        return self._vector("derivs", out)

    def _vector(self, role: str, buf: np.ndarray):
        if not (buf.dtype == np.float64 and buf.flags.c_contiguous and buf.size == self.nx):
            raise ValueError("state buffers must be contiguous float64 of nx values")
        func, comp, check, n, fname = self._fn(role), self.component, self._checked, self.nx, self.POINTERS[role]
        ptr = buf.ctypes.data_as(_D)
        crumb, here = _CRUMB, self._site(fname)

        def call():
            crumb[0] = here
            status = func(comp, ptr, n)
            crumb[0] = 0
            check(fname, status)

        call.keep = buf
        return call

    # ----------------------------------------------------------- FMU states
    STATE_FUNCTIONS = ("", "", "", "", "", "")  # get, set, free, size, serialize, deserialize

    def get_state(self) -> c_void_p:
        """A new FMU state of the instance as it is now."""
        s = c_void_p()
        self._call(self.STATE_FUNCTIONS[0], self.component, byref(s))
        return s

    def set_state(self, state: c_void_p) -> None:
        self._call(self.STATE_FUNCTIONS[1], self.component, state)

    def free_state(self, state: c_void_p) -> None:
        self._call(self.STATE_FUNCTIONS[2], self.component, byref(state))

    def serialize_state(self, state: c_void_p) -> bytes:
        size = c_size_t()
        self._call(self.STATE_FUNCTIONS[3], self.component, state, byref(size))
        buf = (c_char * size.value)()
        self._call(self.STATE_FUNCTIONS[4], self.component, state, buf, size.value)
        return bytes(buf)

    def deserialize_state(self, data: bytes) -> c_void_p:
        s = c_void_p()
        buf = (c_char * len(data)).from_buffer_copy(data)
        self._call(self.STATE_FUNCTIONS[5], self.component, buf, len(data), byref(s))
        return s


class Instance2(Instance):
    """One FMI 2.0 instance (co-simulation or model exchange)."""

    __slots__ = ()
    FMI_VERSION = 2
    POINTERS = {"get": "fmi2GetReal", "set": "fmi2SetReal", "step": "fmi2DoStep", "time": "fmi2SetTime",
                "states": "fmi2SetContinuousStates", "derivs": "fmi2GetDerivatives",
                "completed": "fmi2CompletedIntegratorStep", "enter_event": "fmi2EnterEventMode",
                "events": "fmi2NewDiscreteStates", "enter_cont": "fmi2EnterContinuousTimeMode",
                "get_states": "fmi2GetContinuousStates", "indicators": "fmi2GetEventIndicators"}
    INSTANTIATE, EXIT_INIT, TERMINATE, FREE = ("fmi2Instantiate", "fmi2ExitInitializationMode", "fmi2Terminate",
                                               "fmi2FreeInstance")
    INSTANTIATES = {"cs": "fmi2Instantiate", "me": "fmi2Instantiate"}
    SETTERS = {"real": "fmi2SetReal", "integer": "fmi2SetInteger", "string": "fmi2SetString"}
    _TYPES = {"real": (c_double, float), "integer": (c_int, int), "string": (c_char_p, lambda s: s.encode("utf-8"))}
    STATE_FUNCTIONS = ("fmi2GetFMUstate", "fmi2SetFMUstate", "fmi2FreeFMUstate", "fmi2SerializedFMUstateSize",
                       "fmi2SerializeFMUstate", "fmi2DeSerializeFMUstate")

    def _instantiate(self):
        m = self.model
        kind = 1 if self.interface == "cs" else 0  # fmi2CoSimulation, fmi2ModelExchange
        return self.lib["fmi2Instantiate"](self.name.encode("utf-8"), kind, m.guid.encode("utf-8"),
                                           m.resource_uri.encode("utf-8"), byref(_callbacks2()), 0, 1)

    def _enter_initialization(self, start_time: float) -> None:
        self._call("fmi2SetupExperiment", self.component, 0, 0.0, start_time, 0, 0.0)
        self._call("fmi2EnterInitializationMode", self.component)

    def set_block(self, kind: str, vrs, values, n: int) -> None:
        if not isinstance(vrs, ctypes.Array):
            vrs = (c_uint * max(1, n))(*vrs)
        if isinstance(values, (list, tuple)):
            ctype, convert = self._TYPES[kind]
            values = (ctype * max(1, n))(*[convert(v) for v in values])
        self._call(self.SETTERS[kind], self.component, vrs, n, values)

    def _bulk(self, fname: str, names, buf):
        vrs, ptr = self._bulk_args(names, buf)
        n = len(names)
        vr = (c_uint * max(1, n))(*vrs)
        func, comp, name, log, failed = self.lib[fname], self.component, self.name, self.log, self.failed
        crumb, here = _CRUMB, self._site(fname)

        def call():
            crumb[0] = here
            try:  # a Python error left set is fatal (pythonfmu_compat, workaround 4)
                status = func(comp, vr, n, ptr)
            except SystemError:
                status = FATAL
            crumb[0] = 0
            if status > 1:
                failed[0] = status >= 3
                raise FmuCallError(name, fname, int(status), log)

        call.keep = (vr, buf)  # keep the buffers alive with the closure
        return call

    def stepper(self):
        """A callable doing fmi2DoStep(t, h) with the status checked."""
        if self.component is None:
            raise RuntimeError(f"{self.name}: a stepper needs an instantiated FMU")
        func, comp, name, log, failed = self.lib["fmi2DoStep"], self.component, self.name, self.log, self.failed
        crumb, here = _CRUMB, self._site("fmi2DoStep")

        def step(t: float, h: float):
            crumb[0] = here
            try:  # a Python error left set is fatal (pythonfmu_compat, workaround 4)
                status = func(comp, t, h, 1)
            except SystemError:
                status = FATAL
            crumb[0] = 0
            if status > 1:  # discard, error, fatal
                failed[0] = status >= 3
                raise FmuCallError(name, "fmi2DoStep", int(status), log)

        return step

    def completer(self):
        """A callable doing fmi2CompletedIntegratorStep; returns whether the FMU asks for an event (a step
        event)."""
        func, comp, check = self.lib["fmi2CompletedIntegratorStep"], self.component, self._checked
        enter, terminate = c_int(), c_int()
        crumb, here = _CRUMB, self._site("fmi2CompletedIntegratorStep")

        def completed() -> bool:
            crumb[0] = here
            status = func(comp, 1, byref(enter), byref(terminate))
            crumb[0] = 0
            check("fmi2CompletedIntegratorStep", status)
            if terminate.value:  # as the compiled loop: the run ends there
                check("fmi2CompletedIntegratorStep (terminateSimulation)", 2)
            return bool(enter.value)

        return completed

    def event_handler(self):
        """A callable that handles an event at the time set: fmi2EnterEventMode (unless ``initial``: an instance
        leaves initialization in event mode), fmi2NewDiscreteStates until no new discrete states are needed,
        fmi2EnterContinuousTimeMode; returns the next time event (inf: none)."""
        from fmpy.fmi2 import fmi2EventInfo

        lib, comp, check = self.lib, self.component, self._checked
        enter, new, cont = lib["fmi2EnterEventMode"], lib["fmi2NewDiscreteStates"], lib["fmi2EnterContinuousTimeMode"]
        info = fmi2EventInfo()
        crumb = _CRUMB
        at = [self._site(f) for f in ("fmi2EnterEventMode", "fmi2NewDiscreteStates", "fmi2EnterContinuousTimeMode")]

        def called(status):
            crumb[0] = 0
            return status

        def event(initial: bool = False) -> float:
            if not initial:
                crumb[0] = at[0]
                check("fmi2EnterEventMode", called(enter(comp)))
            info.newDiscreteStatesNeeded = 1
            while info.newDiscreteStatesNeeded:
                crumb[0] = at[1]
                check("fmi2NewDiscreteStates", called(new(comp, byref(info))))
                if info.terminateSimulation:
                    raise FmuCallError(self.name, "fmi2NewDiscreteStates (terminateSimulation)", 2, self.log)
            crumb[0] = at[2]
            check("fmi2EnterContinuousTimeMode", called(cont(comp)))
            return info.nextEventTime if info.nextEventTimeDefined else float("inf")

        return event


class Instance3(Instance):
    """One FMI 3.0 instance (co-simulation or model exchange)."""

    __slots__ = ()
    FMI_VERSION = 3
    POINTERS = {"get": "fmi3GetFloat64", "set": "fmi3SetFloat64", "step": "fmi3DoStep", "time": "fmi3SetTime",
                "states": "fmi3SetContinuousStates", "derivs": "fmi3GetContinuousStateDerivatives",
                "completed": "fmi3CompletedIntegratorStep", "enter_event": "fmi3EnterEventMode",
                "events": "fmi3UpdateDiscreteStates", "enter_cont": "fmi3EnterContinuousTimeMode",
                "get_states": "fmi3GetContinuousStates", "indicators": "fmi3GetEventIndicators"}
    INSTANTIATE, EXIT_INIT, TERMINATE, FREE = ("fmi3Instantiate", "fmi3ExitInitializationMode", "fmi3Terminate",
                                               "fmi3FreeInstance")
    INSTANTIATES = {"cs": "fmi3InstantiateCoSimulation", "me": "fmi3InstantiateModelExchange"}
    SETTERS = {"real": "fmi3SetFloat64", "integer": "fmi3SetInt32", "string": "fmi3SetString"}
    _TYPES = Instance2._TYPES
    STATE_FUNCTIONS = ("fmi3GetFMUState", "fmi3SetFMUState", "fmi3FreeFMUState", "fmi3SerializedFMUStateSize",
                       "fmi3SerializeFMUState", "fmi3DeserializeFMUState")

    def _instantiate(self):
        m = self.model
        _NAMES3.append(self.name)
        self.env = len(_NAMES3) - 1
        common = (self.name.encode("utf-8"), m.guid.encode("utf-8"), m.resource_path.encode("utf-8"), False, True)
        if self.interface == "me":
            return self.lib["fmi3InstantiateModelExchange"](*common, c_void_p(self.env), _log_message3())
        return self.lib["fmi3InstantiateCoSimulation"](*common, False, False, None, 0, c_void_p(self.env),
                                                       _log_message3(), None)

    def _enter_initialization(self, start_time: float) -> None:
        self._call("fmi3EnterInitializationMode", self.component, False, 0.0, start_time, False, 0.0)

    def set_block(self, kind: str, vrs, values, n: int) -> None:
        if not isinstance(vrs, ctypes.Array):
            vrs = (c_uint32 * len(vrs))(*vrs)
        nvr = len(vrs)
        if isinstance(values, (list, tuple)):
            ctype, convert = self._TYPES[kind]
            values = (ctype * max(1, n))(*[convert(v) for v in values])
        self._call(self.SETTERS[kind], self.component, vrs, nvr, values, n)

    def _bulk(self, fname: str, names, buf):
        vrs, ptr = self._bulk_args(names, buf)
        vr = (c_uint32 * max(1, len(vrs)))(*vrs)
        nvr, n = len(vrs), len(names)
        func, comp, name, log, failed = self.lib[fname], self.component, self.name, self.log, self.failed
        crumb, here = _CRUMB, self._site(fname)

        def call():
            crumb[0] = here
            status = func(comp, vr, nvr, ptr, n)
            crumb[0] = 0
            if status > 1:
                failed[0] = status >= 3
                raise FmuCallError(name, fname, int(status), log)

        call.keep = (vr, buf)
        return call

    def stepper(self):
        if self.component is None:
            raise RuntimeError(f"{self.name}: a stepper needs an instantiated FMU")
        func, comp, name, log, failed = self.lib["fmi3DoStep"], self.component, self.name, self.log, self.failed
        event, terminate, early, last = c_bool(), c_bool(), c_bool(), c_double()
        refs = [byref(x) for x in (event, terminate, early, last)]
        crumb, here = _CRUMB, self._site("fmi3DoStep")

        def step(t: float, h: float):
            crumb[0] = here
            status = func(comp, t, h, True, *refs)
            crumb[0] = 0
            if status <= 1 and (terminate.value or event.value):  # the run cannot go on as planned: a discard
                status = 2
            if status > 1:
                failed[0] = status >= 3
                raise FmuCallError(name, "fmi3DoStep", int(status), log)

        return step

    def completer(self):
        func, comp, check = self.lib["fmi3CompletedIntegratorStep"], self.component, self._checked
        enter, terminate = c_bool(), c_bool()
        crumb, here = _CRUMB, self._site("fmi3CompletedIntegratorStep")

        def completed() -> bool:
            crumb[0] = here
            status = func(comp, True, byref(enter), byref(terminate))
            crumb[0] = 0
            check("fmi3CompletedIntegratorStep", status)
            if terminate.value:
                check("fmi3CompletedIntegratorStep (terminateSimulation)", 2)
            return bool(enter.value)

        return completed

    def event_handler(self):
        lib, comp, check = self.lib, self.component, self._checked
        need, terminate, nominals, values, defined = (c_bool() for _ in range(5))
        nxt = c_double()
        refs = [byref(x) for x in (need, terminate, nominals, values, defined, nxt)]
        crumb = _CRUMB
        at = [self._site(f) for f in ("fmi3EnterEventMode", "fmi3UpdateDiscreteStates", "fmi3EnterContinuousTimeMode")]

        def called(status):
            crumb[0] = 0
            return status

        def event(initial: bool = False) -> float:
            if not initial:
                crumb[0] = at[0]
                check("fmi3EnterEventMode", called(lib["fmi3EnterEventMode"](comp)))
            need.value = True
            while need.value:
                crumb[0] = at[1]
                check("fmi3UpdateDiscreteStates", called(lib["fmi3UpdateDiscreteStates"](comp, *refs)))
                if terminate.value:
                    raise FmuCallError(self.name, "fmi3UpdateDiscreteStates (terminateSimulation)", 2, self.log)
            crumb[0] = at[2]
            check("fmi3EnterContinuousTimeMode", called(lib["fmi3EnterContinuousTimeMode"](comp)))
            return nxt.value if defined.value else float("inf")

        return event


def instance(model, name: str, interface: str = "cs") -> Instance:
    """An instance of a loaded FMU (:class:`~orchestrator.fmi_master.loader.FmuModel`) for an interface
    (:data:`INTERFACES`): an :class:`Instance3` for an FMI 3.0 FMU, else an :class:`Instance2`; not yet
    instantiated."""
    return (Instance3 if model.fmi_version == 3 else Instance2)(model, name, interface)
