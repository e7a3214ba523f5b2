"""The layers: what each package may import (docs/architecture.md, Layers); above all the master is its own
layer: its modules (a general FMI master: loading, the system's structure, execution,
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
    f.write_text("def f():\n    from ..scenario import builtin\n    import orchestrator.fleet\n"
                 "    from .loader import x\n")
    assert [n for n, _ in _imports(f)] == ["scenario", "fleet", "fmi_master"]


ROOT = HERE.parent
#: what each package of ours may import of ours (docs/architecture.md, Layers); a package always imports itself
MAY_IMPORT = {
    "cdl_fmu.core": set(),
    "cdl_fmu.toolchain": set(),
    "cdl_fmu.files": set(),
    "cdl_fmu.archive": {"cdl_fmu.files"},
    "cdl_fmu.slaves": {"cdl_fmu.core"},
    "cdl_fmu.native": {"cdl_fmu.toolchain"},
    "cdl_fmu.fmi_layer": {"cdl_fmu.toolchain", "cdl_fmu.archive", "cdl_fmu.native", "cdl_fmu.slaves"},
    "cdl_fmu.results": {"cdl_fmu.core", "cdl_fmu.slaves"},
    "cdl_fmu.monolithic": {"cdl_fmu.core", "cdl_fmu.results"},
    "cdl_fmu.build": {"cdl_fmu.slaves", "cdl_fmu.fmi_layer", "cdl_fmu.archive", "cdl_fmu.files"},
    "cdl_fmu.variable_tables": {"cdl_fmu.slaves"},
    "cdl_fmu": set(),  # the package's __init__, and any module of cdl_fmu not listed here
    "orchestrator.fmi_master": {"cdl_fmu.toolchain"},
}
PACKAGES = sorted(MAY_IMPORT, key=len, reverse=True)


def _package(module: str):
    """The entry of MAY_IMPORT a module belongs to (None: the application, which may import anything)."""
    return next((p for p in PACKAGES if module == p or module.startswith(p + ".")), None)


def _project_imports(path: Path, module: str):
    """Every module of ours ``path`` (the module ``module``) imports, relative imports resolved, as (name, line)."""
    package = module if path.name == "__init__.py" else module.rsplit(".", 1)[0]
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.Import):
            names = [a.name for a in node.names]
        elif isinstance(node, ast.ImportFrom):
            base = node.module or ""
            if node.level:
                parts = package.split(".")[:len(package.split(".")) - node.level + 1]
                base = ".".join(parts + ([node.module] if node.module else []))
            names = [f"{base}.{a.name}" for a in node.names]
        else:
            continue
        for name in names:
            if name.split(".")[0] in ("cdl_fmu", "orchestrator"):
                yield name, node.lineno


def test_every_package_imports_only_what_the_architecture_allows():
    wrong, seen = [], set()
    for path in sorted((ROOT / "cdl_fmu").rglob("*.py")) + sorted((ROOT / "orchestrator").rglob("*.py")):
        module = ".".join(path.relative_to(ROOT).with_suffix("").parts).removesuffix(".__init__")
        source = _package(module)
        if source is None:
            continue
        seen.add(source)
        for name, line in _project_imports(path, module):
            target = _package(name) or name
            if target != source and target not in MAY_IMPORT[source]:
                wrong.append(f"{path.relative_to(ROOT)}:{line} imports {name}")
    assert not wrong, wrong
    assert seen == set(MAY_IMPORT), set(MAY_IMPORT) - seen


def test_the_package_rule_would_see_a_wrong_import(tmp_path):
    f = tmp_path / "m.py"
    f.write_text("def f():\n    from ..fmi_layer import x\n    from . import kernels\n    import orchestrator.cli\n")
    found = [n for n, _ in _project_imports(f, "cdl_fmu.core.m")]
    assert found == ["cdl_fmu.fmi_layer.x", "cdl_fmu.core.kernels", "orchestrator.cli"]
    assert [_package(n) for n in found] == ["cdl_fmu.fmi_layer", "cdl_fmu.core", None]
    init = tmp_path / "__init__.py"  # a package's own relative imports start from the package itself
    init.write_text("from . import calls\nfrom .. import toolchain\nfrom ..native import generated_headers\n")
    found = [n for n, _ in _project_imports(init, "cdl_fmu.fmi_layer")]
    assert found == ["cdl_fmu.fmi_layer.calls", "cdl_fmu.toolchain", "cdl_fmu.native.generated_headers"]


def _module_graph():
    """Every module of ours -> the modules of ours it imports (lazy imports too; ``from package import name`` counts
    as an import of the submodule when ``name`` is one)."""
    modules = {}
    for path in sorted((ROOT / "cdl_fmu").rglob("*.py")) + sorted((ROOT / "orchestrator").rglob("*.py")):
        modules[".".join(path.relative_to(ROOT).with_suffix("").parts).removesuffix(".__init__")] = path
    graph = {}
    for module, path in modules.items():
        targets = set()
        for name, _ in _project_imports(path, module):
            while name and name not in modules:  # "pkg.mod.func" -> "pkg.mod"
                name = name.rpartition(".")[0]
            if name and name != module:
                targets.add(name)
        graph[module] = targets
    return graph


def _cycles(graph, inside):
    """The import cycles among the modules of one package (``inside(module)``), each as a list of modules."""
    nodes = [m for m in graph if inside(m)]
    found, state = [], {}

    def visit(m, stack):
        state[m] = "open"
        stack.append(m)
        for t in sorted(graph[m]):
            if not inside(t):
                continue
            if state.get(t) == "open":
                found.append(stack[stack.index(t):] + [t])
            elif t not in state:
                visit(t, stack)
        stack.pop()
        state[m] = "done"

    for m in nodes:
        if m not in state:
            visit(m, [])
    return found


def test_no_package_has_an_import_cycle():
    """Inside each package (the master, the application, the core, the FMI layer, ...) the modules import one another
    without a cycle, lazy imports included; a package's __init__ (its face) may import its modules."""
    graph = _module_graph()
    packages = sorted({m.rpartition(".")[0] for m in graph if "." in m} | {"cdl_fmu", "orchestrator"})
    wrong = {}
    for package in packages:
        def inside(m, p=package):
            return m.rpartition(".")[0] == p and m != p

        cycles = _cycles(graph, inside)
        if cycles:
            wrong[package] = cycles
    assert not wrong, wrong


def test_the_cycle_check_would_see_one():
    graph = {"p.a": {"p.b"}, "p.b": {"p.c"}, "p.c": {"p.a"}, "p.d": {"p.a"}}
    assert _cycles(graph, lambda m: m.startswith("p.")) == [["p.a", "p.b", "p.c", "p.a"]]
