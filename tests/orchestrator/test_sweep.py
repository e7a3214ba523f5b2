"""``cdl-cosim sweep`` end to end: rows, figures, resume, bad --set, SIGINT, and under mpiexec -n 2."""
import csv
import json
import signal
import subprocess
import sys
import time

import pytest

from orchestrator.sweep import SweepError, parse_set

from ..helpers import MPIEXEC, cli, mpirun, needs_mpi

pytestmark = pytest.mark.integration
GRID = ["--set", "observer.eps=0.005,0.02", "--set", "controller.Ku=1,2"]
TINY = ["--set", "simulation.t_learn=0.4", "--set", "simulation.wbar_window=0.2", "--set", "simulation.t_exp=0.2"]


def _rows(path):
    with open(path) as f:
        return list(csv.DictReader(f))


@pytest.mark.long
def test_a_2x2_grid_end_to_end_and_resume(tmp_path, fmu_cache):
    out = tmp_path / "sw"
    r = cli("sweep", "pair", *GRID, *TINY, "--jobs", "2", "--out", out, "--quiet")
    assert r.returncode == 0, r.stderr
    rows = _rows(out / "sweep.csv")
    assert [(float(x["observer.eps"]), float(x["controller.Ku"])) for x in rows] == \
        [(0.005, 1.0), (0.005, 2.0), (0.02, 1.0), (0.02, 2.0)]
    for x in rows:  # each row is its point's own run
        m = json.loads((out / f"p{int(x['point']):03d}" / "metrics.json").read_text())
        assert x["complete"] == "True"
        assert float(x["learning_tracking_rms_max"]) == max(m["learning"]["tracking_rms"])
        assert float(x["experience_tracking_rms_mean"]) == pytest.approx(sum(m["experience"]["tracking_rms"]) / 2)
    assert len({x["learning_observer_rms_v_max"] for x in rows}) == 4  # the settings did reach the runs
    assert (out / "sweep_learning_tracking_rms_max.png").stat().st_size > 10_000
    before = {p.name: (p / "metrics.json").stat().st_mtime_ns for p in out.glob("p*")}
    text = (out / "sweep.csv").read_text()
    import shutil

    shutil.rmtree(out / "p002")
    r = cli("sweep", "pair", *GRID, *TINY, "--jobs", "2", "--out", out, "--quiet")
    assert r.returncode == 0, r.stderr
    after = {p.name: (p / "metrics.json").stat().st_mtime_ns for p in out.glob("p*")}
    assert {k for k in after if after[k] != before.get(k)} == {"p002"}  # only the missing point ran
    assert (out / "sweep.csv").read_text() == text  # and gave the same row


@pytest.mark.parametrize("sets,needle", [
    (["observer.epz=0.01"], "observer has no parameter 'epz'"),
    (["observer.eps=abc"], "'abc' is not a number"),
    (["observer.eps=logspace(1,2)"], "unknown range"),
    (["observer.eps=linspace(0.1,0.2,2.5)"], "whole number"),
    (["controller.degree=1,2"], "set by the master"),
    (["wheels.count=4"], "not one of simulation"),
    (["simulation.colour=1"], "simulation has no 'colour'"),
    (["observer.eps"], "expected KEY=VALUES"),
    (["observer.eps=0.01,-0.01"], "eps"),  # out of the domain: found when the point is built
    (["simulation.step=0.003"], "multiple of the step"),
])
def test_a_bad_set_is_one_line_and_exit_2_before_anything_runs(tmp_path, sets, needle):
    args = [a for s in sets for a in ("--set", s)]
    r = cli("sweep", "pair", *args, "--out", tmp_path / "sw")
    assert r.returncode == 2, (r.returncode, r.stderr)
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1 and needle in lines[0] and "Traceback" not in r.stderr, r.stderr
    assert not (tmp_path / "sw").exists()


def test_parse_set_ranges():
    assert parse_set("observer.eps=logspace(-3,-1,3)") == ("observer.eps", [0.001, 0.01, 0.1])
    assert parse_set("plant.m=linspace(1, 2, 3)") == ("plant.m", [1.0, 1.5, 2.0])
    with pytest.raises(SweepError, match=r"simulation.step=0,0.001: must be a finite number > 0 \(got 0\)"):
        parse_set("simulation.step=0,0.001")  # the domain of --step, the same words
    with pytest.raises(SweepError, match=r"must be a whole number >= 0 \(got 1.5\)"):
        parse_set("sensor.latency=1,1.5")
    assert parse_set("sensor.latency=1,2") == ("sensor.latency", [1.0, 2.0])
    with pytest.raises(SweepError, match="repeated"):
        parse_set("plant.m=1,1")


@pytest.mark.long
def test_sigint_keeps_the_finished_points_and_a_rerun_completes(tmp_path, fmu_cache):
    out = tmp_path / "sw"
    args = [sys.executable, "-m", "orchestrator", "sweep", "pair", "--set", "controller.Ku=1,2,3",
            "--set", "simulation.t_learn=6", "--set", "simulation.wbar_window=1", "--set", "simulation.t_exp=0.2",
            "--jobs", "1", "--out", str(out), "--quiet"]
    p = subprocess.Popen(args, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    deadline = time.time() + 240
    while time.time() < deadline:  # wait for the first point to finish
        m = out / "p000" / "metrics.json"
        if m.exists() and json.loads(m.read_text()).get("complete"):
            break
        time.sleep(0.2)
    time.sleep(0.5)
    p.send_signal(signal.SIGINT)
    _, err = p.communicate(timeout=120)
    assert p.returncode == 130, err
    rows = _rows(out / "sweep.csv")
    assert rows[0]["complete"] == "True" and rows[-1]["complete"] == "False"
    stamp = (out / "p000" / "metrics.json").stat().st_mtime_ns
    r = subprocess.run(args, capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stderr
    assert all(x["complete"] == "True" for x in _rows(out / "sweep.csv"))
    assert (out / "p000" / "metrics.json").stat().st_mtime_ns == stamp  # not run again


@pytest.mark.long
@needs_mpi
def test_distributed_sweep_gives_the_same_rows(tmp_path, fmu_cache):
    r = cli("sweep", "pair", *GRID, *TINY, "--jobs", "1", "--out", tmp_path / "local", "--quiet")
    assert r.returncode == 0, r.stderr
    r = mpirun(2, "sweep", "pair", *GRID, *TINY, "--jobs", "1", "--out", tmp_path / "dist", "--quiet",
               "--distributed")
    assert r.returncode == 0, r.stderr
    assert (tmp_path / "dist" / "sweep.csv").read_text() == (tmp_path / "local" / "sweep.csv").read_text()
    assert MPIEXEC is not None
