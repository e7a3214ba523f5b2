/*
 * The native backend of cdl-fmu's FMI layer (layer.h): the FMU's equations compiled from C
 * (cdl_fmu/native: cdl_core.c, models.c), no Python at run time.
 *
 * Every variable in a table by value reference, start values from the declarations, parameters checked at the
 * end of initialization, FMU states that copy the tables and the model's internal state, and model exchange's
 * states, derivatives and events; what a slave does between FMI calls (outputs refreshed after an input
 * changed, a host's step split into substeps no longer than solver_step, non-finite inputs and results refused,
 * the failure latch) is the slave protocol's (slave.c), shared with the Python backend. Portable C (Linux,
 * Windows); no global state, so instances may be used from different threads.
 */
#if defined(_WIN32)
#define __USE_MINGW_ANSI_STDIO 1 /* C99 printf (%zu, two-digit exponents) with mingw-w64 */
#endif
#include <math.h>
#include <stdint.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#include "layer.h"
#include "native_model.h"

#define NI(c) ((NativeInst*)(c)->backend)

int backend_ready(const Model* m, char* err, size_t errn) {
    if (!native_model(m->model)) {
        snprintf(err, errn, "this binary has no native model '%s'", m->model ? m->model : "(none)");
        return 0;
    }
    return 1;
}

/* ------------------------------------------------------------------ tables */
static int find_var(const Model* m, int type, const char* name, size_t* vr) {
    for (unsigned k = 0; k < m->nvr[type]; k++)
        if (m->vars[type][k].causality && strcmp(m->vars[type][k].name, name) == 0) { *vr = k; return 1; }
    return 0;
}

/* What every instance of a model shares, derived once from the declarations (Model.backend_data): where the native
 * model's variables are, and what the slave protocol needs: the Real variables' names, the inputs, what refresh
 * computes (every output, or the model's feedthrough block, and the locals). */
typedef struct {
    const NativeModel* m;
    size_t vr[NATIVE_MAX_VARS]; /* the model's variables (first value reference of each block) */
    size_t der_vr;              /* model exchange: the first derivative variable's value reference */
    const char** names;         /* by value reference (into the declarations) */
    intptr_t* inputs;
    size_t n_inputs;
    unsigned char* computed;
} NativeShared;

static void shared_free(void* p) {
    NativeShared* sh = p;
    if (!sh) return;
    free(sh->names);
    free(sh->inputs);
    free(sh->computed);
    free(sh);
}

/* The model's shared tables, made by its first instance (NULL after logging why). */
static const NativeShared* shared_of(Instance* c) {
    Model* m = c->model;
    if (m->backend_data) return m->backend_data;
    const NativeModel* model = native_model(m->model);
    NativeShared* sh = calloc(1, sizeof *sh);
    size_t nr = m->nvr[T_REAL];
    if (sh) {
        sh->m = model;
        sh->names = calloc(nr ? nr : 1, sizeof(char*));
        sh->inputs = calloc(nr ? nr : 1, sizeof(intptr_t));
        sh->computed = calloc(nr ? nr : 1, 1);
    }
    if (!sh || !sh->names || !sh->inputs || !sh->computed) {
        shared_free(sh);
        layer_log(c, LAYER_ERROR, "logStatusError", "out of memory");
        return NULL;
    }
    char err[MSG_MAX];
    for (int i = 0; model->vars[i]; i++) {
        const char* name = model->vars[i];
        int type = T_REAL;
        if (strncmp(name, "I:", 2) == 0) { type = T_INTEGER; name += 2; }
        else if (strncmp(name, "S:", 2) == 0) { type = T_STRING; name += 2; }
        if (!find_var(m, type, name, &sh->vr[i])) {
            snprintf(err, sizeof err, "%s: the modelDescription has no variable '%s' that the native model "
                     "%s needs", c->fn, name, model->name);
            layer_log(c, LAYER_ERROR, "logStatusError", err);
            shared_free(sh);
            return NULL;
        }
    }
    if (model->me && model->me->nx) {
        const char* der = model->me->der_first;
        if (!find_var(m, T_REAL, der, &sh->der_vr) || sh->der_vr + model->me->nx > nr) {
            snprintf(err, sizeof err, "%s: the modelDescription has no derivatives '%s' ... that the native "
                     "model %s needs", c->fn, der, model->name);
            layer_log(c, LAYER_ERROR, "logStatusError", err);
            shared_free(sh);
            return NULL;
        }
    }
    size_t ft = model->ft_count ? sh->vr[model->ft_var] : 0, ft_end = ft + model->ft_count;
    for (size_t k = 0; k < nr; k++) {
        const VarInfo* v = &m->vars[T_REAL][k];
        if (!v->causality) continue;
        sh->names[k] = v->name;
        if (v->causality == C_INPUT) sh->inputs[sh->n_inputs++] = (intptr_t)k;
        sh->computed[k] = (v->causality == C_OUTPUT && (!model->ft_count || (k >= ft && k < ft_end))) ||
                          v->causality == C_LOCAL;
    }
    m->backend_data = sh;
    m->backend_data_free = shared_free;
    return sh;
}

