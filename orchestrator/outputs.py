"""Writing a run's outputs: atomically (temporary name, then rename), CSV, JSON, TOML."""
from __future__ import annotations

import io
import json
import os
import tempfile
from contextlib import contextmanager
from pathlib import Path
from typing import List, Optional

import numpy as np

from cdl_fmu.archive import file_mode

from .fmi_master.errors import BadInput

__all__ = ["atomic_path", "csv_rows", "write_csv", "write_parquet", "write_json", "write_toml", "read_metrics",
           "OWN_FILES", "PHASES", "clear_own_outputs"]

#: the phases whose series a run writes (<phase>.csv or <phase>.parquet)
PHASES = ("learning", "experience", "learning_noncooperative", "experience_noncooperative", "experience_no_nn")
#: every file a run writes into its output folder (a re-run replaces these, and only these)
OWN_FILES = ("metrics.json", "weights.npz", "weights_noncooperative.npz", "scenario.toml", "ssp.csv",
             *(f"{p}.{ext}" for p in PHASES for ext in ("csv", "parquet")))


def clear_own_outputs(out_dir: Path) -> None:
    """Remove a previous run's outputs from ``out_dir``: the files of :data:`OWN_FILES` and the figures
    a run makes, nothing else (a user's own files in the folder are kept)."""
    from .figures import FIGURE_FILES

    out_dir = Path(out_dir)
    for name in OWN_FILES:  # and what a killed run left under a temporary name (atomic_path's, ParquetSeries')
        for stale in [*out_dir.glob(f".{name}.*.part*"), *out_dir.glob(f"{name}/.part-*.part")]:
            stale.unlink(missing_ok=True)
    for name in OWN_FILES:
        p = out_dir / name
        if p.is_dir() and p.suffix == ".parquet":  # a distributed run's dataset: its ranks' files
            for part in p.glob("part-*.parquet"):
                part.unlink()
            try:
                p.rmdir()
            except OSError:
                pass
        else:
            p.unlink(missing_ok=True)
    figures = out_dir / "figures"
    if figures.is_dir():
        for name in FIGURE_FILES:
            (figures / name).unlink(missing_ok=True)
        try:
            figures.rmdir()  # only if nothing of the user's is left in it
        except OSError:
            pass


@contextmanager
def atomic_path(path: Path):
    """Yield a temporary path beside ``path``; rename it onto ``path`` only if the block succeeds, with the mode a new
    file gets under the umask."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".part" + path.suffix, dir=path.parent)
    os.close(fd)
    try:
        yield Path(tmp)
        os.chmod(tmp, file_mode())  # the umask's mode (mkstemp's is 0600), as any other new file of the user's
        os.replace(tmp, path)
    except BaseException:
        try:
            os.unlink(tmp)
        except FileNotFoundError:
            pass
        raise


def csv_rows(columns) -> List[str]:
    """The rows of these equally long columns as CSV text without line ends: each value at full float precision
    (%.17g), comma-separated, as :func:`write_csv` writes them."""
    if not len(columns):
        return []
    data = np.column_stack([np.asarray(c, dtype=float) for c in columns])
    buf = io.StringIO()
    np.savetxt(buf, data, delimiter=",", fmt="%.17g")
    return buf.getvalue().splitlines()


def write_csv(path: Path, series: dict, rows: Optional[List[str]] = None) -> None:
    """``time`` first, then the ``<instance>.<variable>`` columns, full float precision (%.17g).
    Names with a comma (``W_hat[1,1]``) are quoted as RFC 4180 says. ``rows``: the columns after ``time``
    already formatted by :func:`csv_rows` (the MPI ranks format the columns they recorded, each its own, at
    once); the file is the same."""
    import csv

    cols = list(series)
    head = io.StringIO()
    csv.writer(head, lineterminator="").writerow(cols)
    if rows is None:
        lines = csv_rows([series[c] for c in cols])
    else:
        times = csv_rows([series["time"]])
        if len(rows) != len(times):
            raise ValueError(f"{len(rows)} formatted rows for {len(times)} times")
        lines = [f"{t},{r}" if r else t for t, r in zip(times, rows)]
    with atomic_path(path) as tmp:
        with open(tmp, "w", encoding="utf-8") as f:
            f.write(head.getvalue() + "\n")
            f.writelines(line + "\n" for line in lines)


def write_parquet(path: Path, series: dict, n: int, sensor: bool) -> None:
    """A wide series in memory (``time`` and the columns of :func:`cdl_fmu.results.series_columns`) as the Parquet
    series of :mod:`orchestrator.series` (one row per time and vehicle)."""
    from cdl_fmu.results import series_columns, vehicle_columns

    from .series import ParquetSeries

    cols = vehicle_columns(sensor)
    t = series["time"]
    data = np.column_stack([series[c] for c in series_columns(n, sensor=sensor)]).reshape(len(t), n, len(cols)) \
        if len(t) else np.zeros((0, n, len(cols)))
    out = ParquetSeries(path, np.arange(1, n + 1), cols)
    out.extend(t, data)
    out.close()


def write_json(path: Path, obj) -> None:
    with atomic_path(path) as tmp:
        tmp.write_text(json.dumps(obj, indent=2, allow_nan=True) + "\n", encoding="utf-8")


def write_toml(path: Path, data: dict) -> None:
    import tomli_w

    with atomic_path(path) as tmp:
        tmp.write_bytes(tomli_w.dumps(data).encode("utf-8"))


def read_metrics(run_dir: Path) -> dict:
    """A run folder's ``metrics.json``; BadInput naming the file when it is missing or not JSON."""
    p = Path(run_dir) / "metrics.json"
    try:
        return json.loads(p.read_text())
    except FileNotFoundError:
        raise BadInput(f"{p}: no such file (not a run folder)") from None
    except (OSError, ValueError) as exc:
        raise BadInput(f"{p}: cannot be read as JSON ({exc})") from None
