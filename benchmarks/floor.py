"""Floor: the paper scenario's wall time per step against the FMI-call floor.

The floor is the same number of FMU instances (16) of a trivial PythonFMU FMU (one input,
one output, a do_step that copies one to the other), stepped by a plain fmpy loop with one
setReal, one getReal and one doStep per FMU per step. Both are measured in this run.

    python benchmarks/floor.py [--seconds S]
"""
import argparse
import tempfile
import time
from pathlib import Path

from _common import TRIVIAL, scenario, time_cosim

from orchestrator.fmu_cache import load_models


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
    from orchestrator.loader import Instance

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
        res = run_cosim_phase(rs, models, duration, learning=True, references=rs.reference)
    finally:
        for m, make in originals.items():
            setattr(Instance, m, make)
    return calls[0] / ((res.steps + 1) * rs.n)


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--seconds", type=float, default=5.0, help="simulated seconds of the paper scenario per round")
    ap.add_argument("--rounds", type=int, default=3, help="interleaved rounds; the fastest of each side is kept")
    a = ap.parse_args()
    rs = scenario("paper", t_learn=20.0, wbar_window=10.0)
    models = load_models(rs, quiet=True)
    steps = int(round(a.seconds / 1e-3))
    paper, floor = [], []
    with tempfile.TemporaryDirectory() as tmp:
        fl = Floor(16, Path(tmp))
        fl.per_step(200)
        for k in range(a.rounds):  # interleaved, so a slow spell of the machine hits both sides
            paper.append(time_cosim(rs, a.seconds, models, warm_up=(k == 0))[0])
            floor.append(fl.per_step(steps))
        fl.close()
    p, f = min(paper), min(floor)
    print(f"paper scenario (16 FMU instances): {p * 1e6:8.1f} us per step "
          f"(rounds: {', '.join(f'{x * 1e6:.0f}' for x in paper)})")
    print(f"floor (16 trivial PythonFMU FMUs): {f * 1e6:8.1f} us per step ({f / 16 * 1e6:.1f} us per FMU-step; "
          f"rounds: {', '.join(f'{x * 1e6:.0f}' for x in floor)})")
    print(f"FMI calls per vehicle-step: paper {fmi_calls_per_vehicle_step(rs, models):.1f}, floor 12 "
          f"(4 FMUs x one get, one set, one doStep)")
    print(f"ratio paper / floor: {p / f:.2f}x (fastest of {a.rounds} rounds each; "
          f"per round: {', '.join(f'{x / y:.2f}' for x, y in zip(paper, floor))})")


if __name__ == "__main__":
    main()
