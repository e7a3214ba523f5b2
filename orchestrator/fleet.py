"""A phase of the fleet by co-simulation: instances, parameters, connections, exchange, loop.

Instance names are ``plant_<i>``, ``observer_<i>``, ``controller_<i>``, ``reference_<i>`` (1-based).
"""
from __future__ import annotations

from typing import Callable, Dict, List, Optional, Sequence

import numpy as np

from cdl_fmu.core.evaluation import PhaseEvaluator, evaluation_rows, evaluation_signals
from cdl_fmu.core.kernels import body_errors, body_errors_rows
from cdl_fmu.core.rbf import centres
from cdl_fmu.core.reference import SIGNALS
from cdl_fmu.results import PhaseResult, series_columns
from cdl_fmu.slaves.interface import CONTROLLER as CONTROLLER_VARS
from cdl_fmu.slaves.interface import OBSERVER as OBSERVER_VARS
from cdl_fmu.slaves.interface import PLANT as PLANT_VARS
from cdl_fmu.slaves.interface import SENSOR_INTEGERS, N, set_by_master

from .fmi_master.execution import Execution
from .fmi_master.loader import FmuModel
from .fmi_master.master import Connection, Exchange, RunAborted
from .fmi_master.observers import ProgressReport, Recorder, StopCheck, observers
from .fmi_master.structure import Component, SystemStructure
from .scenario import ResolvedScenario

__all__ = ["run_cosim_phase", "W_NAMES", "NSUM_NAMES", "WBAR_NAMES", "fleet_connections"]

W_NAMES = [f"W_hat[{i},{j}]" for i in range(1, N + 1) for j in (1, 2)]
WBAR_NAMES = [f"W_bar[{i},{j}]" for i in range(1, N + 1) for j in (1, 2)]
NSUM_NAMES = [f"neighbour_sum[{i},{j}]" for i in range(1, N + 1) for j in (1, 2)]
WL_NAMES = [f"W_learned[{i},{j}]" for i in range(1, N + 1) for j in (1, 2)]
POSE = ("x", "y", "theta")



# the fleet's evaluation: an observer of the run (orchestrator.fmi_master.observers), the application's
class FleetEvaluation(Recorder):
    """The fleet's evaluation over a phase of ``duration``: per vehicle, the derived signals of
    :func:`~cdl_fmu.core.evaluation.evaluation_signals`, accumulated into the metrics in the metric window
    and appended to each recorded row after the vehicle's FMU outputs.

    ``slots(name)`` gives the bus slot of ``"<instance>_{}.<variable>"`` for each vehicle; ``recorded`` are
    the FMU columns, vehicle by vehicle; ``columns`` all columns (FMU ones, then derived, per vehicle). With a
    ``sensor`` between plant and controller, tracking errors come from the true pose, not the controller's.
    """

    _SIGNALS = {"x_e": "controller_{}.x_e", "y_e": "controller_{}.y_e", "v": "plant_{}.v", "omega": "plant_{}.omega",
                "v_hat": "observer_{}.v_hat", "omega_hat": "observer_{}.omega_hat", "H_v": "plant_{}.H_v",
                "H_omega": "plant_{}.H_omega", "x": "plant_{}.x", "y": "plant_{}.y", "theta": "plant_{}.theta",
                "x_r": "reference_{}.x_r", "y_r": "reference_{}.y_r", "theta_r": "reference_{}.theta_r"}

    def __init__(self, bus: np.ndarray, slots: Callable[[str], np.ndarray], weights: np.ndarray,
                 recorded: np.ndarray, columns: Sequence[str], steps: int, h: float, interval: float,
                 duration: float, mu: np.ndarray, sigma: float, sensor: bool):
        super().__init__(bus, recorded, columns, steps, h, interval)
        self.n = len(weights)
        self.ix = {k: slots(f) for k, f in self._SIGNALS.items()}
        self.weights = weights  # (n, 2N) slots of W_hat
        self.rec = recorded.reshape(self.n, -1)
        self.mu, self.sigma, self.sensor = mu, sigma, sensor
        self.evaluator = PhaseEvaluator(self.n, duration)
        self.t_from = self.evaluator.t_from
        self.row = np.empty(len(columns))
        self.row_v = self.row.reshape(self.n, -1)  # the row, vehicle by vehicle (a view)
        self.x_e, self.y_e = np.empty(self.n), np.empty(self.n)

    def W(self) -> np.ndarray:
        """The weights W_hat of every vehicle now, (n, N, 2)."""
        return self.bus[self.weights].reshape(self.n, -1, 2)

    def _tracking_errors(self):
        """(x_e, y_e) from the true pose: the controller's own, unless a sensor is between them."""
        bus, ix = self.bus, self.ix
        if not self.sensor:
            return bus[ix["x_e"]], bus[ix["y_e"]]
        body_errors(bus[ix["x"]], bus[ix["y"]], bus[ix["theta"]], bus[ix["x_r"]], bus[ix["y_r"]], bus[ix["theta_r"]],
                    self.x_e, self.y_e)
        return self.x_e, self.y_e

    def observe(self, k: int, t: float) -> None:
        record = k % self.every == 0 or k == self.steps
        if not record and t < self.t_from:
            return  # the signals are needed only at samples and in the metric window
        bus, ix = self.bus, self.ix
        x_e, y_e = self._tracking_errors()
        sig = evaluation_signals(x_e, y_e, bus[ix["v"]], bus[ix["omega"]], bus[ix["v_hat"]], bus[ix["omega_hat"]],
                                 bus[ix["H_v"]], bus[ix["H_omega"]], self.W(), self.mu, self.sigma)
        self.evaluator.add(t, sig)
        if record:
            width = self.rec.shape[1]
            self.row_v[:, :width] = bus[self.rec]
            self.row_v[:, width:] = sig.T
            self.buffer.append(t, self.row)

    def watch(self) -> np.ndarray:
        return np.concatenate([self.rec.ravel(), self.weights.ravel()] + [v for v in self.ix.values()])

    def wants(self, ks: np.ndarray) -> np.ndarray:
        return Recorder.wants(self, ks) | (ks * self.h >= self.t_from)

    def observe_block(self, block) -> None:
        """:meth:`observe` at every point of the block it wants: the signals of those points in one compiled
        call, the metrics accumulated in order, the recorded rows appended at once."""
        want = self.wants(block.ks)
        if not want.any():
            return
        ks = block.ks[want]

        def val(name):
            return block.values(self.ix[name], want)

        if self.sensor:
            x_e, y_e = np.empty((len(ks), self.n)), np.empty((len(ks), self.n))
            body_errors_rows(val("x"), val("y"), val("theta"), val("x_r"), val("y_r"), val("theta_r"), x_e, y_e)
        else:
            x_e, y_e = val("x_e"), val("y_e")
        W = block.values(self.weights, want).reshape(len(ks), self.n, -1, 2)
        sig = evaluation_rows(x_e, y_e, val("v"), val("omega"), val("v_hat"), val("omega_hat"), val("H_v"),
                              val("H_omega"), W, self.mu, self.sigma)
        t = block.times(ks)
        self.evaluator.add_rows(t, sig)
        record = Recorder.wants(self, ks)
        if record.any():
            width = self.rec.shape[1]
            rows = np.empty((int(record.sum()), self.n, width + sig.shape[1]))
            rows[:, :, :width] = block.values(self.rec, want)[record]
            rows[:, :, width:] = sig[record].transpose(0, 2, 1)
            self.buffer.extend(t[record], rows.reshape(len(rows), -1))

    def metrics(self) -> dict:
        return self.evaluator.result()


