/*
 * cdl-fmu's FMI 2.0 co-simulation boundary: the binary each FMU ships for Linux.
 *
 * It replaces PythonFMU 0.7's C++ wrapper as the FMI layer. PythonFMU still builds the
 * archive and provides the Python slave API (an Fmi2Slave subclass); this library talks to
 * that slave through the CPython stable ABI, resolved at run time with dlsym, so that:
 *
 *  - the library links no libpython and loads in any host (no LD_PRELOAD). In a Python host
 *    it uses the host's interpreter; elsewhere it dlopens the libpython recorded at build time
 *    (resources/cdlfmu_boundary.txt) or the one of $CDL_FMU_PYTHON, starts it once per process
 *    and never tears it down, so no exit order can crash;
 *  - every FMI 2.0 rule a host relies on is checked here, before Python is touched: the
 *    per-instance state machine, value references and their types against the
 *    modelDescription, causality and variability, NULL pointers, step sizes and time, FMU
 *    states (registered, owned by this model, checksummed when serialised);
 *  - no Python exception crosses the boundary: it becomes fmi2Error and a log line;
 *  - log messages reach the host as "%s" arguments, never as a format;
 *  - one Python thread state is kept per host thread, so a call costs one GIL hand-over.
 *
 * Statuses: a usage error or a failure of the slave answers fmi2Error and puts the instance in
 * its error state (only getters, fmi2SetFMUstate, fmi2Reset and fmi2FreeInstance then); a step
 * the slave refuses answers fmi2Discard (state "step failed": roll back with a saved state, or
 * terminate). fmi2Fatal is never used: nothing here makes the other instances unusable.
 */
#define _GNU_SOURCE
#include <ctype.h>
#include <dlfcn.h>
#include <errno.h>
#include <float.h>
#include <limits.h>
#include <math.h>
#include <pthread.h>
#include <spawn.h>
#include <stdarg.h>
#include <stdint.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <sys/stat.h>
#include <sys/types.h>
#include <sys/wait.h>
#include <unistd.h>
#include <wchar.h>

#include "fmi2Functions.h"

extern char** environ;

#define CONFIG_FILE "cdlfmu_boundary.txt"
#define BOOT_FILE "cdlfmu_boot.py"
#define MSG_MAX 2048

/* ------------------------------------------------------------------ CPython, by dlsym */
typedef struct _object PyObject;
typedef ssize_t Py_ssize_t;
typedef int PyGILState_STATE;
typedef void PyThreadState;

static struct {
    int (*Py_IsInitialized)(void);
    void (*Py_InitializeEx)(int);
    void (*Py_SetProgramName)(const wchar_t*);
    void (*Py_SetPythonHome)(const wchar_t*);
    wchar_t* (*Py_DecodeLocale)(const char*, size_t*);
    PyThreadState* (*PyEval_SaveThread)(void);
    PyGILState_STATE (*PyGILState_Ensure)(void);
    void (*PyGILState_Release)(PyGILState_STATE);
    PyObject* (*PyImport_ImportModule)(const char*);
    PyObject* (*PyObject_GetAttrString)(PyObject*, const char*);
    PyObject* (*PyObject_Call)(PyObject*, PyObject*, PyObject*);
    PyObject* (*PyObject_CallMethodObjArgs)(PyObject*, PyObject*, ...);
    PyObject* (*PyTuple_New)(Py_ssize_t);
    int (*PyTuple_SetItem)(PyObject*, Py_ssize_t, PyObject*);
    PyObject* (*PyList_New)(Py_ssize_t);
    int (*PyList_SetItem)(PyObject*, Py_ssize_t, PyObject*);
    Py_ssize_t (*PySequence_Size)(PyObject*);
    PyObject* (*PySequence_GetItem)(PyObject*, Py_ssize_t);
    PyObject* (*PyLong_FromLong)(long);
    long (*PyLong_AsLong)(PyObject*);
    PyObject* (*PyFloat_FromDouble)(double);
    double (*PyFloat_AsDouble)(PyObject*);
    PyObject* (*PyUnicode_FromString)(const char*);
    PyObject* (*PyUnicode_InternFromString)(const char*);
    PyObject* (*PyUnicode_AsUTF8String)(PyObject*);
    char* (*PyBytes_AsString)(PyObject*);
    Py_ssize_t (*PyBytes_Size)(PyObject*);
    PyObject* (*PyBytes_FromStringAndSize)(const char*, Py_ssize_t);
    int (*PyObject_IsTrue)(PyObject*);
    PyObject* (*PyBool_FromLong)(long);
    void (*Py_IncRef)(PyObject*);
    void (*Py_DecRef)(PyObject*);
    PyObject* (*PyErr_Occurred)(void);
    void (*PyErr_Fetch)(PyObject**, PyObject**, PyObject**);
    void (*PyErr_NormalizeException)(PyObject**, PyObject**, PyObject**);
    void (*PyErr_Clear)(void);
    PyObject* (*PyObject_Str)(PyObject*);
    PyObject* (*PyDict_New)(void);
    int (*PyDict_SetItemString)(PyObject*, const char*, PyObject*);
    PyObject* None;
} py;

static pthread_mutex_t g_py_lock = PTHREAD_MUTEX_INITIALIZER;
static int g_py_ready = 0;         /* 1: symbols resolved and the interpreter running */
static int g_started_here = 0;     /* this library started the interpreter */
static PyObject* g_boot = NULL;    /* the bootstrap's load_class function */
static PyObject *s_get_real, *s_set_real, *s_get_integer, *s_set_integer, *s_get_boolean, *s_set_boolean,
    *s_get_string, *s_set_string, *s_do_step, *s_setup_experiment, *s_enter_init, *s_exit_init, *s_terminate,
    *s_get_state, *s_set_state, *s_to_bytes, *s_from_bytes, *s_clear, *s_msg, *s_status, *s_category;
static __thread int t_thread_ready = 0; /* this host thread keeps one Python thread state */

/* ------------------------------------------------------------------ the model, from the config */
enum { T_REAL, T_INTEGER, T_BOOLEAN, T_STRING, N_TYPES };
enum { C_PARAMETER = 1, C_CALCULATED, C_INPUT, C_OUTPUT, C_LOCAL, C_INDEPENDENT };
enum { V_CONSTANT = 1, V_FIXED, V_TUNABLE, V_DISCRETE, V_CONTINUOUS };

typedef struct {
    unsigned char causality, variability, has_start;
    char* name;
} VarInfo;

typedef struct {
    char* guid;
    char* model;
    char* python_executable;
    char* python_library;
    char* python_home;
    char* python_version;
    int n_categories;
    char** categories;
    unsigned nvr[N_TYPES];    /* size of the table of each type (max vr + 1) */
    VarInfo* vars[N_TYPES];   /* indexed by value reference; causality 0: not a variable of that type */
} Model;

/* ------------------------------------------------------------------ instances and states */
typedef enum {
    S_INSTANTIATED, S_INIT, S_STEP_COMPLETE, S_STEP_FAILED, S_TERMINATED, S_ERROR
} FsmState;
static const char* STATE_NAMES[] = {"instantiated", "initialization mode", "step complete", "step failed",
                                    "terminated", "error"};

#define VRCACHE 8
typedef struct {
    size_t n;
    fmi2ValueReference* vr;
    PyObject* list;
} VrList;

typedef struct Instance {
    uint64_t magic;
    struct Instance* next;
    char* name;
    char* resources;
    fmi2CallbackFunctions cb;
    int logging_on;
    unsigned long long category_mask; /* enabled categories when logging is on (bit i: category i) */
    Model model;
    PyObject* cls;
    PyObject* slave;
    PyObject* log_queue;
    FsmState state;
    int visible;
    double time;       /* the next expected communication point */
    int time_known;
    double start_time;
    VrList vrcache[VRCACHE];
    unsigned vrcache_next;
    char** strings;    /* the strings of the last fmi2GetString */
    size_t n_strings;
} Instance;

#define INSTANCE_MAGIC 0x43444c464d55494eULL /* "CDLFMUIN" */
#define STATE_MAGIC 0x43444c464d555354ULL    /* "CDLFMUST" */
static pthread_mutex_t g_registry_lock = PTHREAD_MUTEX_INITIALIZER;
static Instance* g_instances = NULL;

typedef struct State {
    uint64_t magic;
    struct State* next;
    char* guid;
    PyObject* py_state;
    FsmState fsm;
    double time;
    int time_known;
    double start_time;
    unsigned char* blob;  /* serialised form, made by fmi2SerializedFMUstateSize */
    size_t blob_size;
} State;
static State* g_states = NULL;

/* serialised layout: "CDLFMUS1" | u32 guid length | guid | u32 fsm | u32 time_known | f64 time |
 * f64 start | u64 payload length | payload | u64 FNV-1a of everything before */
static const char BLOB_MAGIC[8] = {'C', 'D', 'L', 'F', 'M', 'U', 'S', '1'};

/* ------------------------------------------------------------------ small helpers */
static char* xstrdup(const char* s) {
    if (!s) return NULL;
    size_t n = strlen(s) + 1;
    char* d = malloc(n);
    if (d) memcpy(d, s, n);
    return d;
}

static int is_dir(const char* p) {
    struct stat st;
    return p && stat(p, &st) == 0 && S_ISDIR(st.st_mode);
}

static int is_file(const char* p) {
    struct stat st;
    return p && stat(p, &st) == 0 && S_ISREG(st.st_mode);
}

