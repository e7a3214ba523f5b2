"""A vehicle costs the same in a small fleet and a large one, held by counting, never by timing: the set-up's Python
calls per vehicle, the C allocations and the collector's runs while stepping, the resident memory per vehicle, the
graph's memory (no n x n array), the results' size per vehicle; and a fleet too large for the memory is one line."""
import json
import os
import subprocess
import sys
import textwrap

import numpy as np
import pytest

from ..helpers import assert_bad, cli, mpirun, needs_mpi

pytestmark = pytest.mark.integration


def _rs(n, **sim):
    from orchestrator.scenario import builtin, with_overrides

    sim = {"t_learn": 20.0, "wbar_window": 20.0, "t_exp": 1.0, **sim}
    return with_overrides(builtin("fleet", n), flavour="native", **sim)


def _phase(rs, seconds, **kw):
    from orchestrator.fleet import run_cosim_phase
    from orchestrator.fmu_cache import load_models

    models = load_models(rs, quiet=True)
    try:
        return run_cosim_phase(rs, models, seconds, learning=True, references=rs.reference, **kw)
    finally:
        for m in models.values():
            m.cleanup()


def test_the_set_up_makes_the_same_python_calls_per_vehicle_at_any_size(native_fmus):
    """Loading, instantiation, wiring, the plan and the compiled loop's arrays: the calls of our Python functions in
    a phase set up and stepped twice grow by the same number per vehicle from 32 to 128 vehicles as from 128 to 512
    (linear: no per-reference loop over the fleet), and that number is a few dozen (the instances' own life
    cycle, four FMUs a vehicle)."""
    from pathlib import Path

    root = Path(__file__).resolve().parents[2]
    ours = (str(root / "orchestrator"), str(root / "cdl_fmu"))
    _phase(_rs(512), 0.002)  # imports and caches first (Numba's kernels for both block layouts)

    def calls(n):
        rs = _rs(n)
        count = [0]

        def profile(frame, event, arg):
            if event == "call" and frame.f_code.co_filename.startswith(ours):
                count[0] += 1

        sys.setprofile(profile)
        try:
            _phase(rs, 0.002)
        finally:
            sys.setprofile(None)
        return count[0]

    c32, c128, c512 = calls(32), calls(128), calls(512)
    small, large = (c128 - c32) / 96, (c512 - c128) / 384
    assert large <= 1.05 * small + 1, (c32, c128, c512)
    assert large <= 4 * 30, (c32, c128, c512)  # per vehicle: four instances' factory and life cycle


SHIM = r"""
#include <stddef.h>
extern void* __libc_malloc(size_t);
extern void* __libc_calloc(size_t, size_t);
extern void* __libc_realloc(void*, size_t);
static unsigned long long count;
void* malloc(size_t n) { __atomic_fetch_add(&count, 1, __ATOMIC_RELAXED); return __libc_malloc(n); }
void* calloc(size_t a, size_t b) { __atomic_fetch_add(&count, 1, __ATOMIC_RELAXED); return __libc_calloc(a, b); }
void* realloc(void* p, size_t n) { __atomic_fetch_add(&count, 1, __ATOMIC_RELAXED); return __libc_realloc(p, n); }
unsigned long long cdl_malloc_count(void) { return __atomic_load_n(&count, __ATOMIC_RELAXED); }
"""

PROBE = textwrap.dedent("""
    import ctypes, gc, json, sys
    from tests.orchestrator.test_scale import _phase, _rs
    counter = ctypes.CDLL(None).cdl_malloc_count
    counter.restype = ctypes.c_ulonglong
    n, seconds = int(sys.argv[1]), float(sys.argv[2])
    marks, collections = [], []  # a collection: the number of blocks done when it ran
    gc.callbacks.append(lambda phase, info: collections.append(len(marks)) if phase == "start" else None)
    def progress(t):
        marks.append((t, counter(), open("/proc/self/statm").read().split()[1]))
    _phase(_rs(n), 0.002)
    _phase(_rs(n), seconds, progress=progress)
    stepping = [c for c in collections if 0 < c < len(marks)]  # between the first block's end and the last's
    print(json.dumps({"marks": marks, "collections": len(stepping)}))
""")


