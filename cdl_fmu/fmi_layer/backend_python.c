/*
 * The Python backend of cdl-fmu's FMI layer (layer.h): the FMU's equations are a PythonFMU slave (an
 * Fmi2Slave subclass), reached through the CPython stable ABI (python_runtime.c: resolved at run time, the
 * interpreter found or joined, the GIL), so that the library links no libpython and loads in any host. No Python
 * exception crosses the layer: it becomes LAYER_ERROR and a log line "where: Type: message". The slave's table and
 * fast path run on the slave protocol (slave.c), as the native backend does.
 *
 * Linux (POSIX) only: Windows FMUs of the Python flavour carry PythonFMU's own binary.
 */
#define _GNU_SOURCE
#include <limits.h>
#include <math.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#include "layer.h"
#include "python_runtime.h"
#include "slave.h"

#define BOOT_FILE "cdlfmu_boot.py"
#define xstrdup layer_strdup

/* The slave's methods the backend calls (the variable, the name), interned once per process. */
#define SLAVE_NAMES(X)                                                                                       \
    X(s_get_real, "get_real") X(s_set_real, "set_real") X(s_get_integer, "get_integer")                      \
    X(s_set_integer, "set_integer") X(s_get_boolean, "get_boolean") X(s_set_boolean, "set_boolean")          \
    X(s_get_string, "get_string") X(s_set_string, "set_string") X(s_do_step, "do_step")                      \
    X(s_setup_experiment, "setup_experiment") X(s_enter_init, "enter_initialization_mode")                   \
    X(s_exit_init, "exit_initialization_mode") X(s_terminate, "terminate") X(s_get_state, "_get_fmu_state")   \
    X(s_set_state, "_set_fmu_state") X(s_to_bytes, "_fmu_state_to_bytes")                                    \
    X(s_from_bytes, "_fmu_state_from_bytes") X(s_clear, "clear") X(s_get, "get")
#define DECLARE_NAME(var, name) static PyObject* var;
SLAVE_NAMES(DECLARE_NAME)
#undef DECLARE_NAME
static int g_names_ready = 0;
static PyObject* g_boot = NULL; /* the bootstrap's load_class function */

/* ------------------------------------------------------------------ the slave of an instance */
/* The slave's value table, shared with it (TableSlave._value_table): the Real values by value reference,
 * which of them may be set, which are outputs with direct feedthrough, and its flags: [0] "an input changed since
 * the feedthrough outputs were computed", [1] initialized, [2] failed. A Real get or set that needs no Python (every value reference a
 * Real one, settable for a set, and for a get no feedthrough output to recompute) reads or writes the table
 * directly, as TableSlave.get_real and set_real would; anything else calls the slave. */
typedef struct {
    double* values;
    const unsigned char* settable;
    const unsigned char* feedthrough;
    unsigned char* flags; /* [dirty, initialized, failed] */
    size_t n;
} Table;

/* The slave's fast path (TableSlave._fast_path): a step or a feedthrough read without the Python entry points,
 * done by the slave protocol (slave.c) over the slave's table, as TableSlave.do_step and get_real would do it:
 * the failure latch, every input finite, the substeps no longer than the step limit, each a call of
 * _step(t, h), then the table dirty and every value checked finite; a read of a feedthrough output after an
 * input changed calls _refresh() and clears the dirty flag. When the protocol refuses a step before it (the
 * latch, a non-finite input) the entry point do_step takes it and reports the cause in its own words; an
 * exception, or values not finite after the step, go to _fast_failed(exc, t, h), which records them as the entry
 * point would. step == NULL: no fast path. */
typedef struct {
    const intptr_t* inputs;
    size_t n_inputs;
    const double* limit;
    PyObject *step, *refresh, *failed;
} FastPath;

typedef struct {
    PyObject* cls;
    PyObject* slave;
    PyObject* log_queue;
    VrCache lists; /* the Python lists of the value-reference lists of the last calls (the GIL held to free them) */
    Table table; /* values == NULL: every call goes to the slave */
    FastPath fast;
    SlaveProtocol protocol;       /* the slave protocol over the table (with the fast path) */
    struct FastCall* now; /* the fast-path call in progress (the protocol's callbacks need it) */
} PyInst;

#define PS(c) ((PyInst*)(c)->backend)

/* ------------------------------------------------------------------ Python errors and logs */
typedef struct {
    int n, cap;
    LayerStatus worst;
    struct { LayerStatus status; char* category; char* text; } * m;
} LogBuf;

