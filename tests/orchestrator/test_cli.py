"""Every CLI path through a real subprocess, and bad input: exit 2, one line, nothing looking complete."""
import json
import shutil
import subprocess
import sys
import textwrap

import numpy as np
import pytest

from ..helpers import GOOD, QUICK, SHORT, assert_bad, assert_cli_error, cli

pytestmark = pytest.mark.integration


@pytest.mark.long
def test_build_and_validate(tmp_path, fmu_cache):
    out = tmp_path / "fmus"
    r = cli("build", "--out", out)
    assert r.returncode == 0, r.stderr
    assert sorted(p.name for p in out.glob("*.fmu")) == ["CdlController.fmu", "EllipseReference.fmu",
                                                         "HighGainObserver.fmu", "PoseSensor.fmu",
                                                         "UnicyclePlant.fmu"]
    r = cli("validate", *sorted(out.glob("*.fmu")))
    assert r.returncode == 0, r.stdout + r.stderr
    assert r.stdout.count(": ok") == 5
    r = cli("validate", cwd=tmp_path)  # default: fmus/*.fmu
    assert r.returncode == 0 and r.stdout.count(": ok") == 5


def test_validate_reports_problems(tmp_path):
    bad = tmp_path / "bad.fmu"
    bad.write_bytes(b"not a zip")
    r = cli("validate", bad)
    assert r.returncode == 1 and "problem" in r.stdout


@pytest.fixture(scope="module")
def paper_run(tmp_path_factory, fmu_cache):
    out = tmp_path_factory.mktemp("run") / "paper"
    r = cli("run", "paper", "--out", out, *SHORT)
    return out, r


def test_run_paper_writes_every_output(paper_run):
    out, r = paper_run
    assert r.returncode == 0, r.stderr
    for f in ("scenario.toml", "learning.csv", "experience.csv", "weights.npz", "metrics.json"):
        assert (out / f).exists(), f
    figs = {p.stem for p in (out / "figures").glob("*.png")}
    assert {"DLC_observer_error", "DLC_tracking_error", "2D_DLC", "DLC_estimation_error", "DLC_weight_norm",
            "EXPC_observer_error", "EXPC_tracking_error", "2D_EXP", "Connection"} <= figs
    m = json.loads((out / "metrics.json").read_text())
    assert m["complete"] is True and m["engine"] == "cosim" and m["step"] == 0.002
    assert m["steps"] == 500 + 250
    for k in ("tracking_rms", "observer_rms_v", "observer_rms_omega", "weight_norm1_v", "weight_norm1_omega",
              "estimation_rms"):
        assert len(m["learning"][k]) == 4
    assert isinstance(m["learning"]["weight_spread"], float)
    assert m["experience"]["assignment"] == [3, 1, 2, 4]
    header = (out / "learning.csv").read_text().splitlines()[0].split(",")
    assert header[0] == "time" and "plant_1.x" in header and "controller_4.W_hat_norm1_omega" in header
    with np.load(out / "weights.npz", allow_pickle=False) as z:
        assert z["W_bar"].shape == (4, 25, 2) and z["centres"].shape == (25, 2)


def test_resolved_scenario_reruns_identically(paper_run, tmp_path):
    out, _ = paper_run
    r = cli("run", out / "scenario.toml", "--out", tmp_path / "again", "--quiet", "--no-figures")
    assert r.returncode == 0, r.stderr
    for csv in ("learning.csv", "experience.csv"):
        a = np.loadtxt(out / csv, delimiter=",", skiprows=1)
        b = np.loadtxt(tmp_path / "again" / csv, delimiter=",", skiprows=1)
        np.testing.assert_array_equal(a, b)  # deterministic, and the resolved file is complete
    with np.load(out / "weights.npz") as za, np.load(tmp_path / "again" / "weights.npz") as zb:
        np.testing.assert_array_equal(za["W_bar"], zb["W_bar"])
        np.testing.assert_array_equal(za["W_final"], zb["W_final"])


def test_experience_from_weights_file(paper_run, tmp_path):
    out, _ = paper_run
    r = cli("run", "paper", "--weights", out / "weights.npz", "--out", tmp_path / "exp", *SHORT, "--no-figures")
    assert r.returncode == 0, r.stderr
    m = json.loads((tmp_path / "exp" / "metrics.json").read_text())
    assert "learning" not in m and len(m["experience"]["tracking_rms"]) == 4
    a = np.loadtxt(out / "experience.csv", delimiter=",", skiprows=1)
    b = np.loadtxt(tmp_path / "exp" / "experience.csv", delimiter=",", skiprows=1)
    np.testing.assert_array_equal(a, b)