def fleet_connections(n: int, vehicles: Optional[List[int]] = None, sensor: bool = False) -> List[Connection]:
    """The closed loop of every vehicle (0-based ``vehicles``, default all), declared once:
    plant pose -> observer, controller (through the sensor when there is one: plant pose -> sensor,
    measured pose -> observer, controller); observer estimates -> controller;
    reference signals -> controller; controller torques -> plant."""
    con = []
    for i in ((v + 1 for v in vehicles) if vehicles is not None else range(1, n + 1)):
        p, o, c, r = f"plant_{i}", f"observer_{i}", f"controller_{i}", f"reference_{i}"
        for v in POSE:
            if sensor:
                con.append(Connection(f"{p}.{v}", f"sensor_{i}.{v}"))
                con.append(Connection(f"sensor_{i}.{v}_meas", f"{o}.{v}"))
                con.append(Connection(f"sensor_{i}.{v}_meas", f"{c}.{v}"))
            else:
                con.append(Connection(f"{p}.{v}", f"{o}.{v}"))
                con.append(Connection(f"{p}.{v}", f"{c}.{v}"))
        for v in ("v_hat", "omega_hat"):
            con.append(Connection(f"{o}.{v}", f"{c}.{v}"))
        for v in SIGNALS:
            con.append(Connection(f"{r}.{v}", f"{c}.{v}"))
        for v in ("tau_right", "tau_left"):
            con.append(Connection(f"{c}.{v}", f"{p}.{v}"))
    return con