@pytest.fixture(scope="module")
def probes(tmp_path_factory, native_fmus):
    """Phases of fleets of 16 and 512 vehicles (1 s: ten blocks of the compiled loop) and of 1,024 and 2,048 (50 ms),
    each in a process of its own whose every malloc, calloc and realloc is counted (a preloaded shim); per block:
    the count and the resident pages."""
    import shutil

    cc = shutil.which(os.environ.get("CC", "cc")) or shutil.which("gcc")
    if cc is None:
        pytest.skip("needs a C compiler (apt-get install gcc)")
    tmp = tmp_path_factory.mktemp("shim")
    (tmp / "shim.c").write_text(SHIM)
    r = subprocess.run([cc, "-O2", "-shared", "-fPIC", "-o", str(tmp / "shim.so"), str(tmp / "shim.c")],
                       capture_output=True, text=True)
    assert r.returncode == 0, r.stderr
    root = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
    out = {}
    for n, seconds in ((16, 1.0), (512, 1.0), (1024, 0.05), (2048, 0.05)):
        p = subprocess.run([sys.executable, "-c", PROBE, str(n), str(seconds)], capture_output=True, text=True,
                           timeout=600,
                           env={**os.environ, "LD_PRELOAD": str(tmp / "shim.so"), "PYTHONPATH": root}, cwd=root)
        assert p.returncode == 0, p.stderr
        out[n] = json.loads(p.stdout.strip().splitlines()[-1])
    return out


def test_nothing_is_allocated_per_step_or_per_vehicle_while_stepping(probes):
    """From the third block on (caches warm), stepping allocates only per block (the observers' arrays of a block,
    in C: NumPy's buffers), never per step in the loop nor per vehicle: per step, 512 vehicles make as many C
    allocations as 16 do, about one; and the collector never runs while stepping."""
    per_step = {}
    for n in (16, 512):
        probe = probes[n]
        t = np.array([m[0] for m in probe["marks"]])
        counts = np.array([m[1] for m in probe["marks"]])
        assert len(counts) >= 8, probe["marks"]
        steps = (t[-1] - t[2]) / 0.001
        per_step[n] = (counts[-1] - counts[2]) / steps
        assert probe["collections"] == 0, (n, probe["collections"])
    assert per_step[512] <= per_step[16] + 1, per_step
    assert per_step[512] < 5, per_step


def test_a_vehicle_costs_at_most_64_kib_of_resident_memory(probes):
    """The resident memory while stepping grows by at most 64 KiB per vehicle of native FMUs (instances, wiring, the
    compiled loop's arrays, the evaluation), from 1,024 to 2,048 vehicles: sizes at which the one-off costs (the
    block's rows, capped at BLOCK_BYTES) are paid already."""
    page = os.sysconf("SC_PAGE_SIZE")
    rss = {n: int(probes[n]["marks"][-1][2]) * page for n in (1024, 2048)}
    per_vehicle = (rss[2048] - rss[1024]) / 1024
    assert per_vehicle <= 64 * 1024, (rss, per_vehicle / 1024)


@pytest.mark.long
def test_no_n_by_n_array_on_the_way_from_the_scenario_to_the_results(tmp_path, native_fmus):
    """A fleet of 3,000 vehicles on a sparse graph: the Python-traced memory (NumPy's arrays included) never reaches
    one dense n x n float64 matrix (72 MB) from the scenario to the end of the phase; the weights file and the
    resolved scenario grow with the edges (their bytes per vehicle the same at 300 and 3,000 vehicles)."""
    import tracemalloc

    rs = _rs(3000)
    tracemalloc.start()
    try:
        res = _phase(rs, 0.002)
        _, peak = tracemalloc.get_traced_memory()
    finally:
        tracemalloc.stop()
    assert res.complete
    assert peak < 3000 * 3000 * 8, peak / 2**20
    sizes = {}
    for n in (300, 3000):
        out = tmp_path / str(n)
        r = cli("run", "fleet", "--vehicles", n, "--flavour", "native", "--t-learn", "0.004", "--window", "0.002",
                "--t-exp", "0", "--quiet", "--no-figures", "--out", out)
        assert r.returncode == 0, r.stderr
        sizes[n] = {f: (out / f).stat().st_size for f in ("weights.npz", "scenario.toml", "metrics.json")}
        with np.load(out / "weights.npz") as z:
            assert all(z[k].size < n * n for k in z.files), {k: z[k].shape for k in z.files}
    for f in sizes[300]:
        assert sizes[3000][f] / 3000 < 1.3 * sizes[300][f] / 300, (f, sizes)


