"""Build the component FMUs with PythonFMU, give them our FMI binary, and check them with fmpy.

Each FMU carries the pure core and the slave layer (``cdl_fmu/core``, ``cdl_fmu/slaves``) under
``resources/`` as a package named after a hash of its sources, ``cdl_fmu_<hash>``, with the
imports rewritten to that name: two builds loaded in one process never share modules, and an
FMU never picks up an installed ``cdl_fmu``. PythonFMU builds the archive; then
:mod:`cdl_fmu.fmi_layer` replaces its C++ wrapper by our own FMI 2.0 binary (Linux; elsewhere,
or without a C compiler, PythonFMU's stays), and :mod:`cdl_fmu.archive` gives the FMU its content GUID
and rewrites it reproducibly (the same sources give the same bytes).
"""
from __future__ import annotations

import hashlib
import re
import shutil
import sys
import tempfile
from pathlib import Path
from typing import Iterable, Optional

from .files import atomic_path
from .slaves import SLAVES

__all__ = ["build_all", "build_fmu", "build_script", "build_templated", "validate", "PACKAGE_DIR", "bundle_name",
           "check_flavour", "native_binaries", "NoNativeFlavour"]

PACKAGE_DIR = Path(__file__).resolve().parent
_IMPORT = re.compile(r"^(\s*)(from|import)(\s+)cdl_fmu(?=[.\s])", re.MULTILINE)


def _bundle_files():
    yield PACKAGE_DIR / "__init__.py"
    for sub in ("core", "slaves"):
        yield from sorted((PACKAGE_DIR / sub).glob("*.py"))


def bundle_name() -> str:
    """``cdl_fmu_<hash>``: the bundled package's name, from its sources and PythonFMU's version."""
    import pythonfmu

    h = hashlib.sha256(pythonfmu.__version__.encode())
    for f in _bundle_files():
        h.update(f.relative_to(PACKAGE_DIR).as_posix().encode())
        h.update(f.read_bytes())
    return f"cdl_fmu_{h.hexdigest()[:12]}"


def rename_imports(text: str, package: str) -> str:
    """``from cdl_fmu.x import y`` -> ``from <package>.x import y`` (import statements only)."""
    return _IMPORT.sub(lambda m: f"{m.group(1)}{m.group(2)}{m.group(3)}{package}", text)


def _bundle(tmp: Path) -> Path:
    """Copy the parts of cdl_fmu an FMU needs (no caches, no master code) into tmp/cdl_fmu_<hash>,
    with its imports renamed."""
    name = bundle_name()
    dest = Path(tmp) / name
    for f in _bundle_files():
        target = dest / f.relative_to(PACKAGE_DIR)
        target.parent.mkdir(parents=True, exist_ok=True)
        target.write_text(rename_imports(f.read_text(), name))
        shutil.copystat(f, target)
    return dest


def build_fmu(model: str, out_dir: Path, bundle: Optional[Path] = None, binary=None, quiet: bool = False,
              flavour: str = "python", fmi_version: int = 2) -> Path:
    """Build one FMU (model name from :data:`cdl_fmu.slaves.SLAVES`) into out_dir, of a flavour of
    :data:`cdl_fmu.slaves.FLAVOURS` and an FMI version (3: native only)."""
    return build_script(PACKAGE_DIR / "slaves" / f"{SLAVES[model]}.py", Path(out_dir) / f"{model}.fmu", bundle,
                        binary=binary, quiet=quiet, flavour=flavour, fmi_version=fmi_version)


class NoNativeFlavour(ValueError):
    """The native flavour of an FMU that has none (or a flavour that does not exist)."""


def check_flavour(flavour: str, model: Optional[str] = None, fmi_version: int = 2) -> None:
    """One line when a flavour does not exist, ``model`` has no FMU of that flavour, or the flavour has no FMU of
    that FMI version (PythonFMU's are FMI 2.0)."""
    from .fmi_layer import FMI_VERSIONS
    from .slaves import FLAVOURS, has_native

    if flavour not in FLAVOURS:
        raise NoNativeFlavour(f"flavour {flavour!r} does not exist (known: {', '.join(FLAVOURS)})")
    if fmi_version not in FMI_VERSIONS:
        raise NoNativeFlavour(f"FMI version {fmi_version!r} does not exist here (known: 2, 3)")
    if fmi_version == 3 and flavour != "native":
        raise NoNativeFlavour("FMI 3.0 FMUs are native only (PythonFMU builds FMI 2.0): use --flavour native")
    if flavour == "native" and model is not None and not has_native(model):
        raise NoNativeFlavour(f"{model} has no native flavour (native: {', '.join(SLAVES)} and their variants)")


