import numpy as np
import pytest

from cdl_fmu.core.control import input_actual, tracking_error, uc, uc_dot
from cdl_fmu.core.graph import graph_from_edges, laplacian, ring
from cdl_fmu.core.integrators import rk4_step, rk4_step_linear
from cdl_fmu.core.learning import WBarAccumulator, weight_law_linear_form, weight_updating_law
from cdl_fmu.core.params import ControllerParams, LatticeParams, VehicleParams
from cdl_fmu.core.rbf import centres

CP = ControllerParams()
rng = np.random.default_rng(1)


def test_tracking_error_is_body_frame_projection():
    pose = np.array([1.0, 1.0, np.pi / 2])
    x_e, y_e, th_e = tracking_error(pose, 1.0, 3.0, np.pi / 2 + 0.2)
    np.testing.assert_allclose([x_e, y_e, th_e], [2.0, 0.0, 0.2], atol=1e-15)
    _, _, th_e = tracking_error(np.array([0, 0, 3.0]), 0, 0, -3.0)  # wrapped heading error
    np.testing.assert_allclose(th_e, -6.0 + 2 * np.pi)


def test_V1_dot_along_error_dynamics_with_virtual_control():
    """V1 = x_e^2/2 + y_e^2/2 + (1 - cos th_e)/Ky; with v = v_c, omega = omega_c:
    V1_dot = -Kx x_e^2 - (Kth/Ky) sin^2 th_e (`V1_dot`)."""
    cp = ControllerParams(Kx=1.3, Ky=0.7, Kth=2.1)
    for _ in range(50):
        x_e, y_e, th_e = rng.uniform(-2, 2, 3)
        v_r, w_r = rng.uniform(0.2, 3), rng.uniform(-2, 2)
        v, w = uc(x_e, y_e, th_e, v_r, w_r, cp)
        xd = v_r * np.cos(th_e) + w * y_e - v
        yd = v_r * np.sin(th_e) - w * x_e
        thd = w_r - w
        V1d = x_e * xd + y_e * yd + np.sin(th_e) / cp.Ky * thd
        np.testing.assert_allclose(V1d, -cp.Kx * x_e**2 - cp.Kth / cp.Ky * np.sin(th_e) ** 2, atol=1e-12)


def test_uc_dot_against_finite_differences():
    """Along a kinematic trajectory with known (v, omega), d/dt uc equals the analytic uc_dot."""
    from cdl_fmu.core.reference import PAPER_REFERENCES, ellipse_signals

    ref = PAPER_REFERENCES[2]
    h = 1e-5
    t0 = 1.3
    q = np.array([0.3, -0.4, 0.5])
    v, w = 1.2, 0.7

    def state(t):
        dt = t - t0
        th = q[2] + w * dt
        x = q[0] + v / w * (np.sin(th) - np.sin(q[2]))
        y = q[1] - v / w * (np.cos(th) - np.cos(q[2]))
        return np.array([x, y, th])

    def uc_at(t):
        x_r, y_r, th_r, v_r, w_r, *_ = ellipse_signals(t, ref)
        e = tracking_error(state(t), x_r, y_r, th_r)
        return np.array(uc(*e, v_r, w_r, CP))

    fd = (uc_at(t0 + h) - uc_at(t0 - h)) / (2 * h)
    x_r, y_r, th_r, v_r, w_r, vrd, wrd = ellipse_signals(t0, ref)
    e = tracking_error(state(t0), x_r, y_r, th_r)
    np.testing.assert_allclose(uc_dot(*e, v_r, w_r, vrd, wrd, v, w, CP), fd, rtol=1e-6, atol=1e-7)


def test_input_actual_hand_assembled():
    vp, lat = VehicleParams(), LatticeParams()
    mu = centres(lat)
    W = rng.normal(size=(25, 2))
    pose = np.array([0.1, -0.2, 0.3])
    ref = (0.5, 0.4, 0.6, 1.5, 0.8, 0.1, -0.2)
    out = input_actual(pose, 1.4, 0.9, ref, W, vp, CP, mu, lat.sigma)
    x_e, y_e, th_e = tracking_error(pose, *ref[:3])
    v_c, w_c = uc(x_e, y_e, th_e, ref[3], ref[4], CP)
    vcd, wcd = uc_dot(x_e, y_e, th_e, *ref[3:], 1.4, 0.9, CP)
    S = np.exp(-((mu - [1.4, 0.9]) ** 2).sum(1) / 0.49)
    expect_v = 2.0 * vcd + W[:, 0] @ S + 2.0 * (v_c - 1.4) + x_e
    expect_w = 0.205 * wcd + W[:, 1] @ S + 2.0 * (w_c - 0.9) + np.sin(th_e) / 1.0
    np.testing.assert_allclose(out.tau_bar, [expect_v, expect_w], rtol=1e-12)


def test_weight_law_laplacian_term_equals_L_kron_I():
    A = graph_from_edges(4, ring(4)).dense()
    L = laplacian(A)
    W = rng.normal(size=(4, 25, 2))
    S = rng.uniform(size=(4, 25))
    ut = rng.normal(size=(4, 2))
    nsum = np.einsum("ij,jkl->ikl", A, W)
    dW = weight_updating_law(W, S, ut, nsum, A.sum(1), CP)
    lap = np.einsum("ij,jkl->ikl", L, W)
    expect = CP.Gamma * S[:, :, None] * ut[:, None, :] - CP.gamma * W - CP.beta * lap
    np.testing.assert_allclose(dW, expect, atol=1e-12)


def test_rk4_linear_closed_form_equals_rk4():
    S = rng.uniform(size=25)
    ut = rng.normal(size=2)
    nsum = rng.normal(size=(25, 2))
    W0 = rng.normal(size=(25, 2))
    h = 1e-3
    ref = rk4_step(lambda t, W: weight_updating_law(W, S, ut, nsum, 2.0, CP), 0.0, W0, h)
    c, a = weight_law_linear_form(S, ut, nsum, 2.0, CP)
    np.testing.assert_allclose(rk4_step_linear(W0, c, a, h), ref, rtol=1e-13, atol=1e-15)


def test_wbar_accumulator_mean_and_partial_steps():
    acc = WBarAccumulator((1,), 1.0, 3.0)
    h = 0.3
    t = 0.0
    while t < 4.0:
        acc.update(t, np.array([t]), t + h, np.array([t + h]))  # W(t) = t
        t += h
    np.testing.assert_allclose(acc.mean, [2.0])  # mean of t over [1, 3]
    np.testing.assert_allclose(acc.covered, 2.0)
    with pytest.raises(ValueError):
        WBarAccumulator((1,), 2.0, 1.0)
