/*
 * cdl-fmu's FMI layer, the part that does not depend on the FMI version (layer.h): the registries of instances
 * and FMU states, the configuration (resources/cdlfmu_layer.txt), resource locations, logging as "%s",
 * the state machine's checks, the value-reference checks against the modelDescription, and the serialised form of
 * an FMU state (GUID, state machine, time and checksum around the backend's bytes), the models shared by their
 * instances, and the caches of value-reference lists. The FMI functions themselves are a front over it and
 * calls.c: fmi2_layer.c for FMI 2.0, fmi3_layer.c for FMI 3.0.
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
static void layer_mutex_lock(layer_mutex* m) { AcquireSRWLockExclusive(m); }
static void layer_mutex_unlock(layer_mutex* m) { ReleaseSRWLockExclusive(m); }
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
static void layer_mutex_lock(layer_mutex* m) { pthread_mutex_lock(m); }
static void layer_mutex_unlock(layer_mutex* m) { pthread_mutex_unlock(m); }
#define S_ISDIR_(m) S_ISDIR(m)
#define S_ISREG_(m) S_ISREG(m)
#endif

#include "layer.h"


const char* const layer_state_names[] = {"instantiated", "initialization mode", "step complete", "step failed",
                                    "terminated", "error", "event mode", "continuous-time mode"};

/* the type names, by FMI version: FMI 2.0's (the configuration file's too) and FMI 3.0's */
static const char* const TYPE_NAMES[2][N_TYPES] = {{"Real", "Integer", "Boolean", "String"},
                                                   {"Float64", "Int32", "Boolean", "String"}};

const char* layer_type_name(int fmi, int type) { return TYPE_NAMES[fmi == 3][type]; }

static layer_mutex g_registry_lock = LAYER_MUTEX_INIT;

/* The set of live FMU states (open addressing, linear probing, tombstones): a handle is checked in constant time,
 * however many there are (the instances have a pool of their own, below). Every look-up and change takes
 * g_registry_lock: the set is used only by the FMU-state calls (get, set, free, serialise), which copy a whole
 * slave's state and are never in a master's stepping loop, so an uncontended mutex costs nothing there; the
 * per-step calls check their instance in the pool without any lock. A grown table replaces the old one, which is
 * freed at once (no reader is ever inside it without the lock). */
typedef struct {
    const void** slot; /* cap slots; NULL: empty */
    size_t cap;        /* a power of two */
    size_t used, live; /* used: live entries and tombstones */
} HandleSet;
#define TOMBSTONE ((const void*)1)

#if defined(__GNUC__)
#define LOAD_ACQUIRE(p) __atomic_load_n(p, __ATOMIC_ACQUIRE)
#define STORE_RELEASE(p, v) __atomic_store_n(p, v, __ATOMIC_RELEASE)
#else /* MSVC: aligned loads and stores are atomic on x86 and x64; the barriers keep the compiler's order */
#include <intrin.h>
#define LOAD_ACQUIRE(p) (_ReadWriteBarrier(), *(p))
#define STORE_RELEASE(p, v) (_ReadWriteBarrier(), *(p) = (v))
#endif

static size_t handle_hash(const void* p, size_t cap) {
    uint64_t x = (uint64_t)(uintptr_t)p;
    x ^= x >> 33;
    x *= 0xff51afd7ed558ccdULL;
    x ^= x >> 33;
    return (size_t)(x & (cap - 1));
}

/* the following three under g_registry_lock */
static int handle_has(const HandleSet* s, const void* p) {
    if (!s->slot || !p || p == TOMBSTONE) return 0;
    for (size_t i = handle_hash(p, s->cap);; i = (i + 1) & (s->cap - 1)) {
        const void* e = s->slot[i];
        if (e == p) return 1;
        if (!e) return 0;
    }
}

