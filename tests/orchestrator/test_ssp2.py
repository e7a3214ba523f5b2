"""SSP 2.0: the FMI 3.0 fleet with array connectors, written, validated against the standard's schemas, run by
our master bit for bit as the direct run, its bad inputs one line each; and what pyssp-standard reads of it."""
import os
import re
import zipfile
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
from lxml import etree

from ..helpers import assert_bad, assert_cli_error, cli

pytestmark = [pytest.mark.integration, pytest.mark.long]  # SSP 2.0 end to end: builds and runs of every variant
T = 0.3  # seconds of learning, every step recorded
SCHEMAS = Path(__file__).resolve().parents[2] / "orchestrator" / "schemas" / "ssp2"
NS = {"ssd": "http://ssp-standard.org/SSP1/SystemStructureDescription",
      "ssc": "http://ssp-standard.org/SSP1/SystemStructureCommon",
      "ssv": "http://ssp-standard.org/SSP1/SystemStructureParameterValues"}


def _ssd(path):
    with zipfile.ZipFile(path) as zf:
        return zf.read("SystemStructure.ssd")


def _assert_valid(ssd_bytes):
    """The standard's own XSDs (lxml, XSD 1.0), the SSD's and, for every inline parameter set, the SSV's."""
    root = etree.fromstring(ssd_bytes)
    ssd = etree.XMLSchema(etree.parse(str(SCHEMAS / "SystemStructureDescription.xsd")))
    ssv = etree.XMLSchema(etree.parse(str(SCHEMAS / "SystemStructureParameterValues.xsd")))
    assert ssd.validate(etree.ElementTree(root)), ssd.error_log
    sets = root.findall(".//ssv:ParameterSet", NS)
    assert sets
    for ps in sets:
        copy = etree.fromstring(etree.tostring(ps))
        assert ssv.validate(etree.ElementTree(copy)), ssv.error_log
    return root


def _series(folder):
    return pd.read_csv(folder / "ssp.csv")


@pytest.fixture(scope="module")
def exports(native3_fmus, native_fmus, tmp_path_factory):
    """The paper's learning phase with the FMI 3.0 FMUs as SSP 2.0 (whole arrays, and element by element), and
    with the FMI 2.0 FMUs as SSP 1.0 and as SSP 2.0; each run by our master."""
    d = tmp_path_factory.mktemp("ssp2")
    base = ["export-ssp", "paper", "--t-learn", str(T), "--window", "0.2", "--flavour", "native"]
    variants = {"fmi3": ["--fmi-version", "3"], "fmi3_elements": ["--fmi-version", "3", "--element-connections"],
                "fmi2_ssp1": [], "fmi2_ssp2": ["--ssp-version", "2"]}
    out = {}
    for name, extra in variants.items():
        f = d / f"{name}.ssp"
        r = cli(*base, *extra, "--out", f)
        assert r.returncode == 0, r.stderr
        assert f"valid SSP {'1' if name == 'fmi2_ssp1' else '2'}.0" in r.stdout
        r = cli("run", f, "--out", d / f"run_{name}", "--quiet", "--output-interval", "0.001")
        assert r.returncode == 0, r.stderr
        out[name] = (f, d / f"run_{name}")
    return out


def test_the_fmi3_export_is_ssp_2_0_with_array_connectors_valid_against_the_standard(exports):
    root = _assert_valid(_ssd(exports["fmi3"][0]))
    assert root.get("version") == "2.0"
    assert {ps.get("version") for ps in root.iterfind(".//ssv:ParameterSet", NS)} == {"2.0"}
    c1 = root.find(".//ssd:Component[@name='controller_1']", NS)
    w = c1.find("ssd:Connectors/ssd:Connector[@name='W_hat']", NS)
    assert w.get("kind") == "output"
    # the type element first, then one ssc:Dimension per dimension, its siblings
    assert [etree.QName(k).localname for k in w] == ["Float64", "Dimension", "Dimension"]
    assert [k.get("size") for k in w.findall("ssc:Dimension", NS)] == ["25", "2"]
    names = [k.get("name") for k in root.iterfind(".//ssd:Connector", NS)]
    assert not [n for n in names if "[" in n], "an FMI 3.0 connector is named as its variable"
    cons = root.findall(".//ssd:Connection", NS)
    whole = [c for c in cons if c.get("startConnector") == "W_hat"]
    assert len(whole) == 4 and all(c.get("startIndices") is None and c.get("endIndices") is None for c in whole)
    assert {(c.get("startElement"), c.get("endConnector")) for c in whole} == {(f"controller_{i}", f"W_{i}")
                                                                                for i in range(1, 5)}
    a = root.find(".//ssd:Component[@name='exchange']//ssv:Parameter[@name='a']", NS)
    values = a.find("ssv:Float64", NS).get("value").split()
    assert len(values) == 16 and [d.get("size") for d in a.findall("ssc:Dimension", NS)] == ["4", "4"]
    A = np.array(values, dtype=float).reshape(4, 4)  # row-major, as FMI lays the adjacency out
    assert np.array_equal(A, A.T) and A[0, 1] == 1.0 and not np.diag(A).any()


