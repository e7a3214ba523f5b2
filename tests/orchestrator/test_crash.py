"""A crashing FMU is named in one line (orchestrator/fmi_master/crash.c, crash.py): real crashes of a real FMU, each in
a fresh ``cdl-cosim run`` process, as a user meets them.

The FMU is our native plant compiled with ``crash_plant.c`` (the plant as it ships, crashing on purpose where
``CDL_TEST_CRASH`` says: a NULL write, a truncated file mapping, abort(), a floating-point trap, a trap instruction,
a stack overflow). Each run must print exactly one line on stderr naming the instance, its FMU file, the FMI
function and the time, no traceback, and end by the signal itself."""
import os
import re
import resource
import signal
import subprocess
import sys

import numpy as np
import pytest

from cdl_fmu import build
from cdl_fmu.fmi_layer import build as layer_build
from cdl_fmu.native import generated_headers
from orchestrator.fmi_master.compiled import _KIND, _ROLE

from ..helpers import MPIEXEC, faulty_scenario, needs_mpi

pytestmark = pytest.mark.integration

HERE = os.path.dirname(os.path.abspath(__file__))
#: CDL_TEST_CRASH's kinds and the signal each ends the run by
KINDS = {"segv": signal.SIGSEGV, "bus": signal.SIGBUS, "abort": signal.SIGABRT, "fpe": signal.SIGFPE,
         "ill": signal.SIGILL, "stack": signal.SIGSEGV}
WORDS = {signal.SIGSEGV: "SIGSEGV, segmentation fault", signal.SIGBUS: "SIGBUS, bus error",
         signal.SIGABRT: "SIGABRT, abort", signal.SIGFPE: "SIGFPE, floating-point exception",
         signal.SIGILL: "SIGILL, illegal instruction"}


def _crash_fmu(dest, fmi_version):
    """The native UnicyclePlant with crash_plant.c in place of plant.c, this machine's binary only."""
    folder = "linux64" if fmi_version == 2 else "x86_64-linux"
    target = layer_build.native_targets(fmi_version)[folder]
    work = dest.parent / f"binary{fmi_version}"
    gen = generated_headers(work / "generated")[0].parent
    out = work / folder / "cdlfmu_native.so"
    out.parent.mkdir(parents=True, exist_ok=True)
    sources = [os.path.join(HERE, "crash_plant.c") if s.name == "plant.c" else str(s)
               for s in (layer_build.NATIVE_SOURCES if fmi_version == 2 else layer_build.NATIVE_SOURCES3)]
    cmd = [layer_build._compiler(), *layer_build.NATIVE_CFLAGS, *target["cflags"], "-Werror",
           f"-I{layer_build._fmi_headers()}", f"-I{layer_build.HERE}", f"-I{layer_build.NATIVE}", f"-I{gen}",
           "-o", str(out), *sources, *target["ldflags"]]
    r = subprocess.run(cmd, capture_output=True, text=True)
    assert r.returncode == 0, r.stderr
    return build.build_script(build.PACKAGE_DIR / "slaves" / "unicycle_plant.py", dest, binary={folder: out},
                              quiet=True, flavour="native", fmi_version=fmi_version)


@pytest.fixture(scope="module")
def crash_fmus(tmp_path_factory, native_fmus, native3_fmus):
    if not sys.platform.startswith("linux"):
        pytest.skip("the crashing FMU is built for Linux")
    d = tmp_path_factory.mktemp("crash")
    return {2: _crash_fmu(d / "crash.fmu", 2), 3: _crash_fmu(d / "crash3.fmu", 3)}


def _no_core():
    resource.setrlimit(resource.RLIMIT_CORE, (0, 0))  # a crash on purpose leaves no core file behind


