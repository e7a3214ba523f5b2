"""The master is its own layer: its modules (a general FMI master: loading, the system's structure, execution,
stepping algorithms and plans, the generic observers, the compiled loop, distribution, errors) never import the
CDL application on top of them (scenarios, the fleet, phases, weights, figures, sweeps, SSP, outputs, the API, the
CLI), not even inside a function."""
import ast
from pathlib import Path

import orchestrator
import orchestrator.fmi_master

HERE = Path(orchestrator.__file__).resolve().parent
MASTER = Path(orchestrator.fmi_master.__file__).resolve().parent  # the master's layer (docs/architecture.md)


def _imports(path: Path):
    """The orchestrator modules a master module imports, as (name, line): ``..x`` and ``orchestrator.x`` (the
    application's side), ``orchestrator.fmi_master.x`` and ``.x`` (the master's own, given as ``fmi_master``)."""
    tree = ast.parse(path.read_text())
    for node in ast.walk(tree):
        names = []
        if isinstance(node, ast.ImportFrom):
            if node.level == 1:
                names = ["fmi_master"]
            elif node.level == 2:
                names = [node.module.split(".")[0] if node.module else a.name for a in node.names][:1]
            elif node.module and node.module.startswith("orchestrator."):
                names = [node.module.split(".")[1]]
        elif isinstance(node, ast.Import):
            names = [a.name.split(".")[1] for a in node.names if a.name.startswith("orchestrator.")]
        for name in names:
            yield name, node.lineno


def test_the_master_never_imports_the_application():
    application = {p.stem for p in HERE.glob("*.py")} - {"__init__", "__main__"}
    assert {"scenario", "fleet", "runner", "cli", "api"} <= application
    wrong = [f"{f.name}:{line} imports {name}" for f in sorted(MASTER.glob("*.py")) for name, line in _imports(f)
             if name in application]
    assert not wrong, wrong


def test_the_rule_would_see_a_lazy_import(tmp_path):
    """The check reads imports inside functions too (the master's lazy imports are where a violation hides)."""
    f = tmp_path / "m.py"
    f.write_text("def f():\n    from ..scenario import builtin\n    import orchestrator.fleet\n    from .loader import x\n")
    assert [n for n, _ in _imports(f)] == ["scenario", "fleet", "fmi_master"]
