/*
 * cdl-fmu's FMI layer: the calls, in the layer's terms. What an FMI function does after its front has found the
 * instance (instantiation, the life cycle, get and set, the step, model exchange, FMU states and their serialised
 * form) is the same in FMI 2.0 and FMI 3.0; it is written here once, and each front (fmi2_layer.c,
 * fmi3_layer.c) is its version's signatures, types and names over these functions. `fn` is the FMI function's
 * name, for the messages. See layer.h.
 */
#if defined(_WIN32)
#define __USE_MINGW_ANSI_STDIO 1 /* C99 printf (%zu, two-digit exponents) with mingw-w64 */
#endif
#include <float.h>
#include <math.h>
#include <stdint.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#include "layer.h"

/* ------------------------------------------------------------------ where each call is allowed
 * One table, as Reference-FMUs keeps its MASK_ table: the states (bit s: FsmState s) in which each call is allowed;
 * any other is a usage error (logged, the instance in its error state). */
#define M(s) (1u << (s))
enum {
    CALL_SETUP, CALL_ENTER_INIT, CALL_EXIT_INIT, CALL_TERMINATE, CALL_GET, CALL_SET, CALL_DO_STEP, CALL_FMU_STATE,
    CALL_ENTER_EVENT, CALL_EVENT_UPDATE, CALL_ENTER_CONT, CALL_COMPLETED, CALL_SET_TIME, CALL_SET_STATES,
    CALL_GET_DERIVATIVES, CALL_GET_STATES, CALL_GET_NOMINALS, CALL_GET_EVENT_INDICATORS, N_CALLS
};
/* FMI lists getters from initialization mode on; hosts such as ecos read (start) values right after
 * instantiation, so that is answered too */
#define ANY (M(S_INSTANTIATED) | M(S_INIT) | M(S_STEP_COMPLETE) | M(S_STEP_FAILED) | M(S_TERMINATED) | M(S_ERROR) | \
             M(S_EVENT) | M(S_CONT))
static const unsigned ALLOWED[N_CALLS] = {
    [CALL_SETUP] = M(S_INSTANTIATED),
    [CALL_ENTER_INIT] = M(S_INSTANTIATED),
    [CALL_EXIT_INIT] = M(S_INIT),
    [CALL_TERMINATE] = M(S_STEP_COMPLETE) | M(S_STEP_FAILED) | M(S_EVENT) | M(S_CONT),
    [CALL_GET] = ANY,
    [CALL_SET] = M(S_INSTANTIATED) | M(S_INIT) | M(S_STEP_COMPLETE) | M(S_EVENT) | M(S_CONT),
    [CALL_DO_STEP] = M(S_STEP_COMPLETE),
    [CALL_FMU_STATE] = ANY,
    [CALL_ENTER_EVENT] = M(S_EVENT) | M(S_CONT),
    [CALL_EVENT_UPDATE] = M(S_EVENT),
    [CALL_ENTER_CONT] = M(S_EVENT),
    [CALL_COMPLETED] = M(S_CONT),
    [CALL_SET_TIME] = M(S_EVENT) | M(S_CONT),
    [CALL_SET_STATES] = M(S_CONT),
    [CALL_GET_DERIVATIVES] = M(S_EVENT) | M(S_CONT) | M(S_TERMINATED),
    [CALL_GET_STATES] = M(S_EVENT) | M(S_CONT) | M(S_TERMINATED),
    [CALL_GET_NOMINALS] = M(S_INSTANTIATED) | M(S_INIT) | M(S_EVENT) | M(S_CONT) | M(S_TERMINATED),
    [CALL_GET_EVENT_INDICATORS] = M(S_INIT) | M(S_EVENT) | M(S_CONT) | M(S_TERMINATED),
};
#define ALLOWED_IN(c, fn, call) layer_in_state(c, fn, ALLOWED[call])

