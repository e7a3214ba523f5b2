"""The native FMUs on every platform a user has: win64 (cross-compiled with mingw-w64, run here under wine by a
win64 build of the C test host), and sources/ that a tool compiles itself (fmpy's own build support), judged by the
processes' exits and their numbers against the linux64 binary."""
import re
import shutil
import subprocess
import zipfile
from pathlib import Path

import numpy as np
import pytest

from ..tools import need_tool
from . import hostlib

pytestmark = pytest.mark.integration
HERE = Path(__file__).resolve().parent
MINGW = "x86_64-w64-mingw32-gcc"
STEPS = 5000  # 5 s of one vehicle's closed loop at 1 ms


def _compile(cc, out, *extra):
    """The C test host (c_host.c, portable) for linux64 (the system compiler) or win64 (mingw-w64)."""
    cmd = [cc, "-std=c11", "-O2", "-Wall", "-Wno-format-truncation", f"-I{hostlib.fmi_headers()}", "-o", str(out),
           str(HERE / "c_host.c"), *extra]
    r = subprocess.run(cmd, capture_output=True, text=True)
    assert r.returncode == 0, r.stderr
    return out


@pytest.fixture(scope="module")
def plans(native_fmus, tmp_path_factory):
    """The plan of the native loop, with Unix paths (linux64) and with the drive Z: wine maps / to."""
    work = tmp_path_factory.mktemp("native_plan")
    plan = hostlib.write_plan(native_fmus, work, hostlib.BY_FLAVOUR["native"])
    win = work / "plan_win.txt"
    win.write_text(re.sub(r"^(fmu \w+ )/", r"\1Z:/", plan.read_text(), flags=re.MULTILINE))
    return plan, win


@pytest.fixture(scope="module")
def wine_env(tmp_path_factory):
    need_tool(MINGW, "gcc-mingw-w64-x86-64")
    need_tool("wine", "wine64")
    env = dict(hostlib.CLEAN_ENV, WINEDEBUG="-all", WINEPREFIX=str(tmp_path_factory.mktemp("wineprefix")))
    return env


def _wine(exe, args, env, timeout=300):
    return subprocess.run(["wine", str(exe), *map(str, args)], capture_output=True, text=True, env=env,
                          timeout=timeout)


def test_win64_dlls_are_built_and_import_only_the_system(native_fmus, wine_env, tmp_path):
    """Every native FMU carries binaries/win64/<Model>.dll, exporting the FMI functions and importing only
    KERNEL32.dll and the C runtime (libgcc linked statically, no libwinpthread)."""
    objdump = need_tool("x86_64-w64-mingw32-objdump", "binutils-mingw-w64-x86-64")
    for f in sorted(native_fmus.glob("*.fmu")):
        with zipfile.ZipFile(f) as zf:
            dll = zf.read(f"binaries/win64/{f.stem}.dll")
        (tmp_path / "x.dll").write_bytes(dll)
        out = subprocess.run([objdump, "-p", str(tmp_path / "x.dll")], capture_output=True, text=True).stdout
        imports = sorted(set(re.findall(r"DLL Name: (\S+)", out)))
        assert imports == ["KERNEL32.dll", "msvcrt.dll"], (f.name, imports)
        assert "fmi2DoStep" in out and "fmi2Instantiate" in out


