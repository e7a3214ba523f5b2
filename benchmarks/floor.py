"""Floor: the paper scenario's wall time per step against the FMI-call floor.

The floor is the same number of FMU instances (16) of a trivial PythonFMU FMU (one input,
one output, a do_step that copies one to the other), stepped by a plain fmpy loop with one
setReal, one getReal and one doStep per FMU per step. Both are measured in this run.

    python benchmarks/floor.py [--seconds S]
"""
import argparse
import tempfile
import textwrap
import time
from pathlib import Path

from _common import scenario, time_cosim

TRIVIAL = textwrap.dedent('''
    from pythonfmu import Fmi2Causality, Fmi2Slave, Real


    class Trivial(Fmi2Slave):
        def __init__(self, **kwargs):
            super().__init__(**kwargs)
            self.u = 0.0
            self.y = 0.0
            self.register_variable(Real("u", causality=Fmi2Causality.input))
            self.register_variable(Real("y", causality=Fmi2Causality.output))

        def do_step(self, current_time, step_size):
            self.y = self.u
            return True
''')


def floor_per_step(n_fmus: int, steps: int) -> float:
    from fmpy import extract, read_model_description
    from fmpy.fmi2 import FMU2Slave
    from pythonfmu.builder import FmuBuilder

    with tempfile.TemporaryDirectory() as tmp:
        script = Path(tmp) / "trivial_floor.py"
        script.write_text(TRIVIAL)
        fmu = FmuBuilder.build_FMU(script, dest=Path(tmp) / "Trivial.fmu")
        md = read_model_description(str(fmu))
        d = extract(str(fmu))
        insts = []
        for i in range(n_fmus):
            f = FMU2Slave(guid=md.guid, unzipDirectory=d, modelIdentifier=md.coSimulation.modelIdentifier,
                          instanceName=f"t{i}")
            f.instantiate()
            f.setupExperiment(startTime=0.0)
            f.enterInitializationMode()
            f.exitInitializationMode()
            insts.append(f)
        h = 1e-3
        t0 = time.perf_counter()
        for k in range(steps):
            t = k * h
            for f in insts:
                f.setReal([0], [t])
                f.getReal([1])
                f.doStep(t, h)
        wall = time.perf_counter() - t0
        for f in insts:
            f.terminate()
            f.fmi2FreeInstance(f.component)
        return wall / steps


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--seconds", type=float, default=5.0, help="simulated seconds of the paper scenario")
    a = ap.parse_args()
    rs = scenario("paper", t_learn=20.0, wbar_window=10.0)
    per_step, _, _ = time_cosim(rs, a.seconds)
    fl = floor_per_step(16, int(a.seconds / 1e-3))
    print(f"paper scenario (16 FMU instances): {per_step * 1e6:8.1f} us per step")
    print(f"floor (16 trivial PythonFMU FMUs): {fl * 1e6:8.1f} us per step "
          f"({fl / 16 * 1e6:.1f} us per FMU-step)")
    print(f"ratio paper / floor: {per_step / fl:.2f}x")


if __name__ == "__main__":
    main()