static void native_free(NativeInst* n) {
    if (!n) return;
    for (size_t i = 0; i < n->ns; i++) free(n->sv[i]);
    free(n->sv);
    free(n->r);
    free(n->iv);
    free(n->state);
    free(n->aux);
    free(n->failure);
    free(n);
}

/* ------------------------------------------------------------------ the slave protocol's callbacks */
static void native_fail(Instance* c, const char* msg);

static int protocol_step(void* self, double t, double h) {
    Instance* c = self;
    NativeInst* n = NI(c);
    char err[NATIVE_ERR] = "";
    if (n->m->step(n, t, h, err, sizeof err)) return SLAVE_DONE;
    native_fail(c, err);
    return SLAVE_REFUSED;
}

static int protocol_refresh(void* self) {
    NativeInst* n = NI((Instance*)self);
    n->m->refresh(n);
    return 1;
}

static int protocol_refuse(void* self, int why, double t, double h, const char* message) {
    Instance* c = self;
    (void)t; (void)h;
    if (why == SLAVE_LATCHED) { /* refused with the recorded failure, which stays the first */
        char msg[MSG_MAX];
        snprintf(msg, sizeof msg, "%s (the instance has failed; free it)", NI(c)->failure);
        layer_log(c, LAYER_ERROR, "logStatusError", msg);
    } else {
        native_fail(c, message);
    }
    return SLAVE_REFUSED;
}

/* A fresh slave: the tables at their start values, over the model's shared tables. */
static NativeInst* native_new(Instance* c) {
    const Model* m = c->model;
    const NativeShared* sh = shared_of(c);
    if (!sh) return NULL;
    NativeInst* n = calloc(1, sizeof *n);
    if (!n) return NULL;
    n->instance_name = c->name;
    n->m = sh->m;
    n->vr = sh->vr;
    n->der_vr = sh->der_vr;
    n->time = &c->time;
    n->start_time = &c->start_time;
    n->nr = m->nvr[T_REAL];
    n->ni = m->nvr[T_INTEGER];
    n->ns = m->nvr[T_STRING];
    n->r = calloc(n->nr ? n->nr : 1, sizeof(double));
    n->iv = calloc(n->ni ? n->ni : 1, sizeof(int));
    n->sv = calloc(n->ns ? n->ns : 1, sizeof(char*));
    n->n_state = sh->m->n_state;
    n->naux = sh->m->naux;
    n->state = calloc(n->n_state ? n->n_state : 1, sizeof(double));
    n->aux = calloc(n->naux ? n->naux : 1, sizeof(double));
    if (!n->r || !n->iv || !n->sv || !n->state || !n->aux) { native_free(n); return NULL; }
    for (size_t k = 0; k < n->nr; k++) {
        const VarInfo* v = &m->vars[T_REAL][k];
        if (v->causality && v->start) n->r[k] = strtod(v->start, NULL);
    }
    for (size_t k = 0; k < n->ni; k++) {
        const VarInfo* v = &m->vars[T_INTEGER][k];
        if (v->causality && v->start) n->iv[k] = (int)strtol(v->start, NULL, 10);
    }
    for (size_t k = 0; k < n->ns; k++) {
        const VarInfo* v = &m->vars[T_STRING][k];
        n->sv[k] = layer_strdup(v->causality && v->start ? v->start : "");
        if (!n->sv[k]) { native_free(n); return NULL; }
    }
    n->me = c->me;
    n->step_limit = INFINITY;
    n->protocol = (SlaveProtocol){c->name, sh->names, n->r, n->nr, n->flags, sh->computed, sh->inputs, sh->n_inputs,
                       &n->step_limit, c, protocol_step, protocol_refresh, protocol_refuse};
    NATIVE_DIRTY(n) = 1;
    return n;
}

