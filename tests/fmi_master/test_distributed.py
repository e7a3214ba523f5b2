"""MPI-distributed runs under mpiexec -n 2: bit-identical to one process; bad input; a failing rank."""
import filecmp
import os
import subprocess
import sys

import numpy as np
import pytest

from ..helpers import MPIEXEC, assert_bad, cli, mpirun, needs_mpi

pytestmark = pytest.mark.integration

SHORT = ["--t-learn", "1", "--window", "0.5", "--t-exp", "0.5", "--step", "0.002", "--quiet", "--no-figures"]


@pytest.mark.long
@needs_mpi
@pytest.mark.parametrize("scenario", [["pair"], ["fleet", "--vehicles", "5"]])
def test_distributed_equals_single_process(tmp_path, fmu_cache, scenario):
    r = cli("run", *scenario, "--out", tmp_path / "serial", *SHORT)
    assert r.returncode == 0, r.stderr
    r = mpirun(2, "run", *scenario, "--out", tmp_path / "dist", *SHORT, "--distributed")
    assert r.returncode == 0, r.stderr
    for f in ("learning.csv", "experience.csv"):
        assert filecmp.cmp(tmp_path / "serial" / f, tmp_path / "dist" / f, shallow=False), f
    with np.load(tmp_path / "serial" / "weights.npz") as a, np.load(tmp_path / "dist" / "weights.npz") as b:
        np.testing.assert_array_equal(a["W_bar"], b["W_bar"])


@pytest.mark.long
@needs_mpi
def test_distributed_model_exchange_equals_single_process(tmp_path, native_fmus):
    """Model exchange (the master's RK4 across the FMUs' states) split over two ranks: the neighbour sums are
    exchanged at every RK4 stage, and the outputs are one process's, bit for bit."""
    me = ["--flavour", "native", "--interface-type", "me"]
    r = cli("run", "fleet", "--vehicles", "5", "--out", tmp_path / "serial", *SHORT, *me)
    assert r.returncode == 0, r.stderr
    r = mpirun(2, "run", "fleet", "--vehicles", "5", "--out", tmp_path / "dist", *SHORT, *me, "--distributed")
    assert r.returncode == 0, r.stderr
    for f in ("learning.csv", "experience.csv"):
        assert filecmp.cmp(tmp_path / "serial" / f, tmp_path / "dist" / f, shallow=False), f
    with np.load(tmp_path / "serial" / "weights.npz") as a, np.load(tmp_path / "dist" / "weights.npz") as b:
        np.testing.assert_array_equal(a["W_bar"], b["W_bar"])


def test_distributed_outside_mpiexec(tmp_path, fmu_cache):
    r = cli("run", "pair", "--out", tmp_path / "o", *SHORT, "--distributed")
    assert_bad(r, "mpiexec")
    assert not (tmp_path / "o").exists()


@needs_mpi
def test_more_ranks_than_vehicles(tmp_path, fmu_cache):
    r = mpirun(3, "run", "pair", "--out", tmp_path / "o", *SHORT, "--distributed")
    assert_bad(r, "3 ranks for 2 vehicles")
    assert not (tmp_path / "o").exists()


@needs_mpi
def test_a_failing_rank_ends_the_job_with_its_message(tmp_path, fmu_cache):
    from cdl_fmu.build import build_script

    from ..helpers import FAULTY, faulty_scenario

    script = tmp_path / "faulty_plant_mpi.py"
    script.write_text(FAULTY.format(fault="raise"))
    fmu = build_script(script, tmp_path / "faulty.fmu")
    f = faulty_scenario(tmp_path, f'[fmus]\nplant = "{fmu}"\n', t_learn=20.0)
    r = mpirun(2, "run", f, "--out", tmp_path / "o", "--quiet", "--distributed", timeout=120)
    assert r.returncode != 0
    assert "deliberate failure" in r.stderr and "rank" in r.stderr
    import json  # the failing rank wrote why into the run's metrics.json, as a single process does

    m = json.loads((tmp_path / "o" / "incomplete" / "metrics.json").read_text())
    assert m["complete"] is False and "deliberate failure" in m["reason"] and "plant_" in m["reason"]


@needs_mpi
def test_sigint_stops_every_rank_and_keeps_the_record(tmp_path, fmu_cache):
    import json
    import signal
    import time

    out = tmp_path / "o"
    # 2,000 s of learning, about 50 s of stepping: 200 s (5 s of stepping) ended once before the signal came, on a
    # loaded machine
    p = subprocess.Popen([MPIEXEC, "-n", "2", sys.executable, "-m", "orchestrator", "run", "pair", "--t-learn", "2000",
                          "--out", str(out), "--quiet", "--distributed"], stdout=subprocess.PIPE,
                         stderr=subprocess.PIPE, text=True)
    deadline = time.time() + 60
    part = out / "incomplete" / ".learning.csv.rank-00001"
    while not (part.exists() and part.read_bytes().count(b"\n") > 3) and time.time() < deadline:
        time.sleep(0.05)
    time.sleep(0.5)
    p.send_signal(signal.SIGINT)
    p.communicate(timeout=60)
    assert p.returncode != 0
    m = json.loads((out / "incomplete" / "metrics.json").read_text())
    assert m["complete"] is False and "interrupted by SIGINT" in m["reason"]
    rows = np.loadtxt(out / "incomplete" / "learning.csv", delimiter=",", skiprows=1, ndmin=2)
    assert 0 < rows[-1, 0] < 2000.0 and len(m["learning"]["tracking_rms"]) == 2  # gathered from both ranks


