"""The Python API as a user calls it: a scenario changed from Python, run on either engine, flavour, interface
and FMI version, its results as arrays; the numbers those of the CLI's run, bit for bit; bad input as the CLI's
one-line errors."""
import filecmp

import numpy as np
import pytest

from orchestrator import api
from orchestrator.fmi_master.errors import BadInput

from ..helpers import cli

pytestmark = pytest.mark.integration
SHORT = {"simulation.t_learn": 3.0, "simulation.wbar_window": 1.5, "simulation.t_exp": 1.0}


def test_a_run_from_python_is_the_clis_run(tmp_path, native_fmus):
    s = api.scenario("paper").set({**SHORT, "controller.Kx": 1.5})
    r = api.run(s, flavour="native", out=tmp_path / "api")
    assert r.out == tmp_path / "api"
    assert set(r.series) == {"learning", "experience"}
    x = r.series["learning"]["plant_1.x"]
    assert x.dtype == np.float64 and len(x) > 100 and np.isfinite(x).all()
    assert r.weights["W_bar"].shape == (4, 25, 2)
    assert len(r.metrics["learning"]["tracking_rms"]) == 4
    toml = tmp_path / "api" / "scenario.toml"
    assert "Kx = 1.5" in toml.read_text()
    c = cli("run", toml, "--flavour", "native", "--out", tmp_path / "cli", "--quiet", "--no-figures")
    assert c.returncode == 0, c.stderr
    for f in ("learning.csv", "experience.csv", "weights.npz"):
        assert filecmp.cmp(tmp_path / "api" / f, tmp_path / "cli" / f, shallow=False), f


def test_a_run_without_a_folder_leaves_nothing_and_the_gain_changes_the_result(native_fmus):
    base = api.scenario("paper").set(SHORT)
    a = api.run(base, flavour="native")
    b = api.run(base.set({"controller.Kx": 3.0}), flavour="native")
    assert a.out is None and b.out is None
    assert a.metrics["learning"]["tracking_rms"] != b.metrics["learning"]["tracking_rms"]


def test_the_engines_interfaces_and_fmi_versions_from_python(native_fmus, native3_fmus):
    s = api.scenario("paper").set(SHORT)
    me2 = api.run(s, flavour="native", interface="me")
    me3 = api.run(s, flavour="native", interface="me", fmi_version=3)
    assert np.array_equal(me2.series["learning"], me3.series["learning"], equal_nan=False)
    mono = api.run(s, engine="monolithic")
    gap = np.max(np.abs(np.array(mono.metrics["learning"]["tracking_rms"]) -
                        np.array(me2.metrics["learning"]["tracking_rms"])))
    assert gap < 1e-6


@pytest.mark.parametrize("values, needle", [
    ({"controller.nope": 1.0}, "controller has no parameter 'nope'"),
    ({"simulation.t_learn": "long"}, "t_learn"),
    ({"elsewhere.x": 1.0}, "elsewhere"),
    ({"fmus.colour": "red"}, "colour"),
    ({"fmus.fmi_version": 4}, "fmi_version"),
    ({"vehicles.9.parameters.plant.m": 3.0}, "not an index"),
    ({"sensor.seed": "abc"}, "seed"),
])
def test_bad_keys_and_values_are_the_clis_one_line_errors(values, needle):
    with pytest.raises(BadInput) as e:
        api.scenario("paper").set(values)
    assert needle in str(e.value) and "\n" not in str(e.value)


def test_any_key_of_the_scenario_file_by_its_dotted_path():
    s = api.scenario("paper").set({"vehicles.1.parameters.plant.m": 2.5, "fmus.flavour": "native",
                                   "experience.assignment": [2, 3, 1, 4]})
    assert s.resolved.plant[1]["m"] == 2.5 and s.resolved.plant[0]["m"] == 2.0
    assert s.resolved.model.fmus.flavour == "native"
    assert s.resolved.model.experience.assignment == [2, 3, 1, 4]


def test_impossible_combinations_are_one_line_before_anything_runs():
    """The same checks as the CLI's, their messages naming the settings (the scenario's keys, the run's keywords),
    never a command-line flag."""
    s = api.scenario("paper")
    for kw, needle in (({"interface": "me"}, "fmus.flavour native"), ({"fmi_version": 3}, "fmus.flavour native"),
                       ({"engine": "warp"}, "engine 'warp'"),
                       ({"engine": "monolithic", "flavour": "native"}, "engine monolithic"),
                       ({"weights": "w.npz", "s": api.scenario("ablation")}, "takes no weights")):
        kw = dict(kw)
        with pytest.raises(BadInput, match=needle) as info:
            api.run(kw.pop("s", s), **kw)
        assert "--" not in str(info.value), info.value
    with pytest.raises(BadInput, match="no such scenario file"):
        api.scenario("no/such/file.toml")


def test_a_sweep_from_python(tmp_path, native_fmus):
    s = api.scenario("paper").set({**SHORT, "fmus.flavour": "native"})
    r = api.sweep(s, {"controller.Kx": [1.0, 2.0]}, jobs=2)
    assert r.out is None and len(r.table) == 2
    assert list(r.table["controller.Kx"]) == [1.0, 2.0]
    assert np.isfinite(r.table["learning_tracking_rms_max"]).all()


def test_a_long_set_up_shows_its_progress(native_fmus, monkeypatch, capsys):
    """A phase whose set-up takes long (here: any, the thresholds set to 0 s) shows "setting up" with the instances
    set up and initialised so far on the progress bar, then the bar runs on over simulated time, to its end."""
    from orchestrator import runner
    from orchestrator.fmi_master.execution import Execution

    monkeypatch.setattr(runner._Progress, "SETUP_SHOWN_AFTER", 0.0)
    monkeypatch.setattr(Execution, "PROGRESS_EVERY", -1.0)
    s = api.scenario("fleet").set({"simulation.t_learn": 0.2, "simulation.wbar_window": 0.1,
                                   "simulation.t_exp": 0.1})
    api.run(s, flavour="native", progress=True)
    err = capsys.readouterr().err
    assert "learning: setting up" in err and "/128 instances" in err, err[-2000:]  # 16 vehicles, 4 FMUs, 2 passes
    assert "experience: setting up" in err
    assert "experience: 100%" in err and "0.3/0.3 s sim" in err, err[-500:]
