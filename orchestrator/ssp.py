"""SSP: export a fleet phase as a standard system, and run an SSP file with our master.

The archive holds ``SystemStructure.ssd``, the FMUs under ``resources/`` and every parameter value
as an inline SSV parameter set per component, with the instance names the master uses. The graph
travels as a ``LaplacianExchange`` FMU built for the fleet size and parameterised by the adjacency,
wired to the controllers by plain connections. The fixed step is given in the OSP annotation
that libcosim reads.

The FMI 2.0 FMUs are written as SSP 1.0 (scalar connectors, what third-party masters run) unless SSP 2.0 is
asked for; the FMI 3.0 FMUs as SSP 2.0, whose connectors, connections and values carry arrays
(:mod:`orchestrator.ssp2`). Both are read and run.
"""
from __future__ import annotations

import shutil
import tempfile
import textwrap
import zipfile
from pathlib import Path
from typing import Dict, Optional

import numpy as np

from cdl_fmu.build import build_templated
from cdl_fmu.core.fleet import whole_steps
from cdl_fmu.files import atomic_path
from cdl_fmu.slaves import FMU_OF_ROLE
from cdl_fmu.slaves.interface import N

from .fleet import NSUM_NAMES, ROLES_IN_ORDER, W_NAMES, fleet_connections, phase_structure
from .fmi_master.errors import InitializationError, InterfaceError, RunAborted
from .fmi_master.execution import Execution
from .fmi_master.observers import ProgressReport, Recorder, StopCheck, observers
from .fmi_master.structure import Component, Connection, SystemStructure
from .scenario import ResolvedScenario
from .ssp2 import (
    SspError,
    check_against_models,
    declared_models,
    experiment_of,
    finish_ssd,
    parse_ssd,
    ssd2_document,
    ssd_root,
    structure_of,
    sub,
    version_of,
)

__all__ = ["export_ssp", "SspError", "read_ssp_system", "ssp_problems"]

EXCHANGE = "exchange"


def exchange_names(i: int):
    """Connector names of vehicle i (1-based) on the exchange FMU, in W_NAMES order."""
    ins = [f"W_{i}[{k},{j}]" for k in range(1, N + 1) for j in (1, 2)]
    outs = [f"neighbour_sum_{i}[{k},{j}]" for k in range(1, N + 1) for j in (1, 2)]
    return ins, outs


def build_exchange_fmu(n: int, dest: Path, flavour: str = "python", fmi_version: int = 2) -> Path:
    """Build the LaplacianExchange FMU for n vehicles (see :func:`cdl_fmu.build.build_templated`)."""
    from cdl_fmu.slaves import laplacian_exchange

    appendix = textwrap.dedent(f"""

        # --- built for {n} vehicles by cdl-cosim export-ssp
        VARIABLES = exchange_variables({n})
        LaplacianExchange{n}.VARIABLES = VARIABLES
        LaplacianExchange{n}.n = {n}
    """)
    return build_templated(laplacian_exchange, "LaplacianExchange", f"LaplacianExchange{n}", appendix, dest,
                           flavour=flavour, fmi_version=fmi_version)


def ssp_structure(rs: ResolvedScenario, phase: str, W_bar=None) -> SystemStructure:
    """The phase's :class:`SystemStructure` as an SSP carries it: components named by their archive source, and
    the Laplacian exchange realised as the ``exchange`` component (``LaplacianExchange<n>``, parameters
    ``a[i,j]``) with plain connections. It is what :func:`export_ssp` writes and :func:`read_ssp_structure`
    gives back."""
    fleet = rs.fleet
    n, g = fleet.n, fleet.graph
    sim = rs.model.simulation
    learning = phase == "learning"
    duration = sim.t_learn if learning else sim.t_exp
    refs = rs.reference if learning else [rs.experience_reference(i) for i in range(n)]
    st = phase_structure(rs, duration, learning=learning, references=refs, W_learned=W_bar)
    groups = {gr.name: gr for gr in st.groups}
    comps = []
    for k in range(n):  # vehicle by vehicle, each vehicle's components in its columns' order
        for role in ROLES_IN_ORDER:
            if role in groups:
                c = groups[role].component(k)
                comps.append(Component(c.name, f"resources/{FMU_OF_ROLE[role]}.fmu", c.reals, c.integers,
                                       c.strings))
    cons = fleet_connections(n, sensor=rs.sensor is not None)
    if learning:
        # the exchange FMU's interface is the adjacency a[i,j]: n^2 parameters, each set (0 off the edges)
        i, j, w = g.edges()
        a = {}
        for x, y, v in zip(i.tolist(), j.tolist(), w.tolist()):
            a[(x, y)] = a[(y, x)] = v
        comps.append(Component(EXCHANGE, f"resources/LaplacianExchange{n}.fmu",
                               {f"a[{x + 1},{y + 1}]": a.get((x, y), 0.0) for x in range(n) for y in range(n)}))
        for i in range(1, n + 1):
            ins, outs = exchange_names(i)
            cons += [Connection(f"controller_{i}.{w}", f"{EXCHANGE}.{x}") for w, x in zip(W_NAMES, ins)]
            cons += [Connection(f"{EXCHANGE}.{x}", f"controller_{i}.{s}") for x, s in zip(outs, NSUM_NAMES)]
    return SystemStructure.of(comps, cons, step=sim.step, stop_time=duration)


