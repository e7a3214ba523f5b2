"""A phase's time series on disk: CSV for small fleets, Parquet for large ones, and one reader for both.

* **CSV** (``learning.csv``): ``time``, then one column per vehicle and variable (``plant_1.x``, ...,
  ``vehicle_1.tracking_error``), written at the end of the phase from memory. The format of small fleets (up to
  :data:`CSV_UP_TO` vehicles) and of every run that asks for it.
* **Parquet** (``learning.parquet``, Apache Arrow's columnar format): one row per recorded time and vehicle, the
  columns ``time``, ``vehicle`` (1-based) and the variables by role (``plant.x``, ..., ``tracking_error``,
  :func:`cdl_fmu.results.vehicle_columns`), streamed while the run goes, a row group every few recorded times, so
  that memory does not grow with the run and an interrupted run keeps every row group written. A reader takes one
  column, or one vehicle (a filter on ``vehicle``), without the rest: pandas (``pd.read_parquet(f, columns=[...],
  filters=[("vehicle", "==", 7)])``), polars, DuckDB, and xarray through pandas. A distributed run writes it as a
  Parquet dataset, a folder with one file per rank (``learning.parquet/part-<rank>.parquet``), read as one table by
  the same calls; a single process writes one file.

:func:`read_series` reads either into a :class:`Series`: the wide columns by name (``series["plant_7.x"]``), each
read on demand.
"""
from __future__ import annotations

import os
import tempfile
from pathlib import Path
from typing import Dict, List, Sequence

import numpy as np

from cdl_fmu.archive import file_mode

from .fmi_master.errors import BadInput

__all__ = ["FORMATS", "CSV_UP_TO", "series_format", "ParquetSeries", "Series", "read_series", "series_files",
           "ROW_GROUP_ROWS"]

#: the series formats: "auto" (CSV up to CSV_UP_TO vehicles, Parquet above), "csv", "parquet"
FORMATS = ("auto", "csv", "parquet")
#: the largest fleet whose series "auto" writes as CSV
CSV_UP_TO = 64
#: rows (times x vehicles) in a Parquet row group: the rows a run holds before it writes them (about 8 MB)
ROW_GROUP_ROWS = 1 << 15


def series_format(choice: str, vehicles: int) -> str:
    """The format of a run's series: ``choice`` (:data:`FORMATS`), "auto" resolved by the fleet's size."""
    if choice == "auto":
        return "csv" if vehicles <= CSV_UP_TO else "parquet"
    return choice


def _pyarrow():
    try:
        import pyarrow as pa
        import pyarrow.parquet as pq
    except ImportError:  # pragma: no cover - a dependency of the project
        raise BadInput("the Parquet series need pyarrow: pip install pyarrow") from None
    return pa, pq


