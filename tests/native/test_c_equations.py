"""The C equations of the native FMUs held to the Python core: every kernel on random inputs, within 1e-12
relative (the two differ only where the math libraries' exp, sin, cos and atan2 do)."""
import ctypes
import math

import numpy as np
import pytest

from cdl_fmu.core import kernels as K
from cdl_fmu.core.observer import rk4_stable_step
from cdl_fmu.core.params import LatticeParams, ObserverParams
from cdl_fmu.core.rbf import centres
from cdl_fmu.native import compile_core_library

RTOL = 1e-12
N = 25
rng = np.random.default_rng(20261218)
D = ctypes.POINTER(ctypes.c_double)


@pytest.fixture(scope="module")
def lib(tmp_path_factory):
    so = compile_core_library(tmp_path_factory.mktemp("core") / "cdl_core.so")
    L = ctypes.CDLL(str(so))
    L.cdl_rk4_stable_step.restype = ctypes.c_double
    L.cdl_controller_learn.restype = ctypes.c_double
    return L


def p(a):
    a = np.ascontiguousarray(a, dtype=float)
    return a.ctypes.data_as(D)


def close(a, b, rtol=RTOL, atol=1e-300):
    np.testing.assert_allclose(a, b, rtol=rtol, atol=atol)


def vehicle():
    return np.array([rng.uniform(1, 3), rng.uniform(0.1, 0.4), rng.uniform(0, 0.1), rng.uniform(0.1, 0.2),
                     rng.uniform(0.03, 0.08)])


def friction():
    return rng.uniform(0.0, 0.3, 4)


@pytest.mark.parametrize("trial", range(20))
def test_plant_step_and_outputs(lib, trial):
    vp, fp = vehicle(), friction()
    s0 = rng.normal(size=5)
    tau = rng.normal(scale=0.1, size=2)
    h = rng.uniform(1e-4, 5e-3)
    a, out_a = s0.copy(), np.zeros(7)
    K.plant_step(a, tau, out_a, vp, fp, h)
    b, out_b = s0.copy(), np.zeros(7)
    lib.cdl_plant_step(p(b), p(tau), p(out_b), p(vp), p(fp), ctypes.c_double(h))
    close(b, a)
    close(out_b, out_a)


@pytest.mark.parametrize("trial", range(20))
def test_observer_step_and_outputs(lib, trial):
    op = np.array([rng.uniform(0.005, 0.05), rng.uniform(0.5, 2), rng.uniform(0.5, 2), 6.0, 4.0])
    x0 = rng.normal(size=4) * [3, 2, 1, 2]
    pose = rng.normal(size=3) * [1, 1, 4]
    h = rng.uniform(1e-4, 1e-3)
    a, out_a = x0.copy(), np.zeros(4)
    K.observer_step(a, pose, out_a, op, h)
    b, out_b = x0.copy(), np.zeros(4)
    lib.cdl_observer_step(p(b), p(pose), p(out_b), p(op), ctypes.c_double(h))
    close(b, a)
    close(out_b, out_a)


@pytest.mark.parametrize("trial", range(20))
def test_reference_outputs(lib, trial):
    ep = np.array([rng.normal(), rng.normal(), rng.uniform(0.5, 3), rng.uniform(0.5, 3), rng.uniform(-4, 4),
                   rng.choice([-1, 1]) * rng.uniform(0.3, 2)])
    t = rng.uniform(0, 300)
    a, b = np.zeros(7), np.zeros(7)
    K.reference_outputs(t, ep, a)
    lib.cdl_reference_outputs(ctypes.c_double(t), p(ep), p(b))
    close(b, a, rtol=1e-11)  # theta_r grows with t: its last bits scale with the turns taken


def _controller_case():
    vp = vehicle()
    cp = np.array([rng.uniform(0.5, 2) for _ in range(5)] + [rng.uniform(0, 0.01), rng.uniform(0, 20)])
    lat = LatticeParams(5, 5, 0.0, 4.0, 0.0, 4.0, rng.uniform(0.4, 1.0))
    mu = centres(lat)
    pose = rng.normal(size=3)
    est = rng.uniform(0, 3, 2)
    ref = rng.normal(size=7)
    ref[3] = abs(ref[3]) + 0.5
    W = rng.normal(scale=0.5, size=(N, 2))
    return vp, cp, lat, np.ascontiguousarray(mu[:, 0]), np.ascontiguousarray(mu[:, 1]), pose, est, ref, W


