"""SSP 2.0: FMI 3.0 arrays in connectors, connections and parameter values, written and read.

SSP 2.0 keeps SSP 1.0's namespaces and marks its files ``version="2.0"``. What it adds, and what this module
handles:

* an array connector is its type element followed by one ``ssc:Dimension size="..."`` per dimension
  (``<ssc:Float64/><ssc:Dimension size="25"/><ssc:Dimension size="2"/>``), named as the FMU's variable;
* a connection without indices joins whole arrays of one shape; ``startIndices``/``endIndices`` (one index per
  dimension, space-separated) restrict it to one element, of an array to a scalar or to another array's element;
* a parameter value is a list in row-major order, as FMI 3.0 lays an array out, followed by its dimensions.

**Indices are 1-based.** The standard's normative text does not say; the examples of its design discussion
(``endIndices="1 1"`` for ``A(1,1)``) are 1-based, and so are the element names the master gives an FMI 3.0
FMU's arrays (``W_hat[1,1]``, :mod:`orchestrator.fmi_master.arrays`) and the FMI 2.0 form of the same FMUs, so an
index in an SSD names the same element as everywhere else in this project.

The master wires scalars: reading an SSD expands every array connection into its elements' connections and every
array value into its elements' values, under those names (:func:`structure_of`). Writing groups them back: the
elements of one array connected in order to the elements of another array of the same shape become one
whole-array connection (or stay element connections, when asked), and an array's values one parameter.
"""
from __future__ import annotations

import math
import re
import zipfile
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable, Dict, List, Optional, Tuple

from .fmi_master.arrays import element_name, indices
from .fmi_master.errors import BadInput
from .fmi_master.structure import Component, Connection, SystemStructure
from .ssp_schema import NS

__all__ = ["SspError", "Document", "parse_ssd", "structure_of", "check_against_models", "declared_models",
           "ssd2_document", "version_of", "experiment_of", "sub", "ssd_root", "finish_ssd", "NS", "OSP_NS",
           "VERSIONS"]

OSP_NS = "http://opensimulationplatform.com/SSP/OSPAnnotations"
VERSIONS = ("1.0", "2.0")
#: SSV and SSC type elements by the kind of value the master sets
REAL_TYPES = ("Real", "Float64", "Float32")
INTEGER_TYPES = ("Integer", "Int8", "UInt8", "Int16", "UInt16", "Int32", "UInt32", "Int64", "UInt64")
Shape = Tuple[int, ...]


class SspError(BadInput):
    """An SSP file is invalid or cannot be run (a bad input: exit 2)."""


def _q(ns: str, tag: str) -> str:
    return f"{{{NS[ns]}}}{tag}"


def _shape_text(shape: Shape) -> str:
    return "x".join(map(str, shape)) if shape else "a scalar"


# ----------------------------------------------------------------------------------------------- reading
@dataclass
class Connector:
    name: str
    kind: str
    type: str
    #: one entry per ssc:Dimension (none: a scalar); an entry None where the Dimension gives no size (the FMU's)
    shape: Tuple[Optional[int], ...]
    line: int = 0


@dataclass
class Parameter:
    name: str
    type: str
    values: List[str]
    shape: Shape
    line: int = 0


@dataclass
class Element:
    name: str
    source: str
    connectors: Dict[str, Connector] = field(default_factory=dict)
    parameters: List[Parameter] = field(default_factory=list)


@dataclass
class Link:
    start: Tuple[str, str]
    end: Tuple[str, str]
    start_indices: Optional[Tuple[int, ...]]
    end_indices: Optional[Tuple[int, ...]]
    line: int = 0


@dataclass
class Document:
    """An SSD as declared: its components with their connectors and parameter values, its connections (with
    their indices) and the default experiment."""

    version: str
    elements: List[Element]
    links: List[Link]
    step: Optional[float]
    stop_time: Optional[float]


def _xml(data: bytes, where: str):
    from lxml import etree

    try:
        return etree.fromstring(data)
    except etree.XMLSyntaxError as exc:
        raise SspError(f"{where} is not well-formed XML: {_syntax_error_text(exc)}") from None


