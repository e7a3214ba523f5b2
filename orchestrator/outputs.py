"""A run's own files: their names, and JSON and TOML written atomically (:func:`cdl_fmu.files.atomic_path`: a
temporary name in the file's folder, flushed to disk, renamed). The series are :mod:`orchestrator.series`'; the run
folder's rules (what is replaced, when) are :mod:`orchestrator.run_folder`'s."""
from __future__ import annotations

import json
from pathlib import Path

from cdl_fmu.files import atomic_path

from .fmi_master.errors import BadInput

__all__ = ["atomic_path", "write_json", "write_toml", "read_metrics", "OWN_FILES", "PHASES"]

#: the phases whose series a run writes (<phase>.csv or <phase>.parquet)
PHASES = ("learning", "experience", "learning_noncooperative", "experience_noncooperative", "experience_no_nn")
#: every file a run writes into its output folder (a run that completes replaces these, and only these, and the
#: figures)
OWN_FILES = ("metrics.json", "weights.npz", "weights_noncooperative.npz", "scenario.toml", "ssp.csv",
             *(f"{p}.{ext}" for p in PHASES for ext in ("csv", "parquet")))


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
        staged = Path(run_dir) / "incomplete" / "metrics.json"
        if staged.exists():
            raise BadInput(f"{p}: no such file (the folder holds no complete run; the run that did not complete is in "
                           f"{staged.parent})") from None
        raise BadInput(f"{p}: no such file (not a run folder)") from None
    except (OSError, ValueError) as exc:
        raise BadInput(f"{p}: cannot be read as JSON ({exc})") from None