def _run(tmp_path, fmu, spec, *flags, fmus="", t_learn=1.0, env=None, launcher=()):
    """``cdl-cosim run`` of the two-vehicle scenario with ``fmu`` as the plant, crashing as ``spec`` says."""
    tmp_path.mkdir(parents=True, exist_ok=True)
    f = faulty_scenario(tmp_path, f'[fmus]\nplant = "{fmu}"\n{fmus}', t_learn=t_learn)
    out = tmp_path / "out"
    environment = dict(os.environ, CDL_TEST_CRASH=spec, **(env or {}))
    r = subprocess.run([*launcher, sys.executable, "-m", "orchestrator", "run", str(f), "--out", str(out), "--quiet",
                        "--no-figures", *flags], capture_output=True, text=True, env=environment, cwd=tmp_path,
                       timeout=300, preexec_fn=_no_core)
    return r, out


def _the_line(fmu, sig, function, instance, t):
    return (f"cdl-cosim: error: the FMU crashed ({WORDS[sig]}) in {function} of {instance} ({fmu}) at t={t} s")


def _assert_crashed(r, line, sig):
    """Exactly the one line on stderr, no traceback, and the process ended by the signal."""
    assert r.returncode == -sig, (r.returncode, r.stderr[-2000:])
    assert r.stderr.splitlines() == [line], r.stderr[-2000:]


def _assert_nothing_half_written(out, last=None):
    """What the crash leaves: the output folder holds no run (its lock is stale: released with the process), the
    staging folder the resolved scenario, whole, a metrics.json that claims no complete run, no weights, and the
    series as far as it was written: whole rows only (``last``: its last time)."""
    import json

    from orchestrator.scenario import load_scenario
    from orchestrator.series import read_series

    assert sorted(p.name for p in out.iterdir() if p.name != ".cdl-cosim.lock") == ["incomplete"]
    staged = out / "incomplete"
    assert load_scenario(staged / "scenario.toml").model.name == "faulty"
    assert json.loads((staged / "metrics.json").read_text())["complete"] is False
    assert not list(staged.glob("weights*"))
    t = read_series(staged / "learning.csv")["time"]
    assert (staged / "learning.csv").read_bytes().endswith(b"\n")
    if last is not None:
        assert t[-1] == pytest.approx(last) and np.array_equal(t, np.arange(len(t)) * 0.01)


@pytest.mark.parametrize("kind", list(KINDS))
def test_a_crash_in_an_fmu_is_one_line_and_ends_the_run_by_its_signal(tmp_path, crash_fmus, kind):
    r, out = _run(tmp_path, crash_fmus[2], f"{kind}:plant_2")
    _assert_crashed(r, _the_line(crash_fmus[2], KINDS[kind], "fmi2DoStep", "plant_2", "0.05"), KINDS[kind])
    _assert_nothing_half_written(out)


@pytest.mark.parametrize("loop", ["compiled", "interpreted"])
@pytest.mark.parametrize("fmi,interface", [(2, "cs"), (3, "cs"), (2, "me"), (3, "me")])
def test_every_loop_fmi_version_and_interface_name_the_call(tmp_path, crash_fmus, loop, fmi, interface):
    """Co-simulation crashes in the step from t = 0.05 s; model exchange in the derivatives at the last stage of the
    step from t = 0.048 s (its time reaches 0.05 s there), which the line names by the step's start."""
    fmus = f'flavour = "native"\nfmi_version = {fmi}\ninterface_type = "{interface}"\n'
    r, out = _run(tmp_path, crash_fmus[fmi], "segv:plant_2", "--loop", loop, fmus=fmus)
    function = {("cs", 2): "fmi2DoStep", ("cs", 3): "fmi3DoStep", ("me", 2): "fmi2GetDerivatives",
                ("me", 3): "fmi3GetContinuousStateDerivatives"}[interface, fmi]
    t = "0.05" if interface == "cs" else "0.048"
    _assert_crashed(r, _the_line(crash_fmus[fmi], signal.SIGSEGV, function, "plant_2", t), signal.SIGSEGV)
    _assert_nothing_half_written(out)


