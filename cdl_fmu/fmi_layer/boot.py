"""Bootstrap of a cdl-fmu FMU's Python side, run by the FMU's binary (``fmi2_layer.c`` with ``backend_python.c``).

Shipped as ``resources/cdlfmu_boot.py`` and run once per loaded binary with ``runpy``;
``load_class`` is then called at each ``fmi2Instantiate``. It imports this build's code
under this build's own module names, read from ``resources/cdlfmu_layer.txt``:

* the bundled package is ``cdl_fmu_<hash of its sources>``, so two builds never share
  modules, and two copies of one build (the same name means the same content) do;
* the slave script is imported as ``_cdlfmu_<stem>_<hash>``, not by its bare stem;
* when a module of this build is already loaded but its folder was deleted (a host that
  extracts, runs and removes each FMU in turn), the package is pointed at this copy;
* nothing is put on ``sys.path`` (no growth per instance), except, when the binary started
  the interpreter itself, the site-packages the FMU was built with (NumPy's, Numba's).

Uses only the standard library: it runs before anything else of the FMU is importable.
"""
import importlib.util
import os
import sys

_CONFIGS = {}


def read_config(path):
    """The ``key<TAB>value`` lines of the configuration file (``site`` may repeat; ``var`` lines are the C side's)."""
    cfg = _CONFIGS.get(path)
    if cfg is None:
        cfg = {"site": []}
        with open(path, encoding="utf-8") as f:
            for line in f:
                key, _, value = line.rstrip("\r\n").partition("\t")
                if key == "site":
                    cfg["site"].append(value)
                elif key != "var" and key not in cfg:
                    cfg[key] = value
        _CONFIGS[path] = cfg
    return cfg


def _add_site_dirs(cfg):
    """The interpreter was started by the FMU (a non-Python host): add the build's site-packages."""
    want = cfg.get("python_version", "")
    if want != "%d.%d" % sys.version_info[:2]:
        return  # another Python (CDL_FMU_PYTHON): its own site-packages are already there
    import site

    for d in cfg["site"]:
        if d and os.path.isdir(d) and d not in sys.path:
            site.addsitedir(d)


def _repoint(name, directory):
    """Point an already loaded package of this build (and its subpackages) at ``directory`` if its
    own folder is gone; same name, same content."""
    prefix = name + "."
    for key, mod in list(sys.modules.items()):
        if key != name and not key.startswith(prefix):
            continue
        path = getattr(mod, "__path__", None)
        if path is None:
            continue
        sub = os.path.join(directory, *key.split(".")[1:])
        if not any(os.path.isdir(p) for p in path) and os.path.isdir(sub):
            path[:] = [sub]


def _load(name, path, package_dir=None):
    """Import the file ``path`` as module ``name`` (a package when ``package_dir`` is given), once."""
    spec = importlib.util.spec_from_file_location(
        name, path, submodule_search_locations=None if package_dir is None else [package_dir])
    mod = importlib.util.module_from_spec(spec)
    sys.modules[name] = mod
    try:
        spec.loader.exec_module(mod)
    except BaseException:
        del sys.modules[name]
        raise
    return mod


def _package(name, directory):
    mod = sys.modules.get(name)
    if mod is not None:
        _repoint(name, directory)
        return mod
    init = os.path.join(directory, "__init__.py")
    if not os.path.isfile(init):
        raise ImportError(f"the FMU has no package {name} in {os.path.dirname(directory)}")
    return _load(name, init, directory)


def _module(name, path):
    return sys.modules.get(name) or _load(name, path)


def load_class(resources, config_path, started_here):
    """The slave class of the FMU whose resources folder is ``resources``."""
    cfg = read_config(config_path)
    if started_here:
        _add_site_dirs(cfg)
    try:
        import numpy  # noqa: F401  (the one third-party package every slave needs)
    except ImportError as exc:
        raise ImportError(f"this FMU needs NumPy in the Python that runs it ({sys.executable}): {exc}; "
                          "install it there or set CDL_FMU_PYTHON to a python3 that has it") from None
    try:
        import pythonfmu  # noqa: F401  (the host's, if it has it)
    except ImportError:
        _package("pythonfmu", os.path.join(resources, "pythonfmu"))
    _package(cfg["package"], os.path.join(resources, cfg["package"]))
    mod = _module(cfg["module"], os.path.join(resources, cfg["script"]))
    return getattr(mod, cfg["class"])