def _syntax_error_text(exc) -> str:
    """An lxml ``XMLSyntaxError`` as one phrase naming its line once: "line L, column C: what".

    lxml's own text appends the position to the parser's message and the line again after it (``... in tag a
    line 831, line 831, column 24 (<string>, line 831)``); the parser's message may name a tag's line too (the
    line where the unclosed tag opened), which is kept only where it is another line."""
    line, column = exc.position
    what = re.sub(r", line \d+, column \d+$", "", exc.msg)
    what = re.sub(r" line (\d+)\b", lambda m: "" if int(m.group(1)) == line else f" (opened on line {m.group(1)})",
                  what)
    return f"line {line}, column {column}: {what}"


def version_of(path: Path) -> str:
    """The ``version`` of an SSP archive's SystemStructure.ssd; SspError for a version other than 1.0 or 2.0, or
    for XML that is not well-formed."""
    with zipfile.ZipFile(path) as zf:
        root = _xml(zf.read("SystemStructure.ssd"), f"{path}: SystemStructure.ssd")
    version = root.get("version")
    if version not in VERSIONS:
        raise SspError(f"{path}: SystemStructure.ssd has version {version!r}; cdl-cosim reads SSP 1.0 and 2.0")
    return version


def _dimensions(node, where: str, sized: bool) -> Tuple[Optional[int], ...]:
    """The ``ssc:Dimension`` children of a connector or parameter as a shape (none: a scalar); a connector's
    Dimension without size or sizeConnector leaves its extent to the FMU (None)."""
    shape = []
    for d in node.findall("ssc:Dimension", NS):
        size, by = d.get("size"), d.get("sizeConnector")
        if size is not None and by is not None:
            raise SspError(f"{where}: a Dimension gives both size and sizeConnector (line {d.sourceline})")
        if by is not None:
            raise SspError(f"{where}: a Dimension sized by the connector '{by}' (line {d.sourceline}); the master "
                           "runs arrays of fixed size: give size")
        if size is None and sized:
            raise SspError(f"{where}: a parameter value's Dimension must give its size (line {d.sourceline})")
        shape.append(None if size is None else int(size))
    return tuple(shape)


def _type_element(node, ns: str):
    """The type element of a connector (``ssc:``) or parameter (``ssv:``) and its local name, or (None, None)."""
    from lxml import etree

    for child in node:
        if isinstance(child.tag, str) and child.tag.startswith(f"{{{NS[ns]}}}"):
            tag = etree.QName(child).localname
            if tag not in ("Dimension", "Annotations"):
                return tag, child
    return None, None


def _parameters(ps, where: str) -> List[Parameter]:
    out = []
    for p in ps.iterfind("ssv:Parameters/ssv:Parameter", NS):
        name = p.get("name")
        at = f"{where}, parameter '{name}'"
        kind, value = _type_element(p, "ssv")
        if kind is None:
            raise SspError(f"{at}: no value (line {p.sourceline})")
        if kind not in (*REAL_TYPES, *INTEGER_TYPES, "String"):
            raise SspError(f"{at}: {kind} values are not supported (Real, Float*, Int*, UInt*, String)")
        shape = _dimensions(p, at, sized=True)
        if kind == "String" and value.get("value") is None:
            values = [v.get("value") for v in value.iterfind("ssv:Value", NS)]
        else:
            values = (value.get("value") or "").split() if kind != "String" else [value.get("value")]
        if len(values) != math.prod(shape):
            what = f"an array of {_shape_text(shape)} ({math.prod(shape)} values" if shape else "a scalar (one value"
            raise SspError(f"{at}: {len(values)} values for {what}; line {p.sourceline})")
        out.append(Parameter(name, kind, values, shape, p.sourceline))
    return out