def test_element_connections_name_single_elements_with_one_based_indices(exports):
    root = _assert_valid(_ssd(exports["fmi3_elements"][0]))
    cons = [c for c in root.iterfind(".//ssd:Connection", NS) if c.get("startConnector") == "W_hat"]
    assert len(cons) == 4 * 50
    first = cons[0]
    assert (first.get("startIndices"), first.get("endIndices")) == ("1 1", "1 1")
    idx = {tuple(map(int, c.get("startIndices").split())) for c in cons}
    assert min(idx) == (1, 1) and max(idx) == (25, 2)


def test_fmi2_stays_ssp_1_0_byte_for_byte_unless_asked(exports, tmp_path, fmu_cache):
    """The FMI 2.0 export's SSD is the one written before SSP 2.0 came (data/pair-learning-ssp1.ssd, written by
    `cdl-cosim export-ssp pair` then), byte for byte; with --ssp-version 2 it is SSP 2.0 with SSP 1.0's types."""
    r = cli("export-ssp", "pair", "--out", tmp_path / "pair.ssp")
    assert r.returncode == 0, r.stderr
    golden = (Path(__file__).with_name("data") / "pair-learning-ssp1.ssd").read_bytes()
    assert _ssd(tmp_path / "pair.ssp") == golden
    ssd1 = _ssd(exports["fmi2_ssp1"][0]).decode()
    assert 'version="1.0"' in ssd1 and "ssc:Dimension" not in ssd1 and "ssc:Real" in ssd1
    root = _assert_valid(_ssd(exports["fmi2_ssp2"][0]))
    assert root.get("version") == "2.0"
    kinds = {etree.QName(t).localname for k in root.iterfind(".//ssd:Connector", NS) for t in k}
    assert kinds == {"Real"}, "an FMI 2.0 SSP 2.0 export keeps ssc:Real, as the standard advises"


def test_our_master_runs_ssp_2_0_bit_for_bit_as_the_direct_fmi3_run(exports):
    """Whole-array and element connections, and the FMI 2.0 exports of the same phase: every output at every step
    equal bit for bit, and equal to the direct FMI 3.0 run's series at every step (the metrics' inputs: positions,
    references, estimates) and its weights (W_hat at the end, W_bar)."""
    from orchestrator.fleet import run_cosim_phase
    from orchestrator.fmu_cache import load_models
    from orchestrator.scenario import builtin, with_overrides

    runs = {k: _series(v[1]) for k, v in exports.items()}
    ref = runs["fmi3"]
    assert len(ref) == int(T / 0.001) + 1 and ref.shape[1] > 500
    for name, s in runs.items():
        assert list(s.columns) == list(ref.columns), name
        assert np.array_equal(s.values, ref.values), name
    rs = with_overrides(builtin("paper"), t_learn=T, wbar_window=0.2, output_interval=0.001, flavour="native",
                        fmi_version=3)
    direct = run_cosim_phase(rs, load_models(rs, quiet=True), T, learning=True, references=rs.reference)
    common = [c for c in ref.columns if c in direct.series]
    assert len(common) > 20
    for c in common:
        assert np.array_equal(ref[c].values, np.asarray(direct.series[c])), c
    for i in range(4):
        W = np.array([[ref[f"controller_{i + 1}.W_hat[{k},{j}]"].values[-1] for j in (1, 2)] for k in range(1, 26)])
        assert np.array_equal(W, direct.W_final[i])
        Wb = np.array([[ref[f"controller_{i + 1}.W_bar[{k},{j}]"].values[-1] for j in (1, 2)] for k in range(1, 26)])
        assert np.array_equal(Wb, direct.W_bar[i])


