"""The native flavour's equations: ``cdl_core.c`` (the twin of :mod:`cdl_fmu.core`) and ``models.c`` (each
FMU's parameters, state and step over them). :mod:`cdl_fmu.fmi_layer` links them with the FMI layer into the
native FMUs; :func:`compile_core_library` builds the equations alone as a shared library, so tests can hold
every kernel to the Python core through ctypes."""
from __future__ import annotations

import subprocess
from pathlib import Path

from ..toolchain import BIT_IDENTICAL

__all__ = ["HERE", "CORE_SOURCES", "MODEL_SOURCES", "CFLAGS", "compile_core_library", "generated_headers"]

HERE = Path(__file__).resolve().parent
CORE_SOURCES = (HERE / "cdl_core.c",)
MODEL_SOURCES = tuple(HERE / f for f in ("models.c", "plant.c", "observer.c", "reference.c", "controller.c",
                                          "sensor.c", "exchange.c"))
HEADERS = (HERE / "cdl_core.h",)
#: the arithmetic is the Python core's, in its order (cdl_fmu.toolchain.BIT_IDENTICAL)
CFLAGS = ("-std=c99", "-O2", *BIT_IDENTICAL, "-Wall", "-Wextra")


def generated_headers(folder: Path) -> list:
    """The headers the native build generates into ``folder`` (the ziggurat's widths, from NumPy)."""
    from .ziggurat import write_header

    return [write_header(folder)]


def compile_core_library(dest: Path, cc: str = "cc") -> Path:
    """``cdl_core.c`` as a shared library exporting every function of ``cdl_core.h``."""
    dest = Path(dest)
    dest.parent.mkdir(parents=True, exist_ok=True)
    gen = generated_headers(dest.parent / "generated")[0].parent
    cmd = [cc, *CFLAGS, "-fPIC", "-shared", "-fvisibility=hidden", "-DCDL_CORE_EXPORT", f"-I{gen}", "-o", str(dest),
           *map(str, CORE_SOURCES), "-lm"]
    r = subprocess.run(cmd, capture_output=True, text=True)
    if r.returncode != 0:
        raise RuntimeError(f"compiling {CORE_SOURCES[0].name} failed:\n{r.stderr.strip()}")
    return dest
