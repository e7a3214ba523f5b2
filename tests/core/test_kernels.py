"""The compiled one-vehicle kernels against the array code of the same equations, and the fallback
without Numba (same results, up to rounding)."""
import inspect
import json
import os
import subprocess
import sys

import numpy as np
import pytest

from cdl_fmu.core import jit, kernels
from cdl_fmu.core.control import input_actual
from cdl_fmu.core.evaluation import evaluation_signals
from cdl_fmu.core.graph import graph_from_edges, neighbour_sums, neighbour_terms, ring_with_chords
from cdl_fmu.core.integrators import rk4_step
from cdl_fmu.core.learning import WBarAccumulator, weight_updating_law
from cdl_fmu.core.metrics import weight_norm1
from cdl_fmu.core.observer import observer_rhs, saturate_estimates
from cdl_fmu.core.params import ControllerParams, FrictionParams, LatticeParams, ObserverParams, VehicleParams, as_array
from cdl_fmu.core.rbf import centres, rbf_regressor
from cdl_fmu.core.reference import PAPER_REFERENCES, ellipse_signals
from cdl_fmu.core.unicycle import H_true, unicycle_rhs, wheel_to_body

VP, FP, OP, CP = VehicleParams(m=2.3, d=0.07), FrictionParams(c_v2=0.08), ObserverParams(eps=0.02), ControllerParams()
LAT = LatticeParams()
H = 1e-3
rng = np.random.default_rng(7)


def test_record_makers_rebuild_every_field_in_order():
    for rec, make in kernels.RECORD_MAKERS.items():
        values = np.arange(1.0, len(rec._fields) + 1.0)
        assert make(values) == rec(*values), rec.__name__


def test_compilable_functions_stay_python_functions():
    """Python callers (the monolithic engine, on arrays) get the plain function, not a dispatcher."""
    from cdl_fmu.core.unicycle import unicycle_field

    assert inspect.isfunction(unicycle_field)


def test_plant_kernel_is_rk4_of_the_plant_equations():
    s0 = np.array([0.3, -0.2, 0.9, 1.1, -0.4])
    tau = np.array([0.35, -0.1])
    s, out = s0.copy(), np.zeros(7)
    kernels.plant_step(s, tau, out, as_array(VP), as_array(FP), H)
    tb = np.array(wheel_to_body(tau[0], tau[1], VP))
    ref = rk4_step(lambda t, x: unicycle_rhs(x, tb, VP, FP), 0.0, s0, H)
    np.testing.assert_allclose(s, ref, rtol=1e-14, atol=1e-16)
    np.testing.assert_allclose(out, list(ref) + list(H_true(ref[3], ref[4], VP, FP)), rtol=1e-14, atol=1e-16)


def test_observer_kernel_is_rk4_of_the_observer_equations():
    x0 = np.array([0.8, 0.5, 1.2, 1.4])
    pose = np.array([0.4, 1.1, 0.85])
    x, out = x0.copy(), np.zeros(4)
    kernels.observer_step(x, pose, out, as_array(OP), H)
    ref = rk4_step(lambda t, s: observer_rhs(s, pose, OP), 0.0, x0, H)
    np.testing.assert_allclose(x, ref, rtol=1e-14, atol=1e-16)
    v, w = saturate_estimates(ref, OP)
    np.testing.assert_allclose(out, [v, w, ref[0], ref[2]], rtol=1e-14)


@pytest.mark.parametrize("k", range(4))
def test_reference_kernel_matches_ellipse_signals(k):
    p = PAPER_REFERENCES[k]
    for t in (0.0, 1.7, 123.4):
        out = np.zeros(7)
        kernels.reference_outputs(t, as_array(p), out)
        np.testing.assert_allclose(out, ellipse_signals(t, p), rtol=1e-14, atol=1e-15)


def _controller_case():
    pose = np.array([0.1, -0.2, 0.3])
    est = np.array([1.4, 0.9])
    ref = np.array([0.5, 0.4, 0.6, 1.5, 0.8, 0.1, -0.2])
    W = rng.normal(size=(LAT.N, 2))
    return pose, est, ref, W


def test_controller_kernel_is_input_actual():
    pose, est, ref, W = _controller_case()
    mu = centres(LAT)
    S, ut, out = np.zeros(LAT.N), np.zeros(2), np.zeros(7)
    kernels.controller_outputs(pose, est, ref, W, mu[:, 0].copy(), mu[:, 1].copy(), LAT.sigma, as_array(VP),
                               as_array(CP), S, ut, out)
    c = input_actual(pose, est[0], est[1], tuple(ref), W, VP, CP, mu, LAT.sigma)
    from cdl_fmu.core.unicycle import body_to_wheel

    tau_R, tau_L = body_to_wheel(c.tau_bar[0], c.tau_bar[1], VP)
    np.testing.assert_allclose(out, [tau_R, tau_L, c.x_e, c.y_e, c.th_e, c.nn[0], c.nn[1]], rtol=1e-13, atol=1e-15)
    np.testing.assert_allclose(S, c.S, rtol=1e-15)
    np.testing.assert_allclose(ut, c.u_tilde, rtol=1e-15)