@pytest.mark.parametrize("fmi", [2, 3])
def test_cvode_names_the_calls_it_makes_itself(tmp_path, crash_fmus, fmi):
    """CVODE reads the FMUs' states itself (not through an op of the plan) where it restarts: at the W_bar window's
    start, a time event (0.5 s). A crash there names that call, not the op before it."""
    fmus = f'flavour = "native"\nfmi_version = {fmi}\ninterface_type = "me"\n'
    r, out = _run(tmp_path, crash_fmus[fmi], "segv:plant_2@0.1/states", "--integrator", "cvode", fmus=fmus)
    function = {2: "fmi2GetContinuousStates", 3: "fmi3GetContinuousStates"}[fmi]
    _assert_crashed(r, _the_line(crash_fmus[fmi], signal.SIGSEGV, function, "plant_2", "0.5"), signal.SIGSEGV)
    _assert_nothing_half_written(out)


def test_a_crash_while_the_instances_are_set_up_names_that_call(tmp_path, crash_fmus):
    r, out = _run(tmp_path, crash_fmus[2], "abort@init")
    line = _the_line(crash_fmus[2], signal.SIGABRT, "fmi2ExitInitializationMode", "plant_1", "0")
    _assert_crashed(r, line, signal.SIGABRT)


@pytest.mark.long
def test_every_run_names_its_crash(tmp_path, crash_fmus):
    """A crash reported one run in five is not reported: the same crash, several fresh processes."""
    for i in range(3):
        r, _ = _run(tmp_path / str(i), crash_fmus[2], "segv:plant_1")
        _assert_crashed(r, _the_line(crash_fmus[2], signal.SIGSEGV, "fmi2DoStep", "plant_1", "0.05"), signal.SIGSEGV)


@pytest.mark.soak
@pytest.mark.parametrize("kind", list(KINDS))
def test_every_run_names_its_crash_many_times(tmp_path, crash_fmus, kind):
    for i in range(10):
        r, _ = _run(tmp_path / str(i), crash_fmus[2], f"{kind}:plant_2", *(("--loop", "interpreted") if i % 2 else ()))
        _assert_crashed(r, _the_line(crash_fmus[2], KINDS[kind], "fmi2DoStep", "plant_2", "0.05"), KINDS[kind])


def test_what_a_crash_leaves_on_disk(tmp_path, crash_fmus):
    """A crash at 0.25 s, in the compiled loop's third block of 0.1 s: the rows of the two blocks before it are on
    disk, every one whole (the last at t = 0.19 s, the last recorded time of the second block), and nothing claims a
    complete run."""
    r, out = _run(tmp_path, crash_fmus[2], "segv:plant_2@0.25")
    _assert_crashed(r, _the_line(crash_fmus[2], signal.SIGSEGV, "fmi2DoStep", "plant_2", "0.25"), signal.SIGSEGV)
    _assert_nothing_half_written(out, last=0.19)


def test_pythons_faulthandler_follows_the_line(tmp_path, crash_fmus):
    """With Python's faulthandler on (PYTHONFAULTHANDLER=1), the line comes first, then its traceback, and the run
    still ends by the signal."""
    r, _ = _run(tmp_path, crash_fmus[2], "segv:plant_2", env={"PYTHONFAULTHANDLER": "1"})
    assert r.returncode == -signal.SIGSEGV, r.stderr[-2000:]
    lines = r.stderr.splitlines()
    assert lines[0] == _the_line(crash_fmus[2], signal.SIGSEGV, "fmi2DoStep", "plant_2", "0.05"), lines[:3]
    assert lines[1] == "Fatal Python error: Segmentation fault", lines[:3]
    assert any("compiled.py" in x and " in run" in x for x in lines), lines


def test_without_a_c_compiler_faulthandler_reports_the_crash(tmp_path, crash_fmus):
    """No C compiler, no compiled loop and no handler of ours: the interpreted loop runs (one note) and Python's
    faulthandler reports the crash, its traceback naming the master's step call but not the instance."""
    empty = tmp_path / "bin"
    empty.mkdir()
    env = {"PATH": str(empty), "CC": ""}
    r, _ = _run(tmp_path, crash_fmus[2], "segv:plant_2", env=env)
    assert r.returncode == -signal.SIGSEGV, r.stderr[-2000:]
    lines = r.stderr.splitlines()
    assert lines[0].startswith("cdl-cosim: the interpreted stepping loop runs (no C compiler found"), lines[:3]
    assert lines[1] == "Fatal Python error: Segmentation fault", lines[:3]
    assert any("instances.py" in x and " in step" in x for x in lines), lines
    assert "cdl-cosim: error: the FMU crashed" not in r.stderr


