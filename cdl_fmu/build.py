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

__all__ = ["build_all", "build_fmu", "build_script", "validate", "PACKAGE_DIR"]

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


def build_all(out_dir: Path, models: Iterable[str] = tuple(SLAVES)) -> list:
    """Build every FMU into out_dir; returns their paths."""
    with tempfile.TemporaryDirectory(prefix="cdl_fmu_bundle_") as tmp:
        bundle = _bundle(Path(tmp))
        return [build_fmu(m, out_dir, bundle) for m in models]


def validate(path: Path) -> list:
    """Problems fmpy finds in an FMU (schema, names, ModelStructure, start values, units)."""
    from fmpy.validation import validate_fmu

    return list(validate_fmu(str(path)))
