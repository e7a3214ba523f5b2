"""Host misuse cases, one per process: ``python misuse.py CASE FMU_DIR WORK_DIR``.

Drives our FMUs through the raw FMI 2.0 C functions that fmpy loads (``_functions``: the
ctypes prototypes, no status checks), as a careless or hostile host would. Only fmpy and the
standard library are imported: nothing of the project. Each case asserts the status that
FMI 2.0 asks for, then checks that a fresh instance still works, and prints ``PASS``. A crash
shows as the process dying (negative return code in the test).
"""
import ctypes
import math
import shutil
import sys
import zipfile
from pathlib import Path

from fmpy import extract, read_model_description
from fmpy.fmi1 import calloc, free
from fmpy.fmi2 import (
    FMU2Model,
    FMU2Slave,
    fmi2Boolean,
    fmi2CallbackAllocateMemoryTYPE,
    fmi2CallbackFreeMemoryTYPE,
    fmi2CallbackFunctions,
    fmi2CallbackLoggerTYPE,
    fmi2CoSimulation,
    fmi2EventInfo,
    fmi2FMUstate,
    fmi2Integer,
    fmi2ModelExchange,
    fmi2Real,
    fmi2String,
    fmi2ValueReference,
)
from fmpy.logging import addLoggerProxy

OK, WARNING, DISCARD, ERROR, FATAL = 0, 1, 2, 3, 4
LOG = []


@fmi2CallbackLoggerTYPE
def _logger(env, name, status, category, message):
    LOG.append((name.decode() if name else "", status, message.decode("utf-8", "replace") if message else ""))


CALLBACKS = fmi2CallbackFunctions()
CALLBACKS.logger = _logger
CALLBACKS.allocateMemory = fmi2CallbackAllocateMemoryTYPE(calloc)
CALLBACKS.freeMemory = fmi2CallbackFreeMemoryTYPE(free)
addLoggerProxy(ctypes.byref(CALLBACKS))  # fmpy's C proxy formats the message with its varargs


class Fmu:
    """One extracted FMU with its raw FMI functions."""

    def __init__(self, fmu_dir, name, unzipdir=None):
        self.path = str(Path(fmu_dir) / f"{name}.fmu")
        self.md = read_model_description(self.path)
        self.vr = {v.name: v.valueReference for v in self.md.modelVariables}
        self.unzipdir = unzipdir or extract(self.path)
        self.slave = FMU2Slave(guid=self.md.guid, unzipDirectory=self.unzipdir, modelIdentifier=name,
                               instanceName=name)
        self.f = self.slave._functions

    def uri(self):
        return Path(self.unzipdir, "resources").as_uri()

    def instantiate(self, name="i", uri=None, guid=None, logging=True):
        c = self.f["fmi2Instantiate"](name.encode(), fmi2CoSimulation, (guid or self.md.guid).encode(),
                                      (self.uri() if uri is None else uri).encode(), ctypes.byref(CALLBACKS),
                                      fmi2Boolean(0), fmi2Boolean(1 if logging else 0))
        return c

    def call(self, fname, *args):
        return int(self.f[fname](*args))

    def start(self, name="i", params=None, strings=None):
        c = self.instantiate(name)
        assert c, LOG
        assert self.call("fmi2SetupExperiment", c, 0, 0.0, 0.0, 0, 0.0) == OK
        assert self.call("fmi2EnterInitializationMode", c) == OK
        if params:
            self.set_real(c, params, expect=OK)
        for k, v in (strings or {}).items():
            self.set_string(c, k, v)
        st = self.call("fmi2ExitInitializationMode", c)
        return c, st

    def set_real(self, c, values, expect=None):
        vrs = (fmi2ValueReference * len(values))(*[self.vr[k] for k in values])
        vals = (fmi2Real * len(values))(*values.values())
        st = self.call("fmi2SetReal", c, vrs, len(values), vals)
        if expect is not None:
            assert st == expect, (st, LOG[-3:])
        return st

    def get_real(self, c, names):
        vrs = (fmi2ValueReference * len(names))(*[self.vr[k] for k in names])
        out = (fmi2Real * len(names))()
        st = self.call("fmi2GetReal", c, vrs, len(names), out)
        return st, list(out)

    def set_string(self, c, name, value):
        vrs = (fmi2ValueReference * 1)(self.vr[name])
        vals = (fmi2String * 1)(value.encode())
        return self.call("fmi2SetString", c, vrs, 1, vals)

    def step(self, c, t, h):
        return self.call("fmi2DoStep", c, fmi2Real(t), fmi2Real(h), fmi2Boolean(1))

    def free(self, c):
        self.f["fmi2FreeInstance"](c)

    def works(self):
        """A fresh instance instantiates, initialises and steps."""
        c, st = self.start("fresh")
        assert st == OK, LOG[-3:]
        for k in range(5):
            assert self.step(c, k * 1e-3, 1e-3) == OK, LOG[-3:]
        assert self.call("fmi2Terminate", c) == OK
        self.free(c)


