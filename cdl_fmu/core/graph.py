"""Communication graph (section 2.1): the graph as its edges in compressed sparse rows, the Laplacian terms and
the check of Assumption 1.

A fleet's graph is a :class:`Graph`: vertex i's neighbours j (increasing) and the weights a_ij, O(vertices +
edges) memory. No n x n matrix is formed on the way from a scenario to the results; :meth:`Graph.dense` gives
one for a small graph (a figure, a test, the ``LaplacianExchange<n>`` FMU whose interface is the adjacency).
"""
from __future__ import annotations

from collections import deque
from typing import NamedTuple, Optional, Sequence

import numpy as np

from .jit import jit

__all__ = ["GraphError", "Graph", "graph_from_edges", "graph_from_adjacency", "laplacian", "check_assumption1",
           "NeighbourTerms", "neighbour_sums", "neighbour_terms", "ring", "ring_with_chords"]


class GraphError(ValueError):
    """The graph violates Assumption 1 (undirected, connected) or is malformed."""


class NeighbourTerms(NamedTuple):
    """The neighbours of each vehicle of a set of rows, in compressed-row form: row r's neighbours are
    ``indices[indptr[r]:indptr[r + 1]]`` (increasing) with weights a_ij in ``weights``."""

    indptr: np.ndarray
    indices: np.ndarray
    weights: np.ndarray


class Graph(NamedTuple):
    """An undirected graph on the vertices 0 .. n-1 with positive weights a_ij = a_ji, in compressed sparse rows:
    the neighbours of i are ``indices[indptr[i]:indptr[i + 1]]``, increasing, with the weights a_ij in the same
    places of ``weights``. Every edge is stored in both of its rows."""

    n: int
    indptr: np.ndarray  # (n + 1,) int64
    indices: np.ndarray  # (2 edges,) int64
    weights: np.ndarray  # (2 edges,) float64

    @property
    def n_edges(self) -> int:
        return len(self.indices) // 2

    def degree(self, rows: Optional[Sequence[int]] = None) -> np.ndarray:
        """d_i = sum_j a_ij, summed over the neighbours in increasing order (as the weight law's coupling
        term is formed), of the vertices ``rows`` (default all): O(those rows and their edges)."""
        if rows is None:
            return _row_sums(self.indptr, self.weights)
        t = self.terms(rows)
        return _row_sums(t.indptr, t.weights)

    def terms(self, rows: Optional[Sequence[int]] = None) -> NeighbourTerms:
        """The neighbour lists of ``rows`` (default all), for a loop that forms :func:`neighbour_sums` every step."""
        if rows is None:
            return NeighbourTerms(self.indptr, self.indices, self.weights)
        rows = np.asarray(rows, dtype=np.int64)
        starts, ends = self.indptr[rows], self.indptr[rows + 1]
        counts = ends - starts
        indptr = np.zeros(len(rows) + 1, dtype=np.int64)
        np.cumsum(counts, out=indptr[1:])
        pick = np.repeat(starts - indptr[:-1], counts) + np.arange(indptr[-1], dtype=np.int64)
        return NeighbourTerms(indptr, self.indices[pick], self.weights[pick])

    def edges(self):
        """(i, j, a_ij) of every edge once, i < j, ordered by i then j (0-based)."""
        rows = np.repeat(np.arange(self.n, dtype=np.int64), np.diff(self.indptr))
        upper = rows < self.indices
        return rows[upper], self.indices[upper], self.weights[upper]

    def dense(self) -> np.ndarray:
        """The adjacency matrix (n, n): for a small graph only."""
        A = np.zeros((self.n, self.n))
        rows = np.repeat(np.arange(self.n), np.diff(self.indptr))
        A[rows, self.indices] = self.weights
        return A

    def __eq__(self, other) -> bool:
        return (isinstance(other, Graph) and self.n == other.n and np.array_equal(self.indptr, other.indptr)
                and np.array_equal(self.indices, other.indices) and np.array_equal(self.weights, other.weights))

    __hash__ = None


@jit
def _row_sums(indptr, weights):
    out = np.zeros(len(indptr) - 1)
    for i in range(len(indptr) - 1):
        acc = 0.0
        for q in range(indptr[i], indptr[i + 1]):
            acc += weights[q]
        out[i] = acc
    return out


def graph_from_edges(n: int, edges, weights=None) -> Graph:
    """The graph of undirected edges (i, j), 0-based, a_ij = a_ji = weight (default 1): every vertex in 0 .. n-1,
    no self-loop, no edge twice, weights finite and > 0 (GraphError naming the first wrong edge, 1-based)."""
    if n < 1:
        raise GraphError(f"a graph needs at least one vertex (got n={n})")
    e = np.asarray(edges, dtype=np.int64).reshape(-1, 2)
    w = np.ones(len(e)) if weights is None else np.asarray(weights, dtype=float).ravel()
    if len(w) != len(e):
        raise GraphError(f"{len(e)} edges but {len(w)} weights")

    def first(bad, what):
        k = int(np.flatnonzero(bad)[0])
        raise GraphError(f"edge ({e[k, 0] + 1}, {e[k, 1] + 1}) {what(k)}")

    outside = (e < 0).any(axis=1) | (e >= n).any(axis=1)
    if outside.any():
        first(outside, lambda k: f"names a vehicle outside 1..{n}")
    loops = e[:, 0] == e[:, 1]
    if loops.any():
        first(loops, lambda k: "is a self-loop")
    bad_w = ~(np.isfinite(w) & (w > 0))
    if bad_w.any():
        first(bad_w, lambda k: f"has weight {w[k]!r}; weights must be > 0")
    lo, hi = np.minimum(e[:, 0], e[:, 1]), np.maximum(e[:, 0], e[:, 1])
    key = lo * n + hi
    order = np.argsort(key, kind="stable")
    twice = np.zeros(len(e), dtype=bool)
    twice[order[1:]] = key[order[1:]] == key[order[:-1]]
    if twice.any():
        first(twice, lambda k: "is given twice")
    return _csr(n, np.concatenate([lo, hi]), np.concatenate([hi, lo]), np.concatenate([w, w]))


