"""Every error of the master, in one place.

Bad input (:class:`BadInput` and its kinds: one line, exit 2, nothing run) is found before anything is
stepped; a failure while stepping is :class:`RunAborted` (what was recorded is kept), and an FMI call that
fails is an :class:`FmuCallError`, which the loops turn into a RunAborted naming the time.
"""
from __future__ import annotations

from typing import Sequence

__all__ = ["BadInput", "InitializationError", "InterfaceError", "FmuLoadError", "DistributedError", "FmuCallError",
           "RunAborted", "STATUS_NAMES", "FATAL"]

#: the FMI statuses by number (FMI 2.0 and 3.0 number them alike)
STATUS_NAMES = ("ok", "warning", "discard", "error", "fatal", "pending")
#: the status of a call that must not be repeated: fmi2Fatal / fmi3Fatal
FATAL = 4


class BadInput(ValueError):
    """A system, SSP, setting, FMU or weights file that cannot be run as given."""


class InitializationError(BadInput):
    """An FMU refused its parameters or start values (fmi2ExitInitializationMode or earlier failed)."""


class InterfaceError(BadInput):
    """An FMU's interface does not fit the system: a missing variable, an undeclared dependency, a loop."""


class FmuLoadError(BadInput):
    """An FMU file is missing, malformed or not what the system needs."""


class DistributedError(BadInput):
    """A distributed run cannot start here (no MPI, no mpiexec, more ranks than vertices)."""


class FmuCallError(RuntimeError):
    """An FMI call failed during a run. Carries the instance name, the function, the status and the FMU's log."""

    def __init__(self, instance: str, function: str, status: int, log: Sequence[str] = ()):
        self.instance, self.function, self.status = instance, function, status
        label = STATUS_NAMES[status] if 0 <= status < len(STATUS_NAMES) else "illegal status"
        # the FMU's own message first: PythonFMU's wrapper often reports only "unknown error"
        lines = [" ".join(x.split()) for x in log if x.strip()]
        own = [x for x in lines if not x.startswith("Fatal py exception")]
        pick = (own or lines or [""])[-1]
        detail = f": {pick[:300]}" if pick else ""
        super().__init__(f"{instance}: {function} returned {label}{detail}")


class RunAborted(RuntimeError):
    """The run stopped before its end (an FMU error, a non-finite value, a signal): ``time`` where it stopped,
    ``exit_code`` the process's (1, or 130/143 for SIGINT/SIGTERM)."""

    def __init__(self, message: str, time: float, exit_code: int = 1):
        super().__init__(message)
        self.time, self.exit_code = time, exit_code

    def __reduce__(self):  # picklable (a distributed rank's incomplete result carries it to rank 0)
        return RunAborted, (str(self), self.time, self.exit_code)

    @classmethod
    def of(cls, exc: BaseException, t: float) -> "RunAborted":
        """A failed FMI call as a run's end: its message with the time, unless the FMU's message names it."""
        text = str(exc)
        return cls(text if f"t={t:g}" in text else f"{text} at t={t:g} s", t)
