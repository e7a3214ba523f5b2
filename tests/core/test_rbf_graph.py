import numpy as np
import pytest

from cdl_fmu.core.graph import (
    GraphError,
    check_assumption1,
    graph_from_adjacency,
    graph_from_edges,
    laplacian,
    ring,
    ring_with_chords,
)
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
    A = graph_from_edges(4, ring(4)).dense()
    np.testing.assert_array_equal(laplacian(A), [[2, -1, 0, -1], [-1, 2, -1, 0], [0, -1, 2, -1], [-1, 0, -1, 2]])
    ev = np.linalg.eigvalsh(laplacian(A))
    assert abs(ev[0]) < 1e-12 and ev[1] > 0


def test_assumption1_rejections():
    with pytest.raises(GraphError, match="not connected"):
        check_assumption1(graph_from_edges(4, [(0, 1), (2, 3)]))
    A = graph_from_edges(3, [(0, 1), (1, 2)]).dense()
    A[0, 2] = 1.0
    with pytest.raises(GraphError, match="directed"):
        graph_from_adjacency(A)
    with pytest.raises(GraphError, match="self-loop"):
        graph_from_edges(3, [(0, 0)])
    with pytest.raises(GraphError, match="self-loop"):
        graph_from_adjacency(np.ones((2, 2)))
    with pytest.raises(GraphError, match="outside"):
        graph_from_edges(3, [(0, 5)])
    with pytest.raises(GraphError, match=r"edge \(3, 2\) is given twice"):
        graph_from_edges(4, [(0, 1), (1, 2), (2, 1)])
    with pytest.raises(GraphError, match="weight"):
        graph_from_edges(3, [(0, 1), (1, 2)], weights=[1.0, -2.0])


@pytest.mark.parametrize("n", [5, 16, 64])
def test_ring_with_chords_connected(n):
    g = check_assumption1(graph_from_edges(n, ring_with_chords(n)))
    assert np.linalg.eigvalsh(laplacian(g.dense()))[1] > 1e-9


def test_a_graph_is_its_edges_in_compressed_rows_both_ways():
    """Edges and a small adjacency give the same graph: each edge in both rows, the neighbours increasing, the
    degree summed in neighbour order; O(vertices + edges) arrays, never n x n (but for dense(), on request)."""
    edges, w = [(0, 3), (2, 1), (1, 0)], [0.5, 2.0, 1.5]
    g = graph_from_edges(4, edges, w)
    assert g == graph_from_adjacency(g.dense())
    assert g.indptr.tolist() == [0, 2, 4, 5, 6] and g.indices.tolist() == [1, 3, 0, 2, 1, 0]
    assert g.weights.tolist() == [1.5, 0.5, 1.5, 2.0, 2.0, 0.5]
    np.testing.assert_array_equal(g.degree(), g.dense().sum(axis=1))
    i, j, a = g.edges()
    assert list(zip(i.tolist(), j.tolist(), a.tolist())) == [(0, 1, 1.5), (0, 3, 0.5), (1, 2, 2.0)]
    big = graph_from_edges(100_000, ring(100_000))
    assert big.indices.nbytes == 2 * 100_000 * 8 and check_assumption1(big) is big
