"""How the FMI layer is compiled and gets into an archive: the C sources of each flavour and FMI version, the
compilers (native, mingw-w64, the aarch64 cross compiler), the configuration file ``resources/cdlfmu_layer.txt``
and the members each archive carries. The layer itself is described in :mod:`cdl_fmu.fmi_layer`.

Where no compiler is found a Python-flavour FMU keeps PythonFMU's binary and :func:`compile_binary` says so
in one line; the FMU still works in Python hosts, with PythonFMU's limits.
"""
from __future__ import annotations

import shutil
import site
import subprocess
import sys
import sysconfig
from pathlib import Path
from typing import Optional
from xml.etree import ElementTree

from .. import toolchain
from ..toolchain import BIT_IDENTICAL

__all__ = ["PYTHON_SOURCES", "NATIVE_SOURCES", "NATIVE_SOURCES3", "NATIVE_TARGETS", "NATIVE_TARGETS3", "FMI_VERSIONS",
           "native_targets", "BOOT", "platform_folder", "compile_binary", "compile_native", "cross_compiler",
           "python_record", "layer_config_text", "archive_members", "native_archive_members", "runs_without_python",
           "binary_name", "defined_by", "native_defined_by", "bundle_package", "LayerBuildError"]

HERE = Path(__file__).resolve().parent
NATIVE = HERE.parent / "native"
#: the FMI layer: its version-independent part (the registries and checks, and the calls written once for every
#: FMI version) and the FMI 2.0 front
LAYER = (HERE / "layer.c", HERE / "calls.c", HERE / "fmi2_layer.c")
#: the same parts with the FMI 3.0 front (native FMUs)
LAYER3 = (HERE / "layer.c", HERE / "calls.c", HERE / "fmi3_layer.c")
#: the slave protocol (tables, refresh, the step's checks and substeps, the failure latch), both backends'
PROTOCOL = HERE / "slave.c"
#: the FMI layer and the Python backend (a PythonFMU slave through the CPython stable ABI, python_runtime.c)
PYTHON_SOURCES = (*LAYER, PROTOCOL, HERE / "python_runtime.c", HERE / "backend_python.c")
PYTHON_HEADERS = (HERE / "layer.h", HERE / "slave.h", HERE / "python_runtime.h")
#: the native models, one per file, and the table that finds them (cdl_fmu.native)
MODELS = tuple(NATIVE / f for f in ("models.c", "plant.c", "observer.c", "reference.c", "controller.c", "sensor.c",
                                    "exchange.c"))
#: the FMI layer and the native backend over the C equations
NATIVE_SOURCES = (*LAYER, PROTOCOL, HERE / "backend_native.c", *MODELS, NATIVE / "cdl_core.c")
NATIVE_SOURCES3 = (*LAYER3, *NATIVE_SOURCES[len(LAYER):])
NATIVE_HEADERS = (HERE / "layer.h", HERE / "slave.h", NATIVE / "native_model.h", NATIVE / "cdl_core.h")
BOOT = HERE / "boot.py"
CONFIG_NAME = "cdlfmu_layer.txt"
BOOT_NAME = "cdlfmu_boot.py"


#: how the Python flavour's binary is compiled and linked (part of what defines it, with its sources: see
#: :func:`defined_by`)
CFLAGS = ("-std=c11", "-O2", "-fPIC", "-shared", "-fvisibility=hidden", "-Wall", "-Wextra")
LDFLAGS = ("-ldl", "-lpthread",
           # never unloaded: hosts (ecos) unload and reload an FMU's library while its instances live on,
           # and the instance and state registries must survive that
           "-Wl,-z,nodelete")
#: the native flavour: the arithmetic of the Python core, in its order (cdl_fmu.toolchain.BIT_IDENTICAL)
NATIVE_CFLAGS = ("-std=c99", "-O2", *BIT_IDENTICAL, "-shared", "-fvisibility=hidden", "-Wall", "-Wextra")
#: per platform folder: the compiler to look for, the library suffix, its extra compile and link flags and the
#: Debian package that brings the compiler. The DLL links libgcc statically, is stripped, and gets no build
#: timestamp and no image base hashed from its (temporary) path, so it needs only the system's own DLLs and two
#: builds are byte-identical.
NATIVE_TARGETS = {
    "linux64": {"cc": None, "suffix": ".so", "cflags": ("-fPIC",), "ldflags": ("-lm", "-Wl,-z,nodelete"),
                "package": "gcc"},
    "win64": {"cc": "x86_64-w64-mingw32-gcc", "suffix": ".dll", "cflags": (),
              "ldflags": ("-static-libgcc", "-s", "-Wl,--no-insert-timestamp", "-Wl,--disable-auto-image-base"),
              "package": "gcc-mingw-w64-x86-64"},
}


