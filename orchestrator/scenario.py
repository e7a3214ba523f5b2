"""Scenario files: schema, built-in scenarios, validation and resolution.

A scenario is TOML (schema in the README). It is validated with pydantic (unknown
keys, wrong types and out-of-domain values are rejected with the key named), then
resolved into per-vehicle FMU parameter tables and a :class:`~cdl_fmu.core.fleet.FleetSetup`.
"""
from __future__ import annotations

import math
import re
import tomllib
from dataclasses import dataclass
from dataclasses import fields as dataclass_fields
from pathlib import Path
from typing import Dict, List, Literal, Mapping, Optional, Tuple

import numpy as np
from pydantic import BaseModel, ConfigDict, Field, ValidationError, create_model, field_validator, model_validator

from cdl_fmu.core.fleet import FleetSetup, InitialState, VehicleSetup, whole_steps
from cdl_fmu.core.graph import (
    Graph,
    GraphError,
    check_assumption1,
    graph_from_adjacency,
    graph_from_edges,
    ring_with_chords,
)
from cdl_fmu.core.params import (
    ControllerParams,
    FrictionParams,
    LatticeParams,
    ObserverParams,
    ParameterError,
    VehicleParams,
)
from cdl_fmu.core.reference import PAPER_REFERENCES, EllipseParams
from cdl_fmu.core.sensor import SensorParams
from cdl_fmu.slaves import FMU_OF_ROLE
from cdl_fmu.slaves.interface import CONTROLLER as CONTROLLER_VARS
from cdl_fmu.slaves.interface import OBSERVER as OBSERVER_VARS
from cdl_fmu.slaves.interface import PLANT as PLANT_VARS

from .fmi_master.errors import BadInput
from .fmi_master.execution import FORMER_LOOP_NAMES

__all__ = ["ScenarioError", "SettingError", "Scenario", "ResolvedScenario", "load_scenario", "builtin", "BUILTINS",
           "fleet_simulation", "FLEET_VEHICLES"]

#: Controller parameters the master sets itself (from the graph, the phases and the weights).
MASTER_OWNED = {"degree", "wbar_start", "wbar_end", "mode"} | {
    v.name for v in CONTROLLER_VARS if v.name.startswith("W_learned[")}


def _param_defaults(variables, exclude=()) -> Dict[str, float]:
    return {v.name: float(v.start) for v in variables
            if v.causality == "parameter" and v.type == "Real" and v.name not in exclude}


PARAMETERS = {
    "plant": _param_defaults(PLANT_VARS),
    "observer": _param_defaults(OBSERVER_VARS),
    "controller": _param_defaults(CONTROLLER_VARS, MASTER_OWNED),
}


#: the simulation keys of model exchange's integrator, written into a resolved scenario only for a cvode run
CVODE_KEYS = ("integrator", "rtol", "atol", "cvode_method")


class ScenarioError(BadInput):
    """A scenario is malformed; the message names the source, the key and the problem."""


_MARK = re.compile(r"`([\w.]+)`")


class SettingError(ScenarioError):
    """Settings of a run that do not go together. The message names each setting (written `name` in the
    template); :meth:`render` names them otherwise (the CLI: by its flags)."""

    def __init__(self, template: str):
        self.template = template
        super().__init__(_MARK.sub(r"\1", template))

    def render(self, names: Mapping[str, str]) -> str:
        return _MARK.sub(lambda m: names.get(m.group(1), m.group(1)), self.template)


class _Strict(BaseModel):
    model_config = ConfigDict(extra="forbid", strict=False)