static uint64_t fnv1a(const unsigned char* p, size_t n) {
    uint64_t h = 1469598103934665603ULL;
    for (size_t i = 0; i < n; i++) {
        h ^= p[i];
        h *= 1099511628211ULL;
    }
    return h;
}

/* Log to the host: user text is always an argument of "%s", never the format. */
static void host_log(const fmi2CallbackFunctions* cb, const char* instance, fmi2Status status, const char* category,
                     const char* text) {
    if (cb && cb->logger) cb->logger(cb->componentEnvironment, instance ? instance : "", status,
                                     category ? category : "logAll", "%s", text ? text : "");
}

static const char* status_category(fmi2Status s) {
    switch (s) {
        case fmi2Warning: return "logStatusWarning";
        case fmi2Discard: return "logStatusDiscard";
        case fmi2Error: return "logStatusError";
        case fmi2Fatal: return "logStatusFatal";
        default: return "logAll";
    }
}

static void ilog(Instance* c, fmi2Status status, const char* fmt, ...) __attribute__((format(printf, 3, 4)));
static void ilog(Instance* c, fmi2Status status, const char* fmt, ...) {
    if (status == fmi2OK && !c->logging_on) return;
    char buf[MSG_MAX];
    va_list ap;
    va_start(ap, fmt);
    vsnprintf(buf, sizeof buf, fmt, ap);
    va_end(ap);
    host_log(&c->cb, c->name, status, status_category(status), buf);
}

/* A usage error or failure: log it, enter the error state, answer fmi2Error. */
static fmi2Status fail(Instance* c, const char* fmt, ...) __attribute__((format(printf, 2, 3)));
static fmi2Status fail(Instance* c, const char* fmt, ...) {
    char buf[MSG_MAX];
    va_list ap;
    va_start(ap, fmt);
    vsnprintf(buf, sizeof buf, fmt, ap);
    va_end(ap);
    host_log(&c->cb, c->name, fmi2Error, "logStatusError", buf);
    c->state = S_ERROR;
    return fmi2Error;
}

/* ------------------------------------------------------------------ resource location -> path */
static int hexval(int ch) {
    if (ch >= '0' && ch <= '9') return ch - '0';
    if (ch >= 'a' && ch <= 'f') return ch - 'a' + 10;
    if (ch >= 'A' && ch <= 'F') return ch - 'A' + 10;
    return -1;
}

/* file:///a, file:/a, file://localhost/a, percent-encoded (RFC 3986), or a plain path. */
static char* uri_to_path(const char* uri) {
    if (!uri || !*uri) return NULL;
    const char* p = uri;
    if (strncasecmp(p, "file:", 5) == 0) {
        p += 5;
        if (strncmp(p, "//", 2) == 0) {
            p += 2;
            if (strncasecmp(p, "localhost", 9) == 0) p += 9;
            else if (*p != '/') return NULL; /* a remote host */
        }
        if (*p != '/') return NULL;
    }
    size_t n = strlen(p);
    char* out = malloc(n + 1);
    if (!out) return NULL;
    size_t k = 0;
    for (size_t i = 0; i < n; i++) {
        if (p[i] == '%' && i + 2 < n && hexval((unsigned char)p[i + 1]) >= 0 &&
            hexval((unsigned char)p[i + 2]) >= 0) {
            int v = hexval((unsigned char)p[i + 1]) * 16 + hexval((unsigned char)p[i + 2]);
            if (v == 0) { free(out); return NULL; }
            out[k++] = (char)v;
            i += 2;
        } else {
            out[k++] = p[i];
        }
    }
    while (k > 1 && out[k - 1] == '/') k--;
    out[k] = 0;
    return out;
}

/* <fmu>/resources, found from this library's own path <fmu>/binaries/<platform>/<model>.so */
static char* resources_next_to_library(void) {
    Dl_info info;
    if (!dladdr((void*)&uri_to_path, &info) || !info.dli_fname) return NULL;
    char* real = realpath(info.dli_fname, NULL);
    if (!real) return NULL;
    for (int up = 0; up < 3; up++) {
        char* slash = strrchr(real, '/');
        if (!slash) { free(real); return NULL; }
        *slash = 0;
    }
    size_t n = strlen(real) + sizeof "/resources";
    char* res = malloc(n);
    if (res) snprintf(res, n, "%s/resources", real);
    free(real);
    if (!is_dir(res)) { free(res); return NULL; }
    return res;
}

/* ------------------------------------------------------------------ config file */
static int code_of(const char* s, const char* const* names, int n) {
    for (int i = 0; i < n; i++)
        if (strcmp(s, names[i]) == 0) return i + 1;
    return 0;
}

static void model_free(Model* m) {
    free(m->guid); free(m->model); free(m->python_executable); free(m->python_library);
    free(m->python_home); free(m->python_version);
    for (int i = 0; i < m->n_categories; i++) free(m->categories[i]);
    free(m->categories);
    for (int t = 0; t < N_TYPES; t++) {
        if (m->vars[t])
            for (unsigned k = 0; k < m->nvr[t]; k++) free(m->vars[t][k].name);
        free(m->vars[t]);
    }
    memset(m, 0, sizeof *m);
}

/* Lines "key<TAB>value"; variables "var<TAB>type<TAB>vr<TAB>causality<TAB>variability<TAB>has_start<TAB>name". */
static int model_read(Model* m, const char* resources, char* err, size_t errn) {
    static const char* const TYPES[] = {"Real", "Integer", "Boolean", "String"};
    static const char* const CAUS[] = {"parameter", "calculatedParameter", "input", "output", "local", "independent"};
    static const char* const VARI[] = {"constant", "fixed", "tunable", "discrete", "continuous"};
    char path[PATH_MAX];
    snprintf(path, sizeof path, "%s/%s", resources, CONFIG_FILE);
    FILE* f = fopen(path, "r");
    if (!f) { snprintf(err, errn, "cannot read %s: %s", path, strerror(errno)); return 0; }
    memset(m, 0, sizeof *m);
    char line[8192];
    int ok = 1;
    /* first pass sizes the tables, second fills them */
    for (int pass = 0; pass < 2 && ok; pass++) {
        rewind(f);
        while (fgets(line, sizeof line, f)) {
            line[strcspn(line, "\r\n")] = 0;
            char* fields[8];
            int nf = 0;
            char* save = NULL;
            for (char* tok = strtok_r(line, "\t", &save); tok && nf < 8; tok = strtok_r(NULL, "\t", &save))
                fields[nf++] = tok;
            if (nf < 2) continue;
            if (strcmp(fields[0], "var") == 0) {
                if (nf < 7) { ok = 0; snprintf(err, errn, "%s: malformed variable line", path); break; }
                int t = code_of(fields[1], TYPES, 4) - 1;
                char* end;
                unsigned long vr = strtoul(fields[2], &end, 10);
                int ca = code_of(fields[3], CAUS, 6), va = code_of(fields[4], VARI, 5);
                if (t < 0 || *end || vr > 10000000UL || !ca || !va) {
                    ok = 0; snprintf(err, errn, "%s: malformed variable line", path); break;
                }
                if (pass == 0) {
                    if (vr + 1 > m->nvr[t]) m->nvr[t] = (unsigned)vr + 1;
                } else {
                    VarInfo* v = &m->vars[t][vr];
                    v->causality = (unsigned char)ca;
                    v->variability = (unsigned char)va;
                    v->has_start = fields[5][0] == '1';
                    free(v->name);
                    v->name = xstrdup(fields[6]);
                }
            } else if (pass == 1) {
                char** dst = NULL;
                if (strcmp(fields[0], "guid") == 0) dst = &m->guid;
                else if (strcmp(fields[0], "model") == 0) dst = &m->model;
                else if (strcmp(fields[0], "python_executable") == 0) dst = &m->python_executable;
                else if (strcmp(fields[0], "python_library") == 0) dst = &m->python_library;
                else if (strcmp(fields[0], "python_home") == 0) dst = &m->python_home;
                else if (strcmp(fields[0], "python_version") == 0) dst = &m->python_version;
                else if (strcmp(fields[0], "category") == 0 && m->n_categories < 64) {
                    char** cats = realloc(m->categories, sizeof(char*) * (m->n_categories + 1));
                    if (cats) { m->categories = cats; m->categories[m->n_categories++] = xstrdup(fields[1]); }
                }
                if (dst) { free(*dst); *dst = xstrdup(fields[1]); }
            }
        }
        if (pass == 0 && ok)
            for (int t = 0; t < N_TYPES; t++)
                if (m->nvr[t]) {
                    m->vars[t] = calloc(m->nvr[t], sizeof(VarInfo));
                    if (!m->vars[t]) { ok = 0; snprintf(err, errn, "out of memory"); }
                }
    }
    fclose(f);
    if (ok && !m->guid) { ok = 0; snprintf(err, errn, "%s has no guid", path); }
    if (!ok) model_free(m);
    return ok;
}

/* ------------------------------------------------------------------ starting Python */
typedef struct {
    char executable[PATH_MAX], library[PATH_MAX], home[PATH_MAX], version[32];
} PythonInfo;

