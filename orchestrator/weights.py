"""weights.npz: learned W_bar per vehicle with the lattice and the settings needed to reuse it.

Plain NumPy arrays only; read with ``allow_pickle=False``.
"""
from __future__ import annotations

import zipfile
from pathlib import Path

import numpy as np

from cdl_fmu.core.params import LatticeParams
from cdl_fmu.core.rbf import centres

from .fmi_master.errors import BadInput

__all__ = ["WeightsError", "save_weights", "load_weights", "read_npz", "checked_W_bar", "FORMAT"]

#: the file's format: 2 stores the graph as its edges in compressed rows (1 stored the adjacency matrix)
FORMAT = "cdl-fmu-weights-2"
_LATTICE = ("n_v", "n_omega", "v_min", "v_max", "omega_min", "omega_max", "sigma")


class WeightsError(BadInput):
    """A weights file is unreadable or does not match the fleet or lattice (exit 2)."""


def save_weights(path: Path, W_bar, W_final, lattice: LatticeParams, graph, step, t_learn, window,
                 engine: str) -> None:
    """W_bar and W_final (n, N, 2) with the lattice, the graph (``graph_indptr``, ``graph_indices``,
    ``graph_weights``: the neighbours of each vehicle in compressed rows, O(vehicles + edges)) and the settings.
    Written whole under a temporary name, then renamed, with the umask's file mode."""
    from .outputs import atomic_path

    with atomic_path(Path(path)) as tmp, open(tmp, "wb") as f:
        _savez(f, W_bar, W_final, lattice, graph, step, t_learn, window, engine)


def _savez(f, W_bar, W_final, lattice, graph, step, t_learn, window, engine) -> None:
    np.savez(
        f,
        format=np.array(FORMAT),
        W_bar=np.asarray(W_bar, dtype=float),
        W_final=np.asarray(W_final, dtype=float),
        centres=centres(lattice),
        lattice=np.array([float(getattr(lattice, k)) for k in _LATTICE]),
        lattice_fields=np.array(_LATTICE),
        graph_indptr=np.asarray(graph.indptr, dtype=np.int64),
        graph_indices=np.asarray(graph.indices, dtype=np.int64),
        graph_weights=np.asarray(graph.weights, dtype=float),
        step=np.array(float(step)), t_learn=np.array(float(t_learn)), window=np.array(float(window)),
        engine=np.array(engine),
    )


def read_npz(path: Path) -> dict:
    """All arrays of an .npz file, never unpickling anything; WeightsError naming the file otherwise."""
    path = Path(path)
    if not path.exists():
        raise WeightsError(f"{path}: no such weights file")
    if not zipfile.is_zipfile(path):
        raise WeightsError(f"{path}: not a readable .npz weights file (not a zip archive)")
    try:
        with np.load(path, allow_pickle=False) as z:
            return {k: z[k] for k in z.files}
    except (zipfile.BadZipFile, OSError, EOFError) as exc:
        raise WeightsError(f"{path}: not a readable .npz weights file ({' '.join(str(exc).split())})") from None
    except ValueError as exc:
        raise WeightsError(f"{path}: refused: {' '.join(str(exc).split())} (pickled data is never loaded)") from None


def checked_W_bar(path: Path, data: dict, N: int, n=None) -> np.ndarray:
    """The W_bar array of a weights file's ``data``: floats of shape (n, N, 2), all finite."""
    for key in ("W_bar", "lattice"):
        if key not in data:
            raise WeightsError(f"{path}: missing array '{key}'")
    W = data["W_bar"]
    want = f"({n if n is not None else 'n'}, {N}, 2)"
    if W.dtype.kind != "f" or W.ndim != 3 or W.shape[1:] != (N, 2) or (n is not None and W.shape[0] != n):
        raise WeightsError(f"{path}: W_bar has shape {W.shape}, expected {want} for this fleet and lattice")
    if not np.isfinite(W).all():
        raise WeightsError(f"{path}: W_bar contains NaN or infinite entries")
    return W


def load_weights(path: Path, n: int, lattice: LatticeParams) -> np.ndarray:
    """W_bar (n, N, 2) from a weights file, checked against the fleet size and the lattice."""
    path = Path(path)
    data = read_npz(path)
    W = checked_W_bar(path, data, lattice.N, n)
    lat = data["lattice"]
    want = np.array([float(getattr(lattice, k)) for k in _LATTICE])
    if lat.shape != want.shape or not np.allclose(lat, want, rtol=0, atol=1e-12):
        raise WeightsError(f"{path}: learned on a different RBF lattice {lat.tolist()} "
                           f"(this scenario: {want.tolist()}, fields {list(_LATTICE)})")
    return W