class Simulation(_Strict):
    step: float = Field(1e-3, gt=0, allow_inf_nan=False, description="communication step [s]")
    t_learn: float = Field(200.0, ge=0, allow_inf_nan=False, description="learning phase [s]")
    t_exp: float = Field(60.0, ge=0, allow_inf_nan=False, description="experience phase [s]")
    wbar_window: float = Field(6 * math.pi, gt=0, allow_inf_nan=False,
                               description="W_bar window, ending with learning [s]")
    output_interval: float = Field(0.02, gt=0, allow_inf_nan=False, description="recording interval [s]")
    series: Literal["auto", "csv", "parquet"] = Field(
        "auto", description="the series' format: auto (CSV up to 64 vehicles, Parquet above), csv or parquet")
    stepping: Literal["feedthrough", "jacobi"] = "feedthrough"
    checkpoint_every: Optional[float] = Field(
        None, gt=0, allow_inf_nan=False,
        description="a checkpoint every this many simulated seconds of each phase (none by default), to continue "
                    "the run with --resume after it was killed")
    loop: Literal["compiled", "interpreted"] = Field(
        "compiled", description="who runs the stepping algorithm: the compiled loop (the interpreted loop where no C "
                                "compiler exists) or the interpreted loop, written in Python ('python' is accepted "
                                "as its former name); the results are the same bit for bit")

    #: model exchange's integrator (orchestrator.fmi_master.cvode): "rk4", fixed-step at the communication step (the
    #: default), or "cvode", variable-step with error control (rtol, atol; cvode_method)
    integrator: Literal["rk4", "cvode"] = Field(
        "rk4", description="model exchange's integrator: rk4 (fixed step, the communication step) or cvode "
                           "(variable step, error control)")
    rtol: float = Field(1e-8, gt=0, allow_inf_nan=False, description="cvode's relative tolerance")
    atol: float = Field(1e-10, gt=0, allow_inf_nan=False, description="cvode's absolute tolerance")
    cvode_method: Literal["adams", "bdf"] = Field(
        "adams", description="cvode's method: adams (fixed-point iteration) or bdf (Newton, SPGMR)")

    @field_validator("loop", mode="before")
    @classmethod
    def _former_loop_name(cls, value):
        return FORMER_LOOP_NAMES.get(value, value) if isinstance(value, str) else value


class GraphTable(_Strict):
    edges: Optional[List[Tuple[int, int]]] = None
    weights: Optional[List[float]] = None
    adjacency: Optional[List[List[float]]] = None

    @model_validator(mode="after")
    def _one_form(self):
        if (self.edges is None) == (self.adjacency is None):
            raise ValueError("give exactly one of 'edges' or 'adjacency'")
        if self.weights is not None and self.edges is None:
            raise ValueError("'weights' goes with 'edges'")
        return self


#: a vehicle's reference ellipse: the fields of EllipseParams with their defaults (validated by it on resolution)
Reference = create_model("Reference", __base__=_Strict, __module__=__name__,
                         **{f.name: (float, f.default) for f in dataclass_fields(EllipseParams)})


class Overrides(_Strict):
    plant: Dict[str, float] = Field(default_factory=dict)
    observer: Dict[str, float] = Field(default_factory=dict)
    controller: Dict[str, float] = Field(default_factory=dict)

    @model_validator(mode="after")
    def _known(self):
        for group in ("plant", "observer", "controller"):
            for key, value in getattr(self, group).items():
                if key in MASTER_OWNED and group == "controller":
                    raise ValueError(f"{group}.{key} is set by the master (from the graph, phases or weights)")
                if key not in PARAMETERS[group]:
                    raise ValueError(f"unknown {group} parameter '{key}'; known: "
                                     f"{', '.join(sorted(PARAMETERS[group]))}")
                if not math.isfinite(value):
                    raise ValueError(f"{group}.{key} must be finite")
        return self


class _SensorTable(_Strict):
    """The pose sensor between each plant and its observer and controller (cdl_fmu.core.sensor).
    ``noise_std`` sets the three channels at once (m, m, rad); a channel's own key wins."""

    noise_std: Optional[float] = Field(None, ge=0, allow_inf_nan=False)

    def apply(self, table: dict) -> dict:
        d = self.model_dump(exclude_none=True)
        if "noise_std" in d:
            for c in ("x", "y", "theta"):
                table[f"noise_std_{c}"] = d["noise_std"]
        table.update({k: v for k, v in d.items() if k != "noise_std"})
        return table