def test_learning_kernel_is_rk4_of_the_weight_law_and_the_window_mean():
    W0 = rng.normal(size=(LAT.N, 2))
    S = rbf_regressor(np.array([1.2, 0.7]), centres(LAT), LAT.sigma)
    ut = np.array([0.03, -0.02])
    nsum = rng.normal(size=(LAT.N, 2))
    W, integral, norms = W0.copy(), np.zeros((LAT.N, 2)), np.zeros(2)
    t_a, t_b = 0.0005, 1.0  # the window opens inside the step
    covered = kernels.controller_learn(W, S, ut, nsum, 2.0, as_array(CP), 0.0, H, integral, t_a, t_b, norms)
    ref = rk4_step(lambda t, w: weight_updating_law(w, S, ut, nsum, 2.0, CP), 0.0, W0, H)
    np.testing.assert_allclose(W, ref, rtol=1e-12, atol=1e-15)
    acc = WBarAccumulator((LAT.N, 2), t_a, t_b)
    acc.update(0.0, W0, H, W)
    assert covered == pytest.approx(acc.covered)
    np.testing.assert_allclose(integral, acc.integral, rtol=1e-15)
    np.testing.assert_allclose(norms, weight_norm1(W), rtol=1e-15)


def test_neighbour_sums_are_summed_term_by_term_in_neighbour_order():
    """Bit-identical to the plain loop (the distributed runs depend on it), for any rows."""
    n = 9
    g = graph_from_edges(n, ring_with_chords(n), weights=rng.uniform(0.5, 2.0, size=len(ring_with_chords(n))))
    A = g.dense()
    W = rng.normal(size=(n, LAT.N, 2))
    for rows in (None, [2, 3, 7]):
        terms = neighbour_terms(g, rows)
        got = neighbour_sums(g, W, rows, terms)
        want = np.zeros_like(got)
        for r, i in enumerate(range(n) if rows is None else rows):
            for j in np.flatnonzero(A[i]):
                want[r] += A[i, j] * W[j]
        assert np.array_equal(got, want)


def test_evaluation_signals_of_the_fleet():
    n = 3
    x_e, y_e, v, w, vh, wh, Hv, Hw = rng.normal(size=(8, n))
    W = rng.normal(size=(n, LAT.N, 2))
    mu = centres(LAT)
    sig = evaluation_signals(x_e, y_e, v, w, vh, wh, Hv, Hw, W, mu, LAT.sigma)
    S = rbf_regressor(np.stack([v, w], axis=-1), mu, LAT.sigma)
    nn = np.einsum("kij,ki->kj", W, S)
    np.testing.assert_allclose(sig, [np.hypot(x_e, y_e), v - vh, w - wh, Hv - nn[:, 0], Hw - nn[:, 1]],
                               rtol=1e-13, atol=1e-15)


_FALLBACK = r"""
import json, numpy as np
from cdl_fmu.core import jit, kernels
from cdl_fmu.core.params import VehicleParams, FrictionParams, ControllerParams, as_array
s, out = np.array([0.3, -0.2, 0.9, 1.1, -0.4]), np.zeros(7)
for _ in range(10):
    kernels.plant_step(s, np.array([0.35, -0.1]), out, as_array(VehicleParams()), as_array(FrictionParams()), 1e-3)
W, S = np.full((25, 2), 0.1), np.linspace(0.0, 1.0, 25)
integral, norms = np.zeros((25, 2)), np.zeros(2)
kernels.controller_learn(W, S, np.array([0.03, -0.02]), np.ones((25, 2)), 2.0, as_array(ControllerParams()),
                         0.0, 1e-3, integral, 0.0, 1.0, norms)
print(json.dumps({"enabled": jit.ENABLED, "plant": out.tolist(), "W": W.ravel().tolist()}))
"""


def _kernels_in_subprocess(jit_setting):
    env = dict(os.environ, CDL_FMU_JIT=jit_setting)
    r = subprocess.run([sys.executable, "-c", _FALLBACK], capture_output=True, text=True, env=env, timeout=600)
    assert r.returncode == 0, r.stderr
    return json.loads(r.stdout)