@pytest.mark.long
@pytest.mark.parametrize("phase, sensor", [("learning", False), ("experience", False), ("learning", True)])
def test_ssp_2_0_round_trip_gives_the_same_system_structure(tmp_path, native3_fmus, phase, sensor):
    """The adjacency and the learned weights travel as array values, bit for bit; the sensor's integer
    parameters as the FMU's integer types."""
    from orchestrator.scenario import builtin, parse, with_overrides
    from orchestrator.ssp import export_ssp, read_ssp_structure, ssp_structure

    rs = builtin("pair")
    if sensor:
        rs = parse({**rs.to_toml_dict(), "sensor": {"noise_std": 0.01, "latency": 2, "seed": 3}}, "test", Path.cwd())
    rs = with_overrides(rs, flavour="native", fmi_version=3)
    W = np.random.default_rng(1).normal(size=(2, 25, 2)) if phase == "experience" else None
    for elements in (False, True):
        out = export_ssp(rs, tmp_path / f"p{elements}.ssp", native3_fmus, phase=phase, W_bar=W,
                         element_connections=elements)
        assert read_ssp_structure(out) == ssp_structure(rs, phase, W)
    if sensor:
        root = _assert_valid(_ssd(out))
        latency = root.find(".//ssd:Component[@name='sensor_1']//ssv:Parameter[@name='latency']", NS)
        assert etree.QName(latency[0]).localname.startswith(("Int", "UInt")) and latency[0].get("value") == "2"
    if phase == "experience":
        root = _assert_valid(_ssd(out))
        p = root.find(".//ssd:Component[@name='controller_2']//ssv:Parameter[@name='W_learned']", NS)
        values = np.array(p.find("ssv:Float64", NS).get("value").split(), dtype=float)
        assert np.array_equal(values, W[1].ravel())


def test_an_archive_mixing_fmi2_and_fmi3_components_runs_as_either(tmp_path, exports, native_fmus):
    """FMI 2.0 controllers (scalar connectors W_hat[k,j]) with the FMI 3.0 exchange, plants and observers: each
    weight an element connection from a scalar to an array's element and back (endIndices, startIndices). The
    master runs it bit for bit as the FMI 3.0 archive."""
    from fmpy import read_model_description

    from orchestrator.fmi_master.structure import Component, SystemStructure
    from orchestrator.ssp import read_ssp_structure
    from orchestrator.ssp2 import ssd2_document

    src = exports["fmi3"][0]
    st = read_ssp_structure(src)
    fmi2 = "resources/CdlController2.fmu"
    comps = [Component(c.name, fmi2 if c.name.startswith("controller_") else c.model, c.reals, c.integers, c.strings)
             for c in st.components()]
    mixed = SystemStructure.of(comps, list(st.connections()), step=st.step, stop_time=st.stop_time)
    folder = tmp_path / "x"
    with zipfile.ZipFile(src) as zf:
        zf.extractall(folder)
    (folder / fmi2).write_bytes((native_fmus / "CdlController.fmu").read_bytes())
    mds = {c.model: read_model_description(str(folder / c.model)) for c in comps}
    ssd = ssd2_document(mixed, mds, "paper", "learning", "mixed", "exchange")
    root = _assert_valid(ssd)
    to_exchange = [c for c in root.iterfind(".//ssd:Connection", NS) if c.get("endElement") == "exchange"]
    assert to_exchange[0].get("startConnector") == "W_hat[1,1]" and to_exchange[0].get("endIndices") == "1 1"
    assert to_exchange[0].get("startIndices") is None
    back = [c for c in root.iterfind(".//ssd:Connection", NS) if c.get("startElement") == "exchange"]
    assert back[-1].get("startIndices") == "25 2" and back[-1].get("endConnector") == "neighbour_sum[25,2]"
    (folder / "SystemStructure.ssd").write_bytes(ssd)
    archive = tmp_path / "mixed.ssp"
    with zipfile.ZipFile(archive, "w") as zf:
        for f in sorted(folder.rglob("*")):
            if f.is_file():
                zf.write(f, f.relative_to(folder).as_posix())
    r = cli("run", archive, "--out", tmp_path / "run", "--quiet", "--output-interval", "0.001")
    assert r.returncode == 0, r.stderr
    ref, got = _series(exports["fmi3"][1]), _series(tmp_path / "run")
    assert list(got.columns) == list(ref.columns) and np.array_equal(got.values, ref.values)


