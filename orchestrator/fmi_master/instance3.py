"""An FMI 3.0 FMU's instance, with the methods of :class:`orchestrator.fmi_master.loader.Instance`: the life cycle through
fmpy's ``FMU3Slave``/``FMU3Model``, the fast path (bulk get and set, steps, model exchange) as direct calls of the
FMU's C functions on preallocated buffers. Names are the element names of :mod:`orchestrator.fmi_master.arrays`; a call
passes the arrays' value references with nValues the number of names."""
from __future__ import annotations

import ctypes
from ctypes import POINTER, c_bool, c_double, c_int, c_size_t, c_uint32, c_void_p
from typing import Dict, Sequence

import numpy as np

from .loader import _ERRORS, FmuCallError, Instance

__all__ = ["Instance3"]

_D, _B = POINTER(c_double), POINTER(c_bool)
#: the C signatures of the functions the fast path calls
_SIGNATURES = {
    "fmi3GetFloat64": [c_void_p, POINTER(c_uint32), c_size_t, _D, c_size_t],
    "fmi3SetFloat64": [c_void_p, POINTER(c_uint32), c_size_t, _D, c_size_t],
    "fmi3DoStep": [c_void_p, c_double, c_double, c_bool, _B, _B, _B, _D],
    "fmi3SetTime": [c_void_p, c_double],
    "fmi3SetContinuousStates": [c_void_p, _D, c_size_t],
    "fmi3GetContinuousStates": [c_void_p, _D, c_size_t],
    "fmi3GetContinuousStateDerivatives": [c_void_p, _D, c_size_t],
    "fmi3CompletedIntegratorStep": [c_void_p, c_bool, _B, _B],
    "fmi3EnterEventMode": [c_void_p],
    "fmi3UpdateDiscreteStates": [c_void_p, _B, _B, _B, _B, _B, _D],
    "fmi3EnterContinuousTimeMode": [c_void_p],
    "fmi3Terminate": [c_void_p],
}