static int handle_add(HandleSet* s, const void* p) {
    if (!s->slot || (s->used + 1) * 2 > s->cap) { /* a larger table without the tombstones, at most a quarter full */
        size_t cap = 64;
        while (cap < 4 * (s->live + 1)) cap *= 2;
        const void** grown = calloc(cap, sizeof *grown);
        if (!grown) return 0;
        for (size_t i = 0; i < s->cap; i++) {
            const void* e = s->slot[i];
            if (e && e != TOMBSTONE) {
                size_t j = handle_hash(e, cap);
                while (grown[j]) j = (j + 1) & (cap - 1);
                grown[j] = e;
            }
        }
        free((void*)s->slot);
        s->slot = grown;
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
    if (!s->slot) return;
    for (size_t i = handle_hash(p, s->cap);; i = (i + 1) & (s->cap - 1)) {
        if (s->slot[i] == p) {
            s->slot[i] = TOMBSTONE;
            s->live--;
            return;
        }
        if (!s->slot[i]) return;
    }
}

static HandleSet g_states;
static layer_mutex g_ready_lock = LAYER_MUTEX_INIT;

/* The instances: a pool of slabs the layer never frees (slab k holds 64 << k of them), so that a handle is checked
 * by its address (inside a slab, on an instance's boundary) and its own `live` flag, read in the instance's own
 * memory, which the call reads next anyway: no table is looked up, however many instances exist (a hash set of
 * 80,000 handles is a cache miss on every call). A freed instance's slot stays readable, its flag cleared, and is
 * reused by the next instantiation (as malloc would reuse its address). The slabs and their count are written under
 * g_registry_lock and read without it: a slab is published (its count stored with release) after it is written. */
#define POOL_SLABS 40
static Instance* g_slab[POOL_SLABS];
static size_t g_slab_n[POOL_SLABS];
static size_t g_n_slabs;
static Instance* g_free_instances;

static Instance* pool_take(void) {
    layer_mutex_lock(&g_registry_lock);
    Instance* c = g_free_instances;
    if (!c && g_n_slabs < POOL_SLABS) {
        size_t n = (size_t)64 << g_n_slabs;
        Instance* slab = calloc(n, sizeof *slab);
        if (slab) {
            for (size_t i = n; i-- > 0;) {
                slab[i].next_free = g_free_instances;
                g_free_instances = &slab[i];
            }
            g_slab[g_n_slabs] = slab;
            g_slab_n[g_n_slabs] = n;
            STORE_RELEASE(&g_n_slabs, g_n_slabs + 1);
            c = g_free_instances;
        }
    }
    if (c) g_free_instances = c->next_free;
    layer_mutex_unlock(&g_registry_lock);
    if (c) memset(c, 0, sizeof *c);
    return c;
}

static void pool_give(Instance* c) {
    memset(c, 0, sizeof *c); /* live 0: a later call with this handle is refused */
    layer_mutex_lock(&g_registry_lock);
    c->next_free = g_free_instances;
    g_free_instances = c;
    layer_mutex_unlock(&g_registry_lock);
}

/* whether p is an instance's place in the pool (any instance, live or not) */
static int pooled(const void* p) {
    uintptr_t a = (uintptr_t)p;
    for (size_t k = LOAD_ACQUIRE(&g_n_slabs); k-- > 0;) {
        uintptr_t base = (uintptr_t)g_slab[k];
        if (a >= base && a < base + g_slab_n[k] * sizeof(Instance)) return (a - base) % sizeof(Instance) == 0;
    }
    return 0;
}


/* serialised layout: "CDLFMUS1" | u32 guid length | guid | u32 fsm | u32 time_known | f64 time |
 * f64 start | u64 payload length | payload | u64 FNV-1a of everything before */
const char LAYER_BLOB_MAGIC[8] = {'C', 'D', 'L', 'F', 'M', 'U', 'S', '1'};

/* ------------------------------------------------------------------ small helpers */
char* layer_strdup(const char* s) {
    if (!s) return NULL;
    size_t n = strlen(s) + 1;
    char* d = malloc(n);
    if (d) memcpy(d, s, n);
    return d;
}

int layer_is_dir(const char* p) {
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

uint64_t layer_fnv1a(const unsigned char* p, size_t n) {
    uint64_t h = 1469598103934665603ULL;
    for (size_t i = 0; i < n; i++) {
        h ^= p[i];
        h *= 1099511628211ULL;
    }
    return h;
}

const char* layer_status_category(LayerStatus s) {
    switch (s) {
        case LAYER_WARNING: return "logStatusWarning";
        case LAYER_DISCARD: return "logStatusDiscard";
        case LAYER_ERROR: return "logStatusError";
        case LAYER_FATAL: return "logStatusFatal";
        default: return "logAll";
    }
}

static int category_enabled(Instance* c, const char* category) {
    const Model* m = c->model;
    if (!m || !m->n_categories || c->category_mask == ~0ULL) return 1;
    for (int i = 0; i < m->n_categories && i < 64; i++)
        if (strcmp(m->categories[i], category) == 0) return (int)((c->category_mask >> i) & 1ULL);
    return 1;
}

void layer_log(Instance* c, LayerStatus status, const char* category, const char* text) {
    if (!category) category = layer_status_category(status);
    if (status != LAYER_OK || (c->logging_on && category_enabled(c, category)))
        c->host_log(c, status, category, text);
}

void layer_logf(Instance* c, LayerStatus status, const char* fmt, ...) {
    if (status == LAYER_OK && !c->logging_on) return;
    char buf[MSG_MAX];
    va_list ap;
    va_start(ap, fmt);
    vsnprintf(buf, sizeof buf, fmt, ap);
    va_end(ap);
    c->host_log(c, status, layer_status_category(status), buf);
}

/* A usage error or failure: log it, enter the error state, answer LAYER_ERROR. */
LayerStatus layer_fail(Instance* c, const char* fmt, ...) {
    char buf[MSG_MAX];
    va_list ap;
    va_start(ap, fmt);
    vsnprintf(buf, sizeof buf, fmt, ap);
    va_end(ap);
    c->host_log(c, LAYER_ERROR, "logStatusError", buf);
    c->state = S_ERROR;
    return LAYER_ERROR;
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
char* layer_uri_to_path(const char* uri) {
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

/* an object of this library, whose address finds the library's file */
static const char g_anchor = 0;

/* <fmu>/resources, found from this library's own path <fmu>/binaries/<platform>/<model>.so|.dll */
char* layer_resources_next_to_library(void) {
    char* real = NULL;
#if defined(_WIN32)
    HMODULE h = NULL;
    if (!GetModuleHandleExA(GET_MODULE_HANDLE_EX_FLAG_FROM_ADDRESS | GET_MODULE_HANDLE_EX_FLAG_UNCHANGED_REFCOUNT,
                            (LPCSTR)&g_anchor, &h))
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
    if (!dladdr(&g_anchor, &info) || !info.dli_fname) return NULL;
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
    if (!layer_is_dir(res)) { free(res); return NULL; }
    return res;
}

/* ------------------------------------------------------------------ config file */
static int code_of(const char* s, const char* const* names, int n) {
    for (int i = 0; i < n; i++)
        if (strcmp(s, names[i]) == 0) return i + 1;
    return 0;
}

void layer_model_free(Model* m) {
    if (m->backend_data && m->backend_data_free) m->backend_data_free(m->backend_data);
    for (size_t i = 0; i < m->n_checked; i++) free(m->checked[i].key);
    free(m->key);
    free(m->guid); free(m->model); free(m->backend); free(m->python_executable); free(m->python_library);
    free(m->python_home); free(m->python_version);
    for (int i = 0; i < m->n_categories; i++) free(m->categories[i]);
    free(m->categories);
    for (int t = 0; t < N_TYPES; t++) {
        if (m->vars[t])
            for (unsigned k = 0; k < m->nvr[t]; k++) { free(m->vars[t][k].name); free(m->vars[t][k].start); }
        free(m->vars[t]);
        free(m->span[t]);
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
/* "array<TAB>type<TAB>vr<TAB>n": the FMI 3.0 array at vr holds the table's values vr .. vr + n - 1 */
static int array_line(Model* m, char** fields, int nf) {
    if (nf < 4) return 0;
    int t = code_of(fields[1], TYPE_NAMES[0], N_TYPES) - 1;
    char *e1, *e2;
    unsigned long vr = strtoul(fields[2], &e1, 10), n = strtoul(fields[3], &e2, 10);
    if (t < 0 || *e1 || *e2 || n < 1 || vr + n > m->nvr[t]) return 0;
    if (!m->span[t]) {
        m->span[t] = malloc(m->nvr[t] * sizeof(unsigned));
        if (!m->span[t]) return 0;
        for (unsigned i = 0; i < m->nvr[t]; i++) m->span[t][i] = 1;
    }
    m->span[t][vr] = (unsigned)n;
    for (unsigned long i = 1; i < n; i++) m->span[t][vr + i] = 0;
    return 1;
}

int layer_model_read(Model* m, const char* resources, char* err, size_t errn) {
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
                int t = code_of(fields[1], TYPE_NAMES[0], N_TYPES) - 1;
                char* end;
                unsigned long vr = strtoul(fields[2], &end, 10);
                int ca = code_of(fields[3], CAUS, 6), va = code_of(fields[4], VARI, 5);
                if (t < 0 || *end || vr > 10000000UL || !ca || !va) {
                    ok = 0; snprintf(err, errn, "%s: malformed variable line", path); break;
                }
                if (pass == 0) {
                    if (vr + 1 > m->nvr[t]) m->nvr[t] = (unsigned)vr + 1;
                    if (strcmp(fields[3], "independent") == 0 && t == T_REAL) { m->has_time = 1; m->time_vr = (unsigned)vr; }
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
                else if (strcmp(fields[0], "fmi") == 0) m->fmi = atoi(fields[1]);
                else if (strcmp(fields[0], "array") == 0 && !array_line(m, fields, nf)) {
                    ok = 0; snprintf(err, errn, "%s: malformed array line", path); break;
                }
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
    if (ok && m->fmi == 0) m->fmi = 2;
    if (!ok) layer_model_free(m);
    return ok;
}

/* ------------------------------------------------------------------ models, shared by their instances */
/* the models read so far, by resources folder (a fleet's thousands of instances of one FMU read it once) */
static Model** g_models;
static size_t g_n_models;
static layer_mutex g_models_lock = LAYER_MUTEX_INIT;

Model* layer_model_acquire(const char* resources, char* err, size_t errn) {
    layer_mutex_lock(&g_models_lock);
    Model* found = NULL;
    for (size_t i = 0; i < g_n_models && !found; i++)
        if (strcmp(g_models[i]->key, resources) == 0) found = g_models[i];
    if (found) {
        found->refs++;
        layer_mutex_unlock(&g_models_lock);
        return found;
    }
    Model* m = calloc(1, sizeof *m);
    Model** grown = m ? realloc(g_models, (g_n_models + 1) * sizeof *g_models) : NULL;
    if (!m || !grown) {
        free(m);
        layer_mutex_unlock(&g_models_lock);
        snprintf(err, errn, "out of memory");
        return NULL;
    }
    g_models = grown;
    if (!layer_model_read(m, resources, err, errn) || !(m->key = layer_strdup(resources))) {
        layer_model_free(m);
        free(m);
        layer_mutex_unlock(&g_models_lock);
        return NULL;
    }
    m->refs = 1;
    g_models[g_n_models++] = m;
    layer_mutex_unlock(&g_models_lock);
    return m;
}

void layer_model_release(Model* m) {
    if (!m) return;
    layer_mutex_lock(&g_models_lock);
    if (--m->refs == 0) {
        for (size_t i = 0; i < g_n_models; i++)
            if (g_models[i] == m) {
                g_models[i] = g_models[--g_n_models];
                break;
            }
        layer_model_free(m);
        free(m);
    }
    layer_mutex_unlock(&g_models_lock);
}

/* ------------------------------------------------------------------ value-reference lists seen before */
/* Whether a kept list (tag, key of n) is this one (tag, vr of nvr): the one comparison of the lists the layer keeps
 * (VrCache's and a model's checked lists). Tags and lengths first; two empty lists are equal without reading either
 * (an empty list's key is never allocated, a host's empty list may be NULL). */
static int same_list(unsigned tag, const LayerVr* key, size_t n, unsigned vr_tag, const LayerVr* vr, size_t nvr) {
    return tag == vr_tag && n == nvr && (n == 0 || memcmp(key, vr, n * sizeof *vr) == 0);
}

VrCacheEntry* vrcache_find(VrCache* cache, unsigned tag, const LayerVr vr[], size_t n) {
    for (int k = 0; k < VRCACHE_SIZE; k++) {
        VrCacheEntry* e = &cache->e[k];
        if (e->used && same_list(e->tag, e->key, e->n, tag, vr, n)) return e;
    }
    return NULL;
}

VrCacheEntry* vrcache_put(VrCache* cache, unsigned tag, const LayerVr vr[], size_t n, void* value) {
    VrCacheEntry* e = &cache->e[cache->next++ % VRCACHE_SIZE];
    if (e->used && e->value && cache->free_value) cache->free_value(e->value);
    e->used = 0;
    e->value = NULL;
    if (e->cap < n) {
        LayerVr* key = realloc(e->key, n * sizeof *vr);
        if (!key) {
            if (value && cache->free_value) cache->free_value(value);
            return NULL;
        }
        e->key = key;
        e->cap = n;
    }
    if (n) memcpy(e->key, vr, n * sizeof *vr); /* an empty list keeps whatever key it has, unread */
    e->n = n;
    e->tag = tag;
    e->value = value;
    e->used = 1;
    return e;
}

void vrcache_clear(VrCache* cache) {
    for (int k = 0; k < VRCACHE_SIZE; k++) {
        VrCacheEntry* e = &cache->e[k];
        if (e->used && e->value && cache->free_value) cache->free_value(e->value);
        free(e->key);
        memset(e, 0, sizeof *e);
    }
}

/* ------------------------------------------------------------------ registry */
Instance* layer_checked(const void* comp) {
    if (!comp || !pooled(comp)) return NULL;
    Instance* found = (Instance*)comp;
    return LOAD_ACQUIRE(&found->live) ? found : NULL;
}

/* a live FMU state of this binary, or NULL: the registry alone says so (a state is in it from layer_state_new to
 * layer_state_delete) */
State* layer_state_checked(void* s) {
    layer_mutex_lock(&g_registry_lock);
    int found = handle_has(&g_states, s);
    layer_mutex_unlock(&g_registry_lock);
    return found ? (State*)s : NULL;
}

/* CDL_FMU_TRACE=1: every call on stderr (for debugging a host's call sequence) */
int layer_trace_on(void) {
    static int on = -1;
    if (on < 0) { const char* e = getenv("CDL_FMU_TRACE"); on = e && *e && strcmp(e, "0") != 0; }
    return on;
}

int layer_in_state(Instance* c, const char* fn, unsigned mask) {
    if (mask & (1u << c->state)) return 1;
    char allowed[256] = "";
    for (int s = 0; s <= S_CONT; s++)
        if (mask & (1u << s)) {
            if (allowed[0]) strncat(allowed, ", ", sizeof allowed - strlen(allowed) - 1);
            strncat(allowed, layer_state_names[s], sizeof allowed - strlen(allowed) - 1);
        }
    FsmState was = c->state;
    layer_fail(c, "%s is not allowed in state '%s' (allowed in: %s)", fn, layer_state_names[was], allowed);
    return 0;
}

/* ------------------------------------------------------------------ value references */
static int check_vrs_now(Instance* c, const char* fn, int type, const LayerVr vr[], size_t nvr, int setting);
static int checked_among(const Model* m, size_t from, size_t to, unsigned tag, const LayerVr vr[], size_t n);
static void remember_checked(Model* m, size_t seen, unsigned tag, const LayerVr vr[], size_t n);

int layer_check_vrs(Instance* c, const char* fn, int type, const LayerVr vr[], size_t nvr, const void* values,
                    int setting) {
    if (nvr == 0) return 1;
    if (!vr || !values) { layer_fail(c, "%s: NULL %s with nvr = %zu", fn, vr ? "value array" : "vr array", nvr); return 0; }
    /* a list found valid before for the same type, direction and (setting) state */
    unsigned tag = (unsigned)type | (setting ? 8u | ((unsigned)c->state << 4) : 0u);
    size_t seen = LOAD_ACQUIRE(&c->model->n_checked);
    if (checked_among(c->model, 0, seen, tag, vr, nvr)) return 1;
    if (!check_vrs_now(c, fn, type, vr, nvr, setting)) return 0;
    remember_checked(c->model, seen, tag, vr, nvr);
    return 1;
}

/* whether the model's checked lists from .. to - 1 hold this one (every published entry is complete and never
 * changes) */
static int checked_among(const Model* m, size_t from, size_t to, unsigned tag, const LayerVr vr[], size_t n) {
    for (size_t i = from; i < to; i++) {
        const CheckedList* e = &m->checked[i];
        if (same_list(e->tag, e->key, e->n, tag, vr, n)) return 1;
    }
    return 0;
}

/* keep a list found valid, unless another instance kept it since the first `seen` lists were looked at (only those
 * are compared again); an empty list is never kept (layer_check_vrs answers it first) */
static void remember_checked(Model* m, size_t seen, unsigned tag, const LayerVr vr[], size_t n) {
    if (n == 0) return;
    layer_mutex_lock(&g_models_lock);
    size_t count = m->n_checked;
    if (count < CHECKED_MAX && !checked_among(m, seen, count, tag, vr, n)) {
        LayerVr* key = malloc(n * sizeof *vr);
        if (key) {
            memcpy(key, vr, n * sizeof *vr);
            m->checked[count] = (CheckedList){key, n, tag};
            STORE_RELEASE(&m->n_checked, count + 1);
        }
    }
    layer_mutex_unlock(&g_models_lock);
}

/* every value reference of vr[0..nvr) against the declarations (and, setting, the state): 0 after failing */
static int check_vrs_now(Instance* c, const char* fn, int type, const LayerVr vr[], size_t nvr, int setting) {
    const Model* m = c->model;
    for (size_t i = 0; i < nvr; i++) {
        if (vr[i] >= m->nvr[type] || !m->vars[type][vr[i]].causality) {
            int other = -1;
            for (int t = 0; t < N_TYPES; t++)
                if (t != type && vr[i] < m->nvr[t] && m->vars[t][vr[i]].causality) other = t;
            if (other >= 0)
                layer_fail(c, "%s: value reference %u is a %s variable ('%s'), not %s", fn, vr[i],
                           layer_type_name(m->fmi, other), m->vars[other][vr[i]].name, layer_type_name(m->fmi, type));
            else
                layer_fail(c, "%s: no %s variable has value reference %u", fn, layer_type_name(m->fmi, type), vr[i]);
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
            layer_fail(c, "%s: '%s' (%s, %s) cannot be set in state '%s'", fn, v->name, CN[v->causality],
                 VN[v->variability], layer_state_names[c->state]);
            return 0;
        }
    }
    return 1;
}

void layer_instance_free(Instance* c) {
    layer_model_release(c->model);
    c->model = NULL;
    free(c->name);
    free(c->resources);
    free(c->host);
    vrcache_clear(&c->expanded);
    pool_give(c);
}

/* ------------------------------------------------------------------ FMI: FMU states */
void layer_state_release(State* s) {
    if (s->data) backend_state_free(s->data);
    s->data = NULL;
    free(s->blob);
    s->blob = NULL;
    s->blob_size = 0;
}

State* layer_state_new(Instance* c) {
    State* s = calloc(1, sizeof *s);
    if (!s) return NULL;
    s->guid = layer_strdup(c->model->guid);
    layer_mutex_lock(&g_registry_lock);
    int added = handle_add(&g_states, s);
    layer_mutex_unlock(&g_registry_lock);
    if (!added) {
        free(s->guid);
        free(s);
        return NULL;
    }
    return s;
}

void layer_state_delete(State* s) {
    layer_mutex_lock(&g_registry_lock);
    handle_remove(&g_states, s);
    layer_mutex_unlock(&g_registry_lock);
    layer_state_release(s);
    free(s->guid);
    free(s);
}

/* A state of this model (registered and with this GUID), or NULL after logging why. */
State* layer_own_state(Instance* c, const char* fn, void* p) {
    State* s = layer_state_checked(p);
    if (!s) { layer_fail(c, "%s: %p is not an FMU state of this FMU (never made, already freed, or another FMU's)", fn, p); return NULL; }
    if (strcmp(s->guid, c->model->guid) != 0) { layer_fail(c, "%s: the FMU state belongs to another FMU (GUID %s)", fn, s->guid); return NULL; }
    return s;
}

/* Put the backend's state data into s (a fresh state when s is NULL; *FMUstate then points to it). */
LayerStatus layer_state_store(Instance* c, State* s, void* data, FsmState fsm, double t, int known, double t0,
                              void** FMUstate) {
    int fresh = !s;
    if (fresh) s = layer_state_new(c);
    if (!s) {
        backend_state_free(data);
        layer_log(c, LAYER_ERROR, "logStatusError", "out of memory");
        return LAYER_ERROR;
    }
    layer_state_release(s);
    s->data = data;
    s->fsm = fsm;
    s->time = t;
    s->time_known = known;
    s->start_time = t0;
    if (fresh) *FMUstate = s;
    return LAYER_OK;
}

size_t layer_blob_head(size_t guid_length) { return 8 + 4 + guid_length + 4 + 4 + 8 + 8 + 8; }

void layer_put_u32(unsigned char* p, uint32_t v) { memcpy(p, &v, 4); }
void layer_put_u64(unsigned char* p, uint64_t v) { memcpy(p, &v, 8); }
uint32_t layer_get_u32(const unsigned char* p) { uint32_t v; memcpy(&v, p, 4); return v; }
uint64_t layer_get_u64(const unsigned char* p) { uint64_t v; memcpy(&v, p, 8); return v; }


/* ------------------------------------------------------------------ instances */
Instance* layer_instance_new(const char* name, char* resources,
                             void (*host_log)(const Instance*, LayerStatus, const char*, const char*), void* host,
                             int visible, int logging_on) {
    Instance* c = pool_take();
    if (!c) return NULL;
    c->host_log = host_log;
    c->host = host;
    c->name = layer_strdup(name);
    c->resources = resources;
    c->logging_on = logging_on;
    c->category_mask = ~0ULL;
    c->visible = visible;
    c->expanded.free_value = free;
    c->state = S_INSTANTIATED;
    return c;
}

int layer_backend_ready(const Model* m, char* err, size_t errn) {
    layer_mutex_lock(&g_ready_lock);
    int ready = backend_ready(m, err, errn);
    layer_mutex_unlock(&g_ready_lock);
    return ready;
}

int layer_register(Instance* c) {
    STORE_RELEASE(&c->live, 1);
    return 1;
}

void layer_unregister(Instance* c) { STORE_RELEASE(&c->live, 0); }