static void logbuf_add(LogBuf* b, LayerStatus status, const char* category, const char* text) {
    if (b->n == b->cap) {
        int cap = b->cap ? 2 * b->cap : 4;
        void* m = realloc(b->m, sizeof(*b->m) * (size_t)cap);
        if (!m) return;
        b->m = m;
        b->cap = cap;
    }
    b->m[b->n].status = status;
    b->m[b->n].category = xstrdup(category);
    b->m[b->n].text = xstrdup(text);
    b->n++;
    if (status > b->worst) b->worst = status;
}

/* UTF-8 text of any object (str() of it); the caller frees. */
static char* py_text(PyObject* o) {
    if (!o) return xstrdup("");
    PyObject* s = py.PyObject_Str(o);
    if (!s) { py.PyErr_Clear(); return xstrdup("?"); }
    PyObject* b = py.PyUnicode_AsUTF8String(s);
    py.Py_DecRef(s);
    if (!b) { py.PyErr_Clear(); return xstrdup("?"); }
    char* r = xstrdup(py.PyBytes_AsString(b));
    py.Py_DecRef(b);
    return r;
}

/* Fetch and clear the pending Python exception into the log buffer ("where: Type: message"). */
static void take_exception(LogBuf* b, const char* where) {
    PyObject *type = NULL, *value = NULL, *tb = NULL;
    py.PyErr_Fetch(&type, &value, &tb);
    py.PyErr_NormalizeException(&type, &value, &tb);
    char* tname = NULL;
    if (type) {
        PyObject* n = py.PyObject_GetAttrString(type, "__name__");
        if (n) { tname = py_text(n); py.Py_DecRef(n); } else py.PyErr_Clear();
    }
    char* msg = py_text(value);
    char buf[MSG_MAX];
    snprintf(buf, sizeof buf, "%s: %s: %s", where, tname ? tname : "exception", msg ? msg : "");
    free(tname);
    free(msg);
    if (type) py.Py_DecRef(type);
    if (value) py.Py_DecRef(value);
    if (tb) py.Py_DecRef(tb);
    py.PyErr_Clear();
    logbuf_add(b, LAYER_ERROR, "logStatusError", buf);
}

/* Move the slave's queued log messages into the buffer (GIL held). */
static void drain_queue(Instance* c, LogBuf* b) {
    PyInst* ps = PS(c);
    if (!ps || !ps->log_queue) return;
    Py_ssize_t n = py.PySequence_Size(ps->log_queue);
    if (n <= 0) { if (n < 0) py.PyErr_Clear(); return; }
    for (Py_ssize_t i = 0; i < n; i++) {
        PyObject* item = py.PySequence_GetItem(ps->log_queue, i);
        if (!item) { py.PyErr_Clear(); continue; }
        PyObject* st = py.PyObject_GetAttrString(item, "status");
        PyObject* msg = py.PyObject_GetAttrString(item, "msg");
        PyObject* cat = py.PyObject_GetAttrString(item, "category");
        py.PyErr_Clear();
        long status = 0;
        if (st) {
            status = py.PyLong_AsLong(st);
            if (status == -1 && py.PyErr_Occurred()) { py.PyErr_Clear(); status = LAYER_ERROR; }
        }
        if (status < LAYER_OK || status > LAYER_FATAL) status = LAYER_ERROR;
        if (status == LAYER_FATAL) status = LAYER_ERROR; /* a slave's failure never ends the other instances */
        char* text = py_text(msg);
        char* category = (cat && cat != py.None) ? py_text(cat) : xstrdup(layer_status_category((LayerStatus)status));
        logbuf_add(b, (LayerStatus)status, category, text);
        free(text);
        free(category);
        if (st) py.Py_DecRef(st);
        if (msg) py.Py_DecRef(msg);
        if (cat) py.Py_DecRef(cat);
        py.Py_DecRef(item);
    }
    PyObject* r = py.PyObject_CallMethodObjArgs(ps->log_queue, s_clear, NULL);
    if (r) py.Py_DecRef(r); else py.PyErr_Clear();
}

/* Hand the buffered messages to the host (outside the GIL) and free them. */
static void logbuf_flush(Instance* c, LogBuf* b) {
    for (int i = 0; i < b->n; i++) {
        layer_log(c, b->m[i].status, b->m[i].category, b->m[i].text);
        free(b->m[i].category);
        free(b->m[i].text);
    }
    free(b->m);
    memset(b, 0, sizeof *b);
}

/* One call into the slave, bracketed: GIL, the call, queued logs and any exception, GIL back,
 * logs to the host. Returns the worst status logged (LAYER_ERROR for an exception). */
typedef struct {
    Instance* c;
    PyGILState_STATE g;
    LogBuf log;
} Call;

static void call_begin(Call* k, Instance* c) {
    memset(k, 0, sizeof *k);
    k->c = c;
    k->g = gil_enter();
}