/* Ask a Python executable (from $CDL_FMU_PYTHON) for its libpython, home and version. */
static int query_python(const char* exe, PythonInfo* info, char* err, size_t errn) {
    static const char* script =
        "import sys, sysconfig, os\n"
        "d = sysconfig.get_config_var('LIBDIR') or ''\n"
        "names = [sysconfig.get_config_var('INSTSONAME'), sysconfig.get_config_var('LDLIBRARY')]\n"
        "libs = [os.path.join(d, n) for n in names if n and n.endswith(('.so', '.dylib')) or (n and '.so.' in n)]\n"
        "libs = [p for p in libs if os.path.isfile(p)]\n"
        "print(sys.executable); print(libs[0] if libs else ''); print(sys.base_prefix)\n"
        "print('%d.%d' % sys.version_info[:2])\n";
    int fd[2];
    if (pipe(fd) != 0) { snprintf(err, errn, "pipe: %s", strerror(errno)); return 0; }
    posix_spawn_file_actions_t fa;
    posix_spawn_file_actions_init(&fa);
    posix_spawn_file_actions_adddup2(&fa, fd[1], 1);
    posix_spawn_file_actions_addclose(&fa, fd[0]);
    char* argv[] = {(char*)exe, "-I", "-c", (char*)script, NULL};
    pid_t pid;
    int rc = posix_spawn(&pid, exe, &fa, NULL, argv, environ);
    posix_spawn_file_actions_destroy(&fa);
    close(fd[1]);
    if (rc != 0) {
        close(fd[0]);
        snprintf(err, errn, "CDL_FMU_PYTHON=%s cannot be run: %s", exe, strerror(rc));
        return 0;
    }
    char out[4 * PATH_MAX + 64];
    size_t k = 0;
    ssize_t r;
    while (k < sizeof out - 1 && (r = read(fd[0], out + k, sizeof out - 1 - k)) > 0) k += (size_t)r;
    out[k] = 0;
    close(fd[0]);
    int status = 0;
    waitpid(pid, &status, 0);
    char* lines[4] = {0};
    char* save = NULL;
    int n = 0;
    for (char* tok = strtok_r(out, "\n", &save); tok && n < 4; tok = strtok_r(NULL, "\n", &save)) lines[n++] = tok;
    if (!WIFEXITED(status) || WEXITSTATUS(status) != 0 || n < 4) {
        snprintf(err, errn, "CDL_FMU_PYTHON=%s did not answer as a Python 3 interpreter", exe);
        return 0;
    }
    snprintf(info->executable, sizeof info->executable, "%s", lines[0]);
    snprintf(info->library, sizeof info->library, "%s", lines[1]);
    snprintf(info->home, sizeof info->home, "%s", lines[2]);
    snprintf(info->version, sizeof info->version, "%s", lines[3]);
    return 1;
}