def _sensor_field(f):
    """A scenario key for the SensorParams field f: optional, >= 0, finite (its domain is checked again by
    SensorParams.validate on the completed table)."""
    if f.type in (int, "int"):
        return Optional[int], Field(None, ge=0)
    return Optional[float], Field(None, ge=0, allow_inf_nan=False)


#: every SensorParams field but "stream" (each vehicle's own, set by the master), plus ``noise_std``
Sensor = create_model("Sensor", __base__=_SensorTable, __module__=__name__,
                      **{f.name: _sensor_field(f) for f in dataclass_fields(SensorParams) if f.name != "stream"})


#: the sensor parameters a scenario may set ("stream" is the vehicle's own, set by the master)
SENSOR_KEYS = tuple(Sensor.model_fields)


class Vehicle(_Strict):
    reference: Reference
    parameters: Overrides = Field(default_factory=Overrides)
    sensor: Optional[Sensor] = None


class Experience(_Strict):
    assignment: Optional[List[int]] = None  # 1-based reference index per vehicle


class Fmus(_Strict):
    #: "python": the PythonFMU slaves through our FMI layer (the default); "native": the same FMI layer over the
    #: equations compiled from C (no Python in the FMUs). Applies to the built-in FMUs of the build cache.
    flavour: Literal["python", "native"] = "python"
    #: "cs": co-simulation, each FMU integrates itself over a communication step (the default); "me": model
    #: exchange, the master integrates every FMU's states with one RK4 (native flavour only)
    interface_type: Literal["cs", "me"] = "cs"
    #: 2: FMI 2.0 (the default); 3: FMI 3.0, the same FMUs with arrays (native flavour only)
    fmi_version: Literal[2, 3] = 2
    directory: Optional[str] = None
    plant: Optional[str] = None
    observer: Optional[str] = None
    controller: Optional[str] = None
    reference: Optional[str] = None
    guids: Optional[Dict[Literal["plant", "observer", "controller", "reference"], str]] = None


class Scenario(_Strict):
    name: str = "custom"
    description: str = ""
    kind: Literal["standard", "ablation"] = "standard"
    simulation: Simulation = Field(default_factory=Simulation)
    graph: GraphTable
    parameters: Overrides = Field(default_factory=Overrides)
    vehicles: List[Vehicle] = Field(min_length=1)
    experience: Experience = Field(default_factory=Experience)
    fmus: Fmus = Field(default_factory=Fmus)
    sensor: Optional[Sensor] = None

    @field_validator("vehicles")
    @classmethod
    def _nonempty(cls, v):
        if not v:
            raise ValueError("at least one vehicle is needed")
        return v


@dataclass
class ResolvedScenario:
    """A validated scenario with everything the engines need."""

    model: Scenario
    source: str  # file path or "built-in NAME"
    base_dir: Path  # paths in the scenario resolve relative to this
    fleet: FleetSetup
    plant: List[Dict[str, float]]
    observer: List[Dict[str, float]]
    controller: List[Dict[str, float]]
    reference: List[Dict[str, float]]
    #: each vehicle's complete sensor table (SensorParams' fields), or None: no sensor, the loop of the paper
    sensor: Optional[List[Dict[str, object]]] = None

    @property
    def n(self) -> int:
        return self.fleet.n

    def experience_reference(self, i: int) -> Dict[str, float]:
        return self.reference[self.fleet.assignment[i]]

    def fmu_path(self, role: str) -> Optional[Path]:
        f = self.model.fmus
        p = getattr(f, role)
        if p is None and f.directory is not None:
            p = str(Path(f.directory) / f"{FMU_OF_ROLE[role]}.fmu")
        if p is None:
            return None
        p = Path(p)
        return p if p.is_absolute() else (self.base_dir / p)

    def to_toml_dict(self) -> dict:
        """Fully resolved scenario: every default explicit in the fleet-wide tables ([parameters], [sensor]), each
        vehicle with the values of its own, the graph as its edges. Its size follows what the scenario gives (a
        large fleet of alike vehicles is one table, not one per vehicle)."""
        d = self.model.model_dump(mode="python", exclude_none=True)
        d["parameters"] = {g: {**PARAMETERS[g], **getattr(self.model.parameters, g)}
                           for g in ("plant", "observer", "controller")}
        d["experience"] = {"assignment": [a + 1 for a in self.fleet.assignment]}
        for v in d["vehicles"]:
            own = {g: t for g, t in v.get("parameters", {}).items() if t}
            if own:
                v["parameters"] = own
            else:
                v.pop("parameters", None)
        if self.sensor is not None:
            table = {f: getattr(SensorParams(), f) for f in SensorParams.__dataclass_fields__ if f != "stream"}
            d["sensor"] = self.model.sensor.apply(table)
        d["graph"] = graph_table(self.fleet.graph)
        sim = d.get("simulation", {})
        if sim.get("integrator", "rk4") == "rk4":  # cvode's keys only where it runs: rk4 runs' files stay as they were
            for k in CVODE_KEYS:
                sim.pop(k, None)
        # FMU paths made absolute: the resolved file lives elsewhere (in the output folder)
        fm = {}
        for k, v in d.get("fmus", {}).items():
            if k in ("flavour", "interface_type", "fmi_version"):
                if v != Fmus.model_fields[k].default:  # the default stays implicit, as before the key existed
                    fm[k] = v
            elif k == "guids":
                fm[k] = v
            elif k == "directory":
                fm[k] = str(v if Path(v).is_absolute() else (self.base_dir / v).resolve())
            else:
                fm[k] = str(self.fmu_path(k).resolve())
        if fm:
            d["fmus"] = fm
        else:
            d.pop("fmus", None)
        return d


