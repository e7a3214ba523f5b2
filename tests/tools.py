"""What a test needs from the machine beyond the README's Python and C compiler, and how it says so.

A test that needs a system tool a fresh machine does not have skips with one line naming the package
that brings it; ``.ci/run`` sets ``CDL_FMU_REQUIRE_ALL_TESTS=1``, which turns every skip into a failure
(``tests/conftest.py``).
"""
from __future__ import annotations

import hashlib
import shutil
import stat
import subprocess
import tempfile
from importlib import metadata
from pathlib import Path
from typing import Optional

import pytest

__all__ = ["need_tool", "tbb_lib_dir", "ecos_env", "ecos_executable"]


def need_tool(command: str, debian_package: str) -> str:
    """The path of ``command``, or a skip: "needs X (Debian: apt-get install P)"."""
    path = shutil.which(command)
    if path is None:
        pytest.skip(f"needs {command} (Debian: apt-get install {debian_package})")
    return path


def tbb_lib_dir() -> Optional[Path]:
    """The folder holding ``libtbb.so.12`` of the ``tbb`` wheel (ecos's thread pool), or None."""
    try:
        files = metadata.files("tbb") or []
    except metadata.PackageNotFoundError:
        return None
    for f in files:
        if f.name == "libtbb.so.12":
            return Path(f.locate()).resolve().parent
    return None


def tbb_without_tcm(lib: Path) -> Path:
    """A folder holding links to the tbb wheel's ``libtbb.so.12`` and ``libtbbmalloc.so.2`` only.

    Beside them the wheel installs oneTBB's Thread Composability Manager (``libtcm.so.1``, with ``libhwloc``),
    which TBB loads from its own folder when its thread pool starts and unloads again when it is not enabled.
    About one ecos process in a hundred on a busy machine then ends in SIGSEGV after its results are out: an exit
    handler of the unloaded libtcm is called at exit (a core dump's crashing address lies in the gap where
    libtcm and libhwloc were mapped, called from ``__run_exit_handlers``; oneTBB issue #977 describes the
    race). Measured by hand, not by a script of the repository: ``ECOS_API`` of tests/hosts/test_hosts.py run in a
    loop on the pair SSP with two busy loops beside it, 8 crashes in about 900 runs with libtcm beside libtbb, none
    in 430 without it. Our FMUs are not involved; ecos runs without TCM here."""
    folder = Path(tempfile.gettempdir()) / f"cdl_fmu_tbb_{hashlib.sha256(str(lib).encode()).hexdigest()[:12]}"
    folder.mkdir(exist_ok=True)
    for name in ("libtbb.so.12", "libtbbmalloc.so.2"):
        link = folder / name
        if (lib / name).exists() and not link.exists():
            try:
                link.symlink_to(lib / name)
            except FileExistsError:  # another test process made it first
                pass
    return folder


def ecos_env(base: dict) -> dict:
    """``base`` with the tbb wheel's libtbb on ``LD_LIBRARY_PATH``, as ecos needs it (without the wheel's Thread
    Composability Manager: :func:`tbb_without_tcm`); skips (naming the package) when the wheel is not
    installed."""
    lib = tbb_lib_dir()
    if lib is None:
        pytest.skip("ecos needs libtbb.so.12 (pip install tbb; it is in the project's test extra)")
    env = dict(base)
    env["LD_LIBRARY_PATH"] = str(tbb_without_tcm(lib))
    return env


def ecos_executable(tmp_path: Path, base: dict):
    """ecos's executable from the ecospy wheel (copied into tmp_path with its executable bit, which the wheel
    does not install), and the environment it runs in: ``base`` plus the tbb wheel's library folder (ecos links
    libtbb.so.12, which a fresh machine does not have)."""
    from importlib.util import find_spec

    spec = find_spec("ecospy")  # found, not imported: importing it in this process needs libtbb on the path
    if spec is None:
        pytest.fail("ecospy is not installed (it is in the test extra)")
    env = ecos_env(base)
    exe = Path(tmp_path) / "ecos"
    shutil.copy2(Path(spec.origin).parent / "binaries" / "ecos", exe)
    exe.chmod(exe.stat().st_mode | stat.S_IXUSR)
    ldd = subprocess.run(["ldd", str(exe)], capture_output=True, text=True, env=env).stdout
    missing = [x.split()[0] for x in ldd.splitlines() if "not found" in x]
    assert not missing, f"ecos needs {missing} beyond the tbb wheel"
    return exe, env