def test_monolithic_engine_same_outputs(tmp_path, paper_run):
    """The same short paper run on both engines: the same outputs, and values that agree (the two engines
    differ at first order in the step, here 2 ms)."""
    out, r = paper_run
    assert r.returncode == 0, r.stderr
    r = cli("run", "paper", "--engine", "monolithic", "--out", tmp_path / "m", *SHORT, "--no-figures")
    assert r.returncode == 0, r.stderr
    m = json.loads((tmp_path / "m" / "metrics.json").read_text())
    c = json.loads((out / "metrics.json").read_text())
    assert m["engine"] == "monolithic" and c["engine"] == "cosim"
    for phase in ("learning", "experience"):
        a, b = np.array(c[phase]["tracking_rms"]), np.array(m[phase]["tracking_rms"])
        assert a.shape == b.shape == (4,) and np.all(b > 0.05)
        assert np.max(np.abs(a - b) / b) < 0.02, (phase, a, b)
    ca = np.loadtxt(out / "learning.csv", delimiter=",", skiprows=1, max_rows=60, usecols=(1, 2))
    with open(out / "learning.csv") as f:
        head_c = f.readline().strip().split(",")
    with open(tmp_path / "m" / "learning.csv") as f:
        head_m = f.readline().strip().split(",")
    assert head_c == head_m  # the same columns, in the same order
    mm = np.loadtxt(tmp_path / "m" / "learning.csv", delimiter=",", skiprows=1, max_rows=60, usecols=(1, 2))
    assert np.max(np.abs(ca - mm)) < 0.01  # plant_1's x, y over the first 1.2 s


def test_ablation_and_fleet(tmp_path):
    r = cli("run", "ablation", "--out", tmp_path / "a", *SHORT, "--no-figures")
    assert r.returncode == 0, r.stderr
    m = json.loads((tmp_path / "a" / "metrics.json").read_text())
    for k in ("learning", "learning_noncooperative", "experience", "experience_noncooperative", "experience_no_nn"):
        assert k in m
    assert m["learning_noncooperative"]["beta"] == 0.0
    others = [i - 1 for i in m["ablation"]["vehicles_on_other_references"]]
    assert others == [0, 1, 2]  # the paper's assignment: 1 -> 3, 2 -> 1, 3 -> 2, 4 on its own
    coop = np.array(m["experience"]["tracking_rms"])[others]
    for key, phase in (("no_nn_over_cooperative", "experience_no_nn"),
                       ("noncooperative_over_cooperative", "experience_noncooperative")):
        ratio = np.mean(np.array(m[phase]["tracking_rms"])[others] / coop)
        assert m["ablation"][key] == pytest.approx(ratio, rel=1e-12) and ratio > 0
    # without consensus the weights spread apart; with it they agree
    assert m["learning_noncooperative"]["weight_spread"] > 3 * m["learning"]["weight_spread"]
    r = cli("run", "fleet", "--vehicles", "6", "--out", tmp_path / "f", "--t-learn", "0.2", "--window", "0.1",
            "--t-exp", "0.1", "--step", "0.002", "--quiet", "--no-figures")
    assert r.returncode == 0, r.stderr
    m = json.loads((tmp_path / "f" / "metrics.json").read_text())
    assert len(m["learning"]["tracking_rms"]) == 6


