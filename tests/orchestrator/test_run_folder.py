"""A run never loses, mixes or half-writes a user's files, tried as a user would, with the real CLI on real files: a
re-run keeps the previous complete run byte for byte until it completes (SIGINT and SIGTERM at random moments of
it), its rows kept in the staging folder; a second run into a busy folder, a folder of another kind of run, a file, the
FMU cache; a read-only and a full disk (tmpfs in a mount namespace); several processes that are not a distributed
run; the writers' memory at two run lengths."""
import json
import os
import random
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from orchestrator.series import read_series

from ..helpers import QUICK, assert_cli_error, cli

pytestmark = pytest.mark.integration

NATIVE = [*QUICK, "--flavour", "native"]


def _tree(folder: Path) -> dict:
    """Every file under a folder and its bytes."""
    return {str(p.relative_to(folder)): p.read_bytes() for p in sorted(folder.rglob("*")) if p.is_file()}


def _start(*args):
    return subprocess.Popen([sys.executable, "-m", "orchestrator", *map(str, args)], stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True)


@pytest.fixture(scope="module")
def good(tmp_path_factory, native_fmus):
    """A complete run of the paper (with figures), and a user's own files beside it."""
    out = tmp_path_factory.mktemp("good") / "run"
    r = cli("run", "--t-learn", "0.4", "--window", "0.2", "--t-exp", "0.2", "--quiet", "--flavour", "native",
            "--out", out)
    assert r.returncode == 0, r.stderr
    (out / "notes.txt").write_text("mine\n")
    (out / "figures" / "my_plot.png").write_bytes(b"mine")
    return out


@pytest.mark.long
def test_a_rerun_stopped_at_any_moment_keeps_the_previous_run_byte_for_byte(good, tmp_path):
    """SIGINT or SIGTERM at random moments of a re-run into a folder that holds a complete run: the folder is as it
    was, the new run's rows so far are in its staging folder, readable, and the one line says where."""
    before = _tree(good)
    rng = random.Random(37)
    for sig in (signal.SIGINT, signal.SIGTERM, signal.SIGINT):
        started = time.time()
        # 300 s, about 9 s of stepping: 30 s (1 s) could end within the random wait below
        p = _start("run", "--t-learn", "300", "--window", "1", "--t-exp", "5", "--quiet", "--flavour", "native",
                   "--out", good)
        series = good / "incomplete" / "learning.csv"
        deadline = time.time() + 120
        while time.time() < deadline and not (series.exists() and series.stat().st_mtime > started
                                              and series.read_bytes().count(b"\n") > 3):
            time.sleep(0.02)  # this run's own rows (not those the attempt before left)
        time.sleep(rng.uniform(0.0, 1.5))
        p.send_signal(sig)
        _, err = p.communicate(timeout=120)
        assert p.returncode == (130 if sig == signal.SIGINT else 143), err
        assert _tree(good) == {**before, **{k: v for k, v in _tree(good).items() if k.startswith("incomplete/")}}
        assert "previous complete run" in err and f"are in {good / 'incomplete'}" in err, err
        assert len([x for x in err.splitlines() if x.strip()]) == 1, err
        m = json.loads((good / "incomplete" / "metrics.json").read_text())
        assert m["complete"] is False and signal.Signals(sig).name in m["reason"]
        rows = read_series(good / "incomplete" / "learning.csv")
        assert len(rows["time"]) > 0 and np.isfinite(rows["plant_1.x"]).all()
    # a run that completes replaces the previous one's files, and only them
    r = cli("run", "--t-learn", "0.2", "--window", "0.1", "--t-exp", "0", "--quiet", "--flavour", "native",
            "--out", good)
    assert r.returncode == 0, r.stderr
    after = _tree(good)
    assert not (good / "incomplete").exists() and "experience.csv" not in after  # this run had no experience
    assert after["notes.txt"] == b"mine\n" and after["figures/my_plot.png"] == b"mine"
    assert after["learning.csv"] != before["learning.csv"]
    assert not [p for p in good.rglob(".*")]  # no lock, no temporary file


def test_a_second_run_into_a_busy_folder_is_refused_and_the_first_is_unharmed(tmp_path, native_fmus):
    out = tmp_path / "busy"
    # 240 s, about 7 s of stepping: the second process's start and imports must fall well inside the first run
    first = _start("run", "--t-learn", "240", "--window", "1", "--t-exp", "0", "--quiet", "--no-figures", "--flavour",
                   "native", "--out", out)
    deadline = time.time() + 120
    while not (out / "incomplete" / "learning.csv").exists() and time.time() < deadline:
        time.sleep(0.02)
    r = cli("run", *NATIVE, "--out", out)
    assert_cli_error(r, str(out), "another run", f"process {first.pid}")
    _, err = first.communicate(timeout=300)
    assert first.returncode == 0, err
    assert json.loads((out / "metrics.json").read_text())["complete"] is True
    assert not (out / ".cdl-cosim.lock").exists()