/* The instance in its error state: the answer of a call that failed after its checks. */
static LayerStatus to_error(Instance* c) {
    c->state = S_ERROR;
    return LAYER_ERROR;
}

/* A backend's answer: an error puts the instance in its error state. */
static LayerStatus checked(Instance* c, LayerStatus st) { return st >= LAYER_ERROR ? to_error(c) : st; }

/* ------------------------------------------------------------------ instances */
/* FMI 3.0's resourcePath: a path as given (no percent-decoding: '%' is a file-name character), its trailing
 * separators dropped; a file: URI as FMI 2.0's */
static char* resource_path(const char* p) {
    if (strncmp(p, "file:", 5) == 0) return layer_uri_to_path(p);
    char* out = layer_strdup(p);
    size_t n = out ? strlen(out) : 0;
    while (n > 1 && (out[n - 1] == '/' || out[n - 1] == '\\')) out[--n] = 0;
    return out;
}

/* fallback: an FMI 2.0 resource location (a URI, or a path; one that is not a folder falls back to the resources
 * next to the binary, as hosts pass odd URIs); 0: FMI 3.0's resourcePath (a path; NULL: next to the binary) */
Instance* call_instantiate(const char* fn, const char* name, const char* resource_location, int fallback,
                           const char* token_kind, const char* token, int me,
                           void (*host_log)(const Instance*, LayerStatus, const char*, const char*), void* host,
                           int visible, int logging_on) {
    Instance* c = layer_instance_new(name, NULL, host_log, host, visible, logging_on);
    if (!c) { free(host); return NULL; }
    c->fn = fn;
    char err[MSG_MAX] = "";
    char* resources = !resource_location ? NULL : fallback ? layer_uri_to_path(resource_location)
                                                           : resource_path(resource_location);
    if (!layer_is_dir(resources)) {
        char* beside = fallback || !resource_location ? layer_resources_next_to_library() : NULL;
        free(resources);
        if (!beside) {
            if (fallback || resource_location)
                snprintf(err, sizeof err, "%s: the resource location '%s' is not a folder%s", fn,
                         resource_location ? resource_location : "(NULL)",
                         fallback ? ", and there is no resources folder next to the binary" : "");
            else
                snprintf(err, sizeof err, "%s: no resource location given, and there is no resources folder next "
                         "to the binary", fn);
            layer_log(c, LAYER_ERROR, "logStatusError", err);
            layer_instance_free(c);
            return NULL;
        }
        resources = beside;
    }
    c->resources = resources;
    if (!(c->model = layer_model_acquire(resources, err, sizeof err))) {
        layer_log(c, LAYER_ERROR, "logStatusError", err);
        layer_instance_free(c);
        return NULL;
    }
    if (!token || strcmp(token, c->model->guid) != 0) {
        snprintf(err, sizeof err, "%s: %s '%s' is not this FMU's (%s)", fn, token_kind, token ? token : "(NULL)",
                 c->model->guid);
        layer_log(c, LAYER_ERROR, "logStatusError", err);
        layer_instance_free(c);
        return NULL;
    }
    if (me && !c->model->me) {
        snprintf(err, sizeof err, "%s: this FMU supports co-simulation only (its modelDescription declares no "
                 "ModelExchange)", fn);
        layer_log(c, LAYER_ERROR, "logStatusError", err);
        layer_instance_free(c);
        return NULL;
    }
    c->me = me;
    if (!layer_backend_ready(c->model, err, sizeof err)) {
        char msg[MSG_MAX + 128];
        snprintf(msg, sizeof msg, "%s: %s", fn, err);
        layer_log(c, LAYER_ERROR, "logStatusError", msg);
        layer_instance_free(c);
        return NULL;
    }
    if (backend_create(c) >= LAYER_ERROR || !c->backend || !layer_register(c)) {
        backend_destroy(c);
        layer_instance_free(c);
        return NULL;
    }
    if (layer_trace_on()) fprintf(stderr, "cdl-fmu: %s(%s) -> %p (resources %s)\n", fn, name, (void*)c, c->resources);
    return c;
}