def read_ssp_structure(path: Path) -> SystemStructure:
    """An SSP's system (components with their parameter values, connections, the default experiment),
    checked against the schema of its version (SSP 2.0: arrays element by element, as declared); the FMUs are
    not loaded."""
    if _version(path) == "2.0":
        return structure_of(parse_ssd(path), path)
    ssd = read_ssp_system(path)
    step, stop_time = _ssp_step_and_stop(path)
    comps = []
    for e in ssd.system.elements:
        if not hasattr(e, "source"):
            continue
        vals: Dict[str, object] = {}
        for b in e.parameterBindings:
            for ps in b.parameterValues:
                for prm in ps.parameters:
                    vals[prm.name] = (prm.value if prm.type == "String" else int(prm.value) if prm.type == "Integer"
                                      else float(prm.value))
        comps.append(Component(e.name, e.source, {k: v for k, v in vals.items() if isinstance(v, float)},
                               integers={k: v for k, v in vals.items() if isinstance(v, int)},
                               strings={k: v for k, v in vals.items() if isinstance(v, str)}))
    cons = [Connection(f"{c.startElement}.{c.startConnector}", f"{c.endElement}.{c.endConnector}")
            for c in ssd.system.connections]
    return SystemStructure.of(comps, cons, step=step, stop_time=stop_time)


def export_ssp(rs: ResolvedScenario, out: Path, fmu_dir: Path, phase: str = "learning",
               W_bar: Optional[np.ndarray] = None, ssp_version: Optional[int] = None,
               element_connections: bool = False) -> Path:
    """Write the SSP archive of one phase of the scenario (experience needs W_bar): SSP 1.0 for FMI 2.0 FMUs,
    2.0 for FMI 3.0 (``ssp_version`` 2 asks for 2.0 with FMI 2.0 FMUs; ``element_connections``: an SSP 2.0
    file's array connections element by element). An SSP 2.0 archive is checked as it is read: the schemas,
    then its dimensions, value counts and indices against the FMUs."""
    from fmpy import read_model_description

    if phase not in ("learning", "experience"):
        raise SspError(f"phase must be 'learning' or 'experience' (got {phase!r})")
    if phase == "experience" and W_bar is None:
        raise SspError("the experience phase needs learned weights (--weights FILE)")
    fmi_version = rs.model.fmus.fmi_version
    ssp_version = ssp_version or (2 if fmi_version == 3 else 1)
    if ssp_version not in (1, 2):
        raise SspError(f"SSP version {ssp_version}: 1 or 2")
    if element_connections and fmi_version != 3:
        raise SspError("element connections: the FMI 2.0 FMUs have no arrays (their connectors are scalars)")
    if fmi_version == 3 and ssp_version == 1:
        raise SspError("FMI 3.0 FMUs in SSP 1.0: an SSP 1.0 connector is a scalar, and an FMI 3.0 FMU's arrays "
                       "(W_hat, neighbour_sum) have no scalar variables to connect; write SSP 2.0, or export the "
                       "FMI 2.0 FMUs")
    n = rs.n
    st = ssp_structure(rs, phase, W_bar)
    if st.stop_time <= 0:
        raise SspError(f"the {phase} phase of '{rs.model.name}' has zero duration")
    out = Path(out)
    with tempfile.TemporaryDirectory(prefix="cdl_ssp_") as tmp:
        tmp = Path(tmp)
        res = tmp / "resources"
        res.mkdir()
        components = list(st.components())
        for source in sorted({c.model for c in components if c.name != EXCHANGE}):
            shutil.copy(Path(fmu_dir) / Path(source).name, tmp / source)
        if phase == "learning":
            build_exchange_fmu(n, res / f"LaplacianExchange{n}.fmu", rs.model.fmus.flavour, fmi_version)
        mds = {src: read_model_description(str(tmp / src)) for src in {c.model for c in components}}
        description = f"cdl-fmu fleet of {n} vehicles, {phase} phase ({st.stop_time:g} s)"
        if ssp_version == 1:
            ssd = ssd_document(st, mds, rs.model.name, phase, description)
        else:
            ssd = ssd2_document(st, mds, rs.model.name, phase, description, EXCHANGE, element_connections)
        (tmp / "SystemStructure.ssd").write_bytes(ssd)
        part = tmp / "archive.ssp"
        with zipfile.ZipFile(part, "w", zipfile.ZIP_DEFLATED) as zf:
            zf.write(tmp / "SystemStructure.ssd", "SystemStructure.ssd")
            for f in sorted(res.iterdir()):
                zf.write(f, f"resources/{f.name}")
        if ssp_version == 2:  # what a reader checks, the FMUs' dimensions included
            doc = parse_ssd(part)
            structure_of(doc, part, check_against_models(doc, part, declared_models(mds)))
        with atomic_path(out) as final:  # into the archive's own folder, never across file systems
            shutil.copyfile(part, final)
    return out


