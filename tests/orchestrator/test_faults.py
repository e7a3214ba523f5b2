"""Faults mid-run and FMU files that are wrong: real faulty FMUs, real subprocesses, real signals."""
import json
import re
import signal
import subprocess
import sys
import time
import zipfile

import numpy as np
import pytest

from cdl_fmu.build import build_script

from ..helpers import FAULTY, assert_bad, cli
from ..helpers import faulty_scenario as _scenario

pytestmark = pytest.mark.integration

@pytest.fixture(scope="module")
def faulty(tmp_path_factory, fmu_cache):
    d = tmp_path_factory.mktemp("faulty")
    out = {}
    for fault in ("raise", "nan", "discard"):
        script = d / f"faulty_plant_{fault}.py"
        script.write_text(FAULTY.format(fault=fault))
        out[fault] = build_script(script, d / f"faulty_{fault}.fmu")
    return out


def _assert_incomplete(out, r, *needles, code=1):
    """An incomplete run's one line and its files: in the output folder's staging folder (the folder itself holds
    no half run)."""
    assert r.returncode == code, (r.returncode, r.stdout, r.stderr)
    assert "Traceback" not in r.stderr
    assert f"are in {out / 'incomplete'}" in r.stderr, r.stderr
    assert sorted(p.name for p in out.iterdir()) == ["incomplete"]
    out = out / "incomplete"
    m = json.loads((out / "metrics.json").read_text())
    assert m["complete"] is False
    for n in needles:
        assert n in m["reason"], m["reason"]
        assert n in r.stderr
    rows = np.loadtxt(out / "learning.csv", delimiter=",", skiprows=1, ndmin=2)
    assert rows.shape[0] > 1  # what was recorded up to the fault is on disk
    assert not (out / "weights.npz").exists()  # nothing that looks like a finished learning run
    return m, rows


@pytest.mark.parametrize("fault,needle", [("raise", "deliberate failure"), ("nan", "not finite"),
                                          ("discard", "discard")])
def test_faulty_plant_stops_the_run_within_a_step(tmp_path, faulty, fault, needle):
    f = _scenario(tmp_path, f'[fmus]\nplant = "{faulty[fault]}"\n')
    out = tmp_path / "out"
    r = cli("run", f, "--out", out, "--quiet")
    m, rows = _assert_incomplete(out, r, "plant_1", needle)
    assert rows[-1, 0] <= 0.05 + 0.002 + 1e-9  # stopped within one step of the fault
    assert "t=0.05" in m["reason"] or "t=0.052" in m["reason"]
    assert len(re.findall(r"\bt=", m["reason"])) == 1, m["reason"]  # the time named once


def test_both_loops_abort_with_the_same_message(tmp_path, faulty):
    """The compiled loop and the interpreted loop abort alike: the instance, the FMI function or variable, the FMU's
    own message and the time, word for word, and the same rows recorded up to there."""
    from orchestrator.fleet import run_cosim_phase
    from orchestrator.fmu_cache import load_models
    from orchestrator.scenario import load_scenario

    for fault in ("raise", "nan", "discard"):
        rs = load_scenario(_scenario(tmp_path, f'[fmus]\nplant = "{faulty[fault]}"\n'))
        models = load_models(rs, quiet=True)
        a, b = (run_cosim_phase(rs, models, 0.2, learning=True, references=rs.reference, loop=loop)
                for loop in ("compiled", "interpreted"))
        assert not a.complete and a.reason == b.reason and "plant_1" in a.reason, (a.reason, b.reason)
        assert a.steps == b.steps
        for c in a.series:
            assert np.array_equal(a.series[c], b.series[c]), (fault, c)


def test_an_observer_solver_step_beyond_its_stability_limit_is_refused_at_initialization(tmp_path):
    # an observer 10x faster than its 1 ms internal step: its RK4 would be unstable. The FMU refuses its
    # parameters at initialization and says why and what to set, rather than let the loop diverge
    f = _scenario(tmp_path, "[parameters]\nobserver = { eps = 0.0002 }\n")
    r = cli("run", f, "--out", tmp_path / "out", "--quiet")
    assert_bad(r, "observer_1", "stability limit", "solver_step")
    assert not (tmp_path / "out").exists()
    # with an internal step inside the limit, the same communication step runs
    f = _scenario(tmp_path, "[parameters]\nobserver = { eps = 0.0002, solver_step = 0.0004 }\n")
    r = cli("run", f, "--out", tmp_path / "ok", "--quiet", "--no-figures")
    assert r.returncode == 0, r.stderr


def test_the_monolithic_engine_refuses_an_internal_step_it_does_not_have(tmp_path):
    """A scenario that sets an FMU's solver_step runs by co-simulation only: --engine monolithic says so in one
    line, exit 2, nothing written."""
    f = _scenario(tmp_path, "[parameters]\nobserver = { solver_step = 0.0005 }\n")
    r = cli("run", f, "--out", tmp_path / "mono", "--quiet", "--engine", "monolithic")
    assert_bad(r, "observer.solver_step", "--engine monolithic", "--engine cosim")
    assert not (tmp_path / "mono").exists()