def _csr(n: int, rows: np.ndarray, cols: np.ndarray, weights: np.ndarray) -> Graph:
    order = np.lexsort((cols, rows))
    indptr = np.zeros(n + 1, dtype=np.int64)
    np.cumsum(np.bincount(rows, minlength=n), out=indptr[1:])
    return Graph(n, indptr, np.ascontiguousarray(cols[order], dtype=np.int64),
                 np.ascontiguousarray(weights[order], dtype=float))


def graph_from_adjacency(A) -> Graph:
    """The graph of a (small) adjacency matrix: square, finite, non-negative, without self-loops and symmetric
    (undirected), else GraphError."""
    A = np.asarray(A, dtype=float)
    if A.ndim != 2 or A.shape[0] != A.shape[1]:
        raise GraphError(f"adjacency must be square (got shape {A.shape})")
    if not np.all(np.isfinite(A)) or np.any(A < 0):
        raise GraphError("adjacency entries must be finite and >= 0")
    if np.any(np.diag(A) != 0):
        i = int(np.flatnonzero(np.diag(A))[0])
        raise GraphError(f"vehicle {i + 1} has a self-loop (a_ii != 0)")
    if not np.array_equal(A, A.T):
        i, j = np.argwhere(A != A.T)[0]
        raise GraphError(f"graph is directed: a_{i + 1}{j + 1} = {A[i, j]:g} but a_{j + 1}{i + 1} = {A[j, i]:g}")
    rows, cols = np.nonzero(A)
    return _csr(A.shape[0], rows.astype(np.int64), cols.astype(np.int64), A[rows, cols])


def laplacian(A: np.ndarray) -> np.ndarray:
    """L = D - A with l_ii = sum_{j != i} a_ij, l_ij = -a_ij (of a small adjacency matrix)."""
    A = np.asarray(A, dtype=float)
    return np.diag(A.sum(axis=1)) - A


def check_assumption1(graph: Graph) -> Graph:
    """Check Assumption 1: the graph is connected (undirected by construction: a :class:`Graph` holds every
    edge in both directions). Breadth-first search from vertex 1, exact (no eigenvalue tolerance), O(vertices +
    edges). Returns the graph; raises :class:`GraphError` otherwise."""
    seen = np.zeros(graph.n, dtype=bool)
    seen[0] = True
    frontier = deque([0])
    indptr, indices = graph.indptr, graph.indices
    while frontier:
        k = frontier.popleft()
        for j in indices[indptr[k]:indptr[k + 1]]:
            if not seen[j]:
                seen[j] = True
                frontier.append(int(j))
    if not seen.all():
        missing = np.flatnonzero(~seen)
        more = f" and {len(missing) - 10} more" if len(missing) > 10 else ""
        raise GraphError(f"graph is not connected: vehicle(s) {', '.join(str(m + 1) for m in missing[:10])}{more} "
                         "cannot be reached from vehicle 1")
    return graph


def neighbour_terms(graph: Graph, rows=None) -> NeighbourTerms:
    """For each vehicle of ``rows`` (default all), its neighbours j in increasing order with a_ij: the graph
    resolved once, before a loop that forms :func:`neighbour_sums` every step."""
    return graph.terms(rows)


def neighbour_sums(graph: Graph, W: np.ndarray, rows=None, terms=None) -> np.ndarray:
    """The message each vehicle receives: sum_j a_ij W_j for W of shape (n, ...).

    Summed over the neighbours j in increasing order, one term at a time, so the result does not
    depend on how the vehicles are spread over processes (a BLAS product may sum in another
    order for another matrix shape). ``rows`` restricts the result to those vehicles; ``terms``
    (from :func:`neighbour_terms`) saves resolving the graph again.
    """
    terms = graph.terms(rows) if terms is None else terms
    W = np.asarray(W, dtype=float)
    flat = np.ascontiguousarray(W.reshape(W.shape[0], -1))
    out = np.empty((len(terms.indptr) - 1, flat.shape[1]))
    _sum_terms(flat, terms.indptr, terms.indices, terms.weights, out)
    return out.reshape((out.shape[0],) + W.shape[1:])


@jit
def _sum_terms(W, indptr, indices, weights, out):
    """out[r] = sum over the neighbours j of row r, in order, of a_rj W[j] (compiled)."""
    for r in range(out.shape[0]):
        for k in range(out.shape[1]):
            acc = 0.0
            for q in range(indptr[r], indptr[r + 1]):
                acc += weights[q] * W[indices[q], k]
            out[r, k] = acc


def ring(n: int) -> list:
    """Edges of the ring 1-2-...-n-1 (0-based pairs)."""
    if n == 1:
        return []
    if n == 2:
        return [(0, 1)]
    return [(i, (i + 1) % n) for i in range(n)]


def ring_with_chords(n: int, hop: int | None = None) -> list:
    """A ring plus chords from every even vehicle to the one ``hop`` places ahead
    (default n // 2), a connected graph with a short diameter for large fleets."""
    edges = ring(n)
    if n < 5:
        return edges
    hop = n // 2 if hop is None else hop
    have = {tuple(sorted(e)) for e in edges}
    for i in range(0, n, 2):
        e = tuple(sorted((i, (i + hop) % n)))
        if e[0] != e[1] and e not in have:
            have.add(e)
            edges.append(e)
    return edges
