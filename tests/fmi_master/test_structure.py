"""The system structure as plain data: a phase's structure, its partition for distributed ranks, and the
observers' contract with the loop (no FMU is loaded here)."""
import numpy as np
import pytest

from orchestrator.fleet import W_NAMES, phase_structure
from orchestrator.fmi_master.errors import RunAborted
from orchestrator.fmi_master.master import run_loop
from orchestrator.fmi_master.observers import ProgressReport, Recorder, StopCheck, record_every
from orchestrator.fmi_master.structure import Component, Connection, Links, SystemStructure
from orchestrator.scenario import builtin


@pytest.fixture(scope="module")
def fleet5():
    rs = builtin("fleet", vehicles=5)
    return rs, phase_structure(rs, 2.0, learning=True, references=rs.reference)


def test_a_phase_structure_is_every_vehicle_and_the_exchange(fleet5):
    rs, st = fleet5
    assert [g.name for g in st.groups] == ["plant", "observer", "controller", "reference"]
    assert [c.name for c in list(st.components())[:6]] == ["plant_1", "plant_2", "plant_3", "plant_4", "plant_5",
                                                            "observer_1"]
    assert st.n_components == 4 * 5 and all(len(g) == 5 for g in st.groups)
    assert st.exchange.group == "controller" and st.exchange.n == 5
    g = rs.fleet.graph
    assert np.array_equal(st.exchange.indptr, g.indptr) and np.array_equal(st.exchange.indices, g.indices)
    assert st.component("controller_3").reals["degree"] == g.dense()[2].sum()
    assert st.component("controller_3").strings == {"mode": "learning"}
    assert "plant_5.x" in st.references(st.recorded) and "controller_2.W_hat[1,1]" in st.references(st.observed)
    # a group's values are columns over the vehicles: a handful of objects whatever the fleet's size
    plants = st.group("plant")
    assert all(isinstance(a, np.ndarray) and a.shape == (5,) for a in plants.reals.values())
    assert len(st.links) == 5 and sum(len(lk) for lk in st.links) == len(list(st.connections()))


def test_partition_keeps_the_vertices_closed_loops_and_restricts_the_exchange(fleet5):
    _, st = fleet5
    remote = object()
    part = st.partition([1, 2], remote)
    names = {c.name for c in part.components()}
    assert names == {f"{r}_{i}" for r in ("plant", "observer", "controller", "reference") for i in (2, 3)}
    assert part.group("controller").instances == ["controller_2", "controller_3"]
    assert part.exchange.vertices.tolist() == [1, 2] and part.exchange.remote is remote
    assert np.array_equal(part.exchange.indptr, st.exchange.indptr)  # the whole graph: sums need the halo's rows

    def inside(ref):
        return ref.split(".")[0] in names

    cons = list(part.connections())
    assert cons and all(inside(c.src) and inside(c.dst) for c in cons)
    assert len(cons) == 2 * len(list(st.connections())) // 5
    assert part.references(part.recorded) == [r for r in st.references(st.recorded) if inside(r)]
    assert part.references(part.observed) == [f"controller_{i}.{v}" for i in (2, 3) for v in W_NAMES]
    assert part.group("plant").reals["m"].shape == (2,)
    # the parts of a partition cover the system once
    parts = [st.partition(v) for v in ([0], [1, 2], [3, 4])]
    assert sorted(c.name for p in parts for c in p.components()) == sorted(c.name for c in st.components())
    assert sum(len(list(p.connections())) for p in parts) == len(list(st.connections()))


def test_partition_refuses_what_only_the_exchange_may_do(fleet5):
    _, st = fleet5
    with pytest.raises(ValueError, match=r"vertices \[7\]"):
        st.partition([1, 7])
    crossing = SystemStructure(st.groups, st.links + [Links("plant", ["x"], "observer", ["x"], [0], [1])],
                               st.functions)
    with pytest.raises(ValueError, match="controller_1 .vertex 0. is connected"):
        crossing.partition([1])
    with pytest.raises(ValueError, match="no graph"):
        SystemStructure(st.groups, st.links).partition([0])


def test_named_components_and_connections_are_groups_and_links_of_one():
    st = SystemStructure.of([Component("a", "A.fmu", {"p": 1.5}), Component("b", "B.fmu", strings={"m": "x"})],
                            [Connection("a.y", "b.u")], recorded=["a.y", "a.z", "b.w"])
    assert [(g.name, g.instances) for g in st.groups] == [("a", ["a"]), ("b", ["b"])]
    assert st.component("a") == Component("a", "A.fmu", {"p": 1.5})
    assert list(st.connections()) == [Connection("a.y", "b.u")]
    assert st.recorded == [("a", ("y", "z")), ("b", ("w",))]
    with pytest.raises(ValueError, match="no instance 'c'"):
        SystemStructure.of([Component("a", "A.fmu")], [Connection("c.y", "a.u")])


class _Algo:
    """The loop's view of an algorithm: a bus and a wiring slot map; stepping counts up one bus value."""

    def __init__(self):
        self.w = type("W", (), {})()
        self.w.bus = np.zeros(1)
        self.w.slot_name = lambda s: "a.y"

    def communicate(self):
        pass

    def step(self, t, h):
        self.w.bus[0] += 1.0


