"""The SSP 2.0 schemas (``orchestrator/schemas/ssp2``, the standard's own XSDs): validating an SSD and its
parameter sets offline.

An SSD's inline parameter sets sit in an ``xs:any`` of lax content, which the SSD schema does not check; each
``ssv:ParameterSet`` is therefore validated again against the SSV schema, as a ``.ssv`` file is.
"""
from __future__ import annotations

from functools import lru_cache
from pathlib import Path

__all__ = ["NS", "SCHEMAS", "ssd_problem", "ssv_problem"]

#: SSP's namespaces (1.0's, which 2.0 keeps), by their usual prefixes
NS = {
    "ssd": "http://ssp-standard.org/SSP1/SystemStructureDescription",
    "ssc": "http://ssp-standard.org/SSP1/SystemStructureCommon",
    "ssv": "http://ssp-standard.org/SSP1/SystemStructureParameterValues",
}
SCHEMAS = Path(__file__).resolve().with_name("schemas") / "ssp2"
_SSV = f"{{{NS['ssv']}}}ParameterSet"


@lru_cache(maxsize=None)
def _schema(name: str):
    from lxml import etree

    return etree.XMLSchema(etree.parse(str(SCHEMAS / name)))


_PREFIXES = {f"{{{uri}}}": f"{prefix}:" for prefix, uri in NS.items()}


def _first_error(schema) -> str:
    """The schema's first complaint, with the usual prefixes for the SSP namespaces."""
    log = schema.error_log
    e = log[0] if len(log) else None
    if e is None:
        return "not valid"
    message = e.message
    for ns, prefix in _PREFIXES.items():
        message = message.replace(ns, prefix)
    return f"line {e.line}: {message}"


def ssv_problem(root) -> str | None:
    """Why a parameter set (an lxml element) is not valid SSP 2.0 SSV, or None."""
    from lxml import etree

    schema = _schema("SystemStructureParameterValues.xsd")
    if schema.validate(etree.ElementTree(root)):
        return None
    return _first_error(schema)


def ssd_problem(root) -> str | None:
    """Why an SSD (the root lxml element) is not valid SSP 2.0: the SSD schema, then every inline parameter set
    against the SSV schema; None when valid."""
    from copy import deepcopy

    from lxml import etree

    schema = _schema("SystemStructureDescription.xsd")
    if not schema.validate(etree.ElementTree(root)):
        return _first_error(schema)
    for ps in root.iter(_SSV):
        problem = ssv_problem(deepcopy(ps))
        if problem:
            return f"inline parameter set '{ps.get('name')}' (line {ps.sourceline}): {problem}"
    return None