def graph_table(graph: Graph) -> dict:
    """The scenario file's [graph] of a graph: its edges (1-based), and their weights unless every one is 1."""
    i, j, w = graph.edges()
    table = {"edges": np.column_stack([i + 1, j + 1]).tolist()}
    if not np.all(w == 1.0):
        table["weights"] = w.tolist()
    return table


def _format_validation(source: str, err: ValidationError) -> str:
    e = err.errors()[0]
    loc = ".".join(str(p) for p in e["loc"]) or "(top level)"
    msg = e["msg"]
    if msg.startswith("Value error, "):
        msg = msg[len("Value error, "):]
    if e["type"] == "extra_forbidden":
        msg = "unknown key"
    return f"{source}: {loc}: {msg}"


def _graph(model: Scenario, n: int) -> Graph:
    """The scenario's graph (its edges, or a small adjacency matrix), checked against Assumption 1."""
    g = model.graph
    if g.edges is not None:
        e = np.array(g.edges, dtype=np.int64).reshape(-1, 2)
        bad = np.flatnonzero(((e < 1) | (e > n)).any(axis=1))
        if len(bad):
            k = int(bad[0])
            x = int(e[k, 0] if not 1 <= e[k, 0] <= n else e[k, 1])
            raise GraphError(f"edges.{k}: vehicle {x} does not exist (vehicles are 1..{n})")
        graph = graph_from_edges(n, e - 1, g.weights)
    else:
        A = np.array(g.adjacency, dtype=float)
        if A.shape != (n, n):
            raise GraphError(f"adjacency is {A.shape[0]}x{A.shape[1] if A.ndim == 2 else '?'} for {n} vehicles")
        graph = graph_from_adjacency(A)
    return check_assumption1(graph)


