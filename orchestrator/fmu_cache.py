"""Where the master finds its FMUs: a flag, the scenario, or a content-addressed build cache."""
from __future__ import annotations

import hashlib
import os
import sys
from pathlib import Path
from typing import Callable, Dict, Optional

from cdl_fmu.build import PACKAGE_DIR, build_all
from cdl_fmu.slaves import FMU_OF_ROLE, SLAVES
from cdl_fmu.toolchain import cache_root

from .fmi_master.loader import FmuLoadError, FmuModel, load_model, release
from .fmi_master.pythonfmu_compat import EXTRACTED

__all__ = ["ROLES", "default_fmu_dir", "ensure_built", "load_models"]

#: the roles a scenario may fill with FMUs of its own ([fmus]), and our FMU for each
ROLES = {role: model for role, model in FMU_OF_ROLE.items() if role != "sensor"}


def _source_hash() -> str:
    """Everything that goes into an FMU: the core, the slaves, the FMI layer and its backends (C sources and
    bootstrap), the native equations, the build scripts, PythonFMU's version and the Python the FMUs record."""
    import pythonfmu

    h = hashlib.sha256(pythonfmu.__version__.encode())
    h.update(sys.executable.encode())
    files = [p for sub in ("core", "slaves", "fmi_layer", "native") for ext in ("*.py", "*.c", "*.h")
             for p in sorted((PACKAGE_DIR / sub).glob(ext))]
    for p in files + [PACKAGE_DIR / "build.py", PACKAGE_DIR / "archive.py", PACKAGE_DIR / "toolchain.py"]:
        h.update(p.relative_to(PACKAGE_DIR).as_posix().encode())
        h.update(p.read_bytes())
    return h.hexdigest()[:16]


def default_fmu_dir(flavour: str = "python", fmi_version: int = 2) -> Path:
    """``$CDL_FMU_CACHE`` or ``~/.cache/cdl-fmu``, one subfolder per flavour, FMI version and version of the FMU
    sources."""
    base = cache_root()
    name = f"fmus-{_source_hash()}" if flavour == "python" else f"{flavour}-{_source_hash()}"
    return base / (name if fmi_version == 2 else f"fmi3-{name}")


def ensure_built(directory: Optional[Path] = None, quiet: bool = False, flavour: str = "python",
                 fmi_version: int = 2) -> Path:
    """The cache folder with all FMUs of a flavour and FMI version built from the installed sources (built if
    missing)."""
    d = Path(directory) if directory else default_fmu_dir(flavour, fmi_version)
    if not all((d / f"{m}.fmu").exists() for m in SLAVES):
        if not quiet:
            print(f"cdl-cosim: building the {flavour} FMUs into {d}", file=sys.stderr)
        tmp = d.with_name(d.name + f".tmp{os.getpid()}")
        build_all(tmp, quiet=quiet, flavour=flavour, fmi_version=fmi_version)
        tmp.mkdir(parents=True, exist_ok=True)
        d.parent.mkdir(parents=True, exist_ok=True)
        import shutil

        complete = all((d / f"{m}.fmu").exists() for m in SLAVES)
        if complete:  # another process (a sweep's other point) built the same, content-addressed FMUs first:
            shutil.rmtree(tmp)  # its folder stays, and is in use
        else:
            if d.exists():
                shutil.rmtree(d)
            try:
                os.replace(tmp, d)
            except OSError:  # replaced by another process in between: the same FMUs
                shutil.rmtree(tmp, ignore_errors=True)
    return d


def load_models(rs, fmu_dir: Optional[Path] = None, quiet: bool = False,
                check: Optional[Callable[[Dict[str, FmuModel]], None]] = None) -> Dict[str, FmuModel]:
    """Load the four FMUs: per-role paths of the scenario, else fmu_dir, else the build cache; ``check`` (the
    models by role) may refuse them. When anything fails, the FMUs this call extracted are removed again (none has
    been instantiated), so a refused set of FMUs leaves nothing behind."""
    flavour, version = rs.model.fmus.flavour, rs.model.fmus.fmi_version
    paths = {role: rs.fmu_path(role) for role in ROLES}
    if any(p is None for p in paths.values()):
        d = Path(fmu_dir) if fmu_dir else ensure_built(quiet=quiet, flavour=flavour, fmi_version=version)
        for role, name in ROLES.items():
            paths[role] = paths[role] or d / f"{name}.fmu"
    models = {}
    guids = rs.model.fmus.guids or {}
    before = set(map(id, EXTRACTED.values()))
    try:
        for role, p in paths.items():
            models[role] = load_model(p)
            want = guids.get(role)
            if want is not None and models[role].model_description.guid != want:
                raise FmuLoadError(f"{p}: GUID {models[role].model_description.guid} differs from the scenario's "
                                   f"fmus.guids.{role} = {want} (a different build of the FMU)")
        if rs.sensor is not None:  # the pose sensor of the scenario's [sensor] table: always ours
            d = Path(fmu_dir) if fmu_dir else ensure_built(quiet=quiet, flavour=flavour, fmi_version=version)
            models["sensor"] = load_model(d / f"{FMU_OF_ROLE['sensor']}.fmu")
        _check_interface(models)
        if check is not None:
            check(models)
    except Exception:
        for m in models.values():
            if id(m) not in before:
                release(m)
        raise
    return models


def _check_interface(models: Dict[str, FmuModel]) -> None:
    """Every variable the master sets or reads must exist with the right causality (any FMU with the
    interface may stand in for a role, e.g. a user's own plant model)."""
    from cdl_fmu.slaves.interface import BY_ROLE

    for role, variables in BY_ROLE.items():
        if role not in models:
            continue
        m = models[role]
        for caus in ("parameter", "input", "output"):
            m.require([v.name for v in variables if v.causality == caus and not v.optional], caus)
