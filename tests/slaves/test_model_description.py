"""What a tool reads first: units with their base units, a default experiment, and a GUID that is the FMU's
content, so two builds of the same sources are one FMU and a changed source is another."""
import shutil
import zipfile
from pathlib import Path
from xml.etree import ElementTree

import pytest

from cdl_fmu import build

pytestmark = pytest.mark.integration

# Written out by hand from the SI brochure (N = kg m s^-2), independent of cdl_fmu.slaves.interface.UNITS:
# (kg, m, s, rad) exponents.
SI = {
    "1": (0, 0, 0, 0), "m": (0, 1, 0, 0), "rad": (0, 0, 0, 1), "s": (0, 0, 1, 0), "kg": (1, 0, 0, 0),
    "N": (1, 1, -2, 0), "N.m": (1, 2, -2, 0), "kg.m2": (1, 2, 0, 0), "kg/s": (1, 0, -1, 0),
    "m/s": (0, 1, -1, 0), "m/s2": (0, 1, -2, 0), "rad/s": (0, 0, -1, 1), "rad/s2": (0, 0, -2, 1),
    "1/m": (0, -1, 0, 0), "1/m2": (0, -2, 0, 0), "1/s": (0, 0, -1, 0), "N/s": (1, 1, -3, 0), "N.m/s": (1, 2, -3, 0),
}


def _md(path) -> ElementTree.Element:
    with zipfile.ZipFile(path) as zf:
        return ElementTree.fromstring(zf.read("modelDescription.xml"))


@pytest.fixture(scope="module")
def all_fmus(fmu_cache, native_fmus, tmp_path_factory):
    """The five FMUs of the cache in both flavours, the SSP's exchange FMU and a trained controller (native too)."""
    from orchestrator.export import export_controller
    from orchestrator.ssp import build_exchange_fmu

    d = tmp_path_factory.mktemp("md")
    paths = sorted(fmu_cache.glob("*.fmu")) + sorted(native_fmus.glob("*.fmu"))
    paths.append(build_exchange_fmu(3, d / "LaplacianExchange3.fmu"))
    weights = _trained_weights(d)
    paths.append(export_controller(weights, 1, d / "Trained.fmu"))
    paths.append(export_controller(weights, 1, d / "TrainedNative.fmu", flavour="native"))
    return paths


def _trained_weights(d: Path) -> Path:
    """A weights file from a short monolithic learning run (the real path a user takes)."""
    import subprocess
    import sys

    r = subprocess.run([sys.executable, "-m", "orchestrator", "run", "pair", "--engine", "monolithic", "--t-learn", "2",
                        "--window", "1", "--t-exp", "0", "--step", "0.002", "--quiet", "--no-figures", "--out",
                        str(d / "learn")], capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stderr
    return d / "learn" / "weights.npz"


def test_every_unit_carries_its_base_units(all_fmus):
    names = {"kg", "m", "s", "A", "K", "mol", "cd", "rad"}
    seen = set()
    for path in all_fmus:
        root = _md(path)
        declared = {}
        for u in root.find("UnitDefinitions").findall("Unit"):
            base = u.find("BaseUnit")
            assert base is not None, (path.name, u.get("name"))
            assert set(base.attrib) <= names | {"factor", "offset"}
            assert float(base.get("factor", "1")) == 1.0 and float(base.get("offset", "0")) == 0.0
            got = tuple(int(base.get(k, "0")) for k in ("kg", "m", "s", "rad"))
            assert all(int(base.get(k, "0")) == 0 for k in ("A", "K", "mol", "cd"))
            assert got == SI[u.get("name")], (path.name, u.get("name"), got)
            declared[u.get("name")] = got
        used = {t.get("unit") for sv in root.find("ModelVariables") for t in sv if t.get("unit")}
        assert used <= set(declared), (path.name, used - set(declared))
        seen |= set(declared)
    # every unit of the table is declared by some FMU, with the exponents above
    assert set(SI) - {"1"} <= seen


def test_default_experiment_and_no_build_time(all_fmus):
    for path in all_fmus:
        root = _md(path)
        de = root.find("DefaultExperiment")
        assert de is not None, path.name
        assert float(de.get("startTime")) == 0.0 and float(de.get("stepSize")) == 0.001
        assert root.get("generationDateAndTime") is None


def test_fmpy_validates_every_fmu_clean(all_fmus):
    for path in all_fmus:
        assert build.validate(path) == [], path.name


@pytest.mark.long
@pytest.mark.parametrize("flavour", ["python", "native"])
def test_two_builds_of_the_same_sources_are_byte_identical(tmp_path, flavour):
    models = ("UnicyclePlant", "CdlController", "PoseSensor")  # every archive is written by the same code
    a = build.build_all(tmp_path / "a", models, quiet=True, flavour=flavour)
    b = build.build_all(tmp_path / "b", models, quiet=True, flavour=flavour)
    for x, y in zip(a, b):
        assert x.read_bytes() == y.read_bytes(), x.name
        with zipfile.ZipFile(x) as zf:
            infos = zf.infolist()
        assert infos[0].filename == "modelDescription.xml"
        assert [i.filename for i in infos[1:]] == sorted(i.filename for i in infos[1:])
        assert {i.date_time for i in infos} == {(1980, 1, 1, 0, 0, 0)}
    guids = {_md(x).get("guid") for x in a}
    assert len(guids) == len(a)  # one GUID per FMU


def _guid(path) -> str:
    return _md(path).get("guid")


@pytest.mark.long
def test_a_changed_source_changes_the_guid(tmp_path, monkeypatch):
    """Each edit below (the core, the slave layer, the C layer, the bootstrap) must give another GUID;
    a build whose sources changed but whose GUID did not fails here."""
    from cdl_fmu.fmi_layer import build as fmi_layer

    src = tmp_path / "cdl_fmu"
    shutil.copytree(build.PACKAGE_DIR, src, ignore=shutil.ignore_patterns("__pycache__"))
    monkeypatch.setattr(build, "PACKAGE_DIR", src)
    monkeypatch.setattr(fmi_layer, "LAYER", tuple(src / "fmi_layer" / f
                                                  for f in ("layer.c", "calls.c", "fmi2_layer.c")))
    monkeypatch.setattr(fmi_layer, "PYTHON_SOURCES", tuple(src / "fmi_layer" / f for f in
                                                          ("layer.c", "calls.c", "fmi2_layer.c", "slave.c",
                                                           "backend_python.c")))
    monkeypatch.setattr(fmi_layer, "PYTHON_HEADERS", (src / "fmi_layer" / "layer.h", src / "fmi_layer" / "slave.h"))
    monkeypatch.setattr(fmi_layer, "BOOT", src / "fmi_layer" / "boot.py")
    guids = [_guid(build.build_fmu("HighGainObserver", tmp_path / "0", quiet=True))]
    assert guids[0] == _guid(build.build_fmu("HighGainObserver", tmp_path / "again", quiet=True))
    edits = ["core/observer.py", "slaves/interface.py", "fmi_layer/fmi2_layer.c", "fmi_layer/layer.c",
             "fmi_layer/calls.c", "fmi_layer/slave.c", "fmi_layer/layer.h", "fmi_layer/boot.py"]
    for k, f in enumerate(edits, 1):
        p = src / f
        p.write_text(p.read_text() + ("\n/* edited */\n" if f.endswith((".c", ".h")) else "\n# edited\n"))
        guids.append(_guid(build.build_fmu("HighGainObserver", tmp_path / str(k), quiet=True)))
        assert guids[-1] != guids[-2], f"editing {f} left the GUID at {guids[-1]}"
    assert len(set(guids)) == len(guids)