def parse_ssd(path: Path) -> Document:
    """Read and check an SSP 2.0 archive's SystemStructure.ssd: the standard's schemas (the SSD's and, for every
    parameter set, inline or a ``.ssv`` file of the archive, the SSV's), then what a schema cannot say: a
    Dimension with both size and sizeConnector, a value count that does not fill its array, indices of the wrong
    count. The FMUs are not read (:func:`check_against_models` compares them)."""

    from lxml import etree

    from .ssp_schema import ssd_problem, ssv_problem

    path = Path(path)
    with zipfile.ZipFile(path) as zf:
        names = set(zf.namelist())
        root = _xml(zf.read("SystemStructure.ssd"), f"{path}: SystemStructure.ssd")
        problem = ssd_problem(root)
        if problem:
            raise SspError(f"{path}: SystemStructure.ssd is not valid SSP 2.0: {problem}")
        system = root.find("ssd:System", NS)
        if system.find("ssd:ParameterBindings", NS) is not None:
            raise SspError(f"{path}: the system has parameter bindings of its own; the master applies a component's "
                           "own bindings only")
        elements = []
        for node in system.iterfind("ssd:Elements/*", NS):
            if node.tag != _q("ssd", "Component"):
                kind = etree.QName(node).localname
                raise SspError(f"{path}: element '{node.get('name')}' is a {kind}; the master runs a system of "
                               "components (no nested systems)")
            e = Element(node.get("name"), node.get("source"))
            for c in node.iterfind("ssd:Connectors/ssd:Connector", NS):
                where = f"{path}: connector '{e.name}.{c.get('name')}'"
                kind, _ = _type_element(c, "ssc")
                e.connectors[c.get("name")] = Connector(c.get("name"), c.get("kind"), kind or "",
                                                        _dimensions(c, where, sized=False), c.sourceline)
            for b in node.iterfind("ssd:ParameterBindings/ssd:ParameterBinding", NS):
                where = f"{path}: component '{e.name}'"
                unsupported = [a for a in ("prefix",) if b.get(a)] + (
                    ["sourceBase=\"component\""] if b.get("sourceBase") == "component" else []) + (
                    ["a ParameterMapping"] if b.find("ssd:ParameterMapping", NS) is not None else [])
                if unsupported:
                    raise SspError(f"{where}: a parameter binding with {unsupported[0]} (line {b.sourceline}); the "
                                   "master applies a parameter set's values by their names, as they are")
                if b.get("source"):
                    src = b.get("source")
                    if src not in names:
                        raise SspError(f"{where}: parameter values '{src}' are not in the archive")
                    ps = _xml(zf.read(src), f"{path}: {src}")
                    problem = ssv_problem(ps)
                    if problem:
                        raise SspError(f"{path}: {src} is not valid SSP 2.0 SSV: {problem}")
                    e.parameters += _parameters(ps, f"{path}: {src}")
                for ps in b.iterfind("ssd:ParameterValues/ssv:ParameterSet", NS):
                    e.parameters += _parameters(ps, where)
            elements.append(e)
    links = []
    for c in system.iterfind("ssd:Connections/ssd:Connection", NS):
        links.append(Link((c.get("startElement"), c.get("startConnector")),
                          (c.get("endElement"), c.get("endConnector")),
                          _index_list(c.get("startIndices")), _index_list(c.get("endIndices")), c.sourceline))
    return Document(root.get("version"), elements, links, *experiment_of(root, path))


def experiment_of(root, path) -> Tuple[Optional[float], Optional[float]]:
    """(the OSP fixed-step annotation's baseStepSize, DefaultExperiment's stopTime) of an SSD, each None when not
    given; the step, which no schema checks, a number or an SspError."""
    de = root.find("ssd:DefaultExperiment", NS)
    stop = float(de.get("stopTime")) if de is not None and de.get("stopTime") else None  # the schema checked it
    alg = root.find(f".//{{{OSP_NS}}}FixedStepAlgorithm")
    text = alg.get("baseStepSize") if alg is not None else None
    if not text:
        return None, stop
    try:
        return float(text), stop
    except ValueError:
        raise SspError(f"{path}: the OSP FixedStepAlgorithm's baseStepSize {text!r} is not a number") from None


def sub(parent, ns: str, tag: str, **attributes):
    """A child element ``ns:tag`` of ``parent`` with these attributes (as text)."""
    from lxml import etree

    return etree.SubElement(parent, _q(ns, tag), {k: str(v) for k, v in attributes.items()})


def ssd_root(version: str, name: str):
    """An SSD's root element, every namespace declared on it: libcosim's parser (a boost property tree) takes an
    xmlns attribute on osp:Algorithm for an algorithm named "<xmlattr>"."""
    from lxml import etree

    return etree.Element(_q("ssd", "SystemStructureDescription"), nsmap={**NS, "osp": OSP_NS}, version=version,
                         name=name)


def finish_ssd(root, st: SystemStructure) -> bytes:
    """The default experiment (from 0 to the structure's stop time) with the OSP fixed-step annotation libcosim
    reads, appended to the SSD ``root``, and the document's bytes."""
    from lxml import etree

    de = sub(root, "ssd", "DefaultExperiment", startTime="0", stopTime=repr(float(st.stop_time)))
    ann = sub(sub(de, "ssd", "Annotations"), "ssc", "Annotation", type="com.opensimulationplatform")
    etree.SubElement(etree.SubElement(ann, f"{{{OSP_NS}}}Algorithm"), f"{{{OSP_NS}}}FixedStepAlgorithm",
                     baseStepSize=repr(float(st.step)))
    return etree.tostring(root, pretty_print=True, xml_declaration=True, encoding="UTF-8")


