"""A table-backed PythonFMU slave base: the thin, fast and standard-clean layer under every FMU.

* Every Real variable lives in one float64 array indexed by its value reference, so
  ``fmi2GetReal``/``fmi2SetReal`` on 50-weight vectors are one NumPy indexing each,
  not 50 Python getter calls.
* Outputs with direct feedthrough are recomputed lazily on ``fmi2GetReal`` after an
  input changed (the Reference-FMUs ``calculateValues`` pattern).
* The modelDescription is written here, not by PythonFMU 0.7: units, descriptions,
  ``ModelStructure/Outputs`` with the real dependencies and ``InitialUnknowns``, so
  ``fmpy validate`` reports no problem and masters see no false algebraic loop.
* The FMU state covers the value table and every internal array of the slave
  (``_internal_state``), not only registered variables.

Subclasses are declared in their scripts as ``class Name(Fmi2Slave):`` with this
class imported *as* ``Fmi2Slave``: PythonFMU's C++ loader finds the slave class by
that literal pattern.
"""
from __future__ import annotations

import functools
import json
import math
from typing import ClassVar, Optional
from xml.etree.ElementTree import Element, SubElement

import numpy as np
from pythonfmu import Fmi2Slave as _PythonFmuSlave
from pythonfmu.enums import Fmi2Causality, Fmi2Status, Fmi2Variability
from pythonfmu.variables import Integer, Real, String

from cdl_fmu.core.kernels import all_finite
from cdl_fmu.slaves.interface import (
    BASE_UNITS,
    DEFAULT_STEP,
    UNITS,
    Var,  # noqa: F401 (re-exported: slave scripts declare with it)
)

__all__ = ["Var", "TableSlave", "FmuInputError"]

GENERATION_TOOL = "cdl-fmu"


class FmuInputError(ValueError):
    """An input or parameter of the FMU is invalid (NaN, infinite, out of domain)."""


def guarded(fallback):
    """Make an FMI entry point exception-free.

    No Python exception may cross PythonFMU 0.7's C++ wrapper: it answers fmi2Fatal with
    "unknown error" and corrupts the interpreter's reference counts (the slave and its
    class are released once more than they were taken), which crashes the process later,
    typically in a garbage collection. So a failure is logged at error level with its
    message, the slave is marked failed, and the entry point returns ``fallback(self)``.
    A failed slave answers every later ``fmi2DoStep`` with fmi2Discard.
    """

    def decorate(method):
        @functools.wraps(method)
        def wrapper(self, *args):
            try:
                return method(self, *args)
            except Exception as exc:
                msg = str(exc)
                if not msg.startswith(f"{self.instance_name}:"):
                    msg = f"{self.instance_name}: {type(exc).__name__}: {msg}"
                self.fail(msg)
                return fallback(self, *args)

        return wrapper

    return decorate


_CAUSALITY = {"parameter": Fmi2Causality.parameter, "input": Fmi2Causality.input,
              "output": Fmi2Causality.output}
_VARIABILITY = {"fixed": Fmi2Variability.fixed, "tunable": Fmi2Variability.tunable,
                "continuous": Fmi2Variability.continuous, "discrete": Fmi2Variability.discrete,
                "constant": Fmi2Variability.constant}


#: every slave class, referenced for the life of the process: PythonFMU 0.7's wrapper can release
#: a slave class once more than it took it when an instance is freed (seen with classes defined in
#: generated scripts: the next instantiation then reads freed memory). One extra reference per
#: class makes that harmless.
_CLASSES: list = []


