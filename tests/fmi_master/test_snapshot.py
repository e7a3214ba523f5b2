"""An execution at rest as data (orchestrator/fmi_master/snapshot.py): a snapshot taken at a point, restored into a new
execution of the same structure, continues bit for bit as the uninterrupted run, for every loop, stepping algorithm,
interface and FMI version, both flavours and a sensor; the restored outputs are checked; an FMU that cannot serialise
its state is named."""
import numpy as np
import pytest

from orchestrator.fleet import phase_structure
from orchestrator.fmi_master.execution import Execution
from orchestrator.fmi_master.observers import Pause, Recorder
from orchestrator.fmi_master.snapshot import unserialisable
from orchestrator.fmu_cache import load_models
from orchestrator.scenario import builtin, parse, with_overrides

pytestmark = pytest.mark.integration

CASES = [("python", "cs", "compiled", "feedthrough", 2, False), ("python", "cs", "interpreted", "jacobi", 2, False),
         ("native", "cs", "compiled", "jacobi", 2, True), ("native", "cs", "interpreted", "feedthrough", 2, False),
         ("native", "me", "compiled", "feedthrough", 2, False), ("native", "me", "interpreted", "feedthrough", 2, True),
         ("native", "cs", "compiled", "feedthrough", 3, False), ("native", "me", "compiled", "feedthrough", 3, False)]


def _scenario(flavour, interface, stepping, fmi_version, sensor):
    rs = with_overrides(builtin("paper"), flavour=flavour, interface_type=interface, fmi_version=fmi_version,
                        t_learn=0.3, wbar_window=0.1, stepping=stepping)
    if sensor:
        data = rs.to_toml_dict()
        data["sensor"] = {"noise_std": 1e-3, "period": 0.004}
        rs = parse(data, rs.source, rs.base_dir)
    return rs


def _run(rs, models, structure, loop, stepping, pause_at=None, resume=None):
    """The phase stepped to its end: (recorded series, bus at the end, the snapshot taken at ``pause_at``)."""
    K, h = 300, rs.fleet.step
    taken = {}
    with Execution(structure, models, rs.model.fmus.interface_type) as ex:
        algo = ex.algorithm(stepping)
        rec = Recorder(ex.bus, ex.wiring.recorded_idx, structure.references(structure.recorded), K, h, 0.002)
        obs = [rec]
        if pause_at is not None:
            obs.append(Pause(lambda a, b: [k for k in (pause_at,) if a <= k < b],
                             lambda k: taken.update(state=ex.snapshot(), k=k)))
        start = 0
        if resume is not None:
            k, state = resume
            assert ex.restore(state, algo) == []
            start = k + 1
        ex.run(algo, K, h, obs, loop=loop, start=start)
        return rec.series(), ex.bus.copy(), taken


@pytest.mark.parametrize("flavour, interface, loop, stepping, fmi_version, sensor", CASES)
def test_a_restored_execution_continues_bit_for_bit(native_fmus, native3_fmus, flavour, interface, loop, stepping,
                                                    fmi_version, sensor):
    rs = _scenario(flavour, interface, stepping, fmi_version, sensor)
    models = load_models(rs, quiet=True)
    structure = phase_structure(rs, 0.3, learning=True, references=rs.reference)
    whole, bus, taken = _run(rs, models, structure, loop, stepping, pause_at=137)
    assert taken["k"] == 137 and taken["state"].fmu.size > 0
    assert len(taken["state"].sizes) == structure.n_components
    part, bus2, _ = _run(rs, models, structure, loop, stepping, resume=(137, taken["state"]))
    n = len(part["time"])
    assert n == len([t for t in whole["time"] if t > 137 * rs.fleet.step + 1e-12])
    for c in whole:
        assert np.array_equal(whole[c][-n:], part[c]), c
    assert np.array_equal(bus, bus2)


def test_a_restore_that_does_not_give_back_the_saved_outputs_is_named(native_fmus):
    rs = _scenario("native", "cs", "feedthrough", 2, False)
    models = load_models(rs, quiet=True)
    structure = phase_structure(rs, 0.3, learning=True, references=rs.reference)
    _, _, taken = _run(rs, models, structure, "compiled", "feedthrough", pause_at=50)
    state = taken["state"]
    with Execution(structure, models) as ex:
        slot = ex.wiring.slot_of("plant_2.x")
        state.bus[slot] += 1e-9  # as if the FMU gave back another value than it had
        assert ex.restore(state, ex.algorithm("feedthrough")) == ["plant_2.x"]


def test_an_fmu_that_cannot_serialise_its_state_is_named(native_fmus, tmp_path):
    from orchestrator.fmi_master.loader import load_model

    from ..helpers import unserialisable_fmu

    fmu = unserialisable_fmu(native_fmus / "UnicyclePlant.fmu", tmp_path / "Plant.fmu")
    m = load_model(fmu, "UnicyclePlant")
    try:
        assert unserialisable([m]) == [str(fmu)]
    finally:
        m.cleanup()
    good = load_model(native_fmus / "UnicyclePlant.fmu", "UnicyclePlant")
    try:
        assert unserialisable([good]) == []
    finally:
        good.cleanup()