#define RESOLVE(h, name)                                                              \
    do {                                                                              \
        *(void**)(&py.name) = dlsym(h, #name);                                        \
        if (!py.name) { snprintf(err, errn, "%s has no %s", where, #name); return 0; } \
    } while (0)

static int resolve_symbols(void* h, const char* where, char* err, size_t errn) {
    RESOLVE(h, Py_IsInitialized); RESOLVE(h, Py_InitializeEx); RESOLVE(h, Py_DecodeLocale);
    RESOLVE(h, PyEval_SaveThread); RESOLVE(h, PyGILState_Ensure); RESOLVE(h, PyGILState_Release);
    RESOLVE(h, PyImport_ImportModule); RESOLVE(h, PyObject_GetAttrString); RESOLVE(h, PyObject_Call);
    RESOLVE(h, PyObject_CallMethodObjArgs); RESOLVE(h, PyTuple_New); RESOLVE(h, PyTuple_SetItem);
    RESOLVE(h, PyList_New); RESOLVE(h, PyList_SetItem); RESOLVE(h, PySequence_Size);
    RESOLVE(h, PySequence_GetItem); RESOLVE(h, PyLong_FromLong); RESOLVE(h, PyLong_AsLong);
    RESOLVE(h, PyFloat_FromDouble); RESOLVE(h, PyFloat_AsDouble); RESOLVE(h, PyUnicode_FromString);
    RESOLVE(h, PyUnicode_InternFromString); RESOLVE(h, PyUnicode_AsUTF8String); RESOLVE(h, PyBytes_AsString);
    RESOLVE(h, PyBytes_Size); RESOLVE(h, PyBytes_FromStringAndSize); RESOLVE(h, PyObject_IsTrue);
    RESOLVE(h, PyBool_FromLong); RESOLVE(h, Py_IncRef); RESOLVE(h, Py_DecRef); RESOLVE(h, PyErr_Occurred);
    RESOLVE(h, PyErr_Fetch); RESOLVE(h, PyErr_NormalizeException); RESOLVE(h, PyErr_Clear);
    RESOLVE(h, PyObject_Str); RESOLVE(h, PyDict_New); RESOLVE(h, PyDict_SetItemString);
    /* deprecated since 3.11 but present; without them the interpreter finds its home from the host */
    *(void**)(&py.Py_SetProgramName) = dlsym(h, "Py_SetProgramName");
    *(void**)(&py.Py_SetPythonHome) = dlsym(h, "Py_SetPythonHome");
    py.None = (PyObject*)dlsym(h, "_Py_NoneStruct");
    if (!py.None) { snprintf(err, errn, "%s has no _Py_NoneStruct", where); return 0; }
    return 1;
}

/* The standard library must be there before Py_Initialize, which aborts the process otherwise. */
static int stdlib_present(const PythonInfo* info) {
    char p[PATH_MAX];
    snprintf(p, sizeof p, "%s/lib/python%s/encodings/__init__.py", info->home, info->version);
    if (is_file(p)) return 1;
    snprintf(p, sizeof p, "%s/lib64/python%s/encodings/__init__.py", info->home, info->version);
    return is_file(p);
}

static PyObject* intern(const char* s) { return py.PyUnicode_InternFromString(s); }

/* Resolve the API and start (or join) the interpreter; once per process and library. */
static int python_ready(const Model* m, char* err, size_t errn) {
    pthread_mutex_lock(&g_py_lock);
    if (g_py_ready) { pthread_mutex_unlock(&g_py_lock); return 1; }
    int ok = 0;
    int (*is_init)(void) = (int (*)(void))dlsym(RTLD_DEFAULT, "Py_IsInitialized");
    if (is_init && is_init()) {
        ok = resolve_symbols(RTLD_DEFAULT, "the host's Python", err, errn);
    } else {
        PythonInfo info;
        memset(&info, 0, sizeof info);
        const char* over = getenv("CDL_FMU_PYTHON");
        if (over && *over) {
            if (!query_python(over, &info, err, errn)) goto done;
        } else {
            snprintf(info.executable, sizeof info.executable, "%s", m->python_executable ? m->python_executable : "");
            snprintf(info.library, sizeof info.library, "%s", m->python_library ? m->python_library : "");
            snprintf(info.home, sizeof info.home, "%s", m->python_home ? m->python_home : "");
            snprintf(info.version, sizeof info.version, "%s", m->python_version ? m->python_version : "");
        }
        if (!info.library[0] || !is_file(info.library)) {
            snprintf(err, errn, "no usable Python: the shared libpython '%s' %s (set CDL_FMU_PYTHON to a Python 3 "
                     "executable with NumPy, built with --enable-shared)", info.library,
                     info.library[0] ? "does not exist" : "is unknown");
            goto done;
        }
        void* h = dlopen(info.library, RTLD_NOW | RTLD_GLOBAL);
        if (!h) { snprintf(err, errn, "no usable Python: %s", dlerror()); goto done; }
        if (!resolve_symbols(h, info.library, err, errn)) goto done;
        if (!py.Py_IsInitialized()) {
            if (!stdlib_present(&info)) {
                snprintf(err, errn, "no usable Python: no standard library for Python %s under '%s' "
                         "(set CDL_FMU_PYTHON)", info.version, info.home);
                goto done;
            }
            /* strings handed to Py_SetProgramName/Py_SetPythonHome must live for the process */
            if (py.Py_SetProgramName && info.executable[0]) {
                wchar_t* w = py.Py_DecodeLocale(info.executable, NULL);
                if (w) py.Py_SetProgramName(w);
            }
            if (py.Py_SetPythonHome && info.home[0]) {
                wchar_t* w = py.Py_DecodeLocale(info.home, NULL);
                if (w) py.Py_SetPythonHome(w);
            }
            py.Py_InitializeEx(0); /* 0: the host keeps its signal handlers */
            g_started_here = 1;
            py.PyEval_SaveThread(); /* release the GIL; threads take it with PyGILState_Ensure */
        }
        ok = 1;
    }
    if (ok) {
        PyGILState_STATE g = py.PyGILState_Ensure();
        s_get_real = intern("get_real"); s_set_real = intern("set_real");
        s_get_integer = intern("get_integer"); s_set_integer = intern("set_integer");
        s_get_boolean = intern("get_boolean"); s_set_boolean = intern("set_boolean");
        s_get_string = intern("get_string"); s_set_string = intern("set_string");
        s_do_step = intern("do_step"); s_setup_experiment = intern("setup_experiment");
        s_enter_init = intern("enter_initialization_mode"); s_exit_init = intern("exit_initialization_mode");
        s_terminate = intern("terminate"); s_get_state = intern("_get_fmu_state");
        s_set_state = intern("_set_fmu_state"); s_to_bytes = intern("_fmu_state_to_bytes");
        s_from_bytes = intern("_fmu_state_from_bytes"); s_clear = intern("clear");
        s_msg = intern("msg"); s_status = intern("status"); s_category = intern("category");
        py.PyGILState_Release(g);
        g_py_ready = 1;
    }
done:
    pthread_mutex_unlock(&g_py_lock);
    return ok;
}

/* Take the GIL. The first call in a host thread keeps that thread's Python thread state for
 * good (one extra PyGILState_Ensure that is never released), so later calls only hand over
 * the GIL instead of creating and destroying a thread state each time. */
static PyGILState_STATE gil_enter(void) {
    PyGILState_STATE g = py.PyGILState_Ensure();
    if (!t_thread_ready) {
        t_thread_ready = 1;
        py.PyGILState_Ensure();
    }
    return g;
}

static void gil_leave(PyGILState_STATE g) { py.PyGILState_Release(g); }

/* ------------------------------------------------------------------ Python errors and logs */
typedef struct {
    int n, cap;
    fmi2Status worst;
    struct { fmi2Status status; char* category; char* text; } * m;
} LogBuf;

static void logbuf_add(LogBuf* b, fmi2Status status, const char* category, const char* text) {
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
    logbuf_add(b, fmi2Error, "logStatusError", buf);
}

/* Move the slave's queued log messages into the buffer (GIL held). */
static void drain_queue(Instance* c, LogBuf* b) {
    if (!c->log_queue) return;
    Py_ssize_t n = py.PySequence_Size(c->log_queue);
    if (n <= 0) { if (n < 0) py.PyErr_Clear(); return; }
    for (Py_ssize_t i = 0; i < n; i++) {
        PyObject* item = py.PySequence_GetItem(c->log_queue, i);
        if (!item) { py.PyErr_Clear(); continue; }
        PyObject* st = py.PyObject_GetAttrString(item, "status");
        PyObject* msg = py.PyObject_GetAttrString(item, "msg");
        PyObject* cat = py.PyObject_GetAttrString(item, "category");
        py.PyErr_Clear();
        long status = 0;
        if (st) {
            status = py.PyLong_AsLong(st);
            if (status == -1 && py.PyErr_Occurred()) { py.PyErr_Clear(); status = fmi2Error; }
        }
        if (status < fmi2OK || status > fmi2Fatal) status = fmi2Error;
        if (status == fmi2Fatal) status = fmi2Error; /* a slave's failure never ends the other instances */
        char* text = py_text(msg);
        char* category = (cat && cat != py.None) ? py_text(cat) : xstrdup(status_category((fmi2Status)status));
        logbuf_add(b, (fmi2Status)status, category, text);
        free(text);
        free(category);
        if (st) py.Py_DecRef(st);
        if (msg) py.Py_DecRef(msg);
        if (cat) py.Py_DecRef(cat);
        py.Py_DecRef(item);
    }
    PyObject* r = py.PyObject_CallMethodObjArgs(c->log_queue, s_clear, NULL);
    if (r) py.Py_DecRef(r); else py.PyErr_Clear();
}

static int category_enabled(Instance* c, const char* category) {
    if (!c->model.n_categories || c->category_mask == ~0ULL) return 1;
    for (int i = 0; i < c->model.n_categories && i < 64; i++)
        if (strcmp(c->model.categories[i], category) == 0) return (int)((c->category_mask >> i) & 1ULL);
    return 1;
}

/* Hand the buffered messages to the host (outside the GIL) and free them. */
static void logbuf_flush(Instance* c, LogBuf* b) {
    for (int i = 0; i < b->n; i++) {
        int show = b->m[i].status != fmi2OK || (c->logging_on && category_enabled(c, b->m[i].category));
        if (show) host_log(&c->cb, c->name, b->m[i].status, b->m[i].category, b->m[i].text);
        free(b->m[i].category);
        free(b->m[i].text);
    }
    free(b->m);
    memset(b, 0, sizeof *b);
}

/* One call into the slave, bracketed: GIL, the call, queued logs and any exception, GIL back,
 * logs to the host. Returns the worst status logged (fmi2Error for an exception). */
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
    else if (!result) logbuf_add(&k->log, fmi2Error, "logStatusError", where);
}

static fmi2Status call_end(Call* k) {
    if (py.PyErr_Occurred()) take_exception(&k->log, "slave");
    drain_queue(k->c, &k->log);
    gil_leave(k->g);
    fmi2Status worst = k->log.worst;
    logbuf_flush(k->c, &k->log);
    return worst;
}

/* ------------------------------------------------------------------ registry */
static Instance* checked(fmi2Component comp) {
    if (!comp) return NULL;
    pthread_mutex_lock(&g_registry_lock);
    Instance* found = NULL;
    for (Instance* i = g_instances; i; i = i->next)
        if (i == (Instance*)comp) { found = i; break; }
    pthread_mutex_unlock(&g_registry_lock);
    return (found && found->magic == INSTANCE_MAGIC) ? found : NULL;
}

static State* state_checked(fmi2FMUstate s) {
    if (!s) return NULL;
    State* found = NULL;
    pthread_mutex_lock(&g_registry_lock);
    for (State* i = g_states; i; i = i->next)
        if (i == (State*)s) { found = i; break; }
    pthread_mutex_unlock(&g_registry_lock);
    return (found && found->magic == STATE_MAGIC) ? found : NULL;
}

/* CDL_FMU_TRACE=1: every call on stderr (for debugging a host's call sequence) */
static int trace_on(void) {
    static int on = -1;
    if (on < 0) { const char* e = getenv("CDL_FMU_TRACE"); on = e && *e && strcmp(e, "0") != 0; }
    return on;
}

#define ENTER(comp, fn)                                                                         \
    Instance* c = checked(comp);                                                                \
    if (trace_on()) fprintf(stderr, "cdl-fmu: %s(%p)%s%s\n", fn, (void*)(comp), c ? " " : " unknown instance", \
                            c ? STATE_NAMES[c->state] : "");                                     \
    if (!c) return fmi2Error; /* NULL, freed or foreign: nothing to log to */                   \
    static const char* const FN = fn;                                                           \
    (void)FN

static int in_state(Instance* c, const char* fn, unsigned mask) {
    if (mask & (1u << c->state)) return 1;
    char allowed[256] = "";
    for (int s = 0; s <= S_ERROR; s++)
        if (mask & (1u << s)) {
            if (allowed[0]) strncat(allowed, ", ", sizeof allowed - strlen(allowed) - 1);
            strncat(allowed, STATE_NAMES[s], sizeof allowed - strlen(allowed) - 1);
        }
    FsmState was = c->state;
    fail(c, "%s is not allowed in state '%s' (allowed in: %s)", fn, STATE_NAMES[was], allowed);
    return 0;
}

#define M(s) (1u << (s))
/* FMI 2.0 lists getters from initialization mode on; hosts such as ecos read (start) values right
 * after instantiation, so that is answered too */
#define GETTABLE (M(S_INSTANTIATED) | M(S_INIT) | M(S_STEP_COMPLETE) | M(S_STEP_FAILED) | M(S_TERMINATED) | M(S_ERROR))
#define STATEFUL (M(S_INSTANTIATED) | M(S_INIT) | M(S_STEP_COMPLETE) | M(S_STEP_FAILED) | M(S_TERMINATED) | M(S_ERROR))

/* ------------------------------------------------------------------ value references */
static const char* const TYPE_NAMES[] = {"Real", "Integer", "Boolean", "String"};

static int check_vrs(Instance* c, const char* fn, int type, const fmi2ValueReference vr[], size_t nvr, const void* values,
                     int setting) {
    if (nvr == 0) return 1;
    if (!vr || !values) { fail(c, "%s: NULL %s with nvr = %zu", fn, vr ? "value array" : "vr array", nvr); return 0; }
    const Model* m = &c->model;
    for (size_t i = 0; i < nvr; i++) {
        if (vr[i] >= m->nvr[type] || !m->vars[type][vr[i]].causality) {
            int other = -1;
            for (int t = 0; t < N_TYPES; t++)
                if (t != type && vr[i] < m->nvr[t] && m->vars[t][vr[i]].causality) other = t;
            if (other >= 0)
                fail(c, "%s: value reference %u is a %s variable ('%s'), not %s", fn, vr[i], TYPE_NAMES[other],
                     m->vars[other][vr[i]].name, TYPE_NAMES[type]);
            else
                fail(c, "%s: no %s variable has value reference %u", fn, TYPE_NAMES[type], vr[i]);
            return 0;
        }
        if (!setting) continue;
        const VarInfo* v = &m->vars[type][vr[i]];
        int ok;
        switch (c->state) {
            case S_INSTANTIATED: ok = v->variability != V_CONSTANT && v->has_start &&
                                      (v->causality == C_PARAMETER || v->causality == C_INPUT); break;
            case S_INIT: ok = v->variability != V_CONSTANT &&
                              (v->causality == C_INPUT || (v->causality == C_PARAMETER && v->has_start)); break;
            case S_STEP_COMPLETE: ok = v->causality == C_INPUT ||
                                       (v->causality == C_PARAMETER && v->variability == V_TUNABLE); break;
            default: ok = 0;
        }
        if (!ok) {
            static const char* const CN[] = {"?", "parameter", "calculated parameter", "input", "output", "local", "independent"};
            static const char* const VN[] = {"?", "constant", "fixed", "tunable", "discrete", "continuous"};
            fail(c, "%s: '%s' (%s, %s) cannot be set in state '%s'", fn, v->name, CN[v->causality],
                 VN[v->variability], STATE_NAMES[c->state]);
            return 0;
        }
    }
    return 1;
}

/* The Python list of value references for vr[0..n) (cached: masters repeat their lists). GIL held. */
static PyObject* vr_list(Instance* c, const fmi2ValueReference vr[], size_t n) {
    for (int i = 0; i < VRCACHE; i++) {
        VrList* e = &c->vrcache[i];
        if (e->list && e->n == n && memcmp(e->vr, vr, n * sizeof *vr) == 0) return e->list;
    }
    PyObject* list = py.PyList_New((Py_ssize_t)n);
    if (!list) return NULL;
    for (size_t i = 0; i < n; i++) {
        PyObject* v = py.PyLong_FromLong((long)vr[i]);
        if (!v) { py.Py_DecRef(list); return NULL; }
        py.PyList_SetItem(list, (Py_ssize_t)i, v);
    }
    fmi2ValueReference* copy = malloc(n * sizeof *vr);
    if (!copy) { py.Py_DecRef(list); return NULL; }
    memcpy(copy, vr, n * sizeof *vr);
    VrList* e = &c->vrcache[c->vrcache_next++ % VRCACHE];
    if (e->list) py.Py_DecRef(e->list);
    free(e->vr);
    e->vr = copy;
    e->n = n;
    e->list = list;
    return list;
}

static void vrcache_clear(Instance* c) {
    for (int i = 0; i < VRCACHE; i++) {
        if (c->vrcache[i].list) py.Py_DecRef(c->vrcache[i].list);
        free(c->vrcache[i].vr);
        memset(&c->vrcache[i], 0, sizeof c->vrcache[i]);
    }
}

/* ------------------------------------------------------------------ the slave object */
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
        PyObject* slave = py.PyObject_Call(c->cls, args, kwargs);
        call_check(k, slave, "creating the slave");
        if (slave) {
            PyObject* q = py.PyObject_GetAttrString(slave, "log_queue");
            if (!q) {
                call_check(k, NULL, "the slave has no log_queue");
                py.Py_DecRef(slave);
            } else {
                if (c->log_queue) py.Py_DecRef(c->log_queue);
                if (c->slave) py.Py_DecRef(c->slave);
                c->slave = slave;
                c->log_queue = q;
            }
        }
    }
    if (kwargs) py.Py_DecRef(kwargs);
    if (args) py.Py_DecRef(args);
    if (name) py.Py_DecRef(name);
    if (res) py.Py_DecRef(res);
    return c->slave != NULL;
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
        PyObject* get = intern("get");
        PyObject* fn = py.PyObject_CallMethodObjArgs(globals, get, key, NULL);
        py.Py_DecRef(get);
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
    py.PyTuple_SetItem(args, 2, py.PyBool_FromLong(g_started_here));
    PyObject* cls = py.PyObject_Call(g_boot, args, NULL);
    py.Py_DecRef(args);
    call_check(k, cls, "loading the slave class");
    return cls;
}

