"""Loading FMU files: checks, safe extraction, the model description, and the binary's library.

Knows fmpy's model description reader and nothing about wiring. Each distinct FMU (by content) is read, checked
and extracted once per process (:func:`load_model`), its binary loaded once per interface
(:meth:`FmuModel.library`); instances come from :func:`orchestrator.fmi_master.instances.instance`. An FMI 3.0
FMU is seen element by element (:mod:`orchestrator.fmi_master.arrays`).
"""
from __future__ import annotations

import atexit
import hashlib
import shutil
import tempfile
import zipfile
from dataclasses import dataclass, field
from functools import cached_property
from pathlib import Path
from typing import Dict, List, Optional, Sequence

from .errors import FmuLoadError
from .pythonfmu_compat import EXTRACTED

__all__ = ["FmuModel", "load_model", "release", "safe_extract", "archive_problem"]


def archive_problem(path: Path, kind: str, member: str) -> Optional[str]:
    """Why ``path`` is not a usable ``kind`` archive (missing, not a zip, no ``member``), or None."""
    if not path.exists():
        return f"no such {kind} file"
    if not zipfile.is_zipfile(path):
        return f"not an {kind} archive (not a zip archive)"
    with zipfile.ZipFile(path) as zf:
        if member not in zf.namelist():
            return f"not an {kind} archive (no {member} in it)"
    return None


def safe_extract(path: Path, dest: Path) -> None:
    """Extract a zip archive only below dest (no absolute paths, drive letters or '..' escapes)."""
    root = dest.resolve()
    with zipfile.ZipFile(path) as zf:
        for info in zf.infolist():
            name = info.filename
            target = (root / name).resolve()
            if "\\" in name or ":" in name or name.startswith("/") or not target.is_relative_to(root):
                raise FmuLoadError(f"{path}: archive member '{name}' would be extracted outside its directory")
        zf.extractall(root)


@dataclass
class FmuModel:
    """One FMU file, read and extracted once; instantiated any number of times."""

    path: Path
    model_description: object
    unzipdir: Path
    vr: Dict[str, int]
    variables: Dict[str, object]
    _tmp: Optional[str] = field(default=None, repr=False)
    #: FMI 3.0: each array element's (array value reference, flat index, size) (orchestrator.fmi_master.arrays)
    elements: Dict[str, tuple] = field(default_factory=dict)
    fmi_version: int = 2
    #: FMI 3.0: each array variable's shape (its Dimension elements), by the array's name
    shapes: Dict[str, tuple] = field(default_factory=dict)
    _libraries: Dict[str, object] = field(default_factory=dict, repr=False)

    @property
    def name(self) -> str:
        return self.model_description.modelName

    @cached_property
    def guid(self) -> str:
        return self.model_description.guid

    @property
    def nx(self) -> int:
        """The number of continuous states (model exchange)."""
        return len(self.model_description.derivatives)

    @cached_property
    def resource_uri(self) -> str:
        """FMI 2.0's resource location: the file URI of the extracted ``resources`` folder."""
        return (self.unzipdir / "resources").as_uri()

    @cached_property
    def resource_path(self) -> str:
        """FMI 3.0's resource path: the extracted ``resources`` folder, with a trailing separator."""
        return str(self.unzipdir / "resources") + "/"

    def library(self, interface: str = "cs"):
        """The binary of an interface (``"cs"``, ``"me"``: each names its model identifier), loaded on first use
        (:func:`orchestrator.fmi_master.library.library`: once per process)."""
        lib = self._libraries.get(interface)
        if lib is None:
            import fmpy

            from .library import library

            md = self.model_description
            kind = md.modelExchange if interface == "me" else md.coSimulation
            if kind is None:
                kind_name = "ModelExchange" if interface == "me" else "CoSimulation"
                raise FmuLoadError(f"{self.path}: declares no {kind_name}")
            folder = fmpy.platform if self.fmi_version == 2 else fmpy.platform_tuple
            binary = self.unzipdir / "binaries" / folder / (kind.modelIdentifier + fmpy.sharedLibraryExtension)
            lib = self._libraries[interface] = library(binary, self.fmi_version)
        return lib

    def require(self, names: Sequence[str], causality: Optional[str] = None) -> None:
        missing = [n for n in names if n not in self.variables]
        if missing:
            raise FmuLoadError(f"{self.path}: FMU '{self.name}' has no variable '{missing[0]}'"
                               + (f" (and {len(missing) - 1} more)" if len(missing) > 1 else ""))
        if causality is not None:
            wrong = [n for n in names if self.variables[n].causality != causality]
            if wrong:
                raise FmuLoadError(f"{self.path}: variable '{wrong[0]}' of '{self.name}' is "
                                   f"{self.variables[wrong[0]].causality}, expected {causality}")

    def vrs(self, names: Sequence[str]) -> List[int]:
        """The value references of an FMI call on ``names`` (FMI 3.0: an array's once for its elements)."""
        if self.fmi_version == 3:
            from .arrays import blocks

            return blocks(self.elements, self.vr, names)
        return [self.vr[n] for n in names]

    def cleanup(self) -> None:
        """Nothing to do before exit: the extraction (and its loaded library) serves the whole
        process and is removed at interpreter exit, after the libraries are unloaded."""

    def _remove(self) -> None:
        if self._tmp:
            shutil.rmtree(self._tmp, ignore_errors=True)
            self._tmp = None