/* result: the Python call's result (new reference, may be NULL: then the exception is taken) */
static void call_check(Call* k, PyObject* result, const char* where) {
    if (!result && py.PyErr_Occurred()) take_exception(&k->log, where);
    else if (!result) logbuf_add(&k->log, LAYER_ERROR, "logStatusError", where);
}

static LayerStatus call_end(Call* k) {
    if (py.PyErr_Occurred()) take_exception(&k->log, "slave");
    drain_queue(k->c, &k->log);
    gil_leave(k->g);
    LayerStatus worst = k->log.worst;
    logbuf_flush(k->c, &k->log);
    return worst;
}

static void decref(void* o) { py.Py_DecRef((PyObject*)o); }

/* The Python list of value references for vr[0..n) (cached: masters repeat their lists). GIL held. */
static PyObject* vr_list(Instance* c, const LayerVr vr[], size_t n) {
    VrCacheEntry* seen = vrcache_find(&PS(c)->lists, 0, vr, n);
    if (seen) return seen->value;
    PyObject* list = py.PyList_New((Py_ssize_t)n);
    if (!list) return NULL;
    for (size_t i = 0; i < n; i++) {
        PyObject* v = py.PyLong_FromLong((long)vr[i]);
        if (!v) { py.Py_DecRef(list); return NULL; }
        py.PyList_SetItem(list, (Py_ssize_t)i, v);
    }
    return vrcache_put(&PS(c)->lists, 0, vr, n, list) ? list : NULL;
}

/* ------------------------------------------------------------------ the slave object */
/* The items of what the slave's method `name()` returns, when it is a sequence of n (new references; 0 and no
 * Python error set otherwise: the slave has no such method, or it answered None). GIL held. */
static int hook_items(Instance* c, const char* name, PyObject** items, Py_ssize_t n) {
    PyObject* fn = py.PyObject_GetAttrString(PS(c)->slave, name);
    if (!fn) { py.PyErr_Clear(); return 0; }
    PyObject* r = py.PyObject_CallFunctionObjArgs(fn, NULL);
    py.Py_DecRef(fn);
    if (!r) { py.PyErr_Clear(); return 0; }
    Py_ssize_t got = py.PySequence_Size(r);
    Py_ssize_t i = 0;
    if (got == n)
        for (; i < n; i++)
            if (!(items[i] = py.PySequence_GetItem(r, i))) break;
    py.Py_DecRef(r);
    if (got == n && i == n) return 1;
    while (i > 0) py.Py_DecRef(items[--i]);
    py.PyErr_Clear();
    return 0;
}

static void release_items(PyObject** items, int n) {
    for (int i = 0; i < n; i++) py.Py_DecRef(items[i]);
}

static void protocol_attach(Instance* c);

/* The slave's shared value table, if it has one (GIL held; a slave without _value_table has none). */
static void attach_table(Instance* c) {
    Table* t = &PS(c)->table;
    memset(t, 0, sizeof *t);
    PyObject* it[5];
    if (!hook_items(c, "_value_table", it, 5)) return;
    void* p[4];
    for (int i = 0; i < 4; i++) p[i] = py.PyLong_AsVoidPtr(it[i]);
    long n = py.PyLong_AsLong(it[4]);
    release_items(it, 5);
    if (py.PyErr_Occurred() || n < 0 || !p[0] || !p[1] || !p[2] || !p[3]) { py.PyErr_Clear(); return; }
    t->values = p[0];
    t->settable = p[1];
    t->feedthrough = p[2];
    t->flags = p[3];
    t->n = (size_t)n;
    protocol_attach(c); /* its writes; its reads and steps with the fast path */
}

static void detach_fast(Instance* c) {
    FastPath* f = &PS(c)->fast;
    if (f->step) py.Py_DecRef(f->step);
    if (f->refresh) py.Py_DecRef(f->refresh);
    if (f->failed) py.Py_DecRef(f->failed);
    memset(f, 0, sizeof *f);
}

/* The slave's fast path, if it has one and a value table (GIL held). */
static void attach_fast(Instance* c) {
    FastPath* f = &PS(c)->fast;
    memset(f, 0, sizeof *f);
    PyObject* it[6];
    if (!PS(c)->table.values || !hook_items(c, "_fast_path", it, 6)) return;
    void* inputs = py.PyLong_AsVoidPtr(it[0]);
    long n = py.PyLong_AsLong(it[1]);
    void* limit = py.PyLong_AsVoidPtr(it[2]);
    if (py.PyErr_Occurred() || n < 0 || (n > 0 && !inputs) || !limit) {
        py.PyErr_Clear();
        release_items(it, 6);
        return;
    }
    release_items(it, 3);
    f->inputs = inputs;
    f->n_inputs = (size_t)n;
    f->limit = limit;
    f->step = it[3]; /* the references are kept */
    f->refresh = it[4];
    f->failed = it[5];
    protocol_attach(c);
}

