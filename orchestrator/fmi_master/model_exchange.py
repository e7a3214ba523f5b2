"""Model exchange: one fixed-step RK4 across every instance's continuous states, the FMUs' equations
integrated by the master (FMI 2.0 model exchange), so that nothing is held over a step.

The fleet's state is one vector ``Z`` (every instance's continuous states, in instance order). A step
from t to t + h is classical RK4 on it, as :func:`cdl_fmu.core.integrators.rk4_step` and the monolithic
engine do it, with every stage evaluated through the FMI calls:

    K1 = f(t, Z)                               (the communication at t has set Z and every input)
    K2 = f(t + h/2, Z + h/2 K1),  K3 = f(t + h/2, Z + h/2 K2),  K4 = f(t + h, Z + h K3)
    Z <- Z + h/6 (K1 + 2 K2 + 2 K3 + K4)

where f at a stage is: fmi2SetTime (where the time changes: not at the second stage) and
fmi2SetContinuousStates on every instance, the outputs read and the inputs set as a communication does
(state outputs, the Laplacian exchange's neighbour sums, the feedthrough outputs in their evaluation order,
the other inputs), and fmi2GetDerivatives. The step ends at the last stage's time t + h with
fmi2SetContinuousStates(Z) and fmi2CompletedIntegratorStep on every instance (where the controllers add
the step to their W_bar window). Time events (the W_bar window's ends, the
sensor's samples) and step events are handled at the communication points: after the communication at t + h,
each instance with an event due enters event mode, updates its discrete states and returns to
continuous time, and the communication is done again, so that what changed reaches the other inputs.

The algorithm is a :class:`~orchestrator.fmi_master.master.Plan` like the co-simulation ones, with the actions of
model exchange (:data:`ME_KINDS`); the interpreted loop runs it here and the compiled loop in C
(:mod:`orchestrator.fmi_master.compiled`), with the same arithmetic in the same order, so both give the same bits.
"""
from __future__ import annotations

import math
from typing import List

import numpy as np

from .master import Algorithm, Op, Plan, Wiring, _feed, _read

__all__ = ["ModelExchangeRK4", "ME_KINDS", "STAGE_TIME", "event_due"]

#: the actions of model exchange: ``time`` (fmi2SetTime at a stage time, ``segment``), ``states``
#: (fmi2SetContinuousStates from Z or from the stage vector), ``derivs`` (fmi2GetDerivatives into K[segment]),
#: ``stage`` (the stage vector from Z and the previous slope), ``combine`` (the RK4 update of Z), ``clock`` (the
#: time of the step's end, for the event check), ``completed`` (fmi2CompletedIntegratorStep), ``events`` (the
#: instances' due events; when none is due the next ``n`` actions are skipped)
ME_KINDS = ("time", "states", "derivs", "stage", "combine", "clock", "completed", "events")

#: stage -> c: its time t + c h and its states Z + c h K[stage - 1]
STAGE_TIME = {1: 0.5, 2: 0.5, 3: 1.0}


def event_due(t: float, next_event: float) -> bool:
    """Whether a time event at ``next_event`` is due at a communication point t (reached, up to rounding)."""
    return t >= next_event - 1e-9 * max(1.0, abs(next_event))