class TableSlave(_PythonFmuSlave):
    """Base of the cdl-fmu slaves; see the module docstring."""

    def __init_subclass__(cls, **kwargs):
        super().__init_subclass__(**kwargs)
        _CLASSES.append(cls)

    #: The variables of the FMU, Real ones first (their index is their value reference).
    VARIABLES: ClassVar[tuple] = ()
    author = "cdl-fmu"
    license = "MIT"
    version = "0.1.0"
    description = ""
    #: the DefaultExperiment's stepSize [s]
    default_step: ClassVar[float] = DEFAULT_STEP
    capabilities = {"canGetAndSetFMUstate": "true", "canSerializeFMUstate": "true",
                    "canHandleVariableCommunicationStepSize": "true"}

    def __init__(self, **kwargs):
        super().__init__(**kwargs)
        reals = [v for v in self.VARIABLES if v.type == "Real"]
        others = [v for v in self.VARIABLES if v.type != "Real"]
        self._vars = reals + others
        self._n_real = len(reals)
        self._values = np.array([float(v.start) for v in reals])
        # String and Integer values, by name
        self._strings = {v.name: (int(v.start) if v.type == "Integer" else str(v.start)) for v in others}
        self.vr = {v.name: k for k, v in enumerate(self._vars)}
        settable = [v.causality in ("input", "parameter") for v in reals]
        self._settable = np.array(settable, dtype=bool)
        self._inputs = np.array([k for k, v in enumerate(reals) if v.causality == "input"], dtype=np.intp)
        self._input_index = _index(self._inputs)  # a slice when the inputs are consecutive
        # outputs with direct feedthrough: recomputed on read after an input changed
        self._ft_mask = np.array([v.causality == "output" and bool(v.depends) for v in reals], dtype=bool)
        self._get_plans: dict = {}
        self._set_plans: dict = {}
        # [dirty, initialized, failed] and the longest step taken in one piece (solver_step, else infinity):
        # shared with our FMI layer (_value_table, _fast_path)
        self._flags = np.array([1, 0, 0], dtype=np.uint8)
        self._step_limit = np.array([math.inf])
        self._failure: Optional[str] = None
        for k, v in enumerate(self._vars):
            if v.type == "Real":
                var = Real(v.name, causality=_CAUSALITY[v.causality], description=v.description,
                           variability=_VARIABILITY[v.fmi_variability],
                           getter=(lambda k=k: float(self._values[k])),
                           setter=(lambda x, k=k: self._set_one(k, x)))
            else:
                kind = Integer if v.type == "Integer" else String
                var = kind(v.name, causality=_CAUSALITY[v.causality], description=v.description,
                           variability=_VARIABILITY[v.fmi_variability],
                           getter=(lambda n=v.name: self._strings[n]),
                           setter=(lambda x, n=v.name, t=v.type: self._set_string(n, int(x) if t == "Integer" else x)))
            self.register_variable(var, nested=False)

    @property
    def _dirty(self) -> bool:
        """An input changed since the feedthrough outputs were last computed (our FMI layer sets it too, when it
        writes inputs into the table itself)."""
        return bool(self._flags[0])

    @_dirty.setter
    def _dirty(self, value: bool) -> None:
        self._flags[0] = value

    @property
    def _initialized(self) -> bool:
        """Initialization mode has been left (the internal state exists)."""
        return bool(self._flags[1])

    @_initialized.setter
    def _initialized(self, value: bool) -> None:
        self._flags[1] = value

    @property
    def _solver_step(self) -> Optional[float]:
        """The FMU's checked ``solver_step`` (None for an FMU that declares none): the step limit, shared."""
        hs = float(self._step_limit[0])
        return None if hs == math.inf else hs

    @property
    def failure(self) -> Optional[str]:
        """The message of the failure that ended this instance, or None."""
        return self._failure

    @failure.setter
    def failure(self, message: Optional[str]) -> None:
        self._failure = message
        self._flags[2] = message is not None

    def _value_table(self):
        """The value table for our FMI layer's direct Real gets and sets (those that need no Python: see
        backend_python.c): the addresses of the values (float64), of the settable and feedthrough masks (one byte
        each) and of the flags (dirty, initialized, failed: one byte each), and the number of Real variables. The
        arrays live as long as the slave and are never reallocated."""
        return (self._values.ctypes.data, self._settable.ctypes.data, self._ft_mask.ctypes.data,
                self._flags.ctypes.data, self._n_real)

    def _fast_path(self):
        """For our FMI layer's steps and feedthrough reads without the Python entry points (backend_python.c):
        the addresses of the input value references (intp) and their number and of the step limit (float64), and
        the bound ``_step``, ``_refresh`` and ``_fast_failed`` (the flags are the value table's).

        The layer steps with ``_step(t, h)`` directly (once per substep no longer than the step limit, t = t0 +
        j dt, as :meth:`do_step` does) when the instance has not failed and every input is finite; it then marks
        the table dirty and checks every value is finite, as :meth:`do_step` does, and calls :meth:`do_step`
        itself when a check before the step fails (which then reports the cause). A read of a feedthrough output
        after an input changed calls ``_refresh()`` and clears the dirty flag, as :meth:`get_real` does. An
        exception from either goes to :meth:`_fast_failed`.

        None (every call goes through the Python entry points) for a slave class that overrides ``do_step``,
        ``get_real``, ``_substeps`` or ``_check_values``: the layer must not step around what it adds."""
        cls = type(self)
        if any(getattr(cls, m) is not getattr(TableSlave, m) for m in ("do_step", "get_real", "_substeps",
                                                                     "_check_values")):
            return None
        return (self._inputs.ctypes.data, len(self._inputs), self._step_limit.ctypes.data, self._step, self._refresh,
                self._fast_failed)

    @guarded(lambda self, exc, t, h: False)
    def _fast_failed(self, exc: BaseException, t: Optional[float], h: Optional[float]) -> bool:
        """An exception raised by ``_step(t, h)`` (t None: by ``_refresh()``, for a read) on our FMI layer's fast
        path, or (exc None) values not finite after such a step: recorded exactly as :meth:`do_step` or
        :meth:`get_real` would record it. Returns False, the entry point's own answer to a failure."""
        if exc is None:
            self._check_values(t, h)
        elif not isinstance(exc, Exception):
            raise exc
        elif t is not None:
            raise self._step_error(exc, t)
        else:
            raise exc
        return False

    def _get_plan(self, vrs):
        """(index into the value table, whether the read includes an output with direct feedthrough)
        for a list of value references."""
        return _cached(self._get_plans, vrs,
                       lambda key: (_index(key), bool(self._ft_mask[list(key)].any())), self._check_real)

    def _set_plan(self, vrs):
        """The index into the value table for a list of settable value references."""
        return _cached(self._set_plans, vrs, _index, self._check_settable)

    def _check_settable(self, vrs) -> None:
        self._check_real(vrs)
        ok = self._settable[list(vrs)]
        if not ok.all():
            names = [self._vars[vr].name for vr, o in zip(vrs, ok) if not o]
            raise FmuInputError(f"{', '.join(names)} cannot be set (outputs)")

    def _check_real(self, vrs) -> None:
        bad = [vr for vr in vrs if not 0 <= vr < self._n_real]
        if bad:
            raise TypeError(f"value reference(s) {bad} are not Real variables of {self.modelName}")

    def _free_instance(self) -> None:
        """Called by our FMI binary at fmi2FreeInstance: drop the registered variables, whose getters
        and setters refer back to the slave, so the instance is freed at once rather than at the
        cyclic garbage collector's next full pass (resident memory stays flat over instantiate/free
        cycles)."""
        self.vars.clear()
        self._get_plans.clear()
        self._set_plans.clear()

    def fail(self, message: str) -> None:
        """Record a failure: logged at error level (the master sees the message and the status)."""
        if self.failure is None:
            self.failure = message
        self.log(message, Fmi2Status.error)

    # ------------------------------------------------------------------ values
    def _set_one(self, k: int, x: float) -> None:
        self._values[k] = x
        self._dirty = True

    def _set_string(self, name: str, x: str) -> None:
        self._strings[name] = x
        self._dirty = True

    def block(self, first: str, count: int) -> slice:
        """Slice of ``count`` consecutive Real variables starting at ``first``."""
        k = self.vr[first]
        return slice(k, k + count)

    def view(self, first: str, count: int) -> np.ndarray:
        """The value-table entries of ``count`` consecutive Real variables from ``first``, as a view
        (the kernels read inputs from it and write outputs into it; the table is never reallocated)."""
        return self._values[self.block(first, count)]

    @guarded(lambda self, vrs: [0.0] * len(vrs))
    def get_real(self, vrs):
        index, touches_ft = self._get_plan(vrs)
        if touches_ft and self._dirty and self._initialized:
            self._refresh()
            self._dirty = False
        return self._values[index].tolist()

    @guarded(lambda self, vrs, values: None)
    def set_real(self, vrs, values):
        self._values[self._set_plan(vrs)] = values
        self._dirty = True

    # --------------------------------------------------------------- lifecycle
    def setup_experiment(self, start_time: float, stop_time=None, tolerance=None):
        self.start_time = float(start_time)

    @guarded(lambda self: None)
    def exit_initialization_mode(self):
        try:
            self._read_solver_step()
            self._initialize()
        except ValueError as exc:  # a parameter out of its domain: name it, and the instance
            raise FmuInputError(f"{self.instance_name}: {exc}") from None
        self._initialized = True
        self._refresh()
        self._dirty = False

    @guarded(lambda self, t, h: False)
    def do_step(self, current_time: float, step_size: float) -> bool:
        if self.failure is not None:
            self.log(f"{self.failure} (the instance has failed; free it)", Fmi2Status.error)
            return False
        u = self._values[self._input_index]
        if not all_finite(u):
            bad = [self._vars[self._inputs[i]].name for i in np.flatnonzero(~np.isfinite(u))]
            raise FmuInputError(f"{self.instance_name}: non-finite input {', '.join(bad[:5])} at t={current_time:g}")
        try:
            t0, h = float(current_time), float(step_size)
            n, dt = self._substeps(h)
            if n == 1:
                self._step(t0, h)
            else:  # equal substeps no longer than solver_step, the inputs held; t = t0 + j dt, not accumulated
                for j in range(n):
                    self._step(t0 + j * dt, dt)
        except Exception as exc:
            raise self._step_error(exc, current_time) from None
        self._dirty = True
        self._check_values(current_time, step_size)
        return True

    def _step_error(self, exc: Exception, t: float) -> Exception:
        """The exception a step that raised exc reports: an FmuInputError as it is (its message names the
        instance and the cause), any other with the instance, its type and the time."""
        if isinstance(exc, FmuInputError):
            return exc
        return type(exc)(f"{self.instance_name}: {type(exc).__name__}: {exc} (t={t:g})")

    def _check_values(self, t: float, h: float) -> None:
        """After a step: every value finite, else the error naming the first five that are not."""
        if not all_finite(self._values):  # a step too large for the dynamics, or inputs out of range
            bad = [self._vars[i].name for i in np.flatnonzero(~np.isfinite(self._values))]
            raise FmuInputError(f"{self.instance_name}: {', '.join(bad[:5])} not finite after the step from "
                                f"t={t:g} with h={h:g} (step too large, or inputs out of range)")

    def _read_solver_step(self) -> None:
        """The FMU's ``solver_step`` parameter, checked (None for an FMU that declares none)."""
        self._step_limit[0] = math.inf
        if "solver_step" in self.vr:
            hs = self.param("solver_step")
            if not (math.isfinite(hs) and hs > 0.0):
                raise ValueError(f"solver_step must be a finite number > 0 (got {hs!r})")
            self._step_limit[0] = hs

    def _substeps(self, h: float):
        """(n, h / n): the fewest equal substeps of a communication step h that are no longer than the
        FMU's ``solver_step`` (1, h for an FMU without one, or a step no longer than it)."""
        hs = self._solver_step
        if hs is None or h <= hs:
            return 1, h
        n = math.ceil(h / hs - 1e-9)  # h an integer multiple of hs up to rounding: exactly that many
        return n, h / n

    # ---------------------------------------------------------- for subclasses
    def _initialize(self) -> None:
        """Validate parameters, set up the internal state (inputs hold their start values)."""

    def _refresh(self) -> None:
        """Recompute all outputs from the inputs and the internal state."""

    def _step(self, t: float, h: float) -> None:
        """Advance the internal state from t to t + h with the inputs held, and update
        every output without direct feedthrough (the others are refreshed on read)."""
        raise NotImplementedError

    def _internal_state(self) -> dict:
        """Internal arrays and scalars that make up the state besides the value table."""
        return {}

    def _restore_internal_state(self, state: dict) -> None:
        pass

    def param(self, name: str) -> float:
        return float(self._values[self.vr[name]])

    def integer(self, name: str) -> int:
        """An Integer parameter's value."""
        return int(self._strings[name])

    def params(self, cls, prefix: str = "", **renames):
        """Build a parameter dataclass from the parameters named like its fields."""
        import dataclasses

        kw = {}
        for f in dataclasses.fields(cls):
            name = renames.get(f.name, prefix + f.name)
            value = self.param(name)
            kw[f.name] = int(value) if f.type in ("int", int) else value
        return cls(**kw)

    # ------------------------------------------------------------------- state
    @guarded(lambda self: {})
    def _get_fmu_state(self):
        return {
            "values": self._values.copy(),
            "strings": dict(self._strings),
            "initialized": self._initialized,
            "failure": self.failure,  # a rolled-back instance forgets a failure that came later
            "internal": _deep_copy(self._internal_state()) if self._initialized else {},
        }

    @guarded(lambda self, state: None)
    def _set_fmu_state(self, state):
        values = np.asarray(state["values"], dtype=float)
        if values.shape != self._values.shape:
            raise FmuInputError(f"{self.instance_name}: the FMU state holds {values.size} values, "
                                f"not {self._values.size}")
        self._values[:] = values  # in place: the slaves' views into the table stay valid
        self._strings = dict(state["strings"])
        self._initialized = bool(state["initialized"])
        failure = state.get("failure")
        self.failure = failure if isinstance(failure, str) else None
        if self._initialized:
            self._read_solver_step()
            self._restore_internal_state(_deep_copy(state["internal"]))
        self._dirty = True

    @staticmethod
    def _fmu_state_to_bytes(state) -> bytes:
        return json.dumps(_to_jsonable(state), allow_nan=True).encode("utf-8")

    @staticmethod
    def _fmu_state_from_bytes(data: bytes):
        return _from_jsonable(json.loads(data.decode("utf-8")))

    # --------------------------------------------------------- model description
    def to_xml(self, model_options=None) -> Element:
        cls = type(self)  # PythonFMU's __init__ shadows these class attributes with None
        # no generationDateAndTime: the same sources give the same FMU (the build sets the GUID from
        # the content, cdl_fmu.archive)
        root = Element("fmiModelDescription", dict(
            fmiVersion="2.0", modelName=self.modelName, guid=f"{self.guid!s}",
            description=cls.description, author=cls.author, version=cls.version,
            license=cls.license, generationTool=GENERATION_TOOL,
            variableNamingConvention="structured", numberOfEventIndicators="0"))
        cs = {"modelIdentifier": self.modelName, "needsExecutionTool": "true",
              "canBeInstantiatedOnlyOncePerProcess": "false", "canNotUseMemoryManagementFunctions": "true",
              "canInterpolateInputs": "false"}
        cs.update(self.capabilities)
        SubElement(root, "CoSimulation", cs)
        units = sorted({v.unit for v in self._vars if v.unit and v.type == "Real"})
        if units:
            ud = SubElement(root, "UnitDefinitions")
            for u in units:
                if u not in UNITS:
                    raise ValueError(f"{self.modelName}: unit {u!r} has no base units in "
                                     "cdl_fmu.slaves.interface.UNITS")
                unit = SubElement(ud, "Unit", {"name": u})
                SubElement(unit, "BaseUnit", {k: str(UNITS[u][k]) for k in BASE_UNITS if UNITS[u].get(k)})
        cats = SubElement(root, "LogCategories")
        for name, desc in self.log_categories.items():
            SubElement(cats, "Category", {"name": name, "description": desc})
        # the experiment the loop was tuned for: from t = 0 at the 1 ms communication step
        SubElement(root, "DefaultExperiment", {"startTime": "0.0", "stepSize": repr(cls.default_step)})
        mv = SubElement(root, "ModelVariables")
        index = {}
        for k, v in enumerate(self._vars):
            index[v.name] = k + 1
            attrs = {"name": v.name, "valueReference": str(k), "description": v.description,
                     "causality": v.causality, "variability": v.fmi_variability}
            if v.causality == "parameter":
                attrs["initial"] = "exact"
            sv = SubElement(mv, "ScalarVariable", attrs)
            tattrs = {}
            if v.type == "Real" and v.unit:
                tattrs["unit"] = v.unit
            if v.causality in ("parameter", "input"):
                tattrs["start"] = (repr(float(v.start)) if v.type == "Real" else
                                   str(int(v.start)) if v.type == "Integer" else str(v.start))
            SubElement(sv, v.type, tattrs)
        ms = SubElement(root, "ModelStructure")
        outputs = [v for v in self._vars if v.causality == "output"]
        if outputs:
            on = SubElement(ms, "Outputs")
            for v in outputs:
                deps = [index[d] for d in v.depends]
                attrs = {"index": str(index[v.name]), "dependencies": " ".join(map(str, deps))}
                if deps:
                    attrs["dependenciesKind"] = " ".join(["dependent"] * len(deps))
                SubElement(on, "Unknown", attrs)
            iu = SubElement(ms, "InitialUnknowns")
            for v in outputs:
                SubElement(iu, "Unknown", {"index": str(index[v.name])})
        return root


