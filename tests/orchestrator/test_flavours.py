"""Our master runs either flavour of the FMUs: the scenario's [fmus] flavour and --flavour on every command that
runs or exports FMUs; the native flavour gives the Python flavour's numbers; bad requests are one line, exit 2."""
import json

import numpy as np
import pytest

from ..helpers import SHORT, assert_bad, cli

pytestmark = pytest.mark.integration
QUICK = [*SHORT, "--no-figures"]


def _scenario(tmp_path, extra):
    f = tmp_path / "s.toml"
    f.write_text('name = "fl"\n[graph]\nedges = [[1, 2]]\n[[vehicles]]\nreference = { a_x = 1.0, a_y = 2.0 }\n'
                 '[[vehicles]]\nreference = { a_x = 2.0, a_y = 1.0 }\n' + extra)
    return f


@pytest.fixture(scope="module")
def both(tmp_path_factory, fmu_cache, native_fmus):
    d = tmp_path_factory.mktemp("flavours")
    for flavour in ("python", "native"):
        r = cli("run", "paper", "--flavour", flavour, "--out", d / flavour, *QUICK)
        assert r.returncode == 0, r.stderr
    return d


def test_the_native_paper_run_is_the_python_one_bit_for_bit(both):
    """The same closed loop in C and in the Python core with Numba: the recorded series and the weights are
    identical here (the tolerance of the issue, 1e-9 relative, is not needed on this machine)."""
    for csv in ("learning.csv", "experience.csv"):
        assert (both / "native" / csv).read_bytes() == (both / "python" / csv).read_bytes(), csv
    with np.load(both / "native" / "weights.npz") as a, np.load(both / "python" / "weights.npz") as b:
        assert np.array_equal(a["W_bar"], b["W_bar"]) and np.array_equal(a["W_final"], b["W_final"])
    ma = json.loads((both / "native" / "metrics.json").read_text())
    mb = json.loads((both / "python" / "metrics.json").read_text())
    assert ma["learning"]["tracking_rms"] == mb["learning"]["tracking_rms"]
    assert "flavour = \"native\"" in (both / "native" / "scenario.toml").read_text()


def test_the_scenario_key_chooses_the_flavour(tmp_path, native_fmus):
    r = cli("run", _scenario(tmp_path, '[fmus]\nflavour = "native"\n'), "--out", tmp_path / "out", *QUICK)
    assert r.returncode == 0, r.stderr
    again = cli("run", tmp_path / "out" / "scenario.toml", "--out", tmp_path / "again", *QUICK)
    assert again.returncode == 0, again.stderr
    assert (tmp_path / "out" / "learning.csv").read_bytes() == (tmp_path / "again" / "learning.csv").read_bytes()


@pytest.mark.parametrize("case,args,needles", [
    ("unknown flavour in a scenario", None, ("fmus.flavour", "'python' or 'native'")),
    ("unknown flavour on the command line", ["--flavour", "rust"], ("--flavour", "rust")),
    ("the monolithic engine", ["--flavour", "native", "--engine", "monolithic"], ("monolithic", "native")),
])
def test_bad_flavour_requests_are_one_line(tmp_path, native_fmus, case, args, needles):
    if case == "unknown flavour in a scenario":
        f = _scenario(tmp_path, '[fmus]\nflavour = "java"\n')
        r = cli("run", f, "--out", tmp_path / "o", *QUICK)
    else:
        r = cli("run", "pair", *args, "--out", tmp_path / "o", *QUICK)
    assert_bad(r, *needles)
    assert not (tmp_path / "o").exists()


def test_a_noisy_sensor_draws_the_same_numbers_in_both_flavours(tmp_path, native_fmus):
    """A scenario with [sensor] (noise, sampling, quantization, latency, a seed): the native PoseSensor draws
    NumPy's normals from the same PCG64 streams, so the whole closed loop is the same, bit for bit."""
    sensor = "[sensor]\nnoise_std = 0.001\nperiod = 0.004\nquant_x = 0.0005\nlatency = 1\nseed = 11\n"
    f = _scenario(tmp_path, sensor)
    for flavour in ("python", "native"):
        r = cli("run", f, "--flavour", flavour, "--out", tmp_path / flavour, *QUICK)
        assert r.returncode == 0, r.stderr
    for csv in ("learning.csv", "experience.csv"):
        a, b = ((tmp_path / fl / csv).read_bytes() for fl in ("python", "native"))
        assert a == b, csv
    data = np.genfromtxt(tmp_path / "native" / "learning.csv", delimiter=",", names=True, deletechars="")
    assert np.any(data["sensor_1.x_meas"] != data["plant_1.x"])  # the noise is there


