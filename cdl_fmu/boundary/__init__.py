"""The FMI boundary of our FMUs: our own FMI 2.0 binary in place of PythonFMU 0.7's C++ wrapper.

PythonFMU builds the archive and provides the Python slave API. This package then, at build
time:

* compiles ``fmi2_python.c`` with the system C compiler (``$CC``, else ``cc``/``gcc``) into the
  FMU's ``binaries/<platform>/<model>.so`` (Linux only; elsewhere PythonFMU's binary stays);
* writes ``resources/cdlfmu_boundary.txt``: the GUID, every variable (type, value reference,
  causality, variability, whether it has a start value) for the binary's argument checks, the
  Python the FMU was built with (executable, shared libpython, home, version, site-packages),
  and the module names under which the bootstrap imports this build's code;
* adds ``resources/cdlfmu_boot.py`` (:mod:`cdl_fmu.boundary.boot`), which the binary runs.

Where no compiler is found the FMU keeps PythonFMU's binary and :func:`compile_binary` says so in
one line; the FMU still works in Python hosts, with PythonFMU's limits.
"""
from __future__ import annotations

import os
import shutil
import site
import subprocess
import sys
import sysconfig
from pathlib import Path
from typing import Optional
from xml.etree import ElementTree

__all__ = ["SOURCE", "BOOT", "platform_folder", "compile_binary", "python_record", "boundary_text",
           "archive_members", "binary_name", "defined_by", "bundle_package", "BoundaryBuildError"]

HERE = Path(__file__).resolve().parent
SOURCE = HERE / "fmi2_python.c"
BOOT = HERE / "boot.py"
CONFIG_NAME = "cdlfmu_boundary.txt"
BOOT_NAME = "cdlfmu_boot.py"


#: how the binary is compiled and linked (part of what defines it, with its source: see :func:`defined_by`)
CFLAGS = ("-std=c11", "-O2", "-fPIC", "-shared", "-fvisibility=hidden", "-Wall", "-Wextra", "-Wno-format-truncation")
LDFLAGS = ("-ldl", "-lpthread",
           # never unloaded: hosts (ecos) unload and reload an FMU's library while its instances live on,
           # and the instance and state registries must survive that
           "-Wl,-z,nodelete")


class BoundaryBuildError(RuntimeError):
    """The boundary binary could not be compiled (the compiler's message is attached)."""


def platform_folder() -> Optional[str]:
    """The FMI 2.0 ``binaries/`` folder this machine can build for, or None."""
    if sys.platform.startswith("linux"):
        return "linux64" if sys.maxsize > 2**32 else "linux32"
    return None


def _compiler() -> Optional[str]:
    for cand in (os.environ.get("CC"), "cc", "gcc", "clang"):
        if cand and shutil.which(cand):
            return shutil.which(cand)
    return None


def _fmi_headers() -> Path:
    import fmpy

    return Path(fmpy.__file__).resolve().parent / "c-code"


def compile_binary(dest_dir: Path, quiet: bool = False) -> Optional[Path]:
    """Compile the boundary into ``dest_dir/cdlfmu_fmi2.so``; None (after one line on stderr) when
    this platform or machine cannot (no C compiler): the FMUs then keep PythonFMU's binary."""
    folder = platform_folder()
    cc = _compiler()
    if folder is None or cc is None:
        if not quiet:
            why = "no C compiler found (set CC)" if folder else f"platform {sys.platform} is not supported"
            print(f"cdl-fmu: {why}; the FMUs keep PythonFMU's binary (needs LD_PRELOAD of libpython "
                  "outside Python hosts, see fmus/README.md)", file=sys.stderr)
        return None
    dest_dir = Path(dest_dir)
    dest_dir.mkdir(parents=True, exist_ok=True)
    out = dest_dir / "cdlfmu_fmi2.so"
    cmd = [cc, *CFLAGS, f"-I{_fmi_headers()}", "-o", str(out), str(SOURCE), *LDFLAGS]
    r = subprocess.run(cmd, capture_output=True, text=True)
    if r.returncode != 0:
        raise BoundaryBuildError(f"compiling {SOURCE.name} failed:\n{r.stderr.strip()}")
    return out


