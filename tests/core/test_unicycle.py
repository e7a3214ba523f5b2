import numpy as np
import pytest

from cdl_fmu.core.params import FrictionParams, VehicleParams
from cdl_fmu.core.unicycle import JTB, Cbar_u, Fbar, H_true, JTB_inv, body_to_wheel, unicycle_rhs, wheel_to_body

P = VehicleParams()
F = FrictionParams()


def test_jtb_matches_paper_and_inverse():
    # J^T B = [[1/r, 1/r], [R/r, -R/r]] with r = 0.05, R = 0.15
    np.testing.assert_allclose(JTB(P), [[20.0, 20.0], [3.0, -3.0]])
    np.testing.assert_allclose(JTB(P) @ JTB_inv(P), np.eye(2), atol=1e-15)
    tv, tw = wheel_to_body(0.3, -0.1, P)
    np.testing.assert_allclose([tv, tw], JTB(P) @ [0.3, -0.1])
    np.testing.assert_allclose(body_to_wheel(tv, tw, P), [0.3, -0.1], atol=1e-15)


def test_mbar():
    # Mbar = diag(m, m d^2 + I) = diag(2, 2 * 0.0025 + 0.2)
    np.testing.assert_allclose(P.Mbar, np.diag([2.0, 0.205]))


def test_cbar_u_and_friction_hand_values():
    v, w = 1.5, 0.8
    # Cbar u = [-m d w^2, m d v w] = [-0.1 * 0.64, 0.1 * 1.2]
    np.testing.assert_allclose(Cbar_u(v, w, P), (-0.064, 0.12))
    # Fbar = [0.1 m v + 0.05 m v^2, 0.2 I w + 0.1 I w^2]
    np.testing.assert_allclose(Fbar(v, w, P, F), (0.3 + 0.225, 0.032 + 0.0128))
    np.testing.assert_allclose(H_true(v, w, P, F), (-0.064 + 0.525, 0.12 + 0.0448))


def test_rhs_kinematics_and_dynamics():
    x = np.array([1.0, 2.0, np.pi / 2, 1.5, 0.8])
    dx = unicycle_rhs(x, np.array([1.0, 0.5]), P, F)
    Hv, Hw = H_true(1.5, 0.8, P, F)
    np.testing.assert_allclose(dx[:3], [0.0, 1.5, 0.8], atol=1e-15)
    np.testing.assert_allclose(dx[3:], [(1.0 - Hv) / 2.0, (0.5 - Hw) / 0.205])


def test_rhs_broadcasts_over_vehicles():
    X = np.array([[0, 0, 0, 1.0, 0.5], [1, 1, 1, 2.0, 1.0]])
    T = np.array([[0.1, 0.2], [0.3, 0.4]])
    D = unicycle_rhs(X, T, P, F)
    for i in range(2):
        np.testing.assert_allclose(D[i], unicycle_rhs(X[i], T[i], P, F))


@pytest.mark.parametrize("field,value", [("m", 0.0), ("I", -1.0), ("r", float("nan")), ("d", -0.1)])
def test_vehicle_params_rejected(field, value):
    from dataclasses import replace

    with pytest.raises(ValueError, match=field):
        replace(P, **{field: value}).validate()
