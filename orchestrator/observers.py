"""What watches a running :class:`~orchestrator.execution.Execution`: observers, one per concern.

Every observer has ``observe(k, t)``, called at each communication point t = k h (after the inputs
are up to date and the bus is checked finite, before the step), the last one (k = steps) included,
as libcosim's observers are. An observer may end the run by raising
:class:`~orchestrator.master.RunAborted`; what the others saw up to then is kept.

The compiled loop (:mod:`orchestrator.compiled`) hands them blocks of points instead: an observer that
reads the bus says which slots (``watch()``) at which points (``wants(ks)``, a mask over point indices), and
``observe_block(block)`` gets those values at those points (:class:`~orchestrator.compiled.Block`), with the
same results as one ``observe`` per point.

* :class:`Recorder`: bus values at every ``every``-th point and at the last, into a series buffer.
* :class:`FleetEvaluation`: the fleet's derived signals (tracking, observer and estimation errors),
  the phase metrics and the recorded rows (the FMUs' outputs, then the derived signals).
* :class:`StopCheck`: a stop request (a signal, or the ranks' agreement) ends the run there.
* :class:`ProgressReport`: simulated time to a progress bar.
"""
from __future__ import annotations

import inspect
from typing import Callable, List, Sequence

import numpy as np

from cdl_fmu.core.evaluation import PhaseEvaluator, SeriesBuffer, evaluation_signals, sample_steps
from cdl_fmu.core.evaluation import evaluation_rows
from cdl_fmu.core.kernels import body_errors, body_errors_rows

__all__ = ["Recorder", "FleetEvaluation", "StopCheck", "ProgressReport", "sample_steps"]


class Recorder:
    """The bus values at ``idx`` (named ``columns``) at every ``every``-th point and at step ``steps``."""

    def __init__(self, bus: np.ndarray, idx: np.ndarray, columns: Sequence[str], steps: int, h: float,
                 interval: float):
        self.bus, self.idx, self.steps, self.h = bus, idx, steps, h
        self.every, rows = sample_steps(steps, h, interval)
        self.buffer = SeriesBuffer(columns, rows)

    def observe(self, k: int, t: float) -> None:
        if k % self.every == 0 or k == self.steps:
            self.buffer.append(t, self.bus[self.idx])

    def watch(self) -> np.ndarray:
        return self.idx

    def wants(self, ks: np.ndarray) -> np.ndarray:
        return (ks % self.every == 0) | (ks == self.steps)

    def observe_block(self, block) -> None:
        take = Recorder.wants(self, block.ks)
        self.buffer.extend(block.times(block.ks[take]), block.values(self.idx, take))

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

    def watch(self) -> np.ndarray:
        return np.concatenate([self.rec.ravel(), self.weights.ravel()] + [v for v in self.ix.values()])

    def wants(self, ks: np.ndarray) -> np.ndarray:
        return Recorder.wants(self, ks) | (ks * self.h >= self.t_from)

    def observe_block(self, block) -> None:
        """:meth:`observe` at every point of the block it wants: the signals of those points in one compiled
        call, the metrics accumulated in order, the recorded rows appended at once."""
        want = self.wants(block.ks)
        if not want.any():
            return
        ks = block.ks[want]

        def val(name):
            return block.values(self.ix[name], want)

        if self.sensor:
            x_e, y_e = np.empty((len(ks), self.n)), np.empty((len(ks), self.n))
            body_errors_rows(val("x"), val("y"), val("theta"), val("x_r"), val("y_r"), val("theta_r"), x_e, y_e)
        else:
            x_e, y_e = val("x_e"), val("y_e")
        W = block.values(self.weights, want).reshape(len(ks), self.n, -1, 2)
        sig = evaluation_rows(x_e, y_e, val("v"), val("omega"), val("v_hat"), val("omega_hat"), val("H_v"),
                              val("H_omega"), W, self.mu, self.sigma)
        t = block.times(ks)
        self.evaluator.add_rows(t, sig)
        record = Recorder.wants(self, ks)
        if record.any():
            width = self.rec.shape[1]
            rows = np.empty((int(record.sum()), self.n, width + sig.shape[1]))
            rows[:, :, :width] = block.values(self.rec, want)[record]
            rows[:, :, width:] = sig[record].transpose(0, 2, 1)
            self.buffer.extend(t[record], rows.reshape(len(rows), -1))

    def metrics(self) -> dict:
        return self.evaluator.result()


class StopCheck:
    """Calls ``check(t)`` at every point but the last; it raises RunAborted to stop the run there. The compiled
    loop calls it once a block, at the block's last point, with ``points=`` the block's length when ``check``
    takes that keyword (distributed ranks agree on a stop every few steps: :class:`~orchestrator.runner.AgreedStop`)."""

    def __init__(self, check: Callable[[float], None], steps: int):
        self.check, self.steps = check, steps
        try:
            self._counts = "points" in inspect.signature(check).parameters
        except (TypeError, ValueError):
            self._counts = False

    def observe(self, k: int, t: float) -> None:
        if k < self.steps:
            self.check(t)

    def observe_block(self, block) -> None:
        if block.last < self.steps:
            t = block.last * block.h
            if self._counts:
                self.check(t, points=block.k1 - block.k0)
            else:
                self.check(t)


class ProgressReport:
    """Reports the simulated time to ``report(t)`` (e.g. a progress bar) at every point after the first."""

    def __init__(self, report: Callable[[float], None]):
        self.report = report

    def observe(self, k: int, t: float) -> None:
        if k:
            self.report(t)

    def observe_block(self, block) -> None:
        if block.last:
            self.report(block.last * block.h)


def observers(*items) -> List:
    """The observers given, without the ``None`` ones."""
    return [o for o in items if o is not None]