/* A Real get straight from the table, when no value reference needs the slave (1: done). */
static int table_get(const Table* t, const LayerVr vr[], size_t nvr, double* out) {
    if (!t->values) return 0;
    for (size_t i = 0; i < nvr; i++)
        if (vr[i] >= t->n || (t->feedthrough[vr[i]] && t->flags[SLAVE_DIRTY])) return 0;
    for (size_t i = 0; i < nvr; i++) out[i] = t->values[vr[i]];
    return 1;
}

/* A Real set straight into the table, when every value reference is a settable Real (1: done). */
static int table_set(Instance* c, const LayerVr vr[], size_t nvr, const double* in) {
    const Table* t = &PS(c)->table;
    if (!t->values) return 0;
    for (size_t i = 0; i < nvr; i++)
        if (vr[i] >= t->n || !t->settable[vr[i]]) return 0;
    slave_write(&PS(c)->protocol, vr, nvr, in);
    return 1;
}

/* Create the Python slave (GIL held). */
static int make_slave(Instance* c, Call* k) {
    PyObject* kwargs = py.PyDict_New();
    PyObject* args = py.PyTuple_New(0);
    PyObject* name = py.PyUnicode_FromString(c->name);
    PyObject* res = py.PyUnicode_FromString(c->resources);
    if (!kwargs || !args || !name || !res) {
        call_check(k, NULL, "creating the slave");
    } else {
        py.PyDict_SetItemString(kwargs, "instance_name", name);
        py.PyDict_SetItemString(kwargs, "resources", res);
        PyObject* vis = py.PyBool_FromLong(c->visible);
        py.PyDict_SetItemString(kwargs, "visible", vis);
        py.Py_DecRef(vis);
        PyObject* slave = py.PyObject_Call(PS(c)->cls, args, kwargs);
        call_check(k, slave, "creating the slave");
        if (slave) {
            PyObject* q = py.PyObject_GetAttrString(slave, "log_queue");
            if (!q) {
                call_check(k, NULL, "the slave has no log_queue");
                py.Py_DecRef(slave);
            } else {
                if (PS(c)->log_queue) py.Py_DecRef(PS(c)->log_queue);
                if (PS(c)->slave) py.Py_DecRef(PS(c)->slave);
                PS(c)->slave = slave;
                PS(c)->log_queue = q;
                attach_table(c);
                attach_fast(c);
            }
        }
    }
    if (kwargs) py.Py_DecRef(kwargs);
    if (args) py.Py_DecRef(args);
    if (name) py.Py_DecRef(name);
    if (res) py.Py_DecRef(res);
    return PS(c)->slave != NULL;
}

/* The bootstrap (resources/cdlfmu_boot.py, run once per library) imports this build's code under
 * its own module names and returns the slave class. GIL held. */
static PyObject* load_class(Instance* c, Call* k) {
    if (!g_boot) {
        PyObject* runpy = py.PyImport_ImportModule("runpy");
        call_check(k, runpy, "importing runpy");
        if (!runpy) return NULL;
        PyObject* run_path = py.PyObject_GetAttrString(runpy, "run_path");
        py.Py_DecRef(runpy);
        call_check(k, run_path, "runpy.run_path");
        if (!run_path) return NULL;
        char path[PATH_MAX];
        snprintf(path, sizeof path, "%s/%s", c->resources, BOOT_FILE);
        PyObject* args = py.PyTuple_New(1);
        py.PyTuple_SetItem(args, 0, py.PyUnicode_FromString(path));
        PyObject* globals = py.PyObject_Call(run_path, args, NULL);
        py.Py_DecRef(args);
        py.Py_DecRef(run_path);
        call_check(k, globals, "running the FMU's bootstrap");
        if (!globals) return NULL;
        PyObject* key = py.PyUnicode_FromString("load_class");
        PyObject* fn = py.PyObject_CallMethodObjArgs(globals, s_get, key, NULL);
        py.Py_DecRef(key);
        py.Py_DecRef(globals);
        if (!fn || fn == py.None) {
            if (fn) py.Py_DecRef(fn);
            call_check(k, NULL, "the FMU's bootstrap has no load_class");
            return NULL;
        }
        g_boot = fn;
    }
    PyObject* args = py.PyTuple_New(3);
    char cfg[PATH_MAX];
    snprintf(cfg, sizeof cfg, "%s/%s", c->resources, CONFIG_FILE);
    py.PyTuple_SetItem(args, 0, py.PyUnicode_FromString(c->resources));
    py.PyTuple_SetItem(args, 1, py.PyUnicode_FromString(cfg));
    py.PyTuple_SetItem(args, 2, py.PyBool_FromLong(python_started_here()));
    PyObject* cls = py.PyObject_Call(g_boot, args, NULL);
    py.Py_DecRef(args);
    call_check(k, cls, "loading the slave class");
    return cls;
}

