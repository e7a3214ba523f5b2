import os

import pytest


@pytest.fixture(scope="session")
def fmu_cache(tmp_path_factory):
    """Build the four FMUs once per session into a private cache; subprocess CLI runs reuse it."""
    base = tmp_path_factory.mktemp("fmu_cache")
    os.environ["CDL_FMU_CACHE"] = str(base)
    from orchestrator.fmu_cache import ensure_built

    return ensure_built(quiet=True)


@pytest.fixture(scope="session")
def models(fmu_cache):
    from orchestrator.fmu_cache import ROLES
    from orchestrator.loader import load_model

    loaded = {role: load_model(fmu_cache / f"{name}.fmu", name) for role, name in ROLES.items()}
    yield loaded
    for m in loaded.values():
        m.cleanup()