#: an array connector's type and dimensions as the export writes them
DIMS_25_2 = '<ssc:Float64/>\n            <ssc:Dimension size="25"/>\n            <ssc:Dimension size="2"/>'


def _rezip(src, dst, changes):
    """The archive ``src`` written to ``dst`` with its members replaced (or added) by ``changes``."""
    with zipfile.ZipFile(src) as zf:
        members = {n: zf.read(n) for n in zf.namelist()}
    with zipfile.ZipFile(dst, "w") as zf:
        for n, data in {**members, **changes}.items():
            zf.writestr(n, data)
    return dst


def _variant(tmp_path, src, name, edit):
    """The archive ``src`` with its SSD edited by ``edit`` (which must change it)."""
    text = _ssd(src).decode()
    new = edit(text)
    assert new != text, name
    return _rezip(src, tmp_path / f"{name}.ssp", {"SystemStructure.ssd": new.encode()})


def _in_component(name, old, new):
    """Replace the first ``old`` after component ``name``'s start."""
    def edit(text):
        i = text.index(f'<ssd:Component name="{name}"')
        j = text.index(old, i)
        return text[:j] + new + text[j + len(old):]
    return edit


@pytest.mark.long
def test_bad_ssp_2_0_files_are_one_line_and_exit_2_with_nothing_run(tmp_path, exports):
    whole, elements = exports["fmi3"][0], exports["fmi3_elements"][0]
    a_connector = ('<ssd:Connector name="a" kind="parameter"><ssc:Float64/><ssc:Dimension size="4"/>'
                   '<ssc:Dimension size="4"/></ssd:Connector><ssd:Connector name="W_1"')

    def a_values(text):
        return re.sub(r'(<ssv:Parameter name="a">\s*<ssv:Float64 value=")0\.0 ', r"\1", text, count=1)

    cases = {
        "dimensions": (whole, _in_component("controller_1", '<ssc:Dimension size="2"/>', '<ssc:Dimension size="3"/>'),
                       "connector 'controller_1.neighbour_sum' is 25x3, the FMU's variable is 25x2"),
        "shapes": (whole, lambda t: _in_component("exchange", '<ssd:Connector name="W_1"', a_connector)(t).replace(
            'endElement="exchange" endConnector="W_1"', 'endElement="exchange" endConnector="a"', 1),
                   "joins arrays of different shapes (25x2 and 4x4"),
        "range": (elements, lambda t: t.replace('endIndices="1 1"', 'endIndices="26 1"', 1),
                  'endIndices "26 1" is out of range for exchange.W_1, 25x2'),
        "entries": (elements, lambda t: t.replace('endIndices="1 1"', 'endIndices="1"', 1),
                    'endIndices "1" has 1 index for exchange.W_1, which is 25x2: one index per dimension (2)'),
        "count": (whole, a_values, "parameter 'a': 15 values for an array of 4x4 (16 values"),
        "size_and_connector": (whole, lambda t: t.replace('<ssc:Dimension size="25"/>',
                                                          '<ssc:Dimension size="25" sizeConnector="n"/>', 1),
                               "both size and sizeConnector"),
        "version": (whole, lambda t: t.replace('version="2.0"', 'version="3.0"', 1),
                    "has version '3.0'; cdl-cosim reads SSP 1.0 and 2.0"),
        "no_dimension": (whole, _in_component("controller_1", DIMS_25_2, "<ssc:Float64/>"),
                         "connector 'controller_1.neighbour_sum' has no Dimension (a scalar), the FMU's variable is "
                         "25x2"),
        "empty_indices": (elements, lambda t: t.replace('endIndices="1 1"', 'endIndices=""', 1),
                          "endIndices is empty"),
        "step": (whole, lambda t: t.replace('baseStepSize="0.001"', 'baseStepSize="1 ms"', 1),
                 "baseStepSize '1 ms' is not a number"),
        "prefix": (whole, lambda t: t.replace("<ssd:ParameterBinding>", '<ssd:ParameterBinding prefix="p.">', 1),
                   "a parameter binding with prefix"),
        "schema": (whole, lambda t: t.replace('<ssc:Float64/>\n            <ssc:Dimension size="25"/>',
                                              '<ssc:Dimension size="25"/>\n            <ssc:Float64/>', 1),
                   "not valid SSP 2.0"),
    }
    for case, (src, edit, needle) in cases.items():
        path = _variant(tmp_path, src, case, edit)
        r = cli("run", path, "--out", tmp_path / f"o_{case}", "--quiet")
        assert_bad(r, needle)
        assert not (tmp_path / f"o_{case}").exists(), case