BAD_TOML = {
    "malformed": ("[simulation\nstep = 1", "malformed TOML"),
    "unknown_key": (GOOD + "\ncolour = 'red'\n", "colour: unknown key"),
    "unknown_param": (GOOD.replace("reference = { a_x = 1.0, a_y = 2.0 }",
                                   "reference = { a_x = 1.0, a_y = 2.0 }\nparameters = { plant = { mass = 3.0 } }"),
                      "unknown plant parameter 'mass'"),
    "wrong_type": (GOOD.replace("step = 0.002", "step = 'fast'"), "simulation.step"),
    "negative_step": (GOOD.replace("step = 0.002", "step = -0.002"), "simulation.step"),
    "disconnected": (GOOD.replace("edges = [[1, 2]]", "adjacency = [[0, 0], [0, 0]]"), "not connected"),
    "directed": (GOOD.replace("edges = [[1, 2]]", "adjacency = [[0, 1], [0, 0]]"), "directed"),
    "self_loop": (GOOD.replace("edges = [[1, 2]]", "edges = [[1, 2], [2, 2]]"), "self-loop"),
    "missing_vehicle": (GOOD.replace("edges = [[1, 2]]", "edges = [[1, 3]]"), "vehicle 3 does not exist"),
    "window_too_long": (GOOD.replace("wbar_window = 0.5", "wbar_window = 5.0"), "longer than the learning"),
    "assignment": (GOOD + "\n[experience]\nassignment = [1, 7]\n", "reference 7 does not exist"),
    "bad_eps": (GOOD + "\n[parameters]\nobserver = { eps = 0.0 }\n", "eps must be"),
    "non_hurwitz": (GOOD + "\n[parameters]\nobserver = { l1 = -1.0 }\n", "Hurwitz"),
    "master_owned": (GOOD + "\n[parameters]\ncontroller = { degree = 3.0 }\n", "set by the master"),
    "no_vehicles": ("[graph]\nedges = []\n", "vehicles"),
}


@pytest.mark.parametrize("case", list(BAD_TOML))
def test_bad_scenario_file(tmp_path, case):
    text, needle = BAD_TOML[case]
    f = tmp_path / f"{case}.toml"
    f.write_text(textwrap.dedent(text))
    out = tmp_path / "out"
    r = cli("run", f, "--out", out, "--quiet")
    assert_bad(r, str(f), needle)
    assert not out.exists()


@pytest.mark.parametrize("args,needle", [
    (["run", "nosuch"], "unknown scenario 'nosuch'"),
    (["run", "paper", "--step", "0"], "--step"),
    (["run", "paper", "--step", "-1"], "--step"),
    (["run", "paper", "--t-learn", "5"], "longer than the learning"),
    (["run", "paper", "--vehicles", "8"], "--vehicles"),
    (["run", "paper", "--engine", "warp"], "--engine"),
    (["run", "missing.toml"], "no such scenario file"),
])
def test_bad_cli_input(tmp_path, args, needle):
    r = cli(*args, "--out", tmp_path / "out")
    assert_bad(r, needle)
    assert not (tmp_path / "out").exists()


@pytest.mark.long
def test_bad_weights_files(tmp_path, paper_run):
    out, _ = paper_run
    trunc = tmp_path / "trunc.npz"
    trunc.write_bytes((out / "weights.npz").read_bytes()[:200])
    wrong = tmp_path / "wrong.npz"
    np.savez(wrong, W_bar=np.zeros((3, 25, 2)), lattice=np.zeros(7), centres=np.zeros((25, 2)))
    with np.load(out / "weights.npz") as z:
        d = {k: z[k] for k in z.files}
    d["lattice"] = d["lattice"] + 0.5
    lat = tmp_path / "lattice.npz"
    np.savez(lat, **d)
    d2 = dict(d, lattice=d["lattice"] - 0.5, W_bar=np.full((4, 25, 2), np.nan))
    nan = tmp_path / "nan.npz"
    np.savez(nan, **d2)
    pick = tmp_path / "pickle.npz"
    np.savez(pick, W_bar=np.array([object()], dtype=object), lattice=np.zeros(7), centres=np.zeros((25, 2)))
    for f, needle in ((trunc, "not a readable"), (wrong, "shape (3, 25, 2)"), (lat, "different RBF lattice"),
                      (nan, "NaN"), (pick, "pickle"), (tmp_path / "none.npz", "no such weights file")):
        r = cli("run", "paper", "--weights", f, "--out", tmp_path / "o", *SHORT)
        assert_bad(r, str(f), needle)
        assert not (tmp_path / "o").exists()