class ParquetSeries:
    """A phase's recorded rows streamed into a Parquet file: ``extend(t, rows)`` with rows (times, vehicles,
    columns) of the vehicles ``vehicles`` (1-based), a row group every :data:`ROW_GROUP_ROWS` rows; written under a
    temporary name and renamed when closed (after a complete run or an interrupted one), with the umask's mode."""

    def __init__(self, path: Path, vehicles: Sequence[int], columns: Sequence[str]):
        pa, pq = _pyarrow()
        self.pa, self.path = pa, Path(path)
        self.vehicles = np.asarray(vehicles, dtype=np.int32)
        self.columns = list(columns)
        self.schema = pa.schema([("time", pa.float64()), ("vehicle", pa.int32())]
                                + [(c, pa.float64()) for c in self.columns])
        self.path.parent.mkdir(parents=True, exist_ok=True)
        fd, tmp = tempfile.mkstemp(prefix=f".{self.path.name}.", suffix=".part", dir=self.path.parent)
        os.close(fd)
        self.tmp = Path(tmp)
        self.writer = pq.ParquetWriter(str(self.tmp), self.schema)
        self.per_group = max(1, ROW_GROUP_ROWS // max(1, len(self.vehicles)))  # recorded times in a row group
        self._t: List[np.ndarray] = []
        self._rows: List[np.ndarray] = []
        self._held = 0
        self.rows_written = 0

    def extend(self, t: np.ndarray, rows: np.ndarray) -> None:
        self._t.append(np.array(t, dtype=float))
        self._rows.append(np.array(rows, dtype=float))
        self._held += len(t)
        if self._held >= self.per_group:
            self.flush()

    def flush(self) -> None:
        if not self._held:
            return
        t = np.concatenate(self._t)
        rows = np.concatenate(self._rows)  # (times, vehicles, columns)
        m = len(self.vehicles)
        data = rows.reshape(len(t) * m, len(self.columns))
        arrays = [self.pa.array(np.repeat(t, m)), self.pa.array(np.tile(self.vehicles, len(t)))]
        arrays += [self.pa.array(np.ascontiguousarray(data[:, j])) for j in range(len(self.columns))]
        self.writer.write_table(self.pa.Table.from_arrays(arrays, schema=self.schema))
        self.rows_written += len(t) * m
        self._t, self._rows, self._held = [], [], 0

    def close(self) -> None:
        """Write what is held and put the file in place (safe to call more than once)."""
        if self.writer is None:
            return
        try:
            self.flush()
        finally:
            self.writer.close()
            self.writer = None
            os.chmod(self.tmp, file_mode())
            os.replace(self.tmp, self.path)

    def discard(self) -> None:
        if self.writer is not None:
            self.writer.close()
            self.writer = None
        self.tmp.unlink(missing_ok=True)


def series_files(run_dir: Path) -> Dict[str, Path]:
    """A run folder's series by phase: ``<phase>.csv`` or ``<phase>.parquet`` (a file, or a folder of one file per
    rank)."""
    out: Dict[str, Path] = {}
    for p in sorted(Path(run_dir).iterdir()):
        if p.suffix == ".csv" and p.stem != "sweep":
            out[p.stem] = p
        elif p.suffix == ".parquet" and not p.name.startswith("."):
            out[p.stem] = p
    return out


class Series:
    """A phase's series as its wide columns by name, from a CSV or a Parquet file: ``series["plant_7.x"]``,
    ``series["vehicle_7.tracking_error"]``, ``series["time"]``; ``columns`` names them all. A Parquet column is
    read when asked for (that column and ``vehicle``), one vehicle's values ordered by time."""

    def __init__(self, path: Path):
        self.path = Path(path)
        self._cache: Dict[str, np.ndarray] = {}
        if self.path.suffix == ".csv":
            data = np.genfromtxt(self.path, delimiter=",", names=True, deletechars="", dtype=float)
            names = data.dtype.names or ()
            self._cache = {n: np.atleast_1d(data[n]) for n in names}
            self.columns = list(names)
            self._table = None
        else:
            import pyarrow.dataset as ds

            self._table = ds.dataset(str(self.path), format="parquet")
            fields = [f for f in self._table.schema.names if f not in ("time", "vehicle")]
            vehicles = np.unique(self._table.to_table(columns=["vehicle"]).column("vehicle").to_numpy())
            self.vehicles = vehicles
            self.columns = ["time"] + [_wide(v, f) for v in vehicles for f in fields]

    def __contains__(self, name: str) -> bool:
        return name in self.columns

    def __iter__(self):
        return iter(self.columns)

    def __len__(self) -> int:
        return len(self.columns)

    def load(self) -> "Series":
        """Every column read into memory now (a Parquet file read once, whole): the series no longer needs its file."""
        if self._table is not None and len(self._cache) < len(self.columns):
            t = self._table.to_table()
            time, vehicle = t.column("time").to_numpy(), t.column("vehicle").to_numpy()
            order = np.lexsort((time, vehicle))  # by vehicle, then by time
            bounds = np.searchsorted(vehicle[order], self.vehicles)
            ends = np.append(bounds[1:], len(order))
            for name in t.schema.names:
                if name == "vehicle":
                    continue
                values = t.column(name).to_numpy()[order]
                for v, a, b in zip(self.vehicles, bounds, ends):
                    key = "time" if name == "time" else _wide(int(v), name)
                    if key not in self._cache:
                        self._cache[key] = values[a:b]
            self._table = None
        return self

    def field(self, field: str) -> np.ndarray:
        """One variable of every vehicle as a (times, vehicles) matrix, vehicles in increasing order: ``plant.x``,
        ``tracking_error`` (the long names of :func:`cdl_fmu.results.vehicle_columns`). One column read at once."""
        if self._table is None:
            ids = vehicles_in(self.columns)
            return np.column_stack([self[_wide(int(v), field)] for v in ids]) if len(ids) else np.zeros((0, 0))
        t = self._table.to_table(columns=["time", "vehicle", field])
        time, vehicle = t.column("time").to_numpy(), t.column("vehicle").to_numpy()
        order = np.lexsort((vehicle, time))
        return t.column(field).to_numpy()[order].reshape(-1, len(self.vehicles))

    def table(self) -> np.ndarray:
        """Every column, as one NumPy structured array (the CSV's rows; for Parquet, read whole)."""
        out = np.empty(len(self["time"]), dtype=[(c, float) for c in self.columns])
        for c in self.columns:
            out[c] = self[c]
        return out

    def __array__(self, dtype=None, copy=None):
        a = self.table()
        return a if dtype is None else a.astype(dtype)

    def __getitem__(self, name: str) -> np.ndarray:
        if name in self._cache:
            return self._cache[name]
        if self._table is None or name not in self.columns:
            raise KeyError(name)
        import pyarrow.dataset as ds

        if name == "time":
            v, column = int(self.vehicles[0]), "time"
        else:
            v, column = _narrow(name)
        wanted = ["time"] if column == "time" else ["time", column]
        t = self._table.to_table(columns=wanted, filter=ds.field("vehicle") == v)
        order = np.argsort(t.column("time").to_numpy(), kind="stable")
        values = t.column(column).to_numpy()[order]
        self._cache[name] = values
        return values


def _wide(vehicle: int, field: str) -> str:
    """A long-format column of one vehicle by its wide name: plant.x of vehicle 3 -> plant_3.x; tracking_error ->
    vehicle_3.tracking_error."""
    role, dot, var = field.partition(".")
    return f"{role}_{vehicle}.{var}" if dot else f"vehicle_{vehicle}.{field}"


def _narrow(name: str):
    """The inverse of :func:`_wide`: (vehicle, field)."""
    inst, _, var = name.partition(".")
    role, _, k = inst.rpartition("_")
    return int(k), (var if role == "vehicle" else f"{role}.{var}")


def read_series(path: Path) -> Series:
    """A phase's series file (CSV, Parquet file or dataset folder) as a :class:`Series`; BadInput naming the file
    when it cannot be read."""
    try:
        return Series(Path(path))
    except (OSError, ValueError) as exc:
        raise BadInput(f"{path}: cannot be read as a series ({' '.join(str(exc).split())})") from None


def vehicle_of(column: str) -> int:
    """The vehicle (1-based) of a wide series' column: ``controller_12.W_hat[1,2]`` -> 12."""
    return int(column.split(".", 1)[0].rsplit("_", 1)[1])


def vehicles_in(columns: Sequence[str]) -> np.ndarray:
    """The vehicles (1-based) whose plant columns a wide series has."""
    return np.array(sorted({vehicle_of(c) for c in columns if c.startswith("plant_")}))
