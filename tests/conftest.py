import contextlib
import fcntl
import os

import pytest

#: set by .ci/run: a test that skipped for a missing tool or package fails instead, so CI runs every test
REQUIRE_ALL = "CDL_FMU_REQUIRE_ALL_TESTS"
#: set by .ci/run for its run on a newcomer's machine (the optional tools hidden from PATH): a test may skip, but only
#: with a reason that names the package to install
BARE_MACHINE = "CDL_FMU_BARE_MACHINE"
#: how a skip names what to install (tests/tools.py words it so)
INSTALL_HINTS = ("apt-get install", "pip install")


@contextlib.contextmanager
def _locked(path):
    """One process of the session at a time (the xdist workers share the FMU cache: one builds, the others wait)."""
    with open(path, "a") as f:
        fcntl.flock(f, fcntl.LOCK_EX)
        try:
            yield
        finally:
            fcntl.flock(f, fcntl.LOCK_UN)


@pytest.fixture(scope="session")
def _shared(tmp_path_factory, worker_id):
    """The session's folder shared by its xdist workers (each worker's own basetemp is inside it)."""
    root = tmp_path_factory.getbasetemp()
    return root.parent if worker_id != "master" else root


def _built(shared, **kw):
    from orchestrator.fmu_cache import ensure_built

    with _locked(shared / "fmu_cache.lock"):
        return ensure_built(quiet=True, **kw)


@pytest.fixture(scope="session")
def fmu_cache(_shared):
    """Build the FMUs once per session into a private cache, shared by the session's workers (content-addressed:
    what one built, the others use); subprocess CLI runs reuse it."""
    base = _shared / "fmu_cache"
    base.mkdir(exist_ok=True)
    os.environ["CDL_FMU_CACHE"] = str(base)
    return _built(_shared)


@pytest.fixture(scope="session")
def native_fmus(fmu_cache, _shared):
    """The native flavour's FMUs in the same cache (linux64, and win64 where mingw-w64 is installed), built once
    per session; subprocess CLI runs with the native flavour reuse them."""
    return _built(_shared, flavour="native")


@pytest.fixture(scope="session")
def native3_fmus(fmu_cache, _shared):
    """The native FMUs as FMI 3.0 (x86_64-linux, and x86_64-windows and aarch64-linux where their cross compilers
    are installed), built once per session."""
    return _built(_shared, flavour="native", fmi_version=3)


@pytest.fixture(scope="session")
def models(fmu_cache):
    from orchestrator.fmi_master.loader import load_model
    from orchestrator.fmu_cache import ROLES

    loaded = {role: load_model(fmu_cache / f"{name}.fmu", name) for role, name in ROLES.items()}
    yield loaded
    for m in loaded.values():
        m.cleanup()


@pytest.hookimpl(hookwrapper=True)
def pytest_runtest_makereport(item, call):
    """Under ``CDL_FMU_REQUIRE_ALL_TESTS=1`` every skip is a failure with the skip's reason; under
    ``CDL_FMU_BARE_MACHINE=1`` a skip that does not name the package to install is one."""
    outcome = yield
    rep = outcome.get_result()
    if not rep.skipped or hasattr(rep, "wasxfail"):
        return
    reason = rep.longrepr[2] if isinstance(rep.longrepr, tuple) else str(rep.longrepr)
    if os.environ.get(REQUIRE_ALL) == "1":
        rep.outcome = "failed"
        rep.longrepr = f"{reason} ({REQUIRE_ALL}=1: every test must run)"
    elif os.environ.get(BARE_MACHINE) == "1" and not any(h in reason for h in INSTALL_HINTS):
        rep.outcome = "failed"
        rep.longrepr = f"{reason} ({BARE_MACHINE}=1: a skip names the package that brings what it needs)"