#: content hash -> the model extracted from it: each distinct FMU is extracted (and so loaded) once per
#: process (orchestrator.fmi_master.pythonfmu_compat, workaround 1)
_MODELS: Dict[str, "FmuModel"] = EXTRACTED


def release(model: FmuModel) -> None:
    """Forget an extraction whose binary was never loaded (no instance was made of it): its folder is removed and the
    next :func:`load_model` of its file extracts it again. A model whose library is loaded stays for the process
    (:mod:`~orchestrator.fmi_master.pythonfmu_compat`, workaround 1)."""
    if model._libraries:
        return
    for key, m in list(_MODELS.items()):
        if m is model:
            del _MODELS[key]
    model._remove()


def load_model(path: Path, expected_name: Optional[str] = None, interface: str = "cs") -> FmuModel:
    """Read, check and extract an FMI 2.0 or 3.0 FMU (once per content per process) that has the ``interface``
    (``"cs"``: co-simulation, ``"me"``: model exchange)."""
    path = Path(path)
    digest = None
    if path.is_file():
        digest = hashlib.sha256(path.read_bytes()).hexdigest()
        cached = _MODELS.get(digest)
        if cached is not None:
            if expected_name is not None and cached.name != expected_name:
                raise FmuLoadError(f"{path}: FMU is '{cached.name}', expected '{expected_name}'")
            _check_interface(path, cached.model_description, interface)
            return cached
    model = _load_model(path, expected_name, interface)
    _MODELS[digest] = model
    return model


def _check_interface(path: Path, md, interface: str) -> None:
    if interface == "me":
        if md.modelExchange is None:
            raise FmuLoadError(f"{path}: not a model-exchange FMU (co-simulation only)")
    elif md.coSimulation is None:
        raise FmuLoadError(f"{path}: not a co-simulation FMU (model exchange only)")


def _load_model(path: Path, expected_name: Optional[str] = None, interface: str = "cs") -> FmuModel:
    from fmpy import read_model_description

    problem = archive_problem(path, "FMU", "modelDescription.xml")
    if problem:
        raise FmuLoadError(f"{path}: {problem}")
    with zipfile.ZipFile(path) as zf:
        from xml.etree.ElementTree import ParseError, fromstring

        try:
            version = fromstring(zf.read("modelDescription.xml")).get("fmiVersion")
        except ParseError as exc:
            raise FmuLoadError(f"{path}: modelDescription.xml is not well-formed XML ({exc})") from None
    if version not in ("2.0", "3.0"):
        raise FmuLoadError(f"{path}: FMI version {version}; only FMI 2.0 and 3.0 are supported")
    try:
        md = read_model_description(str(path), validate=False)
    except Exception as exc:  # fmpy raises plain Exceptions for unreadable XML
        raise FmuLoadError(f"{path}: unreadable modelDescription.xml: {' '.join(str(exc).split())}") from None
    elements, shapes = {}, {}
    if version == "3.0":
        from .arrays import scalar_view

        try:
            md, elements, shapes = scalar_view(md)
        except ValueError as exc:
            raise FmuLoadError(f"{path}: {exc}") from None
    _check_interface(path, md, interface)
    if expected_name is not None and md.modelName != expected_name:
        raise FmuLoadError(f"{path}: FMU is '{md.modelName}', expected '{expected_name}'")
    tmp = tempfile.mkdtemp(prefix=f"cdl_fmu_{md.modelName}_")
    try:
        safe_extract(path, Path(tmp))
    except Exception:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    variables = {v.name: v for v in md.modelVariables}
    return FmuModel(path, md, Path(tmp), {n: v.valueReference for n, v in variables.items()}, variables, tmp,
                    elements, 3 if version == "3.0" else 2, shapes=shapes)


def _remove_extractions() -> None:
    """Delete the extracted folders at interpreter exit (the libraries in them stay mapped: nothing is
    read from the folders any more)."""
    for model in list(_MODELS.values()):
        model._remove()
    _MODELS.clear()


atexit.register(_remove_extractions)
