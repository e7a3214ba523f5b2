"""The interface of each FMU: its variables, with causality, unit, description, default and the
inputs each output depends on. Pure data: no pythonfmu, no NumPy, so a master, a scenario checker or
the documentation can import it without the slave layer.

The slave scripts declare ``VARIABLES`` from here; the modelDescription, ``docs/variables.md``'s tables
and the master's interface checks are all derived from these tuples.
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Optional, Sequence

__all__ = ["Var", "States", "me_states", "array_vars", "solver_step", "set_by_master", "changed_optional", "UNITS",
           "BASE_UNITS", "DEFAULT_STEP", "PLANT", "OBSERVER", "CONTROLLER", "REFERENCE", "SENSOR", "BY_ROLE", "N_V",
           "N_OMEGA", "N", "MODES"]


#: the communication step the closed loop was tuned for [s] (every FMU's DefaultExperiment stepSize)
DEFAULT_STEP = 0.001

#: the exponent attributes of FMI 2.0's ``BaseUnit``, in its order
BASE_UNITS = ("kg", "m", "s", "A", "K", "mol", "cd", "rad")

#: every unit an FMU declares -> its exponents in SI base units (plus rad, as FMI counts it); a unit
#: used by a variable but missing here is an error when the modelDescription is written
UNITS = {
    "1": {},
    "m": {"m": 1},
    "rad": {"rad": 1},
    "s": {"s": 1},
    "kg": {"kg": 1},
    "N": {"kg": 1, "m": 1, "s": -2},
    "N.m": {"kg": 1, "m": 2, "s": -2},
    "kg.m2": {"kg": 1, "m": 2},
    "kg/s": {"kg": 1, "s": -1},
    "m/s": {"m": 1, "s": -1},
    "m/s2": {"m": 1, "s": -2},
    "rad/s": {"rad": 1, "s": -1},
    "rad/s2": {"rad": 1, "s": -2},
    "N/s": {"kg": 1, "m": 1, "s": -3},
    "N.m/s": {"kg": 1, "m": 2, "s": -3},
    "1/m": {"m": -1},
    "1/m2": {"m": -2},
    "1/s": {"s": -1},
}


@dataclass(frozen=True)
class Var:
    """One FMU variable.

    causality : "parameter", "input" or "output".
    depends : for outputs, the names of the inputs it depends on directly
        (empty: no direct feedthrough, a function of the state only).
    """

    name: str
    causality: str
    description: str
    unit: str = ""
    start: object = 0.0
    type: str = "Real"
    depends: tuple = ()
    variability: Optional[str] = None  # default: fixed for parameters, continuous otherwise
    record: bool = True  # an output the runs record in their series (not the weight matrices)
    #: a parameter a stand-in FMU of the same interface may lack: the master sets it only when a scenario gives it
    #: another value than its start (:func:`set_by_master`)
    optional: bool = False

    @property
    def fmi_variability(self) -> str:
        if self.variability is not None:
            return self.variability
        if self.causality == "parameter":
            return "fixed"
        return "continuous" if self.type == "Real" else "discrete"


def solver_step() -> "Var":
    """The fixed internal step of an FMU that integrates: a host's communication step is split into equal
    substeps no longer than it, with the inputs held."""
    return Var("solver_step", "parameter", "Fixed internal integration step: a communication step is split into "
               "equal substeps no longer than this, inputs held", "s", DEFAULT_STEP, optional=True)


def array_vars(prefix: str, rows: int, cols: int, causality: str, description: str,
               units: Sequence[str], col_names: Sequence[str], depends=()) -> list:
    """Variables ``prefix[i,j]`` (1-based, i = neuron, j = column) for a rows x cols matrix."""
    out = []
    for i in range(1, rows + 1):
        for j in range(1, cols + 1):
            out.append(Var(f"{prefix}[{i},{j}]", causality,
                           f"{description}, neuron {i}, {col_names[j - 1]} column",
                           units[j - 1], 0.0, depends=tuple(depends), record=False))
    return out


PLANT = (
    Var("tau_right", "input", "Torque on the right wheel", "N.m"),
    Var("tau_left", "input", "Torque on the left wheel", "N.m"),
    Var("x", "output", "Measured position x of the axle centre", "m"),
    Var("y", "output", "Measured position y of the axle centre", "m"),
    Var("theta", "output", "Measured heading (unwrapped, continuous)", "rad"),
    Var("v", "output", "True linear velocity (evaluation only; not measured)", "m/s"),
    Var("omega", "output", "True angular velocity (evaluation only; not measured)", "rad/s"),
    Var("H_v", "output", "True unknown dynamics H = Cbar u + Fbar, v component (evaluation only)", "N"),
    Var("H_omega", "output", "True unknown dynamics H = Cbar u + Fbar, omega component (evaluation only)", "N.m"),
    Var("m", "parameter", "Vehicle mass", "kg", 2.0),
    Var("I", "parameter", "Moment of inertia about the centre of mass", "kg.m2", 0.2),
    Var("d", "parameter", "Distance from the axle centre to the centre of mass", "m", 0.05),
    Var("R", "parameter", "Half the distance between the driving wheels", "m", 0.15),
    Var("r", "parameter", "Wheel radius", "m", 0.05),
    Var("c_v1", "parameter", "Friction: linear coefficient of c_v1 m v", "1/s", 0.1),
    Var("c_v2", "parameter", "Friction: quadratic coefficient of c_v2 m v^2", "1/m", 0.05),
    Var("c_w1", "parameter", "Friction: linear coefficient of c_w1 I omega", "1/s", 0.2),
    Var("c_w2", "parameter", "Friction: quadratic coefficient of c_w2 I omega^2", "1", 0.1),
    Var("x0", "parameter", "Initial position x", "m", 0.0),
    Var("y0", "parameter", "Initial position y", "m", 0.0),
    Var("theta0", "parameter", "Initial heading", "rad", 0.0),
    Var("v0", "parameter", "Initial linear velocity", "m/s", 0.0),
    Var("omega0", "parameter", "Initial angular velocity", "rad/s", 0.0),
    solver_step(),
)


OBSERVER = (
    Var("x", "input", "Measured position x", "m"),
    Var("y", "input", "Measured position y", "m"),
    Var("theta", "input", "Measured heading (wrapped or unwrapped)", "rad"),
    Var("v_hat", "output", "Estimated linear velocity, saturated to +-v_max", "m/s"),
    Var("omega_hat", "output", "Estimated angular velocity, saturated to +-omega_max", "rad/s"),
    Var("theta_hat", "output", "Estimated heading", "rad"),
    Var("p_x_hat", "output", "Estimated rotating-frame coordinate p_x = x cos(theta) + y sin(theta)", "m"),
    Var("eps", "parameter", "High-gain parameter (delta in the design, epsilon in the simulation)", "s", 0.01),
    Var("l1", "parameter", "Observer gain l1 ([[-l1, 1], [-l2, 0]] must be Hurwitz)", "1", 1.0),
    Var("l2", "parameter", "Observer gain l2 ([[-l1, 1], [-l2, 0]] must be Hurwitz)", "1", 1.0),
    Var("v_max", "parameter", "Saturation bound of the v estimate handed to the controller", "m/s", 6.0),
    Var("omega_max", "parameter", "Saturation bound of the omega estimate handed to the controller", "rad/s", 4.0),
    solver_step(),
)


N_V = N_OMEGA = 5
N = N_V * N_OMEGA
COLS = ("v", "omega")
W_UNITS = ("N", "N.m")
POSE = ("x", "y", "theta")
EST = ("v_hat", "omega_hat")
REF = ("x_r", "y_r", "theta_r", "v_r", "omega_r", "v_r_dot", "omega_r_dot")
MODES = ("learning", "experience")

CONTROLLER = tuple(
    [
        Var("x", "input", "Measured position x", "m"),
        Var("y", "input", "Measured position y", "m"),
        Var("theta", "input", "Measured heading", "rad"),
        Var("v_hat", "input", "Estimated linear velocity (observer)", "m/s"),
        Var("omega_hat", "input", "Estimated angular velocity (observer)", "rad/s"),
        Var("x_r", "input", "Reference position x", "m"),
        Var("y_r", "input", "Reference position y", "m"),
        Var("theta_r", "input", "Reference heading", "rad"),
        Var("v_r", "input", "Reference linear velocity", "m/s"),
        Var("omega_r", "input", "Reference angular velocity", "rad/s"),
        Var("v_r_dot", "input", "Time derivative of v_r", "m/s2"),
        Var("omega_r_dot", "input", "Time derivative of omega_r", "rad/s2"),
    ]
    + array_vars("neighbour_sum", N, 2, "input",
                 "Neighbour term sum_j a_ij W_hat_j of the weight law", W_UNITS, COLS)
    + [
        Var("tau_right", "output", "Torque command of the right wheel", "N.m", depends=POSE + EST + REF),
        Var("tau_left", "output", "Torque command of the left wheel", "N.m", depends=POSE + EST + REF),
        Var("x_e", "output", "Tracking error along the body x axis", "m", depends=POSE + ("x_r", "y_r")),
        Var("y_e", "output", "Tracking error along the body y axis", "m", depends=POSE + ("x_r", "y_r")),
        Var("theta_e", "output", "Heading error, wrapped to (-pi, pi]", "rad", depends=("theta", "theta_r")),
        Var("nn_v", "output", "NN output W^T S(X), v component", "N", depends=EST),
        Var("nn_omega", "output", "NN output W^T S(X), omega component", "N.m", depends=EST),
        Var("W_hat_norm1_v", "output", "1-norm of the v column of W_hat", "N"),
        Var("W_hat_norm1_omega", "output", "1-norm of the omega column of W_hat", "N.m"),
        Var("wbar_covered", "output", "Time of the W_bar window covered so far", "s", record=False),
    ]
    + array_vars("W_hat", N, 2, "output", "NN weight W_hat", W_UNITS, COLS)
    + array_vars("W_bar", N, 2, "output", "Mean of W_hat over the window [wbar_start, wbar_end]", W_UNITS, COLS)
    + [
        Var("Kx", "parameter", "Virtual-control gain K_x", "1/s", 1.0),
        Var("Ky", "parameter", "Virtual-control gain K_y", "1/m2", 1.0),
        Var("Kth", "parameter", "Virtual-control gain K_theta", "1/s", 1.0),
        Var("Ku", "parameter", "Velocity-error gain K_u", "kg/s", 2.0),
        Var("Gamma", "parameter", "Learning rate Gamma of the weight law", "1", 10.0),
        Var("gamma", "parameter", "Leakage gamma of the weight law", "1/s", 0.001),
        Var("beta", "parameter", "Consensus gain beta of the weight law", "1/s", 10.0),
        Var("degree", "parameter", "Node degree sum_j a_ij in the communication graph", "1", 2.0),
        Var("m", "parameter", "Vehicle mass known to the controller", "kg", 2.0),
        Var("I", "parameter", "Moment of inertia known to the controller", "kg.m2", 0.2),
        Var("d", "parameter", "Axle centre to centre of mass, known to the controller", "m", 0.05),
        Var("R", "parameter", "Half wheel track known to the controller", "m", 0.15),
        Var("r", "parameter", "Wheel radius known to the controller", "m", 0.05),
        Var("rbf_v_min", "parameter", "Lowest lattice centre in v", "m/s", 0.0),
        Var("rbf_v_max", "parameter", "Highest lattice centre in v", "m/s", 4.0),
        Var("rbf_omega_min", "parameter", "Lowest lattice centre in omega", "rad/s", 0.0),
        Var("rbf_omega_max", "parameter", "Highest lattice centre in omega", "rad/s", 4.0),
        Var("rbf_sigma", "parameter", "RBF width sigma in exp(-||X - mu||^2 / sigma^2)", "1", 0.7),
        Var("wbar_start", "parameter", "Start of the W_bar averaging window", "s", 200.0 - 6.0 * math.pi),
        Var("wbar_end", "parameter", "End of the W_bar averaging window", "s", 200.0),
    ]
    + array_vars("W_learned", N, 2, "parameter",
                 "Constant weight used in experience mode (W_bar of a learning run)", W_UNITS, COLS)
    + [
        solver_step(),
        Var("mode", "parameter", "learning: weights adapt; experience: constant weights W_learned",
            start="learning", type="String"),
    ]
)


REFERENCE = (
    Var("x_r", "output", "Reference position x = c_x + a_x cos(rate t + phase)", "m"),
    Var("y_r", "output", "Reference position y = c_y + a_y sin(rate t + phase)", "m"),
    Var("theta_r", "output", "Reference heading atan2(dy_r/dt, dx_r/dt), continuous", "rad"),
    Var("v_r", "output", "Reference linear velocity", "m/s"),
    Var("omega_r", "output", "Reference angular velocity", "rad/s"),
    Var("v_r_dot", "output", "Time derivative of v_r", "m/s2"),
    Var("omega_r_dot", "output", "Time derivative of omega_r", "rad/s2"),
    Var("c_x", "parameter", "Centre x of the ellipse", "m", 0.0),
    Var("c_y", "parameter", "Centre y of the ellipse", "m", 0.0),
    Var("a_x", "parameter", "Semi-axis along x", "m", 1.0),
    Var("a_y", "parameter", "Semi-axis along y", "m", 1.0),
    Var("phase", "parameter", "Ellipse parameter at t = 0", "rad", 0.0),
    Var("rate", "parameter", "Rate of the ellipse parameter (> 0 counter-clockwise)", "rad/s", 1.0),
)


SENSOR_POSE = ("x", "y", "theta")
SENSOR = (
    Var("x", "input", "True position x (from the plant)", "m"),
    Var("y", "input", "True position y (from the plant)", "m"),
    Var("theta", "input", "True heading (from the plant)", "rad"),
    Var("x_meas", "output", "Measured position x: sampled, noisy, quantized, delayed", "m", depends=SENSOR_POSE),
    Var("y_meas", "output", "Measured position y: sampled, noisy, quantized, delayed", "m", depends=SENSOR_POSE),
    Var("theta_meas", "output", "Measured heading: sampled, noisy, quantized, delayed", "rad", depends=SENSOR_POSE),
    Var("noise_std_x", "parameter", "Standard deviation of the Gaussian noise on x", "m", 0.0),
    Var("noise_std_y", "parameter", "Standard deviation of the Gaussian noise on y", "m", 0.0),
    Var("noise_std_theta", "parameter", "Standard deviation of the Gaussian noise on theta", "rad", 0.0),
    Var("period", "parameter", "Sampling period (0: every communication point); held between samples", "s", 0.0),
    Var("quant_x", "parameter", "Quantization step of x (0: none)", "m", 0.0),
    Var("quant_y", "parameter", "Quantization step of y (0: none)", "m", 0.0),
    Var("quant_theta", "parameter", "Quantization step of theta (0: none)", "rad", 0.0),
    Var("latency", "parameter", "Latency in samples: the output is the sample taken that many samples earlier", "1",
        0, type="Integer"),
    Var("seed", "parameter", "Seed of the noise generator (the same seed gives the same noise)", "1", 0,
        type="Integer"),
    Var("stream", "parameter", "Independent stream of the seed (one per vehicle)", "1", 0, type="Integer"),
)

def set_by_master(variables, values: dict) -> dict:
    """The parameter values a master sets on an instance: ``values`` without the optional parameters that are
    at their start value (so that an FMU of the same interface without them fits)."""
    optional = {v.name: v.start for v in variables if v.optional}
    return {k: x for k, x in values.items() if not (k in optional and x == optional[k])}


def changed_optional(variables, values: dict) -> list:
    """The optional parameters ``values`` sets to something other than their start value."""
    return [v.name for v in variables if v.optional and v.name in values and values[v.name] != v.start]


def recorded_outputs(variables) -> tuple:
    """The outputs of an FMU that a run records, in declaration order."""
    return tuple(v.name for v in variables if v.causality == "output" and v.record)


#: the Integer parameters of the sensor (the rest are Real)
SENSOR_INTEGERS = tuple(v.name for v in SENSOR if v.type == "Integer")

#: role in the fleet -> the variables of its FMU
BY_ROLE = {"plant": PLANT, "observer": OBSERVER, "controller": CONTROLLER, "reference": REFERENCE, "sensor": SENSOR}


@dataclass(frozen=True)
class States:
    """The continuous states of an FMU for FMI 2.0 Model Exchange (the native flavour), in the order of the
    state vector a host integrates: the variables the co-simulation step integrates today.

    states : the state variables' names (outputs, or the ``locals`` below).
    units : the unit of each state's time derivative ``der(name)``.
    locals : the states that are no output (declared as local variables).
    """

    states: tuple = ()
    units: tuple = ()
    locals: tuple = ()

    def derivatives(self) -> list:
        """The derivative variables ``der(name)``, in state order."""
        return [Var(f"der({s})", "local", f"Time derivative of {s}", u, record=False)
                for s, u in zip(self.states, self.units)]


_W_STATES = States(tuple(v.name for v in CONTROLLER if v.name.startswith("W_hat[")),
                   tuple(("N/s", "N.m/s")[int(v.name[-2]) - 1] for v in CONTROLLER if v.name.startswith("W_hat[")))

#: the continuous states of each model (`kinematics` and `dynamics_v`; `observer_omega` and `observer_v`; the weight
#: law); the other models have none (their outputs are functions of time and inputs, or change at events only)
ME_STATES = {
    "UnicyclePlant": States(("x", "y", "theta", "v", "omega"), ("m/s", "m/s", "rad/s", "m/s2", "rad/s2")),
    "HighGainObserver": States(
        ("theta_hat", "omega_hat_unsat", "p_x_hat", "v_hat_unsat"), ("rad/s", "rad/s2", "m/s", "m/s2"),
        (Var("omega_hat_unsat", "local", "Estimated angular velocity before the saturation (the observer's state)",
             "rad/s", record=False),
         Var("v_hat_unsat", "local", "Estimated linear velocity before the saturation (the observer's state)", "m/s",
             record=False))),
    "CdlController": _W_STATES,
    "TrainedCdlController": _W_STATES,
}


def me_states(model_name: str) -> States:
    """The continuous states of a model by its modelName (none for a model not in :data:`ME_STATES`)."""
    return ME_STATES.get(model_name, States())