def resolve(model: Scenario, source: str, base_dir: Path) -> ResolvedScenario:
    """Validate the cross-field rules and build the engines' view of a scenario."""
    n = len(model.vehicles)
    try:
        graph = _graph(model, n)
    except GraphError as exc:
        raise ScenarioError(f"{source}: graph: {exc}") from None
    plant, observer, controller = (_tables(model, group) for group in ("plant", "observer", "controller"))
    reference = [v.reference.model_dump() for v in model.vehicles]
    for i in range(1, n):
        for k in (k for k in PARAMETERS["controller"] if k.startswith("rbf_")):
            if controller[i][k] != controller[0][k]:
                raise ScenarioError(f"{source}: vehicles.{i}.parameters.controller.{k}: the RBF lattice must be "
                                    f"the same for every vehicle (weights are exchanged)")
    assignment = _check_timing_and_assignment(model, source, n)
    vehicles = []
    try:
        for i in range(n):
            vehicles.append(_vehicle_setup(plant[i], observer[i], controller[i]))
            EllipseParams(**reference[i]).validate()
    except ParameterError as exc:
        raise ScenarioError(f"{source}: vehicles.{i}: {exc}") from None
    c0 = controller[0]
    try:
        lattice = LatticeParams(5, 5, c0["rbf_v_min"], c0["rbf_v_max"], c0["rbf_omega_min"],
                                c0["rbf_omega_max"], c0["rbf_sigma"]).validate()
    except ParameterError as exc:
        raise ScenarioError(f"{source}: parameters.controller: {exc}") from None
    sim = model.simulation
    fleet = FleetSetup(
        vehicles=tuple(vehicles),
        references=tuple(EllipseParams(**r) for r in reference),
        graph=graph, lattice=lattice, step=sim.step, t_learn=sim.t_learn, t_exp=sim.t_exp,
        window=sim.wbar_window, assignment=tuple(a - 1 for a in assignment),
    )
    return ResolvedScenario(model, source, base_dir, fleet, plant, observer, controller, reference,
                            _sensors(model, source))


def _tables(model: Scenario, group: str) -> List[Dict[str, float]]:
    """Each vehicle's complete parameter table of one FMU group: the defaults, the fleet-wide overrides, the
    vehicle's own. The vehicles without parameters of their own share one table (read only), so a large fleet
    holds one table, not one per vehicle."""
    fleet_wide = {**PARAMETERS[group], **getattr(model.parameters, group)}
    return [{**fleet_wide, **own} if (own := getattr(v.parameters, group)) else fleet_wide for v in model.vehicles]


def _check_timing_and_assignment(model: Scenario, source: str, n: int) -> List[int]:
    """The experience assignment (1-based, default: every vehicle its own reference), checked; the phase
    lengths and output interval checked to be multiples of the step, the W_bar window within learning."""
    sim = model.simulation
    assignment = model.experience.assignment or list(range(1, n + 1))
    if len(assignment) != n:
        raise ScenarioError(f"{source}: experience.assignment: {len(assignment)} entries for {n} vehicles")
    for i, a in enumerate(assignment):
        if not 1 <= a <= n:
            raise ScenarioError(f"{source}: experience.assignment.{i}: reference {a} does not exist (1..{n})")
    if sim.t_learn > 0 and sim.wbar_window > sim.t_learn:
        raise ScenarioError(f"{source}: simulation.wbar_window: {sim.wbar_window:g} s is longer than the "
                            f"learning phase ({sim.t_learn:g} s)")
    for key in ("t_learn", "t_exp", "output_interval"):
        value = getattr(sim, key)
        if whole_steps(value, sim.step) is None:
            raise ScenarioError(f"{source}: simulation.{key}: {value:g} s is not a multiple of the step {sim.step:g} s")
    return assignment


def _vehicle_setup(p: dict, o: dict, c: dict) -> VehicleSetup:
    """A vehicle of the core from its plant, observer and controller tables (the controller's m, I, d, R, r
    are the constants it knows), validated."""
    return VehicleSetup(
        plant=VehicleParams(p["m"], p["I"], p["d"], p["R"], p["r"]),
        friction=FrictionParams(p["c_v1"], p["c_v2"], p["c_w1"], p["c_w2"]),
        known=VehicleParams(c["m"], c["I"], c["d"], c["R"], c["r"]),
        observer=ObserverParams(o["eps"], o["l1"], o["l2"], o["v_max"], o["omega_max"]),
        controller=ControllerParams(c["Kx"], c["Ky"], c["Kth"], c["Ku"], c["Gamma"], c["gamma"], c["beta"]),
        initial=InitialState(p["x0"], p["y0"], p["theta0"], p["v0"], p["omega0"]),
    ).validate()


