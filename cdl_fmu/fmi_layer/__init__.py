"""The FMI layer of our FMUs and its two backends, and how they get into an archive.

The layer is ``layer.c`` (what does not depend on the FMI version: the registries, the configuration, resource
locations, logging, the state machine's and value references' checks, FMU states and their serialised form) with one
front per FMI version, ``fmi2_layer.c`` (the FMI 2.0 functions) and ``fmi3_layer.c`` (FMI 3.0, native FMUs), both
co-simulation and model exchange over the calls written once (``calls.c``), over a backend (``layer.h``) that runs
on the slave protocol (``slave.c``: the value table, the refresh, the step's checks, substeps and failure latch):

* ``backend_python.c``, the Python flavour: a PythonFMU slave through the CPython stable ABI (no libpython
  linked; the Python the FMUs were built with, recorded in the archive, or ``CDL_FMU_PYTHON``). PythonFMU
  builds the archive and provides the slave API; this package compiles the layer with this backend into
  ``binaries/<platform>/<model>.so`` (Linux; elsewhere PythonFMU's binary stays), and adds
  ``resources/cdlfmu_boot.py`` (:mod:`cdl_fmu.fmi_layer.boot`), which imports the build's code;
* ``backend_native.c``, the native flavour: the equations compiled from C (:mod:`cdl_fmu.native`), for
  linux64 and (cross-compiled with mingw-w64) win64, with the sources and a ``buildDescription.xml`` so a
  tool can compile the FMU for any other platform. No Python at run time.

Both read ``resources/cdlfmu_layer.txt``: the GUID, the model, the backend and every variable (type,
value reference, causality, variability, start value); for the Python backend also the Python and the
module names under which the bootstrap imports this build's code.

How the layer is compiled, configured and archived is :mod:`cdl_fmu.fmi_layer.build`; this package's face
re-exports it. :mod:`cdl_fmu.fmi_layer.fmi3` writes the FMI 3.0 modelDescription, :mod:`cdl_fmu.fmi_layer.boot` is
the Python backend's bootstrap.
"""
from __future__ import annotations

from .build import (
    BOOT,
    FMI_VERSIONS,
    NATIVE_SOURCES,
    NATIVE_SOURCES3,
    NATIVE_TARGETS,
    NATIVE_TARGETS3,
    PYTHON_SOURCES,
    LayerBuildError,
    archive_members,
    binary_name,
    bundle_package,
    compile_binary,
    compile_native,
    cross_compiler,
    defined_by,
    layer_config_text,
    native_archive_members,
    native_defined_by,
    native_targets,
    platform_folder,
    python_record,
    runs_without_python,
)

__all__ = ["PYTHON_SOURCES", "NATIVE_SOURCES", "NATIVE_SOURCES3", "NATIVE_TARGETS", "NATIVE_TARGETS3",
           "FMI_VERSIONS", "native_targets", "BOOT", "platform_folder", "compile_binary", "compile_native",
           "cross_compiler", "python_record", "layer_config_text", "archive_members", "native_archive_members",
           "runs_without_python", "binary_name", "defined_by", "native_defined_by", "bundle_package",
           "LayerBuildError"]