def ssd_document(st: SystemStructure, mds: dict, name: str, parameter_set: str, description: str) -> bytes:
    """The SystemStructure.ssd of ``st`` (SSP 1.0): an element per component with a connector for each connected
    variable and each output (the exchange's unconnected outputs left out), its values as one inline parameter
    set named ``parameter_set`` (the same name for every component: ecos applies parameter sets by name), the
    connections, and the default experiment with the OSP fixed-step annotation. ``mds``: the model
    description of each component's source."""
    S = sub
    root = ssd_root("1.0", f"{name}-{parameter_set}")
    system = S(root, "ssd", "System", name=name, description=description)
    components, connections = list(st.components()), list(st.connections())
    used: Dict[str, set] = {c.name: set() for c in components}
    for con in connections:
        for ref in (con.src, con.dst):
            inst, var = ref.split(".", 1)
            used[inst].add(var)
    elements = S(system, "ssd", "Elements")
    for c in components:
        comp = S(elements, "ssd", "Component", name=c.name, source=c.model, type="application/x-fmu-sharedlibrary")
        conns = S(comp, "ssd", "Connectors")
        for v in mds[c.model].modelVariables:
            if v.name in used[c.name] or v.causality == "output" and c.name != EXCHANGE:
                k = S(conns, "ssd", "Connector", name=v.name, kind=v.causality)
                S(k, "ssc", v.type, **({"unit": v.unit} if v.unit and v.type == "Real" else {}))
        pb = S(S(comp, "ssd", "ParameterBindings"), "ssd", "ParameterBinding")
        ps = S(S(pb, "ssd", "ParameterValues"), "ssv", "ParameterSet", version="1.0", name=parameter_set)
        plist = S(ps, "ssv", "Parameters")
        for values, kind, text in ((c.reals, "Real", lambda x: repr(float(x))), (c.integers, "Integer", str),
                                   (c.strings, "String", str)):
            for pname, value in values.items():
                S(S(plist, "ssv", "Parameter", name=pname), "ssv", kind, value=text(value))
    cs = S(system, "ssd", "Connections")
    for con in connections:
        (ea, ca), (eb, cb) = con.src.split(".", 1), con.dst.split(".", 1)
        S(cs, "ssd", "Connection", startElement=ea, startConnector=ca, endElement=eb, endConnector=cb)
    return finish_ssd(root, st)


def _version(path: Path) -> str:
    """The SSD's version ("1.0" or "2.0"), the archive checked first."""
    from .fmi_master.loader import archive_problem

    path = Path(path)
    problem = archive_problem(path, "SSP", "SystemStructure.ssd")
    if problem:
        raise SspError(f"{path}: {problem}")
    return version_of(path)