def _sensors(model: "Scenario", source: str) -> Optional[List[Dict[str, object]]]:
    """Every vehicle's sensor table: the defaults, then [sensor], then the vehicle's own; None without
    [sensor]. The stream is the vehicle's index, so each vehicle draws its own noise."""
    if model.sensor is None:
        if any(v.sensor is not None for v in model.vehicles):
            raise ScenarioError(f"{source}: vehicles.sensor: a vehicle's sensor table needs a [sensor] table "
                                "(the fleet-wide settings, possibly empty)")
        return None
    step = model.simulation.step
    out = []
    for i, v in enumerate(model.vehicles):
        table = {f: getattr(SensorParams(), f) for f in SensorParams.__dataclass_fields__}
        model.sensor.apply(table)
        if v.sensor is not None:
            v.sensor.apply(table)
        table["stream"] = i
        try:
            SensorParams(**table).validate()
        except ParameterError as exc:
            raise ScenarioError(f"{source}: vehicles.{i}.sensor: {exc}") from None
        k = whole_steps(table["period"], step)
        if table["period"] > 0 and (k is None or k < 1):
            raise ScenarioError(f"{source}: vehicles.{i}.sensor.period: {table['period']:g} s is not a multiple "
                                f"of the step {step:g} s")
        out.append(table)
    return out


def parse(data: dict, source: str, base_dir: Path) -> ResolvedScenario:
    try:
        model = Scenario.model_validate(data)
    except ValidationError as err:
        raise ScenarioError(_format_validation(source, err)) from None
    return resolve(model, source, base_dir)


def load_scenario(path: Path) -> ResolvedScenario:
    """Read and validate a scenario TOML file."""
    path = Path(path)
    try:
        text = path.read_text(encoding="utf-8")
    except FileNotFoundError:
        raise ScenarioError(f"{path}: no such scenario file (built-ins: {', '.join(BUILTINS)})") from None
    except (OSError, UnicodeDecodeError) as exc:
        raise ScenarioError(f"{path}: cannot read: {exc}") from None
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise ScenarioError(f"{path}: malformed TOML: {exc}") from None
    return parse(data, str(path), path.resolve().parent)


# ------------------------------------------------------------------- built-ins
def _ref(e: EllipseParams) -> dict:
    return {"c_x": e.c_x, "c_y": e.c_y, "a_x": e.a_x, "a_y": e.a_y, "phase": e.phase, "rate": e.rate}


def _paper_dict(name="paper", kind="standard") -> dict:
    return {
        "name": name,
        "description": "The seed paper's simulation: four vehicles, ring graph 1-2-3-4-1, "
                       "200 s cooperative learning, then 60 s experience on swapped references.",
        "kind": kind,
        "simulation": {"step": 1e-3, "t_learn": 200.0, "t_exp": 60.0, "wbar_window": 6 * math.pi},
        "graph": {"edges": [[1, 2], [2, 3], [3, 4], [4, 1]]},
        "vehicles": [{"reference": _ref(e)} for e in PAPER_REFERENCES],
        "experience": {"assignment": [3, 1, 2, 4]},
    }


#: (a_x, a_y) pairs of the fleet scenario; all keep (v, omega) inside the [0, 4]^2 lattice.
FLEET_AXES = ((1.0, 2.0), (2.0, 1.0), (2.0, 3.0), (3.0, 2.0), (1.5, 2.5), (2.5, 1.5))


#: the fleet scenario's size when none is given
FLEET_VEHICLES = 16
#: the fleet scenario's [simulation]
_FLEET_SIMULATION = {"step": 1e-3, "t_learn": 200.0, "t_exp": 60.0, "wbar_window": 6 * math.pi}


def fleet_simulation(**overrides) -> Optional[Simulation]:
    """The built-in fleet's [simulation] with these settings replaced (those that are not None), without its
    vehicles: what a run's estimate needs before the fleet is built. None where a setting is not valid (the
    scenario's own resolution then says why, as it does for every scenario)."""
    try:
        return Simulation.model_validate({**_FLEET_SIMULATION,
                                          **{k: v for k, v in overrides.items() if v is not None}})
    except ValidationError:
        return None


def fleet_name(n: int) -> str:
    """The name of the fleet scenario of ``n`` vehicles."""
    return f"fleet-{n}"