@needs_mpi
def test_under_mpi_the_crashing_rank_names_it_and_the_launcher_ends_the_others(tmp_path, crash_fmus):
    r, out = _run(tmp_path, crash_fmus[2], "segv:plant_2", "--distributed", launcher=(MPIEXEC, "-n", "2"))
    assert r.returncode != 0, r.stderr[-2000:]
    line = _the_line(crash_fmus[2], signal.SIGSEGV, "fmi2DoStep", "plant_2", "0.05")
    assert r.stderr.splitlines().count(line) == 1, r.stderr[-3000:]
    assert [x for x in r.stderr.splitlines() if x.startswith("cdl-cosim:")] == [line], r.stderr[-3000:]
    assert "Traceback" not in r.stderr


CHAINING = """
import faulthandler, signal
from orchestrator.fmi_master import compiled, crash
lib = compiled.library()
assert not faulthandler.is_enabled()
assert crash.install(lib) and all(crash.active(s) for s in (signal.SIGSEGV, signal.SIGBUS, signal.SIGABRT,
                                                           signal.SIGFPE, signal.SIGILL))
faulthandler.enable()  # a handler installed after ours: in front of it (and chaining to it)
assert not crash.active(signal.SIGSEGV)
crash.install(lib)  # the next set-up leaves it in front
assert not crash.active(signal.SIGSEGV)
faulthandler.disable()  # puts back what it found: ours
assert crash.active(signal.SIGSEGV)
signal.signal(signal.SIGSEGV, signal.SIG_DFL)  # the default action back in place of ours
assert not crash.active(signal.SIGSEGV)
crash.install(lib)  # ours again
assert crash.active(signal.SIGSEGV)
print("chained")
"""


def test_the_handler_stays_behind_a_later_one_and_returns_in_place_of_the_default(tmp_path, fmu_cache):
    r = subprocess.run([sys.executable, "-c", CHAINING], capture_output=True, text=True, cwd=tmp_path, timeout=120)
    assert r.returncode == 0 and r.stdout.strip() == "chained", (r.returncode, r.stdout, r.stderr)


# ------------------------------------------------------------------ the line itself, in this process
def test_the_line_names_the_call_under_way_and_formats_the_time(fmu_cache):
    """The handler's line from the breadcrumb, without a crash (crash.line): a call of the Python side, the point and
    step it is at, the time to the nanosecond without trailing zeros, and no line outside any call."""
    from orchestrator.fmi_master import compiled, crash

    assert crash.install(compiled.library())
    me = crash.instance("plant_7", "/p/Plant.fmu")
    other = crash.instance("observer_7", "/p/Observer.fmu")
    saved = bytes(crash.CALL.cast("B"))
    try:
        crash.CALL[0] = 0
        assert crash.line(signal.SIGSEGV) == ""  # no FMU call under way: no line
        for k, h, t in ((26, 0.002, "0.052"), (0, 0.001, "0"), (200000, 0.001, "200"), (3, 0.5, "1.5"),
                        (7, 1e-9, "0.000000007")):
            crash.CALL[0] = crash.site(me, "fmi2DoStep")
            crash.CALL[1] = k
            crash.STEP[2] = h
            assert crash.line(signal.SIGFPE) == ("cdl-cosim: error: the FMU crashed (SIGFPE, floating-point exception) "
                                                 f"in fmi2DoStep of plant_7 (/p/Plant.fmu) at t={t} s\n")
        crash.CALL[0] = crash.site(other, "fmi3GetFloat64")
        assert "in fmi3GetFloat64 of observer_7 (/p/Observer.fmu)" in crash.line(signal.SIGBUS)
    finally:
        crash.CALL.cast("B")[:] = saved


