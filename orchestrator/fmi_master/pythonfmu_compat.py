"""Host-side workarounds for FMUs whose binary is PythonFMU 0.7's C++ wrapper, in one place.

Our own FMUs ship our FMI binary (:mod:`cdl_fmu.fmi_layer`) and need none of these. They stay
for FMUs that carry PythonFMU's: a user's stand-in built with plain PythonFMU (such as
``examples/third_party_plant``), Windows builds, and builds on a machine without a C compiler.
Each workaround says what it does, the cause in PythonFMU 0.7.0's source (``src/pythonfmu/
PySlaveInstance.cpp``, ``PyState.hpp``; each measured on Linux x86_64 with pythonfmu 0.7.0 and fmpy) and
the upstream report. All are harmless for our binary, so the loader applies them to every FMU.

1. **One extraction per FMU file per process** (:data:`EXTRACTED`). The wrapper imports the slave
   script by its bare stem (``resources/slavemodule.txt``) with ``PyImport_ImportModule``, so a
   second extracted copy gets the first copy's module from ``sys.modules``; ``findClass`` then
   re-executes the script into it and releases a borrowed globals dict, and the instantiation
   crashes (NTNU-IHB/PythonFMU#228).
2. **Free with fmi2FreeInstance, never unload the library** (:class:`~orchestrator.fmi_master.library.Library`
   loads a binary once and never closes it). fmpy's ``freeInstance()`` also ``dlclose()``s; when the library
   that started the interpreter is unloaded, it finalizes Python, and NumPy cannot be imported into a
   re-initialized interpreter (``ImportError: cannot load module more than once per process``).
3. **finalizePythonInterpreter() before exit** (:func:`keep_library`). The wrapper's
   ``__attribute__((destructor))`` assigns to its static ``std::shared_ptr<PyState>`` after the C++
   static destructors freed it, which aborts the process at exit (``corrupted double-linked list``)
   depending on the heap layout. Calling the exported ``finalizePythonInterpreter`` first, while
   Python is alive, avoided the abort in every measured run (PythonFMU#184). In a Python host the
   wrapper did not start the interpreter, so this finalizes nothing of the host's.
4. **A Python error left set is a failure** (in the instances' calls: ``except SystemError`` -> fatal; the
   compiled loop checks ``PyErr_Occurred`` after the calls of a library that is PythonFMU's wrapper,
   ``Library.pythonfmu``). The wrapper can return to ctypes
   with a Python exception still set, which ctypes raises as ``SystemError``; it is read as
   fmi2Fatal.
5. **Errors that were only logged are failures** (``instances._ERRORS``). A PythonFMU slave cannot
   return fmi2Error from ``fmi2ExitInitializationMode`` (an exception there becomes fmi2Fatal and
   corrupts reference counts), so our slaves log the error and return OK; the loader's logger
   records the worst logged status and a call that logged an error fails.

Slave-side counterparts live in :mod:`cdl_fmu.slaves.base` (``guarded``: no exception leaves a slave;
``_CLASSES``: one extra reference per slave class) and :func:`cdl_fmu.build.build_templated`
(variants defined in their own script, since the wrapper crashes re-instantiating a subclass of
another module's slave class).
"""
from __future__ import annotations

import atexit
from typing import Dict, List

__all__ = ["EXTRACTED", "keep_library"]

#: content hash of an FMU file -> its extracted model (workaround 1)
EXTRACTED: Dict[str, object] = {}

#: libraries kept loaded for the process, PythonFMU's finalized at exit (workaround 3)
_LIBRARIES: List[object] = []


def keep_library(dll) -> None:
    """Keep an FMU's library for the process (workaround 3)."""
    if not any(d is dll for d in _LIBRARIES):
        _LIBRARIES.append(dll)


def _finalize_pythonfmu_libraries() -> None:
    for dll in _LIBRARIES:
        try:
            fin = dll.finalizePythonInterpreter  # PythonFMU's wrapper exports it; our binary does not
        except AttributeError:
            continue
        try:
            fin()
        except Exception:  # pragma: no cover
            pass
    _LIBRARIES.clear()


atexit.register(_finalize_pythonfmu_libraries)
