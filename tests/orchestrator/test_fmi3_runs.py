"""Our master runs the FMI 3.0 FMUs: the paper run and the ablation give the FMI 2.0 numbers bit for bit, in both
interfaces and both loops; what cannot run is one line."""
import filecmp
import json

import pytest

from ..helpers import assert_bad, cli, without_times

pytestmark = pytest.mark.integration
SHORT = ["--t-learn", "3", "--window", "1.5", "--t-exp", "1", "--quiet", "--no-figures"]


#: what metrics.json says produced a run (which differs between the runs compared here; the numbers do not): the
#: identity is a digest over the FMUs' files among others, so that a checkpoint never resumes with other FMUs
KIND = ("fmi_version", "loop", "identity")


def _same(a, b):
    files = sorted(a.glob("*.csv")) + sorted(a.glob("*.npz"))
    assert files
    for f in files:
        assert filecmp.cmp(f, b / f.name, shallow=False), f.name
    ma, mb = (json.loads((d / "metrics.json").read_text()) for d in (a, b))
    assert all(k in ma and k in mb for k in KIND)
    assert {k: v for k, v in without_times(ma).items() if "time" not in k and k not in KIND} == \
        {k: v for k, v in without_times(mb).items() if "time" not in k and k not in KIND}


@pytest.mark.long
@pytest.mark.parametrize("interface", ["cs", "me"])
def test_the_paper_run_with_fmi3_gives_the_fmi2_bits(tmp_path, interface, native_fmus, native3_fmus):
    outs = {}
    for version, loop in ((2, "compiled"), (3, "compiled"), (3, "interpreted")):
        out = outs[(version, loop)] = tmp_path / f"{version}-{loop}"
        r = cli("run", "paper", "--flavour", "native", "--fmi-version", str(version), "--interface-type", interface,
                "--loop", loop, "--out", out, *SHORT)
        assert r.returncode == 0, r.stderr
    _same(outs[(2, "compiled")], outs[(3, "compiled")])
    _same(outs[(2, "compiled")], outs[(3, "interpreted")])
    assert "fmi_version = 3" in (outs[(3, "compiled")] / "scenario.toml").read_text()


def test_the_ablation_with_fmi3_gives_the_fmi2_bits(tmp_path, native_fmus, native3_fmus):
    for version in (2, 3):
        r = cli("run", "ablation", "--flavour", "native", "--fmi-version", str(version), "--out",
                tmp_path / str(version), *SHORT)
        assert r.returncode == 0, r.stderr
    _same(tmp_path / "2", tmp_path / "3")


@pytest.mark.long
def test_a_scenario_asks_for_fmi3_in_its_fmus_table(tmp_path, native3_fmus):
    """The resolved scenario of an FMI 3.0 run says fmi_version = 3 in [fmus]; rerun from it, it runs the same;
    fmi_version = 4 is one line."""
    r = cli("run", "paper", "--flavour", "native", "--fmi-version", "3", "--out", tmp_path / "a", *SHORT)
    assert r.returncode == 0, r.stderr
    toml = tmp_path / "a" / "scenario.toml"
    r = cli("run", toml, "--out", tmp_path / "b", *SHORT)
    assert r.returncode == 0, r.stderr
    _same(tmp_path / "a", tmp_path / "b")
    bad = tmp_path / "bad.toml"
    bad.write_text(toml.read_text().replace("fmi_version = 3", "fmi_version = 4"))
    assert_bad(cli("run", bad, "--out", tmp_path / "c", *SHORT), "fmi_version")


def test_fmi3_combinations_that_cannot_run_are_one_line(tmp_path):
    assert_bad(cli("run", "paper", "--fmi-version", "3", "--out", tmp_path / "a", *SHORT), "--flavour native")
    assert_bad(cli("run", "paper", "--fmi-version", "3", "--flavour", "native", "--engine", "monolithic",
                    "--out", tmp_path / "b", *SHORT), "--engine cosim")
    assert_bad(cli("run", "paper", "--fmi-version", "4", "--out", tmp_path / "c", *SHORT), "--fmi-version")
