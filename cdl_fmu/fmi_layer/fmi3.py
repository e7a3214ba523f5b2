"""The FMI 3.0 form of a native FMU: its modelDescription, made from the FMI 2.0 one (the same declarations), and
what the FMI 3.0 front of the layer (``fmi3_layer.c``) reads beside the variables.

FMI 3.0 has arrays where FMI 2.0 has one scalar per element: the elements ``W_hat[1,1]`` ... ``W_hat[25,2]``
(consecutive value references, row-major: the last index runs fastest) become one ``Float64`` variable ``W_hat``
with ``<Dimension start="25"/><Dimension start="2"/>``, whose value reference is its first element's. The layer's
table keeps one slot per element, so the binary's model code is the FMI 2.0 one; the configuration file's ``array``
lines tell the FMI 3.0 front how many slots each array's value reference addresses. Every other value reference
stays, and the independent variable ``time`` that FMI 3.0 asks for is appended after the last. Types are FMI 3.0's
(``Float64``, ``Int32``, ``Boolean``, ``String``), the ModelStructure is by value reference, and the root carries
the ``instantiationToken`` where FMI 2.0 has the ``guid``.
"""
from __future__ import annotations

import re
from typing import Dict, List, Tuple
from xml.etree import ElementTree
from xml.sax.saxutils import quoteattr

__all__ = ["model_description", "Array", "arrays_of"]

_TYPES3 = {"Real": "Float64", "Integer": "Int32", "Boolean": "Boolean", "String": "String", "Enumeration": "Int32"}
_ELEMENT = re.compile(r"^(?P<pre>der\()?(?P<base>[A-Za-z_]\w*)\[(?P<idx>\d+(?:,\d+)*)\](?P<post>\))?$")
#: what an array's elements must share (besides the type) to be one FMI 3.0 variable
_SHARED = ("causality", "variability", "initial")


class Array:
    """A run of FMI 2.0 scalars that is one FMI 3.0 array: its name, its first value reference, its shape."""

    def __init__(self, name: str, type_: str, vr: int, shape: Tuple[int, ...], members: List[ElementTree.Element],
                 column_units: List[str]):
        self.name, self.type, self.vr, self.shape, self.members = name, type_, vr, shape, members
        self.column_units = column_units

    @property
    def unit(self):
        """The array's unit: its elements' when they share one, else None."""
        return self.column_units[0] if len(set(self.column_units)) == 1 else None

    @property
    def size(self) -> int:
        n = 1
        for d in self.shape:
            n *= d
        return n


def _type_of(sv: ElementTree.Element) -> ElementTree.Element:
    return next(el for el in sv if el.tag in _TYPES3)


def arrays_of(variables: List[ElementTree.Element]) -> List[Array]:
    """The arrays among a modelDescription's scalars: elements ``base[i,j,...]`` (or ``der(base[i,j])``) of one
    type, unit, causality and variability, with consecutive value references in row-major order covering every
    index of their shape from 1. A run that is not such a block stays scalars."""
    groups: Dict[str, list] = {}
    for sv in variables:
        m = _ELEMENT.match(sv.get("name"))
        if m and bool(m.group("pre")) == bool(m.group("post")):
            key = ("der(%s)" if m.group("pre") else "%s") % m.group("base")
            groups.setdefault(key, []).append((tuple(int(i) for i in m.group("idx").split(",")), sv))
    out = []
    for name, elems in groups.items():
        shape = tuple(max(idx[k] for idx, _ in elems) for k in range(len(elems[0][0])))
        n = 1
        for d in shape:
            n *= d
        first = elems[0][1]
        vr0 = int(first.get("valueReference"))
        t0 = _type_of(first)
        expected = _row_major(shape)
        ok = len(elems) == n and all(
            idx == want and int(sv.get("valueReference")) == vr0 + k and _type_of(sv).tag == t0.tag and
            all(sv.get(a) == first.get(a) for a in _SHARED)
            for k, ((idx, sv), want) in enumerate(zip(elems, expected)))
        # one unit, or one per column (the last index): FMI 3.0 gives an array one unit, so columns of different
        # units leave the array without one and say the columns' units in its description
        by_column: Dict[int, set] = {}
        for idx, sv in elems:
            by_column.setdefault(idx[-1], set()).add(_type_of(sv).get("unit"))
        if ok and all(len(u) == 1 for u in by_column.values()):
            units = [next(iter(by_column[k])) for k in sorted(by_column)]
            out.append(Array(name, t0.tag, vr0, shape, [sv for _, sv in elems], units))
    return out