LayerStatus backend_create(Instance* c) {
    c->backend = native_new(c);
    return c->backend ? LAYER_OK : LAYER_ERROR;
}

void backend_destroy(Instance* c) {
    native_free(NI(c));
    c->backend = NULL;
}

LayerStatus backend_reset(Instance* c) {
    NativeInst* fresh = native_new(c);
    if (!fresh) return LAYER_ERROR;
    native_free(NI(c));
    c->backend = fresh;
    return LAYER_OK;
}

int native_resize_state(NativeInst* n, size_t n_state) {
    if (n_state == n->n_state) return 1;
    double* state = realloc(n->state, (n_state ? n_state : 1) * sizeof(double));
    if (!state) return 0;
    for (size_t i = n->n_state; i < n_state; i++) state[i] = 0.0;
    n->state = state;
    n->n_state = n_state;
    return 1;
}

/* ------------------------------------------------------------------ failures */
/* Record a failure (the first one stays) and log it at error level, as the Python slaves' fail(). */
static void native_fail(Instance* c, const char* msg) {
    NativeInst* n = NI(c);
    if (!n->failure) n->failure = layer_strdup(msg);
    n->flags[SLAVE_FAILED] = 1;
    layer_log(c, LAYER_ERROR, "logStatusError", msg);
}

/* ------------------------------------------------------------------ lifecycle */
LayerStatus backend_setup_experiment(Instance* c, int tolerance_defined, double tolerance, double start,
                                    int stop_defined, double stop) {
    (void)c; (void)tolerance_defined; (void)tolerance; (void)start; (void)stop_defined; (void)stop;
    return LAYER_OK; /* the start time is the layer's (Instance.start_time), which the models read */
}

LayerStatus backend_enter_init(Instance* c) { (void)c; return LAYER_OK; }
LayerStatus backend_terminate(Instance* c) { (void)c; return LAYER_OK; }

/* the FMU's solver_step, checked (0 for a model without one) */
static int read_solver_step(Instance* c, char* err, size_t errn) {
    NativeInst* n = NI(c);
    size_t vr;
    n->solver_step = 0.0;
    n->step_limit = INFINITY;
    if (!find_var(c->model, T_REAL, "solver_step", &vr)) return 1;
    double hs = n->r[vr];
    if (!(isfinite(hs) && hs > 0.0)) {
        char rv[40];
        native_repr(hs, rv, sizeof rv);
        snprintf(err, errn, "solver_step must be a finite number > 0 (got %s)", rv);
        return 0;
    }
    n->solver_step = hs;
    n->step_limit = hs;
    return 1;
}

LayerStatus backend_exit_init(Instance* c) {
    NativeInst* n = NI(c);
    char err[NATIVE_ERR] = "", msg[MSG_MAX];
    if (!read_solver_step(c, err, sizeof err) || !n->m->init(n, 1, err, sizeof err)) {
        snprintf(msg, sizeof msg, "%s: %s", c->name, err); /* a parameter out of its domain: named, with the instance */
        native_fail(c, msg);
        return LAYER_ERROR;
    }
    n->flags[SLAVE_INITIALIZED] = 1;
    n->m->refresh(n);
    NATIVE_DIRTY(n) = 0;
    return LAYER_OK;
}

