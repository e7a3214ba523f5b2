"""Monolithic reference simulator: the whole fleet's closed loop as one ODE.

The state of vehicle i stacks the plant [x, y, theta, v, omega], the observer
[theta_hat, omega_hat, p_x_hat, v_hat] and the weights W_hat_i (N x 2), and the
whole fleet is integrated by classical RK4 with the torque law evaluated continuously
inside the right-hand side (no sample-and-hold, no communication delay). It is the
ground truth against which the co-simulation is checked; its arithmetic
(:mod:`cdl_fmu.core.closed_loop`, compiled) is built from the very kernels the FMU
slaves step. This module only sets the phase up and drives it: between two recorded
samples the compiled loop runs on its own, accumulating the W_bar window and the metrics.
"""
from __future__ import annotations

from typing import Callable, Optional

import numpy as np

from .core.closed_loop import ROW_WIDTH, SIGNALS_AT, FleetArrays, fleet_advance, fleet_sample, state_views
from .core.evaluation import PhaseEvaluator, SeriesBuffer, sample_steps
from .core.fleet import FleetSetup
from .core.learning import WBarAccumulator
from .core.observer import observer_init
from .core.params import ControllerRecord, as_array
from .core.rbf import centres
from .results import PhaseResult, series_columns

__all__ = ["PhaseResult", "series_columns", "simulate_phase", "fleet_arrays"]  # the first two from cdl_fmu.results

_BETA = ControllerRecord._fields.index("beta")


def fleet_arrays(fleet: FleetSetup, references, beta: Optional[float] = None) -> FleetArrays:
    """The fleet's parameters as the compiled closed loop takes them (one row per vehicle and group);
    ``beta`` overrides every vehicle's consensus gain."""
    def rows(group):
        return np.ascontiguousarray([as_array(getattr(v, group)) for v in fleet.vehicles], dtype=float)

    ctrl = rows("controller")
    if beta is not None:
        ctrl[:, _BETA] = beta
    g = fleet.graph
    mu = centres(fleet.lattice)
    return FleetArrays(rows("plant"), rows("friction"), rows("known"), rows("observer"), ctrl,
                       np.ascontiguousarray([as_array(r) for r in references], dtype=float),
                       np.ascontiguousarray(g.indptr, dtype=np.int64), np.ascontiguousarray(g.indices, dtype=np.int64),
                       np.ascontiguousarray(g.weights, dtype=float), g.degree(),
                       np.ascontiguousarray(mu), np.ascontiguousarray(mu[:, 0]), np.ascontiguousarray(mu[:, 1]),
                       float(fleet.lattice.sigma))


def _initial_state(fleet: FleetSetup, N: int, W0) -> tuple:
    """The fleet state z at t = 0 (plants at their initial state, observers by `observer_init`, weights W0)
    and the constant weights of the experience phase (W0, default zeros)."""
    n = fleet.n
    z = np.zeros(n * (9 + 2 * N))
    xp, xo, W = state_views(z, n, N)
    xp[:] = [v.initial.as_array() for v in fleet.vehicles]
    xo[:] = observer_init(xp[:, :3])
    W_const = np.zeros((n, N, 2)) if W0 is None else np.array(W0, dtype=float).reshape(n, N, 2)
    W[:] = W_const
    return z, W_const


#: the rows a phase holds before it hands them to its sink
_SINK_ROWS = 256


def simulate_phase(
    fleet: FleetSetup,
    duration: float,
    references,
    *,
    learning: bool,
    W0: Optional[np.ndarray] = None,
    beta: Optional[float] = None,
    record_interval: float = 0.02,
    progress: Optional[Callable[[float], None]] = None,
    stop: Optional[Callable[[float], None]] = None,
    sink=None,
) -> PhaseResult:
    """Integrate one phase of the whole fleet.

    Parameters
    ----------
    fleet : FleetSetup
        Vehicles, graph, lattice and step.
    duration : float
        Phase length [s]; a multiple of ``fleet.step``.
    references : sequence of EllipseParams
        The reference each vehicle follows in this phase.
    learning : bool
        True: weights adapt by `weight_updating_law`; False: constant weights ``W0``
        (`input_exp`).
    W0 : array (n, N, 2), optional
        Initial (learning) or constant (experience) weights; default zeros.
    beta : float, optional
        Override of the consensus gain of every vehicle (0 gives non-cooperative learning).
    progress : callable, optional
        Called with the time at every recorded sample.
    stop : callable, optional
        Called with the time before each recording interval; an exception it raises ends the phase
        there (the result is then marked incomplete and carries the exception).
    sink : object with ``extend(t, rows)``, optional
        Gets the recorded rows (times, vehicles, columns) a few hundred at a time as they are made (a file writer),
        instead of their being kept in the result's series: the memory held does not grow with the phase.
    """
    n, h, N = fleet.n, fleet.step, fleet.lattice.N
    K = fleet.steps(duration)
    P = fleet_arrays(fleet, references, beta)
    z, W_const = _initial_state(fleet, N, W0)
    every, rows = sample_steps(K, h, record_interval)
    buf = SeriesBuffer(series_columns(n), rows if sink is None else min(rows, _SINK_ROWS))
    evaluator = PhaseEvaluator(n, duration)
    wbar = WBarAccumulator((n, N, 2), duration - fleet.window, duration)
    row = np.empty((n, ROW_WIDTH))

    def flush():
        if buf.rows:
            sink.extend(buf.time[:buf.rows], buf.data[:buf.rows].reshape(buf.rows, n, ROW_WIDTH))
            buf.rows = 0

    def record(t):
        fleet_sample(t, z, P, W_const, learning, row)
        if sink is not None and buf.rows == len(buf.time):
            flush()
        buf.append(t, row.ravel())
        return row[:, SIGNALS_AT:].T

    evaluator.add(0.0, record(0.0))
    complete, reason, aborted, k = True, "", None, 0
    while k < K:
        if stop is not None:
            try:
                stop(k * h)
            except Exception as exc:
                complete, reason, aborted = False, str(exc), exc
                break
        k1 = min(K, (k // every + 1) * every)
        done, covered, added = fleet_advance(z, k, k1, h, P, W_const, learning, wbar.integral, wbar.t_a, wbar.t_b,
                                             evaluator.sumsq, evaluator.t_from)
        wbar.covered += covered
        evaluator.count += added
        finite, k = k + done == k1, k + done
        if not finite:
            complete, reason = False, f"monolithic state is not finite at t={(k + 1) * h:g} s"
            break
        record(k * h)
        if progress is not None:
            progress(k * h)
    W_final = state_views(z, n, N)[2] if learning else W_const
    if sink is not None:
        flush()
    return PhaseResult(
        series=buf.as_dict() if sink is None else {"time": np.zeros(0)},
        W_final=W_final.copy(),
        W_bar=wbar.mean if learning else None,
        metrics=evaluator.result(),
        steps=k,
        complete=complete,
        reason=reason,
        aborted=aborted,
    )
