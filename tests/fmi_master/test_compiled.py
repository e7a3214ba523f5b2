"""The compiled stepping loop (orchestrator/fmi_master/compiled.py, loop.c) against the interpreted loop, the readable
reference: the same series, weights and metrics bit for bit for both flavours and both stepping algorithms, the same
aborts, a stop within a block, and the interpreted loop where no compiler exists."""
import numpy as np
import pytest

from orchestrator.fleet import phase_structure, run_cosim_phase
from orchestrator.fmi_master import compiled
from orchestrator.fmi_master.execution import Execution
from orchestrator.fmi_master.master import RunAborted
from orchestrator.fmi_master.observers import ProgressReport, Recorder, StopCheck
from orchestrator.fmu_cache import load_models
from orchestrator.scenario import builtin, parse, with_overrides

pytestmark = pytest.mark.integration


def _paper(flavour, sensor=False, **sim):
    rs = with_overrides(builtin("paper"), flavour=flavour, **sim)
    if sensor:
        data = rs.model.model_dump(mode="python", exclude_none=True)
        data["sensor"] = {"noise_std": 1e-3}
        data["graph"]["edges"] = [list(e) for e in data["graph"]["edges"]]
        rs = parse(data, rs.source, rs.base_dir)
    return rs


def _both(rs, duration, **kw):
    models = load_models(rs, quiet=True)
    return [run_cosim_phase(rs, models, duration, learning=True, references=rs.reference, loop=loop, **kw)
            for loop in ("interpreted", "compiled")]


def _assert_same(a, b):
    assert a.complete and b.complete, (a.reason, b.reason)
    assert list(a.series) == list(b.series)
    for c in a.series:
        assert np.array_equal(a.series[c], b.series[c]), c
    assert np.array_equal(a.W_final, b.W_final)
    assert (a.W_bar is None and b.W_bar is None) or np.array_equal(a.W_bar, b.W_bar)
    assert a.metrics == b.metrics and a.steps == b.steps


@pytest.mark.parametrize("flavour", ["python", "native"])
@pytest.mark.parametrize("stepping", ["feedthrough", "jacobi"])
def test_the_paper_s_first_seconds_are_the_python_loop_s_bit_for_bit(fmu_cache, native_fmus, flavour, stepping):
    """1.5 s of the paper's learning (every step inside the metric window, W_bar over the last 0.5 s): every
    recorded column, the final weights, W_bar and the metrics are identical."""
    rs = _paper(flavour, t_learn=1.5, wbar_window=0.5)
    _assert_same(*_both(rs, 1.5, algorithm=stepping))


def test_with_a_noisy_pose_sensor_too(fmu_cache):
    """The sensor's generator runs in the FMUs, the tracking errors come from the true pose (a second
    compiled evaluation path): still the same bit for bit."""
    rs = _paper("python", sensor=True, t_learn=1.0, wbar_window=0.5)
    _assert_same(*_both(rs, 1.0))


def test_a_phase_longer_than_its_metric_window(fmu_cache):
    """25 s of learning at 2 ms: points before the 20 s window are only recorded, those in it evaluated, blocks
    straddle the window's start; the recorded rows every 20 ms and the last point."""
    rs = _paper("native", t_learn=25.0, wbar_window=1.0, step=0.002)
    a, b = _both(rs, 25.0)
    _assert_same(a, b)
    assert len(a.series["time"]) == 25.0 / 0.02 + 1


def test_a_stop_request_ends_the_run_within_a_block_and_keeps_the_rows(fmu_cache):
    """A stop raised from t = 0.25 s: the interpreted loop stops at the first point after it, the compiled loop at the
    end of the block it falls in, at most BLOCK_SECONDS of simulated time later; every row recorded up to the stop
    is the interpreted loop's."""
    rs = _paper("native", t_learn=2.0, wbar_window=0.5)

    def stop(t):
        if t >= 0.25:
            raise RunAborted(f"stop at t={t:g}", t, 130)

    a, b = _both(rs, 2.0, stop=stop)
    assert not a.complete and not b.complete
    assert a.aborted.time == pytest.approx(0.25)
    assert 0.25 <= b.aborted.time < 0.25 + compiled.BLOCK_SECONDS
    n = len(a.series["time"])
    for c in a.series:
        assert np.array_equal(b.series[c][:n], a.series[c]), c