def ssp_problems(path: Path) -> list:
    """``cdl-cosim validate FILE.ssp``: why an SSP archive is not valid (an empty list when it is). SSP 1.0 against
    its schema; SSP 2.0 against the standard's 2.0 schemas (the SSD and every parameter set), then its
    dimensions, value counts and indices against the model descriptions of the FMUs it holds."""
    from fmpy import read_model_description

    try:
        if _version(path) == "1.0":
            read_ssp_system(path)
            return []
        doc = parse_ssd(path)
        with tempfile.TemporaryDirectory(prefix="cdl_ssp_check_") as tmp, zipfile.ZipFile(path) as zf:
            mds = {}
            for e in doc.elements:
                if e.source not in mds:
                    if e.source not in zf.namelist():
                        raise SspError(f"{path}: component '{e.name}' refers to a missing FMU '{e.source}'")
                    f = Path(tmp) / f"{len(mds)}.fmu"
                    f.write_bytes(zf.read(e.source))
                    try:
                        mds[e.source] = read_model_description(str(f), validate=False)
                    except Exception as exc:  # fmpy raises plain Exceptions for unreadable FMUs
                        raise SspError(f"{path}: component '{e.name}': '{e.source}' has no readable model "
                                       f"description ({' '.join(str(exc).split())})") from None
        structure_of(doc, path, check_against_models(doc, path, declared_models(mds)))
    except SspError as exc:
        return [str(exc).removeprefix(f"{path}: ")]
    return []


def read_ssp_system(path: Path):
    """Validate an SSP against the SSP 1.0 schema and return (ssd, extracted folder)."""
    from fmpy.ssp.ssd import read_ssd

    from .fmi_master.loader import archive_problem

    path = Path(path)
    problem = archive_problem(path, "SSP", "SystemStructure.ssd")
    if problem:
        raise SspError(f"{path}: {problem}")
    try:
        ssd = read_ssd(str(path), validate=True)
    except Exception as exc:
        first = [x for x in str(exc).splitlines() if x.strip()]
        raise SspError(f"{path}: {' '.join(first[:2])}") from None
    return ssd


def _ssp_step_and_stop(path: Path):
    """(baseStepSize of the OSP fixed-step annotation or None, stopTime or None) from the SSD (which fmpy's
    reader does not parse)."""
    from lxml import etree

    with zipfile.ZipFile(path) as zf:
        root = etree.fromstring(zf.read("SystemStructure.ssd"))
    return experiment_of(root, path)


class SspSystem:
    """An SSP archive opened to run: its FMUs extracted into a temporary folder and loaded (``models``, by source) with
    the ``interface`` ("cs", or "me": model exchange, integrated by the master), its system structure
    (``structure``: every output but the exchange's recorded), the step ``h`` and the number of steps ``K``. Bad
    files are SspErrors before anything is instantiated; :meth:`close` removes the folder."""

    def __init__(self, path: Path, step: Optional[float] = None, t_stop: Optional[float] = None,
                 interface: str = "cs"):
        from .fmi_master.loader import safe_extract

        self.path = path = Path(path)
        doc = parse_ssd(path) if _version(path) == "2.0" else None
        # the archive and the schema checked first (SSP 2.0: the arrays once the FMUs are read)
        st = read_ssp_structure(path) if doc is None else SystemStructure.of(
            [Component(e.name, e.source) for e in doc.elements], [], step=doc.step, stop_time=doc.stop_time)
        h = step or st.step
        T = t_stop if t_stop is not None else st.stop_time
        if h is None or not h > 0:
            raise SspError(f"{path}: no fixed step (give --step, or the OSP FixedStepAlgorithm annotation)")
        if T is None or not T > 0:
            raise SspError(f"{path}: no stop time (DefaultExperiment stopTime)")
        K = whole_steps(T, h)
        if K is None:
            raise SspError(f"{path}: stop time {T:g} s is not a multiple of the step {h:g} s")
        self.h, self.K, self.T, self.interface = h, K, T, interface
        #: the integrator's work in the last run (model exchange; None: co-simulation)
        self.work: Optional[dict] = None
        self.tmp = Path(tempfile.mkdtemp(prefix="cdl_ssp_run_"))
        self.models: Dict[str, object] = {}
        try:
            safe_extract(path, self.tmp)
            _load_models(path, st, self.tmp, self.models, interface)
            if doc is not None:  # connectors and values against the FMUs, then element by element
                st = structure_of(doc, path, check_against_models(doc, path, self.models))
            _check_bindings(path, st, self.models)
            components = list(st.components())
            recorded = [f"{c.name}.{v.name}" for c in components
                        for v in self.models[c.model].model_description.modelVariables
                        if v.causality == "output" and not self.models[c.model].name.startswith("LaplacianExchange")]
            self.structure = SystemStructure.of(components, list(st.connections()), recorded=recorded)
        except BaseException:
            self.close()
            raise

    @property
    def n_components(self) -> int:
        return self.structure.n_components

    def fmi_versions(self) -> list:
        return sorted({m.fmi_version for m in self.models.values()})

    def columns(self) -> list:
        """The recorded columns (after ``time``), ``instance.variable``."""
        return self.structure.references(self.structure.recorded)

    def close(self) -> None:
        for m in self.models.values():
            m.cleanup()
        self.models = {}
        shutil.rmtree(self.tmp, ignore_errors=True)

    def __enter__(self) -> "SspSystem":
        return self

    def __exit__(self, *exc) -> None:
        self.close()