def test_metrics_hold_arrays_by_vehicle(tmp_path, native_fmus):
    """metrics.json: a number per vehicle in one array per metric (a fleet-wide figure a number), never an object
    per vehicle."""
    r = cli("run", "fleet", "--vehicles", "70", "--flavour", "native", "--t-learn", "0.004", "--window", "0.002",
            "--t-exp", "0.002", "--quiet", "--no-figures", "--out", tmp_path / "o")
    assert r.returncode == 0, r.stderr
    m = json.loads((tmp_path / "o" / "metrics.json").read_text())
    fleet_wide = {"complete", "weight_spread"}
    for phase in ("learning", "experience"):
        assert isinstance(m[phase], dict)
        for key, value in m[phase].items():
            if key in fleet_wide:
                assert not isinstance(value, (list, dict)), key
            else:  # a per-vehicle array: one number per vehicle, no object per vehicle
                assert isinstance(value, list) and len(value) == 70, key
                assert all(isinstance(v, (int, float)) for v in value), key


def test_a_memory_figure_that_is_not_a_size_is_one_line(tmp_path):
    env = {**os.environ, "CDL_FMU_MEMORY_AVAILABLE": "plenty"}
    r = subprocess.run([sys.executable, "-m", "orchestrator", "run", "pair", "--out", str(tmp_path / "o")],
                       capture_output=True, text=True, env=env, timeout=120)
    assert_bad(r, "CDL_FMU_MEMORY_AVAILABLE='plenty'", "not a size")


def _cli_in(address_space_kib, *args, env=None):
    """``cdl-cosim ARGS`` in a fresh process limited to this address space (``ulimit -v``): (result, its CPU
    seconds)."""
    import resource

    before = resource.getrusage(resource.RUSAGE_CHILDREN)
    r = subprocess.run(["bash", "-c", f'ulimit -v {address_space_kib} && exec "$@"', "-", sys.executable, "-m",
                        "orchestrator", *map(str, args)], capture_output=True, text=True, timeout=300,
                       env={**os.environ, **(env or {})})
    after = resource.getrusage(resource.RUSAGE_CHILDREN)
    return r, (after.ru_utime + after.ru_stime) - (before.ru_utime + before.ru_stime)


def test_a_fleet_too_large_is_refused_before_it_is_built(tmp_path):
    """The fleet's size and memory are checked from the vehicle count before a vehicle of it is resolved: in a 1 GB
    address space (resolving a million vehicles takes about 8 GB, ten million 80) the one line, exit 2, in no more
    CPU time than another bad input of `run` takes (a second's margin: both are mostly the imports), nothing
    written; by the per-vehicle figure of the flavour, against the memory CDL_FMU_MEMORY_AVAILABLE gives."""
    limit = 1_000_000  # KiB: about three times a bad input's address space (numpy, numba and pydantic loaded)
    base, base_cpu = _cli_in(limit, "run", "pair", "--engine", "monolithic", "--flavour", "native")
    assert_bad(base, "--engine monolithic")
    native_csv = ["--flavour", "native", "--series", "csv", "--t-learn", "20", "--window", "10"]
    for args, env, needles in (
            (["--vehicles", "10000000"], {}, ["a fleet of 10,000,000 vehicles", "480 KiB per vehicle with the python"]),
            (["--vehicles", "1000000", *native_csv], {"CDL_FMU_MEMORY_AVAILABLE": "2G"},
             ["a fleet of 1,000,000 vehicles", "48 KiB per vehicle with the native", "benchmarks/scale.py",
              "2.0 GiB is available (CDL_FMU_MEMORY_AVAILABLE)", "writers"])):
        r, cpu = _cli_in(limit, "run", "fleet", *args, "--out", tmp_path / "o", env=env)
        assert_bad(r, *needles, "to fit", "--distributed")
        assert cpu < base_cpu + 1.0, (args, cpu, base_cpu)
        assert not (tmp_path / "o").exists()