def phase_structure(rs: ResolvedScenario, duration: float, *, learning: bool, references: List[Dict[str, float]],
                    W_learned: Optional[np.ndarray] = None, beta: Optional[float] = None) -> SystemStructure:
    """The system of one phase of the fleet: every component
    with the values the master sets (the scenario's parameters, the controller's degree, W_bar window, mode and,
    in experience, its learned weights; the observer's and sensor's initial pose), the closed loops and the
    Laplacian exchange (vertex i: ``controller_<i+1>``). Models are named by role: ``plant``, ``observer``,
    ``controller``, ``reference``, ``sensor``. The run records every FMU column of
    :func:`~cdl_fmu.results.series_columns` and observes the weights W_hat."""
    fleet = rs.fleet
    A = fleet.adjacency
    sensor = rs.sensor is not None
    comps: List[Component] = []
    for i in range(fleet.n):
        k = i + 1
        p = rs.plant[i]
        # the observer (and the sensor) start from the first measurement: the plant's initial pose
        pose = {"x": p["x0"], "y": p["y0"], "theta": p["theta0"]} if any(p[q] != 0.0 for q in
                                                                          ("x0", "y0", "theta0")) else {}
        c = dict(rs.controller[i])
        if beta is not None:
            c["beta"] = beta
        c["degree"] = float(A[i].sum())
        if learning:
            c["wbar_start"], c["wbar_end"] = duration - fleet.window, duration
        else:
            c["wbar_start"], c["wbar_end"] = 0.0, max(duration, fleet.step)
            W = np.zeros(2 * N) if W_learned is None else np.asarray(W_learned[i], dtype=float).ravel()
            c.update(dict(zip(WL_NAMES, W.tolist())))
        comps += [Component(f"plant_{k}", "plant", set_by_master(PLANT_VARS, p)),
                  Component(f"observer_{k}", "observer", {**set_by_master(OBSERVER_VARS, rs.observer[i]), **pose}),
                  Component(f"controller_{k}", "controller", set_by_master(CONTROLLER_VARS, c),
                            strings={"mode": "learning" if learning else "experience"}),
                  Component(f"reference_{k}", "reference", dict(references[i]))]
        if sensor:
            st = rs.sensor[i]
            comps.append(Component(f"sensor_{k}", "sensor", {**{q: float(v) for q, v in st.items()
                                                                 if q not in SENSOR_INTEGERS}, **pose},
                                   integers={q: int(st[q]) for q in SENSOR_INTEGERS}))
    fmu_cols = [c for c in series_columns(fleet.n, sensor=sensor) if not c.startswith("vehicle_")]  # the rest
    return SystemStructure(comps, fleet_connections(fleet.n, sensor=sensor),                     # are derived
                           [Exchange([f"controller_{i + 1}" for i in range(fleet.n)], W_NAMES, NSUM_NAMES, A)],
                           recorded=fmu_cols,
                           observed=[f"controller_{i + 1}.{v}" for i in range(fleet.n) for v in W_NAMES])


def run_cosim_phase(
    rs: ResolvedScenario,
    models: Dict[str, FmuModel],
    duration: float,
    *,
    learning: bool,
    references: List[Dict[str, float]],
    W_learned: Optional[np.ndarray] = None,
    beta: Optional[float] = None,
    algorithm: Optional[str] = None,
    progress: Optional[Callable[[float], None]] = None,
    stop: Optional[Callable[[float], None]] = None,
    local: Optional[List[int]] = None,
    remote=None,
    loop: Optional[str] = None,
) -> PhaseResult:
    """Run one phase of the fleet with the FMUs ``models`` (by role), through one :class:`Execution`
    watched by a :class:`FleetEvaluation` (and a stop check and progress report).

    ``local`` (0-based vehicle indices, default all) and ``remote`` (the weights exchange with the other
    processes, :class:`orchestrator.fmi_master.distributed.Distribution`) run only part of the fleet in this process,
    the rest elsewhere; the result then covers ``local``. A phase that stops early (an FMU error, a non-finite
    value, a stop request) returns what it recorded, marked incomplete, with the RunAborted as ``aborted``.
    """
    fleet, h, sim = rs.fleet, rs.fleet.step, rs.model.simulation
    local = list(range(fleet.n)) if local is None else list(local)
    K = fleet.steps(duration)
    structure = phase_structure(rs, duration, learning=learning, references=references, W_learned=W_learned,
                                beta=beta)
    if remote is not None or len(local) < fleet.n:
        structure = structure.partition(local, remote)
    with Execution(structure, models, rs.model.fmus.interface_type) as ex:
        algo = ex.algorithm(algorithm or sim.stepping)
        slot = ex.wiring.slot

        def slots(fmt):
            return np.array([slot[fmt.format(i + 1)] for i in local], dtype=np.intp)

        evaluation = FleetEvaluation(
            ex.bus, slots, np.array([[slot[f"controller_{i + 1}.{v}"] for v in W_NAMES] for i in local], dtype=np.intp),
            ex.wiring.recorded_idx, series_columns(fleet.n, local, sensor=rs.sensor is not None), K, h,
            sim.output_interval, duration, centres(fleet.lattice), fleet.lattice.sigma, rs.sensor is not None)
        complete, reason, aborted = True, "", None
        try:
            k_done = ex.run(algo, K, h, observers(evaluation, stop and StopCheck(stop, K),
                                                  progress and ProgressReport(progress)),
                            loop=loop or sim.loop)
        except RunAborted as exc:
            complete, reason, aborted = False, str(exc), exc
            k_done = int(round(exc.time / h))
        W_bar = None
        if learning and complete:
            W_bar = np.array([ex.values(f"controller_{i + 1}", WBAR_NAMES) for i in local]).reshape(len(local), N, 2)
        return PhaseResult(series=evaluation.series(), W_final=evaluation.W().copy(), W_bar=W_bar,
                           metrics=evaluation.metrics(), steps=k_done, complete=complete, reason=reason,
                           aborted=aborted)
