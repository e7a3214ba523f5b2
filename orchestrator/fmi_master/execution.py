"""How a system *runs*: one execution owns the lifecycle of every instance, for every outcome.

    with Execution(structure, models) as ex:      # instantiate, set up, set values, wire, initialize
        steps = ex.run(ex.algorithm("feedthrough"), K, h, [recorder, StopCheck(flag, K)])
        W_bar = ex.values("controller_1", WBAR_NAMES)
                                                   # terminate and free, whatever happened

Scenario phases, SSP runs and each MPI rank's part of a fleet all run through it. A failure while the instances
are set up is bad input (:class:`~orchestrator.fmi_master.errors.InitializationError`: an FMU refused its values;
:class:`~orchestrator.fmi_master.errors.InterfaceError`: the interfaces do not fit), raised before anything is
stepped; a failure while stepping is :class:`~orchestrator.fmi_master.errors.RunAborted`.

Set-up is group by group: the value references of a group's values are resolved once and every member gets its
row of values in one call per type, so it costs O(instances + values), whatever the fleet's size. A set-up that
takes long reports its progress to ``progress(done, total)``. Before the first instance is made, the handler that
names a crash inside an FMU is installed (:mod:`orchestrator.fmi_master.crash`, once per process).
"""
from __future__ import annotations

import ctypes
import logging
import time
from typing import Callable, Dict, List, Optional, Sequence

import numpy as np

from . import crash
from .errors import BadInput, FmuCallError, InitializationError, InterfaceError
from .instances import Instance, instance
from .loader import FmuModel
from .master import ALGORITHMS, System, Wiring, run_loop
from .structure import Group, SystemStructure

__all__ = ["Execution", "LOOPS", "loop_name", "NOTES"]

#: the executors of a stepping algorithm
LOOPS = ("compiled", "interpreted")
#: earlier names of the loops, still accepted
FORMER_LOOP_NAMES = {"python": "interpreted"}
#: the master's notes to whoever runs it (the application prints them: one line each)
NOTES = logging.getLogger("orchestrator.fmi_master")


def loop_name(loop: str) -> str:
    """The loop's name in :data:`LOOPS`, from it or a former name (``"python"``: the interpreted loop)."""
    loop = FORMER_LOOP_NAMES.get(loop, loop)
    if loop not in LOOPS:
        raise BadInput(f"unknown loop '{loop}' (one of {', '.join(LOOPS)})")
    return loop


_NOTED = set()


def _fallback_note(why: str) -> None:
    """One note, once per process and reason, when the compiled loop cannot run."""
    if why not in _NOTED:
        _NOTED.add(why)
        NOTES.warning("the interpreted stepping loop runs (%s); results are the same, only slower", why)


#: instances between two progress reports of a group's set-up
_TICK = 256