def _index_list(text: Optional[str]) -> Optional[Tuple[int, ...]]:
    """``startIndices``/``endIndices`` (the schema checked them: unsigned integers, space-separated)."""
    return None if text is None else tuple(int(x) for x in text.split())


def _element_names(name: str, shape: Shape) -> List[str]:
    return [element_name(name, i) for i in indices(shape)] if shape else [name]


def _end(doc_path, link: Link, end: str, shape_of) -> Tuple[List[str], Shape]:
    """The element names one end of a connection covers, its indices checked against the connector's shape."""
    (elem, conn), ix = (link.start, link.start_indices) if end == "start" else (link.end, link.end_indices)
    shape = shape_of(elem, conn)
    if ix is None:
        return _element_names(conn, shape), shape
    attr = f"{end}Indices"
    if not ix:
        raise SspError(f"{doc_path}: connection {_link_text(link)}: {attr} is empty (line {link.line}); leave it "
                       "out to connect the whole connector")
    if len(ix) != len(shape):
        need = f"one index per dimension ({len(shape)})" if shape else "no indices"
        raise SspError(f"{doc_path}: connection {_link_text(link)}: {attr} \"{' '.join(map(str, ix))}\" has "
                       f"{len(ix)} {'index' if len(ix) == 1 else 'indices'} for {elem}.{conn}, which is "
                       f"{_shape_text(shape)}: {need} (line {link.line})")
    bad = [k for k, (i, n) in enumerate(zip(ix, shape)) if not 1 <= i <= n]
    if bad:
        k = bad[0]
        raise SspError(f"{doc_path}: connection {_link_text(link)}: {attr} \"{' '.join(map(str, ix))}\" is out of "
                       f"range for {elem}.{conn}, {_shape_text(shape)} (index {k + 1} must be 1 to {shape[k]}; "
                       f"indices are 1-based; line {link.line})")
    return [element_name(conn, ix)], ()


def _link_text(link: Link) -> str:
    return f"{link.start[0]}.{link.start[1]} -> {link.end[0]}.{link.end[1]}"


def declared_shapes(doc: Document) -> Callable[[str, str], Shape]:
    """The shape of a connector as the SSD declares it (no Dimension: a scalar)."""
    decl = {(e.name, c.name): c.shape for e in doc.elements for c in e.connectors.values()}

    def shape_of(elem: str, conn: str) -> Shape:
        shape = decl.get((elem, conn), ())
        if None in shape:
            raise SspError(f"connector '{elem}.{conn}' leaves a size to its FMU; read the file with its FMUs")
        return shape
    return shape_of


def structure_of(doc: Document, path: Path, shape_of: Optional[Callable[[str, str], Shape]] = None
                 ) -> SystemStructure:
    """The document as the master's system structure: every connection and value element by element, named as
    the master names an FMI 3.0 FMU's elements. ``shape_of(element, connector)`` gives a connector's shape
    (default: as declared)."""
    shape_of = shape_of or declared_shapes(doc)
    known = {(e.name, c) for e in doc.elements for c in e.connectors}
    comps = []
    for e in doc.elements:
        reals, integers, strings = {}, {}, {}
        for p in e.parameters:
            names = _element_names(p.name, p.shape)
            if p.type in REAL_TYPES:
                target, conv = reals, float
            elif p.type in INTEGER_TYPES:
                target, conv = integers, int
            else:
                target, conv = strings, str
            try:
                target.update(zip(names, map(conv, p.values)))
            except ValueError:
                raise SspError(f"{path}: component '{e.name}', parameter '{p.name}': a value is not a {p.type} "
                               f"(line {p.line})") from None
        comps.append(Component(e.name, e.source, reals, integers, strings))
    cons = []
    for link in doc.links:
        for elem, conn in (link.start, link.end):
            if (elem, conn) not in known:
                raise SspError(f"{path}: connection {_link_text(link)}: '{elem}' declares no connector '{conn}' "
                               f"(line {link.line})")
        src, ss = _end(path, link, "start", shape_of)
        dst, ds = _end(path, link, "end", shape_of)
        if len(src) != len(dst) or (ss != ds and ss and ds):
            raise SspError(f"{path}: connection {_link_text(link)} joins arrays of different shapes "
                           f"({_shape_text(ss)} and {_shape_text(ds)}; line {link.line})")
        cons += [Connection(f"{link.start[0]}.{a}", f"{link.end[0]}.{b}") for a, b in zip(src, dst)]
    return SystemStructure.of(comps, cons, step=doc.step, stop_time=doc.stop_time)


