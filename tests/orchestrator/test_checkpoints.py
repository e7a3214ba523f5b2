"""Long runs that survive anything, tried as a user would with the real CLI: runs killed with -9 at random moments
(during checkpoints too, several times in one run) and resumed until they finish give the uninterrupted run's files
(CSV byte for byte, Parquet the same values in the same order, weights.npz bit for bit, metrics.json but its measured
times: wall_time_s, CVODE's time_s) for the loops, stepping algorithms, interfaces, FMI versions, flavours, a fleet
with sensors, the ablation and a Parquet fleet; SIGTERM, SIGUSR1 and SIGINT stop within seconds at a resumable
checkpoint; corrupt, torn and mismatched checkpoints; an FMU that cannot serialise its state; a sweep's point
resumed."""
import json
import random
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from ..helpers import GOOD, assert_cli_error, cli, unserialisable_fmu, without_times

pytestmark = pytest.mark.integration

#: a short run with many checkpoints: 1.5 s of learning, 0.5 s of experience, a checkpoint every 0.25 s
RUN = ["--t-learn", "1.5", "--window", "0.5", "--t-exp", "0.5", "--quiet", "--no-figures"]
EVERY = ["--checkpoint-every", "0.25"]


def _start(*args):
    return subprocess.Popen([sys.executable, "-m", "orchestrator", *map(str, args)], stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True)


def _committed(out: Path) -> list:
    folder = out / "incomplete" / "checkpoints"
    return sorted(p.parent.name for p in folder.glob("*/manifest.json")) if folder.is_dir() else []


def _in_checkpoint(out: Path) -> bool:
    """A checkpoint is being written: a rank's file under its temporary name."""
    return any((out / "incomplete" / "checkpoints").glob("*/.rank-*.part*"))


def kill_and_resume(out: Path, args, kills: int, rng: random.Random, during: bool = False, timeout: float = 120):
    """Run ``cdl-cosim run ARGS --resume`` into ``out``, killing it with SIGKILL ``kills`` times at random moments
    after it has committed a new checkpoint (with ``during``, the first kill while it writes one), then once more
    to its end; returns the final process's stderr."""
    killed = 0
    while True:
        seen = set(_committed(out))
        p = _start("run", *args, "--out", out, "--resume")
        if killed < kills:
            deadline = time.time() + timeout
            if during and killed == 0:
                while p.poll() is None and not _in_checkpoint(out) and time.time() < deadline:
                    time.sleep(0.001)
            else:
                while p.poll() is None and not set(_committed(out)) - seen and time.time() < deadline:
                    time.sleep(0.01)
                time.sleep(rng.uniform(0.0, 0.4))
            if p.poll() is None:
                p.kill()
                p.communicate()
                killed += 1
                continue
        _, err = p.communicate(timeout=timeout)
        assert p.returncode == 0, err
        return err


def assert_same_run(ref: Path, out: Path, ignore=("wall_time_s",)) -> None:
    """The files of two runs as the issue says: CSV byte for byte, Parquet the same values in the same order,
    weights.npz bit for bit, metrics.json the same but its wall time and CVODE's time split (and what ``ignore``
    names)."""
    import pyarrow.dataset as ds

    names = sorted(p.name for p in ref.iterdir())
    assert names == sorted(p.name for p in out.iterdir()), (names, sorted(p.name for p in out.iterdir()))
    for name in names:
        a, b = ref / name, out / name
        if name == "metrics.json":
            ma, mb = without_times(json.loads(a.read_text())), without_times(json.loads(b.read_text()))
            for key in ignore:
                ma.pop(key, None)
                mb.pop(key, None)
            assert ma == mb
        elif name.endswith(".parquet"):
            ta, tb = ds.dataset(str(a)).to_table(), ds.dataset(str(b)).to_table()
            assert ta.equals(tb), name
        elif name.endswith(".npz"):
            with np.load(a) as za, np.load(b) as zb:
                assert za.files == zb.files
                for k in za.files:
                    assert np.array_equal(za[k], zb[k]), (name, k)
        elif a.is_file():
            assert a.read_bytes() == b.read_bytes(), name


