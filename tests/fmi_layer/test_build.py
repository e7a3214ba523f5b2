"""The build: the cache key, the no-compiler fallback, the configuration file."""
import shutil
import subprocess
import zipfile
from pathlib import Path

import pytest

import cdl_fmu.fmi_layer.build as fmi_layer
import cdl_fmu.toolchain as toolchain
from orchestrator import fmu_cache

from ..tools import need_tool


def test_fmu_cache_key_covers_the_layer_and_the_build(tmp_path, monkeypatch):
    """A change to the C layer, the bootstrap or the build script gives new FMUs, never stale ones."""
    src = tmp_path / "cdl_fmu"
    shutil.copytree(fmu_cache.PACKAGE_DIR, src, ignore=shutil.ignore_patterns("__pycache__"))
    monkeypatch.setattr(fmu_cache, "PACKAGE_DIR", src)
    keys = [fmu_cache._source_hash()]
    for f in ("fmi_layer/fmi2_layer.c", "fmi_layer/layer.c", "fmi_layer/calls.c", "fmi_layer/slave.c",
              "fmi_layer/backend_python.c", "fmi_layer/layer.h", "native/cdl_core.c",
              "fmi_layer/boot.py", "build.py", "archive.py", "core/observer.py", "slaves/base.py"):
        (src / f).write_text((src / f).read_text() + "\n/* edited */\n" if f.endswith((".c", ".h")) else
                             (src / f).read_text() + "\n# edited\n")
        keys.append(fmu_cache._source_hash())
    assert len(set(keys)) == len(keys)


def test_without_a_compiler_the_fmus_keep_pythonfmus_binary_and_say_so(tmp_path, monkeypatch, capsys):
    monkeypatch.setattr(toolchain, "find_compiler", lambda: None)
    assert fmi_layer.compile_binary(tmp_path) is None
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "no C compiler" in err[0] and "PythonFMU's binary" in err[0]


def test_a_failing_compiler_is_an_error_with_its_message(tmp_path, monkeypatch):
    fake = tmp_path / "cc"
    fake.write_text("#!/bin/sh\necho 'fatal: no headers' >&2\nexit 1\n")
    fake.chmod(0o755)
    monkeypatch.setattr(toolchain, "find_compiler", lambda: str(fake))
    with pytest.raises(fmi_layer.LayerBuildError, match="no headers"):
        fmi_layer.compile_binary(tmp_path)


def test_layer_file_lists_every_variable_and_the_python(fmu_cache):
    from fmpy import read_model_description

    f = fmu_cache / "CdlController.fmu"
    md = read_model_description(str(f))
    with zipfile.ZipFile(f) as zf:
        text = zf.read("resources/cdlfmu_layer.txt").decode()
    lines = [line.split("\t") for line in text.splitlines()]
    keys = {x[0]: x[1] for x in lines if x[0] != "var"}
    assert keys["guid"] == md.guid and keys["class"] == "CdlController"
    assert keys["package"].startswith("cdl_fmu_") and keys["python_library"].endswith((".so", ".so.1.0"))
    var = {x[7]: x for x in lines if x[0] == "var"}
    assert len(var) == len(md.modelVariables) and keys["backend"] == "python"
    assert var["mode"][1:7] == ["String", str(md.modelVariables[[v.name for v in md.modelVariables].index("mode")]
                                                .valueReference), "parameter", "fixed", "1", "learning"]
    assert var["tau_right"][3:7] == ["output", "continuous", "0", "-"]
    assert var["Ku"][5:7] == ["1", "2.0"]


def _without(monkeypatch, *missing):
    """fmi_layer.cross_compiler as on a machine without the cross compilers of these binary folders (the others
    as this machine has them)."""
    real = fmi_layer.cross_compiler
    monkeypatch.setattr(fmi_layer, "cross_compiler",
                        lambda folder, fmi_version=2: None if folder in missing else real(folder, fmi_version))


def test_a_native_build_without_mingw_builds_linux64_and_says_win64_was_skipped(tmp_path, monkeypatch, capsys):
    from cdl_fmu import build

    _without(monkeypatch, "win64")
    fmu = build.build_fmu("EllipseReference", tmp_path, flavour="native")
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "win64 skipped" in err[0] and "apt-get install gcc-mingw-w64-x86-64" in err[0], err
    with zipfile.ZipFile(fmu) as zf:
        names = zf.namelist()
    assert "binaries/linux64/EllipseReference.so" in names and not any(n.startswith("binaries/win64") for n in names)