class Instance3(Instance):
    """One FMI 3.0 FMU instance (co-simulation or model exchange)."""

    POINTERS = {"get": "fmi3GetFloat64", "set": "fmi3SetFloat64", "step": "fmi3DoStep", "time": "fmi3SetTime",
                "states": "fmi3SetContinuousStates", "derivs": "fmi3GetContinuousStateDerivatives",
                "completed": "fmi3CompletedIntegratorStep", "enter_event": "fmi3EnterEventMode",
                "events": "fmi3UpdateDiscreteStates", "enter_cont": "fmi3EnterContinuousTimeMode",
                "get_states": "fmi3GetContinuousStates"}
    #: the FMI version of the C functions behind :meth:`pointer` (the compiled loop calls each version's way)
    FMI_VERSION = 3
    #: set_values, set_integers, set_strings (an array's elements all together)
    SETTERS = {"real": ("fmi3SetFloat64", "setFloat64"), "integer": ("fmi3SetInt32", "setInt32"),
               "string": ("fmi3SetString", "setString")}

    @staticmethod
    def _fmpy_class(interface: str):
        from fmpy.fmi3 import FMU3Model, FMU3Slave

        return FMU3Model if interface == "me" else FMU3Slave

    def _load_functions(self) -> None:
        """The fast path's functions with their C signatures (fmpy's FMU3 classes call through Python)."""
        self._c: Dict[str, object] = {}
        for fname, argtypes in _SIGNATURES.items():
            f = getattr(self.fmu.dll, fname, None)
            if f is not None:
                f.argtypes, f.restype = argtypes, c_int
                self._c[fname] = f

    def _functions(self) -> dict:
        return self._c  # the functions of the fast path, with their C signatures

    # ----------------------------------------------------------- lifecycle
    #: the lifecycle's FMI functions, for messages
    INSTANTIATE, EXIT_INIT = "fmi3Instantiate", "fmi3ExitInitializationMode"

    def _instantiate(self) -> None:
        log, name = self.log, self.name

        def message(env, status, category, text):
            log.append(text.decode("utf-8", "replace") if text else "")
            if status >= 3:
                _ERRORS[name] = max(_ERRORS.get(name, 0), int(status))

        self.fmu.instantiate(loggingOn=True, logMessage=message)

    def _enter_initialization(self, start_time: float) -> None:
        self._wrap("fmi3EnterInitializationMode", self.fmu.enterInitializationMode, None, start_time)

    def get_values(self, names: Sequence[str]) -> np.ndarray:
        return np.array(self._wrap("fmi3GetFloat64", self.fmu.getFloat64, self.model.vrs(names), len(names)))

    def terminate_and_free(self) -> None:
        if self.component is None:
            return
        try:
            if self.state in ("running", "initializing") and not self.failed[0]:
                self._c["fmi3Terminate"](self.component)
        except Exception:
            pass
        try:
            self.fmu.freeInstance()
        except Exception:
            pass
        self.component = None
        self.state = "freed"

    # ----------------------------------------------------------- fast path
    def reader(self, names: Sequence[str], out: np.ndarray):
        return self._bulk(self._c["fmi3GetFloat64"], "fmi3GetFloat64", names, out)

    def writer(self, names: Sequence[str], src: np.ndarray):
        return self._bulk(self._c["fmi3SetFloat64"], "fmi3SetFloat64", names, src)

    def _bulk(self, func, fname, names, buf):
        if self.component is None:
            raise RuntimeError(f"{self.name}: bulk accessors need an instantiated FMU")
        if not (buf.dtype == np.float64 and buf.flags.c_contiguous and buf.size == len(names)):
            raise ValueError("bulk buffers must be contiguous float64 of the right size")
        vrs = self.model.vrs(names)
        vr = (c_uint32 * max(1, len(vrs)))(*vrs)
        nvr, n = len(vrs), len(names)
        ptr = buf.ctypes.data_as(_D)
        comp, name, log, failed = self.component, self.name, self.log, self.failed

        def call():
            status = func(comp, vr, nvr, ptr, n)
            if status > 1:
                failed[0] = status >= 3
                raise FmuCallError(name, fname, int(status), log)

        call.keep = (vr, buf)
        return call

    # ----------------------------------------------------------- model exchange
    def completer(self):
        func, comp, check = self._c["fmi3CompletedIntegratorStep"], self.component, self._checked
        enter, terminate = c_bool(), c_bool()

        def completed() -> bool:
            check("fmi3CompletedIntegratorStep", func(comp, True, ctypes.byref(enter), ctypes.byref(terminate)))
            if terminate.value:
                check("fmi3CompletedIntegratorStep (terminateSimulation)", 2)
            return bool(enter.value)

        return completed

    def event_handler(self):
        c, comp, check = self._c, self.component, self._checked
        need, terminate, nominals, values, defined = (c_bool() for _ in range(5))
        nxt = c_double()
        refs = [ctypes.byref(x) for x in (need, terminate, nominals, values, defined, nxt)]

        def event(initial: bool = False) -> float:
            if not initial:
                check("fmi3EnterEventMode", c["fmi3EnterEventMode"](comp))
            need.value = True
            while need.value:
                check("fmi3UpdateDiscreteStates", c["fmi3UpdateDiscreteStates"](comp, *refs))
                if terminate.value:
                    raise FmuCallError(self.name, "fmi3UpdateDiscreteStates (terminateSimulation)", 2, self.log)
            check("fmi3EnterContinuousTimeMode", c["fmi3EnterContinuousTimeMode"](comp))
            return nxt.value if defined.value else float("inf")

        return event

    def stepper(self):
        if self.component is None:
            raise RuntimeError(f"{self.name}: a stepper needs an instantiated FMU")
        func, comp, name, log, failed = self._c["fmi3DoStep"], self.component, self.name, self.log, self.failed
        event, terminate, early, last = c_bool(), c_bool(), c_bool(), c_double()
        refs = [ctypes.byref(x) for x in (event, terminate, early, last)]

        def step(t: float, h: float):
            status = func(comp, t, h, True, *refs)
            if status <= 1 and (terminate.value or event.value):  # the run cannot go on as planned: a discard
                status = 2
            if status > 1:
                failed[0] = status >= 3
                raise FmuCallError(name, "fmi3DoStep", int(status), log)

        return step
