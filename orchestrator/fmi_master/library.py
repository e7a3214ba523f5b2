"""An FMU's binary, loaded once per process, with its FMI functions resolved once.

FMI lets a host make any number of instances from one loaded library, and the FMI functions are the same
stateless entry points for all of them. A :class:`Library` is that library: ``ctypes`` loads it once, every FMI
function the master calls gets its C signature once (FMI 2.0's or FMI 3.0's), and each instance is then one
``fmi2Instantiate`` (``fmi3Instantiate...``) and one component pointer (:mod:`orchestrator.fmi_master.instances`).
Nothing here is per instance. The compiled loop calls the same functions through their addresses
(:meth:`Library.address`).
"""
from __future__ import annotations

import ctypes
import os
from ctypes import POINTER, c_bool, c_char, c_char_p, c_double, c_int, c_size_t, c_uint, c_uint32, c_void_p
from pathlib import Path
from typing import Dict, Optional

from .errors import FmuLoadError
from .pythonfmu_compat import keep_library

__all__ = ["Library", "library"]

_D, _I, _B, _S = POINTER(c_double), POINTER(c_int), POINTER(c_bool), POINTER(c_char_p)
_P = POINTER(c_void_p)

#: FMI 2.0: the functions the master calls and their C signatures (fmi2Component first)
FMI2 = {
    "fmi2Instantiate": (c_void_p, [c_char_p, c_int, c_char_p, c_char_p, c_void_p, c_int, c_int]),
    "fmi2FreeInstance": (None, [c_void_p]),
    "fmi2SetupExperiment": (c_int, [c_void_p, c_int, c_double, c_double, c_int, c_double]),
    "fmi2EnterInitializationMode": (c_int, [c_void_p]),
    "fmi2ExitInitializationMode": (c_int, [c_void_p]),
    "fmi2Terminate": (c_int, [c_void_p]),
    "fmi2Reset": (c_int, [c_void_p]),
    "fmi2GetReal": (c_int, [c_void_p, POINTER(c_uint), c_size_t, _D]),
    "fmi2SetReal": (c_int, [c_void_p, POINTER(c_uint), c_size_t, _D]),
    "fmi2GetInteger": (c_int, [c_void_p, POINTER(c_uint), c_size_t, _I]),
    "fmi2SetInteger": (c_int, [c_void_p, POINTER(c_uint), c_size_t, _I]),
    "fmi2GetBoolean": (c_int, [c_void_p, POINTER(c_uint), c_size_t, _I]),
    "fmi2SetBoolean": (c_int, [c_void_p, POINTER(c_uint), c_size_t, _I]),
    "fmi2GetString": (c_int, [c_void_p, POINTER(c_uint), c_size_t, _S]),
    "fmi2SetString": (c_int, [c_void_p, POINTER(c_uint), c_size_t, _S]),
    "fmi2DoStep": (c_int, [c_void_p, c_double, c_double, c_int]),
    "fmi2GetFMUstate": (c_int, [c_void_p, _P]),
    "fmi2SetFMUstate": (c_int, [c_void_p, c_void_p]),
    "fmi2FreeFMUstate": (c_int, [c_void_p, _P]),
    "fmi2SerializedFMUstateSize": (c_int, [c_void_p, c_void_p, POINTER(c_size_t)]),
    "fmi2SerializeFMUstate": (c_int, [c_void_p, c_void_p, POINTER(c_char), c_size_t]),
    "fmi2DeSerializeFMUstate": (c_int, [c_void_p, POINTER(c_char), c_size_t, _P]),
    "fmi2SetTime": (c_int, [c_void_p, c_double]),
    "fmi2SetContinuousStates": (c_int, [c_void_p, _D, c_size_t]),
    "fmi2GetContinuousStates": (c_int, [c_void_p, _D, c_size_t]),
    "fmi2GetDerivatives": (c_int, [c_void_p, _D, c_size_t]),
    "fmi2CompletedIntegratorStep": (c_int, [c_void_p, c_int, _I, _I]),
    "fmi2EnterEventMode": (c_int, [c_void_p]),
    "fmi2NewDiscreteStates": (c_int, [c_void_p, c_void_p]),
    "fmi2EnterContinuousTimeMode": (c_int, [c_void_p]),
    "fmi2GetEventIndicators": (c_int, [c_void_p, _D, c_size_t]),
}