/* ------------------------------------------------------------------ values */
LayerStatus backend_get(Instance* c, const char* fn, int type, const LayerVr vr[], size_t nvr, void* out,
                       char*** strings) {
    (void)fn;
    NativeInst* n = NI(c);
    switch (type) {
        case T_REAL: {
            slave_prepare_read(&n->protocol, vr, nvr); /* outputs with direct feedthrough follow the inputs */
            size_t nx = n->m->me ? n->m->me->nx : 0;
            if (nx && n->flags[SLAVE_INITIALIZED])
                for (size_t i = 0; i < nvr; i++)
                    if (vr[i] >= n->der_vr && vr[i] < n->der_vr + nx) { /* der(...) at the current values */
                        n->m->me->derivatives(n, &n->r[n->der_vr]);
                        break;
                    }
            for (size_t i = 0; i < nvr; i++) ((double*)out)[i] = n->r[vr[i]];
            return LAYER_OK;
        }
        case T_INTEGER:
            for (size_t i = 0; i < nvr; i++) ((int*)out)[i] = n->iv[vr[i]];
            return LAYER_OK;
        case T_STRING: {
            char** s = calloc(nvr, sizeof(char*));
            if (!s) return LAYER_ERROR;
            for (size_t i = 0; i < nvr; i++) s[i] = layer_strdup(n->sv[vr[i]]);
            *strings = s;
            return LAYER_OK;
        }
        default:
            return LAYER_OK; /* no Boolean variables: the layer has refused their value references */
    }
}

LayerStatus backend_set(Instance* c, const char* fn, int type, const LayerVr vr[], size_t nvr,
                       const void* in) {
    (void)fn;
    NativeInst* n = NI(c);
    switch (type) {
        case T_REAL:
            slave_write(&n->protocol, vr, nvr, in);
            break;
        case T_INTEGER:
            for (size_t i = 0; i < nvr; i++) n->iv[vr[i]] = ((const int*)in)[i];
            break;
        case T_STRING:
            for (size_t i = 0; i < nvr; i++) {
                char* s = layer_strdup(((const char* const*)in)[i]);
                if (!s) return LAYER_ERROR;
                free(n->sv[vr[i]]);
                n->sv[vr[i]] = s;
            }
            break;
        default:
            break;
    }
    NATIVE_DIRTY(n) = 1;
    return LAYER_OK;
}

/* ------------------------------------------------------------------ stepping */
/* An instance whose model was never initialized (an FMU state saved before fmi2ExitInitializationMode, restored):
 * it has no parameters checked, no internal state; nothing may run on it. */
static int uninitialized(Instance* c, const char* fn) {
    if (NI(c)->flags[SLAVE_INITIALIZED]) return 0;
    layer_logf(c, LAYER_ERROR, "%s: %s was never initialized (an FMU state saved before the end of initialization "
               "mode was restored)", fn, c->name);
    return 1;
}

LayerStatus backend_do_step(Instance* c, double t, double h, int* completed) {
    NativeInst* n = NI(c);
    if (uninitialized(c, c->fn)) { *completed = -1; return LAYER_ERROR; }
    *completed = slave_step(&n->protocol, t, h) == SLAVE_DONE; /* a refused step stays consistent: LAYER_DISCARD */
    return LAYER_OK;
}

/* ------------------------------------------------------------------ model exchange */
static size_t nx_of(const NativeInst* n) { return n->m->me ? n->m->me->nx : 0; }
static const char* first_nonfinite(Instance* c, const double* x, int der, char* name, size_t n_name);

size_t backend_nx(Instance* c) { return nx_of(NI(c)); }

LayerStatus backend_set_time(Instance* c, double t) {
    NativeInst* n = NI(c);
    if (n->m->set_time) n->m->set_time(n, t); /* the layer keeps the time (Instance.time) */
    NATIVE_DIRTY(n) = 1;
    return LAYER_OK;
}

LayerStatus backend_get_states(Instance* c, double* x) {
    NativeInst* n = NI(c);
    char name[300];
    if (uninitialized(c, c->fn)) return LAYER_ERROR;
    if (nx_of(n)) n->m->me->get_states(n, x);
    if (first_nonfinite(c, x, 0, name, sizeof name)) { /* never a NaN with OK */
        layer_logf(c, LAYER_DISCARD, "%s: %s: the state %s is not finite", c->fn, c->name, name);
        return LAYER_DISCARD;
    }
    return LAYER_OK;
}