static void free_strings(Instance* c) {
    for (size_t i = 0; i < c->n_strings; i++) free(c->strings[i]);
    free(c->strings);
    c->strings = NULL;
    c->n_strings = 0;
}

void call_free_instance(Instance* c) {
    layer_unregister(c);
    backend_destroy(c);
    free_strings(c);
    layer_instance_free(c);
}

LayerStatus call_set_debug_logging(Instance* c, const char* fn, int on, size_t n, const char* const categories[]) {
    if (n > 0 && !categories) return layer_fail(c, "%s: NULL categories with nCategories = %zu", fn, n);
    unsigned long long mask = 0;
    for (size_t i = 0; i < n; i++) {
        int found = -1;
        for (int j = 0; j < c->model->n_categories && j < 64; j++)
            if (categories[i] && strcmp(categories[i], c->model->categories[j]) == 0) found = j;
        if (found < 0) {
            layer_logf(c, LAYER_ERROR, "%s: unknown log category '%s'", fn, categories[i] ? categories[i] : "(NULL)");
            return LAYER_ERROR;
        }
        mask |= 1ULL << found;
    }
    c->logging_on = on ? 1 : 0;
    c->category_mask = n ? mask : ~0ULL;
    return LAYER_OK;
}

/* ------------------------------------------------------------------ the life cycle */
LayerStatus call_setup(Instance* c, const char* fn, int tolerance_defined, double tolerance, double start,
                       int stop_defined, double stop) {
    if (!ALLOWED_IN(c, fn, CALL_SETUP)) return LAYER_ERROR;
    if (!isfinite(start)) return layer_fail(c, "%s: startTime %g is not finite", fn, start);
    if (stop_defined && !(stop >= start)) return layer_fail(c, "%s: stopTime %g is before startTime %g", fn, stop, start);
    if (tolerance_defined && !(tolerance > 0)) return layer_fail(c, "%s: tolerance %g is not positive", fn, tolerance);
    LayerStatus st = checked(c, backend_setup_experiment(c, tolerance_defined, tolerance, start, stop_defined, stop));
    if (st >= LAYER_ERROR) return st;
    c->start_time = start;
    c->time = start;
    c->time_known = 1;
    return st;
}

LayerStatus call_enter_init(Instance* c, const char* fn) {
    if (!ALLOWED_IN(c, fn, CALL_ENTER_INIT)) return LAYER_ERROR;
    LayerStatus st = checked(c, backend_enter_init(c));
    if (st < LAYER_ERROR) c->state = S_INIT;
    return st;
}

LayerStatus call_exit_init(Instance* c, const char* fn) {
    if (!ALLOWED_IN(c, fn, CALL_EXIT_INIT)) return LAYER_ERROR;
    LayerStatus st = checked(c, backend_exit_init(c));
    if (st < LAYER_ERROR) c->state = c->me ? S_EVENT : S_STEP_COMPLETE; /* model exchange: in event mode */
    return st;
}

LayerStatus call_terminate(Instance* c, const char* fn) {
    if (!ALLOWED_IN(c, fn, CALL_TERMINATE)) return LAYER_ERROR;
    LayerStatus st = checked(c, backend_terminate(c));
    if (st < LAYER_ERROR) c->state = S_TERMINATED;
    return st;
}

LayerStatus call_reset(Instance* c) {
    LayerStatus st = backend_reset(c);
    if (st >= LAYER_ERROR || !c->backend) return to_error(c);
    c->state = S_INSTANTIATED;
    c->time = 0;
    c->time_known = 0;
    c->start_time = 0;
    return st;
}

