"""A user's own FMU in our master, through the real CLI: the documented third-party plant (built by plain
PythonFMU) with and without its dependency declaration, a plant that refuses its parameters, the monolithic
engine's refusal, ``validate``'s explanation, and a clean exit of a process that ran PythonFMU's own binary."""
import csv
import json
from pathlib import Path

import numpy as np
import pytest

from ..helpers import QUICK, assert_cli_error, cli

pytestmark = pytest.mark.integration
EXAMPLE = Path(__file__).resolve().parents[2] / "examples" / "third_party_plant" / "my_unicycle_plant.py"


@pytest.fixture(scope="module")
def third_party(tmp_path_factory, fmu_cache):
    """The documented third-party plant, built by plain PythonFMU, with and without its dependency
    declaration; and the pair scenario run with the built-in plant."""
    from pythonfmu.builder import FmuBuilder

    d = tmp_path_factory.mktemp("third")
    out = {}
    for key, declare in (("declared", True), ("undeclared", False)):
        src = d / key / EXAMPLE.name
        src.parent.mkdir()
        text = EXAMPLE.read_text()
        assert "import cdl_fmu" not in text and "from cdl_fmu" not in text
        if not declare:
            text = text.replace("DECLARE_DEPENDENCIES = True", "DECLARE_DEPENDENCIES = False")
        src.write_text(text)
        out[key] = Path(FmuBuilder.build_FMU(src, dest=src.parent))
    r = cli("run", "pair", "--t-learn", "2", "--window", "1", "--t-exp", "1", "--out", d / "builtin", "--quiet",
            "--no-figures")
    assert r.returncode == 0, r.stderr
    out["scenario"] = (d / "builtin" / "scenario.toml").read_text()
    out["builtin"] = d / "builtin"
    return out


def _with_plant(tmp_path, third_party, fmu: Path) -> Path:
    f = tmp_path / "s.toml"
    f.write_text(third_party["scenario"] + f'\n[fmus]\nplant = "{fmu}"\n')
    return f


def _positions(run: Path, phase: str) -> np.ndarray:
    with open(run / f"{phase}.csv") as f:
        rows = list(csv.reader(f))
    head = rows[0]
    cols = [i for i, c in enumerate(head) if c.startswith("plant_") and c.split(".")[1] in ("x", "y")]
    return np.array([[float(r[i]) for i in cols] for r in rows[1:]])


@pytest.mark.long
def test_an_initialisation_failure_in_a_scenario_leaves_nothing(tmp_path, third_party):
    """A plant FMU whose parameters are refused at initialization: exit 2, one line, and no output folder
    (nor any file of the run in an existing one)."""
    src = tmp_path / "strict" / EXAMPLE.name
    src.parent.mkdir()
    src.write_text(EXAMPLE.read_text().replace(
        "    def exit_initialization_mode(self):\n",
        "    def exit_initialization_mode(self):\n        raise ValueError('m must be at least 3 kg here')\n"))
    from pythonfmu.builder import FmuBuilder

    fmu = Path(FmuBuilder.build_FMU(src, dest=src.parent))
    scenario = _with_plant(tmp_path, third_party, fmu)
    out = tmp_path / "out"
    r = cli("run", scenario, "--out", out, *QUICK)
    assert_cli_error(r, "plant_1", "fmi2ExitInitializationMode")
    assert not out.exists()
    out.mkdir()
    (out / "mine.txt").write_text("kept")
    r = cli("run", scenario, "--out", out, *QUICK)
    assert r.returncode == 2
    assert sorted(p.name for p in out.iterdir()) == ["mine.txt"]


def test_undeclared_dependencies_are_one_line_naming_the_fmu(tmp_path, third_party):
    out = tmp_path / "out"
    r = cli("run", _with_plant(tmp_path, third_party, third_party["undeclared"]), "--out", out, *QUICK)
    assert_cli_error(r, "algebraic loop", "MyUnicyclePlant.fmu", "outputs x, y, theta", 'dependencies=""',
                     "--stepping jacobi")
    assert not out.exists()


def test_jacobi_runs_a_plant_without_declared_dependencies(tmp_path, third_party):
    out = tmp_path / "out"
    r = cli("run", _with_plant(tmp_path, third_party, third_party["undeclared"]), "--out", out, "--stepping",
            "jacobi", *QUICK)
    assert r.returncode == 0, r.stderr
    assert json.loads((out / "metrics.json").read_text())["complete"] is True


def test_the_third_party_plant_matches_the_builtin_plant(tmp_path, third_party):
    out = tmp_path / "out"
    r = cli("run", _with_plant(tmp_path, third_party, third_party["declared"]), "--out", out, "--quiet",
            "--no-figures")
    assert r.returncode == 0, r.stderr
    for phase in ("learning", "experience"):
        mine, ours = _positions(out, phase), _positions(third_party["builtin"], phase)
        assert mine.shape == ours.shape and np.max(np.abs(ours)) > 0.1
        assert np.max(np.abs(mine - ours)) < 1e-9


def test_monolithic_engine_refuses_user_fmus(tmp_path, third_party, fmu_cache):
    out = tmp_path / "out"
    r = cli("run", _with_plant(tmp_path, third_party, third_party["declared"]), "--engine", "monolithic", "--out",
            out, *QUICK)
    assert_cli_error(r, "monolithic", "[fmus]", "plant")
    assert not out.exists()
    r = cli("run", "pair", "--engine", "monolithic", "--fmus", fmu_cache, "--out", out, *QUICK)
    assert_cli_error(r, "--fmus")


def test_validate_explains_undeclared_dependencies(third_party):
    r = cli("validate", third_party["undeclared"])
    assert r.returncode == 1
    assert "declare no dependencies" in r.stdout and 'dependencies=""' in r.stdout  # ours, not only fmpy's
    assert "InitialUnknowns" in r.stdout
    r = cli("validate", third_party["declared"])
    assert r.returncode == 0 and r.stdout.strip().endswith(": ok"), r.stdout


def test_a_pythonfmu_binary_fmu_in_our_master_exits_cleanly(third_party, tmp_path):
    """The host-side PythonFMU workarounds (orchestrator/fmi_master/pythonfmu_compat.py) keep a process that ran an FMU
    carrying PythonFMU's own binary alive to a clean exit: 10 fresh processes, instances left unfreed."""
    import subprocess
    import sys

    code = f"""
from orchestrator.fmi_master.instances import instance
from orchestrator.fmi_master.loader import load_model
m = load_model(r"{third_party['declared']}")
for k in range(3):
    i = instance(m, f"p{{k}}"); i.instantiate(); i.setup(0.0); i.exit_init()
    s = i.stepper()
    for n in range(50):
        s(n * 1e-3, 1e-3)
print("OK")
"""
    for _ in range(10):
        r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120, cwd=tmp_path)
        assert r.returncode == 0 and r.stdout.strip() == "OK", (r.returncode, r.stderr[-1500:])
