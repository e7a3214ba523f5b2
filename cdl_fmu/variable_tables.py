"""Generate the variable tables of ``docs/variables.md`` from the slaves' declarations.

``python -m cdl_fmu.variable_tables`` prints them; a test (tests/docs/test_docs.py) keeps the page in step. Not part
of the slaves: it is not bundled into an FMU.
"""
from __future__ import annotations

import re

from .slaves import SLAVES
from .slaves.interface import me_states

__all__ = ["tables"]


def _compress(variables):
    """Collapse the element-wise matrix variables W_hat[i,j] into one row."""
    rows, seen = [], set()
    for v in variables:
        m = re.match(r"^([\w(]+)\[(\d+),(\d+)\](\)?)$", v.name)
        if m:
            base = m.group(1)
            if base in seen:
                continue
            seen.add(base)
            desc = v.description.split(", neuron")[0].replace("[1,1]", "[i,j]")
            units = "N (j=1), N.m (j=2)" if not base.startswith("der(") else "N/s (j=1), N.m/s (j=2)"
            rows.append((f"{base}[i,j]{m.group(4) or ''}", v.causality, units,
                         f"{desc}; 25 x 2, i = neuron 1..25 (omega index fastest), j = 1 for v, 2 for omega",
                         "" if v.causality == "local" else "0"))
        else:
            if v.causality in ("output", "local"):
                start = ""
            else:
                start = f"{v.start:g}" if v.type == "Real" else f'"{v.start}"'
            rows.append((v.name, v.causality, v.unit or "-", v.description, start))
    return rows


def tables() -> str:
    import importlib

    out = []
    for model, stem in SLAVES.items():
        mod = importlib.import_module(f"cdl_fmu.slaves.{stem}")
        cls = getattr(mod, model)
        out.append(f"## {model}\n\n{cls.description}.\n")
        out.append("| name | causality | unit | meaning | default |")
        out.append("|---|---|---|---|---|")
        states = me_states(model)
        extra = [*states.locals, *states.derivatives()]
        rows = _compress(mod.VARIABLES) + [(n, "local (native: model exchange)", *rest)
                                           for n, _, *rest in _compress(extra)]
        for r in rows:
            out.append("| " + " | ".join(str(c).replace("|", "\\|") for c in r) + " |")
        out.append("")
    return "\n".join(out)


if __name__ == "__main__":  # pragma: no cover
    print(tables())