HALVES = '''
import sys
import numpy as np
from orchestrator.fmi_master.distributed import Distribution
from orchestrator.fleet import run_cosim_phase
from orchestrator.fmu_cache import load_models
from orchestrator.scenario import builtin
from cdl_fmu.slaves.interface import N

rs = builtin("fleet", vehicles=5)
g = rs.fleet.graph
dist = Distribution(g.n, g.indptr, g.indices, 2 * N)
models = load_models(rs, quiet=True)
runs = {}
for halves in ("C", "callback"):
    if halves == "callback":  # the compiled loop calls Distribution.start and finish back, as without MPI 4
        Distribution.native_halves = lambda self: None
    runs[halves] = run_cosim_phase(rs, models, 0.3, learning=True, references=rs.reference, local=dist.local,
                                   remote=dist, loop="compiled")
a, b = runs["C"], runs["callback"]
same = a.complete and b.complete and all(np.array_equal(a.series[c], b.series[c]) for c in a.series)
same = same and np.array_equal(a.W_final, b.W_final)
print(f"rank {dist.rank}: same {same}")
sys.exit(0 if same else 1)
'''


@needs_mpi
def test_the_compiled_loops_mpi_halves_in_c_equal_the_python_halves(tmp_path, fmu_cache):
    """With MPI 4 the compiled loop starts and waits for the persistent neighbour collective itself (loop.c, Mpi);
    each rank's series and weights are the same bits as with the halves called back in Python."""
    script = tmp_path / "halves.py"
    script.write_text(HALVES)
    probe = subprocess.run([MPIEXEC, "-n", "2", sys.executable, "-c",
                            "from cdl_fmu.core.graph import graph_from_edges, ring; "
                            "from orchestrator.fmi_master.distributed import Distribution; "
                            "g = graph_from_edges(4, ring(4)); "
                            "print(Distribution(g.n, g.indptr, g.indices, 3).native_halves() is not None)"],
                           capture_output=True, text=True, timeout=120)
    assert probe.returncode == 0 and probe.stdout.count("True") == 2, (probe.stdout, probe.stderr)
    r = subprocess.run([MPIEXEC, "-n", "2", sys.executable, str(script)], capture_output=True, text=True,
                       timeout=300, env=dict(os.environ))
    assert r.returncode == 0, (r.stdout, r.stderr)
    assert r.stdout.count("same True") == 2, r.stdout


@pytest.mark.long
@needs_mpi
def test_a_distributed_parquet_run_reads_as_one_process(tmp_path, native_fmus):
    """The series of a distributed run as Parquet: each rank writes its own vehicles' rows into its files of a Parquet
    dataset (learning.parquet/part-<rank>-<segment>.parquet; rank 0 holds no one else's series), and the folder reads
    as one process's, bit for bit, by our reader and by pandas; the weights are one process's too."""
    import pandas as pd

    from orchestrator.series import read_series

    args = ["fleet", "--vehicles", "6", *SHORT, "--series", "parquet", "--flavour", "native"]
    r = cli("run", *args, "--out", tmp_path / "serial")
    assert r.returncode == 0, r.stderr
    r = mpirun(2, "run", *args, "--out", tmp_path / "dist", "--distributed")
    assert r.returncode == 0, r.stderr
    for phase in ("learning", "experience"):
        folder = tmp_path / "dist" / f"{phase}.parquet"
        assert sorted(p.name for p in folder.iterdir()) == ["part-00000-00000.parquet", "part-00001-00000.parquet"]
        parts = [set(pd.read_parquet(f, columns=["vehicle"])["vehicle"]) for f in sorted(folder.iterdir())]
        assert parts == [{1, 2, 3}, {4, 5, 6}]  # each rank its own vehicles
        a, b = read_series(tmp_path / "serial" / f"{phase}.parquet"), read_series(folder)
        assert a.columns == b.columns
        for c in a.columns:
            assert np.array_equal(a[c], b[c]), (phase, c)
        cols = ["time", "vehicle", "controller.W_hat_norm1_v"]
        x = pd.read_parquet(tmp_path / "serial" / f"{phase}.parquet", columns=cols).sort_values(["time", "vehicle"])
        y = pd.read_parquet(folder, columns=cols).sort_values(["time", "vehicle"])
        assert np.array_equal(x.to_numpy(), y.to_numpy())
    with np.load(tmp_path / "serial" / "weights.npz") as a, np.load(tmp_path / "dist" / "weights.npz") as b:
        np.testing.assert_array_equal(a["W_bar"], b["W_bar"])