def _linux_against_wine(plans, wine_env, tmp_path, command: str, wine_runs: int) -> float:
    """The largest difference between the C host's ``command`` loop on linux64 and (``wine_runs`` times, each
    exiting 0 with the same numbers) on the win64 DLLs under wine."""
    plan, win_plan = plans
    linux = _compile("cc", tmp_path / "host", "-ldl", "-lpthread")
    exe = _compile(MINGW, tmp_path / "host.exe", "-static-libgcc")
    r = subprocess.run([str(linux), str(plan), command, str(STEPS)], capture_output=True, text=True, timeout=120,
                       env=hostlib.CLEAN_ENV)
    assert r.returncode == 0, r.stderr[-2000:]
    ours = np.array([[float(x) for x in line.split()] for line in r.stdout.splitlines()])
    assert ours.shape == (STEPS // 50, 6) and np.max(np.abs(ours[:, 1:3])) > 0.5  # the vehicle moved
    runs = []
    for _ in range(wine_runs):
        w = _wine(exe, ["Z:" + str(win_plan), command, STEPS], wine_env)
        assert w.returncode == 0, (w.returncode, w.stderr[-2000:])
        runs.append(w.stdout)
    assert all(run == runs[0] for run in runs)
    theirs = np.array([[float(x) for x in line.split()] for line in runs[0].splitlines()])
    assert theirs.shape == ours.shape
    return float(np.max(np.abs(theirs - ours)))


@pytest.mark.long
def test_win64_closed_loop_under_wine_agrees_with_linux64(plans, wine_env, tmp_path):
    """One vehicle's closed loop for 5 s in a win64 host under wine with the win64 DLLs, against the same host
    and loop on linux64: within 1e-9 (the two C runtimes' exp, sin and cos may differ in the last bit). Two
    runs under wine, each exiting 0 with the same numbers."""
    gap = _linux_against_wine(plans, wine_env, tmp_path, "loop", 2)
    print(f"win64 under wine against linux64, 5 s closed loop: largest difference {gap:.2g}")  # shown with -s
    assert gap < 1e-9, gap


@pytest.mark.long
def test_win64_model_exchange_loop_under_wine_agrees_with_linux64(plans, wine_env, tmp_path):
    """The same closed loop as model exchange (the host integrates the FMUs with RK4 at 1 ms through
    fmi2GetDerivatives) with the win64 DLLs under wine, against linux64: within 1e-9."""
    gap = _linux_against_wine(plans, wine_env, tmp_path, "me-loop", 1)
    print(f"win64 under wine against linux64, 5 s model-exchange loop: largest difference {gap:.2g}")
    assert gap < 1e-9, gap


@pytest.mark.long
def test_win64_misuse_is_an_error_under_wine(plans, wine_env, tmp_path):
    """A subset of the misuse catalogue on the win64 DLL: wrong state, unknown value reference, NULL pointers,
    garbage and invented states, a NULL instance: fmi2Error each, and the FMU still works after them."""
    _, win_plan = plans
    exe = _compile(MINGW, tmp_path / "host.exe", "-static-libgcc")
    r = _wine(exe, ["Z:" + str(win_plan), "misuse"], wine_env)
    assert r.returncode == 0, (r.returncode, r.stderr[-2000:])
    got = dict(line.split() for line in r.stdout.splitlines())
    assert got.pop("works_after") == "0"
    assert set(got) == {"exit_init_before_enter", "unknown_value_reference", "null_value_array",
                        "null_state_pointer", "garbage_state", "invented_state", "null_instance"}
    assert set(got.values()) == {"3"}, got
    assert "no Real variable has value reference 987654" in r.stderr  # logged as "%s", as on Linux


@pytest.mark.long
def test_sources_compile_with_fmpys_build_support_and_run(native_fmus, tmp_path):
    """A tool that compiles FMUs itself: sources/ and buildDescription.xml, built by fmpy's own CMake support
    into binaries/linux64 of the extracted archive, run by fmpy.simulate_fmu, agree with the shipped binary."""
    need_tool("cmake", "cmake")
    from fmpy import simulate_fmu
    from fmpy.build import build_platform_binary

    fmu = native_fmus / "UnicyclePlant.fmu"
    d = tmp_path / "unzipped"
    with zipfile.ZipFile(fmu) as zf:
        zf.extractall(d)
    shutil.rmtree(d / "binaries")
    build_platform_binary(d)
    assert (d / "binaries" / "linux64" / "UnicyclePlant.so").is_file()
    start = {"tau_right": 0.05, "tau_left": 0.02}
    built = simulate_fmu(str(d), stop_time=0.5, output_interval=0.01, start_values=start)
    shipped = simulate_fmu(str(fmu), stop_time=0.5, output_interval=0.01, start_values=start)
    for name in ("x", "y", "theta", "v", "omega"):
        np.testing.assert_allclose(built[name], shipped[name], rtol=1e-13, atol=1e-15)
    assert built["x"][-1] > 0.0
