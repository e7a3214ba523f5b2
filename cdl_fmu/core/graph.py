"""Communication graph: adjacency, Laplacian and the check of Assumption 1."""
from __future__ import annotations

from typing import NamedTuple

import numpy as np

from .jit import jit

__all__ = ["GraphError", "adjacency_from_edges", "laplacian", "check_assumption1", "NeighbourTerms", "neighbour_sums",
           "neighbour_terms", "ring", "ring_with_chords"]


class GraphError(ValueError):
    """The graph violates Assumption 1 (undirected, connected) or is malformed."""


def adjacency_from_edges(n: int, edges, weights=None) -> np.ndarray:
    """Symmetric adjacency from undirected edges (i, j), 0-based, a_ij = a_ji = weight (default 1)."""
    if n < 1:
        raise GraphError(f"a graph needs at least one vertex (got n={n})")
    A = np.zeros((n, n))
    weights = [1.0] * len(edges) if weights is None else list(weights)
    if len(weights) != len(edges):
        raise GraphError(f"{len(edges)} edges but {len(weights)} weights")
    for (i, j), w in zip(edges, weights):
        if not (0 <= i < n and 0 <= j < n):
            raise GraphError(f"edge ({i + 1}, {j + 1}) names a vehicle outside 1..{n}")
        if i == j:
            raise GraphError(f"edge ({i + 1}, {j + 1}) is a self-loop")
        if not (np.isfinite(w) and w > 0):
            raise GraphError(f"edge ({i + 1}, {j + 1}) has weight {w!r}; weights must be > 0")
        if A[i, j] != 0:
            raise GraphError(f"edge ({i + 1}, {j + 1}) is given twice")
        A[i, j] = A[j, i] = w
    return A


def laplacian(A: np.ndarray) -> np.ndarray:
    """L = D - A with l_ii = sum_{j != i} a_ij, l_ij = -a_ij."""
    A = np.asarray(A, dtype=float)
    return np.diag(A.sum(axis=1)) - A


class NeighbourTerms(NamedTuple):
    """The neighbours of each vehicle of a set of rows, in compressed-row form: row r's neighbours are
    ``indices[indptr[r]:indptr[r + 1]]`` (increasing) with weights a_ij in ``weights``."""

    indptr: np.ndarray
    indices: np.ndarray
    weights: np.ndarray


def neighbour_terms(A: np.ndarray, rows=None) -> NeighbourTerms:
    """For each vehicle of ``rows`` (default all), its neighbours j in increasing order with a_ij:
    the graph resolved once, before a loop that forms :func:`neighbour_sums` every step."""
    A = np.asarray(A, dtype=float)
    rows = range(A.shape[0]) if rows is None else rows
    nbrs = [np.flatnonzero(A[i]) for i in rows]
    indptr = np.zeros(len(nbrs) + 1, dtype=np.intp)
    indptr[1:] = np.cumsum([len(j) for j in nbrs])
    indices = np.concatenate(nbrs).astype(np.intp) if nbrs else np.zeros(0, dtype=np.intp)
    weights = np.array([A[i, j] for i, js in zip(rows, nbrs) for j in js], dtype=float)
    return NeighbourTerms(indptr, indices, weights)


def neighbour_sums(A: np.ndarray, W: np.ndarray, rows=None, terms=None) -> np.ndarray:
    """The message each vehicle receives: sum_j a_ij W_j for W of shape (n, ...).

    Summed over the neighbours j in increasing order, one term at a time, so the result does not
    depend on how the vehicles are spread over processes (a BLAS product may sum in another
    order for another matrix shape). ``rows`` restricts the result to those vehicles; ``terms``
    (from :func:`neighbour_terms`) saves resolving the graph again.
    """
    terms = neighbour_terms(A, rows) if terms is None else terms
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


def check_assumption1(A: np.ndarray) -> np.ndarray:
    """Check Assumption 1: A is square, non-negative, symmetric (undirected), without
    self-loops, and the graph is connected (L has exactly one zero eigenvalue).
    Returns A as a float array; raises :class:`GraphError` otherwise."""
    A = np.asarray(A, dtype=float)
    if A.ndim != 2 or A.shape[0] != A.shape[1]:
        raise GraphError(f"adjacency must be square (got shape {A.shape})")
    n = A.shape[0]
    if not np.all(np.isfinite(A)) or np.any(A < 0):
        raise GraphError("adjacency entries must be finite and >= 0")
    if np.any(np.diag(A) != 0):
        i = int(np.flatnonzero(np.diag(A))[0])
        raise GraphError(f"vehicle {i + 1} has a self-loop (a_ii != 0)")
    if not np.array_equal(A, A.T):
        i, j = np.argwhere(A != A.T)[0]
        raise GraphError(f"graph is directed: a_{i + 1}{j + 1} = {A[i, j]:g} but a_{j + 1}{i + 1} = {A[j, i]:g}")
    # connectivity by breadth-first search (exact, no eigenvalue tolerance)
    seen = {0}
    frontier = [0]
    while frontier:
        k = frontier.pop()
        for j in np.flatnonzero(A[k]):
            if int(j) not in seen:
                seen.add(int(j))
                frontier.append(int(j))
    if len(seen) != n:
        missing = sorted(set(range(n)) - seen)
        raise GraphError(
            f"graph is not connected: vehicle(s) {', '.join(str(m + 1) for m in missing)} "
            f"cannot be reached from vehicle 1"
        )
    return A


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