def run_ssp_phase(system: SspSystem, *, stepping: str, loop: str, output_interval: float, sink, progress=None,
                  stop=None, checkpoint=None, resume=None, integrator: str = "rk4",
                  integrator_options: Optional[dict] = None) -> int:
    """Run the archive's system with a Recorder streaming into ``sink`` (a CsvSeries); returns the steps done, or
    raises RunAborted (after the sink has every row recorded up to there). ``checkpoint`` (``points(K, h)``,
    ``save(k, h, ex)``) takes checkpoints, ``resume`` ((k, ExecutionState)) continues from one; bad input (a set-up
    failure) is raised before anything is stepped. A model-exchange system is integrated by ``integrator`` ("rk4"
    at the step, or "cvode" with ``integrator_options``: rtol, atol, method; a row before and after every event);
    its work is left in ``system.work``."""
    from .fmi_master.observers import Pause

    K, h, structure, path = system.K, system.h, system.structure, system.path
    me = system.interface == "me"
    cvode = me and integrator == "cvode"
    try:
        with Execution(structure, system.models, system.interface) as ex:
            algo = ex.algorithm(integrator, **dict(integrator_options or {})) if me else ex.algorithm(stepping)
            recorder = Recorder(ex.bus, ex.wiring.recorded_idx, system.columns(), K, h, output_interval, sink=sink,
                                events=cvode)
            at = checkpoint.points(K, h) if checkpoint is not None else None
            if cvode and at is not None:  # CVODE restarts at every checkpoint's point, in every run: a resume is exact
                algo.restart_points(at(1, K + 1))
            start = 0
            if resume is not None:
                k, state = resume
                wrong = ex.restore(state, algo)
                if wrong:
                    raise InitializationError(f"restoring the checkpoint at t={k * h:g} s: {wrong[0]} does not give "
                                              "back its saved value (the FMU restores its state badly)")
                start = k + 1
            pause = Pause(at, lambda k: checkpoint.save(k, h, ex)) if at is not None else None
            check = stop and StopCheck(stop, K, flag=getattr(stop, "flag", None))
            try:
                return ex.run(algo, K, h, observers(recorder, check, progress and ProgressReport(progress), pause),
                              loop=loop, start=start)
            except RunAborted as exc:
                failed = checkpoint and checkpoint.at_stop(exc, h, ex)
                if failed:  # the checkpoint could not be written (a full disk)
                    raise RunAborted(f"{exc}; {failed}", exc.time, exc.exit_code) from None
                raise
            finally:
                system.work = algo.work_summary() if hasattr(algo, "work_summary") else (
                    {"integrator": "rk4"} if me else None)
    except (InitializationError, InterfaceError) as exc:  # bad input: exit 2, before anything is written
        raise type(exc)(f"{path}: {exc}") from None


def _load_models(path: Path, st: SystemStructure, folder: Path, models: dict, interface: str = "cs") -> None:
    """Every FMU the SSP's components name, loaded from the extracted archive into ``models`` (by source; the
    caller cleans them up, whatever happens); a bad one is an SspError."""
    from .fmi_master.loader import FmuLoadError, load_model

    for c in st.components():
        if c.model not in models:
            f = folder / c.model
            if not f.exists():
                raise SspError(f"{path}: component '{c.name}' refers to a missing FMU '{c.model}'")
            try:
                models[c.model] = load_model(f, interface=interface)
            except FmuLoadError as exc:
                raise SspError(f"{path}: component '{c.name}': {exc}") from None


def _check_bindings(path: Path, st: SystemStructure, models: dict) -> None:
    """Every parameter binding names a variable, and every input is connected or given a value."""
    fed = {c.dst for c in st.connections()}
    for c in st.components():
        m = models[c.model]
        for name in (*c.reals, *c.integers, *c.strings):
            if name not in m.variables:
                raise SspError(f"{path}: component '{c.name}' has no variable '{name}' (parameter binding)")
        for v in m.model_description.modelVariables:
            if v.causality == "input" and f"{c.name}.{v.name}" not in fed and v.name not in c.reals:
                raise SspError(f"{path}: input '{c.name}.{v.name}' is neither connected nor given a value")