/* ------------------------------------------------------------------ FMI: common */
const char* fmi2GetTypesPlatform(void) { return fmi2TypesPlatform; }
const char* fmi2GetVersion(void) { return fmi2Version; }

fmi2Component fmi2Instantiate(fmi2String instanceName, fmi2Type fmuType, fmi2String fmuGUID,
                              fmi2String fmuResourceLocation, const fmi2CallbackFunctions* functions,
                              fmi2Boolean visible, fmi2Boolean loggingOn) {
    fmi2CallbackFunctions cb;
    memset(&cb, 0, sizeof cb);
    if (functions) cb = *functions;
    const char* name = instanceName ? instanceName : "";
    if (!instanceName || !*instanceName) {
        host_log(&cb, name, fmi2Error, "logStatusError", "fmi2Instantiate: the instance name is NULL or empty");
        return NULL;
    }
    if (fmuType != fmi2CoSimulation) {
        host_log(&cb, name, fmi2Error, "logStatusError", "fmi2Instantiate: this FMU supports co-simulation only");
        return NULL;
    }
    char err[MSG_MAX] = "";
    char* resources = uri_to_path(fmuResourceLocation);
    if (!is_dir(resources)) {
        char* near = resources_next_to_library();
        if (!near) {
            snprintf(err, sizeof err, "fmi2Instantiate: the resource location '%s' is not a folder, and there is no "
                     "resources folder next to the binary", fmuResourceLocation ? fmuResourceLocation : "(NULL)");
            host_log(&cb, name, fmi2Error, "logStatusError", err);
            free(resources);
            return NULL;
        }
        free(resources);
        resources = near;
    }
    Instance* c = calloc(1, sizeof *c);
    if (!c) { free(resources); return NULL; }
    c->magic = INSTANCE_MAGIC;
    c->cb = cb;
    c->name = xstrdup(name);
    c->resources = resources;
    c->logging_on = loggingOn ? 1 : 0;
    c->category_mask = ~0ULL;
    c->visible = visible ? 1 : 0;
    c->state = S_INSTANTIATED;
    if (!model_read(&c->model, resources, err, sizeof err)) {
        host_log(&cb, name, fmi2Error, "logStatusError", err);
        goto fail_early;
    }
    if (!fmuGUID || strcmp(fmuGUID, c->model.guid) != 0) {
        snprintf(err, sizeof err, "fmi2Instantiate: GUID '%s' is not this FMU's (%s)", fmuGUID ? fmuGUID : "(NULL)",
                 c->model.guid);
        host_log(&cb, name, fmi2Error, "logStatusError", err);
        goto fail_early;
    }
    if (!python_ready(&c->model, err, sizeof err)) {
        host_log(&cb, name, fmi2Error, "logStatusError", err);
        goto fail_early;
    }
    Call k;
    call_begin(&k, c);
    c->cls = load_class(c, &k);
    if (c->cls) make_slave(c, &k);
    fmi2Status st = call_end(&k);
    if (!c->slave || st >= fmi2Error) {
        if (c->slave || c->cls) {
            PyGILState_STATE g = gil_enter();
            if (c->log_queue) py.Py_DecRef(c->log_queue);
            if (c->slave) py.Py_DecRef(c->slave);
            if (c->cls) py.Py_DecRef(c->cls);
            gil_leave(g);
        }
        goto fail_early;
    }
    pthread_mutex_lock(&g_registry_lock);
    c->next = g_instances;
    g_instances = c;
    pthread_mutex_unlock(&g_registry_lock);
    if (trace_on()) fprintf(stderr, "cdl-fmu: fmi2Instantiate(%s) -> %p (registry %p, resources %s)\n", name, (void*)c,
                            (void*)&g_instances, resources);
    return c;
fail_early:
    model_free(&c->model);
    free(c->name);
    free(c->resources);
    c->magic = 0;
    free(c);
    return NULL;
}

static void free_strings(Instance* c) {
    for (size_t i = 0; i < c->n_strings; i++) free(c->strings[i]);
    free(c->strings);
    c->strings = NULL;
    c->n_strings = 0;
}

/* The slave's optional _free_instance() hook breaks its reference cycles (GIL held; errors ignored). */
static void release_slave(Instance* c) {
    if (!c->slave) return;
    PyObject* hook = py.PyObject_GetAttrString(c->slave, "_free_instance");
    if (!hook) { py.PyErr_Clear(); return; }
    PyObject* args = py.PyTuple_New(0);
    PyObject* r = py.PyObject_Call(hook, args, NULL);
    if (r) py.Py_DecRef(r); else py.PyErr_Clear();
    py.Py_DecRef(args);
    py.Py_DecRef(hook);
}

void fmi2FreeInstance(fmi2Component comp) {
    Instance* c = checked(comp);
    if (trace_on()) fprintf(stderr, "cdl-fmu: fmi2FreeInstance(%p)%s\n", (void*)comp, c ? "" : " unknown instance");
    if (!c) return;
    pthread_mutex_lock(&g_registry_lock);
    for (Instance** p = &g_instances; *p; p = &(*p)->next)
        if (*p == c) { *p = c->next; break; }
    pthread_mutex_unlock(&g_registry_lock);
    PyGILState_STATE g = gil_enter();
    vrcache_clear(c);
    release_slave(c);
    if (c->log_queue) py.Py_DecRef(c->log_queue);
    if (c->slave) py.Py_DecRef(c->slave);
    if (c->cls) py.Py_DecRef(c->cls);
    gil_leave(g);
    free_strings(c);
    model_free(&c->model);
    free(c->name);
    free(c->resources);
    c->magic = 0;
    free(c);
}

fmi2Status fmi2SetDebugLogging(fmi2Component comp, fmi2Boolean loggingOn, size_t nCategories,
                               const fmi2String categories[]) {
    ENTER(comp, "fmi2SetDebugLogging");
    if (nCategories > 0 && !categories) return fail(c, "%s: NULL categories with nCategories = %zu", FN, nCategories);
    unsigned long long mask = 0;
    for (size_t i = 0; i < nCategories; i++) {
        int found = -1;
        for (int j = 0; j < c->model.n_categories && j < 64; j++)
            if (categories[i] && strcmp(categories[i], c->model.categories[j]) == 0) found = j;
        if (found < 0) {
            ilog(c, fmi2Error, "%s: unknown log category '%s'", FN, categories[i] ? categories[i] : "(NULL)");
            return fmi2Error;
        }
        mask |= 1ULL << found;
    }
    c->logging_on = loggingOn ? 1 : 0;
    c->category_mask = nCategories ? mask : ~0ULL;
    return fmi2OK;
}

