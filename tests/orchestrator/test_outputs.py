"""Durability: outputs appear complete or not at all, and a run's output folder keeps the user's own files."""
import json

import pytest

from orchestrator.outputs import atomic_path, write_json

from ..helpers import QUICK, cli


def test_a_failed_write_leaves_the_good_file_and_no_temporary(tmp_path):
    target = tmp_path / "metrics.json"
    write_json(target, {"complete": True})
    with pytest.raises(RuntimeError):
        with atomic_path(target) as tmp:
            tmp.write_text('{"complete": fal')  # half-written ...
            raise RuntimeError("crash while writing")  # ... and the process fails
    assert json.loads(target.read_text()) == {"complete": True}
    assert sorted(p.name for p in tmp_path.iterdir()) == ["metrics.json"]


def test_the_file_appears_only_when_complete(tmp_path):
    target = tmp_path / "weights.npz"
    with atomic_path(target) as tmp:
        tmp.write_bytes(b"x" * 10)
        assert not target.exists()
    assert target.read_bytes() == b"x" * 10


def test_a_csv_from_rows_formatted_in_blocks_is_the_same_file(tmp_path):
    """The MPI ranks format their own vehicles' columns (csv_rows) and rank 0 joins the rows: the file is the one
    written from the whole series, and every value reads back exactly (%.17g), NaN, infinities and -0 included."""
    import numpy as np

    from orchestrator.outputs import csv_rows, write_csv

    rng = np.random.default_rng(7)
    series = {"time": np.arange(40) * 1e-3, "plant_1.x": rng.standard_normal(40),
              "controller_1.W_hat[1,1]": rng.standard_normal(40) * 1e-300,
              "plant_2.x": np.r_[np.nan, np.inf, -np.inf, -0.0, rng.standard_normal(36) * 1e12]}
    write_csv(tmp_path / "whole.csv", series)
    blocks = [csv_rows([series["plant_1.x"], series["controller_1.W_hat[1,1]"]]), csv_rows([series["plant_2.x"]])]
    write_csv(tmp_path / "rows.csv", series, rows=[",".join(r) for r in zip(*blocks)])
    assert (tmp_path / "rows.csv").read_bytes() == (tmp_path / "whole.csv").read_bytes()
    text = (tmp_path / "whole.csv").read_text().splitlines()
    assert text[0] == 'time,plant_1.x,"controller_1.W_hat[1,1]",plant_2.x'
    back = np.loadtxt(tmp_path / "whole.csv", delimiter=",", skiprows=1)
    np.testing.assert_array_equal(back, np.column_stack(list(series.values())))
    assert np.signbit(back[3, 3])
    with pytest.raises(ValueError, match="formatted rows"):
        write_csv(tmp_path / "short.csv", series, rows=blocks[1][:-1])


@pytest.mark.integration
def test_out_folder_keeps_the_users_files(tmp_path, fmu_cache):
    out = tmp_path / "out"
    (out / "figures").mkdir(parents=True)
    (out / "survey.csv").write_text("mine\n")
    (out / "notes.txt").write_text("mine\n")
    (out / "figures" / "my_plot.png").write_bytes(b"mine")
    (out / "learning.csv").write_text("an earlier run's\n")
    r = cli("run", "pair", *QUICK, "--out", out)
    assert r.returncode == 0, r.stderr
    assert (out / "survey.csv").read_text() == "mine\n" and (out / "notes.txt").read_text() == "mine\n"
    assert (out / "figures" / "my_plot.png").read_bytes() == b"mine"
    assert (out / "learning.csv").read_text() != "an earlier run's\n"  # the run's own file is replaced
    r = cli("run", "pair", "--t-learn", "0.4", "--window", "0.2", "--t-exp", "0.2", "--quiet", "--out", out)
    assert r.returncode == 0 and (out / "figures" / "DLC_tracking_error.png").exists()
    assert (out / "figures" / "my_plot.png").read_bytes() == b"mine"