def test_compare_two_runs(paper_run, tmp_path):
    out, _ = paper_run
    r = cli("run", "paper", "--engine", "monolithic", "--out", tmp_path / "m", *SHORT, "--no-figures")
    assert r.returncode == 0, r.stderr
    r = cli("compare", out, tmp_path / "m")
    assert r.returncode == 0, r.stderr
    assert "W_bar_rel_l2_diff" in r.stdout and "learning.tracking_rms_rel_diff" in r.stdout
    # the printed numbers are the runs' own: |a - b| / b per vehicle, and ||W_a - W_b|| / ||W_b||
    ma, mb = (json.loads((d / "metrics.json").read_text()) for d in (out, tmp_path / "m"))
    line = next(x for x in r.stdout.splitlines() if "learning.tracking_rms_rel_diff" in x)
    printed = [float(v.strip(" %")) for v in line.split(":", 1)[1].split("(")[0].split(",")]
    a, b = np.array(ma["learning"]["tracking_rms"]), np.array(mb["learning"]["tracking_rms"])
    assert np.allclose(printed, np.abs(a - b) / b * 100, atol=0.006)
    Wa = np.load(out / "weights.npz", allow_pickle=False)["W_bar"]
    Wb = np.load(tmp_path / "m" / "weights.npz", allow_pickle=False)["W_bar"]
    line = next(x for x in r.stdout.splitlines() if "W_bar_rel_l2_diff" in x)
    printed = [float(v.strip(" %")) for v in line.split(":", 1)[1].split("(")[0].split(",")]
    want = [np.linalg.norm(Wa[i] - Wb[i]) / np.linalg.norm(Wb[i]) * 100 for i in range(4)]
    assert np.allclose(printed, want, atol=0.006) and max(want) > 0  # two engines never agree to the bit
    r = cli("compare", out, tmp_path / "nowhere")
    assert_bad(r, "metrics.json: no such file")


@pytest.mark.long
def test_compare_refuses_runs_it_cannot_compare(paper_run, tmp_path, native_fmus):
    """Fleets of different sizes (the paper's 4 vehicles against 70, whose series is Parquet), a folder with no series
    but metrics.json, and one whose only series is not a phase's (an SSP run's ssp.csv): one line, exit 2, naming
    why; a fleet against itself still compares."""
    out, _ = paper_run
    r = cli("run", "fleet", "--vehicles", "70", "--flavour", "native", *QUICK, "--out", tmp_path / "f70")
    assert r.returncode == 0, r.stderr
    assert_cli_error(cli("compare", out, tmp_path / "f70"), "is a run of 4 vehicles", "of 70", "one fleet")
    only = tmp_path / "metrics_only"
    only.mkdir()
    shutil.copy(out / "metrics.json", only)
    assert_cli_error(cli("compare", out, only), f"{only}: no series of a phase to compare", "no series at all")
    ssp = tmp_path / "ssp_run"
    ssp.mkdir()
    shutil.copy(out / "metrics.json", ssp)
    shutil.copy(out / "learning.csv", ssp / "ssp.csv")
    assert_cli_error(cli("compare", ssp, out), f"{ssp}: no series of a phase", "only ssp.csv")
    r = cli("compare", tmp_path / "f70", tmp_path / "f70")
    assert r.returncode == 0, r.stderr
    assert "learning.tracking_error_max_gap_m" in r.stdout and "(max 0 m)" in r.stdout


def test_a_missing_mpi_names_the_flag_in_the_cli_and_the_setting_in_the_api(tmp_path, monkeypatch):
    """pipeline.mpi_world's error is a SettingError: the CLI renders it with --distributed, the API says
    distributed (a DistributedError all the same)."""
    code = f"""
import sys
sys.modules["mpi4py"] = None
from orchestrator.cli import main
sys.exit(main(["sweep", "pair", "--set", "plant.m=2", "--distributed", "--out", r"{tmp_path / 'sw'}"]))
"""
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=300)
    assert_cli_error(r, "--distributed needs mpi4py and an MPI runtime: pip install 'cdl-fmu[mpi]'")
    assert "`" not in r.stderr
    from orchestrator import pipeline
    from orchestrator.fmi_master.errors import DistributedError

    monkeypatch.setitem(sys.modules, "mpi4py", None)
    with pytest.raises(DistributedError) as e:
        pipeline.mpi_world()
    assert str(e.value) == "distributed needs mpi4py and an MPI runtime: pip install 'cdl-fmu[mpi]'"


