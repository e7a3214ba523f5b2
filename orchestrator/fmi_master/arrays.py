"""FMI 3.0 arrays, element by element: how the master sees an FMI 3.0 FMU.

The master wires values by name, one bus slot each. An FMI 3.0 array ``W_hat`` with dimensions (25, 2) is seen as
its elements ``W_hat[1,1]`` ... ``W_hat[25,2]`` (1-based, row-major as FMI 3.0 serialises it), the names the FMI 2.0
form of the same FMU has, so a scenario, the wiring and the output files are the same for both versions. An FMI
call reads or writes whole arrays: a list of element names is handed to the FMU as the value references of the
arrays (and scalars) it covers, with nValues the number of names, which needs every array's elements together
and in order (:func:`blocks`); the master's reads and writes are such lists.
"""
from __future__ import annotations

from typing import Dict, List, Sequence, Tuple

import attr

__all__ = ["scalar_view", "blocks", "Element", "indices", "element_name"]

#: an element: the array's value reference, the element's flat (row-major) index and the array's size
Element = Tuple[int, int, int]


def indices(shape: Sequence[int]) -> List[Tuple[int, ...]]:
    """Every index of an array of ``shape``, 1-based, in row-major order."""
    idx = [()]
    for d in shape:
        idx = [i + (k,) for i in idx for k in range(1, d + 1)]
    return idx


def element_name(name: str, index: Tuple[int, ...]) -> str:
    """The master's name of an array's element: ``W_hat[3,2]`` (1-based)."""
    where = ",".join(map(str, index))
    if name.startswith("der(") and name.endswith(")"):  # der(W_hat) -> der(W_hat[1,1])
        return f"der({name[4:-1]}[{where}])"
    return f"{name}[{where}]"


def scalar_view(md) -> Tuple[object, Dict[str, Element], Dict[str, Tuple[int, ...]]]:
    """An FMI 3.0 modelDescription (fmpy's) with every array variable replaced by its elements (start values
    split, the rest of the variable's attributes kept), outputs, derivatives and dependencies element by element;
    each element's (array value reference, flat index, size); and each array's shape, by its name. A variable
    without dimensions is itself."""
    elements: Dict[str, Element] = {}
    shapes: Dict[str, Tuple[int, ...]] = {}
    expanded: Dict[int, List[object]] = {}  # id of an array variable -> its elements
    variables = []
    for v in md.modelVariables:
        if not v.dimensions:
            variables.append(v)
            expanded[id(v)] = [v]
            continue
        if any(d.start is None for d in v.dimensions):
            raise ValueError(f"{v.name}: an array sized by a structural parameter (Dimension valueReference) is not "
                             "supported: the master wires fixed sizes")
        shape = [int(d.start) for d in v.dimensions]
        shapes[v.name] = tuple(shape)
        idx = indices(shape)
        starts = v.start.split() if v.start is not None else [None] * len(idx)
        if len(starts) != len(idx):
            raise ValueError(f"{v.name}: {len(starts)} start values for {len(idx)} elements")
        elems = []
        for k, (i, s) in enumerate(zip(idx, starts)):
            e = attr.evolve(v, name=element_name(v.name, i), start=s, dimensions=[], shape=None)
            elements[e.name] = (v.valueReference, k, len(idx))
            elems.append(e)
        expanded[id(v)] = elems
        variables.extend(elems)
    for v in variables:  # a state derivative names its state's element
        if v.derivative is not None and id(v.derivative) in expanded and v.name in elements:
            v.derivative = expanded[id(v.derivative)][elements[v.name][1]]

    def unknowns(items):
        out = []
        for u in items:
            deps = None
            if u.dependencies is not None:
                deps = [e for d in u.dependencies for e in expanded.get(id(d), [d])]
            for e in expanded.get(id(u.variable), [u.variable]):
                out.append(attr.evolve(u, variable=e, dependencies=deps,
                                       dependenciesKind=None if deps is None else ["dependent"] * len(deps)))
        return out

    view = attr.evolve(md, modelVariables=variables, outputs=unknowns(md.outputs),
                       derivatives=unknowns(md.derivatives), initialUnknowns=unknowns(md.initialUnknowns))
    return view, elements, shapes


def blocks(elements: Dict[str, Element], vr: Dict[str, int], names: Sequence[str]) -> List[int]:
    """The value references an FMI 3.0 call on ``names`` passes (nValues = len(names)): a scalar's own, an
    array's once for all its elements, which must follow each other in order. ValueError when they do not."""
    out: List[int] = []
    k = 0
    while k < len(names):
        e = elements.get(names[k])
        if e is None:
            out.append(vr[names[k]])
            k += 1
            continue
        array_vr, index, size = e
        run = names[k:k + size]
        if index != 0 or len(run) < size or any(elements.get(n) != (array_vr, j, size) for j, n in enumerate(run)):
            raise ValueError(f"'{names[k]}': an FMI 3.0 array is read and written whole, its elements together "
                             "and in order")
        out.append(array_vr)
        k += size
    return out
