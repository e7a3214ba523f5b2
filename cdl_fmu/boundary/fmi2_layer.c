/*
 * cdl-fmu's FMI 2.0 front: the FMI 2.0 functions (co-simulation and model exchange) of every FMU of ours, over
 * the version-independent part of the layer (layer.c) and a backend (backend_python.c: a PythonFMU slave;
 * backend_native.c: equations compiled from C). See layer.h.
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
 * Portable C for Linux (and other POSIX systems) and Windows (mingw-w64 or MSVC).
 */
#if defined(_WIN32)
#define __USE_MINGW_ANSI_STDIO 1 /* C99 printf (%zu, two-digit exponents) with mingw-w64 */
#endif
#include <float.h>
#include <math.h>
#include <stdarg.h>
#include <stdint.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#include "fmi2Functions.h"
#include "layer.h"

/* Log to the host: user text is always an argument of "%s", never the format. */
static void host_log(const fmi2CallbackFunctions* cb, const char* instance, fmi2Status status, const char* category,
                     const char* text) {
    if (cb && cb->logger) cb->logger(cb->componentEnvironment, instance ? instance : "", status,
                                     category ? category : "logAll", "%s", text ? text : "");
}

/* an instance's messages to the host, through the callbacks it was instantiated with (Instance.host) */
static void instance_log(const Instance* c, LayerStatus status, const char* category, const char* text) {
    host_log((const fmi2CallbackFunctions*)c->host, c->name, (fmi2Status)status, category, text);
}

#define ENTER(comp, fn)                                                                         \
    Instance* c = layer_checked(comp);                                                                \
    if (layer_trace_on()) fprintf(stderr, "cdl-fmu: %s(%p)%s%s\n", fn, (void*)(comp), c ? " " : " unknown instance", \
                            c ? layer_state_names[c->state] : "");                                     \
    if (!c) return fmi2Error; /* NULL, freed or foreign: nothing to log to */                   \
    static const char* const FN = fn;                                                           \
    (void)FN
#define M(s) (1u << (s))
/* FMI 2.0 lists getters from initialization mode on; hosts such as ecos read (start) values right
 * after instantiation, so that is answered too */
#define GETTABLE (M(S_INSTANTIATED) | M(S_INIT) | M(S_STEP_COMPLETE) | M(S_STEP_FAILED) | M(S_TERMINATED) | M(S_ERROR) | \
                  M(S_EVENT) | M(S_CONT))
#define STATEFUL GETTABLE
/* An instance of the interface a call belongs to (logged as a usage error otherwise). */
#define ME_ONLY()                                                                                                 \
    if (!me_instance(c, FN)) return fmi2Error