@pytest.mark.parametrize("interface", ["cs", "me"])
def test_the_compiled_loop_names_its_ops_from_the_plan(tmp_path, native_fmus, interface):
    """The compiled loop's tables (crash.Plan): each op row names its own instance and FMI function, the step
    program's rows the step's start t_{k-1}, the rows of no FMU call the loop itself, and an events row the call of
    the instance whose event is handled."""
    from orchestrator.fleet import phase_structure
    from orchestrator.fmi_master import crash
    from orchestrator.fmi_master.compiled import CompiledLoop
    from orchestrator.fmi_master.execution import Execution
    from orchestrator.fmu_cache import load_models
    from orchestrator.scenario import load_scenario

    rs = load_scenario(faulty_scenario(tmp_path, f'[fmus]\nflavour = "native"\ninterface_type = "{interface}"\n'))
    structure = phase_structure(rs, 0.01, learning=True, references=rs.reference)
    saved = bytes(crash.CALL.cast("B"))
    with Execution(structure, load_models(rs, quiet=True), interface) as ex:
        loop = CompiledLoop(ex.algorithm("feedthrough"), [])
        plan, ops = loop._crash, loop._ops
        members = [i for g in loop.groups for i in ex.wiring.system.members[g]]
        first, n = plan.c.step_first, plan.c.step_n
        seen = set()
        try:
            plan.running(0.002)
            crash.CALL[1] = 10
            for row in range(len(ops)):
                crash.CALL[3] = ops.ctypes.data + row * ops.strides[0]
                text = crash.line(signal.SIGSEGV)
                t = "0.018" if first <= row < first + n else "0.02"
                assert text.endswith(f" at t={t} s\n"), (row, text)
                kind = list(_KIND)[int(loop._op_kind[row])]
                if kind == "events":
                    crash.CALL[5], crash.CALL[6] = 1, 1  # the second instance, its discrete states
                    text = crash.line(signal.SIGSEGV)
                    assert f"in {members[1].POINTERS['events']} of {members[1].name} (" in text, text
                    crash.CALL[5] = len(members)  # no instance of this loop: no name read out of its tables
                    assert "in its compiled loop, outside any FMU call" in crash.line(signal.SIGSEGV)
                elif plan.site[row] == 0:
                    assert "the master crashed (SIGSEGV, segmentation fault) in its compiled loop, outside any FMU " \
                           "call," in text, text
                else:
                    inst = members[int(ops[row, 1])]
                    function = inst.POINTERS[_ROLE[kind]]
                    assert f"the FMU crashed (SIGSEGV, segmentation fault) in {function} of {inst.name} " \
                           f"({inst.model.path}) at" in text, (row, text)
                seen.add(kind)
        finally:
            crash.CALL.cast("B")[:] = saved
            plan.stopped()
    assert {"read", "write", "copy"} <= seen and ("step" in seen) == (interface == "cs")
    assert ({"derivs", "states", "time", "events"} <= seen) == (interface == "me")



def test_a_run_that_crashed_resumes_from_its_last_checkpoint(tmp_path, crash_fmus):
    """The same crash at 0.25 s with checkpoints every 0.1 s: the run resumes from its last committed checkpoint, at
    0.2 s (or at 0.1 s, when the crash came while the thread was still writing the one at 0.2 s; the FMU, no longer
    told to crash, runs on) and its files are those of a run that never crashed."""
    from .test_checkpoints import assert_same_run

    r, out = _run(tmp_path / "crashed", crash_fmus[2], "segv:plant_2@0.25", "--checkpoint-every", "0.1")
    _assert_crashed(r, _the_line(crash_fmus[2], signal.SIGSEGV, "fmi2DoStep", "plant_2", "0.25"), signal.SIGSEGV)
    r, ref = _run(tmp_path / "reference", crash_fmus[2], "", "--checkpoint-every", "0.1")
    assert r.returncode == 0, r.stderr
    r, _ = _run(tmp_path / "crashed", crash_fmus[2], "", "--checkpoint-every", "0.1", "--resume")
    assert r.returncode == 0, r.stderr
    assert re.search(r"resuming from the checkpoint at t=0\.[12] s of the learning phase", r.stderr), r.stderr
    assert_same_run(ref, out)