/* the name of the first non-finite of x[0..nx) (a state, or with der: its derivative), or NULL */
static const char* first_nonfinite(Instance* c, const double* x, int der, char* name, size_t n_name) {
    NativeInst* n = NI(c);
    size_t nx = nx_of(n);
    for (size_t i = 0; i < nx; i++)
        if (!isfinite(x[i])) {
            const char* d = c->model->vars[T_REAL][n->der_vr + i].name; /* "der(state)" */
            if (der) snprintf(name, n_name, "%s = %g", d, x[i]);
            else snprintf(name, n_name, "%.*s = %g", (int)(strlen(d) - 5), d + 4, x[i]);
            return name;
        }
    return NULL;
}

LayerStatus backend_set_states(Instance* c, const double* x) {
    NativeInst* n = NI(c);
    char name[300];
    if (first_nonfinite(c, x, 0, name, sizeof name)) {
        layer_logf(c, LAYER_DISCARD, "%s: %s: the state %s is not finite (the states are kept)", c->fn,
                   c->name, name);
        return LAYER_DISCARD;
    }
    if (nx_of(n)) n->m->me->set_states(n, x);
    NATIVE_DIRTY(n) = 1;
    return LAYER_OK;
}

LayerStatus backend_derivatives(Instance* c, double* dx) {
    NativeInst* n = NI(c);
    size_t nx = nx_of(n);
    char name[300];
    if (!nx) return LAYER_OK;
    if (uninitialized(c, c->fn)) return LAYER_ERROR;
    if (n->m->me->refreshed && NATIVE_DIRTY(n)) {
        n->m->refresh(n);
        NATIVE_DIRTY(n) = 0;
    }
    n->m->me->derivatives(n, dx);
    if (first_nonfinite(c, dx, 1, name, sizeof name)) {
        layer_logf(c, LAYER_DISCARD, "%s: %s: %s at t=%g is not finite (states or inputs out of range)", c->fn,
                   c->name, name, c->time);
        return LAYER_DISCARD;
    }
    memcpy(&n->r[n->der_vr], dx, nx * sizeof(double)); /* der(...) as read by fmi2GetReal */
    return LAYER_OK;
}

LayerStatus backend_nominals(Instance* c, double* x) {
    for (size_t i = 0; i < nx_of(NI(c)); i++) x[i] = 1.0;
    return LAYER_OK;
}

LayerStatus backend_event(Instance* c, double* next) {
    NativeInst* n = NI(c);
    const NativeMe* me = n->m->me;
    if (uninitialized(c, c->fn)) return LAYER_ERROR;
    if (NATIVE_DIRTY(n)) {
        n->m->refresh(n);
        NATIVE_DIRTY(n) = 0;
    }
    if (me && me->event) me->event(n);
    *next = me && me->next_event ? me->next_event(n) : INFINITY;
    return LAYER_OK;
}

LayerStatus backend_completed_step(Instance* c, int* enter_event) {
    NativeInst* n = NI(c);
    const NativeMe* me = n->m->me;
    *enter_event = 0;
    if (uninitialized(c, c->fn)) return LAYER_ERROR;
    *enter_event = me && me->completed ? me->completed(n) : 0;
    return LAYER_OK;
}

/* ------------------------------------------------------------------ FMU states */
/* the slave's values and state; the time is the layer's (State.time, State.start_time) */
typedef struct {
    double *r, *state;
    int* iv;
    char** sv;
    size_t nr, ni, ns, n_state;
    int initialized;
    char* failure;
} NativeState;

void backend_state_free(void* state) {
    NativeState* s = state;
    if (!s) return;
    for (size_t i = 0; i < s->ns; i++) free(s->sv[i]);
    free(s->sv);
    free(s->r);
    free(s->state);
    free(s->iv);
    free(s->failure);
    free(s);
}