@pytest.mark.long
def test_build_validate_and_export_a_native_controller(tmp_path, both):
    out = tmp_path / "fmus"
    r = cli("build", "--flavour", "native", "--out", out)
    assert r.returncode == 0, r.stderr
    assert sorted(p.stem for p in out.glob("*.fmu")) == ["CdlController", "EllipseReference", "HighGainObserver",
                                                        "PoseSensor", "UnicyclePlant"]
    r = cli("validate", "--flavour", "native")
    assert r.returncode == 0 and r.stdout.count(": ok") == 5, r.stdout + r.stderr
    trained = tmp_path / "Trained.fmu"
    r = cli("export-controller", "--weights", both / "python" / "weights.npz", "--vehicle", "1", "--flavour", "native",
            "--out", trained)
    assert r.returncode == 0 and "zero problems" in r.stdout, r.stdout + r.stderr
    import zipfile

    with zipfile.ZipFile(trained) as zf:
        assert 'needsExecutionTool="false"' in zf.read("modelDescription.xml").decode()
        assert not [n for n in zf.namelist() if n.endswith(".py")]
    # the trained controller is a model-exchange FMU too: its weights are states with zero derivatives (input_exp)
    from fmpy import read_model_description, simulate_fmu

    md = read_model_description(str(trained))
    assert md.modelExchange is not None and len(md.derivatives) == 50
    start = {"x_r": 0.5, "v_r": 1.0, "omega_r": 0.5, "v_hat": 0.5, "omega_hat": 0.3}
    me = simulate_fmu(str(trained), fmi_type="ModelExchange", solver="CVode", stop_time=1.0, start_values=start)
    cs = simulate_fmu(str(trained), fmi_type="CoSimulation", stop_time=1.0, start_values=start)
    assert me["W_hat_norm1_v"][-1] == cs["W_hat_norm1_v"][-1] > 0  # the learned weights, unchanged
    np.testing.assert_allclose(me["tau_right"][-1], cs["tau_right"][-1], rtol=1e-12)


@pytest.mark.long
def test_export_ssp_in_the_native_flavour_runs_in_our_master(tmp_path, native_fmus):
    """The exported archive carries native FMUs only (the exchange FMU too) and runs in our master as the
    Python flavour's archive does."""
    import zipfile

    runs = {}
    for flavour in ("native", "python"):
        ssp = tmp_path / f"{flavour}.ssp"
        r = cli("export-ssp", "pair", "--flavour", flavour, "--out", ssp)
        assert r.returncode == 0, r.stderr
        r = cli("run", ssp, "--stepping", "jacobi", "--t-learn", "1", "--out", tmp_path / flavour, "--quiet")
        assert r.returncode == 0, r.stderr
        runs[flavour] = np.loadtxt(tmp_path / flavour / "ssp.csv", delimiter=",", skiprows=1)
        if flavour == "native":
            with zipfile.ZipFile(ssp) as zf:
                for name in [n for n in zf.namelist() if n.endswith(".fmu")]:
                    zf.extract(name, tmp_path / "x")
                    with zipfile.ZipFile(tmp_path / "x" / name) as fmu:
                        md = fmu.read("modelDescription.xml").decode()
                    assert 'needsExecutionTool="false"' in md, name
    assert np.array_equal(runs["native"], runs["python"])


def test_a_sweep_in_the_native_flavour(tmp_path, native_fmus):
    r = cli("sweep", "pair", "--flavour", "native", "--set", "observer.eps=0.01,0.02", "--set", "simulation.t_learn=1",
            "--set", "simulation.wbar_window=0.5", "--set", "simulation.t_exp=0.5", "--jobs", "2", "--out",
            tmp_path / "sw", "--quiet", timeout=600)
    assert r.returncode == 0, r.stderr
    rows = (tmp_path / "sw" / "sweep.csv").read_text().splitlines()
    assert len(rows) == 3
    assert 'flavour = "native"' in next((tmp_path / "sw").glob("*/scenario.toml")).read_text()