def _row_major(shape: Tuple[int, ...]) -> List[Tuple[int, ...]]:
    idx = [()]
    for d in shape:
        idx = [i + (k,) for i in idx for k in range(1, d + 1)]
    return idx


def _attrs(pairs) -> str:
    return "".join(f" {k}={quoteattr(str(v))}" for k, v in pairs if v is not None)


def _description(array: Array) -> str:
    """An array's description: what its elements' descriptions share, up to where they name the element (the last
    ", " before they differ); with the columns' units when they differ."""
    ds = [m.get("description") or "" for m in array.members]
    common = ds[0]
    for d in ds[1:]:
        k = 0
        while k < min(len(common), len(d)) and common[k] == d[k]:
            k += 1
        common = common[:k]
    if common != ds[0] and ", " in common:
        common = common[:common.rindex(", ")]
    elif common != ds[0] and common[-1:].isalnum() or common.endswith("_"):  # not a partial word (a_12, a_13)
        common = re.sub(r"\s*\S*$", "", common)
    common = re.sub(r"[\[(][\d,]*$", "", common).strip() or ds[0]  # not a partial index
    if array.unit is None:
        cols = "; ".join(f"column {k} in {u}" for k, u in enumerate(array.column_units, 1))
        common += f" ({cols})"
    return common


def _start(t: ElementTree.Element, a) -> str:
    """A variable's start value: a scalar's own, an array's elements' in order (none unless every one has one)."""
    if a is None:
        return t.get("start")
    starts = [_type_of(m).get("start") for m in a.members]
    return None if None in starts else " ".join(starts)


