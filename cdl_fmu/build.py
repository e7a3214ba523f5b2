"""Build the component FMUs with PythonFMU and check them with fmpy.

Each FMU carries the pure core and the slave layer (``cdl_fmu/core``, ``cdl_fmu/fmi``)
under ``resources/``, so it runs where only Python, NumPy and the FMU exist.
"""
from __future__ import annotations

import shutil
import tempfile
from pathlib import Path
from typing import Iterable, Optional

from .fmi import SLAVES

__all__ = ["build_all", "build_fmu", "build_script", "build_templated", "validate", "PACKAGE_DIR"]

PACKAGE_DIR = Path(__file__).resolve().parent


def _bundle(tmp: Path) -> Path:
    """Copy the parts of cdl_fmu an FMU needs (no caches, no master code) into tmp/cdl_fmu."""
    dest = tmp / "cdl_fmu"
    ignore = shutil.ignore_patterns("__pycache__", "*.pyc")
    dest.mkdir(parents=True)
    shutil.copy2(PACKAGE_DIR / "__init__.py", dest / "__init__.py")
    for sub in ("core", "fmi"):
        shutil.copytree(PACKAGE_DIR / sub, dest / sub, ignore=ignore)
    return dest


def build_fmu(model: str, out_dir: Path, bundle: Optional[Path] = None) -> Path:
    """Build one FMU (model name from :data:`cdl_fmu.fmi.SLAVES`) into out_dir."""
    return build_script(PACKAGE_DIR / "fmi" / f"{SLAVES[model]}.py", Path(out_dir) / f"{model}.fmu", bundle)


def build_script(script: Path, dest: Path, bundle: Optional[Path] = None) -> Path:
    """Build an FMU from any slave script that imports cdl_fmu (e.g. a purpose-built variant).

    The archive is written under a temporary name and renamed, so a failed build never
    leaves a half-written FMU at ``dest``.
    """
    from pythonfmu.builder import FmuBuilder

    dest = Path(dest)
    dest.parent.mkdir(parents=True, exist_ok=True)
    with tempfile.TemporaryDirectory(prefix="cdl_fmu_build_") as tmp:
        b = bundle or _bundle(Path(tmp) / "bundle")
        part = Path(tmp) / dest.name
        FmuBuilder.build_FMU(Path(script), dest=part, project_files=[b])
        shutil.move(str(part), dest)
    return dest


def build_templated(module, class_name: str, new_name: str, appendix: str, dest: Path) -> Path:
    """Build an FMU from a slave module's own source, its class renamed and ``appendix`` added.

    This is how variants of a slave are made (a trained controller, an exchange for n vehicles):
    the slave class must be defined in the script module itself, as in the four base FMUs,
    because PythonFMU 0.7 crashes on the second instantiation of a slave whose class subclasses
    a slave class of another module.
    """
    text = Path(module.__file__).read_text()
    head = f"class {class_name}(Fmi2Slave):"
    if head not in text:  # pragma: no cover - guards the template against edits of the module
        raise RuntimeError(f"{module.__name__} no longer declares '{head}'")
    text = text.replace(head, f"class {new_name}(Fmi2Slave):") + appendix
    stem = "".join("_" + c.lower() if c.isupper() else c for c in new_name).lstrip("_")
    with tempfile.TemporaryDirectory(prefix="cdl_fmu_variant_") as tmp:
        script = Path(tmp) / f"{stem}.py"
        script.write_text(text)
        return build_script(script, dest)


def build_all(out_dir: Path, models: Iterable[str] = tuple(SLAVES)) -> list:
    """Build every FMU into out_dir; returns their paths."""
    with tempfile.TemporaryDirectory(prefix="cdl_fmu_bundle_") as tmp:
        bundle = _bundle(Path(tmp))
        return [build_fmu(m, out_dir, bundle) for m in models]


def validate(path: Path) -> list:
    """Problems fmpy finds in an FMU (schema, names, ModelStructure, start values, units)."""
    from fmpy.validation import validate_fmu

    return list(validate_fmu(str(path)))
