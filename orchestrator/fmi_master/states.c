/* Every instance's FMU state at once, for a checkpoint: serialised into one buffer, or restored from it, in one pass
 * over the instances through the FMUs' own functions (fmi2GetFMUstate ... fmi2DeSerializeFMUstate, or FMI 3.0's,
 * which have the same shapes), with no call back into the interpreter per instance.
 *
 * Compiled into the compiled loop's library (orchestrator/fmi_master/compiled.py); the master passes per instance its
 * component and the addresses of its FMU's state functions. */
#include <stddef.h>
#include <stdint.h>

#if defined(_WIN32)
#define CDL_EXPORT __declspec(dllexport)
#else
#define CDL_EXPORT __attribute__((visibility("default")))
#endif

typedef int (*get_state_fn)(void* c, void** state);
typedef int (*set_state_fn)(void* c, void* state);
typedef int (*free_state_fn)(void* c, void** state);
typedef int (*state_size_fn)(void* c, void* state, size_t* size);
typedef int (*serialize_fn)(void* c, void* state, char* bytes, size_t size);
typedef int (*deserialize_fn)(void* c, const char* bytes, size_t size, void** state);

typedef struct {
    int64_t n;                    /* instances */
    void* const* components;
    const get_state_fn* get;
    const set_state_fn* set;
    const free_state_fn* free;
    const state_size_fn* size;
    const serialize_fn* serialize;
    const deserialize_fn* deserialize;
    void** held;                  /* n: the states taken by cdl_states_take, until cdl_states_write frees them */
    int64_t* sizes;               /* n: their serialised sizes */
    /* what failed: the instance, the function (0 get, 1 size, 2 serialize, 3 free, 4 deserialize, 5 set) and its
     * status */
    int64_t fail_who, fail_fn, fail_status;
    /* the breadcrumb (crash.h: CdlCrumb.call), NULL: none; per instance its code base (its id * the functions + 1),
     * and per instance the index of each of the six functions above (crash.py's), added to it */
    int64_t* crumb;
    const int64_t* crumb_base;
    const int64_t* crumb_fn;      /* n x 6 */
} States;

/* the breadcrumb's store before a call of function f of instance i (a crash inside it is named: crash.c), and its
 * clearing after the calls */
static void crumb(States* s, int64_t i, int64_t f) {
    if (s->crumb) *s->crumb = s->crumb_base[i] + s->crumb_fn[6 * i + f];
}

static int64_t no_crumb(States* s, int64_t rc) {
    if (s->crumb) *s->crumb = 0;
    return rc;
}

#define FAILED(status) ((status) > 1) /* worse than a warning: discard, error, fatal */

static int fail(States* s, int64_t who, int64_t fn, int status) {
    s->fail_who = who;
    s->fail_fn = fn;
    s->fail_status = status;
    return -1;
}

/* Take every instance's state (fmi2GetFMUstate) and its serialised size; the total bytes, or -1 (fail_*). */
CDL_EXPORT int64_t cdl_states_take(States* s) {
    int64_t total = 0;
    for (int64_t i = 0; i < s->n; i++) s->held[i] = NULL;
    for (int64_t i = 0; i < s->n; i++) {
        size_t size = 0;
        crumb(s, i, 0);
        int status = s->get[i](s->components[i], &s->held[i]);
        if (FAILED(status)) return no_crumb(s, fail(s, i, 0, status));
        crumb(s, i, 1);
        status = s->size[i](s->components[i], s->held[i], &size);
        if (FAILED(status)) return no_crumb(s, fail(s, i, 1, status));
        s->sizes[i] = (int64_t)size;
        total += (int64_t)size;
    }
    return no_crumb(s, total);
}

/* Serialise the states taken into `out` (their sizes back to back, in instance order) and free them; 0, or -1. */
CDL_EXPORT int64_t cdl_states_write(States* s, char* out) {
    int64_t at = 0, rc = 0;
    for (int64_t i = 0; i < s->n; i++) {
        if (!s->held[i]) continue;
        crumb(s, i, 2);
        int status = rc || !out ? 0 : s->serialize[i](s->components[i], s->held[i], out + at, (size_t)s->sizes[i]);
        if (!rc && FAILED(status)) rc = fail(s, i, 2, status);
        at += s->sizes[i];
        crumb(s, i, 3);
        int freed = s->free[i](s->components[i], &s->held[i]);
        if (!rc && FAILED(freed)) rc = fail(s, i, 3, freed);
        s->held[i] = NULL;
    }
    return no_crumb(s, rc);
}

/* Restore every instance from `in` (sizes[i] bytes each, back to back): deserialise, set, free; 0, or -1. */
CDL_EXPORT int64_t cdl_states_restore(States* s, const char* in) {
    int64_t at = 0;
    for (int64_t i = 0; i < s->n; i++) {
        void* state = NULL;
        crumb(s, i, 4);
        int status = s->deserialize[i](s->components[i], in + at, (size_t)s->sizes[i], &state);
        if (FAILED(status)) return no_crumb(s, fail(s, i, 4, status));
        crumb(s, i, 5);
        status = s->set[i](s->components[i], state);
        crumb(s, i, 3);
        int freed = s->free[i](s->components[i], &state);
        if (FAILED(status)) return no_crumb(s, fail(s, i, 5, status));
        if (FAILED(freed)) return no_crumb(s, fail(s, i, 3, freed));
        at += s->sizes[i];
    }
    return no_crumb(s, 0);
}
