"""How a system *runs*: one execution owns the lifecycle of every instance, for every outcome.

    with Execution(structure, models) as ex:      # instantiate, set up, set values, wire, initialize
        steps = ex.run(ex.algorithm("feedthrough"), K, h, [recorder, StopCheck(flag, K)])
        W_bar = ex.values("controller_1", WBAR_NAMES)
                                                   # terminate and free, whatever happened

Scenario phases, SSP runs and each MPI rank's part of a fleet all run through it. A failure while
the instances are set up is bad input (:class:`~orchestrator.fmi_master.errors.InitializationError`: an FMU
refused its values; :class:`~orchestrator.fmi_master.errors.InterfaceError`: the interfaces do not fit), raised
before anything is stepped; a failure while stepping is :class:`~orchestrator.fmi_master.master.RunAborted`.
"""
from __future__ import annotations

from typing import Dict, Optional, Sequence

import numpy as np

from .errors import BadInput, InitializationError, InterfaceError
from .loader import FmuCallError, FmuModel, Instance
from .master import ALGORITHMS, System, Wiring, run_loop
from .structure import SystemStructure

__all__ = ["Execution", "LOOPS", "loop_name"]

#: the executors of a stepping algorithm
LOOPS = ("compiled", "interpreted")
#: earlier names of the loops, still accepted
FORMER_LOOP_NAMES = {"python": "interpreted"}


def loop_name(loop: str) -> str:
    """The loop's name in :data:`LOOPS`, from it or a former name (``"python"``: the interpreted loop)."""
    loop = FORMER_LOOP_NAMES.get(loop, loop)
    if loop not in LOOPS:
        raise BadInput(f"unknown loop '{loop}' (one of {', '.join(LOOPS)})")
    return loop
_NOTED = set()


def _fallback_note(why: str) -> None:
    """One line on stderr, once per process and reason, when the compiled loop cannot run."""
    if why not in _NOTED:
        _NOTED.add(why)
        import sys

        print(f"cdl-cosim: the interpreted stepping loop runs ({why}); results are the same, only slower",
              file=sys.stderr)


class Execution:
    """The instances of one :class:`SystemStructure`, wired to one signal bus."""

    def __init__(self, structure: SystemStructure, models: Dict[str, FmuModel], interface: str = "cs"):
        self.structure = structure
        self.models = models
        #: "cs": co-simulation, the FMUs step; "me": model exchange, the master integrates them
        self.interface = interface
        self.instances: Dict[str, Instance] = {}
        self.wiring: Optional[Wiring] = None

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
        s = self.structure
        try:
            for c in s.components:
                self.instances[c.name] = Instance(self.models[c.model], c.name, self.interface)
            for inst in self.instances.values():
                inst.instantiate()
                inst.setup(0.0)
            for c in s.components:
                inst = self.instances[c.name]
                inst.set_values(c.reals)
                inst.set_integers(c.integers)
                inst.set_strings(c.strings)
            self.wiring = Wiring(System(self.instances, s))
            for inst in self.instances.values():
                inst.exit_init()
        except FmuCallError as exc:
            raise InitializationError(str(exc)) from None
        except BadInput:
            raise
        except ValueError as exc:  # the wiring: interfaces that do not fit
            raise InterfaceError(str(exc)) from None

    def close(self) -> None:
        """Terminate and free every instance (safe to call more than once, never raises)."""
        for inst in self.instances.values():
            inst.terminate_and_free()

    # ---------------------------------------------------------------- running
    def algorithm(self, name: str):
        """The stepping algorithm ``name`` over this execution's wiring (an evaluation order is asked for only
        by the algorithms that need one). With model exchange there is one: RK4 across every instance's states
        (:class:`~orchestrator.fmi_master.model_exchange.ModelExchangeRK4`)."""
        try:
            if self.interface == "me":
                from .model_exchange import ModelExchangeRK4

                return ModelExchangeRK4(self.wiring)
            return ALGORITHMS[name](self.wiring)
        except BadInput:
            raise
        except ValueError as exc:
            raise InterfaceError(str(exc)) from None

    def run(self, algorithm, steps: int, h: float, observers: Sequence, loop: str = "compiled") -> int:
        """Step ``steps`` times by h (t = k h) with an algorithm of :meth:`algorithm`; every observer
        (:mod:`orchestrator.fmi_master.observers`) sees every communication point. Raises RunAborted (the observers
        keep what they saw).

        ``loop``: ``"compiled"`` runs the algorithm's plan in the compiled loop (:mod:`orchestrator.fmi_master.compiled`)
        where it can (a C compiler, observers that take blocks), else, after one line on stderr, in the interpreted
        loop; ``"interpreted"`` (formerly ``"python"``) always runs the interpreted loop, written in Python
        (:func:`~orchestrator.fmi_master.master.run_loop`). Both give the same results bit for bit."""
        if loop_name(loop) == "compiled":
            from .compiled import CompiledLoop, supports

            why = supports(algorithm, observers)
            if why is None:
                return CompiledLoop(algorithm, observers).run(steps, h)
            _fallback_note(why)
        return run_loop(algorithm, steps, h, observers)

    @property
    def bus(self) -> np.ndarray:
        return self.wiring.bus

    def values(self, instance: str, names: Sequence[str]) -> np.ndarray:
        """Real values read from one instance now (outside the bus)."""
        return self.instances[instance].get_values(names)
