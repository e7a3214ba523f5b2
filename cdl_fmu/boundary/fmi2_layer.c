/*
 * cdl-fmu's FMI 2.0 co-simulation layer: the FMI functions of every FMU of ours, over a backend
 * (backend_python.c: a PythonFMU slave; backend_native.c: equations compiled from C). See layer.h.
 *
 * Every FMI 2.0 rule a host relies on is checked here, before the backend sees a call: the
 * per-instance state machine, value references and their types against the modelDescription
 * (resources/cdlfmu_boundary.txt), causality and variability, NULL pointers, step sizes and time,
 * FMU states (registered, owned by this model, checksummed when serialised). Log messages reach the
 * host as "%s" arguments, never as a format.
 *
 * Statuses: a usage error or a failure of the backend answers fmi2Error and puts the instance in its
 * error state (only getters, fmi2SetFMUstate, fmi2Reset and fmi2FreeInstance then); a step the
 * backend refuses answers fmi2Discard (state "step failed": roll back with a saved state, or
 * terminate). fmi2Fatal is never used: nothing here makes the other instances unusable.
 *
 * Portable C11 for Linux (and other POSIX systems) and Windows (mingw-w64 or MSVC).
 */
#if !defined(_WIN32)
#define _GNU_SOURCE
#else
#define __USE_MINGW_ANSI_STDIO 1 /* C99 printf (%zu, two-digit exponents) with mingw-w64 */
#endif
#include <ctype.h>
#include <errno.h>
#include <float.h>
#include <limits.h>
#include <math.h>
#include <stdarg.h>
#include <stdint.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <sys/stat.h>
#include <sys/types.h>

#if defined(_WIN32)
#define WIN32_LEAN_AND_MEAN
#include <windows.h>
typedef SRWLOCK layer_mutex;
#define LAYER_MUTEX_INIT SRWLOCK_INIT
static void mutex_lock(layer_mutex* m) { AcquireSRWLockExclusive(m); }
static void mutex_unlock(layer_mutex* m) { ReleaseSRWLockExclusive(m); }
#ifndef PATH_MAX
#define PATH_MAX 4096
#endif
#define S_ISDIR_(m) (((m) & _S_IFMT) == _S_IFDIR)
#define S_ISREG_(m) (((m) & _S_IFMT) == _S_IFREG)
#else
#include <dlfcn.h>
#include <pthread.h>
typedef pthread_mutex_t layer_mutex;
#define LAYER_MUTEX_INIT PTHREAD_MUTEX_INITIALIZER
static void mutex_lock(layer_mutex* m) { pthread_mutex_lock(m); }
static void mutex_unlock(layer_mutex* m) { pthread_mutex_unlock(m); }
#define S_ISDIR_(m) S_ISDIR(m)
#define S_ISREG_(m) S_ISREG(m)
#endif

#include "layer.h"

static const char* STATE_NAMES[] = {"instantiated", "initialization mode", "step complete", "step failed",
                                    "terminated", "error", "event mode", "continuous-time mode"};

#define INSTANCE_MAGIC 0x43444c464d55494eULL /* "CDLFMUIN" */
#define STATE_MAGIC 0x43444c464d555354ULL    /* "CDLFMUST" */
static layer_mutex g_registry_lock = LAYER_MUTEX_INIT;

/* A set of live handles (open addressing, linear probing, tombstones): a handle is checked in constant time,
 * with one instance or thousands (a fleet of 256 vehicles has 256 instances of each FMU). */
typedef struct {
    const void** slot;
    size_t cap, used, live; /* used: live entries and tombstones */
} HandleSet;
#define TOMBSTONE ((const void*)1)

static size_t handle_hash(const void* p, size_t cap) {
    uint64_t x = (uint64_t)(uintptr_t)p;
    x ^= x >> 33;
    x *= 0xff51afd7ed558ccdULL;
    x ^= x >> 33;
    return (size_t)(x & (cap - 1));
}

static size_t handle_find(const HandleSet* s, const void* p) { /* its slot, or cap */
    if (!s->cap) return 0;
    for (size_t i = handle_hash(p, s->cap);; i = (i + 1) & (s->cap - 1)) {
        if (s->slot[i] == p) return i;
        if (!s->slot[i]) return s->cap;
    }
}

static int handle_add(HandleSet* s, const void* p) {
    if ((s->used + 1) * 2 > s->cap) { /* rehash without the tombstones, at most a quarter full */
        size_t cap = 64;
        while (cap < 4 * (s->live + 1)) cap *= 2;
        const void** slot = calloc(cap, sizeof *slot);
        if (!slot) return 0;
        for (size_t i = 0; i < s->cap; i++) {
            if (s->slot[i] && s->slot[i] != TOMBSTONE) {
                size_t j = handle_hash(s->slot[i], cap);
                while (slot[j]) j = (j + 1) & (cap - 1);
                slot[j] = s->slot[i];
            }
        }
        free((void*)s->slot);
        s->slot = slot;
        s->cap = cap;
        s->used = s->live;
    }
    size_t i = handle_hash(p, s->cap);
    while (s->slot[i] && s->slot[i] != TOMBSTONE) i = (i + 1) & (s->cap - 1);
    if (!s->slot[i]) s->used++;
    s->slot[i] = p;
    s->live++;
    return 1;
}