@pytest.mark.long
def test_an_ssp_run_never_mixes_with_a_scenario_run(good, tmp_path):
    """A .ssp run has its own default folder, and refuses a folder holding a scenario's run unless asked."""
    ssp = tmp_path / "paper.ssp"
    r = cli("export-ssp", "--out", ssp, "--t-learn", "0.05", "--window", "0.02", "--flavour", "native")
    assert r.returncode == 0, r.stderr
    before = _tree(good)
    assert_cli_error(cli("run", ssp, "--quiet", "--out", good), str(good), "scenario", "--replace")
    assert _tree(good) == before
    r = cli("run", ssp, "--quiet", cwd=tmp_path)
    assert r.returncode == 0, r.stderr
    m = json.loads((tmp_path / "results" / "paper-ssp" / "metrics.json").read_text())
    assert m["run"] == "ssp" and m["interface"] == "cs" and m["fmi_versions"] == [2] and m["loop"] == "compiled"
    assert "FMI 2.0" in r.stdout and "compiled loop" in r.stdout
    assert not (tmp_path / "results" / "paper").exists()
    for flag in (["--engine", "monolithic"], ["--flavour", "python"], ["--vehicles", "3"], ["--series", "parquet"],
                 ["--weights", good / "weights.npz"], ["--t-exp", "1"], ["--fmi-version", "3"]):
        assert_cli_error(cli("run", ssp, "--quiet", "--out", tmp_path / "x", *flag), flag[0], "SSP archive")
    assert not (tmp_path / "x").exists()
    scratch = tmp_path / "copy"
    shutil.copytree(good, scratch)
    r = cli("run", ssp, "--quiet", "--out", scratch, "--replace")
    assert r.returncode == 0, r.stderr
    assert (scratch / "notes.txt").read_text() == "mine\n" and not (scratch / "learning.csv").exists()
    assert (scratch / "ssp.csv").exists()
    # compare refuses a folder without the series of a scenario run
    assert_cli_error(cli("compare", scratch, good), str(scratch))


@pytest.mark.parametrize("case", ["file", "cache", "staging"])
def test_an_out_that_cannot_hold_a_run_is_one_line(tmp_path, fmu_cache, case):
    if case == "file":
        out = tmp_path / "a_file"
        out.write_text("mine\n")
        needle = "is a file"
    elif case == "cache":
        out = Path(os.environ["CDL_FMU_CACHE"]) / "results"
        needle = "FMU build cache"
    else:
        out = tmp_path / "run" / "incomplete"
        out.mkdir(parents=True)
        (out / ".cdl-cosim-run").touch()
        needle = "staging folder"
    assert_cli_error(cli("run", *QUICK, "--out", out), str(out), needle)
    if case == "file":
        assert out.read_text() == "mine\n"
    if case == "cache":
        assert not out.exists()


def test_several_processes_that_are_not_a_distributed_run_are_refused(tmp_path, fmu_cache):
    """mpiexec -n 2 without --distributed: each process would run the whole fleet into the same folder."""
    from ..helpers import MPIEXEC

    if MPIEXEC is None:
        pytest.skip("no mpiexec (pip install 'cdl-fmu[mpi]': mpi4py and mpich)")
    r = subprocess.run([MPIEXEC, "-n", "2", sys.executable, "-m", "orchestrator", "run", *QUICK, "--out",
                        str(tmp_path / "o")], capture_output=True, text=True, timeout=300)
    assert r.returncode == 2, (r.stdout, r.stderr)
    lines = [x for x in r.stderr.splitlines() if x.strip()]
    assert lines and all("--distributed" in x and "2 processes" in x for x in lines), r.stderr
    assert not (tmp_path / "o").exists()


# ----------------------------------------------------------------------------------------------- disks
def _namespaces() -> str:
    """Why a private mount namespace cannot be made here ("" when it can)."""
    if shutil.which("unshare") is None:
        return "no unshare (apt-get install util-linux)"
    r = subprocess.run(["unshare", "-m", "--propagation", "private", "true"], capture_output=True, text=True)
    if r.returncode != 0:
        r = subprocess.run(["unshare", "-rm", "true"], capture_output=True, text=True)
        if r.returncode != 0:
            return ("a private mount namespace needs root or unprivileged user namespaces (unshare -m: "
                    f"{r.stderr.strip()}); apt-get install util-linux on a machine that allows them")
    return ""