/* ------------------------------------------------------------------ the backend */
int backend_ready(const Model* m, char* err, size_t errn) {
    if (!python_ready(m, err, errn)) return 0;
    if (!g_names_ready) { /* the layer calls this once at a time (layer_backend_ready) */
        PyGILState_STATE g = gil_enter();
#define INTERN(var, name) var = py.PyUnicode_InternFromString(name);
        SLAVE_NAMES(INTERN)
#undef INTERN
        gil_leave(g);
        g_names_ready = 1;
    }
    return 1;
}

/* The slave's optional _free_instance() hook breaks its reference cycles (GIL held; errors ignored). */
static void release_slave(Instance* c) {
    detach_fast(c);
    memset(&PS(c)->table, 0, sizeof PS(c)->table);
    if (!PS(c)->slave) return;
    PyObject* hook = py.PyObject_GetAttrString(PS(c)->slave, "_free_instance");
    if (!hook) { py.PyErr_Clear(); return; }
    PyObject* args = py.PyTuple_New(0);
    PyObject* r = py.PyObject_Call(hook, args, NULL);
    if (r) py.Py_DecRef(r); else py.PyErr_Clear();
    py.Py_DecRef(args);
    py.Py_DecRef(hook);
}

/* The slave's Python objects and its record, released (GIL taken here). */
static void free_slave(Instance* c) {
    PyInst* ps = PS(c);
    PyGILState_STATE g = gil_enter();
    if (ps->log_queue) py.Py_DecRef(ps->log_queue);
    if (ps->slave) py.Py_DecRef(ps->slave);
    if (ps->cls) py.Py_DecRef(ps->cls);
    gil_leave(g);
    free(ps);
    c->backend = NULL;
}

LayerStatus backend_create(Instance* c) {
    PyInst* ps = calloc(1, sizeof *ps);
    if (!ps) return LAYER_ERROR;
    ps->lists.free_value = decref;
    c->backend = ps;
    Call k;
    call_begin(&k, c);
    ps->cls = load_class(c, &k);
    if (ps->cls) make_slave(c, &k);
    LayerStatus st = call_end(&k);
    if (!ps->slave || st >= LAYER_ERROR) {
        free_slave(c);
        return LAYER_ERROR;
    }
    return st;
}

void backend_destroy(Instance* c) {
    PyInst* ps = PS(c);
    if (!ps) return;
    PyGILState_STATE g = gil_enter();
    vrcache_clear(&ps->lists);
    release_slave(c);
    gil_leave(g);
    free_slave(c);
}

LayerStatus backend_reset(Instance* c) {
    Call k;
    call_begin(&k, c);
    vrcache_clear(&PS(c)->lists);
    release_slave(c);
    int ok = make_slave(c, &k);
    LayerStatus st = call_end(&k);
    return ok ? st : LAYER_ERROR;
}

LayerStatus backend_setup_experiment(Instance* c, int tolerance_defined, double tolerance, double start,
                                    int stop_defined, double stop) {
    Call k;
    call_begin(&k, c);
    PyObject* t = py.PyFloat_FromDouble(start);
    PyObject* pstop = stop_defined ? py.PyFloat_FromDouble(stop) : (py.Py_IncRef(py.None), py.None);
    PyObject* tol = tolerance_defined ? py.PyFloat_FromDouble(tolerance) : (py.Py_IncRef(py.None), py.None);
    PyObject* r = py.PyObject_CallMethodObjArgs(PS(c)->slave, s_setup_experiment, t, pstop, tol, NULL);
    call_check(&k, r, "setup_experiment");
    if (r) py.Py_DecRef(r);
    py.Py_DecRef(t); py.Py_DecRef(pstop); py.Py_DecRef(tol);
    return call_end(&k);
}

static LayerStatus simple_call(Instance* c, PyObject* method, const char* where) {
    Call k;
    call_begin(&k, c);
    PyObject* r = py.PyObject_CallMethodObjArgs(PS(c)->slave, method, NULL);
    call_check(&k, r, where);
    if (r) py.Py_DecRef(r);
    return call_end(&k);
}

LayerStatus backend_enter_init(Instance* c) { return simple_call(c, s_enter_init, "enter_initialization_mode"); }
LayerStatus backend_exit_init(Instance* c) { return simple_call(c, s_exit_init, "exit_initialization_mode"); }
LayerStatus backend_terminate(Instance* c) { return simple_call(c, s_terminate, "terminate"); }

