import numpy as np
import pytest

from cdl_fmu.core.integrators import rk4_step
from cdl_fmu.core.observer import observer_init, observer_rhs, saturate_estimates
from cdl_fmu.core.params import ObserverParams

P = ObserverParams()


def _circle(t, v=1.5, w=0.8):
    th = w * t
    return np.array([v / w * np.sin(th), -v / w * (np.cos(th) - 1.0), th])


def test_estimates_converge_on_a_known_trajectory():
    h = 1e-3
    xh = observer_init(_circle(0.0))
    for k in range(2000):
        t = k * h
        xh = rk4_step(lambda tt, x: observer_rhs(x, _circle(tt), P), t, xh, h)
    v_hat, w_hat = saturate_estimates(xh, P)
    assert abs(v_hat - 1.5) < 1e-3 and abs(w_hat - 0.8) < 1e-3


def test_wrapped_measurement_does_not_kick_omega():
    xh = np.array([np.pi - 0.001, 1.0, 0.0, 0.0])
    pose = np.array([0.0, 0.0, -np.pi + 0.001])  # the same heading, wrapped
    d = observer_rhs(xh, pose, P)
    assert abs(d[1]) < 25.0  # l2/eps^2 * 0.002 = 20; an unwrapped innovation would give ~6e4


def test_saturation():
    v, w = saturate_estimates(np.array([0.0, -9.0, 0.0, 7.0]), P)
    assert (v, w) == (6.0, -4.0)


@pytest.mark.parametrize("kw,match", [({"eps": 0.0}, "eps"), ({"l1": -1.0}, "Hurwitz"), ({"l2": 0.0}, "Hurwitz")])
def test_invalid_observer(kw, match):
    with pytest.raises(ValueError, match=match):
        ObserverParams(**kw).validate()