@pytest.mark.parametrize("trial", range(20))
def test_controller_outputs(lib, trial):
    vp, cp, lat, mv, mw, pose, est, ref, W = _controller_case()
    S_a, u_a, out_a = np.zeros(N), np.zeros(2), np.zeros(7)
    K.controller_outputs(pose, est, ref, W, mv, mw, lat.sigma, vp, cp, S_a, u_a, out_a)
    S_b, u_b, out_b = np.zeros(N), np.zeros(2), np.zeros(7)
    lib.cdl_controller_outputs(p(pose), p(est), p(ref), p(W), p(mv), p(mw), ctypes.c_size_t(N),
                               ctypes.c_double(lat.sigma), p(vp), p(cp), p(S_b), p(u_b), p(out_b))
    close(S_b, S_a)
    close(u_b, u_a)
    close(out_b, out_a, rtol=1e-11, atol=1e-13)  # sums of terms of opposite sign: relative to the terms


@pytest.mark.parametrize("trial", range(20))
def test_controller_learn(lib, trial):
    vp, cp, lat, mv, mw, pose, est, ref, W = _controller_case()
    S = rng.uniform(0, 1, N)
    u = rng.normal(size=2)
    nsum = rng.normal(size=(N, 2))
    degree, h = float(rng.integers(0, 4)), rng.uniform(1e-4, 2e-3)
    t = rng.uniform(0, 2)
    t_a, t_b = 0.5, 1.5
    Wa, Ia, na = W.copy(), rng.normal(size=(N, 2)), np.zeros(2)
    Wb, Ib, nb = Wa.copy(), Ia.copy(), np.zeros(2)
    ca = K.controller_learn(Wa, S, u, nsum, degree, cp, t, h, Ia, t_a, t_b, na)
    cb = lib.cdl_controller_learn(p(Wb), p(S), p(u), p(nsum), ctypes.c_size_t(N), ctypes.c_double(degree), p(cp),
                              ctypes.c_double(t), ctypes.c_double(h), p(Ib), ctypes.c_double(t_a),
                              ctypes.c_double(t_b), p(nb), p(np.zeros(2 * N)))
    assert cb == ca
    close(Wb, Wa)
    close(Ib, Ia)
    close(nb, na)


def test_rbf_centres(lib):
    lattices = (LatticeParams(), LatticeParams(3, 4, -1.0, 2.5, 0.1, 3.3, 0.5), LatticeParams(1, 2, 0.3, 0.3, 0.0, 1.0))
    for lat in lattices:
        n = lat.N
        mv, mw = np.zeros(n), np.zeros(n)
        lib.cdl_centres(ctypes.c_int(lat.n_v), ctypes.c_int(lat.n_omega), ctypes.c_double(lat.v_min),
                    ctypes.c_double(lat.v_max), ctypes.c_double(lat.omega_min), ctypes.c_double(lat.omega_max),
                    p(mv), p(mw))
        mu = centres(lat)
        assert np.array_equal(mv, mu[:, 0]) and np.array_equal(mw, mu[:, 1])


def test_observer_stability_limit(lib):
    class OP(ctypes.Structure):
        _fields_ = [(k, ctypes.c_double) for k in ("eps", "l1", "l2", "v_max", "omega_max")]

    for eps, l1, l2 in ((0.01, 1.0, 1.0), (0.002, 1.0, 1.0), (0.05, 3.0, 0.5), (0.01, 0.4, 2.0)):
        want = rk4_stable_step(ObserverParams(eps, l1, l2))
        got = lib.cdl_rk4_stable_step(ctypes.byref(OP(eps, l1, l2, 6.0, 4.0)))
        assert math.isclose(got, want, rel_tol=1e-12), (eps, l1, l2, got, want)