def _reference(tmp_path, args, name="ref"):
    ref = tmp_path / name
    r = cli("run", *args, "--out", ref)
    assert r.returncode == 0, r.stderr
    return ref


def _sensor_scenario(tmp_path) -> Path:
    f = tmp_path / "sensor.toml"
    f.write_text(GOOD + "\n[sensor]\nnoise_std = 0.001\nperiod = 0.004\n")
    return f


CASES = {
    "python, compiled": ["--flavour", "python"],
    "native, interpreted, jacobi": ["--flavour", "native", "--loop", "interpreted", "--stepping", "jacobi"],
    "native, model exchange": ["--flavour", "native", "--interface-type", "me"],
    "native, FMI 3.0": ["--flavour", "native", "--fmi-version", "3"],
    "native, model exchange, cvode": ["--flavour", "native", "--interface-type", "me", "--integrator", "cvode"],
}


def test_a_run_killed_many_times_and_resumed_is_the_uninterrupted_run(tmp_path, native_fmus):
    """Killed four times (the first while it writes a checkpoint), resumed each time: the same files."""
    args = [*RUN, *EVERY, "--flavour", "native"]
    ref = _reference(tmp_path, args)
    out = tmp_path / "killed"
    kill_and_resume(out, args, kills=4, rng=random.Random(38), during=True)
    assert_same_run(ref, out)
    assert not (out / "incomplete").exists()


@pytest.mark.long
@pytest.mark.parametrize("case", list(CASES))
def test_every_loop_interface_and_flavour_resumes_bit_for_bit(tmp_path, native_fmus, native3_fmus, fmu_cache, case):
    args = [*RUN, *EVERY, *CASES[case]]
    ref = _reference(tmp_path, args)
    out = tmp_path / "killed"
    kill_and_resume(out, args, kills=1, rng=random.Random(len(case)))
    assert_same_run(ref, out)


@pytest.mark.long
@pytest.mark.parametrize("what", ["sensors", "ablation", "parquet"])
def test_sensors_the_ablation_and_a_parquet_fleet_resume_bit_for_bit(tmp_path, native_fmus, what):
    if what == "sensors":
        args = [_sensor_scenario(tmp_path), "--flavour", "native", *RUN, *EVERY]
    elif what == "ablation":
        args = ["ablation", "--flavour", "native", "--t-learn", "0.6", "--window", "0.2", "--t-exp", "0.3",
                "--quiet", "--no-figures", "--checkpoint-every", "0.2"]
    else:
        args = ["fleet", "--vehicles", "70", "--flavour", "native", "--t-learn", "0.4", "--window", "0.2", "--t-exp",
                "0.2", "--quiet", "--no-figures", "--checkpoint-every", "0.1"]
    ref = _reference(tmp_path, args)
    out = tmp_path / "killed"
    kill_and_resume(out, args, kills=2, rng=random.Random(len(what)))
    assert_same_run(ref, out)


@pytest.mark.parametrize("sig, code", [(signal.SIGTERM, 143),
                                       pytest.param(signal.SIGUSR1, 143, marks=pytest.mark.long),
                                       pytest.param(signal.SIGINT, 130, marks=pytest.mark.long)])