static NativeState* state_alloc(size_t nr, size_t ni, size_t ns, size_t n_state) {
    NativeState* s = calloc(1, sizeof *s);
    if (!s) return NULL;
    s->nr = nr; s->ni = ni; s->ns = ns; s->n_state = n_state;
    s->r = calloc(nr ? nr : 1, sizeof(double));
    s->state = calloc(n_state ? n_state : 1, sizeof(double));
    s->iv = calloc(ni ? ni : 1, sizeof(int));
    s->sv = calloc(ns ? ns : 1, sizeof(char*));
    if (!s->r || !s->state || !s->iv || !s->sv) { backend_state_free(s); return NULL; }
    return s;
}

void* backend_state_get(Instance* c, LayerStatus* st) {
    NativeInst* n = NI(c);
    NativeState* s = state_alloc(n->nr, n->ni, n->ns, n->n_state);
    *st = LAYER_ERROR;
    if (!s) return NULL;
    memcpy(s->r, n->r, n->nr * sizeof(double));
    memcpy(s->state, n->state, n->n_state * sizeof(double));
    memcpy(s->iv, n->iv, n->ni * sizeof(int));
    for (size_t i = 0; i < n->ns; i++)
        if (!(s->sv[i] = layer_strdup(n->sv[i]))) { backend_state_free(s); return NULL; }
    s->initialized = n->flags[SLAVE_INITIALIZED];
    s->failure = n->failure ? layer_strdup(n->failure) : NULL; /* a rolled-back instance forgets a later failure */
    *st = LAYER_OK;
    return s;
}

LayerStatus backend_state_set(Instance* c, void* state) {
    NativeInst* n = NI(c);
    NativeState* s = state;
    char msg[MSG_MAX], err[NATIVE_ERR] = "";
    if (s->nr != n->nr || s->ni != n->ni || s->ns != n->ns || !native_resize_state(n, s->n_state)) {
        snprintf(msg, sizeof msg, "%s: the FMU state holds %zu values, not %zu", c->name, s->nr, n->nr);
        native_fail(c, msg);
        return LAYER_ERROR;
    }
    for (size_t i = 0; i < n->ns; i++) {
        char* v = layer_strdup(s->sv[i]);
        if (!v) return LAYER_ERROR;
        free(n->sv[i]);
        n->sv[i] = v;
    }
    memcpy(n->r, s->r, n->nr * sizeof(double));
    memcpy(n->state, s->state, n->n_state * sizeof(double));
    memcpy(n->iv, s->iv, n->ni * sizeof(int));
    free(n->failure);
    n->failure = s->failure ? layer_strdup(s->failure) : NULL;
    n->flags[SLAVE_FAILED] = n->failure != NULL;
    n->flags[SLAVE_INITIALIZED] = (unsigned char)s->initialized;
    NATIVE_DIRTY(n) = 1;
    if (n->flags[SLAVE_INITIALIZED] && (!read_solver_step(c, err, sizeof err) || !n->m->init(n, 0, err, sizeof err))) {
        snprintf(msg, sizeof msg, "%s: %s", c->name, err);
        native_fail(c, msg);
        return LAYER_ERROR;
    }
    return LAYER_OK;
}

/* serialised: "CDLNAT2\0" | u64 nr, ni, ns, n_state | f64 r[nr] | i32 iv[ni] | f64 state[n_state] | u32 initialized |
 * f64 start_time | f64 time | per string u32 length, bytes | u32 failure length (0xffffffff: none), bytes. The two
 * times are the layer's (its own header has them too, and restores them): written for the format's sake. */
static const char NAT_MAGIC[8] = {'C', 'D', 'L', 'N', 'A', 'T', '2', 0};