class Execution:
    """The instances of one :class:`SystemStructure`, wired to one signal bus."""

    #: the least time between two reports of the set-up's progress [s]
    PROGRESS_EVERY = 0.25

    def __init__(self, structure: SystemStructure, models: Dict[str, FmuModel], interface: str = "cs",
                 progress: Optional[Callable[[int, int], None]] = None):
        self.structure = structure
        self.models = models
        #: "cs": co-simulation, the FMUs step; "me": model exchange, the master integrates them
        self.interface = interface
        self.members: Dict[str, List[Instance]] = {}
        self.wiring: Optional[Wiring] = None
        self.progress = progress
        #: the loop the last run stepped in (the compiled loop, or the interpreted one where it could not run)
        self.loop: Optional[str] = None
        #: the stepping algorithm of the run under way (or of the last one)
        self.current = None
        #: algorithms holding more than the wiring (a solver), closed before the instances are freed
        self._algorithms: list = []

    @property
    def instances(self) -> Dict[str, Instance]:
        return {i.name: i for g in self.structure.groups for i in self.members.get(g.name, ())}

    # ---------------------------------------------------------------- lifecycle
    def __enter__(self) -> "Execution":
        try:
            self._set_up()
        except BaseException:
            self.close()
            raise
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def _set_up(self) -> None:
        from .compiled import library

        crash.install(library())  # before any instance: a crash inside an FMU is named in one line
        crash.setting_up()
        s = self.structure
        total, done = 2 * s.n_components, 0
        last = time.perf_counter()

        def tick(count: int) -> None:
            nonlocal done, last
            done += count
            now = time.perf_counter()
            if self.progress is not None and (now - last > self.PROGRESS_EVERY or done == total):
                self.progress(done, total)
                last = now

        try:
            for g in s.groups:
                try:
                    model = self.models[g.model]
                except KeyError:
                    raise InterfaceError(f"{g.name}: no FMU '{g.model}' was loaded for it") from None
                insts = self.members[g.name] = []
                for k, name in enumerate(g.instances, 1):
                    inst = instance(model, name, self.interface)
                    insts.append(inst)
                    inst.instantiate()
                    inst.setup(0.0)
                    if k % _TICK == 0:  # values are set below, per group: counted there
                        tick(_TICK - 1)
                self._set_values(g, model, insts)
                tick(len(g) - (len(g) // _TICK) * (_TICK - 1))
            self.wiring = Wiring(System(s, self.members))
            for g in s.groups:
                for k, inst in enumerate(self.members[g.name], 1):
                    inst.exit_init()
                    if k % _TICK == 0:
                        tick(_TICK)
                tick(len(g) % _TICK)
        except FmuCallError as exc:
            raise InitializationError(str(exc)) from None
        except BadInput:
            raise
        except ValueError as exc:  # the wiring: interfaces that do not fit
            raise InterfaceError(str(exc)) from None

    @staticmethod
    def _set_values(g: Group, model: FmuModel, insts: Sequence[Instance]) -> None:
        """Every member's values, one call per type and member: the value references resolved once for the
        group, the values a row of one matrix per type."""
        for kind, table, ctype in (("real", g.reals, ctypes.c_double), ("integer", g.integers, ctypes.c_int)):
            if not table:
                continue
            names = list(table)
            model.require(names)
            values = np.ascontiguousarray(np.column_stack([np.asarray(table[v]) for v in names]),
                                          dtype=np.float64 if kind == "real" else np.int32)
            vrs = model.vrs(names)
            vr = ((ctypes.c_uint32 if model.fmi_version == 3 else ctypes.c_uint) * len(vrs))(*vrs)
            row = values.strides[0]
            base = values.ctypes.data
            for k, inst in enumerate(insts):
                inst.set_block(kind, vr, ctypes.cast(base + k * row, ctypes.POINTER(ctype)), len(names))
        if g.strings:
            names = list(g.strings)
            model.require(names)
            vrs = model.vrs(names)
            for k, inst in enumerate(insts):
                inst.set_block("string", vrs, [g.strings[v][k] for v in names], len(names))

    def close(self) -> None:
        """Terminate and free every instance (safe to call more than once, never raises)."""
        for algo in self._algorithms:
            try:
                algo.close()
            except Exception:  # never raises
                pass
        for insts in self.members.values():
            for inst in insts:
                inst.terminate_and_free()

    # ---------------------------------------------------------------- running
    def algorithm(self, name: str, **options):
        """The stepping algorithm ``name`` over this execution's wiring (an evaluation order is asked for only
        by the algorithms that need one). With model exchange there are two: RK4 across every instance's states
        (:class:`~orchestrator.fmi_master.model_exchange.ModelExchangeRK4`, whatever ``name`` other than
        ``"cvode"``), and ``"cvode"``, one variable-step CVODE across them
        (:class:`~orchestrator.fmi_master.cvode.ModelExchangeCVODE`, with ``options``: rtol, atol, method, units,
        max_steps)."""
        try:
            if self.interface == "me":
                if name == "cvode":
                    from .cvode import ModelExchangeCVODE

                    algo = ModelExchangeCVODE(self.wiring, **options)
                    self._algorithms.append(algo)  # its solver freed with the instances
                    return algo
                from .model_exchange import ModelExchangeRK4

                return ModelExchangeRK4(self.wiring)
            return ALGORITHMS[name](self.wiring)
        except BadInput:
            raise
        except ValueError as exc:
            raise InterfaceError(str(exc)) from None

    def run(self, algorithm, steps: int, h: float, observers: Sequence, loop: str = "compiled",
            start: int = 0) -> int:
        """Step ``steps`` times by h (t = k h) with an algorithm of :meth:`algorithm`; every observer
        (:mod:`orchestrator.fmi_master.observers`) sees every communication point. Raises RunAborted (the observers
        keep what they saw).

        ``loop``: ``"compiled"`` runs the algorithm's plan in the compiled loop
        (:mod:`orchestrator.fmi_master.compiled`) where it can (a C compiler, observers that take blocks), else,
        after one note, in the interpreted loop;
        ``"interpreted"`` (formerly ``"python"``) always runs the interpreted loop, written in Python
        (:func:`~orchestrator.fmi_master.master.run_loop`). Both give the same results bit for bit.

        ``start`` > 0 continues a run restored (:meth:`restore`) at point start - 1: the first action is the step
        from there."""
        self.current = algorithm
        own = getattr(algorithm, "compiled_loop", None)
        if own is not None:  # an algorithm with an executor of its own (cvode: compiled only)
            executor = own(observers, loop_name(loop))
            self.loop = "compiled"
            return executor.run(steps, h, start)
        if loop_name(loop) == "compiled":
            from .compiled import CompiledLoop, supports

            why = supports(algorithm, observers)
            if why is None:
                self.loop = "compiled"
                return CompiledLoop(algorithm, observers).run(steps, h, start)
            _fallback_note(why)
        self.loop = "interpreted"
        return run_loop(algorithm, steps, h, observers, start)

    # ---------------------------------------------------------------- at rest (checkpoints)
    def snapshot(self):
        """The execution at rest now, as data (:class:`~orchestrator.fmi_master.snapshot.ExecutionState`): every
        instance's serialised FMU state, the bus, the running algorithm's arrays."""
        from .snapshot import take

        return take(self)

    def algorithm_state(self) -> dict:
        return self.current.snapshot() if self.current is not None else {}

    def restore(self, state, algorithm) -> List[str]:
        """Every instance, the bus and ``algorithm`` (of :meth:`algorithm`, the run's) as ``state`` has them; then
        the restored instances' state outputs read back and compared with the saved ones: the
        ``instance.variable`` of each that differs (empty: restored exactly)."""
        from .snapshot import restore, verify

        self.current = algorithm
        try:
            restore(self, state)
        except FmuCallError as exc:
            raise InitializationError(f"restoring a checkpoint: {exc}") from None
        return verify(self, state)

    def restore_algorithm(self, arrays: dict) -> None:
        self.current.restore(arrays)

    @property
    def bus(self) -> np.ndarray:
        return self.wiring.bus

    def values(self, instance: str, names: Sequence[str]) -> np.ndarray:
        """Real values read from one instance now (outside the bus)."""
        return self.instances[instance].get_values(names)

    def group_values(self, group: str, names: Sequence[str]) -> np.ndarray:
        """Real values read from every member of a group now: (members, len(names))."""
        insts = self.members[group]
        out = np.zeros((len(insts), len(names)))
        for k, inst in enumerate(insts):
            inst.reader(names, out[k])()
        return out