def test_a_stop_signal_ends_within_seconds_at_a_resumable_checkpoint(tmp_path, native_fmus, sig, code):
    """A batch system's SIGTERM (or its earlier SIGUSR1 warning), or a Ctrl-C: the run stops at the next point,
    commits a checkpoint there and exits; resumed, it is the uninterrupted run."""
    # 60 s of learning, about 2 s of stepping after the first checkpoint: 12 s (0.35 s) once ended its learning phase
    # before the signal came
    args = ["--t-learn", "60", "--window", "0.5", "--t-exp", "0.5", "--quiet", "--no-figures", "--flavour", "native",
            "--checkpoint-every", "1"]
    out = tmp_path / "stopped"
    p = _start("run", *args, "--out", out)
    deadline = time.time() + 120
    while not _committed(out) and p.poll() is None and time.time() < deadline:  # the learning phase under way
        time.sleep(0.01)
    time.sleep(random.Random(int(sig)).uniform(0.0, 0.3))  # between two checkpoints (0.25 s apart and more)
    t0 = time.time()
    p.send_signal(sig)
    _, err = p.communicate(timeout=60)
    assert p.returncode == code, err
    assert time.time() - t0 < 5.0
    assert "--resume continues it" in err and "Traceback" not in err, err
    m = json.loads((out / "incomplete" / "metrics.json").read_text())
    stop = m["reason"].split("at t=")[1].split(" s")[0]
    manifest = json.loads((out / "incomplete" / "checkpoints" / _committed(out)[-1] / "manifest.json").read_text())
    assert manifest["t"] == pytest.approx(float(stop)) and manifest["phase"] == "learning"
    r = cli("run", *args, "--out", out, "--resume")
    assert r.returncode == 0, r.stderr
    assert_same_run(_reference(tmp_path, args), out)


@pytest.fixture(scope="module")
def stopped(tmp_path_factory, native_fmus):
    """A run stopped by SIGTERM with a few checkpoints, and its uninterrupted reference."""
    root = tmp_path_factory.mktemp("stopped")
    # long enough that the third checkpoint (at 0.75 s) is far from the end, however fast the machine (40 s: more
    # than a second of stepping after it; 8 s was 0.2 s)
    args = ["--t-learn", "40", "--window", "0.5", "--t-exp", "0.5", "--quiet", "--no-figures", *EVERY, "--flavour",
            "native"]
    out = root / "run"
    p = _start("run", *args, "--out", out)
    deadline = time.time() + 120
    while len(_committed(out)) < 3 and p.poll() is None and time.time() < deadline:
        time.sleep(0.01)
    p.send_signal(signal.SIGTERM)
    _, err = p.communicate(timeout=60)
    assert p.returncode == 143, err
    return args, out, _reference(root, args)


def _copy(src: Path, dst: Path) -> Path:
    import shutil

    shutil.copytree(src, dst)
    return dst


def test_a_changed_setting_is_one_line_naming_it_and_changes_nothing(stopped, tmp_path):
    args, out, _ = stopped
    run = _copy(out, tmp_path / "run")
    before = {str(p): p.read_bytes() for p in run.rglob("*") if p.is_file()}
    for change, needle in ((["--t-learn", "2"], "simulation.t_learn"), (["--flavour", "python"], "fmus"),
                           (["--stepping", "jacobi"], "simulation.stepping")):
        changed = [a for a in args]
        flag = change[0]
        if flag in changed:
            i = changed.index(flag)
            changed[i:i + 2] = change
        else:
            changed += change
        assert_cli_error(cli("run", *changed, "--out", run, "--resume"), "--resume", needle, "afresh")
        assert {str(p): p.read_bytes() for p in run.rglob("*") if p.is_file()} == before


