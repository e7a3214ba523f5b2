"""The compiled closed loop of the monolithic engine against the core's array equations, written out
here per vehicle (a second implementation: the paper's equations by NumPy, not the kernels)."""
import numpy as np
import pytest

from cdl_fmu.core.closed_loop import ROW_WIDTH, fleet_advance, fleet_field, fleet_sample, fleet_step, state_views
from cdl_fmu.core.control import input_actual
from cdl_fmu.core.evaluation import PhaseEvaluator, evaluation_signals
from cdl_fmu.core.fleet import FleetSetup, VehicleSetup
from cdl_fmu.core.graph import graph_from_edges
from cdl_fmu.core.integrators import rk4_step
from cdl_fmu.core.learning import WBarAccumulator, weight_updating_law
from cdl_fmu.core.observer import observer_rhs, saturate_estimates
from cdl_fmu.core.params import ControllerParams, FrictionParams, ObserverParams, VehicleParams
from cdl_fmu.core.rbf import centres
from cdl_fmu.core.reference import PAPER_REFERENCES, ellipse_signals_arrays
from cdl_fmu.core.unicycle import H_true, body_to_wheel, unicycle_rhs, wheel_to_body
from cdl_fmu.monolithic import fleet_arrays
from cdl_fmu.results import series_columns

N = 25
REFERENCE_FIELDS = ("c_x", "c_y", "a_x", "a_y", "phase", "rate")  # ellipse_signals_arrays' order


@pytest.fixture(scope="module")
def fleet():
    """Four different vehicles (mass, friction, what the controller knows, gains) on a path graph."""
    veh = []
    for i in range(4):
        veh.append(VehicleSetup(plant=VehicleParams(m=2.0 + 0.3 * i, I=0.2 + 0.01 * i),
                                friction=FrictionParams(c_v1=0.1 + 0.05 * i),
                                known=VehicleParams(m=2.0 + 0.2 * i),
                                observer=ObserverParams(eps=0.01 + 0.002 * i, v_max=1.5),
                                controller=ControllerParams(Kx=1.0 + 0.1 * i, Gamma=10.0 - i, beta=5.0 + i)))
    return FleetSetup(vehicles=tuple(veh), references=PAPER_REFERENCES,
                      graph=graph_from_edges(4, [(0, 1), (1, 2), (2, 3)]), assignment=(0, 1, 2, 3)).validate()


def _state(seed):
    rng = np.random.default_rng(seed)
    z = rng.normal(size=4 * (9 + 2 * N))
    xp, xo, W = state_views(z, 4, N)
    xp[:, 3] = rng.uniform(0.2, 2.0, 4)  # some estimates beyond v_max = 1.5, to exercise the saturation
    xo[:, 3] = rng.uniform(0.5, 2.5, 4)
    W *= 0.3
    return z


def _field_by_arrays(fleet, t, z, W_const, learning):
    """The closed loop's right-hand side from the array functions of the core, one vehicle at a time."""
    xp, xo, W = (a.copy() for a in state_views(z, 4, N))
    Wuse = W if learning else W_const
    mu, A = centres(fleet.lattice), fleet.graph.dense()
    dz = np.zeros_like(z)
    dxp, dxo, dW = state_views(dz, 4, N)
    for i, v in enumerate(fleet.vehicles):
        ref = ellipse_signals_arrays(t, *(getattr(fleet.references[i], k) for k in REFERENCE_FIELDS))
        v_hat, w_hat = saturate_estimates(xo[i], v.observer)
        out = input_actual(xp[i, :3], v_hat, w_hat, ref, Wuse[i], v.known, v.controller, mu, fleet.lattice.sigma)
        taus = body_to_wheel(out.tau_bar[0], out.tau_bar[1], v.known)
        tau_bar = np.array(wheel_to_body(taus[0], taus[1], v.plant))
        dxp[i] = unicycle_rhs(xp[i], tau_bar, v.plant, v.friction)
        dxo[i] = observer_rhs(xo[i], xp[i, :3], v.observer)
        if learning:
            dW[i] = weight_updating_law(W[i], out.S, out.u_tilde, np.einsum("j,jkl->kl", A[i], W), A[i].sum(),
                                        v.controller)
    return dz


@pytest.mark.parametrize("learning", [True, False])
def test_field_is_the_array_form_of_the_equations(fleet, learning):
    P = fleet_arrays(fleet, fleet.references)
    W_const = np.random.default_rng(7).normal(size=(4, N, 2))
    for seed, t in ((1, 0.0), (2, 3.7), (3, 151.2)):
        z = _state(seed)
        dz = np.empty_like(z)
        fleet_field(t, z, P, W_const, learning, dz)
        np.testing.assert_allclose(dz, _field_by_arrays(fleet, t, z, W_const, learning), rtol=1e-12, atol=1e-12)
        if not learning:
            assert not state_views(dz, 4, N)[2].any()


def test_step_is_rk4_of_the_field_and_beta_override(fleet):
    z, h = _state(4), 1e-3
    W_const = np.zeros((4, N, 2))
    P = fleet_arrays(fleet, fleet.references)
    expected = rk4_step(lambda t, x: _field_by_arrays(fleet, t, x, W_const, True), 2.0, z, h)
    np.testing.assert_allclose(fleet_step(2.0, z, h, P, W_const, True), expected, rtol=1e-12, atol=1e-14)
    # beta = 0 decouples the vehicles: vehicle 1's step no longer depends on vehicle 2's weights
    P0 = fleet_arrays(fleet, fleet.references, beta=0.0)
    z2 = z.copy()
    state_views(z2, 4, N)[2][1] += 1.0
    a, b = fleet_step(2.0, z, h, P0, W_const, True), fleet_step(2.0, z2, h, P0, W_const, True)
    np.testing.assert_array_equal(state_views(a, 4, N)[2][0], state_views(b, 4, N)[2][0])
    assert not np.array_equal(state_views(fleet_step(2.0, z, h, P, W_const, True), 4, N)[2][0],
                              state_views(fleet_step(2.0, z2, h, P, W_const, True), 4, N)[2][0])


