"""SSP export, import, and a run of the exported system in a third-party master (libcosim)."""
import csv
import zipfile

import numpy as np
import pytest

from ..helpers import assert_bad, assert_cli_error, cli

pytestmark = pytest.mark.integration
T = 10.0  # seconds of learning compared with libcosim


def _last(path):
    with open(path) as f:
        header = next(csv.reader(f))
    data = np.loadtxt(path, delimiter=",", skiprows=1, ndmin=2)
    return header, data


@pytest.fixture(scope="module", params=["python", "native"])
def ssp(request, tmp_path_factory, fmu_cache):
    """The paper's learning phase as an SSP, with the FMUs of either flavour (the native one: no Python)."""
    if request.param == "native":
        request.getfixturevalue("native_fmus")
    d = tmp_path_factory.mktemp("ssp")
    f = d / "paper.ssp"
    r = cli("export-ssp", "paper", "--out", f, "--t-learn", str(T), "--window", "5", "--flavour", request.param)
    assert r.returncode == 0, r.stderr
    assert "valid SSP 1.0" in r.stdout
    return f


def test_export_is_schema_valid_with_our_instance_names(ssp):
    from fmpy.ssp.ssd import read_ssd

    ssd = read_ssd(str(ssp), validate=True)  # SSP 1.0 schema
    names = {e.name for e in ssd.system.elements}
    assert {"plant_1", "observer_2", "controller_3", "reference_4", "exchange"} <= names
    with zipfile.ZipFile(ssp) as zf:
        assert {"resources/UnicyclePlant.fmu", "resources/LaplacianExchange4.fmu"} <= set(zf.namelist())
        ssd_text = zf.read("SystemStructure.ssd").decode()
    assert 'FixedStepAlgorithm baseStepSize="0.001"' in ssd_text
    assert 'name="a[1,2]"' in ssd_text  # the graph travels as the exchange FMU's parameters


def test_ssp_round_trip_equals_the_master(ssp, tmp_path, models):
    """Our master on the exported SSP (graph as an exchange FMU) = our master on the scenario."""
    from orchestrator.fleet import run_cosim_phase
    from orchestrator.scenario import builtin, with_overrides

    r = cli("run", ssp, "--out", tmp_path / "s", "--quiet", "--t-learn", "2")
    assert r.returncode == 0, r.stderr
    header, data = _last(tmp_path / "s" / "ssp.csv")
    rs = with_overrides(builtin("paper"), t_learn=T, wbar_window=5.0)
    ref = run_cosim_phase(rs, models, 2.0, learning=True, references=rs.reference)
    col = {h: k for k, h in enumerate(header)}
    for i in (1, 4):
        np.testing.assert_allclose(data[:, col[f"plant_{i}.x"]], ref.series[f"plant_{i}.x"], rtol=0, atol=1e-12)
    W = np.array([data[-1, col[f"controller_2.W_hat[{k},{j}]"]] for k in range(1, 26) for j in (1, 2)])
    np.testing.assert_allclose(W, ref.W_final[1].ravel(), rtol=1e-12, atol=1e-15)


