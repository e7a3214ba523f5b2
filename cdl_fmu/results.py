"""What a phase of either engine produces: the result type and the column schema of its series.

Both engines (the co-simulation and the monolithic reference) record the same columns, derived from
the FMUs' interface declarations (:mod:`cdl_fmu.slaves.interface`: every output marked ``record``, in
declaration order), then the derived evaluation signals (:data:`cdl_fmu.core.evaluation.EVAL_SIGNALS`).
Plain data: no FMI, no files.
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Optional

import numpy as np

from .core.evaluation import EVAL_SIGNALS
from .slaves.interface import CONTROLLER, OBSERVER, PLANT, REFERENCE, SENSOR, recorded_outputs

__all__ = ["PhaseResult", "series_columns", "vehicle_columns", "PLANT_OUT", "OBSERVER_OUT", "REFERENCE_OUT",
           "CONTROLLER_OUT", "SENSOR_OUT"]

PLANT_OUT = recorded_outputs(PLANT)
OBSERVER_OUT = recorded_outputs(OBSERVER)
REFERENCE_OUT = recorded_outputs(REFERENCE)
CONTROLLER_OUT = recorded_outputs(CONTROLLER)
SENSOR_OUT = recorded_outputs(SENSOR)


def vehicle_columns(sensor: bool = False) -> list:
    """One vehicle's recorded columns by role, ``<role>.<variable>`` (``plant.x``, ...), then its derived signals
    (``tracking_error``, ...): the columns of the long (one row per time and vehicle) form of a series, in the
    order of :func:`series_columns`' columns of each vehicle."""
    return ([f"plant.{v}" for v in PLANT_OUT] + ([f"sensor.{v}" for v in SENSOR_OUT] if sensor else [])
            + [f"observer.{v}" for v in OBSERVER_OUT] + [f"reference.{v}" for v in REFERENCE_OUT]
            + [f"controller.{v}" for v in CONTROLLER_OUT] + list(EVAL_SIGNALS))


def series_columns(n: int, vehicles=None, sensor: bool = False) -> list:
    """The recorded columns of a phase (after ``time``), the same for both engines; ``vehicles`` (0-based)
    restricts them to part of the fleet; ``sensor`` adds the measured pose."""
    cols = []
    for i in ((v + 1 for v in vehicles) if vehicles is not None else range(1, n + 1)):
        cols += [f"plant_{i}.{v}" for v in PLANT_OUT]
        if sensor:
            cols += [f"sensor_{i}.{v}" for v in SENSOR_OUT]
        cols += [f"observer_{i}.{v}" for v in OBSERVER_OUT]
        cols += [f"reference_{i}.{v}" for v in REFERENCE_OUT]
        cols += [f"controller_{i}.{v}" for v in CONTROLLER_OUT]
        cols += [f"vehicle_{i}.{v}" for v in EVAL_SIGNALS]
    return cols


@dataclass
class PhaseResult:
    """What one phase produced, whatever the engine."""

    series: dict  # "time" and the columns of series_columns(n)
    W_final: np.ndarray  # (n, N, 2) weights at the end of the phase
    W_bar: Optional[np.ndarray]  # (n, N, 2) window average (learning only)
    metrics: dict  # per-vehicle lists of conventions.md
    steps: int
    complete: bool = True
    reason: str = ""
    aborted: Optional[BaseException] = None  # what stopped an incomplete phase (RunAborted carries an exit_code)
    #: the columns after "time", already formatted as CSV rows (a distributed run's ranks each format their own
    #: vehicles' columns at once), or None: the writer formats the series
    csv_rows: Optional[list] = None
    #: the co-simulation's stepping loop that ran ("compiled", "interpreted"; None: the monolithic engine)
    loop: Optional[str] = None
    #: model exchange's integrator and its work (steps, right-hand sides, restarts, ...), or None
    work: Optional[dict] = None

    @property
    def exit_code(self) -> int:
        """0 when complete; else the exit code its aborting exception carries (130, 143 for a signal), or 1."""
        return 0 if self.complete else getattr(self.aborted, "exit_code", 1)
