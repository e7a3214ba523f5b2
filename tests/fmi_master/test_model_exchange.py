"""Model exchange (FMI 2.0): the master integrating the native FMUs with one RK4 (--interface-type me), against
the monolithic engine and across both loops; the combinations that cannot run as model exchange; and fmpy
integrating each native FMU alone as model exchange, against its co-simulation interface."""
import json
import os
import subprocess
import sys

import numpy as np
import pytest

from ..helpers import cli

pytestmark = pytest.mark.integration

#: a short paper run: 2 s of learning (a 0.5 s W_bar window) and 0.5 s of experience at the paper's 1 ms step
SHORT = ["--t-learn", "2", "--window", "0.5", "--t-exp", "0.5", "--no-figures", "--quiet"]


@pytest.fixture(scope="module")
def runs(tmp_path_factory, native_fmus):
    """The short paper run by model exchange in both loops, and by the monolithic engine."""
    base = tmp_path_factory.mktemp("me")
    out = {}
    for name, args in (("compiled", ["--flavour", "native", "--interface-type", "me", "--loop", "compiled"]),
                       ("interpreted", ["--flavour", "native", "--interface-type", "me", "--loop", "interpreted"]),
                       ("monolithic", ["--engine", "monolithic"])):
        r = cli("run", "paper", *SHORT, *args, "--out", base / name, timeout=600)
        assert r.returncode == 0, r.stderr
        out[name] = base / name
    return out


def _metrics(d):
    return json.loads((d / "metrics.json").read_text())


def test_model_exchange_is_the_monolithic_engine_built_from_fmus(runs):
    """No zero-order hold: the same stages as the monolithic engine, through the FMI calls; the tracking RMS and
    W_bar agree within 1e-9 relative (not bit for bit: the C equations and the compiled Python ones differ in
    the last bits of exp, sin and cos)."""
    me, mono = _metrics(runs["compiled"]), _metrics(runs["monolithic"])
    for phase in ("learning", "experience"):
        a, b = np.array(me[phase]["tracking_rms"]), np.array(mono[phase]["tracking_rms"])
        np.testing.assert_allclose(a, b, rtol=1e-9, atol=0)
    Wa, Wb = np.load(runs["compiled"] / "weights.npz"), np.load(runs["monolithic"] / "weights.npz")
    for k in Wb.files:
        if np.issubdtype(Wb[k].dtype, np.floating):
            rel = np.linalg.norm(Wa[k] - Wb[k]) / np.linalg.norm(Wb[k])
            assert rel < 1e-9, (k, rel)


def test_both_loops_run_model_exchange_with_the_same_bits(runs):
    for f in ("learning.csv", "experience.csv"):
        assert (runs["compiled"] / f).read_bytes() == (runs["interpreted"] / f).read_bytes(), f
    a, b = np.load(runs["compiled"] / "weights.npz"), np.load(runs["interpreted"] / "weights.npz")
    assert a.files == b.files
    for k in a.files:
        assert np.array_equal(a[k], b[k]), k


def test_every_output_file_is_what_a_cosimulation_run_writes(runs, tmp_path, native_fmus):
    r = cli("run", "paper", "--t-learn", "1", "--window", "0.5", "--t-exp", "0.5", "--no-figures", "--quiet",
            "--flavour", "native", "--out", tmp_path / "cs")
    assert r.returncode == 0, r.stderr
    cs = sorted(p.name for p in (tmp_path / "cs").iterdir())
    assert sorted(p.name for p in runs["compiled"].iterdir()) == cs
    for f in ("learning.csv", "experience.csv"):
        assert [(d / f).read_text().splitlines()[0] for d in (runs["compiled"], tmp_path / "cs")] == \
            [(runs["compiled"] / f).read_text().splitlines()[0]] * 2, f


@pytest.mark.parametrize("args, needle", [
    (["--interface-type", "me"], "needs the native FMUs"),
    (["--interface-type", "me", "--flavour", "native", "--engine", "monolithic"], "applies to --engine cosim"),
    (["--interface-type", "me", "--flavour", "native", "--stepping", "jacobi"], "--stepping jacobi"),
    (["--interface-type", "xx"], "invalid choice"),
])
def test_combinations_that_cannot_run_as_model_exchange_are_one_line(tmp_path, args, needle):
    r = cli("run", "paper", "--t-learn", "1", "--window", "0.5", "--t-exp", "0.5", *args, "--out", tmp_path / "o")
    assert r.returncode == 2, r.stderr
    assert needle in r.stderr and "Traceback" not in r.stderr
    assert len(r.stderr.strip().splitlines()) <= 3  # argparse's usage lines, or our one line
    assert not (tmp_path / "o" / "metrics.json").exists()


def test_a_stand_in_fmu_without_model_exchange_is_one_line(tmp_path, fmu_cache):
    """The python flavour's FMUs (co-simulation only) given as the scenario's FMUs."""
    r = cli("run", "paper", "--t-learn", "1", "--window", "0.5", "--t-exp", "0.5", "--interface-type", "me",
            "--fmus", fmu_cache, "--out", tmp_path / "o")
    assert r.returncode == 2, r.stderr
    assert "declares no ModelExchange" in r.stderr and "Traceback" not in r.stderr
    assert len(r.stderr.strip().splitlines()) == 1


_REFUSED = r"""
import os, sys, tempfile
from orchestrator import api
from orchestrator.fmi_master.errors import BadInput
try:
    api.run("paper", interface="me", fmus=sys.argv[1])
except BadInput as exc:
    print(exc)
print(sorted(p for p in os.listdir(tempfile.gettempdir()) if p.startswith("cdl_")))
"""