fmi2Status fmi2SetupExperiment(fmi2Component comp, fmi2Boolean toleranceDefined, fmi2Real tolerance,
                               fmi2Real startTime, fmi2Boolean stopTimeDefined, fmi2Real stopTime) {
    ENTER(comp, "fmi2SetupExperiment");
    if (!in_state(c, FN, M(S_INSTANTIATED))) return fmi2Error;
    if (!isfinite(startTime)) return fail(c, "%s: startTime %g is not finite", FN, startTime);
    if (stopTimeDefined && !(stopTime >= startTime)) return fail(c, "%s: stopTime %g is before startTime %g", FN, stopTime, startTime);
    if (toleranceDefined && !(tolerance > 0)) return fail(c, "%s: tolerance %g is not positive", FN, tolerance);
    Call k;
    call_begin(&k, c);
    PyObject* t = py.PyFloat_FromDouble(startTime);
    PyObject* stop = stopTimeDefined ? py.PyFloat_FromDouble(stopTime) : (py.Py_IncRef(py.None), py.None);
    PyObject* tol = toleranceDefined ? py.PyFloat_FromDouble(tolerance) : (py.Py_IncRef(py.None), py.None);
    PyObject* r = py.PyObject_CallMethodObjArgs(c->slave, s_setup_experiment, t, stop, tol, NULL);
    call_check(&k, r, "setup_experiment");
    if (r) py.Py_DecRef(r);
    py.Py_DecRef(t); py.Py_DecRef(stop); py.Py_DecRef(tol);
    fmi2Status st = call_end(&k);
    if (st >= fmi2Error) { c->state = S_ERROR; return fmi2Error; }
    c->start_time = startTime;
    c->time = startTime;
    c->time_known = 1;
    return st;
}

static fmi2Status simple_call(Instance* c, PyObject* method, const char* where) {
    Call k;
    call_begin(&k, c);
    PyObject* r = py.PyObject_CallMethodObjArgs(c->slave, method, NULL);
    call_check(&k, r, where);
    if (r) py.Py_DecRef(r);
    fmi2Status st = call_end(&k);
    if (st >= fmi2Error) { c->state = S_ERROR; return fmi2Error; }
    return st;
}

fmi2Status fmi2EnterInitializationMode(fmi2Component comp) {
    ENTER(comp, "fmi2EnterInitializationMode");
    if (!in_state(c, FN, M(S_INSTANTIATED))) return fmi2Error;
    fmi2Status st = simple_call(c, s_enter_init, "enter_initialization_mode");
    if (st < fmi2Error) c->state = S_INIT;
    return st;
}

fmi2Status fmi2ExitInitializationMode(fmi2Component comp) {
    ENTER(comp, "fmi2ExitInitializationMode");
    if (!in_state(c, FN, M(S_INIT))) return fmi2Error;
    fmi2Status st = simple_call(c, s_exit_init, "exit_initialization_mode");
    if (st < fmi2Error) c->state = S_STEP_COMPLETE;
    return st;
}

fmi2Status fmi2Terminate(fmi2Component comp) {
    ENTER(comp, "fmi2Terminate");
    if (!in_state(c, FN, M(S_STEP_COMPLETE) | M(S_STEP_FAILED))) return fmi2Error;
    fmi2Status st = simple_call(c, s_terminate, "terminate");
    if (st < fmi2Error) c->state = S_TERMINATED;
    return st;
}

fmi2Status fmi2Reset(fmi2Component comp) {
    ENTER(comp, "fmi2Reset");
    Call k;
    call_begin(&k, c);
    vrcache_clear(c);
    release_slave(c);
    int ok = make_slave(c, &k);
    fmi2Status st = call_end(&k);
    if (!ok || st >= fmi2Error) { c->state = S_ERROR; return fmi2Error; }
    c->state = S_INSTANTIATED;
    c->time_known = 0;
    c->start_time = 0;
    return st;
}

/* ------------------------------------------------------------------ FMI: get and set */
/* Safe values in every output slot, so that a host that ignores an error status never reads garbage. */
static void blank(int type, void* out, size_t nvr) {
    if (!out) return;
    for (size_t i = 0; i < nvr; i++) switch (type) {
        case T_REAL: ((fmi2Real*)out)[i] = 0.0; break;
        case T_INTEGER: ((fmi2Integer*)out)[i] = 0; break;
        case T_BOOLEAN: ((fmi2Boolean*)out)[i] = fmi2False; break;
        default: ((fmi2String*)out)[i] = ""; break;
    }
}

static fmi2Status get_values(Instance* c, const char* fn, int type, PyObject* method, const fmi2ValueReference vr[],
                             size_t nvr, void* out) {
    blank(type, out, nvr);
    if (!in_state(c, fn, GETTABLE)) return fmi2Error;
    if (!check_vrs(c, fn, type, vr, nvr, out, 0)) return fmi2Error;
    if (nvr == 0) return fmi2OK;
    Call k;
    call_begin(&k, c);
    PyObject* list = vr_list(c, vr, nvr);
    PyObject* r = list ? py.PyObject_CallMethodObjArgs(c->slave, method, list, NULL) : NULL;
    call_check(&k, r, fn);
    size_t bad = (size_t)-1;
    char** strings = NULL;
    if (r) {
        Py_ssize_t n = py.PySequence_Size(r);
        if (n != (Py_ssize_t)nvr) {
            if (n < 0) py.PyErr_Clear();
            logbuf_add(&k.log, fmi2Error, "logStatusError", "the slave returned the wrong number of values");
        } else {
            if (type == T_STRING) strings = calloc(nvr, sizeof(char*));
            for (size_t i = 0; i < nvr; i++) {
                PyObject* item = py.PySequence_GetItem(r, (Py_ssize_t)i);
                if (!item) break;
                if (type == T_REAL) {
                    double v = py.PyFloat_AsDouble(item);
                    ((fmi2Real*)out)[i] = v;
                    if (!isfinite(v) && bad == (size_t)-1) bad = i;
                } else if (type == T_STRING) {
                    if (strings) strings[i] = py_text(item);
                } else {
                    long v = type == T_BOOLEAN ? py.PyObject_IsTrue(item) : py.PyLong_AsLong(item);
                    if (type == T_BOOLEAN) ((fmi2Boolean*)out)[i] = v > 0 ? fmi2True : fmi2False;
                    else ((fmi2Integer*)out)[i] = (fmi2Integer)v;
                }
                py.Py_DecRef(item);
                if (py.PyErr_Occurred()) break;
            }
        }
        py.Py_DecRef(r);
    }
    fmi2Status st = call_end(&k);
    if (type == T_STRING && st < fmi2Error && strings) {
        free_strings(c);
        c->strings = strings;
        c->n_strings = nvr;
        for (size_t i = 0; i < nvr; i++) ((fmi2String*)out)[i] = strings[i] ? strings[i] : "";
    } else if (strings) {
        for (size_t i = 0; i < nvr; i++) free(strings[i]);
        free(strings);
    }
    if (st >= fmi2Error) { blank(type, out, nvr); c->state = S_ERROR; return fmi2Error; }
    if (bad != (size_t)-1) {
        ilog(c, fmi2Discard, "%s: '%s' is %g (not finite): an input or parameter is out of range", fn,
             c->model.vars[T_REAL][vr[bad]].name, ((fmi2Real*)out)[bad]);
        return fmi2Discard;
    }
    return st;
}

fmi2Status fmi2GetReal(fmi2Component comp, const fmi2ValueReference vr[], size_t nvr, fmi2Real value[]) {
    ENTER(comp, "fmi2GetReal");
    return get_values(c, FN, T_REAL, s_get_real, vr, nvr, value);
}
fmi2Status fmi2GetInteger(fmi2Component comp, const fmi2ValueReference vr[], size_t nvr, fmi2Integer value[]) {
    ENTER(comp, "fmi2GetInteger");
    return get_values(c, FN, T_INTEGER, s_get_integer, vr, nvr, value);
}
fmi2Status fmi2GetBoolean(fmi2Component comp, const fmi2ValueReference vr[], size_t nvr, fmi2Boolean value[]) {
    ENTER(comp, "fmi2GetBoolean");
    return get_values(c, FN, T_BOOLEAN, s_get_boolean, vr, nvr, value);
}
fmi2Status fmi2GetString(fmi2Component comp, const fmi2ValueReference vr[], size_t nvr, fmi2String value[]) {
    ENTER(comp, "fmi2GetString");
    return get_values(c, FN, T_STRING, s_get_string, vr, nvr, value);
}