def _in_tmpfs(mount: Path, size: str, cmd, readonly=False, prepare="", timeout=300):
    """``cmd`` in a new mount namespace where ``mount`` is a fresh tmpfs of ``size`` (read-only with ``readonly``,
    after the shell commands ``prepare`` ran in it)."""
    why = _namespaces()
    if why:
        pytest.skip(why)
    mount.mkdir(parents=True, exist_ok=True)
    script = f"mount -t tmpfs -o size={size} tmpfs '{mount}' && {prepare or 'true'} && "
    if readonly:
        script += f"mount -o remount,ro '{mount}' && "
    script += 'exec "$@"'
    base = ["unshare", "-m", "--propagation", "private"]
    if subprocess.run([*base, "true"], capture_output=True).returncode != 0:
        base = ["unshare", "-rm"]
    return subprocess.run([*base, "sh", "-c", script, "sh", *map(str, cmd)], capture_output=True, text=True,
                          timeout=timeout)


def _cdl(*args):
    return [sys.executable, "-m", "orchestrator", *args]


def test_a_read_only_out_is_one_line_before_anything_is_built(tmp_path, good):
    """A read-only folder (a mounted file system), empty or holding a previous run: one line naming the folder,
    exit 2, nothing built (an empty FMU cache stays empty) and nothing changed."""
    disk = tmp_path / "ro"
    cache = tmp_path / "empty_cache"
    cache.mkdir()
    env = f"CDL_FMU_CACHE='{cache}'"
    for target, prepare in ((disk / "new", ""), (disk / "run", f"cp -r '{good}' '{disk / 'run'}'")):
        r = _in_tmpfs(disk, "8M", ["env", f"CDL_FMU_CACHE={cache}", *_cdl("run", *NATIVE, "--out", target)],
                      readonly=True, prepare=prepare)
        assert_cli_error(r, str(disk), "Read-only file system")
        assert not list(cache.iterdir()), env
    for cmd in (["build", "--flavour", "native", "--out", disk / "fmus"],
                ["export-ssp", "--out", disk / "p.ssp", "--flavour", "native"],
                ["export-controller", "--weights", good / "weights.npz", "--vehicle", "1", "--out", disk / "c.fmu"],
                ["sweep", "pair", "--set", "observer.eps=0.01", "--out", disk / "sweep", "--quiet"]):
        r = _in_tmpfs(disk, "8M", ["env", f"CDL_FMU_CACHE={cache}", *_cdl(*map(str, cmd))], readonly=True)
        assert_cli_error(r, str(disk), "Read-only file system")
        assert not list(cache.iterdir()), cmd


def test_a_disk_that_fills_mid_run_is_one_line_and_keeps_the_rows(tmp_path, native_fmus):
    """A tmpfs of 1.5 MiB: the run's CSV fills it (a block of 100 rows is about 0.5 MB); one line naming the file and
    the space left, exit 1, every row on disk whole (readable), nothing under a final name in the folder itself."""
    disk = tmp_path / "small"
    out = disk / "run"
    # the namespace's tmpfs goes with its process: what the run left is copied out for the checks
    script = (f"mount -t tmpfs -o size=1500k tmpfs '{disk}' && {sys.executable} -m orchestrator run --t-learn 5 "
              f"--window 1 --t-exp 0 --quiet --no-figures --flavour native --output-interval 0.001 --out '{out}'; "
              f"rc=$?; cp -r '{out}' '{tmp_path}/left'; exit $rc")
    why = _namespaces()
    if why:
        pytest.skip(why)
    disk.mkdir()
    base = ["unshare", "-m", "--propagation", "private"]
    if subprocess.run([*base, "true"], capture_output=True).returncode != 0:
        base = ["unshare", "-rm"]
    r = subprocess.run([*base, "sh", "-c", script], capture_output=True, text=True, timeout=300)
    assert r.returncode == 1, (r.stdout, r.stderr)
    lines = [x for x in r.stderr.splitlines() if x.strip()]
    assert len(lines) == 1 and "Traceback" not in r.stderr, r.stderr
    assert "learning.csv" in lines[0] and "No space left on device" in lines[0] and "free on its file system" in \
        lines[0], lines[0]
    left = tmp_path / "left"
    assert sorted(p.name for p in left.iterdir()) == ["incomplete"]
    s = read_series(left / "incomplete" / "learning.csv")
    t = s["time"]
    assert len(t) > 10 and np.array_equal(t, np.arange(len(t)) * 0.001)  # every row whole, none missing
    text = (left / "incomplete" / "learning.csv").read_bytes()
    assert text.endswith(b"\n")