def test_fmus_refused_for_model_exchange_leave_nothing_extracted(tmp_path, fmu_cache):
    """The check runs inside the loading's clean-up: the FMUs extracted before the one that lacks ModelExchange was
    found are removed with it, while the process goes on (an API user's), not at its exit."""
    tmp = tmp_path / "tmp"
    tmp.mkdir()
    r = subprocess.run([sys.executable, "-c", _REFUSED, str(fmu_cache)], capture_output=True, text=True,
                       timeout=300, env={**os.environ, "TMPDIR": str(tmp)})
    assert r.returncode == 0, r.stderr
    message, left = r.stdout.strip().splitlines()
    assert "declares no ModelExchange, which fmus.interface_type me needs" in message
    assert left == "[]", left
    assert not list(tmp.iterdir())


def test_the_scenario_key_chooses_model_exchange(tmp_path, native_fmus):
    """``[fmus] interface_type = "me"`` in a scenario file; the resolved scenario keeps it, and runs again the same."""
    sc = tmp_path / "s.toml"
    sc.write_text('name = "me"\n[graph]\nedges = [[1, 2]]\n[[vehicles]]\nreference = { a_x = 1.0, a_y = 2.0 }\n'
                  '[[vehicles]]\nreference = { a_x = 2.0, a_y = 1.0 }\n'
                  '[fmus]\nflavour = "native"\ninterface_type = "me"\n')
    quick = ["--t-learn", "1", "--window", "0.5", "--t-exp", "0.5", "--quiet", "--no-figures"]
    r = cli("run", sc, *quick, "--out", tmp_path / "o")
    assert r.returncode == 0, r.stderr
    resolved = (tmp_path / "o" / "scenario.toml").read_text()
    assert 'interface_type = "me"' in resolved
    again = cli("run", tmp_path / "o" / "scenario.toml", *quick, "--out", tmp_path / "again")
    assert again.returncode == 0, again.stderr
    assert (tmp_path / "o" / "learning.csv").read_bytes() == (tmp_path / "again" / "learning.csv").read_bytes()
    cs = cli("run", sc, *quick, "--interface-type", "cs", "--out", tmp_path / "cs")  # the flag overrides the key
    assert cs.returncode == 0, cs.stderr
    assert (tmp_path / "cs" / "learning.csv").read_bytes() != (tmp_path / "o" / "learning.csv").read_bytes()


# ------------------------------------------------------------------ fmpy as the host, each FMU alone
#: model -> start values that make its 10 s nontrivial (default inputs otherwise)
ALONE = {
    "UnicyclePlant": {"v0": 1.0, "omega0": 0.5, "tau_right": 0.02, "tau_left": 0.01},
    "HighGainObserver": {},  # driven by the pose of a unit circle at v = omega = 1 (INPUTS)
    "CdlController": {"x_r": 0.5, "y_r": 0.2, "v_r": 1.0, "omega_r": 0.5, "v_hat": 0.5, "omega_hat": 0.3},
    "EllipseReference": {"a_x": 2.0, "a_y": 1.0},
    "PoseSensor": {"x": 1.0, "y": 2.0, "theta": 0.5, "noise_std_x": 0.1, "period": 0.1},
}


def _circle():
    t = np.linspace(0.0, 10.0, 10001)
    return np.array(list(zip(t, np.cos(t), np.sin(t), t + np.pi / 2)),
                    dtype=[("time", float), ("x", float), ("y", float), ("theta", float)])


#: model -> inputs over time (fmpy's input signal)
INPUTS = {"HighGainObserver": _circle}
#: model -> (from when, tolerance) where the interfaces differ by more than the solvers: co-simulation holds the
#: measured pose over each 1 ms step, model exchange sees it move, and the observer's 1/eps^2 = 1e4 gain turns
#: that 0.5 ms lag into a few per cent of omega_hat (measured: 3.4 % with CVode, 7.7 % with Euler, after 1 s)
DIFFER = {"HighGainObserver": (1.0, 0.1)}


@pytest.mark.parametrize("model", sorted(ALONE))
def test_fmpy_integrates_each_native_fmu_as_model_exchange(native_fmus, model):
    """fmpy.simulate_fmu with CVode and with explicit Euler, 10 s, against the co-simulation interface at 1 ms
    (RK4): CVode (relative tolerance 1e-6) within 1e-4 of each output's range (at least 1), Euler (fmpy's Euler
    steps from one output point to the next: 1 ms) within 1e-2, first order. The sensor's samples are time
    events, so both solvers sample at the co-simulation's instants."""
    from fmpy import simulate_fmu

    path = str(native_fmus / f"{model}.fmu")
    start = ALONE[model]
    signal = INPUTS[model]() if model in INPUTS else None
    cs = simulate_fmu(path, fmi_type="CoSimulation", stop_time=10.0, step_size=1e-3, output_interval=0.01,
                      start_values=start, input=signal)
    for solver, tol, kw in (("CVode", 1e-4, {"relative_tolerance": 1e-6, "output_interval": 0.01}),
                            ("Euler", 1e-2, {"step_size": 1e-3, "output_interval": 1e-3})):
        me = simulate_fmu(path, fmi_type="ModelExchange", solver=solver, stop_time=10.0, start_values=start,
                          input=signal, record_events=False, **kw)
        since, tol = DIFFER.get(model, (0.0, tol))
        at = cs["time"] >= since
        errs = {}
        for name in cs.dtype.names[1:]:
            a = np.interp(cs["time"], me["time"], me[name])
            errs[name] = np.max(np.abs(a - cs[name])[at]) / max(1.0, np.ptp(cs[name]))
        worst = max(errs, key=errs.get)
        print(f"{model}, {solver} against co-simulation: {errs[worst]:.2g} ({worst}, from t = {since:g} s)")  # -s
        for name, err in errs.items():
            assert err < tol, (solver, name, err)