static void handle_remove(HandleSet* s, const void* p) {
    size_t i = handle_find(s, p);
    if (i < s->cap) {
        s->slot[i] = TOMBSTONE;
        s->live--;
    }
}

static HandleSet g_instances, g_states;
static layer_mutex g_ready_lock = LAYER_MUTEX_INIT;

typedef struct State {
    uint64_t magic;
    char* guid;
    void* data; /* the backend's */
    FsmState fsm;
    double time;
    int time_known;
    double start_time;
    unsigned char* blob; /* serialised form, made by fmi2SerializedFMUstateSize */
    size_t blob_size;
} State;

/* serialised layout: "CDLFMUS1" | u32 guid length | guid | u32 fsm | u32 time_known | f64 time |
 * f64 start | u64 payload length | payload | u64 FNV-1a of everything before */
static const char BLOB_MAGIC[8] = {'C', 'D', 'L', 'F', 'M', 'U', 'S', '1'};

/* ------------------------------------------------------------------ small helpers */
char* layer_strdup(const char* s) {
    if (!s) return NULL;
    size_t n = strlen(s) + 1;
    char* d = malloc(n);
    if (d) memcpy(d, s, n);
    return d;
}

static int is_dir(const char* p) {
    struct stat st;
    return p && stat(p, &st) == 0 && S_ISDIR_(st.st_mode);
}