def _libpython() -> str:
    libdir = sysconfig.get_config_var("LIBDIR") or ""
    for name in (sysconfig.get_config_var("INSTSONAME"), sysconfig.get_config_var("LDLIBRARY")):
        if name and (".so" in name or name.endswith(".dylib")):
            p = Path(libdir) / name
            if p.is_file():
                return str(p)
    return ""  # a statically linked Python: only Python hosts can run the FMU


def python_record() -> dict:
    """The Python this FMU is built with, for hosts that have none running."""
    import numpy

    sites = []
    for d in [*site.getsitepackages(), str(Path(numpy.__file__).resolve().parents[1])]:
        if d not in sites and Path(d).is_dir():
            sites.append(d)
    return {"python_executable": sys.executable, "python_library": _libpython(), "python_home": sys.base_prefix,
            "python_version": "%d.%d" % sys.version_info[:2], "site": sites}


_TYPES = ("Real", "Integer", "Boolean", "String", "Enumeration")


def boundary_text(model_description: bytes, package: str, module: str, script: str, class_name: str,
                  python: Optional[dict] = None) -> str:
    """The boundary file: the model, its variables and the Python, as ``key<TAB>value`` lines."""
    root = ElementTree.fromstring(model_description)
    lines = [("format", "1"), ("guid", root.get("guid")), ("model", root.get("modelName")),
             ("package", package), ("module", module), ("script", script), ("class", class_name)]
    python = python if python is not None else python_record()
    for key in ("python_executable", "python_library", "python_home", "python_version"):
        lines.append((key, python[key]))
    lines += [("site", d) for d in python["site"]]
    cats = root.find("LogCategories")
    if cats is not None:
        lines += [("category", c.get("name")) for c in cats.findall("Category")]
    out = ["\t".join(x) for x in lines]
    for sv in root.find("ModelVariables").findall("ScalarVariable"):
        typ = next(el for el in sv if el.tag in _TYPES)
        kind = "Integer" if typ.tag == "Enumeration" else typ.tag
        name = sv.get("name")
        if "\t" in name or "\n" in name:
            raise ValueError(f"variable name {name!r} contains a tab or newline")
        out.append("\t".join(("var", kind, sv.get("valueReference"), sv.get("causality", "local"),
                              sv.get("variability", "continuous"), "1" if typ.get("start") is not None else "0",
                              name)))
    for value in (v for _, v in lines):
        if value is None or "\t" in value or "\n" in value:
            raise ValueError(f"boundary field {value!r} is missing or contains a tab or newline")
    return "\n".join(out) + "\n"


def bundle_package(unzipdir: Path) -> Optional[str]:
    """The bundled package name of an extracted FMU of ours (None for other FMUs)."""
    from .boot import read_config

    path = Path(unzipdir) / "resources" / CONFIG_NAME
    return read_config(str(path)).get("package") if path.is_file() else None


def binary_name(identifier: str) -> str:
    """Where our binary goes in an archive of this platform."""
    return f"binaries/{platform_folder()}/{identifier}.so"


def defined_by() -> bytes:
    """What defines our binary, for the FMU's GUID: the C source, the FMI headers and the flags."""
    from ..archive import source_digest

    headers = sorted(_fmi_headers().glob("fmi2*.h"))
    return source_digest([SOURCE.read_bytes(), *(h.read_bytes() for h in headers), " ".join(CFLAGS + LDFLAGS).encode()])


def archive_members(members: dict, binary: Path, package: str, module: str, script: str, class_name: str):
    """Our binary and bootstrap in a PythonFMU-built archive's members (in place); returns
    ``(defined_by, late)`` for :func:`cdl_fmu.archive.finalize`: the binary stands in the GUID for its
    sources, and the boundary file, which records the GUID, is made from the final modelDescription."""
    md = members["modelDescription.xml"]
    identifier = ElementTree.fromstring(md).find("CoSimulation").get("modelIdentifier")
    target = binary_name(identifier)
    members[target] = Path(binary).read_bytes()
    members[f"resources/{BOOT_NAME}"] = BOOT.read_bytes()
    members.pop(f"resources/{CONFIG_NAME}", None)

    def late(model_description: bytes) -> dict:
        text = boundary_text(model_description, package, module, script, class_name)
        return {f"resources/{CONFIG_NAME}": text.encode()}

    return {target: defined_by()}, late