def check_against_models(doc: Document, path: Path, models: Dict[str, object]) -> Callable[[str, str], Shape]:
    """Every connector and array parameter against its FMU (loaded, not instantiated): the variable exists and
    its dimensions are the FMU's (an FMI 2.0 variable is a scalar). Returns the connectors' shapes, a connector
    without Dimension taking its variable's."""
    shapes: Dict[Tuple[str, str], Shape] = {}
    for e in doc.elements:
        m = models[e.source]
        fmu_shapes = m.shapes

        def fmu_shape(name, e=e, m=m, fmu_shapes=fmu_shapes, what="connector"):
            if name in fmu_shapes:
                return fmu_shapes[name]
            if name in m.variables:
                return ()
            raise SspError(f"{path}: {what} '{e.name}.{name}': the FMU '{m.name}' has no variable '{name}'")

        for c in e.connectors.values():
            want = fmu_shape(c.name)
            v = m.variables.get(element_name(c.name, (1,) * len(want)) if want else c.name)
            if v is not None and c.kind and v.causality != c.kind:
                raise SspError(f"{path}: connector '{e.name}.{c.name}' is of kind {c.kind}, the FMU's variable of "
                               f"causality {v.causality} (line {c.line})")
            if len(c.shape) != len(want) or any(d is not None and d != w for d, w in zip(c.shape, want)):
                said = "has no Dimension (a scalar)" if not c.shape else "is " + "x".join(
                    "?" if d is None else str(d) for d in c.shape)
                raise SspError(f"{path}: connector '{e.name}.{c.name}' {said}, the FMU's variable is "
                               f"{_shape_text(want)} (line {c.line})")
            shapes[(e.name, c.name)] = want
        for p in e.parameters:
            want = fmu_shape(p.name, what="parameter")
            if p.shape != want:
                raise SspError(f"{path}: parameter '{e.name}.{p.name}' is {_shape_text(p.shape)}, the FMU's "
                               f"variable is {_shape_text(want)} (line {p.line})")
    return lambda elem, conn: shapes.get((elem, conn), ())


def declared_models(mds: Dict[str, object]) -> Dict[str, object]:
    """What :func:`check_against_models` needs of each FMU, from its model description alone (fmpy's, arrays
    with their dimensions): an export checks what it wrote without loading the FMUs."""
    from types import SimpleNamespace

    out = {}
    for src, md in mds.items():
        owners = _owners(md)
        out[src] = SimpleNamespace(name=md.modelName, variables={k: o[0] for k, o in owners.items()},
                                   shapes={o[0].name: o[1] for o in owners.values() if o[1]})
    return out


# ----------------------------------------------------------------------------------------------- writing
def _owners(md) -> Dict[str, Tuple[object, Shape, Tuple[int, ...]]]:
    """An FMU's element names -> (variable, its shape, the element's index); a scalar is its own element."""
    out = {}
    for v in md.modelVariables:
        dims = getattr(v, "dimensions", None) or ()
        if any(d.start is None for d in dims):
            raise SspError(f"'{v.name}' of '{md.modelName}' is sized by a structural parameter; the master runs "
                           "arrays of fixed size")
        shape = tuple(int(d.start) for d in dims)
        if shape:
            for i in indices(shape):
                out[element_name(v.name, i)] = (v, shape, i)
        else:
            out[v.name] = (v, (), ())
    return out


def _value_text(kind: str, x) -> str:
    return repr(float(x)) if kind in REAL_TYPES else str(int(x)) if kind in INTEGER_TYPES else str(x)