static PyObject* method_of(int type, int setting) {
    switch (type) {
        case T_REAL: return setting ? s_set_real : s_get_real;
        case T_INTEGER: return setting ? s_set_integer : s_get_integer;
        case T_BOOLEAN: return setting ? s_set_boolean : s_get_boolean;
        default: return setting ? s_set_string : s_get_string;
    }
}

/* After a call to f->failed (its result, new reference or NULL): the step's completion, 0 as do_step answers a
 * failure, or -1 for an exception that was not recorded (an exception is an error, not a refused step). */
static int fast_failure_done(Call* k, PyObject* r, const char* where) {
    call_check(k, r, where);
    if (!r) return -1;
    py.Py_DecRef(r);
    return 0;
}

/* _fast_failed(exc, t, h) for the pending exception (GIL held; t, h: new references or NULL for None). */
static PyObject* fast_failed(FastPath* f, PyObject* t, PyObject* h) {
    PyObject *type = NULL, *value = NULL, *tb = NULL;
    py.PyErr_Fetch(&type, &value, &tb);
    py.PyErr_NormalizeException(&type, &value, &tb);
    PyObject* r = py.PyObject_CallFunctionObjArgs(f->failed, value ? value : py.None, t ? t : py.None,
                                                  h ? h : py.None, NULL);
    if (type) py.Py_DecRef(type);
    if (value) py.Py_DecRef(value);
    if (tb) py.Py_DecRef(tb);
    return r;
}

/* A fast-path call in progress: its bracket, and for a step the communication point and step (as Python floats)
 * that a failure names */
typedef struct FastCall {
    Call k;
    PyObject *t, *h;
} FastCall;

/* the protocol's step: _step(t, h) (a substep) */
static int fast_protocol_step(void* self, double t, double h) {
    Instance* c = self;
    FastPath* f = &PS(c)->fast;
    FastCall* now = PS(c)->now;
    PyObject* pt = py.PyFloat_FromDouble(t);
    PyObject* ph = py.PyFloat_FromDouble(h);
    PyObject* r = (pt && ph) ? py.PyObject_CallFunctionObjArgs(f->step, pt, ph, NULL) : NULL;
    int done;
    if (r) {
        py.Py_DecRef(r);
        done = 1;
    } else if (pt && ph) {
        done = fast_failure_done(&now->k, fast_failed(f, now->t, now->h), "do_step");
    } else {
        call_check(&now->k, NULL, "do_step");
        done = -1;
    }
    if (pt) py.Py_DecRef(pt);
    if (ph) py.Py_DecRef(ph);
    return done;
}

/* the protocol's refresh: _refresh() */
static int fast_protocol_refresh(void* self) {
    Instance* c = self;
    FastPath* f = &PS(c)->fast;
    PyObject* r = py.PyObject_CallFunctionObjArgs(f->refresh, NULL);
    if (r) {
        py.Py_DecRef(r);
        return 1;
    }
    fast_failure_done(&PS(c)->now->k, fast_failed(f, NULL, NULL), "get_real");
    return 0;
}

/* a step the protocol refuses before it: the entry point do_step takes it, with its message (SLAVE_DEFERRED) */
static int fast_protocol_refuse(void* self, int why, double t, double h, const char* message) {
    Instance* c = self;
    (void)t; (void)h; (void)message;
    if (why != SLAVE_NONFINITE_AFTER) return SLAVE_DEFERRED;
    FastCall* now = PS(c)->now;
    return fast_failure_done(&now->k, py.PyObject_CallFunctionObjArgs(PS(c)->fast.failed, py.None, now->t, now->h,
                                                                     NULL), "do_step");
}

/* The slave protocol over the slave's table and fast path (GIL held). */
static void protocol_attach(Instance* c) {
    PyInst* ps = PS(c);
    Table* t = &ps->table;
    FastPath* f = &ps->fast;
    ps->protocol = (SlaveProtocol){c->name, NULL, t->values, t->n, t->flags, t->feedthrough, f->inputs, f->n_inputs,
                           f->limit, c, fast_protocol_step, fast_protocol_refresh, fast_protocol_refuse};
}

/* A Real read that needs a feedthrough refresh, on the fast path (1: done, *st its status). */
static int fast_read(Instance* c, const LayerVr vr[], size_t nvr, double* out, LayerStatus* st) {
    Table* t = &PS(c)->table;
    if (!PS(c)->fast.refresh || !t->flags[SLAVE_INITIALIZED]) return 0; /* not initialized: get_real refreshes nothing */
    for (size_t i = 0; i < nvr; i++)
        if (vr[i] >= t->n) return 0;
    FastCall now;
    call_begin(&now.k, c);
    now.t = now.h = NULL;
    PS(c)->now = &now;
    int ok = slave_prepare_read(&PS(c)->protocol, vr, nvr);
    PS(c)->now = NULL;
    for (size_t i = 0; i < nvr; i++) out[i] = ok ? t->values[vr[i]] : 0.0; /* get_real's answer to a failure */
    *st = call_end(&now.k);
    return 1;
}