@pytest.mark.long
def test_libcosim_runs_the_exported_ssp(ssp, tmp_path):
    """libcosim (OSP) loads and runs the SSP for 10 s of learning.

    libcosim's fixed-step algorithm is Jacobi: our master with --stepping jacobi must agree with it
    to rounding. Our default (feedthrough-first) feeds the torque and the neighbour sum of t_k
    without libcosim's one-step lag, a difference of first order in h. At h = 1 ms
    ``python benchmarks/peer.py`` measures 0.6 mm and 2.0 % (relative L2 of W_hat) after 10 s; the
    test allows C h with C = 2.5 m/s, and 5 %.
    """
    libcosim = pytest.importorskip("libcosimpy.CosimExecution", reason="needs libcosimpy "
                                   "(pip install 'cdl-fmu[interop]'; binary wheels: Linux x86_64)")
    from libcosimpy.CosimObserver import CosimObserver

    ex = libcosim.CosimExecution.from_ssp_file(str(ssp), step_size=int(1e6))
    infos = {s.name.decode(): s.index for s in ex.slave_infos()}
    obs = CosimObserver.create_last_value()
    ex.add_observer(obs)
    assert ex.simulate_until(int(T * 1e9))
    lc = {}
    wn = [f"W_hat[{k},{j}]" for k in range(1, 26) for j in (1, 2)]
    for i in range(1, 5):
        for comp, names in ((f"plant_{i}", ["x", "y"]), (f"controller_{i}", wn)):
            idx = infos[comp]
            vr = {v.name.decode(): v.reference for v in ex.slave_variables(idx)}
            lc[comp] = np.array(obs.last_real_values(idx, [vr[n] for n in names]))
    W_lc = np.array([lc[f"controller_{i}"] for i in range(1, 5)])
    for stepping, pos_tol, w_tol in (("jacobi", 1e-9, 1e-9), ("feedthrough", 2.5e-3, 0.05)):
        r = cli("run", ssp, "--out", tmp_path / stepping, "--quiet", "--stepping", stepping)
        assert r.returncode == 0, r.stderr
        header, data = _last(tmp_path / stepping / "ssp.csv")
        last = dict(zip(header, data[-1]))
        assert last["time"] == pytest.approx(T)
        dp = max(abs(last[f"plant_{i}.{v}"] - lc[f"plant_{i}"][k]) for i in range(1, 5) for k, v in enumerate("xy"))
        W = np.array([[last[f"controller_{i}.{n}"] for n in wn] for i in range(1, 5)])
        dw = np.linalg.norm(W - W_lc) / np.linalg.norm(W_lc)
        assert dp < pos_tol and dw < w_tol, (stepping, dp, dw)


def test_bad_ssp_files(tmp_path, ssp):
    with zipfile.ZipFile(ssp) as zf:
        members = {n: zf.read(n) for n in zf.namelist()}
    ssd = members["SystemStructure.ssd"].decode()

    def variant(name, **changes):
        p = tmp_path / name
        with zipfile.ZipFile(p, "w") as zf:
            for n, data in {**members, **changes}.items():
                if data is not None:
                    zf.writestr(n, data)
        return p

    cases = {
        "schema": (variant("schema.ssp", **{"SystemStructure.ssd": ssd.replace("<ssd:Elements>",
                                                                               "<ssd:Bogus/><ssd:Elements>", 1)}),
                   "SystemStructure.ssd"),
        "missing_fmu": (variant("missing.ssp", **{"resources/HighGainObserver.fmu": None}), "missing FMU"),
        "unconnected": (variant("unconn.ssp", **{"SystemStructure.ssd": ssd.replace(
            'endElement="plant_1" endConnector="tau_right"', 'endElement="plant_1" endConnector="tau_left"', 1)}),
                        "plant_1.tau_right"),
        "not_zip": (tmp_path / "junk.ssp", "not an SSP archive"),
    }
    (tmp_path / "junk.ssp").write_text("junk")
    for case, (path, needle) in cases.items():
        r = cli("run", path, "--out", tmp_path / f"o_{case}", "--quiet")
        assert_bad(r, needle)
        assert not (tmp_path / f"o_{case}").exists(), case


def test_generated_fmus_survive_repeated_instantiation(ssp, tmp_path):
    """PythonFMU 0.7 crashes on the second instantiation of a slave whose class subclasses another
    module's slave; generated FMUs (the exchange, the trained controller) define their class in the
    script. Run the SSP twice in one fresh process: every FMU instantiated again."""
    import subprocess
    import sys

    script = f"""
from pathlib import Path
from orchestrator.pipeline import SspSettings, run_ssp
for k in range(2):
    m = run_ssp(Path(r"{ssp}"), Path(r"{tmp_path}") / f"r{{k}}", ssp=SspSettings(t_stop=0.05)).metrics
print("OK", m["steps"])
"""
    r = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stderr[-2000:]
    assert r.stdout.strip().endswith("OK 50")


