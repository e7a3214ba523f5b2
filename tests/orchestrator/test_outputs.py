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


def test_a_csv_streamed_in_blocks_and_joined_from_parts_is_one_file(tmp_path):
    """The CSV series is written a block at a time (CsvSeries), and a distributed run's ranks each stream their own
    vehicles' columns into a part that is joined line by line: the same bytes as one write of the whole series, every
    value read back exactly (%.17g), NaN, infinities and -0 included; a killed writer's torn last line is left out
    of the join and of the reader."""
    import numpy as np

    from orchestrator.series import CsvSeries, csv_part, join_csv_parts, read_series

    rng = np.random.default_rng(7)
    t = np.arange(40) * 1e-3
    cols = ["plant_1.x", "controller_1.W_hat[1,1]", "plant_2.x"]
    data = np.column_stack([rng.standard_normal(40), rng.standard_normal(40) * 1e-300,
                            np.r_[np.nan, np.inf, -np.inf, -0.0, rng.standard_normal(36) * 1e12]])
    whole = CsvSeries(tmp_path / "whole.csv", cols)
    whole.extend(t, data)
    whole.close()
    text = (tmp_path / "whole.csv").read_text().splitlines()
    assert text[0] == 'time,plant_1.x,"controller_1.W_hat[1,1]",plant_2.x' and len(text) == 41
    blocks = CsvSeries(tmp_path / "blocks.csv", cols)
    parts = [CsvSeries(csv_part(tmp_path / "joined.csv", 0), cols[:2], header=False),
             CsvSeries(csv_part(tmp_path / "joined.csv", 1), cols[2:], time=False, header=False)]
    for a, b in ((0, 7), (7, 8), (8, 40)):
        blocks.extend(t[a:b], data[a:b])
        parts[0].extend(t[a:b], data[a:b, :2])
        parts[1].extend(t[a:b], data[a:b, 2:])
    for w in (blocks, *parts):
        w.close()
    with open(csv_part(tmp_path / "joined.csv", 1), "ab") as f:
        f.write(b"0.5")  # a torn line, as a kill leaves it
    assert join_csv_parts(tmp_path / "joined.csv", cols, [csv_part(tmp_path / "joined.csv", r) for r in (0, 1)]) == 40
    for name in ("blocks.csv", "joined.csv"):
        assert (tmp_path / name).read_bytes() == (tmp_path / "whole.csv").read_bytes(), name
    assert not list(tmp_path.glob(".joined*"))
    s = read_series(tmp_path / "whole.csv")
    back = np.column_stack([s[c] for c in s.columns])
    np.testing.assert_array_equal(back, np.column_stack([t, data]))
    assert np.signbit(s["plant_2.x"][3])
    with open(tmp_path / "whole.csv", "ab") as f:
        f.write(b"0.04,1,2")
    assert len(read_series(tmp_path / "whole.csv")["time"]) == 40


def test_a_writer_continues_where_a_checkpoint_left_it(tmp_path):
    """CSV: cut back to the checkpoint's bytes and continued, the file of one uninterrupted writer; Parquet: the
    segments after the checkpoint's dropped, the same values in the same order."""
    import numpy as np
    import pyarrow.dataset as ds

    from orchestrator.series import CsvSeries, ParquetSeries

    rng = np.random.default_rng(8)
    t, rows = np.arange(50) * 0.01, rng.standard_normal((50, 3, 2))
    ref = CsvSeries(tmp_path / "ref.csv", [f"plant_{v}.{c}" for v in (1, 2, 3) for c in "xy"])
    ref.extend(t, rows)
    ref.close()
    w = CsvSeries(tmp_path / "run.csv", ref.columns)
    w.extend(t[:20], rows[:20])
    at = w.position()
    w.extend(t[20:33], rows[20:33])  # written after the checkpoint, then the process is killed
    w._f.close()
    w = CsvSeries(tmp_path / "run.csv", ref.columns, resume_at=at)
    w.extend(t[20:], rows[20:])
    w.close()
    assert (tmp_path / "run.csv").read_bytes() == (tmp_path / "ref.csv").read_bytes()
    pref = ParquetSeries(tmp_path / "ref.parquet", [1, 2, 3], ["plant.x", "plant.y"])
    pref.extend(t, rows)
    pref.close()
    p = ParquetSeries(tmp_path / "run.parquet", [1, 2, 3], ["plant.x", "plant.y"])
    p.extend(t[:20], rows[:20])
    p.cut()
    at = p.position()
    p.extend(t[20:45], rows[20:45])
    p.cut()  # a later segment, then killed
    p = ParquetSeries(tmp_path / "run.parquet", [1, 2, 3], ["plant.x", "plant.y"], segment=at)
    p.extend(t[20:], rows[20:])
    p.close()
    assert ds.dataset(str(tmp_path / "run.parquet")).to_table().equals(ds.dataset(str(tmp_path / "ref.parquet"))
                                                                       .to_table())


@pytest.mark.long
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
    from orchestrator.series import series_files

    assert set(series_files(out)) == {"learning", "experience"}  # the user's survey.csv is no series
    assert (out / "figures" / "my_plot.png").read_bytes() == b"mine"
    assert (out / "learning.csv").read_text() != "an earlier run's\n"  # the run's own file is replaced
    r = cli("run", "pair", "--t-learn", "0.4", "--window", "0.2", "--t-exp", "0.2", "--quiet", "--out", out)
    assert r.returncode == 0 and (out / "figures" / "DLC_tracking_error.png").exists()
    assert (out / "figures" / "my_plot.png").read_bytes() == b"mine"