def test_export_ssp_refuses_fmi3_in_ssp_1_0_and_element_connections_without_arrays(tmp_path, native3_fmus):
    r = cli("export-ssp", "pair", "--fmi-version", "3", "--flavour", "native", "--ssp-version", "1",
            "--out", tmp_path / "a.ssp")
    assert_cli_error(r, "--ssp-version 1", "write SSP 2.0")
    for extra in ([], ["--ssp-version", "2"]):  # the FMI 2.0 FMUs have no arrays, in either version
        r = cli("export-ssp", "pair", "--element-connections", *extra, "--out", tmp_path / "b.ssp")
        assert_cli_error(r, "--element-connections", "give --fmi-version 3")
    assert not list(tmp_path.iterdir())


def test_pyssp_standard_validates_the_file_and_reads_its_structure_not_its_arrays(exports, tmp_path):
    """pyssp-standard (the SSP reader of Python) validates the SSP 2.0 file against the standard's XSD 1.1 schema
    (xmlschema) and reads its components, connectors and connections by name; it has no dimensions or indices:
    an array connector has no type for it, and an element connection reads as one between whole connectors."""
    pytest.importorskip("pyssp_standard", reason="needs pyssp-standard (pip install 'cdl-fmu[interop]')")
    from pyssp_standard.ssd import SSD

    for name in ("fmi3", "fmi3_elements"):
        f = tmp_path / f"{name}.ssd"
        f.write_bytes(_ssd(exports[name][0]))
        with SSD(f) as ssd:
            assert ssd.version == "2.0"
            ssd.__check_compliance__()  # raises when not valid
            comps = {c.name: c for c in ssd.system.elements}
            assert {"plant_1", "controller_4", "exchange"} <= set(comps)
            w = [k for k in comps["controller_1"].connectors if k.name == "W_hat"][0]
            assert w.kind == "output" and w.type_ is None  # Float64 with dimensions: unread
            cons = [(c.start_element, c.start_connector, c.end_element, c.end_connector)
                    for c in ssd.system.connections]
            assert ("controller_1", "W_hat", "exchange", "W_1") in cons
            if name == "fmi3_elements":  # 50 element connections, their indices dropped
                assert cons.count(("controller_1", "W_hat", "exchange", "W_1")) == 50
    f = tmp_path / "fmi2.ssd"  # SSP 1.0's types it reads: an ssc:Real connector has its type
    f.write_bytes(_ssd(exports["fmi2_ssp2"][0]))
    with SSD(f) as ssd:
        x = [k for c in ssd.system.elements if c.name == "plant_1" for k in c.connectors if k.name == "x"][0]
        assert x.type_ is not None


def test_cdl_cosim_validate_checks_ssp_archives_of_either_version(exports, tmp_path):
    """`cdl-cosim validate FILE.ssp`: ok for every export; for a broken one the problem, and exit 1."""
    files = [v[0] for v in exports.values()]
    r = cli("validate", *files)
    assert r.returncode == 0, r.stdout + r.stderr
    assert r.stdout.count(": ok") == len(files)
    bad = _variant(tmp_path, exports["fmi3"][0], "bad", lambda t: t.replace('<ssc:Dimension size="4"/>',
                                                                              '<ssc:Dimension size="5"/>', 1))
    r = cli("validate", bad)
    assert r.returncode == 1
    assert "1 problem(s)" in r.stdout and "parameter 'a': 16 values for an array of 5x4" in r.stdout
    # a Dimension without size leaves the extent to the FMU (the standard: "unspecified"): valid, and it runs
    unsized = _variant(tmp_path, exports["fmi3"][0], "unsized", _in_component(
        "controller_1", DIMS_25_2, '<ssc:Float64/><ssc:Dimension size="25"/><ssc:Dimension/>'))
    r = cli("validate", unsized)
    assert r.returncode == 0 and ": ok" in r.stdout, r.stdout
    # an FMU of the archive that is not one: its problem, in one line, no traceback
    broken = _rezip(exports["fmi3"][0], tmp_path / "broken.ssp", {"resources/UnicyclePlant.fmu": b"not a zip"})
    r = cli("validate", broken)
    assert r.returncode == 1 and "Traceback" not in r.stderr, r.stderr
    assert "'resources/UnicyclePlant.fmu' has no readable model description" in r.stdout


