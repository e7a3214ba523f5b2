"""What watches a running :class:`~orchestrator.fmi_master.execution.Execution`: observers, one per concern.

Every observer has ``observe(k, t)``, called at each communication point t = k h (after the inputs
are up to date and the bus is checked finite, before the step), the last one (k = steps) included,
as libcosim's observers are. An observer may end the run by raising
:class:`~orchestrator.fmi_master.errors.RunAborted`; what the others saw up to then is kept.

The compiled loop (:mod:`orchestrator.fmi_master.compiled`) hands them blocks of points instead: an observer that
reads the bus says which slots (``watch()``) at which points (``wants(ks)``, a mask over point indices), and
``observe_block(block)`` gets those values at those points (:class:`~orchestrator.fmi_master.compiled.Block`), with the
same results as one ``observe`` per point.

* :class:`Recorder`: bus values at every ``every``-th point and at the last, into a sink (:class:`MemorySink` by
  default; a file writer streams them instead).
* :class:`StopCheck`: a stop request (a signal, or the ranks' agreement) ends the run there.
* :class:`ProgressReport`: simulated time to a progress bar.
"""
from __future__ import annotations

import inspect
from typing import Callable, List, Sequence

import numpy as np

__all__ = ["Recorder", "MemorySink", "StopCheck", "ProgressReport", "observers", "record_every"]


def record_every(h: float, interval: float) -> int:
    """Record every this many points of step h to sample every ``interval`` (at least every point)."""
    return max(1, int(round(interval / h)))


class MemorySink:
    """Recorded rows kept in memory, block by block (no preallocation for the whole run): ``series()`` gives
    ``time`` and one array per column."""

    def __init__(self, columns: Sequence[str]):
        self.columns = list(columns)
        self._t: List[np.ndarray] = []
        self._rows: List[np.ndarray] = []

    def extend(self, t: np.ndarray, rows: np.ndarray) -> None:
        """Rows (R, columns) at the times t (R,), copied."""
        if len(t):
            self._t.append(np.array(t, dtype=float))
            self._rows.append(np.array(rows, dtype=float).reshape(len(t), len(self.columns)))

    def series(self) -> dict:
        t = np.concatenate(self._t) if self._t else np.zeros(0)
        data = np.concatenate(self._rows) if self._rows else np.zeros((0, len(self.columns)))
        out = {"time": t}
        for j, c in enumerate(self.columns):
            out[c] = data[:, j]
        return out


class Recorder:
    """The bus values at ``idx`` (named ``columns``) at every ``every``-th point and at step ``steps``, into
    ``sink`` (an object with ``extend(t, rows)``; default a :class:`MemorySink`)."""

    def __init__(self, bus: np.ndarray, idx: np.ndarray, columns: Sequence[str], steps: int, h: float,
                 interval: float, sink=None):
        self.bus, self.idx, self.steps, self.h = bus, np.asarray(idx, dtype=np.int64), steps, h
        self.every = record_every(h, interval)
        self.sink = MemorySink(columns) if sink is None else sink

    def observe(self, k: int, t: float) -> None:
        if k % self.every == 0 or k == self.steps:
            self.sink.extend(np.array([t]), self.bus[self.idx][None, :])

    def watch(self) -> np.ndarray:
        return self.idx

    def wants(self, ks: np.ndarray) -> np.ndarray:
        return (ks % self.every == 0) | (ks == self.steps)

    def observe_block(self, block) -> None:
        take = Recorder.wants(self, block.ks)
        if take.any():
            self.sink.extend(block.times(block.ks[take]), block.values(self.idx, take))

    def series(self) -> dict:
        return self.sink.series()


class StopCheck:
    """Calls ``check(t)`` at every point but the last; it raises RunAborted to stop the run there. The compiled
    loop calls it once a block, at the block's last point, with ``points=`` the block's length when ``check``
    takes that keyword (distributed ranks agree on a stop every few steps)."""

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