/* ------------------------------------------------------------------ get and set */
/* Safe values in every output slot, so that a host that ignores an error status never reads garbage. */
static void blank(int type, void* out, size_t nvr) {
    if (!out) return;
    for (size_t i = 0; i < nvr; i++) switch (type) {
        case T_REAL: ((double*)out)[i] = 0.0; break;
        case T_INTEGER: ((int*)out)[i] = 0; break;
        case T_BOOLEAN: ((int*)out)[i] = 0; break;
        default: ((const char**)out)[i] = ""; break;
    }
}

LayerStatus call_get(Instance* c, const char* fn, int type, const LayerVr vr[], size_t nvr, void* out) {
    if (!ALLOWED_IN(c, fn, CALL_GET) || !layer_check_vrs(c, fn, type, vr, nvr, out, 0)) {
        blank(type, out, nvr);
        return LAYER_ERROR;
    }
    if (nvr == 0) return LAYER_OK;
    char** strings = NULL;
    LayerStatus st = backend_get(c, fn, type, vr, nvr, out, type == T_STRING ? &strings : NULL);
    if (type == T_STRING && st < LAYER_ERROR && strings) {
        free_strings(c);
        c->strings = strings;
        c->n_strings = nvr;
        for (size_t i = 0; i < nvr; i++) ((const char**)out)[i] = strings[i] ? strings[i] : "";
    } else if (strings) {
        for (size_t i = 0; i < nvr; i++) free(strings[i]);
        free(strings);
    }
    if (st >= LAYER_ERROR) {
        blank(type, out, nvr);
        return to_error(c);
    }
    if (type == T_REAL)
        for (size_t i = 0; i < nvr; i++)
            if (!isfinite(((double*)out)[i])) {
                layer_logf(c, LAYER_DISCARD, "%s: '%s' is %g (not finite): an input or parameter is out of range", fn,
                           c->model->vars[T_REAL][vr[i]].name, ((double*)out)[i]);
                return LAYER_DISCARD;
            }
    return st;
}

LayerStatus call_set(Instance* c, const char* fn, int type, const LayerVr vr[], size_t nvr, const void* in) {
    if (!ALLOWED_IN(c, fn, CALL_SET) || !layer_check_vrs(c, fn, type, vr, nvr, in, 1)) return LAYER_ERROR;
    if (nvr == 0) return LAYER_OK;
    if (type == T_STRING)
        for (size_t i = 0; i < nvr; i++)
            if (!((const char* const*)in)[i])
                return layer_fail(c, "%s: NULL string for '%s'", fn, c->model->vars[T_STRING][vr[i]].name);
    return checked(c, backend_set(c, fn, type, vr, nvr, in));
}

/* ------------------------------------------------------------------ co-simulation */
int call_cs_only(Instance* c, const char* fn) {
    if (!c->me) return 1;
    layer_fail(c, "%s: this instance was instantiated for model exchange (co-simulation calls are not allowed)", fn);
    return 0;
}

LayerStatus call_do_step(Instance* c, const char* fn, double t, double h) {
    if (!call_cs_only(c, fn) || !ALLOWED_IN(c, fn, CALL_DO_STEP)) return LAYER_ERROR;
    if (!isfinite(t)) return layer_fail(c, "%s: currentCommunicationPoint %g is not finite", fn, t);
    if (!(h > 0) || !isfinite(h)) return layer_fail(c, "%s: communicationStepSize %g must be positive and finite", fn, h);
    if (c->time_known) {
        double tol = 1e-3 * h + 64 * DBL_EPSILON * fabs(t);
        if (fabs(t - c->time) > tol)
            return layer_fail(c, "%s: currentCommunicationPoint %.17g is not the end of the previous step, %.17g (time %s)",
                              fn, t, c->time, t < c->time ? "goes backwards" : "skips ahead");
    }
    int completed = 0;
    LayerStatus st = backend_do_step(c, t, h, &completed);
    if (completed < 0) return to_error(c); /* the backend failed, not the step */
    if (!completed) {
        c->state = S_STEP_FAILED;
        return LAYER_DISCARD; /* the backend logged why; it is consistent, a host may roll back */
    }
    if (st >= LAYER_ERROR) return to_error(c);
    c->time = t + h;
    c->time_known = 1;
    return st;
}

