"""``cdl-cosim validate``: fmpy's checks plus what masters rely on, and a smoke run."""
from __future__ import annotations

from pathlib import Path
from typing import List

__all__ = ["validate_fmu_file"]


def validate_fmu_file(path: Path) -> List[str]:
    """fmpy validate, declared output dependencies, descriptions, and instantiate/initialise/step/free."""
    from fmpy import read_model_description
    from fmpy.validation import validate_fmu

    from .loader import FmuCallError, FmuLoadError, Instance, archive_problem, load_model

    path = Path(path)
    problem = archive_problem(path, "FMU", "modelDescription.xml")
    if problem:
        return [problem]
    try:
        problems = list(validate_fmu(str(path)))
    except Exception as exc:  # fmpy raises plain exceptions on broken archives
        return [f"cannot be validated: {' '.join(str(exc).split())}"]
    if problems:
        return problems
    md = read_model_description(str(path))
    for v in md.modelVariables:
        if not v.description:
            problems.append(f'variable "{v.name}" has no description')
    for u in md.outputs:
        if u.dependencies is None:
            problems.append(f'output "{u.variable.name}" declares no dependencies (masters see it depend on '
                            f'every input)')
    try:
        model = load_model(path)
    except FmuLoadError as exc:
        return problems + [str(exc)]
    inst = Instance(model, "validate")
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