def test_diverging_closed_loop_is_caught(tmp_path):
    # the same loop on the monolithic engine diverges, and the master's own check stops it
    f = _scenario(tmp_path, "[parameters]\nobserver = { eps = 0.0002 }\n")
    out = tmp_path / "out"
    r = cli("run", f, "--out", out, "--quiet", "--engine", "monolithic")
    _assert_incomplete(out, r, "not finite")


@pytest.mark.parametrize("sig,code", [(signal.SIGINT, 130), (signal.SIGTERM, 143)])
def test_signals_stop_the_run_and_keep_what_was_recorded(tmp_path, fmu_cache, sig, code):
    # long enough (about 25 s of stepping) that a loaded machine cannot finish it before the signal comes: 200 s, about
    # 2.5 s of stepping, could end while this process waited for its turn
    f = _scenario(tmp_path, t_learn=2000.0)
    out = tmp_path / "out"
    p = subprocess.Popen([sys.executable, "-m", "orchestrator", "run", str(f), "--out", str(out), "--quiet"],
                         stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    deadline = time.time() + 60
    series = out / "incomplete" / "learning.csv"
    while not (series.exists() and series.read_bytes().count(b"\n") > 3) and time.time() < deadline:
        time.sleep(0.05)  # the run is stepping: its series has rows on disk
    time.sleep(0.5)
    p.send_signal(sig)
    stdout, stderr = p.communicate(timeout=60)
    r = subprocess.CompletedProcess(p.args, p.returncode, stdout, stderr)
    m, rows = _assert_incomplete(out, r, "interrupted by " + signal.Signals(sig).name, code=code)
    assert 0 < rows[-1, 0] < 2000.0


def _zip(path, members):
    with zipfile.ZipFile(path, "w") as zf:
        for name, data in members.items():
            zf.writestr(name, data)
    return path


@pytest.mark.long
def test_bad_fmu_files(tmp_path, fmu_cache):
    plant = fmu_cache / "UnicyclePlant.fmu"
    with zipfile.ZipFile(plant) as zf:
        md = zf.read("modelDescription.xml").decode()
        members = {n: zf.read(n) for n in zf.namelist()}
    cases = {
        "missing": (tmp_path / "nope.fmu", "no such FMU file"),
        "not_zip": (tmp_path / "junk.fmu", "not a zip archive"),
        "no_md": (_zip(tmp_path / "nomd.fmu", {"resources/x.txt": "x"}), "no modelDescription.xml"),
        "fmi1": (_zip(tmp_path / "fmi1.fmu", dict(members, **{"modelDescription.xml":
                                                              md.replace('fmiVersion="2.0"', 'fmiVersion="1.0"')})),
                 "FMI version 1.0"),
        "me_only": (_zip(tmp_path / "me.fmu", dict(members, **{"modelDescription.xml":
                         md.replace("<CoSimulation", "<ModelExchange").replace("</CoSimulation", "</ModelExchange")})),
                    "not a co-simulation FMU"),
        "wrong_fmu": (fmu_cache / "EllipseReference.fmu", "FMU 'EllipseReference' has no variable"),
        "escape": (_zip(tmp_path / "escape.fmu", dict(members, **{"../../evil.txt": "x"})), "outside its directory"),
    }
    (tmp_path / "junk.fmu").write_bytes(b"definitely not a zip")
    for case, (path, needle) in cases.items():
        f = _scenario(tmp_path, f'[fmus]\nplant = "{path}"\n')
        out = tmp_path / f"out_{case}"
        r = cli("run", f, "--out", out, "--quiet")
        assert_bad(r, needle)
        assert not out.exists(), case
    assert not (tmp_path.parent / "evil.txt").exists()


def test_guid_pinning(tmp_path, fmu_cache):
    f = _scenario(tmp_path, '[fmus]\nguids = { plant = "not-the-guid" }\n')
    r = cli("run", f, "--out", tmp_path / "out", "--quiet")
    assert_bad(r, "GUID", "fmus.guids.plant")


def test_scenario_paths_resolve_relative_to_the_scenario_file(tmp_path, fmu_cache):
    import shutil

    (tmp_path / "sub" / "my_fmus").mkdir(parents=True)
    shutil.copy(fmu_cache / "UnicyclePlant.fmu", tmp_path / "sub" / "my_fmus" / "P.fmu")
    f = _scenario(tmp_path / "sub", '[fmus]\nplant = "my_fmus/P.fmu"\n')
    r = cli("run", f, "--out", tmp_path / "out", "--quiet", "--no-figures", "--t-learn", "0.1", "--window",
            "0.05", "--t-exp", "0.02", cwd=tmp_path)  # run from elsewhere
    assert r.returncode == 0, r.stderr
    text = (tmp_path / "out" / "scenario.toml").read_text()
    assert str(tmp_path / "sub" / "my_fmus" / "P.fmu") in text  # resolved to an absolute path