#: cached get/set plans per slave, at most (masters repeat a handful of value-reference lists)
_MAX_PLANS = 256


def _cached(plans: dict, vrs, build, check):
    """``plans[tuple(vrs)]``, made by ``build`` after ``check`` on first use. Masters repeat the same
    value-reference lists, so a plan is made once per list."""
    key = tuple(vrs)
    plan = plans.get(key)
    if plan is None:
        check(key)
        if len(plans) >= _MAX_PLANS:  # a master that never repeats a list: don't grow
            plans.clear()
        plan = plans[key] = build(key)
    return plan


def _index(vrs):
    """A slice for a run of consecutive value references (a view, the fast case), else an index array."""
    vrs = [int(v) for v in vrs]
    if vrs and vrs == list(range(vrs[0], vrs[0] + len(vrs))):
        return slice(vrs[0], vrs[0] + len(vrs))
    return np.array(vrs, dtype=np.intp)


def _deep_copy(obj):
    if isinstance(obj, np.ndarray):
        return obj.copy()
    if isinstance(obj, dict):
        return {k: _deep_copy(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return type(obj)(_deep_copy(v) for v in obj)
    return obj


def _to_jsonable(obj):
    if isinstance(obj, np.ndarray):
        return {"__ndarray__": obj.ravel().tolist(), "shape": list(obj.shape)}
    if isinstance(obj, dict):
        return {k: _to_jsonable(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [_to_jsonable(v) for v in obj]
    if isinstance(obj, (np.floating,)):
        return float(obj)
    if isinstance(obj, (np.integer,)):
        return int(obj)
    return obj


def _from_jsonable(obj):
    if isinstance(obj, dict):
        if "__ndarray__" in obj:
            return np.array(obj["__ndarray__"], dtype=float).reshape(obj["shape"])
        return {k: _from_jsonable(v) for k, v in obj.items()}
    if isinstance(obj, list):
        return [_from_jsonable(v) for v in obj]
    return obj