static fmi2Status set_values(Instance* c, const char* fn, int type, PyObject* method, const fmi2ValueReference vr[],
                             size_t nvr, const void* in) {
    if (!in_state(c, fn, M(S_INSTANTIATED) | M(S_INIT) | M(S_STEP_COMPLETE))) return fmi2Error;
    if (!check_vrs(c, fn, type, vr, nvr, in, 1)) return fmi2Error;
    if (nvr == 0) return fmi2OK;
    if (type == T_STRING)
        for (size_t i = 0; i < nvr; i++)
            if (!((const fmi2String*)in)[i])
                return fail(c, "%s: NULL string for '%s'", fn, c->model.vars[T_STRING][vr[i]].name);
    Call k;
    call_begin(&k, c);
    PyObject* list = vr_list(c, vr, nvr);
    PyObject* values = py.PyList_New((Py_ssize_t)nvr);
    int built = list && values;
    for (size_t i = 0; built && i < nvr; i++) {
        PyObject* v;
        switch (type) {
            case T_REAL: v = py.PyFloat_FromDouble(((const fmi2Real*)in)[i]); break;
            case T_INTEGER: v = py.PyLong_FromLong(((const fmi2Integer*)in)[i]); break;
            case T_BOOLEAN: v = py.PyBool_FromLong(((const fmi2Boolean*)in)[i] != fmi2False); break;
            default: v = py.PyUnicode_FromString(((const fmi2String*)in)[i]); break; /* raises on bad UTF-8 */
        }
        if (!v) { built = 0; break; }
        py.PyList_SetItem(values, (Py_ssize_t)i, v);
    }
    PyObject* r = built ? py.PyObject_CallMethodObjArgs(c->slave, method, list, values, NULL) : NULL;
    call_check(&k, r, fn);
    if (r) py.Py_DecRef(r);
    if (values) py.Py_DecRef(values);
    fmi2Status st = call_end(&k);
    if (st >= fmi2Error) { c->state = S_ERROR; return fmi2Error; }
    return st;
}

fmi2Status fmi2SetReal(fmi2Component comp, const fmi2ValueReference vr[], size_t nvr, const fmi2Real value[]) {
    ENTER(comp, "fmi2SetReal");
    return set_values(c, FN, T_REAL, s_set_real, vr, nvr, value);
}
fmi2Status fmi2SetInteger(fmi2Component comp, const fmi2ValueReference vr[], size_t nvr, const fmi2Integer value[]) {
    ENTER(comp, "fmi2SetInteger");
    return set_values(c, FN, T_INTEGER, s_set_integer, vr, nvr, value);
}
fmi2Status fmi2SetBoolean(fmi2Component comp, const fmi2ValueReference vr[], size_t nvr, const fmi2Boolean value[]) {
    ENTER(comp, "fmi2SetBoolean");
    return set_values(c, FN, T_BOOLEAN, s_set_boolean, vr, nvr, value);
}
fmi2Status fmi2SetString(fmi2Component comp, const fmi2ValueReference vr[], size_t nvr, const fmi2String value[]) {
    ENTER(comp, "fmi2SetString");
    return set_values(c, FN, T_STRING, s_set_string, vr, nvr, value);
}

/* ------------------------------------------------------------------ FMI: co-simulation */
fmi2Status fmi2DoStep(fmi2Component comp, fmi2Real t, fmi2Real h, fmi2Boolean noSetFMUStatePriorToCurrentPoint) {
    ENTER(comp, "fmi2DoStep");
    (void)noSetFMUStatePriorToCurrentPoint;
    if (!in_state(c, FN, M(S_STEP_COMPLETE))) return fmi2Error;
    if (!isfinite(t)) return fail(c, "%s: currentCommunicationPoint %g is not finite", FN, t);
    if (!(h > 0) || !isfinite(h)) return fail(c, "%s: communicationStepSize %g must be positive and finite", FN, h);
    if (c->time_known) {
        double tol = 1e-3 * h + 64 * DBL_EPSILON * fabs(t);
        if (fabs(t - c->time) > tol)
            return fail(c, "%s: currentCommunicationPoint %.17g is not the end of the previous step, %.17g (time %s)",
                        FN, t, c->time, t < c->time ? "goes backwards" : "skips ahead");
    }
    Call k;
    call_begin(&k, c);
    PyObject* pt = py.PyFloat_FromDouble(t);
    PyObject* ph = py.PyFloat_FromDouble(h);
    PyObject* r = py.PyObject_CallMethodObjArgs(c->slave, s_do_step, pt, ph, NULL);
    call_check(&k, r, "do_step");
    int done = 0;
    if (r) {
        done = py.PyObject_IsTrue(r);
        if (done < 0) { py.PyErr_Clear(); done = 0; }
        py.Py_DecRef(r);
    }
    py.Py_DecRef(pt);
    py.Py_DecRef(ph);
    int raised = !r;
    fmi2Status st = call_end(&k);
    if (raised) { c->state = S_ERROR; return fmi2Error; }
    if (!done) {
        c->state = S_STEP_FAILED;
        return fmi2Discard; /* the slave logged why; it is consistent, a host may roll back */
    }
    if (st >= fmi2Error) { c->state = S_ERROR; return fmi2Error; }
    c->time = t + h;
    c->time_known = 1;
    return st;
}

fmi2Status fmi2CancelStep(fmi2Component comp) {
    ENTER(comp, "fmi2CancelStep");
    return fail(c, "%s: steps are synchronous; there is no step in progress", FN);
}

fmi2Status fmi2SetRealInputDerivatives(fmi2Component comp, const fmi2ValueReference vr[], size_t nvr,
                                       const fmi2Integer order[], const fmi2Real value[]) {
    ENTER(comp, "fmi2SetRealInputDerivatives");
    (void)vr; (void)nvr; (void)order; (void)value;
    return fail(c, "%s: not supported (canInterpolateInputs is false)", FN);
}

fmi2Status fmi2GetRealOutputDerivatives(fmi2Component comp, const fmi2ValueReference vr[], size_t nvr,
                                        const fmi2Integer order[], fmi2Real value[]) {
    ENTER(comp, "fmi2GetRealOutputDerivatives");
    (void)vr; (void)nvr; (void)order; (void)value;
    return fail(c, "%s: not supported (maxOutputDerivativeOrder is 0)", FN);
}

fmi2Status fmi2GetDirectionalDerivative(fmi2Component comp, const fmi2ValueReference vUnknown_ref[], size_t nUnknown,
                                        const fmi2ValueReference vKnown_ref[], size_t nKnown,
                                        const fmi2Real dvKnown[], fmi2Real dvUnknown[]) {
    ENTER(comp, "fmi2GetDirectionalDerivative");
    (void)vUnknown_ref; (void)nUnknown; (void)vKnown_ref; (void)nKnown; (void)dvKnown; (void)dvUnknown;
    return fail(c, "%s: not supported (providesDirectionalDerivative is false)", FN);
}

fmi2Status fmi2GetStatus(fmi2Component comp, const fmi2StatusKind s, fmi2Status* value) {
    ENTER(comp, "fmi2GetStatus");
    if (!value) return fail(c, "%s: NULL value", FN);
    if (s == fmi2DoStepStatus) { *value = c->state == S_STEP_FAILED ? fmi2Discard : fmi2OK; return fmi2OK; }
    ilog(c, fmi2Discard, "%s: status kind %d is not available", FN, (int)s);
    return fmi2Discard;
}

fmi2Status fmi2GetRealStatus(fmi2Component comp, const fmi2StatusKind s, fmi2Real* value) {
    ENTER(comp, "fmi2GetRealStatus");
    if (!value) return fail(c, "%s: NULL value", FN);
    if (s == fmi2LastSuccessfulTime) { *value = c->time_known ? c->time : c->start_time; return fmi2OK; }
    ilog(c, fmi2Discard, "%s: status kind %d is not available", FN, (int)s);
    return fmi2Discard;
}

fmi2Status fmi2GetIntegerStatus(fmi2Component comp, const fmi2StatusKind s, fmi2Integer* value) {
    ENTER(comp, "fmi2GetIntegerStatus");
    (void)value;
    ilog(c, fmi2Discard, "%s: status kind %d is not available", FN, (int)s);
    return fmi2Discard;
}

fmi2Status fmi2GetBooleanStatus(fmi2Component comp, const fmi2StatusKind s, fmi2Boolean* value) {
    ENTER(comp, "fmi2GetBooleanStatus");
    if (!value) return fail(c, "%s: NULL value", FN);
    if (s == fmi2Terminated) { *value = fmi2False; return fmi2OK; }
    ilog(c, fmi2Discard, "%s: status kind %d is not available", FN, (int)s);
    return fmi2Discard;
}

fmi2Status fmi2GetStringStatus(fmi2Component comp, const fmi2StatusKind s, fmi2String* value) {
    ENTER(comp, "fmi2GetStringStatus");
    (void)value;
    ilog(c, fmi2Discard, "%s: status kind %d is not available", FN, (int)s);
    return fmi2Discard;
}

/* ------------------------------------------------------------------ FMI: FMU states */
static void state_release(State* s) { /* GIL held */
    if (s->py_state) py.Py_DecRef(s->py_state);
    s->py_state = NULL;
    free(s->blob);
    s->blob = NULL;
    s->blob_size = 0;
}

static State* state_new(Instance* c) {
    State* s = calloc(1, sizeof *s);
    if (!s) return NULL;
    s->magic = STATE_MAGIC;
    s->guid = xstrdup(c->model.guid);
    pthread_mutex_lock(&g_registry_lock);
    s->next = g_states;
    g_states = s;
    pthread_mutex_unlock(&g_registry_lock);
    return s;
}

static void state_delete(State* s) { /* GIL held */
    pthread_mutex_lock(&g_registry_lock);
    for (State** p = &g_states; *p; p = &(*p)->next)
        if (*p == s) { *p = s->next; break; }
    pthread_mutex_unlock(&g_registry_lock);
    state_release(s);
    free(s->guid);
    s->magic = 0;
    free(s);
}

/* A state of this model (registered and with this GUID), or NULL after logging why. */
static State* own_state(Instance* c, const char* fn, fmi2FMUstate p) {
    State* s = state_checked(p);
    if (!s) { fail(c, "%s: %p is not an FMU state of this FMU (never made, already freed, or another FMU's)", fn, p); return NULL; }
    if (strcmp(s->guid, c->model.guid) != 0) { fail(c, "%s: the FMU state belongs to another FMU (GUID %s)", fn, s->guid); return NULL; }
    return s;
}

