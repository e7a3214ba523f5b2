/*
 * cdl-fmu's FMI 2.0 front: the FMI 2.0 functions (co-simulation and model exchange) of every FMU of ours, over
 * the version-independent part of the layer (layer.c, and calls.c: what the functions do) and a backend
 * (backend_python.c: a PythonFMU slave; backend_native.c: equations compiled from C). See layer.h.
 *
 * Every FMI 2.0 rule a host relies on is checked here, before the backend sees a call: the
 * per-instance state machine, value references and their types against the modelDescription
 * (resources/cdlfmu_layer.txt), causality and variability, NULL pointers, step sizes and time,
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

#define ENTER(comp, fname) LAYER_ENTER(comp, fname, fmi2Error)
#define CS_ONLY()                                                                                                 \
    if (!call_cs_only(c, FN)) return fmi2Error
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
    fmi2CallbackFunctions* host = malloc(sizeof *host);
    if (!host) return NULL;
    *host = cb;
    /* a resource location that is not a folder: the resources next to the binary (hosts pass odd URIs) */
    return call_instantiate("fmi2Instantiate", name, fmuResourceLocation, 1, "GUID", fmuGUID,
                            fmuType == fmi2ModelExchange, instance_log, host, visible != fmi2False,
                            loggingOn != fmi2False);
}
void fmi2FreeInstance(fmi2Component comp) {
    Instance* c = layer_checked(comp);
    if (layer_trace_on()) fprintf(stderr, "cdl-fmu: fmi2FreeInstance(%p)%s\n", (void*)comp, c ? "" : " unknown instance");
    if (c) call_free_instance(c);
}
fmi2Status fmi2SetDebugLogging(fmi2Component comp, fmi2Boolean loggingOn, size_t nCategories,
                               const fmi2String categories[]) {
    ENTER(comp, "fmi2SetDebugLogging");
    return call_set_debug_logging(c, FN, loggingOn != fmi2False, nCategories, categories);
}
fmi2Status fmi2SetupExperiment(fmi2Component comp, fmi2Boolean toleranceDefined, fmi2Real tolerance,
                               fmi2Real startTime, fmi2Boolean stopTimeDefined, fmi2Real stopTime) {
    ENTER(comp, "fmi2SetupExperiment");
    return call_setup(c, FN, toleranceDefined != fmi2False, tolerance, startTime, stopTimeDefined != fmi2False, stopTime);
}
fmi2Status fmi2EnterInitializationMode(fmi2Component comp) {
    ENTER(comp, "fmi2EnterInitializationMode");
    return call_enter_init(c, FN);
}
fmi2Status fmi2ExitInitializationMode(fmi2Component comp) {
    ENTER(comp, "fmi2ExitInitializationMode");
    return call_exit_init(c, FN);
}
fmi2Status fmi2Terminate(fmi2Component comp) {
    ENTER(comp, "fmi2Terminate");
    return call_terminate(c, FN);
}
fmi2Status fmi2Reset(fmi2Component comp) {
    ENTER(comp, "fmi2Reset");
    return call_reset(c);
}
/* ------------------------------------------------------------------ FMI: get and set */
fmi2Status fmi2GetReal(fmi2Component comp, const fmi2ValueReference vr[], size_t nvr, fmi2Real value[]) {
    ENTER(comp, "fmi2GetReal");
    return call_get(c, FN, T_REAL, vr, nvr, value);
}
fmi2Status fmi2GetInteger(fmi2Component comp, const fmi2ValueReference vr[], size_t nvr, fmi2Integer value[]) {
    ENTER(comp, "fmi2GetInteger");
    return call_get(c, FN, T_INTEGER, vr, nvr, value);
}
fmi2Status fmi2GetBoolean(fmi2Component comp, const fmi2ValueReference vr[], size_t nvr, fmi2Boolean value[]) {
    ENTER(comp, "fmi2GetBoolean");
    return call_get(c, FN, T_BOOLEAN, vr, nvr, value);
}
fmi2Status fmi2GetString(fmi2Component comp, const fmi2ValueReference vr[], size_t nvr, fmi2String value[]) {
    ENTER(comp, "fmi2GetString");
    return call_get(c, FN, T_STRING, vr, nvr, (void*)value);
}
fmi2Status fmi2SetReal(fmi2Component comp, const fmi2ValueReference vr[], size_t nvr, const fmi2Real value[]) {
    ENTER(comp, "fmi2SetReal");
    return call_set(c, FN, T_REAL, vr, nvr, value);
}
fmi2Status fmi2SetInteger(fmi2Component comp, const fmi2ValueReference vr[], size_t nvr, const fmi2Integer value[]) {
    ENTER(comp, "fmi2SetInteger");
    return call_set(c, FN, T_INTEGER, vr, nvr, value);
}
fmi2Status fmi2SetBoolean(fmi2Component comp, const fmi2ValueReference vr[], size_t nvr, const fmi2Boolean value[]) {
    ENTER(comp, "fmi2SetBoolean");
    return call_set(c, FN, T_BOOLEAN, vr, nvr, value);
}
fmi2Status fmi2SetString(fmi2Component comp, const fmi2ValueReference vr[], size_t nvr, const fmi2String value[]) {
    ENTER(comp, "fmi2SetString");
    return call_set(c, FN, T_STRING, vr, nvr, value);
}
/* ------------------------------------------------------------------ FMI: co-simulation */
fmi2Status fmi2DoStep(fmi2Component comp, fmi2Real t, fmi2Real h, fmi2Boolean noSetFMUStatePriorToCurrentPoint) {
    ENTER(comp, "fmi2DoStep");
    (void)noSetFMUStatePriorToCurrentPoint;
    return call_do_step(c, FN, t, h);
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
fmi2Status fmi2EnterEventMode(fmi2Component comp) {
    ENTER(comp, "fmi2EnterEventMode");
    return call_enter_event_mode(c, FN);
}
fmi2Status fmi2NewDiscreteStates(fmi2Component comp, fmi2EventInfo* eventInfo) {
    ENTER(comp, "fmi2NewDiscreteStates");
    double next;
    fmi2Status st = call_event_update(c, FN, eventInfo ? NULL : "NULL eventInfo", &next);
    if (!eventInfo) return st;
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
    return call_enter_continuous_time(c, FN);
}
fmi2Status fmi2CompletedIntegratorStep(fmi2Component comp, fmi2Boolean noSetFMUStatePriorToCurrentPoint,
                                       fmi2Boolean* enterEventMode, fmi2Boolean* terminateSimulation) {
    ENTER(comp, "fmi2CompletedIntegratorStep");
    (void)noSetFMUStatePriorToCurrentPoint;
    const char* missing = !enterEventMode ? "NULL enterEventMode" : !terminateSimulation ? "NULL terminateSimulation" : NULL;
    int enter = 0;
    fmi2Status st = call_completed_step(c, FN, missing, &enter);
    if (missing) return st;
    *enterEventMode = enter ? fmi2True : fmi2False;
    *terminateSimulation = fmi2False;
    return st;
}
fmi2Status fmi2SetTime(fmi2Component comp, fmi2Real time) {
    ENTER(comp, "fmi2SetTime");
    return call_set_time(c, FN, time);
}
fmi2Status fmi2SetContinuousStates(fmi2Component comp, const fmi2Real x[], size_t nx) {
    ENTER(comp, "fmi2SetContinuousStates");
    return call_set_states(c, FN, "nx", x, nx);
}
fmi2Status fmi2GetDerivatives(fmi2Component comp, fmi2Real derivatives[], size_t nx) {
    ENTER(comp, "fmi2GetDerivatives");
    return call_get_derivatives(c, FN, "nx", derivatives, nx);
}
fmi2Status fmi2GetEventIndicators(fmi2Component comp, fmi2Real eventIndicators[], size_t ni) {
    ENTER(comp, "fmi2GetEventIndicators");
    return call_get_event_indicators(c, FN, "ni", eventIndicators, ni);
}
fmi2Status fmi2GetContinuousStates(fmi2Component comp, fmi2Real x[], size_t nx) {
    ENTER(comp, "fmi2GetContinuousStates");
    return call_get_states(c, FN, "nx", x, nx);
}
fmi2Status fmi2GetNominalsOfContinuousStates(fmi2Component comp, fmi2Real x_nominal[], size_t nx) {
    ENTER(comp, "fmi2GetNominalsOfContinuousStates");
    return call_get_nominals(c, FN, "nx", x_nominal, nx);
}
/* ------------------------------------------------------------------ FMI: FMU states */
fmi2Status fmi2GetFMUstate(fmi2Component comp, fmi2FMUstate* FMUstate) {
    ENTER(comp, "fmi2GetFMUstate");
    return call_get_fmu_state(c, FN, FMUstate);
}
fmi2Status fmi2SetFMUstate(fmi2Component comp, fmi2FMUstate FMUstate) {
    ENTER(comp, "fmi2SetFMUstate");
    return call_set_fmu_state(c, FN, FMUstate);
}
fmi2Status fmi2FreeFMUstate(fmi2Component comp, fmi2FMUstate* FMUstate) {
    ENTER(comp, "fmi2FreeFMUstate");
    return call_free_fmu_state(c, FN, FMUstate);
}
fmi2Status fmi2SerializedFMUstateSize(fmi2Component comp, fmi2FMUstate FMUstate, size_t* size) {
    ENTER(comp, "fmi2SerializedFMUstateSize");
    return call_serialized_size(c, FN, FMUstate, size);
}
fmi2Status fmi2SerializeFMUstate(fmi2Component comp, fmi2FMUstate FMUstate, fmi2Byte serializedState[], size_t size) {
    ENTER(comp, "fmi2SerializeFMUstate");
    return call_serialize(c, FN, "fmi2SerializedFMUstateSize", FMUstate, (unsigned char*)serializedState, size);
}
fmi2Status fmi2DeSerializeFMUstate(fmi2Component comp, const fmi2Byte serializedState[], size_t size,
                                   fmi2FMUstate* FMUstate) {
    ENTER(comp, "fmi2DeSerializeFMUstate");
    return call_deserialize(c, FN, (const unsigned char*)serializedState, size, FMUstate);
}