def serialized(p, c, s):
    """The bytes of FMU state s of instance c (size asked first, as a host does)."""
    size = ctypes.c_size_t()
    assert p.call("fmi2SerializedFMUstateSize", c, s, ctypes.byref(size)) == OK
    buf = (ctypes.c_char * size.value)()
    assert p.call("fmi2SerializeFMUstate", c, s, buf, size) == OK
    return buf, size


def errors_logged(after):
    return [m for _, s, m in LOG[after:] if s >= ERROR]


# ------------------------------------------------------------------ section 4: crashes
def case_resource_file_colon(d, w):
    p = Fmu(d, "UnicyclePlant")
    uri = "file:" + str(Path(p.unzipdir, "resources"))  # file:/path, as RFC 8089 allows
    c = p.instantiate(uri=uri)
    assert c, LOG
    p.free(c)
    for uri in ("file://localhost" + str(Path(p.unzipdir, "resources")), str(Path(p.unzipdir, "resources"))):
        c = p.instantiate(uri=uri)
        assert c, (uri, LOG)
        p.free(c)
    p.works()


def case_resource_percent_encoded_non_ascii(d, w):
    target = Path(w) / "Müller Straße" / "plant"
    target.mkdir(parents=True)
    with zipfile.ZipFile(Path(d) / "UnicyclePlant.fmu") as zf:
        zf.extractall(target)
    for so in (target / "binaries").rglob("*.so"):
        so.chmod(0o755)
    p = Fmu(d, "UnicyclePlant", unzipdir=str(target))
    uri = p.uri()
    assert "%C3%BC" in uri and "%20" in uri, uri
    c = p.instantiate(uri=uri)
    assert c, LOG
    p.free(c)
    p.works()


def case_resource_missing(d, w):
    p = Fmu(d, "UnicyclePlant")
    c = p.instantiate(uri=Path(w, "no", "such", "folder").as_uri())  # wrong: the binary finds its own
    assert c, LOG
    p.free(c)
    c = p.instantiate(uri="http://example.invalid/resources")  # not a file URI: same
    assert c, LOG
    p.free(c)
    shutil.rmtree(Path(p.unzipdir, "resources"))  # really missing: NULL and one line, no crash
    n = len(LOG)
    c = p.instantiate(uri=p.uri())
    assert not c
    assert errors_logged(n) and "resources" in errors_logged(n)[-1], LOG[n:]
    Fmu(d, "UnicyclePlant").works()


def case_percent_in_logged_strings(d, w):
    ctl = Fmu(d, "CdlController")
    n = len(LOG)
    c, st = ctl.start("%s%s%s%n%n", strings={"mode": "%s%s%s%n"})
    assert st == ERROR, (st, LOG[n:])
    assert any("%s%s%s%n" in m for m in errors_logged(n)), LOG[n:]  # the text, not a format
    assert all(name == "%s%s%s%n%n" for name, _, _ in LOG[n:])
    ctl.free(c)
    ctl.works()


def case_wrong_type_calls(d, w):
    ctl = Fmu(d, "CdlController")
    for k in range(60):
        c, st = ctl.start(f"w{k}")
        assert st == OK
        if k % 3 == 0:  # fmi2SetString on a Real
            vrs = (fmi2ValueReference * 1)(ctl.vr["Kx"])
            st = ctl.call("fmi2SetString", c, vrs, 1, (fmi2String * 1)(b"1.0"))
        elif k % 3 == 1:  # fmi2GetInteger on a String
            vrs = (fmi2ValueReference * 1)(ctl.vr["mode"])
            out = (fmi2Integer * 1)()
            st = ctl.call("fmi2GetInteger", c, vrs, 1, out)
        else:  # fmi2GetReal on a String
            st, _ = ctl.get_real(c, ["mode"])
        assert st == ERROR, st
        ctl.free(c)
    ctl.works()


