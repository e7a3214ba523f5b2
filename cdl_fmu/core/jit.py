"""Optional compilation of the core's one-vehicle path with Numba.

The core's equations are written once, with NumPy ufuncs, so that they run on arrays
(all vehicles at once, in the monolithic simulator) and, compiled, on floats (one
vehicle, in the FMU slaves). Two decorators make that work:

* :func:`compilable` marks a core function as callable from compiled code. It stays the
  plain Python function for Python callers; Numba compiles the same source on first use
  inside a kernel.
* :func:`jit` compiles a slave *kernel* (:mod:`cdl_fmu.core.kernels`), one call per FMI
  step, with the compiled code cached on disk.

Without Numba (not installed, or ``CDL_FMU_JIT=0``) both decorators return the function
unchanged: the kernels then run as Python, with the same results up to rounding, only
slower. The on-disk cache is keyed by a hash of every source file of the core, so an
edit anywhere in the core recompiles every kernel (Numba's own cache only watches the
file that holds the compiled function). It lives in ``CDL_FMU_JIT_CACHE`` or
``~/.cache/cdl-fmu/jit``.
"""
from __future__ import annotations

import functools
import hashlib
import os
from pathlib import Path

__all__ = ["ENABLED", "compilable", "jit", "cache_dir", "first_compile"]

_CORE = Path(__file__).resolve().parent


def _wanted() -> bool:
    return os.environ.get("CDL_FMU_JIT", "1").strip().lower() not in ("0", "no", "false", "off")


try:
    if not _wanted():
        raise ImportError("disabled by CDL_FMU_JIT")
    import numba
    from numba.extending import register_jitable as _register_jitable
    ENABLED = True
except ImportError:  # pragma: no cover - exercised by the CDL_FMU_JIT=0 tests in a subprocess
    numba = None
    ENABLED = False


@functools.lru_cache(maxsize=None)
def _core_hash() -> str:
    h = hashlib.sha256()
    for f in sorted(_CORE.glob("*.py")):
        h.update(f.name.encode())
        h.update(f.read_bytes())
    return h.hexdigest()[:16]


def cache_dir(package: str = "") -> Path:
    """Directory of the compiled kernels of this version of the core, imported as ``package`` (default:
    this copy's own name). An FMU's bundled copy (``cdl_fmu_<hash>``) has the core's sources but not
    its module names, and Numba's cached code refers to its globals by module name."""
    root = os.environ.get("CDL_FMU_JIT_CACHE") or os.path.join(os.path.expanduser("~"), ".cache", "cdl-fmu", "jit")
    package = package or __name__.split(".")[0]
    return Path(root) / (f"core-{_core_hash()}" if package == "cdl_fmu" else f"{package}-core-{_core_hash()}")


def first_compile(package: str = "", module: str = "kernels") -> bool:
    """Whether the compiled functions of ``module`` (the slaves' ``kernels``, or the monolithic engine's
    ``closed_loop``) of this version of the core, imported as ``package``, are not compiled yet (the next
    run compiles them, once)."""
    return ENABLED and not any(cache_dir(package).glob(f"*{module}.*.nbi"))


def compilable(func):
    """Let compiled kernels call ``func`` (a core function on floats and arrays); returns ``func``
    itself (Numba's ``register_jitable``)."""
    if ENABLED:
        return _register_jitable(func)
    return func


def jit(func):
    """Compile a kernel with Numba (cached on disk); without Numba, return it unchanged."""
    if ENABLED:
        try:
            return numba.njit(cache=True)(func)
        except RuntimeError:  # no writable place for a cache: compile in every process instead
            return numba.njit(func)
    return func


def _install_cache_locator():
    """Put the core's kernels under :func:`cache_dir` (Numba's locator API is internal: if it has moved,
    Numba's own locators are used, which only miss edits to files other than kernels.py)."""
    from numba.core import caching

    base = getattr(caching, "_CacheLocator", None) or getattr(caching, "CacheLocator", None)
    impl = getattr(caching, "CacheImpl", None) or getattr(caching, "_CacheImpl", None)
    if base is None or impl is None or not hasattr(impl, "_locator_classes"):
        return

    class CoreCacheLocator(base):
        def __init__(self, py_func, py_file):
            self._path = str(cache_dir())
            self._py_file = py_file
            self._lineno = py_func.__code__.co_firstlineno

        def get_cache_path(self):
            return self._path

        def get_source_stamp(self):
            return self._path  # the path holds the hash of the core's sources

        def get_disambiguator(self):
            return str(self._lineno)

        @classmethod
        def from_function(cls, py_func, py_file):
            if Path(py_file).resolve().parent != _CORE:
                return None
            self = cls(py_func, py_file)
            try:
                self.ensure_cache_path()
            except OSError:
                return None  # not writable: Numba's own locators take over
            return self

    impl._locator_classes.insert(0, CoreCacheLocator)


if ENABLED:
    _install_cache_locator()