@pytest.mark.long
def test_a_build_and_an_export_on_a_full_disk_are_one_line_and_leave_no_temporary(tmp_path, good):
    disk = tmp_path / "tiny"
    for cmd in (["export-ssp", "--out", disk / "p.ssp", "--flavour", "native"],
                ["export-controller", "--weights", good / "weights.npz", "--vehicle", "1", "--out", disk / "c.fmu",
                 "--flavour", "native"]):
        script_cmd = _cdl(*map(str, cmd))
        r = _in_tmpfs(disk, "16k", ["sh", "-c", " ".join(f"'{c}'" for c in script_cmd) + f"; rc=$?; ls -A '{disk}';"
                                    " exit $rc"])
        assert r.returncode == 1, (r.stdout, r.stderr)
        lines = [x for x in r.stderr.splitlines() if x.strip()]
        assert len(lines) == 1 and "No space left on device" in lines[0] and "Traceback" not in r.stderr, r.stderr
        assert r.stdout.strip() == "", r.stdout  # nothing left on the disk: no temporary file, no half archive


# ----------------------------------------------------------------------------------------------- memory
#: runs a command and prints its peak resident memory [KiB]: a small process between the test and the run, because
#: Linux starts a child's ru_maxrss at its parent's high-water mark when it execs (an xdist worker that ran other
#: tests is several hundred MB), and this launcher's is a bare interpreter's
_LAUNCHER = ("import os, subprocess, sys; p = subprocess.Popen(sys.argv[1:], stdout=subprocess.DEVNULL); "
             "_, status, usage = os.wait4(p.pid, 0); print(usage.ru_maxrss); "
             "sys.exit(os.waitstatus_to_exitcode(status))")


def _peak_rss(args) -> int:
    """The peak resident memory [bytes] of ``cdl-cosim ARGS`` (its own, from the kernel's accounting)."""
    r = subprocess.run([sys.executable, "-c", _LAUNCHER, sys.executable, "-m", "orchestrator", *map(str, args)],
                       capture_output=True, text=True)
    assert r.returncode == 0, r.stderr
    return int(r.stdout.split()[-1]) * 1024


@pytest.mark.parametrize("fmt", ["csv", pytest.param("parquet", marks=pytest.mark.long)])
def test_the_writers_memory_does_not_grow_with_the_run(tmp_path, native_fmus, fmt):
    """A series of 16 vehicles recorded every step, for a run and one three or four times longer (24 MB and more of
    values besides): the peak resident memory differs by less than 8 MB (the old CSV writer held the whole series,
    twice), and the memory check's estimate covers both (memory.estimate counts the writers, which hold a block or
    a row group, not the run). The Parquet runs are long enough to fill a row group (2,048 recorded times)."""
    from orchestrator.memory import estimate
    from orchestrator.scenario import builtin, with_overrides
    from orchestrator.series import series_files

    peaks = {}
    _peak_rss(["run", "fleet", "--vehicles", "16", "--flavour", "native", "--t-learn", "0.1", "--window", "0.05",
               "--t-exp", "0", "--quiet", "--no-figures", "--out", tmp_path / "warm"])  # the kernels compiled once
    short, long = (1, 4) if fmt == "csv" else (3, 9)
    for t in (short, long):
        peaks[t] = _peak_rss(["run", "fleet", "--vehicles", "16", "--flavour", "native", "--t-learn", t, "--window",
                              "0.5", "--t-exp", "0", "--output-interval", "0.001", "--series", fmt, "--quiet",
                              "--no-figures", "--out", tmp_path / f"r{t}"])
    grown = peaks[long] - peaks[short]
    rows = [len(read_series(series_files(tmp_path / f"r{t}")["learning"])["time"]) for t in (short, long)]
    assert rows == [1000 * short + 1, 1000 * long + 1]
    assert grown < 8e6, (peaks, rows)
    for t, peak in peaks.items():
        rs = with_overrides(builtin("fleet", 16), flavour="native", t_learn=float(t), wbar_window=0.5, t_exp=0.0,
                            output_interval=0.001, series=fmt)
        assert estimate(rs, "cosim", 16) >= peak, (t, peak)