#define CS_ONLY()                                                                                                 \
    if (c->me) return layer_fail(c, "%s: this instance was instantiated for model exchange (co-simulation calls are "  \
                           "not allowed)", FN)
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
    if (fmuType != fmi2CoSimulation && fmuType != fmi2ModelExchange) {
        host_log(&cb, name, fmi2Error, "logStatusError", "fmi2Instantiate: fmuType is neither fmi2ModelExchange nor "
                 "fmi2CoSimulation");
        return NULL;
    }
    char err[MSG_MAX] = "";
    char* resources = layer_uri_to_path(fmuResourceLocation);
    if (!layer_is_dir(resources)) {
        char* beside = layer_resources_next_to_library();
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
    fmi2CallbackFunctions* host = malloc(sizeof *host);
    if (host) *host = cb;
    Instance* c = host ? layer_instance_new(name, resources, instance_log, host, visible != fmi2False,
                                            loggingOn != fmi2False) : NULL;
    if (!c) { free(host); free(resources); return NULL; }
    if (!layer_model_read(&c->model, resources, err, sizeof err)) {
        host_log(&cb, name, fmi2Error, "logStatusError", err);
        layer_instance_free(c);
        return NULL;
    }
    if (!fmuGUID || strcmp(fmuGUID, c->model.guid) != 0) {
        snprintf(err, sizeof err, "fmi2Instantiate: GUID '%s' is not this FMU's (%s)", fmuGUID ? fmuGUID : "(NULL)",
                 c->model.guid);
        host_log(&cb, name, fmi2Error, "logStatusError", err);
        layer_instance_free(c);
        return NULL;
    }
    if (fmuType == fmi2ModelExchange && !c->model.me) {
        host_log(&cb, name, fmi2Error, "logStatusError", "fmi2Instantiate: this FMU supports co-simulation only (its "
                 "modelDescription declares no ModelExchange)");
        layer_instance_free(c);
        return NULL;
    }
    c->me = fmuType == fmi2ModelExchange;
    if (!layer_backend_ready(&c->model, err, sizeof err)) {
        host_log(&cb, name, fmi2Error, "logStatusError", err);
        layer_instance_free(c);
        return NULL;
    }
    if (backend_create(c) >= fmi2Error || !c->slave) {
        backend_destroy(c);
        layer_instance_free(c);
        return NULL;
    }
    if (!layer_register(c)) {
        backend_destroy(c);
        layer_instance_free(c);
        return NULL;
    }
    if (layer_trace_on()) fprintf(stderr, "cdl-fmu: fmi2Instantiate(%s) -> %p (resources %s)\n", name, (void*)c,
                                  c->resources);
    return c;
}
static void free_strings(Instance* c) {
    for (size_t i = 0; i < c->n_strings; i++) free(c->strings[i]);
    free(c->strings);
    c->strings = NULL;
    c->n_strings = 0;
}
void fmi2FreeInstance(fmi2Component comp) {
    Instance* c = layer_checked(comp);
    if (layer_trace_on()) fprintf(stderr, "cdl-fmu: fmi2FreeInstance(%p)%s\n", (void*)comp, c ? "" : " unknown instance");
    if (!c) return;
    layer_unregister(c);
    backend_destroy(c);
    free_strings(c);
    layer_instance_free(c);
}
fmi2Status fmi2SetDebugLogging(fmi2Component comp, fmi2Boolean loggingOn, size_t nCategories,
                               const fmi2String categories[]) {
    ENTER(comp, "fmi2SetDebugLogging");
    if (nCategories > 0 && !categories) return layer_fail(c, "%s: NULL categories with nCategories = %zu", FN, nCategories);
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
    if (!layer_in_state(c, FN, M(S_INSTANTIATED))) return fmi2Error;
    if (!isfinite(startTime)) return layer_fail(c, "%s: startTime %g is not finite", FN, startTime);
    if (stopTimeDefined && !(stopTime >= startTime)) return layer_fail(c, "%s: stopTime %g is before startTime %g", FN, stopTime, startTime);
    if (toleranceDefined && !(tolerance > 0)) return layer_fail(c, "%s: tolerance %g is not positive", FN, tolerance);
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
    if (!layer_in_state(c, FN, M(S_INSTANTIATED))) return fmi2Error;
    fmi2Status st = lifecycle(c, backend_enter_init(c));
    if (st < fmi2Error) c->state = S_INIT;
    return st;
}
fmi2Status fmi2ExitInitializationMode(fmi2Component comp) {
    ENTER(comp, "fmi2ExitInitializationMode");
    if (!layer_in_state(c, FN, M(S_INIT))) return fmi2Error;
    fmi2Status st = lifecycle(c, backend_exit_init(c));
    if (st < fmi2Error) c->state = c->me ? S_EVENT : S_STEP_COMPLETE; /* model exchange: in event mode (FMI 2.0, 3.2.3) */
    return st;
}
fmi2Status fmi2Terminate(fmi2Component comp) {
    ENTER(comp, "fmi2Terminate");
    if (!layer_in_state(c, FN, M(S_STEP_COMPLETE) | M(S_STEP_FAILED) | M(S_EVENT) | M(S_CONT))) return fmi2Error;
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
    /* safe values in every output slot on any error, so that a host ignoring the status never reads garbage */
    if (!layer_in_state(c, fn, GETTABLE) || !layer_check_vrs(c, fn, type, vr, nvr, out, 0)) {
        blank(type, out, nvr);
        return fmi2Error;
    }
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
    if (!layer_in_state(c, fn, M(S_INSTANTIATED) | M(S_INIT) | M(S_STEP_COMPLETE) | M(S_EVENT) | M(S_CONT))) return fmi2Error;
    if (!layer_check_vrs(c, fn, type, vr, nvr, in, 1)) return fmi2Error;
    if (nvr == 0) return fmi2OK;
    if (type == T_STRING)
        for (size_t i = 0; i < nvr; i++)
            if (!((const fmi2String*)in)[i])
                return layer_fail(c, "%s: NULL string for '%s'", fn, c->model.vars[T_STRING][vr[i]].name);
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
    if (!layer_in_state(c, FN, M(S_STEP_COMPLETE))) return fmi2Error;
    if (!isfinite(t)) return layer_fail(c, "%s: currentCommunicationPoint %g is not finite", FN, t);
    if (!(h > 0) || !isfinite(h)) return layer_fail(c, "%s: communicationStepSize %g must be positive and finite", FN, h);
    if (c->time_known) {
        double tol = 1e-3 * h + 64 * DBL_EPSILON * fabs(t);
        if (fabs(t - c->time) > tol)
            return layer_fail(c, "%s: currentCommunicationPoint %.17g is not the end of the previous step, %.17g (time %s)",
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
    return layer_fail(c, "%s: steps are synchronous; there is no step in progress", FN);
}
fmi2Status fmi2SetRealInputDerivatives(fmi2Component comp, const fmi2ValueReference vr[], size_t nvr,
                                       const fmi2Integer order[], const fmi2Real value[]) {
    ENTER(comp, "fmi2SetRealInputDerivatives");
    CS_ONLY();
    (void)vr; (void)nvr; (void)order; (void)value;
    return layer_fail(c, "%s: not supported (canInterpolateInputs is false)", FN);
}
fmi2Status fmi2GetRealOutputDerivatives(fmi2Component comp, const fmi2ValueReference vr[], size_t nvr,
                                        const fmi2Integer order[], fmi2Real value[]) {
    ENTER(comp, "fmi2GetRealOutputDerivatives");
    CS_ONLY();
    (void)vr; (void)nvr; (void)order; (void)value;
    return layer_fail(c, "%s: not supported (maxOutputDerivativeOrder is 0)", FN);
}
fmi2Status fmi2GetDirectionalDerivative(fmi2Component comp, const fmi2ValueReference vUnknown_ref[], size_t nUnknown,
                                        const fmi2ValueReference vKnown_ref[], size_t nKnown,
                                        const fmi2Real dvKnown[], fmi2Real dvUnknown[]) {
    ENTER(comp, "fmi2GetDirectionalDerivative");
    (void)vUnknown_ref; (void)nUnknown; (void)vKnown_ref; (void)nKnown; (void)dvKnown; (void)dvUnknown;
    return layer_fail(c, "%s: not supported (providesDirectionalDerivative is false)", FN);
}
fmi2Status fmi2GetStatus(fmi2Component comp, const fmi2StatusKind s, fmi2Status* value) {
    ENTER(comp, "fmi2GetStatus");
    CS_ONLY();
    if (!value) return layer_fail(c, "%s: NULL value", FN);
    if (s == fmi2DoStepStatus) { *value = c->state == S_STEP_FAILED ? fmi2Discard : fmi2OK; return fmi2OK; }
    layer_logf(c, fmi2Discard, "%s: status kind %d is not available", FN, (int)s);
    return fmi2Discard;
}
fmi2Status fmi2GetRealStatus(fmi2Component comp, const fmi2StatusKind s, fmi2Real* value) {
    ENTER(comp, "fmi2GetRealStatus");
    CS_ONLY();
    if (!value) return layer_fail(c, "%s: NULL value", FN);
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
    if (!value) return layer_fail(c, "%s: NULL value", FN);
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
        layer_fail(c, "%s: %s = %zu, but this FMU has %zu", fn, what, n, expected);
        return 0;
    }
    if (n && !p) {
        layer_fail(c, "%s: NULL array with %s = %zu", fn, what, n);
        return 0;
    }
    return 1;
}
/* whether the instance was instantiated for model exchange (a usage error, logged, if not) */
static int me_instance(Instance* c, const char* fn) {
    if (c->me) return 1;
    layer_fail(c, "%s: this instance was instantiated for co-simulation (model-exchange calls are not allowed)", fn);
    return 0;
}

/* what every model-exchange call on the nx continuous states checks: the interface, the state, nx and the array */
static int me_vector_call(Instance* c, const char* fn, unsigned states, const void* x, size_t nx) {
    return me_instance(c, fn) && layer_in_state(c, fn, states) && check_vector(c, fn, "nx", x, nx, backend_nx(c));
}

static fmi2Status me_status(Instance* c, fmi2Status st) {
    if (st >= fmi2Error) { c->state = S_ERROR; return fmi2Error; }
    return st;
}
fmi2Status fmi2EnterEventMode(fmi2Component comp) {
    ENTER(comp, "fmi2EnterEventMode");
    ME_ONLY();
    if (!layer_in_state(c, FN, M(S_EVENT) | M(S_CONT))) return fmi2Error;
    c->state = S_EVENT;
    return fmi2OK;
}
fmi2Status fmi2NewDiscreteStates(fmi2Component comp, fmi2EventInfo* eventInfo) {
    ENTER(comp, "fmi2NewDiscreteStates");
    ME_ONLY();
    if (!layer_in_state(c, FN, M(S_EVENT))) return fmi2Error;
    if (!eventInfo) return layer_fail(c, "%s: NULL eventInfo", FN);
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
    if (!layer_in_state(c, FN, M(S_EVENT))) return fmi2Error;
    c->state = S_CONT;
    return fmi2OK;
}
fmi2Status fmi2CompletedIntegratorStep(fmi2Component comp, fmi2Boolean noSetFMUStatePriorToCurrentPoint,
                                       fmi2Boolean* enterEventMode, fmi2Boolean* terminateSimulation) {
    ENTER(comp, "fmi2CompletedIntegratorStep");
    (void)noSetFMUStatePriorToCurrentPoint;
    ME_ONLY();
    if (!layer_in_state(c, FN, M(S_CONT))) return fmi2Error;
    if (!enterEventMode || !terminateSimulation)
        return layer_fail(c, "%s: NULL %s", FN, enterEventMode ? "terminateSimulation" : "enterEventMode");
    int enter = 0;
    fmi2Status st = me_status(c, backend_completed_step(c, &enter));
    *enterEventMode = enter && st < fmi2Error ? fmi2True : fmi2False;
    *terminateSimulation = fmi2False;
    return st;
}
fmi2Status fmi2SetTime(fmi2Component comp, fmi2Real time) {
    ENTER(comp, "fmi2SetTime");
    ME_ONLY();
    if (!layer_in_state(c, FN, M(S_EVENT) | M(S_CONT))) return fmi2Error;
    if (!isfinite(time)) return layer_fail(c, "%s: time %g is not finite", FN, time);
    fmi2Status st = me_status(c, backend_set_time(c, time));
    if (st < fmi2Error) {
        c->time = time;
        c->time_known = 1;
    }
    return st;
}
fmi2Status fmi2SetContinuousStates(fmi2Component comp, const fmi2Real x[], size_t nx) {
    ENTER(comp, "fmi2SetContinuousStates");
    if (!me_vector_call(c, FN, M(S_CONT), x, nx)) return fmi2Error;
    return nx ? me_status(c, backend_set_states(c, x)) : fmi2OK;
}
fmi2Status fmi2GetDerivatives(fmi2Component comp, fmi2Real derivatives[], size_t nx) {
    ENTER(comp, "fmi2GetDerivatives");
    if (!me_vector_call(c, FN, M(S_EVENT) | M(S_CONT) | M(S_TERMINATED), derivatives, nx)) return fmi2Error;
    return nx ? me_status(c, backend_derivatives(c, derivatives)) : fmi2OK;
}
fmi2Status fmi2GetEventIndicators(fmi2Component comp, fmi2Real eventIndicators[], size_t ni) {
    ENTER(comp, "fmi2GetEventIndicators");
    ME_ONLY();
    if (!layer_in_state(c, FN, M(S_INIT) | M(S_EVENT) | M(S_CONT) | M(S_TERMINATED))) return fmi2Error;
    /* numberOfEventIndicators="0": the samples and the W_bar window are time events, nothing crosses zero */
    if (!check_vector(c, FN, "ni", eventIndicators, ni, 0)) return fmi2Error;
    return fmi2OK;
}
fmi2Status fmi2GetContinuousStates(fmi2Component comp, fmi2Real x[], size_t nx) {
    ENTER(comp, "fmi2GetContinuousStates");
    if (!me_vector_call(c, FN, M(S_EVENT) | M(S_CONT) | M(S_TERMINATED), x, nx)) return fmi2Error;
    return nx ? me_status(c, backend_get_states(c, x)) : fmi2OK;
}
fmi2Status fmi2GetNominalsOfContinuousStates(fmi2Component comp, fmi2Real x_nominal[], size_t nx) {
    ENTER(comp, "fmi2GetNominalsOfContinuousStates");
    if (!me_vector_call(c, FN, M(S_INSTANTIATED) | M(S_INIT) | M(S_EVENT) | M(S_CONT) | M(S_TERMINATED), x_nominal, nx)) return fmi2Error;
    return nx ? me_status(c, backend_nominals(c, x_nominal)) : fmi2OK;
}
fmi2Status fmi2GetFMUstate(fmi2Component comp, fmi2FMUstate* FMUstate) {
    ENTER(comp, "fmi2GetFMUstate");
    if (!FMUstate) return layer_fail(c, "%s: NULL FMUstate pointer", FN);
    if (!layer_in_state(c, FN, STATEFUL)) return fmi2Error;
    State* s = NULL;
    if (*FMUstate) {
        s = layer_own_state(c, FN, *FMUstate); /* a previous state of ours is reused */
        if (!s) return fmi2Error;
    }
    LayerStatus st = LAYER_OK;
    void* data = backend_state_get(c, &st);
    if (data && st < fmi2Error)
        st = layer_state_store(c, s, data, c->state, c->time, c->time_known, c->start_time, FMUstate);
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
    if (!layer_in_state(c, FN, STATEFUL)) return fmi2Error;
    State* s = layer_own_state(c, FN, FMUstate);
    if (!s) return fmi2Error;
    if (!s->data) return layer_fail(c, "%s: the FMU state is empty", FN);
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
    State* s = layer_own_state(c, FN, *FMUstate);
    if (!s) return fmi2Error;
    layer_state_delete(s);
    *FMUstate = NULL;
    return fmi2OK;
}
fmi2Status fmi2SerializedFMUstateSize(fmi2Component comp, fmi2FMUstate FMUstate, size_t* size) {
    ENTER(comp, "fmi2SerializedFMUstateSize");
    if (!size) return layer_fail(c, "%s: NULL size", FN);
    if (!layer_in_state(c, FN, STATEFUL)) return fmi2Error;
    State* s = layer_own_state(c, FN, FMUstate);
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
        if (st >= fmi2Error || !s->blob) { c->state = S_ERROR; return fmi2Error; }
    }
    *size = s->blob_size;
    return fmi2OK;
}
fmi2Status fmi2SerializeFMUstate(fmi2Component comp, fmi2FMUstate FMUstate, fmi2Byte serializedState[], size_t size) {
    ENTER(comp, "fmi2SerializeFMUstate");
    if (!serializedState) return layer_fail(c, "%s: NULL buffer", FN);
    State* s = layer_own_state(c, FN, FMUstate);
    if (!s) return fmi2Error;
    if (!s->blob) {
        size_t need;
        fmi2Status st = fmi2SerializedFMUstateSize(comp, FMUstate, &need);
        if (st >= fmi2Error) return st;
    }
    if (size < s->blob_size)
        return layer_fail(c, "%s: the buffer holds %zu bytes; fmi2SerializedFMUstateSize asks for %zu", FN, size, s->blob_size);
    memcpy(serializedState, s->blob, s->blob_size); /* never more than the state: no over-read */
    return fmi2OK;
}
fmi2Status fmi2DeSerializeFMUstate(fmi2Component comp, const fmi2Byte serializedState[], size_t size,
                                   fmi2FMUstate* FMUstate) {
    ENTER(comp, "fmi2DeSerializeFMUstate");
    if (!FMUstate) return layer_fail(c, "%s: NULL FMUstate pointer", FN);
    if (!serializedState && size) return layer_fail(c, "%s: NULL buffer", FN);
    if (!layer_in_state(c, FN, STATEFUL)) return fmi2Error;
    const unsigned char* p = (const unsigned char*)serializedState;
    size_t glen = strlen(c->model.guid);
    size_t head = 8 + 4 + glen + 4 + 4 + 8 + 8 + 8;
    if (size < head + 8 || memcmp(p, LAYER_BLOB_MAGIC, 8) != 0)
        return layer_fail(c, "%s: %zu bytes are not a serialised state of a cdl-fmu FMU", FN, size);
    if (layer_get_u32(p + 8) != glen || memcmp(p + 12, c->model.guid, glen) != 0)
        return layer_fail(c, "%s: the serialised state belongs to another FMU", FN);
    const unsigned char* q = p + 12 + glen;
    uint32_t fsm = layer_get_u32(q), time_known = layer_get_u32(q + 4);
    double t, t0;
    memcpy(&t, q + 8, 8);
    memcpy(&t0, q + 16, 8);
    uint64_t n = layer_get_u64(q + 24);
    if (n != size - head - 8) return layer_fail(c, "%s: the serialised state is truncated or padded (%zu bytes)", FN, size);
    if (layer_fnv1a(p, size - 8) != layer_get_u64(p + size - 8)) return layer_fail(c, "%s: the serialised state is corrupted (checksum)", FN);
    if (fsm > S_CONT) return layer_fail(c, "%s: the serialised state is corrupted", FN);
    State* s = NULL;
    if (*FMUstate) {
        s = layer_own_state(c, FN, *FMUstate);
        if (!s) return fmi2Error;
    }
    LayerStatus st = LAYER_OK;
    void* data = backend_state_from_bytes(c, p + head, (size_t)n, &st);
    if (data && st < fmi2Error)
        st = layer_state_store(c, s, data, (FsmState)fsm, t, (int)time_known, t0, FMUstate);
    else if (data)
        backend_state_free(data);
    if (st >= fmi2Error || !data) { c->state = S_ERROR; return fmi2Error; }
    return st;
}