def test_a_damaged_newest_checkpoint_falls_back_to_the_one_before(stopped, tmp_path):
    """A corrupt newest checkpoint (a flipped byte) and a torn one (no manifest): one line each, the one before is
    used, the run's files are still the uninterrupted run's; when none verifies, exit 2."""
    args, out, ref = stopped
    for damage in ("corrupt", "torn"):
        run = _copy(out, tmp_path / damage)
        newest = run / "incomplete" / "checkpoints" / _committed(run)[-1]
        if damage == "corrupt":
            f = newest / "rank-00000.npz"
            data = bytearray(f.read_bytes())
            data[len(data) // 2] ^= 0xFF
            f.write_bytes(bytes(data))
        else:
            (newest / "manifest.json").unlink()
        r = cli("run", *args, "--out", run, "--resume")
        assert r.returncode == 0, r.stderr
        if damage == "corrupt":
            assert "does not verify" in r.stderr and "using the one before" in r.stderr, r.stderr
        assert_same_run(ref, run)
    run = _copy(out, tmp_path / "none")
    for folder in (run / "incomplete" / "checkpoints").iterdir():
        for f in folder.glob("rank-*.npz"):
            f.write_bytes(f.read_bytes()[:-10])
    assert_cli_error(cli("run", *args, "--out", run, "--resume"), "no checkpoint verifies")


def test_resume_with_no_checkpoint_starts_the_run_and_a_complete_run_is_left_as_it_is(tmp_path, native_fmus):
    args = [*RUN, "--flavour", "native"]
    out = tmp_path / "fresh"
    r = cli("run", *args, "--out", out, "--resume")
    assert r.returncode == 0, r.stderr
    before = (out / "learning.csv").read_bytes()
    r = cli("run", *args, "--out", out, "--resume")
    assert r.returncode == 0 and "nothing to resume" in r.stderr, r.stderr
    assert (out / "learning.csv").read_bytes() == before


def test_an_fmu_that_cannot_serialise_its_state_refuses_checkpoints(tmp_path, native_fmus):
    fmu = unserialisable_fmu(native_fmus / "UnicyclePlant.fmu", tmp_path / "Plant.fmu")
    f = tmp_path / "s.toml"
    f.write_text(GOOD + f'\n[fmus]\nflavour = "native"\nplant = "{fmu}"\n')
    assert_cli_error(cli("run", f, *RUN, *EVERY, "--out", tmp_path / "o"), str(fmu), "serialise",
                     "--checkpoint-every")
    assert not (tmp_path / "o").exists()
    r = cli("run", f, *RUN, "--out", tmp_path / "o")  # without checkpoints it runs
    assert r.returncode == 0, r.stderr


def test_the_monolithic_engine_refuses_checkpoints(tmp_path):
    assert_cli_error(cli("run", *RUN, *EVERY, "--engine", "monolithic", "--out", tmp_path / "o"), "--engine",
                     "--checkpoint-every")


@pytest.mark.long
def test_a_stopped_sweep_continues_its_points_from_their_checkpoints(tmp_path, native_fmus):
    """SIGTERM to a sweep of two points: its points stop at a checkpoint; the same sweep again continues them and
    writes the table, each point the run it would have been uninterrupted."""
    out = tmp_path / "sweep"
    args = ["sweep", "pair", "--set", "observer.eps=0.01,0.02", "--jobs", "2", "--flavour", "native",
            "--checkpoint-every", "0.25", "--quiet", "--out", out]
    p = _start(*args)
    deadline = time.time() + 120
    while len(list(out.glob("*/incomplete/checkpoints/*/manifest.json"))) < 2 and p.poll() is None and \
            time.time() < deadline:
        time.sleep(0.02)
    p.send_signal(signal.SIGTERM)
    p.communicate(timeout=120)
    assert p.returncode == 143
    r = cli(*args)
    assert r.returncode == 0, r.stderr
    import csv

    with open(out / "sweep.csv", newline="") as f:
        table = list(csv.DictReader(f))
    assert len(table) == 2 and all(row["complete"] == "True" for row in table), table
    logs = [f.read_text() for f in out.glob("*/run.log")]
    assert len(logs) == 2 and all("resuming from the checkpoint" in log for log in logs), logs


@pytest.mark.long
def test_an_ssp_run_resumes_bit_for_bit(tmp_path, native_fmus):
    """An SSP archive's run (the one pipeline) checkpoints and resumes as a scenario's does."""
    ssp = tmp_path / "paper.ssp"
    r = cli("export-ssp", "--out", ssp, "--flavour", "native", "--t-learn", "1.5", "--window", "0.5")
    assert r.returncode == 0, r.stderr
    args = [ssp, "--quiet", *EVERY]
    ref = _reference(tmp_path, args)
    out = tmp_path / "killed"
    kill_and_resume(out, args, kills=2, rng=random.Random(39))
    assert_same_run(ref, out)
    assert json.loads((out / "metrics.json").read_text())["run"] == "ssp"