/* A step on the fast path (1: done, *completed and *st set; 0: do_step must take it). */
static int fast_step(Instance* c, double t, double h, int* completed, LayerStatus* st) {
    if (!PS(c)->fast.step) return 0;
    FastCall now;
    call_begin(&now.k, c);
    now.t = py.PyFloat_FromDouble(t);
    now.h = py.PyFloat_FromDouble(h);
    int done = -1;
    if (now.t && now.h) {
        PS(c)->now = &now;
        done = slave_step(&PS(c)->protocol, t, h);
        PS(c)->now = NULL;
    } else {
        call_check(&now.k, NULL, "do_step");
    }
    if (now.t) py.Py_DecRef(now.t);
    if (now.h) py.Py_DecRef(now.h);
    *st = call_end(&now.k);
    if (done == SLAVE_DEFERRED) return 0;
    *completed = done;
    return 1;
}

LayerStatus backend_get(Instance* c, const char* fn, int type, const LayerVr vr[], size_t nvr, void* out,
                       char*** strings_out) {
    if (type == T_REAL && table_get(&PS(c)->table, vr, nvr, out)) return LAYER_OK;
    LayerStatus fst;
    if (type == T_REAL && fast_read(c, vr, nvr, out, &fst)) return fst;
    Call k;
    call_begin(&k, c);
    PyObject* list = vr_list(c, vr, nvr);
    PyObject* r = list ? py.PyObject_CallMethodObjArgs(PS(c)->slave, method_of(type, 0), list, NULL) : NULL;
    call_check(&k, r, fn);
    char** strings = NULL;
    if (r) {
        Py_ssize_t n = py.PySequence_Size(r);
        if (n != (Py_ssize_t)nvr) {
            if (n < 0) py.PyErr_Clear();
            logbuf_add(&k.log, LAYER_ERROR, "logStatusError", "the slave returned the wrong number of values");
        } else {
            if (type == T_STRING) strings = calloc(nvr, sizeof(char*));
            for (size_t i = 0; i < nvr; i++) {
                PyObject* item = py.PySequence_GetItem(r, (Py_ssize_t)i);
                if (!item) break;
                if (type == T_REAL) {
                    ((double*)out)[i] = py.PyFloat_AsDouble(item);
                } else if (type == T_STRING) {
                    if (strings) strings[i] = py_text(item);
                } else {
                    long v = type == T_BOOLEAN ? py.PyObject_IsTrue(item) : py.PyLong_AsLong(item);
                    if (type == T_BOOLEAN) ((int*)out)[i] = v > 0 ? 1 : 0;
                    else ((int*)out)[i] = (int)v;
                }
                py.Py_DecRef(item);
                if (py.PyErr_Occurred()) break;
            }
        }
        py.Py_DecRef(r);
    }
    LayerStatus st = call_end(&k);
    if (strings_out) *strings_out = strings;
    else if (strings) {
        for (size_t i = 0; i < nvr; i++) free(strings[i]);
        free(strings);
    }
    return st;
}

LayerStatus backend_set(Instance* c, const char* fn, int type, const LayerVr vr[], size_t nvr,
                       const void* in) {
    if (type == T_REAL && table_set(c, vr, nvr, in)) return LAYER_OK;
    Call k;
    call_begin(&k, c);
    PyObject* list = vr_list(c, vr, nvr);
    PyObject* values = py.PyList_New((Py_ssize_t)nvr);
    int built = list && values;
    for (size_t i = 0; built && i < nvr; i++) {
        PyObject* v;
        switch (type) {
            case T_REAL: v = py.PyFloat_FromDouble(((const double*)in)[i]); break;
            case T_INTEGER: v = py.PyLong_FromLong(((const int*)in)[i]); break;
            case T_BOOLEAN: v = py.PyBool_FromLong(((const int*)in)[i] != 0); break;
            default: v = py.PyUnicode_FromString(((const char* const*)in)[i]); break; /* raises on bad UTF-8 */
        }
        if (!v) { built = 0; break; }
        py.PyList_SetItem(values, (Py_ssize_t)i, v);
    }
    PyObject* r = built ? py.PyObject_CallMethodObjArgs(PS(c)->slave, method_of(type, 1), list, values, NULL) : NULL;
    call_check(&k, r, fn);
    if (r) py.Py_DecRef(r);
    if (values) py.Py_DecRef(values);
    return call_end(&k);
}