def test_what_ecos_and_libcosim_do_with_ssp_2_0(exports, tmp_path):
    """Tried here, as the interop page reports: ecos refuses every SSP version but 1.0; libcosim (no FMI 3.0, SSP
    1.0 types) finds no connector type it knows in the FMI 3.0 file, and runs the FMI 2.0 SSP 2.0 file (ssc:Real,
    scalar connectors) as it runs the SSP 1.0 one: the same positions to the last bit."""
    import subprocess

    from ..tools import ecos_executable

    exe, env = ecos_executable(tmp_path, {k: v for k, v in os.environ.items()
                                          if k not in ("LD_PRELOAD", "PYTHONPATH", "LD_LIBRARY_PATH")})
    r = subprocess.run([exe, "simulate", "--path", exports["fmi3"][0], "--stepSize", "0.001", "--stopTime", "0.01",
                        "--parameterSet", "learning"], capture_output=True, text=True, env=env, timeout=120,
                       cwd=tmp_path)
    assert r.returncode != 0 and "Unsupported SSP version: '2.0'" in r.stdout + r.stderr, (r.stdout, r.stderr)
    libcosim = pytest.importorskip("libcosimpy.CosimExecution", reason="needs libcosimpy "
                                   "(pip install 'cdl-fmu[interop]'; binary wheels: Linux x86_64)")
    from libcosimpy._internal import get_last_error_message
    from libcosimpy.CosimObserver import CosimObserver

    with pytest.raises(AssertionError):
        libcosim.CosimExecution.from_ssp_file(str(exports["fmi3"][0]), step_size=int(1e6))
    assert "A valid connector type was not found" in get_last_error_message()
    last = {}
    for name in ("fmi2_ssp1", "fmi2_ssp2"):
        ex = libcosim.CosimExecution.from_ssp_file(str(exports[name][0]), step_size=int(1e6))
        obs = CosimObserver.create_last_value()
        ex.add_observer(obs)
        assert ex.simulate_until(int(0.2e9))
        infos = {s.name.decode(): s.index for s in ex.slave_infos()}
        idx = infos["plant_2"]
        vr = {v.name.decode(): v.reference for v in ex.slave_variables(idx)}
        last[name] = obs.last_real_values(idx, [vr["x"], vr["y"]])
    assert last["fmi2_ssp1"] == last["fmi2_ssp2"]


def test_array_values_from_an_ssv_file_of_the_archive(exports, tmp_path):
    """The exchange's adjacency moved from the SSD into resources/exchange.ssv (a ParameterBinding source): valid
    against the SSV schema and run as the inline set; the file broken, one line and exit 2."""
    src = exports["fmi3"][0]
    ssd = _ssd(src).decode()
    i = ssd.index('<ssd:Component name="exchange"')
    j = ssd.index("<ssd:ParameterBinding>", i)
    k = ssd.index("</ssd:ParameterBinding>", j) + len("</ssd:ParameterBinding>")
    inline = ssd[j:k]
    ps = inline[inline.index("<ssv:ParameterSet"):inline.index("</ssv:ParameterSet>") + len("</ssv:ParameterSet>")]
    ps = ps.replace("<ssv:ParameterSet", f'<ssv:ParameterSet xmlns:ssv="{NS["ssv"]}" xmlns:ssc="{NS["ssc"]}"', 1)
    moved = ssd[:j] + '<ssd:ParameterBinding source="resources/exchange.ssv"/>' + ssd[k:]
    for name, ssv in (("file", ps), ("broken", ps[:-10])):
        p = _rezip(src, tmp_path / f"{name}.ssp", {"SystemStructure.ssd": moved.encode(),
                                                    "resources/exchange.ssv": ssv.encode()})
        r = cli("run", p, "--out", tmp_path / f"o_{name}", "--quiet", "--output-interval", "0.001")
        if name == "file":
            assert r.returncode == 0, r.stderr
            assert np.array_equal(_series(tmp_path / "o_file").values, _series(exports["fmi3"][1]).values)
        else:
            assert_bad(r, "resources/exchange.ssv is not well-formed XML")
            assert not (tmp_path / "o_broken").exists()
