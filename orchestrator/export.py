"""``cdl-cosim export-controller``: the learned knowledge as a drop-in controller FMU.

The FMU is a CdlController whose start values are the experience mode, one vehicle's W_bar as
``W_learned[i,j]`` and the lattice it was learned on, so a Simulink or Modelica user gets the
trained controller without any parameter to set.
"""
from __future__ import annotations

import tempfile
import textwrap
from pathlib import Path

import numpy as np

from cdl_fmu.build import build_script
from cdl_fmu.fmi.cdl_controller import N_OMEGA, N_V

from .weights import WeightsError, read_npz

__all__ = ["export_controller"]

SCRIPT = '''
"""Trained CDL controller: vehicle {vehicle} of {source}."""
import dataclasses

from cdl_fmu.fmi.cdl_controller import CdlController as Fmi2Slave
from cdl_fmu.fmi.cdl_controller import VARIABLES as _VARIABLES

STARTS = {starts!r}


class TrainedCdlController(Fmi2Slave):
    """CdlController in experience mode with learned constant weights as start values."""

    description = {description!r}
    VARIABLES = tuple(dataclasses.replace(v, start=STARTS[v.name]) if v.name in STARTS else v for v in _VARIABLES)
'''


def export_controller(weights: Path, vehicle: int, out: Path) -> Path:
    """Build the trained controller of ``vehicle`` (1-based) from a weights.npz into ``out``."""
    weights = Path(weights)
    data = read_npz(weights)
    for key in ("W_bar", "lattice", "lattice_fields"):
        if key not in data:
            raise WeightsError(f"{weights}: missing array '{key}'")
    W = data["W_bar"]
    if W.ndim != 3 or W.shape[1:] != (N_V * N_OMEGA, 2):
        raise WeightsError(f"{weights}: W_bar has shape {W.shape}, expected (n, {N_V * N_OMEGA}, 2)")
    if not np.isfinite(W).all():
        raise WeightsError(f"{weights}: W_bar contains NaN or infinite entries")
    if not 1 <= vehicle <= W.shape[0]:
        raise WeightsError(f"{weights}: vehicle {vehicle} is out of range (1..{W.shape[0]})")
    lattice = dict(zip([str(f) for f in data["lattice_fields"]], data["lattice"].tolist()))
    if (lattice.get("n_v"), lattice.get("n_omega")) != (N_V, N_OMEGA):
        raise WeightsError(f"{weights}: lattice {lattice} is not the FMU's {N_V} x {N_OMEGA}")
    starts = {f"W_learned[{i},{j}]": float(W[vehicle - 1, i - 1, j - 1]) for i in range(1, 26) for j in (1, 2)}
    starts.update({"rbf_v_min": lattice["v_min"], "rbf_v_max": lattice["v_max"], "rbf_omega_min": lattice["omega_min"],
                   "rbf_omega_max": lattice["omega_max"], "rbf_sigma": lattice["sigma"], "mode": "experience"})
    description = (f"Trained CDL controller (experience mode): W_bar of vehicle {vehicle} from {weights.name}, "
                   f"lattice {N_V}x{N_OMEGA} on [{lattice['v_min']:g}, {lattice['v_max']:g}] x "
                   f"[{lattice['omega_min']:g}, {lattice['omega_max']:g}], sigma {lattice['sigma']:g}")
    out = Path(out)
    with tempfile.TemporaryDirectory(prefix="cdl_export_") as tmp:
        script = Path(tmp) / "trained_cdl_controller.py"
        script.write_text(textwrap.dedent(SCRIPT.format(vehicle=vehicle, source=weights.name, starts=starts,
                                                        description=description)))
        return build_script(script, out)