def model_description(md2: bytes) -> Tuple[bytes, List[Array], int]:
    """The FMI 3.0 modelDescription of a native FMU from its FMI 2.0 one; with its arrays and the value reference
    given to ``time``. The ``instantiationToken`` is left empty (the archive's content token is set later)."""
    root = ElementTree.fromstring(md2)
    variables = root.find("ModelVariables").findall("ScalarVariable")
    arrays = arrays_of(variables)
    first_of = {a.members[0]: a for a in arrays}
    hidden = {sv for a in arrays for sv in a.members[1:]}
    index_vr = {k + 1: int(sv.get("valueReference")) for k, sv in enumerate(variables)}
    array_of_vr = {int(sv.get("valueReference")): a.vr for a in arrays for sv in a.members}
    time_vr = max(int(sv.get("valueReference")) for sv in variables) + 1
    folded = {m for a in arrays for m in a.members[1:]}  # an array's later elements: declared by its first
    declared = [int(sv.get("valueReference")) for sv in variables if sv not in folded]
    if len(set(declared)) != len(declared):  # FMI 3.0: unique across all types (FMI 2.0: per type)
        raise ValueError("value references repeat across types; FMI 3.0 needs them unique")

    def vr3(index: int) -> int:  # the FMI 3.0 variable an FMI 2.0 index (1-based) is part of
        vr = index_vr[index]
        return array_of_vr.get(vr, vr)

    out = ['<?xml version="1.0" encoding="UTF-8"?>\n']
    keep = ("modelName", "description", "author", "version", "copyright", "license", "generationTool",
            "variableNamingConvention")
    out.append("<fmiModelDescription" + _attrs([("fmiVersion", "3.0")] + [(k, root.get(k)) for k in keep[:1]] +
                                            [("instantiationToken", "")] +
                                            [(k, root.get(k)) for k in keep[1:]]) + ">\n")
    me, cs = root.find("ModelExchange"), root.find("CoSimulation")
    common = ("modelIdentifier", "needsExecutionTool", "canBeInstantiatedOnlyOncePerProcess")
    states = [("canGetAndSetFMUState", cs.get("canGetAndSetFMUstate")),
              ("canSerializeFMUState", cs.get("canSerializeFMUstate"))]
    if me is not None:
        out.append("\t<ModelExchange" + _attrs([(k, me.get(k)) for k in common] + states +
                                               [("needsCompletedIntegratorStep", "true")]) + "/>\n")
    out.append("\t<CoSimulation" + _attrs([(k, cs.get(k)) for k in common] + states + [
        ("canHandleVariableCommunicationStepSize", cs.get("canHandleVariableCommunicationStepSize")),
        ("hasEventMode", "false")]) + "/>\n")
    units = root.find("UnitDefinitions")
    bases = {u.get("name"): sorted(u.find("BaseUnit").attrib.items(), key=_base_order)
             for u in (units.findall("Unit") if units is not None else [])}
    bases.setdefault("s", [("s", "1")])  # the unit of time
    out.append("\t<UnitDefinitions>\n")
    for name in sorted(bases):
        out.append(f"\t\t<Unit name={quoteattr(name)}>\n\t\t\t<BaseUnit{_attrs(bases[name])}/>\n\t\t</Unit>\n")
    out.append("\t</UnitDefinitions>\n")
    cats = root.find("LogCategories")
    if cats is not None:
        out.append("\t<LogCategories>\n")
        for c in cats.findall("Category"):
            d = (c.get("description") or "").replace("fmi2", "fmi3")
            out.append(f"\t\t<Category{_attrs([('name', c.get('name')), ('description', d or None)])}/>\n")
        out.append("\t</LogCategories>\n")
    de = dict(root.find("DefaultExperiment").attrib) if root.find("DefaultExperiment") is not None else {}
    de.setdefault("startTime", "0.0")
    de["stopTime"] = repr(REFERENCE_STOP)  # the experiment of the reference results (FMI-LS-REF)
    de.setdefault("stepSize", repr(REFERENCE_STEP))
    order = ("startTime", "stopTime", "tolerance", "stepSize")
    out.append("\t<DefaultExperiment" + _attrs(sorted(de.items(), key=lambda kv: order.index(kv[0]))) + "/>\n")
    out.append("\t<ModelVariables>\n")
    out.append(f'\t\t<Float64 name="time" valueReference="{time_vr}" causality="independent" '
               f'variability="continuous" description="Simulation time" unit="s"/>\n')
    for sv in variables:
        if sv in hidden:
            continue
        t = _type_of(sv)
        a = first_of.get(sv)
        name = a.name if a else sv.get("name")
        typ = _TYPES3[t.tag]
        attrs = [("name", name), ("valueReference", sv.get("valueReference")),
                 ("description", _description(a) if a else sv.get("description")),
                 ("causality", sv.get("causality")), ("variability", sv.get("variability")),
                 ("initial", sv.get("initial"))]
        if typ == "Float64":
            start = _start(t, a)
            attrs += [("start", start), ("unit", a.unit if a else t.get("unit")), ("nominal", t.get("nominal"))]
            if t.get("derivative"):
                attrs.append(("derivative", vr3(int(t.get("derivative")))))
        elif typ in ("Int32", "Boolean"):
            attrs.append(("start", _start(t, a)))
        children = [f'\t\t\t<Dimension start="{d}"/>\n' for d in a.shape] if a else []
        if typ == "String" and t.get("start") is not None:
            children.append(f"\t\t\t<Start value={quoteattr(t.get('start'))}/>\n")
        head = f"\t\t<{typ}{_attrs(attrs)}"
        out.append(head + (">\n" + "".join(children) + f"\t\t</{typ}>\n" if children else "/>\n"))
    out.append("\t</ModelVariables>\n\t<ModelStructure>\n")
    ms = root.find("ModelStructure")

    def unknowns(tag, kind):
        seen: Dict[int, dict] = {}
        el = ms.find(tag)
        for u in (el.findall("Unknown") if el is not None else []):
            v = vr3(int(u.get("index")))
            entry = seen.setdefault(v, {"deps": {}, "has": True})
            # an element without dependencies depends on every input (FMI 2.0), and so does its array
            entry["has"] = entry["has"] and u.get("dependencies") is not None
            deps = (u.get("dependencies") or "").split()
            kinds = (u.get("dependenciesKind") or "").split() or ["dependent"] * len(deps)
            for d, k in zip(deps, kinds):
                dv = vr3(int(d))
                entry["deps"][dv] = k if entry["deps"].get(dv, k) == k else "dependent"
        for v, e in seen.items():
            attrs = [("valueReference", v)]
            if kind != "InitialUnknown" and e["has"]:
                attrs += [("dependencies", " ".join(str(d) for d in e["deps"])),
                          ("dependenciesKind", " ".join(e["deps"].values()) if e["deps"] else None)]
            out.append(f"\t\t<{kind}{_attrs(attrs)}/>\n")

    unknowns("Outputs", "Output")
    unknowns("Derivatives", "ContinuousStateDerivative")
    unknowns("InitialUnknowns", "InitialUnknown")
    out.append("\t</ModelStructure>\n</fmiModelDescription>\n")
    return "".join(out).encode(), arrays, time_vr