#: FMI 3.0: platform tuple -> the same fields; the targets of linux64 and win64, and aarch64 Linux, which only
#: FMI 3.0 can name (Debian's cross compiler; its binary runs under qemu-user)
NATIVE_TARGETS3 = {
    "x86_64-linux": NATIVE_TARGETS["linux64"],
    "x86_64-windows": NATIVE_TARGETS["win64"],
    "aarch64-linux": {"cc": "aarch64-linux-gnu-gcc", "suffix": ".so", "cflags": ("-fPIC",),
                      "ldflags": ("-lm", "-Wl,-z,nodelete"), "package": "gcc-aarch64-linux-gnu"},
}
#: the FMI versions of the native FMUs
FMI_VERSIONS = (2, 3)


def native_targets(fmi_version: int = 2) -> dict:
    """The binary folders of a native FMU of an FMI version, with how each is compiled."""
    return NATIVE_TARGETS if fmi_version == 2 else NATIVE_TARGETS3


class LayerBuildError(RuntimeError):
    """The layer's binary could not be compiled (the compiler's message is attached)."""


def platform_folder() -> Optional[str]:
    """The FMI 2.0 ``binaries/`` folder this machine can build for, or None."""
    if sys.platform.startswith("linux"):
        return "linux64" if sys.maxsize > 2**32 else "linux32"
    return None


def _compiler() -> Optional[str]:
    return toolchain.find_compiler()


def _fmi_headers() -> Path:
    import fmpy

    return Path(fmpy.__file__).resolve().parent / "c-code"


def compile_binary(dest_dir: Path, quiet: bool = False) -> Optional[Path]:
    """Compile the layer into ``dest_dir/cdlfmu_fmi2.so``; None (after one line on stderr) when
    this platform or machine cannot (no C compiler): the FMUs then keep PythonFMU's binary."""
    folder = platform_folder()
    cc = _compiler()
    if folder is None or cc is None:
        if not quiet:
            why = "no C compiler found (set CC)" if folder else f"platform {sys.platform} is not supported"
            print(f"cdl-fmu: {why}; the FMUs keep PythonFMU's binary (needs LD_PRELOAD of libpython "
                  "outside Python hosts, see docs/fmus.md)", file=sys.stderr)
        return None
    dest_dir = Path(dest_dir)
    dest_dir.mkdir(parents=True, exist_ok=True)
    out = dest_dir / "cdlfmu_fmi2.so"
    cmd = [cc, *CFLAGS, f"-I{_fmi_headers()}", f"-I{HERE}", "-o", str(out), *map(str, PYTHON_SOURCES), *LDFLAGS]
    r = subprocess.run(cmd, capture_output=True, text=True)
    if r.returncode != 0:
        raise LayerBuildError(f"compiling {LAYER[-1].name} with the Python backend failed:\n{r.stderr.strip()}")
    return out


def cross_compiler(folder: str, fmi_version: int = 2) -> Optional[str]:
    """The compiler of a native target on this machine (None: not installed)."""
    want = native_targets(fmi_version)[folder]["cc"]
    return _compiler() if want is None else shutil.which(want)


def compile_native(folder: str, dest_dir: Path, fmi_version: int = 2) -> Optional[Path]:
    """Compile the FMI layer with the native backend and the C equations for a platform folder (FMI 2.0:
    ``linux64``, ``win64``; FMI 3.0: ``x86_64-linux``, ``x86_64-windows``, ``aarch64-linux``) into ``dest_dir``;
    None when this machine has no compiler for it."""
    target = native_targets(fmi_version)[folder]
    cc = cross_compiler(folder, fmi_version)
    if cc is None:
        return None
    dest_dir = Path(dest_dir)
    dest_dir.mkdir(parents=True, exist_ok=True)
    out = dest_dir / f"cdlfmu_native{target['suffix']}"
    from ..native import generated_headers

    gen = generated_headers(dest_dir / "generated")[0].parent
    cmd = [cc, *NATIVE_CFLAGS, *target["cflags"], f"-I{_fmi_headers()}", f"-I{HERE}", f"-I{NATIVE}", f"-I{gen}", "-o",
           str(out), *map(str, NATIVE_SOURCES if fmi_version == 2 else NATIVE_SOURCES3), *target["ldflags"]]
    r = subprocess.run(cmd, capture_output=True, text=True)
    if r.returncode != 0:
        raise LayerBuildError(f"compiling the native FMU binary for {folder} failed:\n{r.stderr.strip()}")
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