def ssd2_document(st: SystemStructure, mds: dict, name: str, parameter_set: str, description: str,
                  exchange: str, element_connections: bool = False) -> bytes:
    """The SystemStructure.ssd of ``st`` as SSP 2.0: a connector per connected variable and per output (the
    ``exchange`` component's unconnected outputs left out), an FMI 3.0 array as one connector with its
    dimensions; connections whole-array where a whole array meets a whole array of its shape in order (every
    one by its elements with ``element_connections``), element by element with 1-based indices otherwise; each
    component's values as one inline parameter set, an array as one value list (row-major; elements not set
    keep the FMU's start values). An FMI 2.0 component keeps SSP 1.0's types (``ssc:Real``)."""
    S = sub
    components, connections = list(st.components()), list(st.connections())
    owners = {src: _owners(md) for src, md in mds.items()}
    model_of = {c.name: c.model for c in components}

    def owner(ref: str):
        inst, var = ref.split(".", 1)
        try:
            return inst, owners[model_of[inst]][var]
        except KeyError:
            raise SspError(f"'{ref}': no such variable in the FMU of '{inst}'") from None

    used: Dict[str, set] = {c.name: set() for c in components}
    pairs: Dict[tuple, list] = {}  # (src inst, src var, dst inst, dst var) -> [(src index, dst index)]
    for con in connections:
        (si, (sv, _, sx)), (di, (dv, _, dx)) = owner(con.src), owner(con.dst)
        used[si].add(sv.name)
        used[di].add(dv.name)
        pairs.setdefault((si, sv.name, di, dv.name), []).append((sx, dx))

    root = ssd_root("2.0", f"{name}-{parameter_set}")
    system = S(root, "ssd", "System", name=name, description=description)
    elements = S(system, "ssd", "Elements")
    for c in components:
        md = mds[c.model]
        comp = S(elements, "ssd", "Component", name=c.name, source=c.model, type="application/x-fmu-sharedlibrary")
        conns = S(comp, "ssd", "Connectors")
        for v in md.modelVariables:
            if v.name in used[c.name] or v.causality == "output" and c.name != exchange:
                k = S(conns, "ssd", "Connector", name=v.name, kind=v.causality)
                S(k, "ssc", v.type, **({"unit": v.unit} if v.unit and v.type in REAL_TYPES else {}))
                for d in getattr(v, "dimensions", None) or ():
                    S(k, "ssc", "Dimension", size=int(d.start))
        pb = S(S(comp, "ssd", "ParameterBindings"), "ssd", "ParameterBinding")
        ps = S(S(pb, "ssd", "ParameterValues"), "ssv", "ParameterSet", version="2.0", name=parameter_set)
        plist = S(ps, "ssv", "Parameters")
        # an array's name -> (variable, shape, {index: value}, kind of value), in first-seen order
        arrays: Dict[str, tuple] = {}
        for values, types in ((c.reals, REAL_TYPES), (c.integers, INTEGER_TYPES), (c.strings, ("String",))):
            for ename, value in values.items():
                v, shape, ix = owners[c.model].get(ename, (None, (), ()))
                if v is None:
                    raise SspError(f"'{c.name}.{ename}': no such variable in '{c.model}'")
                if v.type not in types:
                    raise SspError(f"'{c.name}.{ename}': a {v.type} variable given a value of the kind {types[0]}")
                arrays.setdefault(v.name, (v, shape, {}))[2][ix] = value
        for v, shape, given in arrays.values():
            if shape:
                starts = (v.start or "").split()
                vals = [given.get(i, starts[k] if k < len(starts) else 0) for k, i in enumerate(indices(shape))]
            else:
                vals = [given[()]]
            p = S(plist, "ssv", "Parameter", name=v.name)
            if v.type == "String" and len(vals) > 1:  # the SSV schema's form for more than one string
                t = S(p, "ssv", "String")
                for x in vals:
                    S(t, "ssv", "Value", value=str(x))
            else:
                S(p, "ssv", v.type, value=" ".join(_value_text(v.type, x) for x in vals))
            for n in shape:
                S(p, "ssc", "Dimension", size=n)
    cs = S(system, "ssd", "Connections")
    for (si, sv, di, dv), ix in pairs.items():
        s_shape, d_shape = owners[model_of[si]][_first(sv, ix[0][0])][1], owners[model_of[di]][_first(dv, ix[0][1])][1]
        whole = (not element_connections and s_shape and s_shape == d_shape
                 and ix == [(i, i) for i in indices(s_shape)])
        if whole:
            S(cs, "ssd", "Connection", startElement=si, startConnector=sv, endElement=di, endConnector=dv)
            continue
        for sx, dx in ix:
            a = {"startElement": si, "startConnector": sv}
            if sx:
                a["startIndices"] = " ".join(map(str, sx))
            a.update(endElement=di, endConnector=dv)
            if dx:
                a["endIndices"] = " ".join(map(str, dx))
            S(cs, "ssd", "Connection", **a)
    return finish_ssd(root, st)


def _first(var: str, index: Tuple[int, ...]) -> str:
    return element_name(var, index) if index else var