_BASE = ("kg", "m", "s", "A", "K", "mol", "cd", "rad", "factor", "offset")


def _base_order(item):
    return _BASE.index(item[0]) if item[0] in _BASE else len(_BASE)


#: FMI-LS-REF: where an FMU carries its reference results (the layered standard's folder under extra/)
LS_REF = "extra/org.fmi-standard.fmi-ls-ref"
#: the default experiment the reference results are of (its stop time written into the FMI 3.0 DefaultExperiment;
#: the step where the FMU declares none), and their interval
REFERENCE_STOP, REFERENCE_STEP, REFERENCE_INTERVAL = 10.0, 1e-3, 0.1

MANIFEST = """<?xml version="1.0" encoding="UTF-8"?>
<fmiReferences
    xmlns:fmi-ls="http://fmi-standard.org/fmi-ls-manifest"
    fmi-ls:fmi-ls-name="org.fmi-standard.fmi-ls-ref"
    fmi-ls:fmi-ls-version="1.0.0-alpha.1"
    fmi-ls:fmi-ls-description="Reference results of the FMU, made by running it at build time">
    <Related type="text/csv" source="{csv}" role="result" description="{description}"/>
</fmiReferences>
"""


def reference_csv(fmu: str) -> str:
    """The FMU's reference results: its scalar outputs over the default experiment (co-simulation, from the
    modelDescription's start and stop time and step, inputs and parameters at their start values), every
    REFERENCE_INTERVAL s, as CSV with every number in %.17g (a rerun of the same FMU gives the same text)."""
    from fmpy import read_model_description, simulate_fmu

    md = read_model_description(fmu)
    outputs = [v.name for v in md.modelVariables if v.causality == "output" and not v.dimensions]
    de = md.defaultExperiment
    r = simulate_fmu(fmu, fmi_type="CoSimulation", start_time=float(de.startTime), stop_time=float(de.stopTime),
                     step_size=float(de.stepSize), output_interval=REFERENCE_INTERVAL, output=outputs)
    lines = [",".join(f'"{n}"' for n in r.dtype.names)]
    lines += [",".join("%.17g" % row[n] for n in r.dtype.names) for row in r]
    return "\n".join(lines) + "\n"


def add_reference(fmu) -> None:
    """Run the FMU's default experiment and put its results and the FMI-LS-REF manifest into the archive (in
    place). The instantiation token was derived from everything else in the archive, of which the results are a
    function, so it stays; the archive stays reproducible."""
    from ..archive import read_members, write_archive

    members = read_members(fmu)
    root = ElementTree.fromstring(members["modelDescription.xml"])
    model, step = root.get("modelName"), float(root.find("DefaultExperiment").get("stepSize"))
    csv = f"{model}_ref.csv"
    members[f"{LS_REF}/{csv}"] = reference_csv(str(fmu)).encode()
    members[f"{LS_REF}/fmi-ls-manifest.xml"] = MANIFEST.format(
        csv=csv, description=f"Scalar outputs of the default experiment ({REFERENCE_STOP:g} s, co-simulation step "
                             f"{step:g} s, every {REFERENCE_INTERVAL:g} s)").encode()
    write_archive(fmu, members)