def _fleet_dict(n: int) -> dict:
    vehicles = []
    for i in range(n):
        a, b = FLEET_AXES[i % len(FLEET_AXES)]
        vehicles.append({"reference": {"a_x": a, "a_y": b, "phase": 2 * math.pi * i / n, "rate": 1.0}})
    edges = [[i + 1, j + 1] for i, j in ring_with_chords(n)] if n > 1 else None
    graph = {"edges": edges} if edges else {"adjacency": [[0.0]]}
    return {
        "name": fleet_name(n),
        "description": f"{n} vehicles on ellipses inside the RBF lattice, ring-with-chords graph; "
                       "in experience every vehicle follows the next vehicle's reference.",
        "simulation": dict(_FLEET_SIMULATION),
        "graph": graph,
        "vehicles": vehicles,
        "experience": {"assignment": [(i + 1) % n + 1 for i in range(n)]},
    }


def _pair_dict() -> dict:
    return {
        "name": "pair",
        "description": "Two vehicles on the paper's first two references, one edge: a quick demonstration "
                       "and the system of the accuracy checks.",
        "simulation": {"step": 1e-3, "t_learn": 20.0, "t_exp": 20.0, "wbar_window": 6 * math.pi},
        "graph": {"edges": [[1, 2]]},
        "vehicles": [{"reference": _ref(e)} for e in PAPER_REFERENCES[:2]],
        "experience": {"assignment": [2, 1]},
    }


BUILTINS = ("paper", "ablation", "fleet", "pair")


def fleet_size(vehicles) -> int:
    """The fleet scenario's ``vehicles``, checked as the CLI's ``--vehicles`` is (:func:`orchestrator.checks.count`):
    a SettingError ``vehicles: must be >= 1 (got 0)`` (the CLI: ``--vehicles``)."""
    from .checks import BadValue, count

    try:
        return count(vehicles)
    except BadValue as exc:
        raise SettingError(f"`vehicles`: {exc}") from None


def builtin(name: str, vehicles: Optional[int] = None) -> ResolvedScenario:
    """A built-in scenario by name (``vehicles``: the fleet's size, the fleet scenario only)."""
    if vehicles is not None:
        if name != "fleet":
            raise SettingError("`vehicles` applies to the built-in 'fleet' scenario only")
        vehicles = fleet_size(vehicles)
    if name == "paper":
        data = _paper_dict()
    elif name == "ablation":
        data = _paper_dict("ablation", "ablation")
        data["description"] = ("Cooperative vs non-cooperative (beta = 0) learning, then experience on the "
                               "swapped references with the cooperative W_bar, the non-cooperative W_bar "
                               "and no NN.")
    elif name == "fleet":
        data = _fleet_dict(FLEET_VEHICLES if vehicles is None else vehicles)
    elif name == "pair":
        data = _pair_dict()
    else:
        raise ScenarioError(f"unknown scenario '{name}' (built-ins: {', '.join(BUILTINS)}; or a .toml path)")
    return parse(data, f"built-in '{name}'", Path.cwd())


def with_overrides(rs: ResolvedScenario, flavour: Optional[str] = None, interface_type: Optional[str] = None,
                   fmi_version: Optional[int] = None, **sim) -> ResolvedScenario:
    """The same scenario with simulation settings (and the FMUs' flavour and interface type) replaced (from CLI
    flags). Nothing to replace: the scenario itself (not resolved again)."""
    if flavour is None and interface_type is None and fmi_version is None and all(v is None for v in sim.values()):
        return rs
    data = rs.model.model_dump(mode="python", exclude_none=True)
    data["simulation"].update({k: v for k, v in sim.items() if v is not None})
    if flavour is not None:
        data.setdefault("fmus", {})["flavour"] = flavour
    if interface_type is not None:
        data.setdefault("fmus", {})["interface_type"] = interface_type
    if fmi_version is not None:
        data.setdefault("fmus", {})["fmi_version"] = fmi_version
    if "graph" in data and "edges" in data["graph"]:
        data["graph"]["edges"] = [list(e) for e in data["graph"]["edges"]]
    return parse(data, rs.source, rs.base_dir)