def test_without_numba_the_kernels_run_as_python_with_the_same_results():
    plain, compiled = _kernels_in_subprocess("0"), _kernels_in_subprocess("1")
    assert plain["enabled"] is False and compiled["enabled"] is jit.ENABLED
    np.testing.assert_allclose(plain["plant"], compiled["plant"], rtol=1e-13, atol=1e-16)
    np.testing.assert_allclose(plain["W"], compiled["W"], rtol=1e-13, atol=1e-16)


@pytest.mark.skipif(not jit.ENABLED, reason="Numba is not installed (pip install numba)")
def test_compiled_kernels_are_cached_under_the_core_hash():
    kernels.all_finite(np.zeros(3))
    d = jit.cache_dir()
    assert d.name.startswith("core-") and any(d.glob("kernels.all_finite-*.nbi"))


@pytest.mark.parametrize("strided", [False, True])
def test_the_fleets_evaluation_by_rows_is_the_array_form_bit_for_bit(strided):
    """evaluation_rows (vehicle by vehicle, no array made) gives evaluation_signals' values (the array form, the
    paper's equations on whole arrays) bit for bit, point by point, with the weights contiguous or a strided view
    (a block's rows)."""
    from cdl_fmu.core.evaluation import evaluation_rows, evaluation_signals
    from cdl_fmu.core.params import LatticeParams
    from cdl_fmu.core.rbf import centres

    rng = np.random.default_rng(7)
    R, n, lat = 3, 37, LatticeParams()
    mu = centres(lat)
    a = [rng.normal(size=(R, n)) for _ in range(8)]
    rows = rng.normal(size=(R, 2 * 25 * n + (5 if strided else 0)))
    W = rows[:, 5:].reshape(R, n, 25, 2) if strided else rows.reshape(R, n, 25, 2)
    out = np.full((R, 5, n), np.nan)
    evaluation_rows(*a, W, mu, lat.sigma, out)
    for r in range(R):
        want = evaluation_signals(*[x[r] for x in a], np.ascontiguousarray(W[r]), mu, lat.sigma)
        assert np.array_equal(out[r], want), r


_EVALUATION = r"""
import json, sys
import numpy as np
from cdl_fmu.core import jit
from cdl_fmu.core.evaluation import PhaseEvaluator, evaluation_rows, evaluation_signals
from cdl_fmu.core.params import LatticeParams
from cdl_fmu.core.rbf import centres
rng = np.random.default_rng(11)
R, n, lat = 3, 37, LatticeParams()
mu = centres(lat)
a = [rng.normal(size=(R, n)) for _ in range(8)]
W = rng.normal(size=(R, n, 25, 2))
calls = {"gaussian": 0, "python": 0}
def count(frame, event, arg):
    if event == "call":
        calls["python"] += 1
        calls["gaussian"] += frame.f_code.co_name == "gaussian"
out = np.full((R, 5, n), np.nan)
sys.setprofile(count)
evaluation_rows(*a, W, mu, lat.sigma, out)
ev = PhaseEvaluator(n, 20.0)
ev.add_rows(np.full(R, 10.0), out)
sys.setprofile(None)
same = all(np.array_equal(out[r], evaluation_signals(*[x[r] for x in a], W[r], mu, lat.sigma)) for r in range(R))
print(json.dumps({"enabled": jit.ENABLED, "calls": calls, "same": same, "out": out.ravel().tolist(),
                  "sumsq": ev.sumsq.ravel().tolist()}))
"""


def test_without_numba_the_fleets_evaluation_is_the_array_form_not_a_loop():
    """With CDL_FMU_JIT=0, evaluation_rows is evaluation_signals' array form point by point (bit for bit), calling the
    core's one Gaussian once a point (not once per point, vehicle and neuron: a triple loop in Python would make 2,775
    calls here), and the metrics' sums are vectorised too; its values are the compiled ones' up to rounding."""
    runs = {}
    for setting in ("0", "1"):
        r = subprocess.run([sys.executable, "-c", _EVALUATION], capture_output=True, text=True, timeout=600,
                           env=dict(os.environ, CDL_FMU_JIT=setting))
        assert r.returncode == 0, r.stderr
        runs[setting] = json.loads(r.stdout)
    plain, compiled = runs["0"], runs["1"]
    assert plain["enabled"] is False and plain["same"] and compiled["same"]
    assert plain["calls"]["gaussian"] == 3 and plain["calls"]["python"] < 100, plain["calls"]
    np.testing.assert_allclose(plain["out"], compiled["out"], rtol=1e-13, atol=1e-15)
    np.testing.assert_allclose(plain["sumsq"], compiled["sumsq"], rtol=1e-13, atol=1e-15)
