import math

import numpy as np
import pytest

from cdl_fmu.core.reference import PAPER_REFERENCES, EllipseParams, ellipse_signals


@pytest.mark.parametrize("p", list(PAPER_REFERENCES) + [EllipseParams(1.0, -2.0, 2.5, 0.7, 4.0, -0.6)])
def test_derivatives_against_finite_differences(p):
    t = np.linspace(0.0, 12.0, 2401)
    x, y, th, v, w, vd, wd = ellipse_signals(t, p)
    dt = t[1] - t[0]
    xd = np.gradient(x, dt)
    yd = np.gradient(y, dt)
    sl = slice(2, -2)
    np.testing.assert_allclose(v[sl], np.hypot(xd, yd)[sl], atol=2e-4)
    np.testing.assert_allclose(np.cos(th)[sl], (xd / np.hypot(xd, yd))[sl], atol=2e-4)
    np.testing.assert_allclose(w[sl], np.gradient(th, dt)[sl], atol=2e-3)
    np.testing.assert_allclose(vd[sl], np.gradient(v, dt)[sl], atol=2e-3)
    np.testing.assert_allclose(wd[sl], np.gradient(w, dt)[sl], atol=5e-3)
    assert np.max(np.abs(np.diff(th))) < 0.1  # continuous: no 2 pi jumps


def test_paper_reference_1_hand_values():
    # x = -sin t, y = 2 cos t: at t = 0, (0, 2), velocity (-1, 0): theta_r = pi, v_r = 1, omega_r = 2
    x, y, th, v, w, vd, wd = ellipse_signals(0.0, PAPER_REFERENCES[0])
    np.testing.assert_allclose([x, y, th, v, w, vd], [0.0, 2.0, math.pi, 1.0, 2.0, 0.0], atol=1e-12)
    # at t = pi/2: (-1, 0), velocity (0, -2): v = 2, omega = 2 / 4
    x, y, th, v, w, *_ = ellipse_signals(math.pi / 2, PAPER_REFERENCES[0])
    np.testing.assert_allclose([x, y, v, w], [-1.0, 0.0, 2.0, 0.5], atol=1e-12)
    assert math.isclose(math.cos(th), 0.0, abs_tol=1e-12) and math.sin(th) < 0


def test_theta_r_starts_on_principal_branch():
    for p in PAPER_REFERENCES + (EllipseParams(a_x=2, a_y=1, phase=20.0),):
        th0 = float(ellipse_signals(0.0, p)[2])
        assert -math.pi < th0 <= math.pi + 1e-12


@pytest.mark.parametrize("kw", [{"a_x": 0.0}, {"a_y": -1.0}, {"rate": 0.0}, {"phase": float("inf")}])
def test_invalid_ellipse(kw):
    with pytest.raises(ValueError):
        EllipseParams(**kw).validate()