def case_truncated_state(d, w):
    p = Fmu(d, "UnicyclePlant")
    c, _ = p.start()
    s = fmi2FMUstate()
    assert p.call("fmi2GetFMUstate", c, ctypes.byref(s)) == OK
    buf, size = serialized(p, c, s)
    for cut in (0, 7, 40, size.value // 2, size.value - 1):
        c2, _ = p.start(f"t{cut}")
        s2 = fmi2FMUstate()
        assert p.call("fmi2DeSerializeFMUstate", c2, buf, cut, ctypes.byref(s2)) == ERROR
        assert not s2
        assert p.set_real(c2, {"tau_right": 0.1}) == ERROR  # the instance is in its error state: no crash
        p.free(c2)
    garbage = (ctypes.c_char * size.value)(*([b"\x07"] * size.value))
    c3, _ = p.start("g")
    s3 = fmi2FMUstate()
    assert p.call("fmi2DeSerializeFMUstate", c3, garbage, size, ctypes.byref(s3)) == ERROR
    p.free(c3)
    flipped = bytearray(bytes(buf))
    flipped[-20] ^= 0xFF  # a flipped payload byte: the checksum refuses it
    c4, _ = p.start("f")
    s4 = fmi2FMUstate()
    fb = (ctypes.c_char * size.value).from_buffer(flipped)
    assert p.call("fmi2DeSerializeFMUstate", c4, fb, size, ctypes.byref(s4)) == ERROR
    p.free(c4)
    assert p.call("fmi2FreeFMUstate", c, ctypes.byref(s)) == OK
    p.free(c)
    p.works()


def case_state_free_twice_and_oversized_buffer(d, w):
    p = Fmu(d, "UnicyclePlant")
    c, _ = p.start()
    s = fmi2FMUstate()
    assert p.call("fmi2GetFMUstate", c, ctypes.byref(s)) == OK
    stale = fmi2FMUstate(s.value)
    size = ctypes.c_size_t()
    assert p.call("fmi2SerializedFMUstateSize", c, s, ctypes.byref(size)) == OK
    big = (ctypes.c_char * (size.value + 4096))()
    assert p.call("fmi2SerializeFMUstate", c, s, big, size.value + 4096) == OK  # no over-read
    small = (ctypes.c_char * (size.value - 1))()
    assert p.call("fmi2SerializeFMUstate", c, s, small, size.value - 1) == ERROR
    c, _ = p.start("again")
    assert p.call("fmi2FreeFMUstate", c, ctypes.byref(s)) == OK
    assert not s  # FMI 2.0: the pointer is set to NULL
    assert p.call("fmi2FreeFMUstate", c, ctypes.byref(s)) == OK  # NULL: nothing to do
    assert p.call("fmi2FreeFMUstate", c, ctypes.byref(stale)) == ERROR  # a freed state: refused, no double free
    p.free(c)
    p.works()


# ------------------------------------------------------------------ section 5: contract
def case_illegal_call_sequences(d, w):
    p = Fmu(d, "UnicyclePlant")
    c = p.instantiate()
    assert p.call("fmi2ExitInitializationMode", c) == ERROR  # without enter
    p.free(c)
    c, _ = p.start()
    assert p.call("fmi2Terminate", c) == OK
    assert p.call("fmi2Terminate", c) == ERROR  # twice
    p.free(c)
    c, _ = p.start()
    assert p.call("fmi2Terminate", c) == OK
    assert p.step(c, 0.0, 1e-3) == ERROR  # after terminate
    assert p.call("fmi2Reset", c) == OK  # and back to instantiated
    assert p.call("fmi2SetupExperiment", c, 0, 0.0, 0.0, 0, 0.0) == OK
    p.free(c)
    c = p.instantiate()
    assert p.step(c, 0.0, 1e-3) == ERROR  # before initialization
    p.free(c)
    c = p.instantiate()
    assert p.call("fmi2EnterInitializationMode", c) == OK
    assert p.call("fmi2SetupExperiment", c, 0, 0.0, 0.0, 0, 0.0) == ERROR  # too late
    p.free(c)
    assert p.call("fmi2DoStep", None, 0.0, 1e-3, 1) == ERROR  # NULL instance
    p.works()


def case_bad_step_sizes_and_time(d, w):
    p = Fmu(d, "UnicyclePlant")
    for h in (0.0, -1e-3, math.nan, math.inf):
        c, _ = p.start()
        assert p.step(c, 0.0, h) == ERROR, h
        p.free(c)
    c, _ = p.start()
    assert p.step(c, 0.0, 1e-3) == OK
    assert p.step(c, 1e-3, 1e-3) == OK
    assert p.step(c, 0.0, 1e-3) == ERROR  # time going backwards
    p.free(c)
    c, _ = p.start()
    assert p.step(c, 0.0, 1e-3) == OK
    assert p.step(c, 5e-3, 1e-3) == ERROR  # a gap
    p.free(c)
    c, _ = p.start()
    for k in range(1000):  # a host accumulating time (t += h): its rounding is accepted
        t = sum([1e-3] * k)
        assert p.step(c, t, 1e-3) == OK, k
    p.free(c)
    p.works()


def case_bad_value_references(d, w):
    p = Fmu(d, "UnicyclePlant")
    c, _ = p.start()
    vrs = (fmi2ValueReference * 1)(99999)
    st = p.call("fmi2SetReal", c, vrs, 1, (fmi2Real * 1)(1.0))
    assert st == ERROR, st
    p.free(c)
    c, _ = p.start()
    assert p.set_real(c, {"x": 1.0}) == ERROR  # an output
    p.free(c)
    c, _ = p.start()
    assert p.set_real(c, {"m": 3.0}) == ERROR  # a fixed parameter after initialization
    p.free(c)
    c, _ = p.start()
    st = p.call("fmi2GetReal", c, None, 2, None)  # NULL arrays
    assert st == ERROR
    p.free(c)
    p.works()


def case_nan_and_huge_inputs(d, w):
    ctl = Fmu(d, "CdlController")
    c, _ = ctl.start()
    ctl.set_real(c, {"v_hat": math.nan}, expect=OK)
    st, tau = ctl.get_real(c, ["tau_right", "tau_left"])
    assert st == DISCARD and not all(math.isfinite(x) for x in tau), (st, tau)  # never NaN with OK
    assert ctl.step(c, 0.0, 1e-3) == DISCARD
    ctl.free(c)
    p = Fmu(d, "UnicyclePlant")
    c, _ = p.start()
    p.set_real(c, {"tau_right": 1e308, "tau_left": -1e308}, expect=OK)
    sts = [p.step(c, k * 1e-3, 1e-3) for k in range(3)]
    assert sts[0] == DISCARD, sts
    p.free(c)
    obs = Fmu(d, "HighGainObserver")
    c, _ = obs.start()
    obs.set_real(c, {"x": 1.0, "theta": 2.0}, expect=OK)
    # 10 s: far beyond RK4's stability limit for eps = 0.01 s, so integrated in 10,000 substeps of 1 ms
    assert obs.step(c, 0.0, 10.0) == OK
    st, est = obs.get_real(c, ["v_hat", "omega_hat", "theta_hat", "p_x_hat"])
    assert st == OK and all(math.isfinite(x) for x in est), (st, est)
    obs.free(c)
    ctl.works(), p.works(), obs.works()


def case_rollback_after_discard(d, w):
    p = Fmu(d, "UnicyclePlant")
    c, _ = p.start()
    p.set_real(c, {"tau_right": 0.02, "tau_left": 0.01}, expect=OK)
    assert p.step(c, 0.0, 1e-3) == OK
    s = fmi2FMUstate()
    assert p.call("fmi2GetFMUstate", c, ctypes.byref(s)) == OK
    p.set_real(c, {"tau_right": math.nan}, expect=OK)
    assert p.step(c, 1e-3, 1e-3) == DISCARD
    assert p.step(c, 1e-3, 1e-3) == ERROR  # state "step failed": no doStep until rolled back
    assert p.call("fmi2SetFMUstate", c, s) == OK
    p.set_real(c, {"tau_right": 0.02}, expect=OK)
    assert p.step(c, 1e-3, 1e-3) == OK, LOG[-3:]  # the failure was not part of the saved state
    # the same through a serialised state, into a fresh instance
    buf, size = serialized(p, c, s)
    c2, _ = p.start("fresh")
    s2 = fmi2FMUstate()
    assert p.call("fmi2DeSerializeFMUstate", c2, buf, size, ctypes.byref(s2)) == OK
    assert p.call("fmi2SetFMUstate", c2, s2) == OK
    st1, x1 = p.get_real(c2, ["x", "y", "theta", "v"])
    p.set_real(c2, {"tau_right": 0.02, "tau_left": 0.01}, expect=OK)
    assert p.step(c2, 1e-3, 1e-3) == OK
    st2, x2 = p.get_real(c, ["x", "y", "theta", "v"])
    st3, x3 = p.get_real(c2, ["x", "y", "theta", "v"])
    assert x2 == x3, (x2, x3)  # bit-identical continuation
    for st_ in (p.call("fmi2FreeFMUstate", c, ctypes.byref(s)), p.call("fmi2FreeFMUstate", c2, ctypes.byref(s2))):
        assert st_ == OK
    p.free(c), p.free(c2)
    p.works()


def case_foreign_and_reused_states(d, w):
    p, o = Fmu(d, "UnicyclePlant"), Fmu(d, "HighGainObserver")
    cp, _ = p.start()
    co, _ = o.start()
    s = fmi2FMUstate()
    assert p.call("fmi2GetFMUstate", cp, ctypes.byref(s)) == OK
    first = s.value
    assert p.call("fmi2GetFMUstate", cp, ctypes.byref(s)) == OK
    assert s.value == first  # an existing state is reused, not leaked
    assert o.call("fmi2SetFMUstate", co, s) == ERROR  # the plant's state into the observer
    buf, size = serialized(p, cp, s)
    co2, _ = o.start("o2")
    s2 = fmi2FMUstate()
    assert o.call("fmi2DeSerializeFMUstate", co2, buf, size, ctypes.byref(s2)) == ERROR  # another FMU's bytes
    bogus = fmi2FMUstate(ctypes.addressof(buf))  # a pointer that is no state at all
    co3, _ = o.start("o3")
    assert o.call("fmi2SetFMUstate", co3, bogus) == ERROR
    assert p.call("fmi2FreeFMUstate", cp, ctypes.byref(s)) == OK
    for c, f in ((cp, p), (co, o), (co2, o), (co3, o)):
        f.free(c)
    p.works(), o.works()


def case_guid_and_type(d, w):
    p = Fmu(d, "UnicyclePlant")
    assert not p.instantiate(guid="{00000000-0000-0000-0000-000000000000}")
    c = p.f["fmi2Instantiate"](b"me", 0, p.md.guid.encode(), p.uri().encode(), ctypes.byref(CALLBACKS), 0, 1)
    if p.md.modelExchange is None:
        assert not c  # model exchange: co-simulation only
    else:
        assert c  # the same binary serves model exchange
        p.free(c)
    c = p.f["fmi2Instantiate"](b"me", 7, p.md.guid.encode(), p.uri().encode(), ctypes.byref(CALLBACKS), 0, 1)
    assert not c  # neither interface
    c = p.f["fmi2Instantiate"](b"", fmi2CoSimulation, p.md.guid.encode(), p.uri().encode(), ctypes.byref(CALLBACKS),
                               0, 1)
    assert not c  # an empty instance name
    p.works()


# ------------------------------------------------------------------ model exchange (FMI 2.0, section 3)
class MeFmu(Fmu):
    """An FMU's model-exchange functions (fmpy's FMU2Model loads them)."""

    def __init__(self, fmu_dir, name):
        super().__init__(fmu_dir, name)
        self.slave = FMU2Model(guid=self.md.guid, unzipDirectory=self.unzipdir, modelIdentifier=name,
                               instanceName=name)
        self.f = self.slave._functions
        self.nx = len(self.md.derivatives)

    def instantiate(self, name="i", uri=None, guid=None, logging=True):
        return self.f["fmi2Instantiate"](name.encode(), fmi2ModelExchange, (guid or self.md.guid).encode(),
                                         (self.uri() if uri is None else uri).encode(), ctypes.byref(CALLBACKS),
                                         fmi2Boolean(0), fmi2Boolean(1 if logging else 0))

    def vec(self, values=None, n=None):
        n = self.nx if n is None else n
        return (fmi2Real * max(1, n))(*(values or [0.0] * n))

    def event_iteration(self, c):
        info = fmi2EventInfo()
        assert self.call("fmi2NewDiscreteStates", c, ctypes.byref(info)) == OK, LOG[-3:]
        assert self.call("fmi2EnterContinuousTimeMode", c) == OK

    def running(self, name="i"):
        """An instance in continuous-time mode."""
        c, st = self.start(name)
        assert st == OK, LOG[-3:]
        self.event_iteration(c)
        return c

    def works(self):
        """A fresh instance integrates a few explicit Euler steps, every call answering OK."""
        c = self.running("fresh")
        x, dx = self.vec(), self.vec()
        for k in range(5):
            assert self.call("fmi2GetContinuousStates", c, x, self.nx) == OK
            assert self.call("fmi2GetDerivatives", c, dx, self.nx) == OK, LOG[-3:]
            for i in range(self.nx):
                x[i] += 1e-3 * dx[i]
            assert self.call("fmi2SetTime", c, fmi2Real((k + 1) * 1e-3)) == OK
            assert self.call("fmi2SetContinuousStates", c, x, self.nx) == OK
            enter, term = fmi2Boolean(), fmi2Boolean()
            assert self.call("fmi2CompletedIntegratorStep", c, 1, ctypes.byref(enter), ctypes.byref(term)) == OK
        assert self.call("fmi2Terminate", c) == OK
        self.free(c)


def _me(d):
    """The plant's model-exchange functions, or None for an FMU without model exchange (after checking that it
    refuses fmi2ModelExchange)."""
    md = read_model_description(str(Path(d) / "UnicyclePlant.fmu"))
    if md.modelExchange is None:
        assert not Fmu(d, "UnicyclePlant").f["fmi2Instantiate"](b"me", fmi2ModelExchange, md.guid.encode(),
                                                                  b"", ctypes.byref(CALLBACKS), 0, 1)
        return None
    return MeFmu(d, "UnicyclePlant")


def case_me_call_sequences(d, w):
    p = _me(d)
    if p is None:
        return
    x, enter, term, info = p.vec(), fmi2Boolean(), fmi2Boolean(), fmi2EventInfo()
    wrong_state = [  # (call, arguments) that event mode (after initialization) does not admit
        ("fmi2SetContinuousStates", (x, p.nx)), ("fmi2CompletedIntegratorStep", (1, ctypes.byref(enter),
                                                                                  ctypes.byref(term))),
        ("fmi2EnterInitializationMode", ())]
    for fname, args in wrong_state:
        c, _ = p.start()
        assert p.call(fname, c, *args) == ERROR, fname
        assert errors_logged(-1), fname
        p.free(c)
    cs = Fmu(d, "UnicyclePlant", p.unzipdir)  # the same library, its co-simulation functions
    c, _ = p.start()  # a co-simulation call on a model-exchange instance
    assert cs.step(c, 0.0, 1e-3) == ERROR
    assert any("model exchange" in m for m in errors_logged(-1)), LOG[-1:]
    p.free(c)
    c = p.instantiate()  # before initialization
    assert p.call("fmi2SetTime", c, fmi2Real(0.0)) == ERROR
    p.free(c)
    c = p.instantiate()
    assert p.call("fmi2GetDerivatives", c, x, p.nx) == ERROR
    p.free(c)
    c = p.running()  # continuous-time mode admits no fmi2NewDiscreteStates
    assert p.call("fmi2NewDiscreteStates", c, ctypes.byref(info)) == ERROR
    p.free(c)
    c, _ = p.start()
    assert p.call("fmi2NewDiscreteStates", c, None) == ERROR  # NULL eventInfo
    p.free(c)
    c = p.running()
    assert p.call("fmi2CompletedIntegratorStep", c, 1, None, ctypes.byref(term)) == ERROR  # NULL flag
    p.free(c)
    c, _ = cs.start()  # model-exchange calls on a co-simulation instance
    assert p.call("fmi2SetTime", c, fmi2Real(0.0)) == ERROR
    cs.free(c)
    c, _ = cs.start()
    assert p.call("fmi2GetDerivatives", c, x, p.nx) == ERROR
    cs.free(c)
    c = p.running()
    assert p.call("fmi2EnterEventMode", c) == OK and p.call("fmi2EnterEventMode", c) == OK  # again: still OK
    p.event_iteration(c)
    assert p.call("fmi2Terminate", c) == OK and p.call("fmi2Terminate", c) == ERROR  # twice
    p.free(c)
    p.works()
    cs.works()


def case_me_state_vectors(d, w):
    p = _me(d)
    if p is None:
        return
    for fname in ("fmi2SetContinuousStates", "fmi2GetContinuousStates", "fmi2GetDerivatives",
                  "fmi2GetNominalsOfContinuousStates"):
        for n in (p.nx - 1, p.nx + 1, 0):  # a wrong nx
            c = p.running()
            assert p.call(fname, c, p.vec(n=n + 1), n) == ERROR, (fname, n)
            assert any("nx" in m for m in errors_logged(-1)), LOG[-1:]
            p.free(c)
        c = p.running()
        assert p.call(fname, c, None, p.nx) == ERROR, fname  # a NULL array
        p.free(c)
    c = p.running()
    assert p.call("fmi2GetEventIndicators", c, None, 0) == OK  # none declared
    assert p.call("fmi2GetEventIndicators", c, p.vec(n=1), 1) == ERROR
    p.free(c)
    p.works()


def case_me_nonfinite_states_and_time(d, w):
    p = _me(d)
    if p is None:
        return
    c = p.running()
    before, after = p.vec(), p.vec()
    assert p.call("fmi2GetContinuousStates", c, before, p.nx) == OK
    for bad in (math.nan, math.inf):
        x = p.vec([bad] + [0.0] * (p.nx - 1))
        assert p.call("fmi2SetContinuousStates", c, x, p.nx) == DISCARD  # refused, the states kept
        assert p.call("fmi2GetContinuousStates", c, after, p.nx) == OK
        assert list(after) == list(before)
    assert p.call("fmi2SetContinuousStates", c, p.vec([0.0, 0.0, 0.0, 1e200, 0.0]), p.nx) == OK
    dx = p.vec()
    assert p.call("fmi2GetDerivatives", c, dx, p.nx) == DISCARD  # (1e200)^2 friction: not finite, never with OK
    assert any("der(" in m for _, s, m in LOG[-1:]), LOG[-1:]
    assert p.call("fmi2SetTime", c, fmi2Real(math.nan)) == ERROR
    p.free(c)
    p.works()


def case_state_saved_before_initialization(d, w):
    """An FMU state saved in the error state before initialization ended, set back: the instance is not
    initialized, so stepping it, or its model-exchange calls, answer fmi2Error (never run on unchecked parameters,
    never hang)."""
    bad = (fmi2ValueReference * 1)(987654)
    one = (fmi2Real * 1)(0.0)
    p = Fmu(d, "PoseSensor")
    c = p.instantiate()
    assert p.call("fmi2SetReal", c, bad, 1, one) == ERROR  # the error state, before any initialization
    s = fmi2FMUstate()
    assert p.call("fmi2GetFMUstate", c, ctypes.byref(s)) == OK
    assert p.call("fmi2SetFMUstate", c, s) == OK
    if p.md.modelExchange is None:  # the python flavour: its entry point answers for itself
        p.free(c)
        p.works()
        return
    assert p.step(c, 0.0, 1e-3) == ERROR
    p.free(c)
    m = MeFmu(d, "PoseSensor")
    c = m.instantiate()
    assert m.call("fmi2SetReal", c, bad, 1, one) == ERROR
    s = fmi2FMUstate()
    assert m.call("fmi2GetFMUstate", c, ctypes.byref(s)) == OK
    assert m.call("fmi2SetFMUstate", c, s) == OK
    info = fmi2EventInfo()
    assert m.call("fmi2NewDiscreteStates", c, ctypes.byref(info)) == ERROR
    assert any("never initialized" in msg for msg in errors_logged(-1)), LOG[-1:]
    m.free(c)
    p.works()


def case_empty_value_reference_lists(d, w):
    """A list of no value references, NULL or not, is OK for every get and set of every type, in every state that
    allows the call, and reads or writes nothing: before and after the same calls with lists the layer keeps (a kept
    list is compared length first, and an empty one is never compared to a key). The empty list never stands in for
    a kept one, nor a kept one for it."""
    ctl = Fmu(d, "CdlController")
    kinds = {"Real": (fmi2Real, 7.5), "Integer": (fmi2Integer, 7), "Boolean": (fmi2Boolean, 1),
             "String": (fmi2String, b"kept")}

    def empty_calls(c, getting=True):
        for kind, (ctype, sentinel) in kinds.items():
            for vrs, values in ((None, None), ((fmi2ValueReference * 1)(987654), (ctype * 1)(sentinel))):
                fns = (("fmi2Get" + kind,) if getting else ()) + ("fmi2Set" + kind,)
                for fname in fns:
                    assert ctl.call(fname, c, vrs, 0, values) == OK, (fname, vrs, LOG[-2:])
                    if values is not None:
                        assert values[0] == sentinel, (fname, values[0])  # nothing written

    c = ctl.instantiate()
    empty_calls(c, getting=False)  # instantiated: only setting is allowed
    assert ctl.call("fmi2SetupExperiment", c, 0, 0.0, 0.0, 0, 0.0) == OK
    assert ctl.call("fmi2EnterInitializationMode", c) == OK
    empty_calls(c)
    assert ctl.set_real(c, {"Kx": 2.0}) == OK  # a list the layer keeps for setting in initialization mode
    empty_calls(c)
    assert ctl.call("fmi2ExitInitializationMode", c) == OK
    names = ["Kx", "tau_right", "tau_left"]
    st, first = ctl.get_real(c, names)  # a list kept for getting
    assert st == OK and first[0] == 2.0, (st, first)
    empty_calls(c)
    assert ctl.get_real(c, names) == (OK, first)
    assert ctl.get_real(c, names[:1]) == (OK, first[:1])  # a prefix of a kept list is a list of its own
    bad = (fmi2ValueReference * 2)(ctl.vr["Kx"], 987654)
    assert ctl.call("fmi2GetReal", c, bad, 1, (fmi2Real * 2)()) == OK  # n = 1: the unknown second is not read
    assert ctl.call("fmi2GetReal", c, bad, 2, (fmi2Real * 2)()) == ERROR  # n = 2: it is
    ctl.free(c)
    ctl.works()


def case_many_fmu_states(d, w):
    """Hundreds of FMU states of one instance, made, freed every other one and made again (the registry of states
    grows past its first table and reuses its freed slots): each live one sets back its own time's pose, each freed
    one is refused; then four threads, each with an instance of its own, make, set and free states at once."""
    import threading

    p = Fmu(d, "UnicyclePlant")
    c, _ = p.start()
    p.set_real(c, {"tau_right": 0.02, "tau_left": 0.01}, expect=OK)
    states, poses = [], []
    for k in range(300):
        assert p.step(c, k * 1e-3, 1e-3) == OK
        s = fmi2FMUstate()
        assert p.call("fmi2GetFMUstate", c, ctypes.byref(s)) == OK
        states.append(s)
        poses.append(p.get_real(c, ["x", "y", "theta"])[1])
    assert len({s.value for s in states}) == 300
    freed = [fmi2FMUstate(s.value) for s in states[1::2]]
    for s in states[1::2]:
        assert p.call("fmi2FreeFMUstate", c, ctypes.byref(s)) == OK
    for s in freed[:20]:
        assert p.call("fmi2SetFMUstate", c, s) == ERROR  # a freed state: refused
        p.free(c)
        c, _ = p.start()
    live = list(zip(states[::2], poses[::2]))
    p.set_real(c, {"tau_right": -0.01, "tau_left": 0.03}, expect=OK)
    for k in range(300):  # into the freed slots, and past them
        assert p.step(c, k * 1e-3, 1e-3) == OK
        s = fmi2FMUstate()
        assert p.call("fmi2GetFMUstate", c, ctypes.byref(s)) == OK
        live.append((s, p.get_real(c, ["x", "y", "theta"])[1]))
    for s, pose in live:
        assert p.call("fmi2SetFMUstate", c, s) == OK, LOG[-2:]
        assert p.get_real(c, ["x", "y", "theta"]) == (OK, pose)
    for s, _ in live:
        assert p.call("fmi2FreeFMUstate", c, ctypes.byref(s)) == OK
    p.free(c)
    failures = []

    def churn(name):
        try:
            c, st = p.start(name)
            assert st == OK
            for k in range(150):
                assert p.step(c, k * 1e-3, 1e-3) == OK
                s = fmi2FMUstate()
                assert p.call("fmi2GetFMUstate", c, ctypes.byref(s)) == OK
                assert p.call("fmi2SetFMUstate", c, s) == OK
                assert p.call("fmi2FreeFMUstate", c, ctypes.byref(s)) == OK
            p.free(c)
        except BaseException as exc:  # reported by the main thread
            failures.append((name, repr(exc)))

    threads = [threading.Thread(target=churn, args=(f"t{i}",)) for i in range(4)]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    assert not failures, failures
    p.works()


CASES = {k[5:]: v for k, v in globals().items() if k.startswith("case_")}

if __name__ == "__main__":
    case, fmu_dir, work = sys.argv[1], sys.argv[2], sys.argv[3]
    CASES[case](fmu_dir, work)
    print("PASS", case)
