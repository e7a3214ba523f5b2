"""Floor: our stepping loop on the paper scenario against the cheapest loops over the same 16 FMU instances.

For each flavour of the FMUs (python, native), the paper scenario's learning phase, per communication step:

* ours: ``cdl-cosim``'s loop as a run uses it (the compiled loop, observers evaluating and recording), and the
  interpreted loop (the readable reference), both through ``run_cosim_phase``;
* fmpy floor: the cheapest loop fmpy allows over the same instances and the same calls: the plan's bulk
  ``fmi2GetReal``/``fmi2SetReal`` on preallocated ctypes buffers, NumPy index copies and ``fmi2DoStep``, in a
  plain Python loop with no status beyond fmpy's, no finiteness check and no observer;
* C floor: the same calls in C (the compiled loop with no observer: nothing captured, evaluated or recorded).

Plus the FMI-call floor of PythonFMU itself: 16 instances of a trivial PythonFMU FMU (one input, one output, a
do_step that copies one to the other) stepped by a plain fmpy loop with one setReal, one getReal and one doStep
per FMU per step. Every side is timed in interleaved rounds in this run; the fastest round of each is kept.

    python benchmarks/floor.py [--seconds S] [--rounds R]
"""
import argparse
import tempfile
import time
from pathlib import Path

from _common import TRIVIAL, scenario, time_cosim

from orchestrator.fleet import phase_structure
from orchestrator.fmi_master.compiled import CompiledLoop
from orchestrator.fmi_master.execution import Execution
from orchestrator.fmu_cache import load_models
from orchestrator.scenario import with_overrides


def bare_loops(rs, models, seconds: float) -> dict:
    """Per step of the same instances (set up anew for each, instantiation excluded): the plan run by a plain
    Python loop ("fmpy floor") and by the C loop without observers ("C floor")."""
    h = rs.fleet.step
    steps = int(round(seconds / h))
    structure = phase_structure(rs, 20.0, learning=True, references=rs.reference)
    out = {}
    with Execution(structure, models) as ex:
        algo = ex.algorithm("feedthrough")
        t0 = time.perf_counter()
        for k in range(steps):
            algo.communicate()
            algo.step(k * h, h)
        out["fmpy floor"] = (time.perf_counter() - t0) / steps
    with Execution(structure, models) as ex:
        loop = CompiledLoop(ex.algorithm("feedthrough"), [])
        t0 = time.perf_counter()
        loop.run(steps, h)
        out["C floor"] = (time.perf_counter() - t0) / (steps + 1)
    return out


class Floor:
    """n trivial PythonFMU instances, built, extracted and instantiated once (PythonFMU cannot load a
    second copy of one FMU in a process), stepped by a plain fmpy loop: one setReal, one getReal and
    one doStep per FMU per step."""

    def __init__(self, n_fmus: int, tmp: Path):
        from fmpy import extract, read_model_description
        from fmpy.fmi2 import FMU2Slave
        from pythonfmu.builder import FmuBuilder

        script = tmp / "trivial_floor.py"
        script.write_text(TRIVIAL)
        fmu = FmuBuilder.build_FMU(script, dest=tmp / "Trivial.fmu")
        md = read_model_description(str(fmu))
        d = extract(str(fmu), unzipdir=str(tmp / "trivial"))
        self.insts = []
        for i in range(n_fmus):
            f = FMU2Slave(guid=md.guid, unzipDirectory=d, modelIdentifier=md.coSimulation.modelIdentifier,
                          instanceName=f"t{i}")
            f.instantiate()
            f.setupExperiment(startTime=0.0)
            f.enterInitializationMode()
            f.exitInitializationMode()
            self.insts.append(f)

    def per_step(self, steps: int) -> float:
        h = 1e-3
        insts = self.insts
        t0 = time.perf_counter()
        for k in range(steps):
            t = k * h
            for f in insts:
                f.setReal([0], [t])
                f.getReal([1])
                f.doStep(t, h)
        return (time.perf_counter() - t0) / steps

    def close(self):
        for f in self.insts:
            f.terminate()
            f.fmi2FreeInstance(f.component)


def fmi_calls_per_vehicle_step(rs, models, duration=0.05) -> float:
    """Count the master's bulk get/set and doStep calls in a short run (a separate, untimed run: the
    counting wrappers cost time)."""
    from orchestrator.fleet import run_cosim_phase
    from orchestrator.fmi_master.instances import Instance2 as Instance

    calls = [0]
    originals = {m: getattr(Instance, m) for m in ("reader", "writer", "stepper")}

    def counted(make):
        def wrapper(self, *args):
            f = make(self, *args)

            def call(*a):
                calls[0] += 1
                return f(*a)

            return call

        return wrapper

    try:
        for m, make in originals.items():
            setattr(Instance, m, counted(make))
        res = run_cosim_phase(rs, models, duration, learning=True, references=rs.reference, loop="interpreted")
    finally:
        for m, make in originals.items():
            setattr(Instance, m, make)
    return calls[0] / ((res.steps + 1) * rs.n)


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--seconds", type=float, default=5.0, help="simulated seconds of the paper scenario per round")
    ap.add_argument("--rounds", type=int, default=3, help="interleaved rounds; the fastest of each side is kept")
    a = ap.parse_args()
    scen = {fl: with_overrides(scenario("paper", t_learn=20.0, wbar_window=10.0), flavour=fl)
            for fl in ("python", "native")}
    models = {fl: load_models(rs, quiet=True) for fl, rs in scen.items()}
    steps = int(round(a.seconds / 1e-3))
    times = {}

    def note(key, value):
        times.setdefault(key, []).append(value)

    with tempfile.TemporaryDirectory() as tmp:
        trivial = Floor(16, Path(tmp))
        trivial.per_step(200)
        for k in range(a.rounds):  # interleaved, so a slow spell of the machine hits every side
            for fl, rs in scen.items():
                note((fl, "ours, compiled loop"), time_cosim(rs, a.seconds, models[fl], warm_up=(k == 0))[0])
                note((fl, "ours, interpreted loop"), time_cosim(rs, a.seconds, models[fl], warm_up=(k == 0),
                                                          loop="interpreted")[0])
                for side, t in bare_loops(rs, models[fl], a.seconds).items():
                    note((fl, side), t)
            note(("trivial PythonFMU", "fmpy floor"), trivial.per_step(steps))
            print(f"  round {k + 1} done", flush=True)
        trivial.close()
    best = {key: min(v) for key, v in times.items()}
    print(f"{'FMUs':<18} {'loop':<22} {'us/step':>8}  rounds")
    for (fl, side), v in times.items():
        print(f"{fl:<18} {side:<22} {best[(fl, side)] * 1e6:>8.1f}  {', '.join(f'{x * 1e6:.0f}' for x in v)}")
    for fl in scen:
        ours = best[(fl, "ours, compiled loop")]
        print(f"{fl}: ours / fmpy floor {ours / best[(fl, 'fmpy floor')]:.2f}x, ours / C floor "
              f"{ours / best[(fl, 'C floor')]:.2f}x, interpreted loop / fmpy floor "
              f"{best[(fl, 'ours, interpreted loop')] / best[(fl, 'fmpy floor')]:.2f}x")
    print(f"FMI calls per vehicle-step: paper {fmi_calls_per_vehicle_step(scen['python'], models['python']):.1f}, "
          f"trivial floor 12 (4 FMUs x one get, one set, one doStep); fastest of {a.rounds} rounds each")


if __name__ == "__main__":
    main()