LayerStatus backend_do_step(Instance* c, double t, double h, int* completed) {
    LayerStatus fst;
    if (fast_step(c, t, h, completed, &fst)) return fst;
    Call k;
    call_begin(&k, c);
    PyObject* pt = py.PyFloat_FromDouble(t);
    PyObject* ph = py.PyFloat_FromDouble(h);
    PyObject* r = py.PyObject_CallMethodObjArgs(PS(c)->slave, s_do_step, pt, ph, NULL);
    call_check(&k, r, "do_step");
    int done = 0;
    if (r) {
        done = py.PyObject_IsTrue(r);
        if (done < 0) { py.PyErr_Clear(); done = 0; }
        py.Py_DecRef(r);
    }
    py.Py_DecRef(pt);
    py.Py_DecRef(ph);
    LayerStatus st = call_end(&k);
    *completed = r ? done : -1; /* an exception is an error, not a refused step */
    return st;
}

void* backend_state_get(Instance* c, LayerStatus* st) {
    Call k;
    call_begin(&k, c);
    PyObject* r = py.PyObject_CallMethodObjArgs(PS(c)->slave, s_get_state, NULL);
    call_check(&k, r, "_get_fmu_state");
    *st = call_end(&k);
    return r;
}

LayerStatus backend_state_set(Instance* c, void* state) {
    Call k;
    call_begin(&k, c);
    PyObject* r = py.PyObject_CallMethodObjArgs(PS(c)->slave, s_set_state, (PyObject*)state, NULL);
    call_check(&k, r, "_set_fmu_state");
    if (r) py.Py_DecRef(r);
    return call_end(&k);
}

void backend_state_free(void* state) {
    if (!state) return;
    PyGILState_STATE g = gil_enter();
    py.Py_DecRef((PyObject*)state);
    gil_leave(g);
}

LayerStatus backend_state_to_bytes(Instance* c, const State* s, unsigned char** data, size_t* n) {
    *data = NULL;
    *n = 0;
    Call k;
    call_begin(&k, c);
    PyObject* b = py.PyObject_CallMethodObjArgs(PS(c)->slave, s_to_bytes, (PyObject*)s->data, NULL);
    call_check(&k, b, "_fmu_state_to_bytes");
    if (b) {
        char* bytes = py.PyBytes_AsString(b);
        Py_ssize_t len = bytes ? py.PyBytes_Size(b) : -1;
        if (!bytes || len < 0) {
            py.PyErr_Clear();
            logbuf_add(&k.log, LAYER_ERROR, "logStatusError", "_fmu_state_to_bytes did not return bytes");
        } else {
            *data = malloc((size_t)len + 1);
            if (*data) { memcpy(*data, bytes, (size_t)len); *n = (size_t)len; }
            else logbuf_add(&k.log, LAYER_ERROR, "logStatusError", "out of memory");
        }
        py.Py_DecRef(b);
    }
    return call_end(&k);
}

void* backend_state_from_bytes(Instance* c, const unsigned char* data, size_t n, LayerStatus* st) {
    Call k;
    call_begin(&k, c);
    PyObject* bytes = py.PyBytes_FromStringAndSize((const char*)data, (Py_ssize_t)n);
    PyObject* r = bytes ? py.PyObject_CallMethodObjArgs(PS(c)->slave, s_from_bytes, bytes, NULL) : NULL;
    call_check(&k, r, "_fmu_state_from_bytes");
    if (bytes) py.Py_DecRef(bytes);
    *st = call_end(&k);
    return r;
}

/* ------------------------------------------------------------------ model exchange
 * The python flavour has none (PythonFMU slaves step; they have no derivatives): its modelDescription declares no
 * ModelExchange, so the layer refuses fmi2ModelExchange at fmi2Instantiate and none of these is ever reached. */
static LayerStatus no_model_exchange(Instance* c) {
    layer_log(c, LAYER_ERROR, "logStatusError", "the python flavour has no model exchange");
    return LAYER_ERROR;
}
size_t backend_nx(Instance* c) { (void)c; return 0; }
LayerStatus backend_set_time(Instance* c, double t) { (void)t; return no_model_exchange(c); }
LayerStatus backend_get_states(Instance* c, double* x) { (void)x; return no_model_exchange(c); }
LayerStatus backend_set_states(Instance* c, const double* x) { (void)x; return no_model_exchange(c); }
LayerStatus backend_derivatives(Instance* c, double* dx) { (void)dx; return no_model_exchange(c); }
LayerStatus backend_nominals(Instance* c, double* x) { (void)x; return no_model_exchange(c); }
LayerStatus backend_event(Instance* c, double* next) { (void)next; return no_model_exchange(c); }
LayerStatus backend_completed_step(Instance* c, int* enter_event) { (void)enter_event; return no_model_exchange(c); }