def native_binaries(dest_dir: Path, quiet: bool = False, fmi_version: int = 2) -> dict:
    """The native FMU binary for every platform this machine can compile for: linux64 (FMI 3.0: x86_64-linux) with
    the system compiler (required), win64 (x86_64-windows) with mingw-w64 and, FMI 3.0 only, aarch64-linux with
    Debian's cross compiler (those not installed are named in one line, with the packages that bring them)."""
    from . import fmi_layer

    out, skipped = {}, []
    for folder, target in fmi_layer.native_targets(fmi_version).items():
        path = fmi_layer.compile_native(folder, Path(dest_dir) / folder, fmi_version)
        if path is not None:
            out[folder] = path
        elif target["cc"] is None:
            raise fmi_layer.LayerBuildError("no C compiler found (set CC): the native FMUs need one")
        else:
            skipped.append(target | {"folder": folder})
    if skipped and not quiet:
        print(f"cdl-fmu: {', '.join(t['folder'] for t in skipped)} skipped: no "
              f"{', '.join(t['cc'] for t in skipped)} (Debian: apt-get install "
              f"{' '.join(t['package'] for t in skipped)})", file=sys.stderr)
    return out


def build_script(script: Path, dest: Path, bundle: Optional[Path] = None, binary=None, quiet: bool = False,
                 flavour: str = "python", fmi_version: int = 2) -> Path:
    """Build an FMU from any slave script that imports cdl_fmu (e.g. a purpose-built variant).

    The script's ``cdl_fmu`` imports are renamed to the bundle's name. The archive is written
    under a temporary name and renamed, so a failed build never leaves a half-written FMU at
    ``dest``. ``binary``: the compiled layer (python flavour), or the native binaries by platform
    folder (native flavour); compiled here when not given. A native FMU takes PythonFMU's modelDescription
    (the same declarations) and nothing else of its archive.
    """
    from pythonfmu.builder import FmuBuilder

    from . import archive, fmi_layer

    check_flavour(flavour, fmi_version=fmi_version)
    script, dest = Path(script), Path(dest)
    dest.parent.mkdir(parents=True, exist_ok=True)
    with tempfile.TemporaryDirectory(prefix="cdl_fmu_build_") as tmp:
        b = bundle or _bundle(Path(tmp) / "bundle")
        source = Path(tmp) / "script" / script.name
        source.parent.mkdir()
        text = rename_imports(script.read_text(), b.name)
        source.write_text(text)
        part = Path(tmp) / dest.name
        sys.path.insert(0, str(b.parent))  # PythonFMU imports the script to write the modelDescription
        try:
            FmuBuilder.build_FMU(source, dest=part, project_files=[b])
        finally:
            sys.path.remove(str(b.parent))
            _forget(b.name, script.stem)  # PythonFMU imported them from folders that are about to go
        members = archive.read_members(part)
        from xml.etree import ElementTree

        model = ElementTree.fromstring(members["modelDescription.xml"]).get("modelName")
        defined_by, late = {}, None
        if flavour == "native":
            check_flavour(flavour, model)
            binaries = binary if binary is not None else native_binaries(Path(tmp) / "native", quiet=quiet,
                                                                         fmi_version=fmi_version)
            defined_by, late = fmi_layer.native_archive_members(members, binaries, fmi_version)
        else:
            if binary is None:
                binary = fmi_layer.compile_binary(Path(tmp) / "native", quiet=quiet)
            if binary is not None:
                digest = hashlib.sha256((b.name + text).encode()).hexdigest()[:12]
                defined_by, late = fmi_layer.archive_members(members, binary, package=b.name,
                                                            module=f"_cdlfmu_{script.stem}_{digest}",
                                                            script=script.name, class_name=model)
        archive.finalize(part, members, defined_by, late)
        if fmi_version == 3:  # FMI-LS-REF: the reference results, made by running the FMU
            from .fmi_layer.fmi3 import add_reference

            add_reference(part)
        with atomic_path(Path(dest)) as final:  # into dest's own folder, never across file systems
            shutil.copyfile(part, final)
    return dest


def _forget(package: str, stem: str) -> None:
    """Drop the modules that PythonFMU's build imported: the bundle's and the script's (by its stem)."""
    for key in [k for k in sys.modules if k in (package, stem) or k.startswith(package + ".")]:
        del sys.modules[key]


def build_templated(module, class_name: str, new_name: str, appendix: str, dest: Path, flavour: str = "python",
                    fmi_version: int = 2) -> Path:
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
        return build_script(script, dest, flavour=flavour, fmi_version=fmi_version)


def build_all(out_dir: Path, models: Iterable[str] = tuple(SLAVES), quiet: bool = False,
              flavour: str = "python", fmi_version: int = 2) -> list:
    """Build every FMU of a flavour and FMI version into out_dir (one bundle and one compiled binary for all);
    returns their paths."""
    from . import fmi_layer

    check_flavour(flavour, fmi_version=fmi_version)
    for m in models:
        check_flavour(flavour, m)
    with tempfile.TemporaryDirectory(prefix="cdl_fmu_bundle_") as tmp:
        bundle = _bundle(Path(tmp))
        if flavour == "native":
            binary = native_binaries(Path(tmp) / "native", quiet=quiet, fmi_version=fmi_version)
        else:
            binary = fmi_layer.compile_binary(Path(tmp) / "native", quiet=quiet)
        return [build_fmu(m, out_dir, bundle, binary=binary, quiet=quiet, flavour=flavour, fmi_version=fmi_version)
                for m in models]


def validate(path: Path) -> list:
    """Problems fmpy finds in an FMU (schema, names, ModelStructure, start values, units)."""
    from fmpy.validation import validate_fmu

    return list(validate_fmu(str(path)))