fmi2Status fmi2GetFMUstate(fmi2Component comp, fmi2FMUstate* FMUstate) {
    ENTER(comp, "fmi2GetFMUstate");
    if (!FMUstate) return fail(c, "%s: NULL FMUstate pointer", FN);
    if (!in_state(c, FN, STATEFUL)) return fmi2Error;
    State* s = NULL;
    if (*FMUstate) {
        s = own_state(c, FN, *FMUstate); /* a previous state of ours is reused */
        if (!s) return fmi2Error;
    }
    Call k;
    call_begin(&k, c);
    PyObject* r = py.PyObject_CallMethodObjArgs(c->slave, s_get_state, NULL);
    call_check(&k, r, "_get_fmu_state");
    if (r) {
        int fresh = !s;
        if (fresh) s = state_new(c);
        if (!s) { py.Py_DecRef(r); logbuf_add(&k.log, fmi2Error, "logStatusError", "out of memory"); }
        else {
            state_release(s);
            s->py_state = r;
            s->fsm = c->state;
            s->time = c->time;
            s->time_known = c->time_known;
            s->start_time = c->start_time;
            if (fresh) *FMUstate = s;
        }
    }
    fmi2Status st = call_end(&k);
    if (st >= fmi2Error) { c->state = S_ERROR; return fmi2Error; }
    return st;
}

fmi2Status fmi2SetFMUstate(fmi2Component comp, fmi2FMUstate FMUstate) {
    ENTER(comp, "fmi2SetFMUstate");
    if (!in_state(c, FN, STATEFUL)) return fmi2Error;
    State* s = own_state(c, FN, FMUstate);
    if (!s) return fmi2Error;
    if (!s->py_state) return fail(c, "%s: the FMU state is empty", FN);
    Call k;
    call_begin(&k, c);
    PyObject* r = py.PyObject_CallMethodObjArgs(c->slave, s_set_state, s->py_state, NULL);
    call_check(&k, r, "_set_fmu_state");
    if (r) py.Py_DecRef(r);
    fmi2Status st = call_end(&k);
    if (st >= fmi2Error) { c->state = S_ERROR; return fmi2Error; }
    c->state = s->fsm == S_ERROR ? S_STEP_COMPLETE : s->fsm;
    c->time = s->time;
    c->time_known = s->time_known;
    c->start_time = s->start_time;
    return st;
}

fmi2Status fmi2FreeFMUstate(fmi2Component comp, fmi2FMUstate* FMUstate) {
    ENTER(comp, "fmi2FreeFMUstate");
    if (!FMUstate || !*FMUstate) return fmi2OK; /* nothing to free */
    State* s = own_state(c, FN, *FMUstate);
    if (!s) return fmi2Error;
    PyGILState_STATE g = gil_enter();
    state_delete(s);
    gil_leave(g);
    *FMUstate = NULL;
    return fmi2OK;
}

static void put_u32(unsigned char* p, uint32_t v) { memcpy(p, &v, 4); }
static void put_u64(unsigned char* p, uint64_t v) { memcpy(p, &v, 8); }
static uint32_t get_u32(const unsigned char* p) { uint32_t v; memcpy(&v, p, 4); return v; }
static uint64_t get_u64(const unsigned char* p) { uint64_t v; memcpy(&v, p, 8); return v; }

fmi2Status fmi2SerializedFMUstateSize(fmi2Component comp, fmi2FMUstate FMUstate, size_t* size) {
    ENTER(comp, "fmi2SerializedFMUstateSize");
    if (!size) return fail(c, "%s: NULL size", FN);
    if (!in_state(c, FN, STATEFUL)) return fmi2Error;
    State* s = own_state(c, FN, FMUstate);
    if (!s) return fmi2Error;
    if (!s->blob) {
        Call k;
        call_begin(&k, c);
        PyObject* b = py.PyObject_CallMethodObjArgs(c->slave, s_to_bytes, s->py_state, NULL);
        call_check(&k, b, "_fmu_state_to_bytes");
        if (b) {
            char* data = py.PyBytes_AsString(b);
            Py_ssize_t n = data ? py.PyBytes_Size(b) : -1;
            if (!data || n < 0) {
                py.PyErr_Clear();
                logbuf_add(&k.log, fmi2Error, "logStatusError", "_fmu_state_to_bytes did not return bytes");
            } else {
                size_t glen = strlen(s->guid);
                size_t total = 8 + 4 + glen + 4 + 4 + 8 + 8 + 8 + (size_t)n + 8;
                unsigned char* blob = malloc(total);
                if (blob) {
                    unsigned char* p = blob;
                    memcpy(p, BLOB_MAGIC, 8); p += 8;
                    put_u32(p, (uint32_t)glen); p += 4;
                    memcpy(p, s->guid, glen); p += glen;
                    put_u32(p, (uint32_t)s->fsm); p += 4;
                    put_u32(p, (uint32_t)s->time_known); p += 4;
                    memcpy(p, &s->time, 8); p += 8;
                    memcpy(p, &s->start_time, 8); p += 8;
                    put_u64(p, (uint64_t)n); p += 8;
                    memcpy(p, data, (size_t)n); p += n;
                    put_u64(p, fnv1a(blob, (size_t)(p - blob)));
                    s->blob = blob;
                    s->blob_size = total;
                }
            }
            py.Py_DecRef(b);
        }
        fmi2Status st = call_end(&k);
        if (st >= fmi2Error || !s->blob) { c->state = S_ERROR; return fmi2Error; }
    }
    *size = s->blob_size;
    return fmi2OK;
}

fmi2Status fmi2SerializeFMUstate(fmi2Component comp, fmi2FMUstate FMUstate, fmi2Byte serializedState[], size_t size) {
    ENTER(comp, "fmi2SerializeFMUstate");
    if (!serializedState) return fail(c, "%s: NULL buffer", FN);
    State* s = own_state(c, FN, FMUstate);
    if (!s) return fmi2Error;
    if (!s->blob) {
        size_t need;
        fmi2Status st = fmi2SerializedFMUstateSize(comp, FMUstate, &need);
        if (st >= fmi2Error) return st;
    }
    if (size < s->blob_size)
        return fail(c, "%s: the buffer holds %zu bytes; fmi2SerializedFMUstateSize asks for %zu", FN, size, s->blob_size);
    memcpy(serializedState, s->blob, s->blob_size); /* never more than the state: no over-read */
    return fmi2OK;
}

fmi2Status fmi2DeSerializeFMUstate(fmi2Component comp, const fmi2Byte serializedState[], size_t size,
                                   fmi2FMUstate* FMUstate) {
    ENTER(comp, "fmi2DeSerializeFMUstate");
    if (!FMUstate) return fail(c, "%s: NULL FMUstate pointer", FN);
    if (!serializedState && size) return fail(c, "%s: NULL buffer", FN);
    if (!in_state(c, FN, STATEFUL)) return fmi2Error;
    const unsigned char* p = (const unsigned char*)serializedState;
    size_t glen = strlen(c->model.guid);
    size_t head = 8 + 4 + glen + 4 + 4 + 8 + 8 + 8;
    if (size < head + 8 || memcmp(p, BLOB_MAGIC, 8) != 0)
        return fail(c, "%s: %zu bytes are not a serialised state of a cdl-fmu FMU", FN, size);
    if (get_u32(p + 8) != glen || memcmp(p + 12, c->model.guid, glen) != 0)
        return fail(c, "%s: the serialised state belongs to another FMU", FN);
    const unsigned char* q = p + 12 + glen;
    uint32_t fsm = get_u32(q), time_known = get_u32(q + 4);
    double t, t0;
    memcpy(&t, q + 8, 8);
    memcpy(&t0, q + 16, 8);
    uint64_t n = get_u64(q + 24);
    if (n != size - head - 8) return fail(c, "%s: the serialised state is truncated or padded (%zu bytes)", FN, size);
    if (fnv1a(p, size - 8) != get_u64(p + size - 8)) return fail(c, "%s: the serialised state is corrupted (checksum)", FN);
    if (fsm > S_ERROR) return fail(c, "%s: the serialised state is corrupted", FN);
    State* s = NULL;
    if (*FMUstate) {
        s = own_state(c, FN, *FMUstate);
        if (!s) return fmi2Error;
    }
    Call k;
    call_begin(&k, c);
    PyObject* bytes = py.PyBytes_FromStringAndSize((const char*)(p + head), (Py_ssize_t)n);
    PyObject* r = bytes ? py.PyObject_CallMethodObjArgs(c->slave, s_from_bytes, bytes, NULL) : NULL;
    call_check(&k, r, "_fmu_state_from_bytes");
    if (bytes) py.Py_DecRef(bytes);
    if (r) {
        int fresh = !s;
        if (fresh) s = state_new(c);
        if (!s) py.Py_DecRef(r);
        else {
            state_release(s);
            s->py_state = r;
            s->fsm = (FsmState)fsm;
            s->time = t;
            s->time_known = (int)time_known;
            s->start_time = t0;
            if (fresh) *FMUstate = s;
        }
    }
    fmi2Status st = call_end(&k);
    if (st >= fmi2Error) { c->state = S_ERROR; return fmi2Error; }
    return st;
}
