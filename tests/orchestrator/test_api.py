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


@pytest.mark.parametrize("vehicles, needle", [
    (0, "vehicles: must be >= 1 (got 0)"), (-3, "vehicles: must be >= 1 (got -3)"),
    (2.5, "vehicles: 2.5 is not an integer"), ("3", "vehicles: '3' is not an integer"),
    (True, "vehicles: True is not an integer"),
])
def test_a_fleet_size_is_checked_as_the_clis_vehicles(vehicles, needle):
    """The CLI's check of --vehicles (orchestrator.checks.count) and its words; a Python value must be an int."""
    with pytest.raises(BadInput) as e:
        api.scenario("fleet", vehicles=vehicles)
    assert str(e.value) == needle
    with pytest.raises(BadInput, match="vehicles applies to the built-in 'fleet' scenario only"):
        api.scenario("paper", vehicles=3)


@pytest.mark.parametrize("key, value, needle", [
    ("simulation.step", 0, "must be a finite number > 0 (got 0)"),
    ("simulation.t_learn", -3, "must be a finite number >= 0 (got -3)"),
    ("simulation.t_learn", "3", "'3' is not a number"),
    ("simulation.wbar_window", True, "True is not a number"),
    ("simulation.output_interval", float("inf"), "must be a finite number > 0 (got inf)"),
    ("plant.m", "3", "'3' is not a number"),
    ("controller.Kx", True, "True is not a number"),
    ("observer.eps", float("nan"), "must be a finite number (got nan)"),
    ("sensor.latency", 2.5, "must be a whole number >= 0 (got 2.5)"),
    ("sensor.noise_std", -3, "must be a finite number >= 0 (got -3)"),
    ("simulation.series", "xlsx", "invalid choice: 'xlsx' (choose from 'auto', 'csv', 'parquet')"),
    ("simulation.stepping", True, "invalid choice: True (choose from 'feedthrough', 'jacobi')"),
    ("fmus.fmi_version", "3", "invalid choice: '3' (choose from 2, 3)"),
])
def test_a_keys_value_is_checked_as_the_flag_that_sets_it(key, value, needle):
    with pytest.raises(BadInput) as e:
        api.scenario("paper").set({key: value})
    assert str(e.value) == f"set({key!r}): {needle}"


def test_the_api_and_the_cli_say_the_same_after_the_name(tmp_path):
    """One check, two ways of naming the value: the CLI's flag (argparse's "argument --vehicles: ...") and the API's
    keyword or key; a run's keywords and a sweep's values are checked alike."""
    for args, call, name in ((["run", "fleet", "--vehicles", "0"], lambda: api.scenario("fleet", vehicles=0),
                              "vehicles: "),
                             (["run", "pair", "--step", "0"], lambda: api.scenario("pair").set({"simulation.step": 0}),
                              "set('simulation.step'): ")):
        r = cli(*args, "--out", tmp_path / "o")
        with pytest.raises(BadInput) as e:
            call()
        assert r.stderr.strip().endswith(str(e.value)[len(name):]), (r.stderr, str(e.value))
    with pytest.raises(BadInput, match=r"^interface: invalid choice: 'xx' \(choose from 'cs', 'me'\)$"):
        api.run("pair", interface="xx")
    with pytest.raises(BadInput, match=r"^sweep\('observer.eps'\): 'abc' is not a number$"):
        api.sweep("pair", {"observer.eps": ["abc"]})


def test_the_checks_domains_are_the_scenario_files():
    """orchestrator.checks.SIMULATION (the flags', the sweep's and the API's checks) and the scenario file's schema
    (pydantic) agree on every number of [simulation]: > 0 where the file says gt=0, >= 0 where it says ge=0."""
    from annotated_types import Ge, Gt

    from orchestrator import checks
    from orchestrator.scenario import Simulation

    for name, check in checks.SIMULATION.items():
        bounds = {type(m): m for m in Simulation.model_fields[name].metadata}
        assert (check is checks.positive) == (Gt in bounds and bounds[Gt].gt == 0), name
        assert (check is checks.nonnegative) == (Ge in bounds and bounds[Ge].ge == 0), name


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