class ModelExchangeRK4(Algorithm):
    """Fixed-step RK4 over the model-exchange FMUs of a wiring (every instance instantiated for model
    exchange)."""

    name = "rk4"

    def __init__(self, wiring: Wiring):
        w = self._wiring = wiring
        self.names = [g for g, lay in w.layouts.items() if lay.m]  # every group, in the wiring's order
        self.stateful = [g for g in self.names if w.system.members[g][0].nx > 0]
        offsets, pos = {}, 0
        for g in self.stateful:
            nx = w.system.members[g][0].nx
            offsets[g] = (pos, nx)
            pos += nx * len(w.groups[g])
        #: (first, states per instance) of each stateful group's states in Z (member k at first + k nx)
        self.offsets = offsets
        self.Z = np.zeros(pos)
        self.Zs = np.zeros(pos)
        self.K = np.zeros((4, pos))
        self._tmp = np.zeros(pos)
        #: the time of the last step's end (the event check's time), and per instance (in instance order) its next
        #: time event and whether a step event is due; arrays, so that the compiled loop shares them
        self.clock = np.zeros(1)
        self.next_event = np.full(w.n_instances, math.inf)
        self.pending = np.zeros(w.n_instances, dtype=np.int64)
        self._check_events()
        super().__init__(wiring)
        for g in self.stateful:  # Z from the instances (their initial states)
            first, nx = offsets[g]
            for k, inst in enumerate(w.system.members[g]):
                inst.states_getter(self.Z[first + k * nx:first + (k + 1) * nx])()

    def _check_events(self) -> None:
        """RK4 handles time and step events at the communication points; it locates no state event: an FMU that
        declares event indicators is refused (ModelExchangeCVODE watches them)."""
        for first in (m[0] for m in self._wiring.system.members.values() if m):
            count = int(getattr(first.model.model_description, "numberOfEventIndicators", 0) or 0)
            if count:
                raise ValueError(f"{first.name} ({first.model.name}): declares {count} event indicator"
                                 f"{'s' * (count > 1)} (state events), which the fixed-step rk4 does not locate: "
                                 "run it with the integrator cvode (--integrator cvode)")

    # ------------------------------------------------------------ checkpoints
    def snapshot(self) -> dict:
        """What the algorithm keeps beyond the FMUs' states and the bus, at a quiet point (after the communication
        of a point, before the step from it): Z, the next time events, the pending step events, the clock and the
        started flag (copies)."""
        return {"Z": self.Z.copy(), "next_event": self.next_event.copy(), "pending": self.pending.copy(),
                "clock": self.clock.copy(), "started": np.array([int(self.started)], dtype=np.int64)}

    def restore(self, d: dict) -> None:
        """A snapshot back, in place (the compiled loop shares these arrays), after the FMUs' states and the bus:
        the run continues from its point as the uninterrupted one, bit for bit."""
        for key in ("Z", "next_event", "pending", "clock"):
            target, value = getattr(self, key), np.asarray(d[key])
            if value.shape != target.shape:
                raise ValueError(f"snapshot's {key} has shape {value.shape}, this run's {target.shape}")
            target[...] = value
        self.started = bool(int(np.asarray(d["started"]).ravel()[0]))

    # ------------------------------------------------------------ the plan
    def evaluation(self, w: Wiring, coupled_only: bool = False) -> List[Op]:
        """A communication: every output read and every input set (the exchange between the state outputs and
        the feedthrough ones). ``coupled_only`` (an RK4 stage): only the outputs another FMU reads (through a
        connection or the exchange); the recorded ones are read at the communication points."""
        coupled = {(lk.src_group, x) for lk in w.system.structure.links for x in lk.src_vars}
        coupled |= {(f.group, x) for f in w.system.structure.functions for x in f.src}

        def read(n, segment="so"):
            """The segment's read, or in a stage that of its leading outputs another FMU reads (the wiring lays them
            out first; where they do not lead, the whole segment); [] when none is read by another FMU."""
            if not coupled_only:
                return [_read(n, segment)]
            names = w.layouts[n].vars[segment]
            used = [(n, v) in coupled for v in names]
            k = used.index(False) if False in used else len(used)
            if not any(used):
                return []
            return [Op("read", n, segment, n=k) if not any(used[k:]) else _read(n, segment)]

        ops = [op for n in w.groups_with("so") for op in read(n)] + [Op("start"), Op("finish")]
        ft = set(w.ft_order)
        for n in w.ft_order:
            ops += _feed(w, n) + read(n, "fo")
        for n in w.groups_with("in"):
            if n not in ft:
                ops += _feed(w, n)
        return ops

    def make_plan(self, w: Wiring) -> Plan:
        evaluate, stage_evaluate = self.evaluation(w), self.evaluation(w, coupled_only=True)
        step = [Op("derivs", n, "0") for n in self.stateful]  # K1 at the communication's (t, Z)
        for s in (1, 2, 3):
            time = "1/2" if STAGE_TIME[s] == 0.5 else "1"
            step += [Op("stage", segment=str(s))]
            if s != 2:  # the second stage's time is the first's: the FMUs keep the time set last
                step += [Op("time", n, time) for n in self.names]
            step += [Op("states", n, "stage") for n in self.stateful] + stage_evaluate
            step += [Op("derivs", n, str(s)) for n in self.stateful]
        # the step's end t + h is the last stage's time, already set
        step += [Op("combine"), Op("clock")] + [Op("states", n, "z") for n in self.stateful]
        step += [Op("completed", n) for n in self.names]
        communicate = evaluate + [Op("events", segment="due", n=len(self._rows(evaluate)))] + evaluate
        # after initialization every instance is in event mode: its first discrete states, at the inputs of t0
        prologue = evaluate + [Op("events", segment="initial")]
        return Plan(prologue=tuple(prologue), communicate=tuple(communicate), step=tuple(step))

    def _rows(self, ops: List[Op]) -> List[None]:
        """One entry per executed action of ``ops`` (an op on a group is one per member, as both loops run it):
        what an ``events`` op skips when no event is due."""
        return [None for op in ops for _ in (range(len(self.w.groups[op.group])) if op.group else (0,))]

    # ------------------------------------------------------------ the interpreted loop
    def _call(self, op: Op, timed: bool = False) -> list:
        if op.kind not in ME_KINDS:
            return super()._call(op, timed)
        w = self.w
        members = w.system.members.get(op.group, [])
        Z, Zs, K, tmp = self.Z, self.Zs, self.K, self._tmp
        if op.kind == "time":
            out = []
            for inst in members:
                set_time = inst.timer()
                if op.segment == "1":
                    out.append(lambda t, h, f=set_time: f(t + h))
                else:
                    out.append(lambda t, h, f=set_time: f(t + 0.5 * h))
            return out
        if op.kind in ("states", "derivs"):
            first, nx = self.offsets[op.group]
            out = []
            for k, inst in enumerate(members):
                a, b = first + k * nx, first + (k + 1) * nx
                if op.kind == "states":
                    f = inst.states_setter((Z if op.segment == "z" else Zs)[a:b])
                else:
                    f = inst.derivatives_reader(K[int(op.segment), a:b])
                out.append((lambda t, h, f=f: f()) if timed else f)
            return out
        if op.kind == "stage":
            s = int(op.segment)
            prev = K[s - 1]
            if STAGE_TIME[s] == 0.5:
                def stage(t, h):  # Z + 0.5 h K, as rk4_step: (0.5 h) K first
                    np.multiply(prev, 0.5 * h, out=tmp)
                    np.add(Z, tmp, out=Zs)
            else:
                def stage(t, h):
                    np.multiply(prev, h, out=tmp)
                    np.add(Z, tmp, out=Zs)
            return [stage]
        if op.kind == "combine":
            def combine(t, h):  # Z + (h / 6) (K1 + 2 K2 + 2 K3 + K4), as rk4_combine
                acc = K[0] + 2.0 * K[1]
                acc += 2.0 * K[2]
                acc += K[3]
                acc *= h / 6.0
                np.add(Z, acc, out=Z)
            return [combine]
        if op.kind == "clock":
            clock = self.clock

            def tick(t, h):
                clock[0] = t + h
            return [tick]
        if op.kind == "completed":
            out, pending, off = [], self.pending, w.offset[op.group]
            for k, inst in enumerate(members):
                completer = inst.completer()

                def complete(t, h, completed=completer, i=off + k):
                    pending[i] = completed()
                out.append(complete)
            return out
        # events: every instance, in instance order
        handlers = [inst.event_handler() for g in self.names for inst in w.system.members[g]]
        nxt, pending, clock = self.next_event, self.pending, self.clock
        if op.segment == "initial":
            def initial():
                for i, handle in enumerate(handlers):
                    nxt[i] = handle(initial=True)
                    pending[i] = 0
                return 0
            return [initial]
        skip = op.n

        def due():
            happened = False
            for i, handle in enumerate(handlers):
                if pending[i] or event_due(float(clock[0]), float(nxt[i])):
                    nxt[i] = handle()
                    pending[i] = 0
                    happened = True
            return 0 if happened else skip
        return [due]

    def communicate(self) -> None:
        prologue, ops, _ = self._calls()
        if not self.started:
            for f in prologue:
                f()
        i = 0
        while i < len(ops):
            skip = ops[i]()
            i += 1 + (skip or 0)
        self.started = False