@pytest.mark.parametrize("missing, says", [(("aarch64-linux",), "aarch64-linux skipped"),
                                           (("x86_64-windows", "aarch64-linux"),
                                            "x86_64-windows, aarch64-linux skipped")],
                         ids=["aarch64", "aarch64-and-mingw"])
@pytest.mark.long
def test_an_fmi3_build_without_cross_compilers_says_so_in_one_line(tmp_path, monkeypatch, capsys, missing, says):
    """One line, whichever cross compilers are missing (a bare machine has neither mingw-w64 nor aarch64's), naming
    every skipped binary and every package that would bring it."""
    from cdl_fmu import build

    _without(monkeypatch, *missing)
    fmu = build.build_fmu("EllipseReference", tmp_path, flavour="native", fmi_version=3)
    err = capsys.readouterr().err.strip().splitlines()
    packages = {"aarch64-linux": "gcc-aarch64-linux-gnu", "x86_64-windows": "gcc-mingw-w64-x86-64"}
    assert len(err) == 1, err
    assert says in err[0], err
    assert all(packages[m] in err[0].split("apt-get install", 1)[1] for m in missing), err
    with zipfile.ZipFile(fmu) as zf:
        names = zf.namelist()
    assert "binaries/x86_64-linux/EllipseReference.so" in names
    assert not any(m in n for n in names for m in missing)


def test_unknown_flavours_and_missing_native_models_are_one_line(tmp_path):
    from cdl_fmu import build

    with pytest.raises(build.NoNativeFlavour, match="flavour 'rust' does not exist"):
        build.build_all(tmp_path, flavour="rust")
    with pytest.raises(build.NoNativeFlavour, match="MyPlant has no native flavour"):
        build.check_flavour("native", "MyPlant")
    with pytest.raises(build.NoNativeFlavour, match="FMI 3.0 FMUs are native only"):
        build.check_flavour("python", fmi_version=3)
    with pytest.raises(build.NoNativeFlavour, match="FMI version 4 does not exist"):
        build.check_flavour("native", fmi_version=4)


#: the compilers of the FMUs' binaries (and of the compiled loop, on the master's machine), with the Debian package
#: that brings each cross compiler
COMPILERS = {"cc": None, "x86_64-w64-mingw32-gcc": "gcc-mingw-w64-x86-64",
             "aarch64-linux-gnu-gcc": "gcc-aarch64-linux-gnu"}


@pytest.mark.long
@pytest.mark.parametrize("compiler", list(COMPILERS))
def test_every_c_source_compiles_without_a_warning(tmp_path, compiler):
    """Every translation unit of ours (the FMI layer with both fronts and both backends, the native models and
    equations, the compiled stepping loop, its FMU-state pass and its crash handler) under -Wall -Wextra with the
    project's own flags: not one warning, under gcc, mingw-w64 and the aarch64 cross compiler (the Python backend is
    Linux's only)."""
    import fmpy

    from cdl_fmu.fmi_layer.build import CFLAGS, NATIVE_CFLAGS, NATIVE_SOURCES3, PYTHON_SOURCES
    from cdl_fmu.native import generated_headers
    from orchestrator.fmi_master.compiled import SOURCES as LOOP_SOURCES

    cc = shutil.which(compiler) if COMPILERS[compiler] is None else need_tool(compiler, COMPILERS[compiler])
    assert cc, "no C compiler (cc)"
    headers = Path(fmpy.__file__).parent / "c-code"
    gen = generated_headers(tmp_path / "generated")[0].parent
    include = [f"-I{headers}", f"-I{fmi_layer.HERE}", f"-I{fmi_layer.NATIVE}", f"-I{gen}"]
    units = [(f, NATIVE_CFLAGS) for f in sorted(set(fmi_layer.NATIVE_SOURCES) | set(NATIVE_SOURCES3))]
    units += [(f, ("-std=c99", "-O2", "-Wall", "-Wextra")) for f in LOOP_SOURCES]
    if compiler == "cc":
        units += [(f, CFLAGS) for f in PYTHON_SOURCES if f not in fmi_layer.NATIVE_SOURCES]
    said = {}
    for source, flags in units:
        flags = [f for f in flags if f not in ("-shared", "-fPIC")]
        r = subprocess.run([cc, *flags, "-c", *include, "-o", str(tmp_path / "unit.o"), str(source)],
                           capture_output=True, text=True)
        assert r.returncode == 0, r.stderr
        if r.stderr.strip():
            said[source.name] = r.stderr.strip().splitlines()[:3]
    assert not said, said
    assert "-Wall" in NATIVE_CFLAGS and "-Wextra" in NATIVE_CFLAGS and not any(f.startswith("-Wno") for f in
                                                                                 NATIVE_CFLAGS + CFLAGS)
