"""Monolithic reference simulator: the whole fleet's closed loop as one ODE.

The state of vehicle i stacks the plant [x, y, theta, v, omega], the observer
[theta_hat, omega_hat, p_x_hat, v_hat] and the weights W_hat_i (N x 2), and the
whole fleet is integrated by :func:`~cdl_fmu.core.integrators.rk4_step` with the
torque law evaluated continuously inside the right-hand side (no sample-and-hold,
no communication delay). It is the ground truth against which the co-simulation
is checked; it uses exactly the core functions that the FMU slaves use.
"""
from __future__ import annotations

from typing import Callable, Optional

import numpy as np

from .core.control import input_actual
from .core.evaluation import PhaseEvaluator, SeriesBuffer, evaluation_signals
from .core.fleet import FleetSetup, stack_params
from .core.integrators import rk4_step
from .core.learning import WBarAccumulator, weight_updating_law
from .core.metrics import weight_norm1
from .core.observer import observer_init, observer_rhs, saturate_estimates
from .core.rbf import centres
from .core.reference import ellipse_signals_arrays
from .core.unicycle import H_true, body_to_wheel, unicycle_rhs, wheel_to_body
from .results import PhaseResult, series_columns

__all__ = ["PhaseResult", "series_columns", "simulate_phase"]  # the first two from cdl_fmu.results

def _row(n, plant, H, obs, est, ref, taus, out, nn_norm, sig) -> np.ndarray:
    """Assemble one recorded row in series_columns order."""
    per = []
    for i in range(n):
        per.append(np.concatenate([
            plant[i], [H[0][i], H[1][i]],
            [est[0][i], est[1][i], obs[i, 0], obs[i, 2]],
            [r[i] for r in ref],
            [taus[0][i], taus[1][i], out.x_e[i], out.y_e[i], out.th_e[i], out.nn[i, 0], out.nn[i, 1],
             nn_norm[i, 0], nn_norm[i, 1]],
            sig[:, i],
        ]))
    return np.concatenate(per)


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
    stop : callable, optional
        Called with the time once per step; an exception it raises ends the phase there
        (the result is then marked incomplete and carries the exception).
    """
    n, h = fleet.n, fleet.step
    K = fleet.steps(duration)
    veh = stack_params([v.plant for v in fleet.vehicles])
    fric = stack_params([v.friction for v in fleet.vehicles])
    known = stack_params([v.known for v in fleet.vehicles])
    obsp = stack_params([v.observer for v in fleet.vehicles])
    cp = stack_params([v.controller for v in fleet.vehicles])
    if beta is not None:
        cp = cp.__class__(**{**cp.__dict__, "beta": beta})
    lat = fleet.lattice
    mu, sigma, N = centres(lat), lat.sigma, lat.N
    A = np.asarray(fleet.adjacency, dtype=float)
    degree = A.sum(axis=1)
    ra = [np.array([getattr(r, k) for r in references]) for k in ("c_x", "c_y", "a_x", "a_y", "phase", "rate")]

    plant0 = np.array([v.initial.as_array() for v in fleet.vehicles])
    X = np.zeros((n, 9 + 2 * N))
    X[:, :5] = plant0
    X[:, 5:9] = observer_init(plant0[:, :3])
    W_const = np.zeros((n, N, 2)) if W0 is None else np.array(W0, dtype=float).reshape(n, N, 2)
    X[:, 9:] = W_const.reshape(n, 2 * N)

    def weights(Xs):
        return Xs[:, 9:].reshape(n, N, 2) if learning else W_const

    def evaluate(t, Xs):
        ref = ellipse_signals_arrays(t, *ra)
        est = saturate_estimates(Xs[:, 5:9], obsp)
        W = weights(Xs)
        out = input_actual(Xs[:, :3], est[0], est[1], ref, W, known, cp, mu, sigma)
        taus = body_to_wheel(out.tau_bar[:, 0], out.tau_bar[:, 1], known)
        return ref, est, W, out, taus

    def rhs(t, Xs):
        _, _, W, out, taus = evaluate(t, Xs)
        tau_bar = np.stack(wheel_to_body(taus[0], taus[1], veh), axis=-1)
        dX = np.empty_like(Xs)
        dX[:, :5] = unicycle_rhs(Xs[:, :5], tau_bar, veh, fric)
        dX[:, 5:9] = observer_rhs(Xs[:, 5:9], Xs[:, :3], obsp)
        if learning:
            nsum = np.einsum("ij,jkl->ikl", A, W)
            dX[:, 9:] = weight_updating_law(W, out.S, out.u_tilde, nsum, degree, cp).reshape(n, 2 * N)
        else:
            dX[:, 9:] = 0.0
        return dX

    every = max(1, int(round(record_interval / h)))
    buf = SeriesBuffer(series_columns(n), K // every + 2)
    evaluator = PhaseEvaluator(n, duration)
    wbar = WBarAccumulator((n, N, 2), duration - fleet.window, duration) if learning else None

    t_metrics = evaluator.t_start - 1e-9

    def observe(k, t, Xs):
        record = k % every == 0 or k == K
        if not record and t < t_metrics:
            return  # the signals are needed only at samples and in the metric window
        ref, est, W, out, taus = evaluate(t, Xs)
        H = H_true(Xs[:, 3], Xs[:, 4], veh, fric)
        sig = evaluation_signals(out.x_e, out.y_e, Xs[:, 3], Xs[:, 4], est[0], est[1], H[0], H[1], W, mu, sigma)
        evaluator.add(t, sig)
        if record:
            buf.append(t, _row(n, Xs[:, :5], H, Xs[:, 5:9], est, ref, taus, out, weight_norm1(W), sig))

    W_prev = weights(X).copy()
    observe(0, 0.0, X)
    complete, reason, k_done, aborted = True, "", 0, None
    for k in range(K):
        t = k * h
        if stop is not None:
            try:
                stop(t)
            except Exception as exc:
                complete, reason, aborted = False, str(exc), exc
                break
        X = rk4_step(rhs, t, X, h)
        t1 = (k + 1) * h
        if not np.all(np.isfinite(X)):
            complete, reason = False, f"monolithic state is not finite at t={t1:g} s"
            break
        if wbar is not None:
            W_now = weights(X)
            wbar.update(t, W_prev, t1, W_now)
            W_prev = W_now.copy()
        observe(k + 1, t1, X)
        k_done = k + 1
        if progress is not None:
            progress(t1)
    return PhaseResult(
        series=buf.as_dict(),
        W_final=weights(X).copy(),
        W_bar=None if wbar is None else wbar.mean,
        metrics=evaluator.result(),
        steps=k_done,
        complete=complete,
        reason=reason,
        aborted=aborted,
    )

