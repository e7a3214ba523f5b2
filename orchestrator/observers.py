"""What watches a running :class:`~orchestrator.execution.Execution`: observers, one per concern.

Every observer has ``observe(k, t)``, called at each communication point t = k h (after the inputs
are up to date and the bus is checked finite, before the step), the last one (k = steps) included,
as libcosim's observers are. An observer may end the run by raising
:class:`~orchestrator.master.RunAborted`; what the others saw up to then is kept.

* :class:`Recorder`: bus values at every ``every``-th point and at the last, into a series buffer.
* :class:`FleetEvaluation`: the fleet's derived signals (tracking, observer and estimation errors),
  the phase metrics and the recorded rows (the FMUs' outputs, then the derived signals).
* :class:`StopCheck`: a stop request (a signal, or the ranks' agreement) ends the run there.
* :class:`ProgressReport`: simulated time to a progress bar.
"""
from __future__ import annotations

from typing import Callable, List, Sequence

import numpy as np

from cdl_fmu.core.evaluation import PhaseEvaluator, SeriesBuffer, evaluation_signals, sample_steps
from cdl_fmu.core.kernels import body_errors

__all__ = ["Recorder", "FleetEvaluation", "StopCheck", "ProgressReport", "sample_steps"]


class Recorder:
    """The bus values at ``idx`` (named ``columns``) at every ``every``-th point and at step ``steps``."""

    def __init__(self, bus: np.ndarray, idx: np.ndarray, columns: Sequence[str], steps: int, h: float,
                 interval: float):
        self.bus, self.idx, self.steps = bus, idx, steps
        self.every, rows = sample_steps(steps, h, interval)
        self.buffer = SeriesBuffer(columns, rows)

    def observe(self, k: int, t: float) -> None:
        if k % self.every == 0 or k == self.steps:
            self.buffer.append(t, self.bus[self.idx])

    def series(self) -> dict:
        return self.buffer.as_dict()


class FleetEvaluation(Recorder):
    """The fleet's evaluation over a phase of ``duration``: per vehicle, the derived signals of
    :func:`~cdl_fmu.core.evaluation.evaluation_signals`, accumulated into the metrics in the metric window
    and appended to each recorded row after the vehicle's FMU outputs.

    ``slots(name)`` gives the bus slot of ``"<instance>_{}.<variable>"`` for each vehicle; ``recorded`` are
    the FMU columns, vehicle by vehicle; ``columns`` all columns (FMU ones, then derived, per vehicle). With a
    ``sensor`` between plant and controller, tracking errors come from the true pose, not the controller's.
    """

    _SIGNALS = {"x_e": "controller_{}.x_e", "y_e": "controller_{}.y_e", "v": "plant_{}.v", "omega": "plant_{}.omega",
                "v_hat": "observer_{}.v_hat", "omega_hat": "observer_{}.omega_hat", "H_v": "plant_{}.H_v",
                "H_omega": "plant_{}.H_omega", "x": "plant_{}.x", "y": "plant_{}.y", "theta": "plant_{}.theta",
                "x_r": "reference_{}.x_r", "y_r": "reference_{}.y_r", "theta_r": "reference_{}.theta_r"}

    def __init__(self, bus: np.ndarray, slots: Callable[[str], np.ndarray], weights: np.ndarray,
                 recorded: np.ndarray, columns: Sequence[str], steps: int, h: float, interval: float,
                 duration: float, mu: np.ndarray, sigma: float, sensor: bool):
        super().__init__(bus, recorded, columns, steps, h, interval)
        self.n = len(weights)
        self.ix = {k: slots(f) for k, f in self._SIGNALS.items()}
        self.weights = weights  # (n, 2N) slots of W_hat
        self.rec = recorded.reshape(self.n, -1)
        self.mu, self.sigma, self.sensor = mu, sigma, sensor
        self.evaluator = PhaseEvaluator(self.n, duration)
        self.t_from = self.evaluator.t_from
        self.row = np.empty(len(columns))
        self.row_v = self.row.reshape(self.n, -1)  # the row, vehicle by vehicle (a view)
        self.x_e, self.y_e = np.empty(self.n), np.empty(self.n)

    def W(self) -> np.ndarray:
        """The weights W_hat of every vehicle now, (n, N, 2)."""
        return self.bus[self.weights].reshape(self.n, -1, 2)

    def _tracking_errors(self):
        """(x_e, y_e) from the true pose: the controller's own, unless a sensor is between them."""
        bus, ix = self.bus, self.ix
        if not self.sensor:
            return bus[ix["x_e"]], bus[ix["y_e"]]
        body_errors(bus[ix["x"]], bus[ix["y"]], bus[ix["theta"]], bus[ix["x_r"]], bus[ix["y_r"]], bus[ix["theta_r"]],
                    self.x_e, self.y_e)
        return self.x_e, self.y_e

    def observe(self, k: int, t: float) -> None:
        record = k % self.every == 0 or k == self.steps
        if not record and t < self.t_from:
            return  # the signals are needed only at samples and in the metric window
        bus, ix = self.bus, self.ix
        x_e, y_e = self._tracking_errors()
        sig = evaluation_signals(x_e, y_e, bus[ix["v"]], bus[ix["omega"]], bus[ix["v_hat"]], bus[ix["omega_hat"]],
                                 bus[ix["H_v"]], bus[ix["H_omega"]], self.W(), self.mu, self.sigma)
        self.evaluator.add(t, sig)
        if record:
            width = self.rec.shape[1]
            self.row_v[:, :width] = bus[self.rec]
            self.row_v[:, width:] = sig.T
            self.buffer.append(t, self.row)

    def metrics(self) -> dict:
        return self.evaluator.result()


class StopCheck:
    """Calls ``check(t)`` at every point but the last; it raises RunAborted to stop the run there."""

    def __init__(self, check: Callable[[float], None], steps: int):
        self.check, self.steps = check, steps

    def observe(self, k: int, t: float) -> None:
        if k < self.steps:
            self.check(t)


class ProgressReport:
    """Reports the simulated time to ``report(t)`` (e.g. a progress bar) at every point after the first."""

    def __init__(self, report: Callable[[float], None]):
        self.report = report

    def observe(self, k: int, t: float) -> None:
        if k:
            self.report(t)


def observers(*items) -> List:
    """The observers given, without the ``None`` ones."""
    return [o for o in items if o is not None]