@pytest.mark.long
def test_builtin_names_resolve_beside_folders_of_that_name(tmp_path, fmu_cache):
    (tmp_path / "pair").mkdir()
    r = cli("run", "pair", *QUICK, "--out", "pair", cwd=tmp_path)  # also an earlier run's --out pair
    assert r.returncode == 0, r.stderr
    r = cli("run", "pair", *QUICK, "--out", "pair", cwd=tmp_path)
    assert r.returncode == 0, r.stderr
    (tmp_path / "mine").mkdir()
    assert_cli_error(cli("run", "mine", cwd=tmp_path), "is a folder", "mine/scenario.toml")
    shutil.copy(tmp_path / "pair" / "scenario.toml", tmp_path / "mine" / "scenario.toml")
    r = cli("run", "mine/scenario.toml", *QUICK, "--out", "again", cwd=tmp_path)
    assert r.returncode == 0, r.stderr


def test_the_monolithic_engine_needs_neither_pythonfmu_nor_fmpy(tmp_path):
    """Interface declarations (cdl_fmu/slaves/interface.py) are plain data: the reference simulator runs
    in a process where pythonfmu and fmpy cannot be imported."""
    code = f"""
import sys
sys.modules["pythonfmu"] = None
sys.modules["fmpy"] = None
from orchestrator.cli import main
rc = main(["run", "pair", "--engine", "monolithic", "--t-learn", "0.2", "--window", "0.1", "--t-exp", "0.1",
           "--quiet", "--no-figures", "--out", r"{tmp_path / 'm'}"])
sys.exit(rc)
"""
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stderr[-2000:]
    assert json.loads((tmp_path / "m" / "metrics.json").read_text())["complete"] is True


def test_a_scenario_error_from_a_flag_names_the_flag(tmp_path):
    """A scenario key a flag set is named with the flag beside it: `--t-learn 10` makes the paper's window too long,
    and the line names `simulation.wbar_window` and `--window`; a learning phase off the step names `--t-learn`."""
    r = cli("run", "paper", "--t-learn", "10", "--out", tmp_path / "o")
    assert_cli_error(r, "simulation.wbar_window (--window)", "longer than the learning phase (10 s)")
    r = cli("run", "pair", "--step", "0.003", "--out", tmp_path / "o")
    assert_cli_error(r, "simulation.t_learn (--t-learn)", "not a multiple of the step 0.003 s")
    assert not (tmp_path / "o").exists()


@pytest.mark.long
def test_every_run_names_what_produced_it(tmp_path, native_fmus, native3_fmus):
    """The printed summary's first line, metrics.json and compare name the engine, the interface, the FMI version,
    the flavour, the stepping and the loop: a model-exchange run never calls itself co-simulation."""
    quick = ("--t-learn", "0.2", "--window", "0.1", "--t-exp", "0.1", "--quiet", "--no-figures")
    runs = {
        "me3": (("--flavour", "native", "--interface-type", "me", "--fmi-version", "3", "--loop", "interpreted"),
                "pair (cosim, me, FMI 3.0, native FMUs, rk4, interpreted loop; step 0.001 s, 300 steps",
                dict(engine="cosim", interface="me", fmi_version=3, flavour="native", stepping="rk4",
                     loop="interpreted")),
        "cs2": (("--stepping", "jacobi"),
                "pair (cosim, cs, FMI 2.0, python FMUs, jacobi, compiled loop; step 0.001 s, 300 steps",
                dict(engine="cosim", interface="cs", fmi_version=2, flavour="python", stepping="jacobi",
                     loop="compiled")),
        "mono": (("--engine", "monolithic"), "pair (monolithic; step 0.001 s, 300 steps", dict(engine="monolithic")),
    }
    for name, (args, summary, kind) in runs.items():
        r = cli("run", "pair", "--out", tmp_path / name, *quick, *args)
        assert r.returncode == 0, r.stderr
        assert r.stdout.splitlines()[0].startswith(summary), r.stdout
        m = json.loads((tmp_path / name / "metrics.json").read_text())
        assert m["scenario"] == "pair" and {k: m.get(k) for k in kind} == kind, m
        assert not {"interface", "fmi_version", "flavour", "stepping", "loop"} - set(m) or name == "mono"
    r = cli("compare", tmp_path / "me3", tmp_path / "mono")
    assert r.returncode == 0, r.stderr
    assert r.stdout.splitlines()[0] == (f"{tmp_path / 'me3'} (cosim, me, FMI 3.0, native FMUs, rk4, interpreted loop) "
                                        f"against {tmp_path / 'mono'} (monolithic):"), r.stdout
