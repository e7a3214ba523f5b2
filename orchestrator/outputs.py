"""Writing a run's outputs: atomically (temporary name, then rename), CSV, JSON, TOML."""
from __future__ import annotations

import json
import os
import tempfile
from contextlib import contextmanager
from pathlib import Path

import numpy as np

from .errors import BadInput

__all__ = ["atomic_path", "write_csv", "write_json", "write_toml", "read_metrics", "OWN_FILES", "clear_own_outputs"]

#: every file a run writes into its output folder (a re-run replaces these, and only these)
OWN_FILES = ("metrics.json", "weights.npz", "weights_noncooperative.npz", "scenario.toml", "ssp.csv", "learning.csv",
             "experience.csv",
             "learning_noncooperative.csv", "experience_noncooperative.csv", "experience_no_nn.csv")


def clear_own_outputs(out_dir: Path) -> None:
    """Remove a previous run's outputs from ``out_dir``: the files of :data:`OWN_FILES` and the figures
    a run makes, nothing else (a user's own files in the folder are kept)."""
    from .figures import FIGURE_FILES

    out_dir = Path(out_dir)
    for name in OWN_FILES:
        (out_dir / name).unlink(missing_ok=True)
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
    """Yield a temporary path beside ``path``; rename it onto ``path`` only if the block succeeds."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".part" + path.suffix, dir=path.parent)
    os.close(fd)
    try:
        yield Path(tmp)
        os.replace(tmp, path)
    except BaseException:
        try:
            os.unlink(tmp)
        except FileNotFoundError:
            pass
        raise


def write_csv(path: Path, series: dict) -> None:
    """``time`` first, then the ``<instance>.<variable>`` columns, full float precision (%.17g).
    Names with a comma (``W_hat[1,1]``) are quoted as RFC 4180 says."""
    import csv
    import io

    cols = list(series)
    data = np.column_stack([np.asarray(series[c], dtype=float) for c in cols]) if cols else np.zeros((0, 0))
    head = io.StringIO()
    csv.writer(head, lineterminator="").writerow(cols)
    with atomic_path(path) as tmp:
        np.savetxt(tmp, data, delimiter=",", header=head.getvalue(), comments="", fmt="%.17g")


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