/* ------------------------------------------------------------------ model exchange */
/* a vector argument of n values: n must be the model's, the pointer non-NULL when n > 0 */
int call_check_vector(Instance* c, const char* fn, const char* what, const void* p, size_t n, size_t expected) {
    if (n != expected) {
        layer_fail(c, "%s: %s = %zu, but this FMU has %zu", fn, what, n, expected);
        return 0;
    }
    if (n && !p) {
        layer_fail(c, "%s: NULL array with %s = %zu", fn, what, n);
        return 0;
    }
    return 1;
}

int call_me_only(Instance* c, const char* fn) {
    if (c->me) return 1;
    layer_fail(c, "%s: this instance was instantiated for co-simulation (model-exchange calls are not allowed)", fn);
    return 0;
}

/* what every model-exchange call checks: the interface and the state */
static int me_call(Instance* c, const char* fn, int call) { return call_me_only(c, fn) && ALLOWED_IN(c, fn, call); }

/* and a call on the continuous states: the count and the array too */
static int me_vector_call(Instance* c, const char* fn, int call, const char* what, const void* x, size_t nx) {
    return me_call(c, fn, call) && call_check_vector(c, fn, what, x, nx, backend_nx(c));
}

LayerStatus call_enter_event_mode(Instance* c, const char* fn) {
    if (!me_call(c, fn, CALL_ENTER_EVENT)) return LAYER_ERROR;
    c->state = S_EVENT;
    return LAYER_OK;
}

LayerStatus call_event_update(Instance* c, const char* fn, const char* missing, double* next) {
    *next = INFINITY;
    if (!me_call(c, fn, CALL_EVENT_UPDATE)) return LAYER_ERROR;
    if (missing) return layer_fail(c, "%s: %s", fn, missing);
    LayerStatus st = checked(c, backend_event(c, next));
    if (st >= LAYER_ERROR) *next = INFINITY;
    return st;
}

LayerStatus call_enter_continuous_time(Instance* c, const char* fn) {
    if (!me_call(c, fn, CALL_ENTER_CONT)) return LAYER_ERROR;
    c->state = S_CONT;
    return LAYER_OK;
}

LayerStatus call_completed_step(Instance* c, const char* fn, const char* missing, int* enter_event) {
    *enter_event = 0;
    if (!me_call(c, fn, CALL_COMPLETED)) return LAYER_ERROR;
    if (missing) return layer_fail(c, "%s: %s", fn, missing);
    int enter = 0;
    LayerStatus st = checked(c, backend_completed_step(c, &enter));
    *enter_event = enter && st < LAYER_ERROR;
    return st;
}

LayerStatus call_set_time(Instance* c, const char* fn, double t) {
    if (!me_call(c, fn, CALL_SET_TIME)) return LAYER_ERROR;
    if (!isfinite(t)) return layer_fail(c, "%s: time %g is not finite", fn, t);
    LayerStatus st = checked(c, backend_set_time(c, t));
    if (st < LAYER_ERROR) {
        c->time = t;
        c->time_known = 1;
    }
    return st;
}

LayerStatus call_set_states(Instance* c, const char* fn, const char* what, const double x[], size_t nx) {
    if (!me_vector_call(c, fn, CALL_SET_STATES, what, x, nx)) return LAYER_ERROR;
    return nx ? checked(c, backend_set_states(c, x)) : LAYER_OK;
}

LayerStatus call_get_derivatives(Instance* c, const char* fn, const char* what, double dx[], size_t nx) {
    if (!me_vector_call(c, fn, CALL_GET_DERIVATIVES, what, dx, nx)) return LAYER_ERROR;
    return nx ? checked(c, backend_derivatives(c, dx)) : LAYER_OK;
}

