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
* :class:`Pause`: quiet points where the run is at rest (a checkpoint is taken there).
* :class:`ProgressReport`: simulated time to a progress bar.
"""
from __future__ import annotations

import inspect
from typing import Callable, List, Optional, Sequence

import numpy as np

__all__ = ["Recorder", "MemorySink", "StopCheck", "Pause", "ProgressReport", "observers", "record_every"]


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
    ``sink`` (an object with ``extend(t, rows)``; default a :class:`MemorySink`). With ``events`` (a variable-step
    model exchange), also a row just before and one just after every event, at its time, as fmpy records them."""

    def __init__(self, bus: np.ndarray, idx: np.ndarray, columns: Sequence[str], steps: int, h: float,
                 interval: float, sink=None, events: bool = False):
        self.bus, self.idx, self.steps, self.h = bus, np.array(idx, dtype=np.int64), steps, h
        self.idx.setflags(write=False)  # its own copy, the same every block: a block looks it up once
        self.every = record_every(h, interval)
        self.sink = MemorySink(columns) if sink is None else sink
        #: whether the rows at events are recorded (orchestrator.fmi_master.cvode.EventRows)
        self.records_events = events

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

    def observe_events(self, ev) -> None:
        """The rows before and after an event at ``ev.t``."""
        self.sink.extend(np.array([ev.t, ev.t]), ev.values(self.idx))

    def series(self) -> dict:
        return self.sink.series()


class StopCheck:
    """Calls ``check(t)`` at every point but the last; it raises RunAborted to stop the run there. The compiled
    loop calls it once a block, at the block's last point, with ``points=`` the block's length when ``check``
    takes that keyword.

    ``flag`` (a one-element int64 array, 0 while nobody asks for a stop: a signal handler writes its signal's number
    into it) lets the compiled loop stop between points, not only between blocks: it looks at the flag after every
    point (running the interpreter's signal handlers first; CVODE's loop after every point it visits whole, not at a
    light one) and ends its block at the first point it finds it set.
    With ``agree`` (``agree(value) -> the largest value over the processes of a distributed run``), the processes
    agree on the flag every ``every`` points, at the same points in every process (k a multiple of ``every``), so
    that all of them stop at the same point; ``check`` is then called only where they agreed."""

    def __init__(self, check: Callable[[float], None], steps: int, flag: Optional[np.ndarray] = None,
                 agree: Optional[Callable[[int], int]] = None, every: int = 10):
        self.check, self.steps = check, steps
        self.flag, self.agree, self.every = flag, agree, max(1, int(every))
        try:
            self._counts = "points" in inspect.signature(check).parameters
        except (TypeError, ValueError):
            self._counts = False

    def observe(self, k: int, t: float) -> None:
        if k >= self.steps:
            return
        if self.agree is not None and self.flag is not None:
            if k % self.every:
                return
            self.flag[0] = self.agree(int(self.flag[0]))
            if not self.flag[0]:
                return
        self.check(t)

    def observe_block(self, block) -> None:
        if block.last < self.steps:
            if self.agree is not None and self.flag is not None and not getattr(block, "stopped", False):
                return  # the processes agree in the loop (loop.c): where they did not stop, nobody asked
            t = block.last * block.h
            if self._counts:
                self.check(t, points=block.k1 - block.k0)
            else:
                self.check(t)


class Pause:
    """Quiet points of a run: at each point ``at(k0, k1)`` names in [k0, k1) (a checkpoint's), the loops end there
    (the compiled loop ends a block there), and once every other observer has seen the point, before the step
    from it, ``pause(k)`` is called with nothing pending: every input of the point set in the FMUs, no exchange
    under way. Give it last among the observers."""

    def __init__(self, at: Callable[[int, int], Sequence[int]], pause: Callable[[int], None]):
        self.at, self.pause = at, pause

    def next_point(self, k0: int, k1: int) -> Optional[int]:
        """The first pause point in [k0, k1) (None: none)."""
        ks = self.at(k0, k1)
        return int(min(ks)) if len(ks) else None

    def observe(self, k: int, t: float) -> None:
        if self.next_point(k, k + 1) == k:
            self.pause(k)

    def watch(self) -> np.ndarray:
        return np.zeros(0, dtype=np.int64)

    def wants(self, ks: np.ndarray) -> np.ndarray:
        return np.zeros(len(ks), dtype=bool)

    def observe_block(self, block) -> None:
        if self.next_point(block.last, block.last + 1) == block.last:
            self.pause(block.last)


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
