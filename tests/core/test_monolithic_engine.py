
import numpy as np

from cdl_fmu.core.fleet import FleetSetup, VehicleSetup
from cdl_fmu.core.graph import graph_from_edges, ring
from cdl_fmu.core.metrics import weight_spread
from cdl_fmu.core.reference import PAPER_REFERENCES
from cdl_fmu.monolithic import series_columns, simulate_phase


def test_short_learning_run_tracks_and_weights_agree():
    fleet = FleetSetup(vehicles=tuple(VehicleSetup() for _ in range(4)), references=PAPER_REFERENCES,
                       graph=graph_from_edges(4, ring(4)), step=2e-3, t_learn=16.0, window=4.0,
                       assignment=(2, 0, 1, 3)).validate()
    r = simulate_phase(fleet, 16.0, fleet.references, learning=True, record_interval=0.1)
    s = r.series
    assert list(s)[1:] == series_columns(4)
    t = s["time"]
    for i in range(1, 5):
        e = s[f"vehicle_{i}.tracking_error"]
        early = np.sqrt(np.mean(e[(t > 1) & (t < 4)] ** 2))
        late = np.sqrt(np.mean(e[t > 12] ** 2))
        assert late < 0.5 * early, (i, early, late)
    # consensus: weights of all vehicles close to each other relative to their size
    assert weight_spread(r.W_final) < 0.02 * np.abs(r.W_final).max()
    assert r.W_bar.shape == (4, 25, 2) and np.isfinite(r.W_bar).all()