LayerStatus call_get_states(Instance* c, const char* fn, const char* what, double x[], size_t nx) {
    if (!me_vector_call(c, fn, CALL_GET_STATES, what, x, nx)) return LAYER_ERROR;
    return nx ? checked(c, backend_get_states(c, x)) : LAYER_OK;
}

LayerStatus call_get_nominals(Instance* c, const char* fn, const char* what, double x[], size_t nx) {
    if (!me_vector_call(c, fn, CALL_GET_NOMINALS, what, x, nx)) return LAYER_ERROR;
    return nx ? checked(c, backend_nominals(c, x)) : LAYER_OK;
}

LayerStatus call_get_event_indicators(Instance* c, const char* fn, const char* what, double z[], size_t nz) {
    if (!me_call(c, fn, CALL_GET_EVENT_INDICATORS)) return LAYER_ERROR;
    /* numberOfEventIndicators="0": the samples and the W_bar window are time events, nothing crosses zero */
    return call_check_vector(c, fn, what, z, nz, 0) ? LAYER_OK : LAYER_ERROR;
}

/* ------------------------------------------------------------------ FMU states */
LayerStatus call_get_fmu_state(Instance* c, const char* fn, void** FMUstate) {
    if (!FMUstate) return layer_fail(c, "%s: NULL FMUstate pointer", fn);
    if (!ALLOWED_IN(c, fn, CALL_FMU_STATE)) return LAYER_ERROR;
    State* s = NULL;
    if (*FMUstate) {
        s = layer_own_state(c, fn, *FMUstate); /* a previous state of ours is reused */
        if (!s) return LAYER_ERROR;
    }
    LayerStatus st = LAYER_OK;
    void* data = backend_state_get(c, &st);
    if (data && st < LAYER_ERROR)
        st = layer_state_store(c, s, data, c->state, c->time, c->time_known, c->start_time, FMUstate);
    else if (data)
        backend_state_free(data);
    if (st >= LAYER_ERROR || !data) return to_error(c);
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

LayerStatus call_set_fmu_state(Instance* c, const char* fn, void* FMUstate) {
    if (!ALLOWED_IN(c, fn, CALL_FMU_STATE)) return LAYER_ERROR;
    State* s = layer_own_state(c, fn, FMUstate);
    if (!s) return LAYER_ERROR;
    if (!s->data) return layer_fail(c, "%s: the FMU state is empty", fn);
    LayerStatus st = backend_state_set(c, s->data);
    if (st >= LAYER_ERROR) return to_error(c);
    c->state = restored_state(c, s->fsm);
    c->time = s->time;
    c->time_known = s->time_known;
    c->start_time = s->start_time;
    return st;
}

LayerStatus call_free_fmu_state(Instance* c, const char* fn, void** FMUstate) {
    if (!FMUstate || !*FMUstate) return LAYER_OK; /* nothing to free */
    State* s = layer_own_state(c, fn, *FMUstate);
    if (!s) return LAYER_ERROR;
    layer_state_delete(s);
    *FMUstate = NULL;
    return LAYER_OK;
}

LayerStatus call_serialized_size(Instance* c, const char* fn, void* FMUstate, size_t* size) {
    if (!size) return layer_fail(c, "%s: NULL size", fn);
    if (!ALLOWED_IN(c, fn, CALL_FMU_STATE)) return LAYER_ERROR;
    State* s = layer_own_state(c, fn, FMUstate);
    if (!s) return LAYER_ERROR;
    if (!s->blob) {
        unsigned char* data = NULL;
        size_t n = 0;
        LayerStatus st = backend_state_to_bytes(c, s, &data, &n);
        if (st < LAYER_ERROR && data) {
            size_t glen = strlen(s->guid);
            size_t total = layer_blob_head(glen) + n + 8;
            unsigned char* blob = malloc(total);
            if (blob) {
                unsigned char* p = blob;
                memcpy(p, LAYER_BLOB_MAGIC, 8); p += 8;
                layer_put_u32(p, (uint32_t)glen); p += 4;
                memcpy(p, s->guid, glen); p += glen;
                layer_put_u32(p, (uint32_t)s->fsm); p += 4;
                layer_put_u32(p, (uint32_t)s->time_known); p += 4;
                memcpy(p, &s->time, 8); p += 8;
                memcpy(p, &s->start_time, 8); p += 8;
                layer_put_u64(p, (uint64_t)n); p += 8;
                memcpy(p, data, n); p += n;
                layer_put_u64(p, layer_fnv1a(blob, (size_t)(p - blob)));
                s->blob = blob;
                s->blob_size = total;
            }
        }
        free(data);
        if (st >= LAYER_ERROR || !s->blob) return to_error(c);
    }
    *size = s->blob_size;
    return LAYER_OK;
}

LayerStatus call_serialize(Instance* c, const char* fn, const char* size_fn, void* FMUstate, unsigned char* out,
                           size_t size) {
    if (!out) return layer_fail(c, "%s: NULL buffer", fn);
    State* s = layer_own_state(c, fn, FMUstate);
    if (!s) return LAYER_ERROR;
    if (!s->blob) {
        size_t need;
        LayerStatus st = call_serialized_size(c, fn, FMUstate, &need);
        if (st >= LAYER_ERROR) return st;
    }
    if (size < s->blob_size)
        return layer_fail(c, "%s: the buffer holds %zu bytes; %s asks for %zu", fn, size, size_fn, s->blob_size);
    memcpy(out, s->blob, s->blob_size); /* never more than the state: no over-read */
    return LAYER_OK;
}

LayerStatus call_deserialize(Instance* c, const char* fn, const unsigned char* p, size_t size, void** FMUstate) {
    if (!FMUstate) return layer_fail(c, "%s: NULL FMUstate pointer", fn);
    if (!p && size) return layer_fail(c, "%s: NULL buffer", fn);
    if (!ALLOWED_IN(c, fn, CALL_FMU_STATE)) return LAYER_ERROR;
    size_t glen = strlen(c->model->guid);
    size_t head = layer_blob_head(glen);
    if (size < head + 8 || memcmp(p, LAYER_BLOB_MAGIC, 8) != 0)
        return layer_fail(c, "%s: %zu bytes are not a serialised state of a cdl-fmu FMU", fn, size);
    if (layer_get_u32(p + 8) != glen || memcmp(p + 12, c->model->guid, glen) != 0)
        return layer_fail(c, "%s: the serialised state belongs to another FMU", fn);
    const unsigned char* q = p + 12 + glen;
    uint32_t fsm = layer_get_u32(q), time_known = layer_get_u32(q + 4);
    double t, t0;
    memcpy(&t, q + 8, 8);
    memcpy(&t0, q + 16, 8);
    uint64_t n = layer_get_u64(q + 24);
    if (n != size - head - 8) return layer_fail(c, "%s: the serialised state is truncated or padded (%zu bytes)", fn, size);
    if (layer_fnv1a(p, size - 8) != layer_get_u64(p + size - 8))
        return layer_fail(c, "%s: the serialised state is corrupted (checksum)", fn);
    if (fsm > S_CONT) return layer_fail(c, "%s: the serialised state is corrupted", fn);
    State* s = NULL;
    if (*FMUstate) {
        s = layer_own_state(c, fn, *FMUstate);
        if (!s) return LAYER_ERROR;
    }
    LayerStatus st = LAYER_OK;
    void* data = backend_state_from_bytes(c, p + head, (size_t)n, &st);
    if (data && st < LAYER_ERROR)
        st = layer_state_store(c, s, data, (FsmState)fsm, t, (int)time_known, t0, FMUstate);
    else if (data)
        backend_state_free(data);
    if (st >= LAYER_ERROR || !data) return to_error(c);
    return st;
}