def layer_config_text(model_description: bytes, package: str = "", module: str = "", script: str = "",
                  class_name: str = "", python: Optional[dict] = None, backend: str = "python", fmi3=None) -> str:
    """The layer's configuration file: the model, its variables (with their start values) and, for the Python backend,
    the Python and the modules to import; ``key<TAB>value`` lines. ``fmi3``: ``(arrays, time_vr)`` of an FMI 3.0
    FMU (:func:`cdl_fmu.fmi_layer.fmi3.model_description`), whose table is the FMI 2.0 modelDescription's."""
    root = ElementTree.fromstring(model_description)
    lines = [("format", "2"), ("guid", root.get("guid")), ("model", root.get("modelName")), ("backend", backend)]
    if root.find("ModelExchange") is not None:
        lines.append(("interface", "me"))  # the binary serves model exchange too
    if fmi3 is not None:
        lines.append(("fmi", "3"))
    if backend == "python":
        lines += [("package", package), ("module", module), ("script", script), ("class", class_name)]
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
        name, start = sv.get("name"), typ.get("start")
        for field in (name, start or ""):
            if "\t" in field or "\n" in field:
                raise ValueError(f"variable {name!r}: a name or start value contains a tab or newline")
        out.append("\t".join(("var", kind, sv.get("valueReference"), sv.get("causality", "local"),
                              sv.get("variability", "continuous"), "1" if start is not None else "0",
                              start if start is not None else "-", name)))
    if fmi3 is not None:
        arrays, time_vr = fmi3
        out.append("\t".join(("var", "Real", str(time_vr), "independent", "continuous", "0", "-", "time")))
        out += ["\t".join(("array", a.type, str(a.vr), str(a.size))) for a in arrays]
    for value in (v for _, v in lines):
        if value is None or "\t" in value or "\n" in value:
            raise ValueError(f"configuration field {value!r} is missing or contains a tab or newline")
    return "\n".join(out) + "\n"


def bundle_package(unzipdir: Path) -> Optional[str]:
    """The bundled package name of an extracted FMU of ours (None for other FMUs)."""
    from .boot import read_config

    path = Path(unzipdir) / "resources" / CONFIG_NAME
    return read_config(str(path)).get("package") if path.is_file() else None


def runs_without_python(unzipdir: Path) -> bool:
    """Whether an extracted FMU is a native FMU of ours (our FMI layer over the C equations): no Python runs in
    its calls, so none can leave a Python error set (which a master must check after calls into FMUs that carry
    PythonFMU's binary)."""
    from .boot import read_config

    path = Path(unzipdir) / "resources" / CONFIG_NAME
    return path.is_file() and read_config(str(path)).get("backend") == "native"


def binary_name(identifier: str) -> str:
    """Where our binary goes in an archive of this platform."""
    return f"binaries/{platform_folder()}/{identifier}.so"


def defined_by() -> bytes:
    """What defines the Python flavour's binary, for the FMU's GUID: the C sources, the FMI headers, the flags."""
    return _digest(PYTHON_SOURCES + PYTHON_HEADERS, CFLAGS + LDFLAGS)


def native_defined_by(folder: str, fmi_version: int = 2) -> bytes:
    """What defines a native binary: the C sources and headers, the FMI headers, the target's flags."""
    from ..native.ziggurat import header_text

    t = native_targets(fmi_version)[folder]
    sources = NATIVE_SOURCES if fmi_version == 2 else NATIVE_SOURCES3
    return _digest(sources + NATIVE_HEADERS, NATIVE_CFLAGS + t["cflags"] + t["ldflags"] + (folder,),
                   header_text().encode(), fmi_version=fmi_version)


def _digest(files, flags, *generated: bytes, fmi_version: int = 2) -> bytes:
    from ..archive import source_digest

    headers = sorted(_fmi_headers().glob(f"fmi{fmi_version}*.h"))
    return source_digest([*(f.read_bytes() for f in files), *(h.read_bytes() for h in headers), *generated,
                          " ".join(flags).encode()])


def archive_members(members: dict, binary: Path, package: str, module: str, script: str, class_name: str):
    """Our binary and bootstrap in a PythonFMU-built archive's members (in place); returns
    ``(defined_by, late)`` for :func:`cdl_fmu.archive.finalize`: the binary stands in the GUID for its
    sources, and the configuration file, which records the GUID, is made from the final modelDescription."""
    md = members["modelDescription.xml"]
    identifier = ElementTree.fromstring(md).find("CoSimulation").get("modelIdentifier")
    target = binary_name(identifier)
    members[target] = Path(binary).read_bytes()
    members[f"resources/{BOOT_NAME}"] = BOOT.read_bytes()
    members.pop(f"resources/{CONFIG_NAME}", None)

    def late(model_description: bytes) -> dict:
        text = layer_config_text(model_description, package, module, script, class_name)
        return {f"resources/{CONFIG_NAME}": text.encode()}

    return {target: defined_by()}, late