def test_observers_see_every_point_and_a_stop_keeps_what_they_saw():
    algo, seen = _Algo(), []
    rec = Recorder(algo.w.bus, np.array([0]), ["a.y"], steps=10, h=0.1, interval=0.3)
    assert record_every(0.1, 0.3) == 3

    class Stop:
        def __call__(self, t):
            if t > 0.45:
                raise RunAborted(f"stopped at t={t:g}", t)

    with pytest.raises(RunAborted) as info:
        run_loop(algo, 10, 0.1, [rec, StopCheck(Stop(), 10), ProgressReport(seen.append)])
    assert info.value.time == pytest.approx(0.5)
    s = rec.series()
    np.testing.assert_allclose(s["time"], [0.0, 0.3])
    np.testing.assert_array_equal(s["a.y"], [0.0, 3.0])
    np.testing.assert_allclose(seen, [0.1, 0.2, 0.3, 0.4])  # the stop came first at t = 0.5
    # a run to its end: the last point is recorded (10 is no multiple of 3) and no stop is asked there
    algo, asked = _Algo(), []
    rec = Recorder(algo.w.bus, np.array([0]), ["a.y"], steps=10, h=0.1, interval=0.3)
    assert run_loop(algo, 10, 0.1, [rec, StopCheck(asked.append, 10)]) == 10
    np.testing.assert_array_equal(rec.series()["a.y"], [0, 3, 6, 9, 10])
    assert len(asked) == 10 and max(asked) == pytest.approx(0.9)


class _Probe:
    """A function of one output into one input (the wiring knows functions by their sources and targets)."""

    def __init__(self, src, dst):
        self.src, self.dst = src, dst

    def sources(self):
        return [self.src]

    def targets(self):
        return [self.dst]


def test_partition_keeps_the_functions_inside_a_part_and_refuses_one_across(fleet5):
    _, st = fleet5
    inner, outer = _Probe("plant_2.x", "controller_3.degree"), _Probe("plant_5.x", "observer_5.x")
    part = SystemStructure(st.groups, st.links, st.functions + [inner, outer]).partition([1, 2])
    assert part.functions[1:] == [inner] and part.exchange is part.functions[0]
    across = SystemStructure(st.groups, st.links, st.functions + [_Probe("plant_1.x", "observer_2.x")])
    with pytest.raises(ValueError, match="only the exchange may"):
        across.partition([1])


def _rank_structure(n, learning):
    from orchestrator.scenario import with_overrides

    rs = with_overrides(builtin("fleet", vehicles=n), t_learn=2.0, wbar_window=1.0, t_exp=1.0)
    W = None if learning else np.random.default_rng(n).normal(size=(n, 25, 2))
    return rs, W


@pytest.mark.parametrize("learning", [True, False])
def test_a_ranks_structure_is_its_vehicles_and_the_graph(learning):
    """phase_structure(vehicles=...) builds only that part, O(its vehicles) plus the graph: the arrays a part of 64
    vehicles makes (the peak of the traced memory, NumPy's arrays included) is as large in a fleet of 2,000 as in one
    of 500, where building every column of the fleet and slicing it peaked 0.5 MB higher; and the part is the whole
    structure's partition, value for value."""
    import tracemalloc

    part = list(range(100, 164))
    rs, W = _rank_structure(200, learning)
    phase_structure(rs, 2.0, learning=learning, references=rs.reference, W_learned=W, vehicles=part)  # compiled
    made = {}
    for n in (500, 2000):
        rs, W = _rank_structure(n, learning)
        tracemalloc.start()
        try:
            tracemalloc.reset_peak()
            st = phase_structure(rs, 2.0, learning=learning, references=rs.reference, W_learned=W, vehicles=part)
            made[n] = tracemalloc.get_traced_memory()[1]
        finally:
            tracemalloc.stop()
        whole = phase_structure(rs, 2.0, learning=learning, references=rs.reference, W_learned=W).partition(part)
        for a, b in zip(st.groups, whole.groups):
            assert a.instances == b.instances and a.reals.keys() == b.reals.keys() and a.strings == b.strings
            assert all(np.array_equal(a.reals[k], b.reals[k]) for k in a.reals), a.name
        assert st.exchange.vertices.tolist() == part and st.exchange.indptr is rs.fleet.graph.indptr
    assert made[2000] - made[500] < 16 * 1024, made  # the part's arrays: about 60 KB at either size


def test_a_block_looks_up_an_observers_slots_once_per_run():
    """compiled.Block: the columns of a read-only slot array (an observer's, the same every block) are found once for
    the run's blocks (counted: indexing of the slot-to-column map), a writable one's every time; the values are the
    rows' gathered columns either way, at every point or those a mask picks (its rows taken once per block)."""
    from orchestrator.fmi_master.compiled import Block

    class Counted(np.ndarray):
        lookups = 0

        def __getitem__(self, key):
            if isinstance(key, np.ndarray):
                Counted.lookups += 1
            return np.asarray(super().__getitem__(key))

    rng = np.random.default_rng(3)
    watched = np.array([7, 3, 4, 5, 9, 1])
    col = np.full(12, -1, dtype=np.intp).view(Counted)
    col[watched] = np.arange(len(watched))
    fixed_run = np.array([3, 4, 5])  # consecutive columns: a view of the rows
    fixed_gather = np.array([[9, 7], [1, 3]])
    for a in (fixed_run, fixed_gather):
        a.setflags(write=False)
    writable = np.array([5, 7])
    lookups, mask = {}, np.array([True, False, True, True])
    for k in range(5):
        rows = rng.normal(size=(4, len(watched)))
        block = Block(4 * k, 4 * k + 4, 0.001, 100, np.arange(4 * k, 4 * k + 4), rows, col, lookups)
        before = Counted.lookups
        for slots in (fixed_run, fixed_gather, writable):
            for where in (None, mask, mask.copy()):
                want = rows if where is None else rows[where]
                assert np.array_equal(block.values(slots, where), want[:, np.asarray(col)[slots]])
        assert Counted.lookups - before == (2 if k == 0 else 0) + 3, k  # the fixed two once, the writable each time
    assert np.shares_memory(block.values(fixed_run), rows)
    with pytest.raises(ValueError, match="no observer watches"):
        block.values(np.array([0]))