@needs_mpi
def test_a_rank_is_refused_its_part_before_the_fleet_is_built(tmp_path, monkeypatch):
    """Under mpiexec -n 2 --distributed each rank checks its own half against its share of the machine's memory
    before the fleet is built: one line, from rank 0."""
    monkeypatch.setenv("CDL_FMU_MEMORY_AVAILABLE", "2G")
    r = mpirun(2, "run", "fleet", "--vehicles", "1000000", "--flavour", "native", "--distributed",
               "--out", tmp_path / "o", timeout=120)
    assert_bad(r, "500,000 of the fleet's 1,000,000 vehicles on this rank", "1.0 GiB is available",
               "shared by 2 ranks")
    assert not (tmp_path / "o").exists()


def test_the_api_checks_the_fleet_before_it_is_built(monkeypatch):
    """api.run of api.scenario("fleet", vehicles=...) checks the run's memory from the count, as the CLI does, and
    building the fleet (any use of ``resolved``) checks what building needs: nothing of the fleet is made before
    (the fleet's table of vehicles would fail here); the settings named by the API's words."""
    from orchestrator import api, scenario
    from orchestrator.memory import MemoryTooSmall

    def no_fleet(n):
        raise AssertionError(f"the fleet of {n} vehicles was built before the check")

    monkeypatch.setattr(scenario, "_fleet_dict", no_fleet)
    monkeypatch.setenv("CDL_FMU_MEMORY_AVAILABLE", "2G")
    s = api.scenario("fleet", vehicles=10_000_000)
    assert s.name == "fleet-10000000"
    with pytest.raises(MemoryTooSmall) as e:
        api.run(s, flavour="native")
    assert "a fleet of 10,000,000 vehicles" in str(e.value) and "48 KiB per vehicle" in str(e.value)
    assert "(distributed)" in str(e.value) and "--" not in str(e.value)
    with pytest.raises(MemoryTooSmall, match="10,000,000 vehicles needs about 95.6 GiB of memory to be built"):
        s.set({"simulation.t_learn": 1.0})
    monkeypatch.undo()
    assert api.scenario("fleet", vehicles=3).resolved.n == 3  # a fleet that fits is built when needed


def test_the_memory_estimate_is_the_measured_figure_per_vehicle():
    from orchestrator.memory import BASE, PER_VEHICLE, _bytes, estimate

    a, b = estimate(_rs(1000, series="parquet"), "cosim", 1000), estimate(_rs(2000), "cosim", 2000)
    assert b - a == 1000 * PER_VEHICLE["native"] and a > BASE
    # every series streams: what a run holds does not grow with its length (the figures' rows stop at FIGURE_ROWS)
    long, longer = (estimate(_rs(10, t_learn=t, t_exp=0.0, output_interval=0.01), "cosim", 10) for t in (500.0, 2000.0))
    assert long == longer and long < BASE + 10 * PER_VEHICLE["native"] + 400 * 2**20
    assert [_bytes(x) for x in ("1024", "2K", "1.5G", "3 MiB", "x")] == [1024, 2048, 3 << 29, 3 << 20, None]


def test_a_large_disconnected_graph_is_one_line(tmp_path):
    """20,000 vehicles as two rings of edges: not connected, found before anything is instantiated."""
    n = 20000
    half = n // 2
    edges = [[i + 1, (i + 1) % half + 1] for i in range(half)] + [[half + i + 1, half + (i + 1) % half + 1]
                                                                 for i in range(half)]
    vehicles = "".join("[[vehicles]]\nreference = { a_x = 1.0, a_y = 1.0 }\n" for _ in range(n))
    f = tmp_path / "two_rings.toml"
    f.write_text(f'name = "rings"\n[simulation]\nt_learn = 1.0\nwbar_window = 0.5\nt_exp = 0.5\n'
                 f"[graph]\nedges = {json.dumps(edges)}\n{vehicles}")
    r = cli("run", f, "--out", tmp_path / "o", "--quiet", timeout=300)
    assert_bad(r, "not connected")
    assert not (tmp_path / "o").exists()
