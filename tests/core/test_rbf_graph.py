import numpy as np
import pytest

from cdl_fmu.core.graph import GraphError, adjacency_from_edges, check_assumption1, laplacian, ring, ring_with_chords
from cdl_fmu.core.params import LatticeParams
from cdl_fmu.core.rbf import centres, rbf_regressor


def test_lattice_is_5x5_over_0_4():
    mu = centres(LatticeParams())
    assert mu.shape == (25, 2)
    np.testing.assert_allclose(np.unique(mu[:, 0]), [0, 1, 2, 3, 4])
    np.testing.assert_allclose(mu[1], [0.0, 1.0])  # omega index runs fastest


def test_rbf_at_a_centre_and_at_unit_distance():
    lat = LatticeParams()
    mu = centres(lat)
    S = rbf_regressor(np.array([2.0, 3.0]), mu, lat.sigma)
    k = 2 * 5 + 3
    assert S[k] == 1.0
    # neighbours at distance 1: exp(-1 / sigma^2) (the paper's form, not 2 sigma^2)
    np.testing.assert_allclose(S[k - 1], np.exp(-1.0 / 0.49))
    np.testing.assert_allclose(S[k + 5], np.exp(-1.0 / 0.49))
    np.testing.assert_allclose(S[0], np.exp(-(4 + 9) / 0.49))


def test_ring_laplacian_is_the_papers():
    A = adjacency_from_edges(4, ring(4))
    np.testing.assert_array_equal(laplacian(A), [[2, -1, 0, -1], [-1, 2, -1, 0], [0, -1, 2, -1], [-1, 0, -1, 2]])
    ev = np.linalg.eigvalsh(laplacian(A))
    assert abs(ev[0]) < 1e-12 and ev[1] > 0


def test_assumption1_rejections():
    with pytest.raises(GraphError, match="not connected"):
        check_assumption1(adjacency_from_edges(4, [(0, 1), (2, 3)]))
    A = adjacency_from_edges(3, [(0, 1), (1, 2)])
    A[0, 2] = 1.0
    with pytest.raises(GraphError, match="directed"):
        check_assumption1(A)
    with pytest.raises(GraphError, match="self-loop"):
        adjacency_from_edges(3, [(0, 0)])
    B = np.ones((2, 2))
    with pytest.raises(GraphError, match="self-loop"):
        check_assumption1(B)
    with pytest.raises(GraphError, match="outside"):
        adjacency_from_edges(3, [(0, 5)])


@pytest.mark.parametrize("n", [5, 16, 64])
def test_ring_with_chords_connected(n):
    A = check_assumption1(adjacency_from_edges(n, ring_with_chords(n)))
    assert np.linalg.eigvalsh(laplacian(A))[1] > 1e-9