@pytest.mark.parametrize("phase, sensor", [("learning", False), ("experience", False), ("learning", True)])
def test_ssp_round_trip_gives_the_same_system_structure(tmp_path, fmu_cache, phase, sensor):
    """export-ssp serialises the phase's system structure; reading the archive gives it back, equal."""
    from pathlib import Path

    import numpy as np

    from orchestrator.scenario import builtin, parse
    from orchestrator.ssp import export_ssp, read_ssp_structure, ssp_structure

    rs = builtin("pair")
    if sensor:
        rs = parse({**rs.to_toml_dict(), "sensor": {"noise_std": 0.01, "latency": 2, "seed": 3}}, "test", Path.cwd())
    W = np.random.default_rng(1).normal(size=(2, 25, 2)) if phase == "experience" else None
    out = export_ssp(rs, tmp_path / "p.ssp", fmu_cache, phase=phase, W_bar=W)
    back = read_ssp_structure(out)
    want = ssp_structure(rs, phase, W)
    assert back == want
    assert back.step == rs.fleet.step
    assert back.stop_time == (rs.fleet.t_learn if phase == "learning" else rs.fleet.t_exp)
    assert back.n_components == (9 if phase == "learning" else 8) + 2 * sensor and len(list(back.connections())) > 20
    if sensor:
        assert back.component("sensor_1").integers == {"latency": 2, "seed": 3, "stream": 0}
    if phase == "experience":  # the learned weights travel bit for bit
        assert back.component("controller_2").reals["W_learned[25,2]"] == W[1, 24, 1]


def test_an_initialisation_failure_in_an_ssp_is_one_line_and_exit_2(tmp_path, fmu_cache):
    ssp = tmp_path / "pair.ssp"
    assert cli("export-ssp", "pair", "--out", ssp).returncode == 0
    bad = tmp_path / "bad.ssp"
    with zipfile.ZipFile(ssp) as zin, zipfile.ZipFile(bad, "w") as zout:
        for item in zin.infolist():
            data = zin.read(item)
            if item.filename == "SystemStructure.ssd":
                text = data.decode()
                i = text.index('name="observer_1"')
                j = text.index('name="eps"', i)
                k = text.index('value="', j) + len('value="')
                text = text[:k] + "0" + text[text.index('"', k):]
                data = text.encode()
            zout.writestr(item, data)
    out = tmp_path / "out"
    r = cli("run", bad, "--t-learn", "0.1", "--out", out)
    assert_cli_error(r, "observer_1", "eps must be")
    assert not out.exists()


#: an SSD's first two lines, of either version
SSD_HEAD = ('<?xml version="1.0" encoding="UTF-8"?>\n'
            '<ssd:SystemStructureDescription xmlns:ssd="http://ssp-standard.org/SSP1/SystemStructureDescription" '
            'version="{version}" name="t">\n')


@pytest.mark.parametrize("version", ["1.0", "2.0"])
def test_an_ssd_that_is_not_well_formed_is_one_line_naming_its_line_once(tmp_path, version):
    """A truncated SSD (the parser's own message names the unclosed tag's line, here the line it ends on) and one
    with crossed tags: `run` and `validate` say the line and column once, then what is wrong; the line of the tag
    opened elsewhere, once, as such."""
    import re

    cases = {"truncated": (SSD_HEAD + '  <ssd:System name="t"><ssd:Elements>',
                           "line 3, column 38: Premature end of data in tag Elements"),
             "crossed": (SSD_HEAD + '  <ssd:System name="t">\n  </ssd:Elements>\n</ssd:SystemStructureDescription>',
                         "line 4, column 18: Opening and ending tag mismatch: System (opened on line 3) and Elements")}
    for name, (ssd, want) in cases.items():
        ssp = tmp_path / f"{name}.ssp"
        with zipfile.ZipFile(ssp, "w") as zf:
            zf.writestr("SystemStructure.ssd", ssd.format(version=version))
        r = cli("run", ssp, "--out", tmp_path / f"o_{name}", "--quiet")
        assert_cli_error(r, f"SystemStructure.ssd is not well-formed XML: {want}")
        assert not (tmp_path / f"o_{name}").exists()
        r = cli("validate", ssp)
        assert r.returncode == 1 and f"SystemStructure.ssd is not well-formed XML: {want}" in r.stdout, r.stdout
        for text in (r.stdout, r.stderr):
            for line in re.findall(r"line (\d+)", text):
                assert text.count(f"line {line}") == 1, text