#: the FMI 2.0.4 build description of a native FMU's sources/ (read by tools that compile FMUs, and by fmpy)
#: (FMI 2.0.4 takes the FMI 3.0 build description; the modelDescription lists the files too, FMI 2.0's way)
BUILD_DESCRIPTION = """<?xml version="1.0" encoding="UTF-8"?>
<fmiBuildDescription fmiVersion="3.0">
  <BuildConfiguration modelIdentifier="{identifier}">
    <SourceFileSet language="C99">
{files}    </SourceFileSet>
  </BuildConfiguration>
</fmiBuildDescription>
"""


def _with_source_files(md: bytes, names) -> bytes:
    """The modelDescription with ``<SourceFiles>`` in its ``<CoSimulation>`` element (the rest byte for byte)."""
    import re

    m = re.search(rb"(<CoSimulation\b[^>]*?)\s*/>", md)
    if m is None:
        raise ValueError("the modelDescription has no empty CoSimulation element")
    files = b"".join(b'\n\t\t\t<File name="%s"/>' % n.encode() for n in names)
    block = m.group(1) + b">\n\t\t<SourceFiles>" + files + b"\n\t\t</SourceFiles>\n\t</CoSimulation>"
    return md[:m.start()] + block + md[m.end():]


#: the attributes of ``<CoSimulation>`` that ``<ModelExchange>`` has too (FMI 2.0, section 3.3.1)
_ME_ATTRIBUTES = ("modelIdentifier", "needsExecutionTool", "canBeInstantiatedOnlyOncePerProcess",
                  "canNotUseMemoryManagementFunctions", "canGetAndSetFMUstate", "canSerializeFMUstate")


def _xml_attr(value: str) -> str:
    from xml.sax.saxutils import quoteattr

    return quoteattr(value)


def _with_units(md: bytes, units: set) -> bytes:
    """The modelDescription's ``<UnitDefinitions>`` with ``units`` too, written as the slaves' modelDescription
    writes them (sorted by name, base-unit exponents in FMI's order)."""
    import re

    from ..slaves.interface import BASE_UNITS, UNITS

    m = re.search(rb"\t<UnitDefinitions>\n.*?\t</UnitDefinitions>\n", md, re.S)
    have = set(re.findall(rb'<Unit name="([^"]*)"', m.group(0))) if m else set()
    names = sorted({n.decode() for n in have} | set(units))
    out = ["\t<UnitDefinitions>\n"]
    for u in names:
        exps = " ".join(f'{k}="{UNITS[u][k]}"' for k in BASE_UNITS if UNITS[u].get(k))
        out.append(f'\t\t<Unit name="{u}">\n\t\t\t<BaseUnit{" " + exps if exps else ""}/>\n\t\t</Unit>\n')
    out.append("\t</UnitDefinitions>\n")
    block = "".join(out).encode()
    if m:
        return md[:m.start()] + block + md[m.end():]
    at = md.index(b"\t<LogCategories")
    return md[:at] + block + md[at:]