def test_sample_row_holds_the_recorded_columns(fleet):
    z, t = _state(5), 12.3
    P = fleet_arrays(fleet, fleet.references)
    row = np.empty((4, ROW_WIDTH))
    fleet_sample(t, z, P, np.zeros((4, N, 2)), True, row)
    cols = series_columns(4)
    assert len(cols) == 4 * ROW_WIDTH
    got = dict(zip(cols, row.ravel()))
    xp, xo, W = state_views(z, 4, N)
    mu = centres(fleet.lattice)
    x_e, y_e = np.empty(4), np.empty(4)
    for i, v in enumerate(fleet.vehicles):
        k = i + 1
        ref = ellipse_signals_arrays(t, *(getattr(fleet.references[i], a) for a in REFERENCE_FIELDS))
        v_hat, w_hat = saturate_estimates(xo[i], v.observer)
        out = input_actual(xp[i, :3], v_hat, w_hat, ref, W[i], v.known, v.controller, mu, fleet.lattice.sigma)
        taus = body_to_wheel(out.tau_bar[0], out.tau_bar[1], v.known)
        H = H_true(xp[i, 3], xp[i, 4], v.plant, v.friction)
        expected = {f"plant_{k}.x": xp[i, 0], f"plant_{k}.omega": xp[i, 4], f"plant_{k}.H_v": H[0],
                    f"plant_{k}.H_omega": H[1], f"observer_{k}.v_hat": v_hat, f"observer_{k}.omega_hat": w_hat,
                    f"observer_{k}.theta_hat": xo[i, 0], f"observer_{k}.p_x_hat": xo[i, 2],
                    f"reference_{k}.x_r": ref[0], f"reference_{k}.omega_r_dot": ref[6],
                    f"controller_{k}.tau_right": taus[0], f"controller_{k}.tau_left": taus[1],
                    f"controller_{k}.x_e": out.x_e, f"controller_{k}.theta_e": out.th_e,
                    f"controller_{k}.nn_omega": out.nn[1], f"controller_{k}.W_hat_norm1_v": np.abs(W[i, :, 0]).sum()}
        for name, value in expected.items():
            assert got[name] == pytest.approx(value, rel=1e-12, abs=1e-13), name
        x_e[i], y_e[i] = out.x_e, out.y_e
    est = saturate_estimates(xo, fleet.vehicles[0].observer)  # v_max and omega_max are the same for all
    Hs = H_true(xp[:, 3], xp[:, 4], VehicleParams(m=P.vehicle[:, 0], I=P.vehicle[:, 1]),
                FrictionParams(c_v1=P.friction[:, 0]))
    sig = evaluation_signals(x_e, y_e, xp[:, 3].copy(), xp[:, 4].copy(), est[0], est[1], Hs[0], Hs[1], W.copy(), mu,
                             fleet.lattice.sigma)
    np.testing.assert_allclose(row[:, ROW_WIDTH - 5:].T, sig, rtol=1e-12, atol=1e-13)


def test_advance_accumulates_the_window_and_the_metrics_as_the_python_objects_do(fleet):
    P, h = fleet_arrays(fleet, fleet.references), 1e-3
    W_const = np.zeros((4, N, 2))
    z0 = _state(6)
    state_views(z0, 4, N)[1][:] = 0.0  # a calm start, so 300 steps stay finite
    wbar, ev = WBarAccumulator((4, N, 2), 0.05, 0.25), PhaseEvaluator(4, 0.3)
    ev.t_start = 0.1  # metrics over the last 0.2 s of the 0.3 s
    z = z0.copy()
    done, covered, added = fleet_advance(z, 0, 300, h, P, W_const, True, wbar.integral, 0.05, 0.25, ev.sumsq,
                                         0.1 - 1e-9)
    assert done == 300 and covered == pytest.approx(0.2) and added == 201
    # the same by hand: step, window segment, sample
    ref_w, ref_ev, x = WBarAccumulator((4, N, 2), 0.05, 0.25), PhaseEvaluator(4, 0.3), z0.copy()
    ref_ev.t_start = 0.1
    row = np.empty((4, ROW_WIDTH))
    for k in range(300):
        x1 = fleet_step(k * h, x, h, P, W_const, True)
        ref_w.update(k * h, state_views(x, 4, N)[2], (k + 1) * h, state_views(x1, 4, N)[2])
        x = x1
        fleet_sample((k + 1) * h, x, P, W_const, True, row)
        ref_ev.add((k + 1) * h, row[:, ROW_WIDTH - 5:].T)
    np.testing.assert_array_equal(z, x)
    np.testing.assert_allclose(wbar.integral, ref_w.integral, rtol=1e-14)
    assert ref_ev.count == added
    np.testing.assert_allclose(ev.sumsq, ref_ev.sumsq, rtol=1e-14)


def test_advance_stops_at_the_first_non_finite_step(fleet):
    P = fleet_arrays(fleet, fleet.references)
    z = _state(8)
    state_views(z, 4, N)[1][2, 2] = 1e307  # p_x_hat: its innovation overflows v_hat within the step
    integral, sumsq = np.zeros((4, N, 2)), np.zeros((4, 4))
    done, covered, added = fleet_advance(z, 10, 20, 1e-3, P, np.zeros((4, N, 2)), True, integral, 0.0, 1.0, sumsq, 0.0)
    assert (done, covered, added) == (0, 0.0, 0)
    assert not np.isfinite(z).all() and not integral.any()