#: FMI 3.0: the same (fmi3Instance first)
FMI3 = {
    "fmi3InstantiateCoSimulation": (c_void_p, [c_char_p, c_char_p, c_char_p, c_bool, c_bool, c_bool, c_bool,
                                               POINTER(c_uint32), c_size_t, c_void_p, c_void_p, c_void_p]),
    "fmi3InstantiateModelExchange": (c_void_p, [c_char_p, c_char_p, c_char_p, c_bool, c_bool, c_void_p, c_void_p]),
    "fmi3FreeInstance": (None, [c_void_p]),
    "fmi3EnterInitializationMode": (c_int, [c_void_p, c_bool, c_double, c_double, c_bool, c_double]),
    "fmi3ExitInitializationMode": (c_int, [c_void_p]),
    "fmi3Terminate": (c_int, [c_void_p]),
    "fmi3Reset": (c_int, [c_void_p]),
    "fmi3GetFloat64": (c_int, [c_void_p, POINTER(c_uint32), c_size_t, _D, c_size_t]),
    "fmi3SetFloat64": (c_int, [c_void_p, POINTER(c_uint32), c_size_t, _D, c_size_t]),
    "fmi3GetInt32": (c_int, [c_void_p, POINTER(c_uint32), c_size_t, _I, c_size_t]),
    "fmi3SetInt32": (c_int, [c_void_p, POINTER(c_uint32), c_size_t, _I, c_size_t]),
    "fmi3GetBoolean": (c_int, [c_void_p, POINTER(c_uint32), c_size_t, _B, c_size_t]),
    "fmi3SetBoolean": (c_int, [c_void_p, POINTER(c_uint32), c_size_t, _B, c_size_t]),
    "fmi3GetString": (c_int, [c_void_p, POINTER(c_uint32), c_size_t, _S, c_size_t]),
    "fmi3SetString": (c_int, [c_void_p, POINTER(c_uint32), c_size_t, _S, c_size_t]),
    "fmi3DoStep": (c_int, [c_void_p, c_double, c_double, c_bool, _B, _B, _B, _D]),
    "fmi3GetFMUState": (c_int, [c_void_p, _P]),
    "fmi3SetFMUState": (c_int, [c_void_p, c_void_p]),
    "fmi3FreeFMUState": (c_int, [c_void_p, _P]),
    "fmi3SerializedFMUStateSize": (c_int, [c_void_p, c_void_p, POINTER(c_size_t)]),
    "fmi3SerializeFMUState": (c_int, [c_void_p, c_void_p, POINTER(c_char), c_size_t]),
    "fmi3DeserializeFMUState": (c_int, [c_void_p, POINTER(c_char), c_size_t, _P]),
    "fmi3SetTime": (c_int, [c_void_p, c_double]),
    "fmi3SetContinuousStates": (c_int, [c_void_p, _D, c_size_t]),
    "fmi3GetContinuousStates": (c_int, [c_void_p, _D, c_size_t]),
    "fmi3GetContinuousStateDerivatives": (c_int, [c_void_p, _D, c_size_t]),
    "fmi3CompletedIntegratorStep": (c_int, [c_void_p, c_bool, _B, _B]),
    "fmi3EnterEventMode": (c_int, [c_void_p]),
    "fmi3UpdateDiscreteStates": (c_int, [c_void_p, _B, _B, _B, _B, _B, _D]),
    "fmi3EnterContinuousTimeMode": (c_int, [c_void_p]),
    "fmi3GetEventIndicators": (c_int, [c_void_p, _D, c_size_t]),
}


class Library:
    """An FMU's shared library (``binaries/<platform>/<identifier>``), loaded once, and its FMI functions (of
    :data:`FMI2` or :data:`FMI3`) with their C signatures. A function the binary does not export is None."""

    def __init__(self, path: Path, fmi_version: int):
        self.path, self.fmi_version = Path(path), fmi_version
        if not self.path.is_file():
            raise FmuLoadError(f"{self.path}: no binary for this platform in the FMU")
        here = os.getcwd()
        try:  # some DLLs resolve their dependencies from the working directory (as fmpy does it)
            os.chdir(self.path.parent)
            self.dll = ctypes.CDLL(str(self.path))
        except OSError as exc:
            raise FmuLoadError(f"{self.path}: cannot be loaded ({exc})") from None
        finally:
            os.chdir(here)
        keep_library(self.dll)  # never unloaded, PythonFMU's finalized at exit (pythonfmu_compat)
        self.functions: Dict[str, object] = {}
        for name, (restype, argtypes) in (FMI2 if fmi_version == 2 else FMI3).items():
            f = getattr(self.dll, name, None)
            if f is not None:
                f.restype, f.argtypes = restype, argtypes
                self.functions[name] = f
        #: the binary is PythonFMU 0.7's C++ wrapper: its calls may return with a Python error left set
        #: (pythonfmu_compat, workaround 4)
        self.pythonfmu = hasattr(self.dll, "finalizePythonInterpreter")

    def __getitem__(self, name: str):
        f = self.functions.get(name)
        if f is None:
            raise FmuLoadError(f"{self.path}: the binary does not export {name}")
        return f

    def get(self, name: str):
        return self.functions.get(name)

    def address(self, name: str) -> Optional[int]:
        """The C address of an FMI function (None: not exported), for the compiled loop."""
        f = self.functions.get(name)
        return None if f is None else ctypes.cast(f, c_void_p).value


#: binary path -> its Library (one per process)
_LIBRARIES: Dict[str, Library] = {}


def library(path: Path, fmi_version: int) -> Library:
    """The :class:`Library` of a binary, loaded on first use and then shared by every instance in the process."""
    key = str(Path(path).resolve())
    lib = _LIBRARIES.get(key)
    if lib is None:
        lib = _LIBRARIES[key] = Library(Path(path), fmi_version)
    return lib
