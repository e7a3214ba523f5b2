"""``cdl-cosim validate``: fmpy's checks plus what masters rely on, and a smoke run."""
from __future__ import annotations

from pathlib import Path
from typing import List

__all__ = ["validate_fmu_file"]


def validate_fmu_file(path: Path) -> List[str]:
    """fmpy validate, declared output dependencies, descriptions, and instantiate/initialise/step/free."""
    from fmpy import read_model_description
    from fmpy.validation import validate_fmu

    from .fmi_master.errors import FmuCallError, FmuLoadError
    from .fmi_master.instances import instance
    from .fmi_master.loader import archive_problem, load_model

    path = Path(path)
    problem = archive_problem(path, "FMU", "modelDescription.xml")
    if problem:
        return [problem]
    try:
        problems = list(validate_fmu(str(path)))
    except Exception as exc:  # fmpy raises plain exceptions on broken archives
        return [f"cannot be validated: {' '.join(str(exc).split())}"]
    try:  # fmpy's complaints do not stop our own checks as long as the XML can be read
        md = read_model_description(str(path), validate=False)
    except Exception:
        return problems
    own = []
    undeclared = [u.variable.name for u in md.outputs if u.dependencies is None]
    if undeclared:  # the cause of fmpy's InitialUnknowns complaint too, when an FMU lists no InitialUnknowns
        names = ", ".join(f'"{n}"' for n in undeclared[:6]) + (", ..." if len(undeclared) > 6 else "")
        own.append(f"output{'s' if len(undeclared) > 1 else ''} {names} declare{'s' if len(undeclared) == 1 else ''} "
                   "no dependencies: FMI 2.0 reads that as depending on every input, so a feedthrough-first master "
                   "sees an algebraic loop; declare dependencies=\"\" for outputs that are functions of the state, "
                   "and list the outputs under InitialUnknowns (docs/fmus.md, 'Writing a compatible FMU')")
    bare = [v.name for v in md.modelVariables if not v.description]
    if bare:
        own.append(f"{len(bare)} variable{'s have' if len(bare) > 1 else ' has'} no description: "
                   + ", ".join(bare[:6]) + (", ..." if len(bare) > 6 else ""))
    problems = own + problems
    if md.coSimulation is None:
        return problems
    if md.fmiVersion.startswith("3."):
        return problems + _smoke_fmi3(path, md)
    try:
        model = load_model(path)
    except FmuLoadError as exc:
        return problems + [str(exc)]
    try:
        inst = instance(model, "validate")
    except FmuLoadError as exc:
        return problems + [str(exc)]
    try:
        inst.instantiate()
        inst.setup(0.0)
        inst.exit_init()
        inst.stepper()(0.0, 1e-3)
    except FmuCallError as exc:
        problems.append(f"smoke run failed: {exc}")
    finally:
        inst.terminate_and_free()
        model.cleanup()
    return problems


def _smoke_fmi3(path: Path, md) -> List[str]:
    """An FMI 3.0 FMU's smoke run on fmpy's FMU3Slave: instantiate, initialise, one step of 1 ms, free."""
    import shutil

    from fmpy import extract
    from fmpy.fmi3 import FMU3Slave

    where = extract(str(path))
    fmu = FMU3Slave(guid=md.guid, unzipDirectory=where, modelIdentifier=md.coSimulation.modelIdentifier,
                    instanceName="validate")
    try:
        fmu.instantiate()
        fmu.enterInitializationMode(startTime=0.0)
        fmu.exitInitializationMode()
        fmu.doStep(0.0, 1e-3)
        fmu.terminate()
        fmu.freeInstance()
        return []
    except Exception as exc:  # fmpy raises on a failed call; one line, as the FMI 2.0 smoke run's
        return [f"smoke run failed: {' '.join(str(exc).split())}"]
    finally:
        shutil.rmtree(where, ignore_errors=True)