static int ascii_ncaseeq(const char* a, const char* b, size_t n) {
    for (size_t i = 0; i < n; i++) {
        if (tolower((unsigned char)a[i]) != tolower((unsigned char)b[i])) return 0;
        if (!a[i]) return 1;
    }
    return 1;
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

const char* layer_status_category(fmi2Status s) {
    switch (s) {
        case fmi2Warning: return "logStatusWarning";
        case fmi2Discard: return "logStatusDiscard";
        case fmi2Error: return "logStatusError";
        case fmi2Fatal: return "logStatusFatal";
        default: return "logAll";
    }
}

static int category_enabled(Instance* c, const char* category) {
    if (!c->model.n_categories || c->category_mask == ~0ULL) return 1;
    for (int i = 0; i < c->model.n_categories && i < 64; i++)
        if (strcmp(c->model.categories[i], category) == 0) return (int)((c->category_mask >> i) & 1ULL);
    return 1;
}

void layer_log(Instance* c, fmi2Status status, const char* category, const char* text) {
    if (!category) category = layer_status_category(status);
    if (status != fmi2OK || (c->logging_on && category_enabled(c, category)))
        host_log(&c->cb, c->name, status, category, text);
}

void layer_logf(Instance* c, fmi2Status status, const char* fmt, ...) {
    if (status == fmi2OK && !c->logging_on) return;
    char buf[MSG_MAX];
    va_list ap;
    va_start(ap, fmt);
    vsnprintf(buf, sizeof buf, fmt, ap);
    va_end(ap);
    host_log(&c->cb, c->name, status, layer_status_category(status), buf);
}

/* A usage error or failure: log it, enter the error state, answer fmi2Error. */
static fmi2Status fail(Instance* c, const char* fmt, ...)
#if defined(__GNUC__)
    __attribute__((format(printf, 2, 3)))
#endif
    ;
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

/* file:///a, file:/a, file://localhost/a, percent-encoded (RFC 3986), or a plain path; on Windows also
 * file:///C:/a and backslashes (file:///C:\a, C:\a). */
static char* uri_to_path(const char* uri) {
    if (!uri || !*uri) return NULL;
    const char* p = uri;
    if (ascii_ncaseeq(p, "file:", 5)) {
        p += 5;
        if (strncmp(p, "//", 2) == 0) {
            p += 2;
            if (ascii_ncaseeq(p, "localhost", 9)) p += 9;
            else if (*p != '/') return NULL; /* a remote host */
        }
        if (*p != '/') return NULL;
#if defined(_WIN32)
        if (isalpha((unsigned char)p[1]) && (p[2] == ':' || p[2] == '|')) p++; /* /C:/a -> C:/a */
#endif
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
#if defined(_WIN32)
    if (k >= 2 && out[1] == '|') out[1] = ':';
    for (size_t i = 0; i < k; i++)
        if (out[i] == '\\') out[i] = '/';
#endif
    while (k > 1 && out[k - 1] == '/') k--;
    out[k] = 0;
    return out;
}

/* <fmu>/resources, found from this library's own path <fmu>/binaries/<platform>/<model>.so|.dll */
static char* resources_next_to_library(void) {
    char* real = NULL;
#if defined(_WIN32)
    HMODULE h = NULL;
    if (!GetModuleHandleExA(GET_MODULE_HANDLE_EX_FLAG_FROM_ADDRESS | GET_MODULE_HANDLE_EX_FLAG_UNCHANGED_REFCOUNT,
                            (LPCSTR)(void*)&uri_to_path, &h))
        return NULL;
    char buf[PATH_MAX];
    DWORD n = GetModuleFileNameA(h, buf, sizeof buf);
    if (n == 0 || n >= sizeof buf) return NULL;
    real = _fullpath(NULL, buf, PATH_MAX);
    if (!real) return NULL;
    for (char* q = real; *q; q++)
        if (*q == '\\') *q = '/';
#else
    Dl_info info;
    if (!dladdr((void*)&uri_to_path, &info) || !info.dli_fname) return NULL;
    real = realpath(info.dli_fname, NULL);
    if (!real) return NULL;
#endif
    for (int up = 0; up < 3; up++) {
        char* slash = strrchr(real, '/');
        if (!slash) { free(real); return NULL; }
        *slash = 0;
    }
    size_t n2 = strlen(real) + sizeof "/resources";
    char* res = malloc(n2);
    if (res) snprintf(res, n2, "%s/resources", real);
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
    free(m->guid); free(m->model); free(m->backend); free(m->python_executable); free(m->python_library);
    free(m->python_home); free(m->python_version);
    for (int i = 0; i < m->n_categories; i++) free(m->categories[i]);
    free(m->categories);
    for (int t = 0; t < N_TYPES; t++) {
        if (m->vars[t])
            for (unsigned k = 0; k < m->nvr[t]; k++) { free(m->vars[t][k].name); free(m->vars[t][k].start); }
        free(m->vars[t]);
    }
    memset(m, 0, sizeof *m);
}

/* Splits a line at tabs into at most nmax fields (the last field keeps any further text). */
static int split_tabs(char* line, char** fields, int nmax) {
    int nf = 0;
    char* p = line;
    while (nf < nmax) {
        fields[nf++] = p;
        if (nf == nmax) break;
        char* tab = strchr(p, '\t');
        if (!tab) break;
        *tab = 0;
        p = tab + 1;
    }
    return nf;
}

/* Lines "key<TAB>value"; variables
 * "var<TAB>type<TAB>vr<TAB>causality<TAB>variability<TAB>has_start<TAB>start<TAB>name" (start "-": none). */
static int model_read(Model* m, const char* resources, char* err, size_t errn) {
    static const char* const TYPES[] = {"Real", "Integer", "Boolean", "String"};
    static const char* const CAUS[] = {"parameter", "calculatedParameter", "input", "output", "local", "independent"};
    static const char* const VARI[] = {"constant", "fixed", "tunable", "discrete", "continuous"};
    char path[PATH_MAX];
    snprintf(path, sizeof path, "%s/%s", resources, CONFIG_FILE);
    FILE* f = fopen(path, "rb");
    if (!f) { snprintf(err, errn, "cannot read %s: %s", path, strerror(errno)); return 0; }
    memset(m, 0, sizeof *m);
    enum { LINE_MAX_ = 65536 };
    char* line = malloc(LINE_MAX_);
    if (!line) { fclose(f); snprintf(err, errn, "out of memory"); return 0; }
    int ok = 1;
    /* first pass sizes the tables, second fills them */
    for (int pass = 0; pass < 2 && ok; pass++) {
        rewind(f);
        while (fgets(line, LINE_MAX_, f)) {
            line[strcspn(line, "\r\n")] = 0;
            char* fields[8];
            int nf = split_tabs(line, fields, 8);
            if (nf < 2) continue;
            if (strcmp(fields[0], "var") == 0) {
                if (nf < 8) { ok = 0; snprintf(err, errn, "%s: malformed variable line", path); break; }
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
                    free(v->start);
                    v->name = layer_strdup(fields[7]);
                    v->start = v->has_start ? layer_strdup(fields[6]) : NULL;
                }
            } else if (pass == 1) {
                char** dst = NULL;
                if (strcmp(fields[0], "guid") == 0) dst = &m->guid;
                else if (strcmp(fields[0], "model") == 0) dst = &m->model;
                else if (strcmp(fields[0], "backend") == 0) dst = &m->backend;
                else if (strcmp(fields[0], "python_executable") == 0) dst = &m->python_executable;
                else if (strcmp(fields[0], "python_library") == 0) dst = &m->python_library;
                else if (strcmp(fields[0], "python_home") == 0) dst = &m->python_home;
                else if (strcmp(fields[0], "python_version") == 0) dst = &m->python_version;
                else if (strcmp(fields[0], "interface") == 0 && strcmp(fields[1], "me") == 0) m->me = 1;
                else if (strcmp(fields[0], "category") == 0 && m->n_categories < 64) {
                    char** cats = realloc(m->categories, sizeof(char*) * (m->n_categories + 1));
                    if (cats) { m->categories = cats; m->categories[m->n_categories++] = layer_strdup(fields[1]); }
                }
                if (dst) { free(*dst); *dst = layer_strdup(fields[1]); }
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
    free(line);
    if (ok && !m->guid) { ok = 0; snprintf(err, errn, "%s has no guid", path); }
    if (!ok) model_free(m);
    return ok;
}

/* ------------------------------------------------------------------ registry */
static Instance* checked(fmi2Component comp) {
    if (!comp) return NULL;
    mutex_lock(&g_registry_lock);
    Instance* found = handle_find(&g_instances, comp) < g_instances.cap ? (Instance*)comp : NULL;
    mutex_unlock(&g_registry_lock);
    return (found && found->magic == INSTANCE_MAGIC) ? found : NULL;
}

static State* state_checked(fmi2FMUstate s) {
    if (!s) return NULL;
    mutex_lock(&g_registry_lock);
    State* found = handle_find(&g_states, s) < g_states.cap ? (State*)s : NULL;
    mutex_unlock(&g_registry_lock);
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
    for (int s = 0; s <= S_CONT; s++)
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
#define GETTABLE (M(S_INSTANTIATED) | M(S_INIT) | M(S_STEP_COMPLETE) | M(S_STEP_FAILED) | M(S_TERMINATED) | M(S_ERROR) | \
                  M(S_EVENT) | M(S_CONT))
#define STATEFUL GETTABLE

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
            case S_STEP_COMPLETE:
            case S_EVENT: ok = v->causality == C_INPUT ||
                               (v->causality == C_PARAMETER && v->variability == V_TUNABLE); break;
            case S_CONT: ok = v->causality == C_INPUT && v->variability == V_CONTINUOUS; break;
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

/* An instance of the interface a call belongs to (logged as a usage error otherwise). */
#define ME_ONLY()                                                                                                 \
    if (!c->me) return fail(c, "%s: this instance was instantiated for co-simulation (model-exchange calls are " \
                            "not allowed)", FN)
#define CS_ONLY()                                                                                                 \
    if (c->me) return fail(c, "%s: this instance was instantiated for model exchange (co-simulation calls are "  \
                           "not allowed)", FN)

/* ------------------------------------------------------------------ FMI: common */
const char* fmi2GetTypesPlatform(void) { return fmi2TypesPlatform; }
const char* fmi2GetVersion(void) { return fmi2Version; }

static void instance_free(Instance* c) {
    model_free(&c->model);
    free(c->name);
    free(c->resources);
    c->magic = 0;
    free(c);
}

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
    if (fmuType != fmi2CoSimulation && fmuType != fmi2ModelExchange) {
        host_log(&cb, name, fmi2Error, "logStatusError", "fmi2Instantiate: fmuType is neither fmi2ModelExchange nor "
                 "fmi2CoSimulation");
        return NULL;
    }
    char err[MSG_MAX] = "";
    char* resources = uri_to_path(fmuResourceLocation);
    if (!is_dir(resources)) {
        char* beside = resources_next_to_library();
        if (!beside) {
            snprintf(err, sizeof err, "fmi2Instantiate: the resource location '%s' is not a folder, and there is no "
                     "resources folder next to the binary", fmuResourceLocation ? fmuResourceLocation : "(NULL)");
            host_log(&cb, name, fmi2Error, "logStatusError", err);
            free(resources);
            return NULL;
        }
        free(resources);
        resources = beside;
    }
    Instance* c = calloc(1, sizeof *c);
    if (!c) { free(resources); return NULL; }
    c->magic = INSTANCE_MAGIC;
    c->cb = cb;
    c->name = layer_strdup(name);
    c->resources = resources;
    c->logging_on = loggingOn ? 1 : 0;
    c->category_mask = ~0ULL;
    c->visible = visible ? 1 : 0;
    c->state = S_INSTANTIATED;
    if (!model_read(&c->model, resources, err, sizeof err)) {
        host_log(&cb, name, fmi2Error, "logStatusError", err);
        instance_free(c);
        return NULL;
    }
    if (!fmuGUID || strcmp(fmuGUID, c->model.guid) != 0) {
        snprintf(err, sizeof err, "fmi2Instantiate: GUID '%s' is not this FMU's (%s)", fmuGUID ? fmuGUID : "(NULL)",
                 c->model.guid);
        host_log(&cb, name, fmi2Error, "logStatusError", err);
        instance_free(c);
        return NULL;
    }
    if (fmuType == fmi2ModelExchange && !c->model.me) {
        host_log(&cb, name, fmi2Error, "logStatusError", "fmi2Instantiate: this FMU supports co-simulation only (its "
                 "modelDescription declares no ModelExchange)");
        instance_free(c);
        return NULL;
    }
    c->me = fmuType == fmi2ModelExchange;
    mutex_lock(&g_ready_lock);
    int ready = backend_ready(&c->model, err, sizeof err);
    mutex_unlock(&g_ready_lock);
    if (!ready) {
        host_log(&cb, name, fmi2Error, "logStatusError", err);
        instance_free(c);
        return NULL;
    }
    if (backend_create(c) >= fmi2Error || !c->slave) {
        backend_destroy(c);
        instance_free(c);
        return NULL;
    }
    mutex_lock(&g_registry_lock);
    int added = handle_add(&g_instances, c);
    mutex_unlock(&g_registry_lock);
    if (!added) {
        backend_destroy(c);
        instance_free(c);
        return NULL;
    }
    if (trace_on()) fprintf(stderr, "cdl-fmu: fmi2Instantiate(%s) -> %p (registry %p, resources %s)\n", name, (void*)c,
                            (void*)&g_instances, resources);
    return c;
}

static void free_strings(Instance* c) {
    for (size_t i = 0; i < c->n_strings; i++) free(c->strings[i]);
    free(c->strings);
    c->strings = NULL;
    c->n_strings = 0;
}

void fmi2FreeInstance(fmi2Component comp) {
    Instance* c = checked(comp);
    if (trace_on()) fprintf(stderr, "cdl-fmu: fmi2FreeInstance(%p)%s\n", (void*)comp, c ? "" : " unknown instance");
    if (!c) return;
    mutex_lock(&g_registry_lock);
    handle_remove(&g_instances, c);
    mutex_unlock(&g_registry_lock);
    backend_destroy(c);
    free_strings(c);
    instance_free(c);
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
            layer_logf(c, fmi2Error, "%s: unknown log category '%s'", FN, categories[i] ? categories[i] : "(NULL)");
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
    fmi2Status st = backend_setup_experiment(c, toleranceDefined != fmi2False, tolerance, startTime,
                                             stopTimeDefined != fmi2False, stopTime);
    if (st >= fmi2Error) { c->state = S_ERROR; return fmi2Error; }
    c->start_time = startTime;
    c->time = startTime;
    c->time_known = 1;
    return st;
}

static fmi2Status lifecycle(Instance* c, fmi2Status st) {
    if (st >= fmi2Error) { c->state = S_ERROR; return fmi2Error; }
    return st;
}

fmi2Status fmi2EnterInitializationMode(fmi2Component comp) {
    ENTER(comp, "fmi2EnterInitializationMode");
    if (!in_state(c, FN, M(S_INSTANTIATED))) return fmi2Error;
    fmi2Status st = lifecycle(c, backend_enter_init(c));
    if (st < fmi2Error) c->state = S_INIT;
    return st;
}

fmi2Status fmi2ExitInitializationMode(fmi2Component comp) {
    ENTER(comp, "fmi2ExitInitializationMode");
    if (!in_state(c, FN, M(S_INIT))) return fmi2Error;
    fmi2Status st = lifecycle(c, backend_exit_init(c));
    if (st < fmi2Error) c->state = c->me ? S_EVENT : S_STEP_COMPLETE; /* model exchange: in event mode (FMI 2.0, 3.2.3) */
    return st;
}

fmi2Status fmi2Terminate(fmi2Component comp) {
    ENTER(comp, "fmi2Terminate");
    if (!in_state(c, FN, M(S_STEP_COMPLETE) | M(S_STEP_FAILED) | M(S_EVENT) | M(S_CONT))) return fmi2Error;
    fmi2Status st = lifecycle(c, backend_terminate(c));
    if (st < fmi2Error) c->state = S_TERMINATED;
    return st;
}

fmi2Status fmi2Reset(fmi2Component comp) {
    ENTER(comp, "fmi2Reset");
    fmi2Status st = backend_reset(c);
    if (st >= fmi2Error || !c->slave) { c->state = S_ERROR; return fmi2Error; }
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

static fmi2Status get_values(Instance* c, const char* fn, int type, const fmi2ValueReference vr[], size_t nvr,
                             void* out) {
    blank(type, out, nvr);
    if (!in_state(c, fn, GETTABLE)) return fmi2Error;
    if (!check_vrs(c, fn, type, vr, nvr, out, 0)) return fmi2Error;
    if (nvr == 0) return fmi2OK;
    char** strings = NULL;
    fmi2Status st = backend_get(c, fn, type, vr, nvr, out, type == T_STRING ? &strings : NULL);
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
    if (type == T_REAL)
        for (size_t i = 0; i < nvr; i++)
            if (!isfinite(((fmi2Real*)out)[i])) {
                layer_logf(c, fmi2Discard, "%s: '%s' is %g (not finite): an input or parameter is out of range", fn,
                           c->model.vars[T_REAL][vr[i]].name, ((fmi2Real*)out)[i]);
                return fmi2Discard;
            }
    return st;
}

fmi2Status fmi2GetReal(fmi2Component comp, const fmi2ValueReference vr[], size_t nvr, fmi2Real value[]) {
    ENTER(comp, "fmi2GetReal");
    return get_values(c, FN, T_REAL, vr, nvr, value);
}
fmi2Status fmi2GetInteger(fmi2Component comp, const fmi2ValueReference vr[], size_t nvr, fmi2Integer value[]) {
    ENTER(comp, "fmi2GetInteger");
    return get_values(c, FN, T_INTEGER, vr, nvr, value);
}
fmi2Status fmi2GetBoolean(fmi2Component comp, const fmi2ValueReference vr[], size_t nvr, fmi2Boolean value[]) {
    ENTER(comp, "fmi2GetBoolean");
    return get_values(c, FN, T_BOOLEAN, vr, nvr, value);
}
fmi2Status fmi2GetString(fmi2Component comp, const fmi2ValueReference vr[], size_t nvr, fmi2String value[]) {
    ENTER(comp, "fmi2GetString");
    return get_values(c, FN, T_STRING, vr, nvr, value);
}

static fmi2Status set_values(Instance* c, const char* fn, int type, const fmi2ValueReference vr[], size_t nvr,
                             const void* in) {
    if (!in_state(c, fn, M(S_INSTANTIATED) | M(S_INIT) | M(S_STEP_COMPLETE) | M(S_EVENT) | M(S_CONT))) return fmi2Error;
    if (!check_vrs(c, fn, type, vr, nvr, in, 1)) return fmi2Error;
    if (nvr == 0) return fmi2OK;
    if (type == T_STRING)
        for (size_t i = 0; i < nvr; i++)
            if (!((const fmi2String*)in)[i])
                return fail(c, "%s: NULL string for '%s'", fn, c->model.vars[T_STRING][vr[i]].name);
    fmi2Status st = backend_set(c, fn, type, vr, nvr, in);
    if (st >= fmi2Error) { c->state = S_ERROR; return fmi2Error; }
    return st;
}

fmi2Status fmi2SetReal(fmi2Component comp, const fmi2ValueReference vr[], size_t nvr, const fmi2Real value[]) {
    ENTER(comp, "fmi2SetReal");
    return set_values(c, FN, T_REAL, vr, nvr, value);
}
fmi2Status fmi2SetInteger(fmi2Component comp, const fmi2ValueReference vr[], size_t nvr, const fmi2Integer value[]) {
    ENTER(comp, "fmi2SetInteger");
    return set_values(c, FN, T_INTEGER, vr, nvr, value);
}
fmi2Status fmi2SetBoolean(fmi2Component comp, const fmi2ValueReference vr[], size_t nvr, const fmi2Boolean value[]) {
    ENTER(comp, "fmi2SetBoolean");
    return set_values(c, FN, T_BOOLEAN, vr, nvr, value);
}
fmi2Status fmi2SetString(fmi2Component comp, const fmi2ValueReference vr[], size_t nvr, const fmi2String value[]) {
    ENTER(comp, "fmi2SetString");
    return set_values(c, FN, T_STRING, vr, nvr, value);
}

/* ------------------------------------------------------------------ FMI: co-simulation */
fmi2Status fmi2DoStep(fmi2Component comp, fmi2Real t, fmi2Real h, fmi2Boolean noSetFMUStatePriorToCurrentPoint) {
    ENTER(comp, "fmi2DoStep");
    (void)noSetFMUStatePriorToCurrentPoint;
    CS_ONLY();
    if (!in_state(c, FN, M(S_STEP_COMPLETE))) return fmi2Error;
    if (!isfinite(t)) return fail(c, "%s: currentCommunicationPoint %g is not finite", FN, t);
    if (!(h > 0) || !isfinite(h)) return fail(c, "%s: communicationStepSize %g must be positive and finite", FN, h);
    if (c->time_known) {
        double tol = 1e-3 * h + 64 * DBL_EPSILON * fabs(t);
        if (fabs(t - c->time) > tol)
            return fail(c, "%s: currentCommunicationPoint %.17g is not the end of the previous step, %.17g (time %s)",
                        FN, t, c->time, t < c->time ? "goes backwards" : "skips ahead");
    }
    int completed = 0;
    fmi2Status st = backend_do_step(c, t, h, &completed);
    if (completed < 0) { c->state = S_ERROR; return fmi2Error; } /* the backend failed, not the step */
    if (!completed) {
        c->state = S_STEP_FAILED;
        return fmi2Discard; /* the backend logged why; it is consistent, a host may roll back */
    }
    if (st >= fmi2Error) { c->state = S_ERROR; return fmi2Error; }
    c->time = t + h;
    c->time_known = 1;
    return st;
}

fmi2Status fmi2CancelStep(fmi2Component comp) {
    ENTER(comp, "fmi2CancelStep");
    CS_ONLY();
    return fail(c, "%s: steps are synchronous; there is no step in progress", FN);
}

fmi2Status fmi2SetRealInputDerivatives(fmi2Component comp, const fmi2ValueReference vr[], size_t nvr,
                                       const fmi2Integer order[], const fmi2Real value[]) {
    ENTER(comp, "fmi2SetRealInputDerivatives");
    CS_ONLY();
    (void)vr; (void)nvr; (void)order; (void)value;
    return fail(c, "%s: not supported (canInterpolateInputs is false)", FN);
}

fmi2Status fmi2GetRealOutputDerivatives(fmi2Component comp, const fmi2ValueReference vr[], size_t nvr,
                                        const fmi2Integer order[], fmi2Real value[]) {
    ENTER(comp, "fmi2GetRealOutputDerivatives");
    CS_ONLY();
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
    CS_ONLY();
    if (!value) return fail(c, "%s: NULL value", FN);
    if (s == fmi2DoStepStatus) { *value = c->state == S_STEP_FAILED ? fmi2Discard : fmi2OK; return fmi2OK; }
    layer_logf(c, fmi2Discard, "%s: status kind %d is not available", FN, (int)s);
    return fmi2Discard;
}

fmi2Status fmi2GetRealStatus(fmi2Component comp, const fmi2StatusKind s, fmi2Real* value) {
    ENTER(comp, "fmi2GetRealStatus");
    CS_ONLY();
    if (!value) return fail(c, "%s: NULL value", FN);
    if (s == fmi2LastSuccessfulTime) { *value = c->time_known ? c->time : c->start_time; return fmi2OK; }
    layer_logf(c, fmi2Discard, "%s: status kind %d is not available", FN, (int)s);
    return fmi2Discard;
}

fmi2Status fmi2GetIntegerStatus(fmi2Component comp, const fmi2StatusKind s, fmi2Integer* value) {
    ENTER(comp, "fmi2GetIntegerStatus");
    CS_ONLY();
    (void)value;
    layer_logf(c, fmi2Discard, "%s: status kind %d is not available", FN, (int)s);
    return fmi2Discard;
}

fmi2Status fmi2GetBooleanStatus(fmi2Component comp, const fmi2StatusKind s, fmi2Boolean* value) {
    ENTER(comp, "fmi2GetBooleanStatus");
    CS_ONLY();
    if (!value) return fail(c, "%s: NULL value", FN);
    if (s == fmi2Terminated) { *value = fmi2False; return fmi2OK; }
    layer_logf(c, fmi2Discard, "%s: status kind %d is not available", FN, (int)s);
    return fmi2Discard;
}

fmi2Status fmi2GetStringStatus(fmi2Component comp, const fmi2StatusKind s, fmi2String* value) {
    ENTER(comp, "fmi2GetStringStatus");
    CS_ONLY();
    (void)value;
    layer_logf(c, fmi2Discard, "%s: status kind %d is not available", FN, (int)s);
    return fmi2Discard;
}

/* ------------------------------------------------------------------ FMI: model exchange */
/* a vector argument of n values: n must be the model's, the pointer non-NULL when n > 0 */
static int check_vector(Instance* c, const char* fn, const char* what, const void* p, size_t n, size_t expected) {
    if (n != expected) {
        fail(c, "%s: %s = %zu, but this FMU has %zu", fn, what, n, expected);
        return 0;
    }
    if (n && !p) {
        fail(c, "%s: NULL array with %s = %zu", fn, what, n);
        return 0;
    }
    return 1;
}

static fmi2Status me_status(Instance* c, fmi2Status st) {
    if (st >= fmi2Error) { c->state = S_ERROR; return fmi2Error; }
    return st;
}

fmi2Status fmi2EnterEventMode(fmi2Component comp) {
    ENTER(comp, "fmi2EnterEventMode");
    ME_ONLY();
    if (!in_state(c, FN, M(S_EVENT) | M(S_CONT))) return fmi2Error;
    c->state = S_EVENT;
    return fmi2OK;
}

fmi2Status fmi2NewDiscreteStates(fmi2Component comp, fmi2EventInfo* eventInfo) {
    ENTER(comp, "fmi2NewDiscreteStates");
    ME_ONLY();
    if (!in_state(c, FN, M(S_EVENT))) return fmi2Error;
    if (!eventInfo) return fail(c, "%s: NULL eventInfo", FN);
    double next = INFINITY;
    fmi2Status st = me_status(c, backend_event(c, &next));
    eventInfo->newDiscreteStatesNeeded = fmi2False;
    eventInfo->terminateSimulation = fmi2False;
    eventInfo->nominalsOfContinuousStatesChanged = fmi2False;
    eventInfo->valuesOfContinuousStatesChanged = fmi2False;
    eventInfo->nextEventTimeDefined = st < fmi2Error && isfinite(next) ? fmi2True : fmi2False;
    eventInfo->nextEventTime = eventInfo->nextEventTimeDefined ? next : 0.0;
    return st;
}

fmi2Status fmi2EnterContinuousTimeMode(fmi2Component comp) {
    ENTER(comp, "fmi2EnterContinuousTimeMode");
    ME_ONLY();
    if (!in_state(c, FN, M(S_EVENT))) return fmi2Error;
    c->state = S_CONT;
    return fmi2OK;
}

fmi2Status fmi2CompletedIntegratorStep(fmi2Component comp, fmi2Boolean noSetFMUStatePriorToCurrentPoint,
                                       fmi2Boolean* enterEventMode, fmi2Boolean* terminateSimulation) {
    ENTER(comp, "fmi2CompletedIntegratorStep");
    (void)noSetFMUStatePriorToCurrentPoint;
    ME_ONLY();
    if (!in_state(c, FN, M(S_CONT))) return fmi2Error;
    if (!enterEventMode || !terminateSimulation)
        return fail(c, "%s: NULL %s", FN, enterEventMode ? "terminateSimulation" : "enterEventMode");
    int enter = 0;
    fmi2Status st = me_status(c, backend_completed_step(c, &enter));
    *enterEventMode = enter && st < fmi2Error ? fmi2True : fmi2False;
    *terminateSimulation = fmi2False;
    return st;
}

fmi2Status fmi2SetTime(fmi2Component comp, fmi2Real time) {
    ENTER(comp, "fmi2SetTime");
    ME_ONLY();
    if (!in_state(c, FN, M(S_EVENT) | M(S_CONT))) return fmi2Error;
    if (!isfinite(time)) return fail(c, "%s: time %g is not finite", FN, time);
    fmi2Status st = me_status(c, backend_set_time(c, time));
    if (st < fmi2Error) {
        c->time = time;
        c->time_known = 1;
    }
    return st;
}

fmi2Status fmi2SetContinuousStates(fmi2Component comp, const fmi2Real x[], size_t nx) {
    ENTER(comp, "fmi2SetContinuousStates");
    ME_ONLY();
    if (!in_state(c, FN, M(S_CONT))) return fmi2Error;
    if (!check_vector(c, FN, "nx", x, nx, backend_nx(c))) return fmi2Error;
    return nx ? me_status(c, backend_set_states(c, x)) : fmi2OK;
}

fmi2Status fmi2GetDerivatives(fmi2Component comp, fmi2Real derivatives[], size_t nx) {
    ENTER(comp, "fmi2GetDerivatives");
    ME_ONLY();
    if (!in_state(c, FN, M(S_EVENT) | M(S_CONT) | M(S_TERMINATED))) return fmi2Error;
    if (!check_vector(c, FN, "nx", derivatives, nx, backend_nx(c))) return fmi2Error;
    return nx ? me_status(c, backend_derivatives(c, derivatives)) : fmi2OK;
}

fmi2Status fmi2GetEventIndicators(fmi2Component comp, fmi2Real eventIndicators[], size_t ni) {
    ENTER(comp, "fmi2GetEventIndicators");
    ME_ONLY();
    if (!in_state(c, FN, M(S_INIT) | M(S_EVENT) | M(S_CONT) | M(S_TERMINATED))) return fmi2Error;
    /* numberOfEventIndicators="0": the samples and the W_bar window are time events, nothing crosses zero */
    if (!check_vector(c, FN, "ni", eventIndicators, ni, 0)) return fmi2Error;
    return fmi2OK;
}

fmi2Status fmi2GetContinuousStates(fmi2Component comp, fmi2Real x[], size_t nx) {
    ENTER(comp, "fmi2GetContinuousStates");
    ME_ONLY();
    if (!in_state(c, FN, M(S_EVENT) | M(S_CONT) | M(S_TERMINATED))) return fmi2Error;
    if (!check_vector(c, FN, "nx", x, nx, backend_nx(c))) return fmi2Error;
    return nx ? me_status(c, backend_get_states(c, x)) : fmi2OK;
}

fmi2Status fmi2GetNominalsOfContinuousStates(fmi2Component comp, fmi2Real x_nominal[], size_t nx) {
    ENTER(comp, "fmi2GetNominalsOfContinuousStates");
    ME_ONLY();
    if (!in_state(c, FN, M(S_INSTANTIATED) | M(S_INIT) | M(S_EVENT) | M(S_CONT) | M(S_TERMINATED))) return fmi2Error;
    if (!check_vector(c, FN, "nx", x_nominal, nx, backend_nx(c))) return fmi2Error;
    return nx ? me_status(c, backend_nominals(c, x_nominal)) : fmi2OK;
}

/* ------------------------------------------------------------------ FMI: FMU states */
static void state_release(State* s) {
    if (s->data) backend_state_free(s->data);
    s->data = NULL;
    free(s->blob);
    s->blob = NULL;
    s->blob_size = 0;
}

static State* state_new(Instance* c) {
    State* s = calloc(1, sizeof *s);
    if (!s) return NULL;
    s->magic = STATE_MAGIC;
    s->guid = layer_strdup(c->model.guid);
    mutex_lock(&g_registry_lock);
    int added = handle_add(&g_states, s);
    mutex_unlock(&g_registry_lock);
    if (!added) {
        free(s->guid);
        free(s);
        return NULL;
    }
    return s;
}

static void state_delete(State* s) {
    mutex_lock(&g_registry_lock);
    handle_remove(&g_states, s);
    mutex_unlock(&g_registry_lock);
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

/* Put the backend's state data into s (a fresh state when s is NULL; *FMUstate then points to it). */
static fmi2Status state_store(Instance* c, State* s, void* data, FsmState fsm, double t, int known, double t0,
                              fmi2FMUstate* FMUstate) {
    int fresh = !s;
    if (fresh) s = state_new(c);
    if (!s) {
        backend_state_free(data);
        layer_log(c, fmi2Error, "logStatusError", "out of memory");
        return fmi2Error;
    }
    state_release(s);
    s->data = data;
    s->fsm = fsm;
    s->time = t;
    s->time_known = known;
    s->start_time = t0;
    if (fresh) *FMUstate = s;
    return fmi2OK;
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
    fmi2Status st = fmi2OK;
    void* data = backend_state_get(c, &st);
    if (data && st < fmi2Error)
        st = state_store(c, s, data, c->state, c->time, c->time_known, c->start_time, FMUstate);
    else if (data)
        backend_state_free(data);
    if (st >= fmi2Error || !data) { c->state = S_ERROR; return fmi2Error; }
    return st;
}

/* The state machine's state after a restore: a state saved in error restores the instance as usable (that is
 * what a roll-back is for); a state saved by an instance of the other interface maps to its counterpart. */
static FsmState restored_state(const Instance* c, FsmState saved) {
    if (saved == S_ERROR) return c->me ? S_EVENT : S_STEP_COMPLETE;
    if (c->me && (saved == S_STEP_COMPLETE || saved == S_STEP_FAILED)) return S_EVENT;
    if (!c->me && (saved == S_EVENT || saved == S_CONT)) return S_STEP_COMPLETE;
    return saved;
}

fmi2Status fmi2SetFMUstate(fmi2Component comp, fmi2FMUstate FMUstate) {
    ENTER(comp, "fmi2SetFMUstate");
    if (!in_state(c, FN, STATEFUL)) return fmi2Error;
    State* s = own_state(c, FN, FMUstate);
    if (!s) return fmi2Error;
    if (!s->data) return fail(c, "%s: the FMU state is empty", FN);
    fmi2Status st = backend_state_set(c, s->data);
    if (st >= fmi2Error) { c->state = S_ERROR; return fmi2Error; }
    c->state = restored_state(c, s->fsm);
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
    state_delete(s);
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
        unsigned char* data = NULL;
        size_t n = 0;
        fmi2Status st = backend_state_to_bytes(c, s->data, &data, &n);
        if (st < fmi2Error && data) {
            size_t glen = strlen(s->guid);
            size_t total = 8 + 4 + glen + 4 + 4 + 8 + 8 + 8 + n + 8;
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
                memcpy(p, data, n); p += n;
                put_u64(p, fnv1a(blob, (size_t)(p - blob)));
                s->blob = blob;
                s->blob_size = total;
            }
        }
        free(data);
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
    if (fsm > S_CONT) return fail(c, "%s: the serialised state is corrupted", FN);
    State* s = NULL;
    if (*FMUstate) {
        s = own_state(c, FN, *FMUstate);
        if (!s) return fmi2Error;
    }
    fmi2Status st = fmi2OK;
    void* data = backend_state_from_bytes(c, p + head, (size_t)n, &st);
    if (data && st < fmi2Error)
        st = state_store(c, s, data, (FsmState)fsm, t, (int)time_known, t0, FMUstate);
    else if (data)
        backend_state_free(data);
    if (st >= fmi2Error || !data) { c->state = S_ERROR; return fmi2Error; }
    return st;
}
