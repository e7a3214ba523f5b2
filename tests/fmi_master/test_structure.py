"""The system structure as plain data: a phase's structure, its partition for distributed ranks, and the
observers' contract with the loop (no FMU is loaded here)."""
import numpy as np
import pytest

from orchestrator.fleet import W_NAMES, phase_structure
from orchestrator.fmi_master.master import Connection, RunAborted, run_loop
from orchestrator.fmi_master.observers import ProgressReport, Recorder, StopCheck, sample_steps
from orchestrator.fmi_master.structure import SystemStructure
from orchestrator.scenario import builtin


@pytest.fixture(scope="module")
def fleet5():
    rs = builtin("fleet", vehicles=5)
    return rs, phase_structure(rs, 2.0, learning=True, references=rs.reference)


def test_a_phase_structure_is_every_vehicle_and_the_exchange(fleet5):
    rs, st = fleet5
    assert [c.name for c in st.components[:4]] == ["plant_1", "observer_1", "controller_1", "reference_1"]
    assert len(st.components) == 4 * 5
    assert list(st.exchange.instances) == [f"controller_{i}" for i in range(1, 6)]
    np.testing.assert_array_equal(st.exchange.adjacency, rs.fleet.adjacency)
    assert st.component("controller_3").reals["degree"] == rs.fleet.adjacency[2].sum()
    assert st.component("controller_3").strings == {"mode": "learning"}
    assert "plant_5.x" in st.recorded and "controller_2.W_hat[1,1]" in st.observed


def test_partition_keeps_the_vertices_closed_loops_and_restricts_the_exchange(fleet5):
    _, st = fleet5
    remote = object()
    part = st.partition([1, 2], remote)
    names = {c.name for c in part.components}
    assert names == {f"{r}_{i}" for r in ("plant", "observer", "controller", "reference") for i in (2, 3)}
    assert list(part.exchange.instances) == ["controller_2", "controller_3"]
    assert list(part.exchange.rows) == [1, 2] and part.exchange.remote is remote
    np.testing.assert_array_equal(part.exchange.adjacency, st.exchange.adjacency)  # the whole graph: sums need it
    inside = lambda ref: ref.split(".")[0] in names  # noqa: E731
    assert part.connections and all(inside(c.src) and inside(c.dst) for c in part.connections)
    assert len(part.connections) == 2 * len(st.connections) // 5
    assert part.recorded == [r for r in st.recorded if inside(r)]
    assert part.observed == [f"controller_{i}.{v}" for i in (2, 3) for v in W_NAMES]
    # the parts of a partition cover the system once
    parts = [st.partition(v) for v in ([0], [1, 2], [3, 4])]
    assert sorted(c.name for p in parts for c in p.components) == sorted(c.name for c in st.components)
    assert sum(len(p.connections) for p in parts) == len(st.connections)


def test_partition_refuses_what_only_the_exchange_may_do(fleet5):
    _, st = fleet5
    with pytest.raises(ValueError, match=r"vertices \[7\]"):
        st.partition([1, 7])
    crossing = SystemStructure(st.components, st.connections + [Connection("plant_1.x", "observer_2.x")],
                               st.functions)
    with pytest.raises(ValueError, match="controller_1 .vertex 0. is connected"):
        crossing.partition([1])
    with pytest.raises(ValueError, match="no graph"):
        SystemStructure(st.components, st.connections).partition([0])


class _Algo:
    """The loop's view of an algorithm: a bus and a wiring slot map; stepping counts up one bus value."""

    def __init__(self):
        self.w = type("W", (), {})()
        self.w.bus = np.zeros(1)
        self.w.slot = {"a.y": 0}

    def communicate(self):
        pass

    def step(self, t, h):
        self.w.bus[0] += 1.0


def test_observers_see_every_point_and_a_stop_keeps_what_they_saw():
    algo, seen = _Algo(), []
    rec = Recorder(algo.w.bus, np.array([0]), ["a.y"], steps=10, h=0.1, interval=0.3)
    assert sample_steps(10, 0.1, 0.3) == (3, 5)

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
    part = SystemStructure(st.components, st.connections, st.functions + [inner, outer]).partition([1, 2])
    assert part.functions[1:] == [inner] and part.exchange is part.functions[0]
    across = SystemStructure(st.components, st.connections, st.functions + [_Probe("plant_1.x", "observer_2.x")])
    with pytest.raises(ValueError, match="only the exchange may"):
        across.partition([1])
