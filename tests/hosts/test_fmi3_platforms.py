"""The FMI 3.0 native FMUs on their three platforms, in the FMI 3.0 build of the C test host (c_host.c with
-DHOST_FMI3): x86_64-linux against the FMI 2.0 FMUs in the FMI 2.0 host (bit for bit), aarch64-linux under
qemu-user and x86_64-windows under wine against x86_64-linux (within 1e-9). One vehicle's closed loop for 5 s
at 1 ms, co-simulation and model exchange, judged by each process's exit and its numbers."""
import re
import subprocess
import zipfile

import numpy as np
import pytest

from ..tools import need_tool
from . import hostlib

pytestmark = pytest.mark.integration
STEPS = 5000
AARCH64_CC = "aarch64-linux-gnu-gcc"
MINGW = "x86_64-w64-mingw32-gcc"


@pytest.fixture(scope="module")
def plans(native3_fmus, native_fmus, tmp_path_factory):
    """The FMI 3.0 plan (Unix paths, and the drive Z: that wine maps / to) and the FMI 2.0 plan."""
    work = tmp_path_factory.mktemp("fmi3_plan")
    plan3 = hostlib.write_plan(native3_fmus, work / "fmi3", hostlib.ROLES)
    plan2 = hostlib.write_plan(native_fmus, work / "fmi2", hostlib.ROLES)
    win = work / "plan3_win.txt"
    win.write_text(re.sub(r"^(fmu \w+ )/", r"\1Z:/", plan3.read_text(), flags=re.MULTILINE))
    return plan3, plan2, win


def _numbers(text: str) -> np.ndarray:
    a = np.array([[float(x) for x in line.split()] for line in text.splitlines()])
    assert a.shape == (STEPS // 50, 6) and np.max(np.abs(a[:, 1:3])) > 0.5  # the vehicle moved
    return a


def _run(cmd, timeout=300, env=None) -> str:
    r = subprocess.run([str(c) for c in cmd], capture_output=True, text=True, timeout=timeout,
                       env=env or hostlib.CLEAN_ENV)
    assert r.returncode == 0, (r.returncode, r.stderr[-2000:])
    return r.stdout


@pytest.fixture(scope="module")
def linux_runs(plans, tmp_path_factory):
    """The x86_64-linux runs of both loops in the FMI 3.0 host."""
    host = hostlib.compile_host(tmp_path_factory.mktemp("h3") / "host3", fmi3=True)
    return {cmd: _run([host, plans[0], cmd, STEPS]) for cmd in ("loop", "me-loop")}


@pytest.mark.parametrize("command", ["loop", "me-loop"])
def test_x86_64_linux_gives_the_fmi2_bits(plans, linux_runs, command, tmp_path):
    host2 = hostlib.compile_host(tmp_path / "host2")
    assert linux_runs[command] == _run([host2, plans[1], command, STEPS])
    _numbers(linux_runs[command])


@pytest.mark.parametrize("command", ["loop", "me-loop"])
def test_aarch64_linux_under_qemu_agrees_with_x86_64(native3_fmus, plans, linux_runs, command, tmp_path):
    need_tool(AARCH64_CC, "gcc-aarch64-linux-gnu")
    qemu = need_tool("qemu-aarch64", "qemu-user")
    with zipfile.ZipFile(native3_fmus / "UnicyclePlant.fmu") as zf:
        assert "binaries/aarch64-linux/UnicyclePlant.so" in zf.namelist()
    host = hostlib.compile_host(tmp_path / "host3-aarch64", fmi3=True, cc=AARCH64_CC)
    theirs = _run([qemu, "-L", "/usr/aarch64-linux-gnu", host, plans[0], command, STEPS], timeout=600)
    gap = float(np.max(np.abs(_numbers(theirs) - _numbers(linux_runs[command]))))
    print(f"aarch64-linux under qemu against x86_64-linux, 5 s {command}: largest difference {gap:.2g}")
    assert gap < 1e-9, gap


@pytest.mark.long
@pytest.mark.parametrize("command", ["loop", "me-loop"])
def test_x86_64_windows_under_wine_agrees_with_x86_64_linux(native3_fmus, plans, linux_runs, command, tmp_path):
    need_tool(MINGW, "gcc-mingw-w64-x86-64")
    need_tool("wine", "wine64")
    with zipfile.ZipFile(native3_fmus / "UnicyclePlant.fmu") as zf:
        assert "binaries/x86_64-windows/UnicyclePlant.dll" in zf.namelist()
    exe = tmp_path / "host3.exe"
    r = subprocess.run([MINGW, "-std=c11", "-O2", "-Wall", "-Wno-format-truncation", "-DHOST_FMI3",
                        f"-I{hostlib.fmi_headers()}", "-o", str(exe), str(hostlib.HERE / "c_host.c"),
                        "-static-libgcc"], capture_output=True, text=True)
    assert r.returncode == 0, r.stderr
    env = dict(hostlib.CLEAN_ENV, WINEDEBUG="-all", WINEPREFIX=str(tmp_path / "wineprefix"))
    theirs = _run(["wine", exe, "Z:" + str(plans[2]), command, STEPS], env=env, timeout=600)
    gap = float(np.max(np.abs(_numbers(theirs) - _numbers(linux_runs[command]))))
    print(f"x86_64-windows under wine against x86_64-linux, 5 s {command}: largest difference {gap:.2g}")
    assert gap < 1e-9, gap
