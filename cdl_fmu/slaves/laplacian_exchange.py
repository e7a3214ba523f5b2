"""LaplacianExchange FMU: the graph's message exchange as an ordinary component.

An independent master (libcosim, a Modelica tool) has no notion of our graph, so an
exported fleet carries it as this FMU, built for a fleet size n: inputs the weights
``W_<i>[k,j]`` of every controller, outputs ``neighbour_sum_<i>[k,j] = sum_j a_ij W_j``,
parameters the adjacency ``a[i,j]``. Plain connections then wire it to the controllers.
"""
import numpy as np

from cdl_fmu.core.graph import graph_from_adjacency, neighbour_sums
from cdl_fmu.slaves.base import TableSlave as Fmi2Slave
from cdl_fmu.slaves.base import Var
from cdl_fmu.slaves.cdl_controller import N

COLS = ("v", "omega")
UNITS = ("N", "N.m")


def exchange_variables(n: int) -> tuple:
    ins, outs, params = [], [], []
    for i in range(1, n + 1):
        for k in range(1, N + 1):
            for j in (1, 2):
                ins.append(Var(f"W_{i}[{k},{j}]", "input", f"W_hat of controller {i}, neuron {k}, {COLS[j - 1]} column",
                               UNITS[j - 1]))
    for i in range(1, n + 1):
        for k in range(1, N + 1):
            for j in (1, 2):
                deps = tuple(f"W_{m}[{k},{j}]" for m in range(1, n + 1))
                outs.append(Var(f"neighbour_sum_{i}[{k},{j}]", "output",
                                f"sum_m a_{i}m W_m for controller {i}, neuron {k}, {COLS[j - 1]} column",
                                UNITS[j - 1], depends=deps))
    for i in range(1, n + 1):
        for m in range(1, n + 1):
            params.append(Var(f"a[{i},{m}]", "parameter", f"Adjacency a_{i}{m} of the communication graph", "1", 0.0))
    return tuple(ins + outs + params)


class LaplacianExchange(Fmi2Slave):
    """Base of the per-fleet-size exchange FMUs (subclassed with VARIABLES for n vehicles)."""

    description = "Laplacian message exchange of the CDL weight law: neighbour_sum_i = sum_j a_ij W_j"
    n = 0

    def _initialize(self):
        n = self.n
        A = self._values[self.block("a[1,1]", n * n)].reshape(n, n).copy()
        if not (np.isfinite(A).all() and (A >= 0).all() and np.array_equal(A, A.T) and not np.diag(A).any()):
            raise ValueError("a[i,j] must be a finite, non-negative, symmetric adjacency without self-loops")
        self.graph = graph_from_adjacency(A)
        self.terms = self.graph.terms()
        self._in = self.block("W_1[1,1]", n * 2 * N)
        self._out = self.block("neighbour_sum_1[1,1]", n * 2 * N)

    def _refresh(self):
        W = self._values[self._in].reshape(self.n, 2 * N)
        self._values[self._out] = neighbour_sums(self.graph, W, terms=self.terms).ravel()

    def _step(self, t, h):
        pass  # no state: every output is a direct function of the inputs
