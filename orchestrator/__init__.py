"""The fmpy-based co-simulation master of cdl-fmu (``orchestrator.fmi_master``) and the CDL application on top
of it: scenarios, the fleet, runs, outputs, figures, sweeps, SSP, the Python API and the CLI."""
import logging as _logging
import sys as _sys


class _Notes(_logging.Handler):
    """The master's notes (``orchestrator.fmi_master.execution.NOTES``) as the application's one-line messages on
    stderr, ``cdl-cosim: ...`` (stderr looked up at each note, so that a redirection holds)."""

    def emit(self, record):
        print(f"cdl-cosim: {record.getMessage()}", file=_sys.stderr)


_master_notes = _logging.getLogger("orchestrator.fmi_master")
_master_notes.addHandler(_Notes())
_master_notes.propagate = False

from .fmi_master import crash as _crash  # noqa: E402

_crash.PREFIX = "cdl-cosim: error: "  # a crash inside an FMU, one line of the application's own