LayerStatus backend_state_to_bytes(Instance* c, const State* state, unsigned char** data, size_t* n) {
    (void)c;
    const NativeState* s = state->data;
    size_t total = 8 + 32 + 8 * s->nr + 4 * s->ni + 8 * s->n_state + 4 + 16 + 4;
    for (size_t i = 0; i < s->ns; i++) total += 4 + strlen(s->sv[i]);
    if (s->failure) total += strlen(s->failure);
    unsigned char* p = malloc(total);
    *data = p;
    *n = 0;
    if (!p) return LAYER_ERROR;
    uint64_t counts[4] = {s->nr, s->ni, s->ns, s->n_state};
    memcpy(p, NAT_MAGIC, 8); p += 8;
    memcpy(p, counts, 32); p += 32;
    memcpy(p, s->r, 8 * s->nr); p += 8 * s->nr;
    for (size_t i = 0; i < s->ni; i++) { int32_t v = s->iv[i]; memcpy(p, &v, 4); p += 4; }
    memcpy(p, s->state, 8 * s->n_state); p += 8 * s->n_state;
    uint32_t init = (uint32_t)s->initialized;
    memcpy(p, &init, 4); p += 4;
    memcpy(p, &state->start_time, 8); p += 8;
    memcpy(p, &state->time, 8); p += 8;
    for (size_t i = 0; i < s->ns; i++) {
        uint32_t len = (uint32_t)strlen(s->sv[i]);
        memcpy(p, &len, 4); p += 4;
        memcpy(p, s->sv[i], len); p += len;
    }
    uint32_t flen = s->failure ? (uint32_t)strlen(s->failure) : 0xffffffffu;
    memcpy(p, &flen, 4); p += 4;
    if (s->failure) { memcpy(p, s->failure, flen); p += flen; }
    *n = total;
    return LAYER_OK;
}

void* backend_state_from_bytes(Instance* c, const unsigned char* data, size_t size, LayerStatus* st) {
    NativeInst* n = NI(c);
    char msg[MSG_MAX];
    *st = LAYER_ERROR;
    const unsigned char* p = data;
    const unsigned char* end = data + size;
    uint64_t counts[4];
    if (size < 40 || memcmp(p, NAT_MAGIC, 8) != 0) goto bad;
    memcpy(counts, p + 8, 32);
    p += 40;
    if (counts[0] != n->nr || counts[1] != n->ni || counts[2] != n->ns || counts[3] > (1u << 26)) {
        snprintf(msg, sizeof msg, "%s: the FMU state holds %llu values, not %zu", c->name, (unsigned long long)counts[0],
                 n->nr);
        layer_log(c, LAYER_ERROR, "logStatusError", msg);
        return NULL;
    }
    size_t n_state = (size_t)counts[3];
    if ((size_t)(end - p) < 8 * n->nr + 4 * n->ni + 8 * n_state + 20) goto bad;
    NativeState* s = state_alloc(n->nr, n->ni, n->ns, n_state);
    if (!s) return NULL;
    memcpy(s->r, p, 8 * n->nr); p += 8 * n->nr;
    for (size_t i = 0; i < n->ni; i++) { int32_t v; memcpy(&v, p, 4); s->iv[i] = v; p += 4; }
    memcpy(s->state, p, 8 * n_state); p += 8 * n_state;
    uint32_t init;
    memcpy(&init, p, 4); p += 4;
    s->initialized = init != 0;
    p += 16; /* the times: the layer's header restores them */
    for (size_t i = 0; i < n->ns; i++) {
        uint32_t len;
        if ((size_t)(end - p) < 4) { backend_state_free(s); goto bad; }
        memcpy(&len, p, 4); p += 4;
        if ((size_t)(end - p) < len) { backend_state_free(s); goto bad; }
        s->sv[i] = malloc(len + 1);
        if (!s->sv[i]) { backend_state_free(s); return NULL; }
        memcpy(s->sv[i], p, len);
        s->sv[i][len] = 0;
        p += len;
    }
    uint32_t flen;
    if ((size_t)(end - p) < 4) { backend_state_free(s); goto bad; }
    memcpy(&flen, p, 4); p += 4;
    if (flen != 0xffffffffu) {
        if ((size_t)(end - p) < flen) { backend_state_free(s); goto bad; }
        s->failure = malloc(flen + 1);
        if (!s->failure) { backend_state_free(s); return NULL; }
        memcpy(s->failure, p, flen);
        s->failure[flen] = 0;
        p += flen;
    }
    if (p != end) { backend_state_free(s); goto bad; }
    *st = LAYER_OK;
    return s;
bad:
    snprintf(msg, sizeof msg, "%s: the serialised state is not a state of this native FMU", c->name);
    layer_log(c, LAYER_ERROR, "logStatusError", msg);
    return NULL;
}