def test_a_block_reports_its_stop_checks_and_progress(fmu_cache):
    """StopCheck passes the block's length to a check that counts points (distributed ranks agree every few
    steps), and the progress report moves once a block."""
    rs = _paper("native", t_learn=0.5, wbar_window=0.2)
    models = load_models(rs, quiet=True)
    structure = phase_structure(rs, 0.5, learning=True, references=rs.reference)
    counted, seen = [], []

    def check(t, points=1):
        counted.append(points)

    K, h = 500, rs.fleet.step
    with Execution(structure, models) as ex:
        rec = Recorder(ex.bus, ex.wiring.recorded_idx, structure.references(structure.recorded), K, h, 0.02)
        ex.run(ex.algorithm("feedthrough"), K, h, [rec, StopCheck(check, K), ProgressReport(seen.append)])
    assert sum(counted) == K and max(counted) == round(compiled.BLOCK_SECONDS / h)
    assert len(seen) == len(counted) + 1 and seen[-1] == pytest.approx(0.5)
    assert len(rec.series()["time"]) == 26


def test_without_a_compiler_the_python_loop_runs_after_one_line(fmu_cache, monkeypatch, capsys):
    rs = _paper("python", t_learn=0.2, wbar_window=0.1)
    models = load_models(rs, quiet=True)
    fast = run_cosim_phase(rs, models, 0.2, learning=True, references=rs.reference)
    monkeypatch.setattr(compiled, "_load", lambda: (None, "no C compiler found (set CC)"))
    slow = run_cosim_phase(rs, models, 0.2, learning=True, references=rs.reference)
    err = capsys.readouterr().err.strip().splitlines()
    assert err == ["cdl-cosim: the interpreted stepping loop runs (no C compiler found (set CC)); results are the "
                   "same, only slower"]
    _assert_same(slow, fast)


def test_an_unknown_loop_is_bad_input(fmu_cache):
    from orchestrator.fmi_master.errors import BadInput

    rs = _paper("python", t_learn=0.1, wbar_window=0.05)
    with pytest.raises(BadInput, match="unknown loop 'rust'"):
        run_cosim_phase(rs, load_models(rs, quiet=True), 0.1, learning=True, references=rs.reference, loop="rust")


@pytest.mark.long
def test_the_command_line_and_the_scenario_choose_the_loop(tmp_path, fmu_cache):
    """``--loop interpreted`` and ``[simulation] loop = "interpreted"`` run the interpreted loop: the same files as the
    default compiled loop, byte for byte; its former name ``python`` still runs it, on the command line and in a
    scenario; an unknown loop in a scenario is one line, exit 2."""
    from ..helpers import GOOD, SHORT, assert_bad, cli

    runs = {}
    for name, args in (("compiled", []), ("interpreted", ["--loop", "interpreted"]), ("former", ["--loop", "python"])):
        out = tmp_path / name
        r = cli("run", "pair", "--out", out, *SHORT, "--no-figures", *args)
        assert r.returncode == 0, r.stderr
        runs[name] = out
    for f in ("learning.csv", "experience.csv"):
        assert (runs["compiled"] / f).read_bytes() == (runs["interpreted"] / f).read_bytes(), f
        assert (runs["former"] / f).read_bytes() == (runs["interpreted"] / f).read_bytes(), f
    for name in ("interpreted", "former"):
        assert 'loop = "interpreted"' in (runs[name] / "scenario.toml").read_text()
    old = tmp_path / "old.toml"
    old.write_text((runs["compiled"] / "scenario.toml").read_text().replace('loop = "compiled"', 'loop = "python"'))
    assert 'loop = "python"' in old.read_text()
    r = cli("run", old, "--out", tmp_path / "o", "--quiet", "--no-figures")
    assert r.returncode == 0, r.stderr
    assert (tmp_path / "o" / "learning.csv").read_bytes() == (runs["compiled"] / "learning.csv").read_bytes()
    assert 'loop = "interpreted"' in (tmp_path / "o" / "scenario.toml").read_text()
    bad = tmp_path / "bad.toml"
    bad.write_text(GOOD.replace("step = 0.002", 'step = 0.002\nloop = "fortran"'))
    assert_bad(cli("run", bad, "--out", tmp_path / "b", "--quiet"), "simulation.loop", "compiled")