def _with_model_exchange(md: bytes) -> bytes:
    """The modelDescription with FMI 2.0 Model Exchange beside co-simulation, the same binary serving both
    (the same modelIdentifier): ``<ModelExchange>`` before ``<CoSimulation>``, the model's continuous states
    (:data:`cdl_fmu.slaves.interface.ME_STATES`) with their ``der(...)`` variables appended to the variables (so that
    every existing value reference stays), ``ModelStructure/Derivatives``, and the new locals in
    ``InitialUnknowns``. The rest stays byte for byte."""
    import re

    from ..slaves.interface import UNITS, me_states

    root = ElementTree.fromstring(md)
    cs = root.find("CoSimulation")
    attrs = " ".join(f"{k}={_xml_attr(cs.get(k))}" for k in _ME_ATTRIBUTES if cs.get(k) is not None)
    me = f'<ModelExchange {attrs} completedIntegratorStepNotNeeded="false">'.encode()
    files = cs.find("SourceFiles")
    if files is not None:
        me += b"\n\t\t<SourceFiles>" + b"".join(b'\n\t\t\t<File name="%s"/>' % f.get("name").encode() for f in files)
        me += b"\n\t\t</SourceFiles>\n\t</ModelExchange>"
    else:
        me = me[:-1] + b"/>"
    at = md.index(b"<CoSimulation")
    md = md[:at] + me + b"\n\t" + md[at:]

    states = me_states(root.get("modelName"))
    variables = root.find("ModelVariables").findall("ScalarVariable")
    index = {sv.get("name"): k + 1 for k, sv in enumerate(variables)}
    vr = len(variables)  # value references follow the declaration order (PythonFMU's, kept by the build)
    new, initial = [], []

    def declare(v, extra=""):
        nonlocal vr
        if v.unit not in UNITS:
            raise ValueError(f"unit {v.unit!r} of {v.name} has no base units in cdl_fmu.slaves.interface.UNITS")
        new.append(f'\t\t<ScalarVariable name={_xml_attr(v.name)} valueReference="{vr}" '
                   f'description={_xml_attr(v.description)} causality="local" variability="continuous">\n'
                   f'\t\t\t<Real unit="{v.unit}"{extra}/>\n\t\t</ScalarVariable>\n')
        vr += 1
        index[v.name] = len(index) + 1
        initial.append(index[v.name])

    for v in states.locals:
        declare(v)
    derivatives = []
    for name, d in zip(states.states, states.derivatives()):
        declare(d, f' derivative="{index[name]}"')
        derivatives.append(index[d.name])
    if new:
        md = _with_units(md, {v.unit for v in [*states.locals, *states.derivatives()]})
        at = md.index(b"\t</ModelVariables>")
        md = md[:at] + "".join(new).encode() + md[at:]
        block = b"".join(b'\n\t\t\t<Unknown index="%d"/>' % k for k in derivatives)
        md = md.replace(b"\t\t</Outputs>", b"\t\t</Outputs>\n\t\t<Derivatives>" + block + b"\n\t\t</Derivatives>", 1)
        unknowns = b"".join(b'\t\t\t<Unknown index="%d"/>\n' % k for k in initial)
        md = re.sub(rb"(\t\t</InitialUnknowns>)", lambda m: unknowns + m.group(1), md, count=1)
    return md


def native_archive_members(members: dict, binaries: dict, fmi_version: int = 2):
    """A native FMU from a PythonFMU-built archive's members (in place): its modelDescription (the same
    declarations) with ``needsExecutionTool="false"``, no Python anywhere, our native binaries (``binaries``:
    platform folder -> compiled library), the sources with their ``buildDescription.xml``; returns
    ``(defined_by, late)`` for :func:`cdl_fmu.archive.finalize` (the configuration file, which records the GUID, is
    made from the final modelDescription)."""
    md = members["modelDescription.xml"]
    identifier = ElementTree.fromstring(md).find("CoSimulation").get("modelIdentifier")
    md = md.replace(b'needsExecutionTool="true"', b'needsExecutionTool="false"', 1)
    sources = NATIVE_SOURCES if fmi_version == 2 else NATIVE_SOURCES3
    md = _with_model_exchange(_with_source_files(md, [f.name for f in sources]))
    if fmi_version == 3:  # the same declarations in FMI 3.0's form, the FMI 2.0 one kept for the configuration file
        from . import fmi3

        md2 = md
        md, arrays, time_vr = fmi3.model_description(md2)
    for name in [n for n in members if n != "modelDescription.xml" and not n.startswith("documentation/")]:
        del members[name]
    members["modelDescription.xml"] = md
    defined = {}
    for folder, path in binaries.items():
        target = f"binaries/{folder}/{identifier}{native_targets(fmi_version)[folder]['suffix']}"
        members[target] = Path(path).read_bytes()
        defined[target] = native_defined_by(folder, fmi_version)
    from ..native.ziggurat import HEADER_NAME, header_text

    for f in sources + NATIVE_HEADERS:
        members[f"sources/{f.name}"] = f.read_bytes()
    members[f"sources/{HEADER_NAME}"] = header_text().encode()
    files = "".join(f'      <SourceFile name="{f.name}"/>\n' for f in sources)
    members["sources/buildDescription.xml"] = BUILD_DESCRIPTION.format(identifier=identifier, files=files).encode()

    def late(model_description: bytes) -> dict:
        if fmi_version == 2:
            return {f"resources/{CONFIG_NAME}": layer_config_text(model_description, backend="native").encode()}
        from ..archive import with_guid

        token = ElementTree.fromstring(model_description).get("instantiationToken")
        text = layer_config_text(with_guid(md2, token), backend="native", fmi3=(arrays, time_vr))
        return {f"resources/{CONFIG_NAME}": text.encode()}

    return defined, late
