"""Master: the Laplacian exchange against L (x) I, and co-simulation against the monolithic engine."""

import numpy as np
import pytest

from cdl_fmu.core.graph import graph_from_edges, laplacian
from cdl_fmu.monolithic import simulate_phase
from orchestrator.fleet import NSUM_NAMES, W_NAMES, run_cosim_phase
from orchestrator.fmi_master.execution import Execution
from orchestrator.fmi_master.structure import Exchange, Group, SystemStructure
from orchestrator.scenario import builtin, with_overrides

pytestmark = pytest.mark.integration

GRAPHS = {
    "ring": (4, [(0, 1), (1, 2), (2, 3), (3, 0)]),
    "line": (4, [(0, 1), (1, 2), (2, 3)]),
    "star": (5, [(0, 1), (0, 2), (0, 3), (0, 4)]),
}


@pytest.mark.parametrize("loop", ["interpreted", "compiled"])
@pytest.mark.parametrize("graph", list(GRAPHS))
def test_exchange_equals_L_kron_I(models, graph, loop):
    """Controllers learn on different inputs so their W_hat differ; the master's exchange must write
    sum_j a_ij W_hat_j into every controller, i.e. the law's coupling is -beta (L (x) I) W."""
    n, edges = GRAPHS[graph]
    g = graph_from_edges(n, edges, weights=[1.0 + 0.5 * k for k in range(len(edges))])
    A = g.dense()
    k = np.arange(n)
    controllers = Group("controller", "controller", [f"controller_{i + 1}" for i in k],
                        {"degree": g.degree(), "v_hat": 0.5 + 0.7 * k, "omega_hat": 1.0 + 0.3 * k, "v_r": 1.0 + 0.2 * k,
                         "x_r": 0.1 * k})
    st = SystemStructure([controllers], [], [Exchange("controller", W_NAMES, NSUM_NAMES, n, g.indptr, g.indices,
                                                      g.weights)])
    with Execution(st, models) as ex:
        ex.run(ex.algorithm("jacobi"), 20, 1e-3, [], loop=loop)  # read, exchange, write; step; ... ; read, exchange
        W = ex.group_values("controller", W_NAMES)  # (n, 50)
        nsum = ex.group_values("controller", NSUM_NAMES)
    assert np.ptp(W, axis=0).max() > 1e-4  # the weights really differ
    np.testing.assert_allclose(nsum, A @ W, rtol=1e-15, atol=1e-18)
    # the coupling term of the law: degree_i W_i - nsum_i = (L W)_i
    np.testing.assert_allclose(A.sum(1)[:, None] * W - nsum, laplacian(A) @ W, atol=1e-15)


def _two_vehicles(step, stepping="feedthrough"):
    return with_overrides(builtin("pair"), step=step, t_learn=2.0, t_exp=0.0, wbar_window=1.0, stepping=stepping)


def _max_position_error(models, step, stepping="feedthrough"):
    rs = _two_vehicles(step, stepping)
    co = run_cosim_phase(rs, models, 2.0, learning=True, references=rs.reference)
    mono = simulate_phase(rs.fleet, 2.0, rs.fleet.references, learning=True, record_interval=0.02)
    err = max(np.max(np.abs(co.series[f"plant_{i}.{v}"] - mono.series[f"plant_{i}.{v}"]))
              for i in (1, 2) for v in ("x", "y"))
    werr = np.abs(co.W_final - mono.W_final).max() / np.abs(mono.W_final).max()
    return err, werr


def test_cosim_matches_monolithic_to_first_order_in_the_step(models):
    """The co-simulation holds inputs over a step (zero-order hold) where the monolithic engine
    integrates the continuous loop, so the gap is e(h) = C1 h + C2 h^2 + ...: the h^2 part matters
    while the observer's rate 1/eps = 100 1/s times h is not small. Halving h from 1 ms must at
    least nearly halve the gap (ratio >= 1.7), and at h = 1 ms the gap over 2 s, start-up transient
    included, stays below C h with C = 3 m/s (measured: 1.7 mm)."""
    e1, w1 = _max_position_error(models, 1e-3)
    e05, _ = _max_position_error(models, 5e-4)
    assert e1 < 3.0 * 1e-3, e1
    assert e1 / e05 > 1.7, (e1, e05)
    assert w1 < 0.05


def test_jacobi_stepping_is_less_accurate(models):
    """Jacobi delays the controller's feedthrough (torque) by one step; feedthrough-first does not.
    At h = 1 ms the gap to the monolithic engine is measured 25 % larger with Jacobi."""
    e_ft, _ = _max_position_error(models, 1e-3, "feedthrough")
    e_j, _ = _max_position_error(models, 1e-3, "jacobi")
    assert e_j > 1.1 * e_ft, (e_j, e_ft)


class _LoopbackRemote:
    """A stand-in for the MPI exchange when this process holds every vehicle: start keeps the weights,
    finish hands them back, and the calls are counted and checked to alternate."""

    def __init__(self):
        self.starts = self.finishes = 0
        self.W = None

    def start(self, W_local):
        assert self.W is None, "started twice without a finish"
        self.W = W_local.copy()
        self.starts += 1

    def finish(self):
        assert self.W is not None, "finished without a start"
        W, self.W = self.W, None
        self.finishes += 1
        return W


@pytest.mark.parametrize("stepping", ["feedthrough", "jacobi"])
def test_split_exchange_gives_the_same_run(models, stepping):
    """The exchange through a remote part in two halves (started after the controllers step, finished at
    the next step, as in distributed runs) gives the local exchange's results bit for bit, with one start
    and one finish per step, alternating."""
    rs = with_overrides(builtin("pair"), t_learn=0.2, t_exp=0.0, wbar_window=0.1, stepping=stepping)
    plain = run_cosim_phase(rs, models, 0.2, learning=True, references=rs.reference)
    remote = _LoopbackRemote()
    split = run_cosim_phase(rs, models, 0.2, learning=True, references=rs.reference, remote=remote)
    assert remote.starts == remote.finishes == plain.steps + 1
    assert np.array_equal(split.W_final, plain.W_final) and np.array_equal(split.W_bar, plain.W_bar)
    for c in plain.series:
        assert np.array_equal(split.series[c], plain.series[c]), c
