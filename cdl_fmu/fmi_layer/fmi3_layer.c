/*
 * cdl-fmu's FMI 3.0 front: the FMI 3.0 functions (co-simulation and model exchange) of the native FMUs, over the
 * same parts as the FMI 2.0 front (layer.c, calls.c) and the same backend. See layer.h.
 *
 * What is FMI 3.0's own is here: its signatures and types (fmi3Boolean is a C bool, the layer's booleans are
 * ints), the logMessage callback, the instantiation token, a resource path that must exist, the arrays (an array's
 * value reference addresses its elements, which are consecutive values of the layer's table, in row-major order:
 * the configuration file's "array" lines), the independent variable `time`, fmi3DoStep's outputs and
 * fmi3UpdateDiscreteStates. The co-simulation interface has no event mode and no intermediate update; the
 * functions of the features the FMUs do not declare (clocks, binaries, directional and adjoint derivatives,
 * configuration mode, scheduled execution) answer fmi3Error with a message.
 *
 * Portable C for Linux (x86_64, aarch64) and Windows (mingw-w64 or MSVC).
 */
#if defined(_WIN32)
#define __USE_MINGW_ANSI_STDIO 1 /* C99 printf (%zu, two-digit exponents) with mingw-w64 */
#endif
#include <math.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#include "fmi3Functions.h"
#include "layer.h"

/* what an instance's messages go through: the host's callback and its environment (Instance.host) */
typedef struct {
    fmi3InstanceEnvironment env;
    fmi3LogMessageCallback log;
} Host;

static void instance_log(const Instance* c, LayerStatus status, const char* category, const char* text) {
    const Host* h = (const Host*)c->host;
    if (h && h->log) h->log(h->env, (fmi3Status)status, category ? category : "logAll", text ? text : "");
}

#define ENTER(inst, fname) LAYER_ENTER(inst, fname, fmi3Error)
#define ME_ONLY()                                                                                                \
    if (!call_me_only(c, FN)) return fmi3Error
#define UNSUPPORTED(what) return layer_fail(c, "%s: not supported (%s)", FN, what)

/* ------------------------------------------------------------------ common */
const char* fmi3GetVersion(void) { return fmi3Version; }

fmi3Status fmi3SetDebugLogging(fmi3Instance instance, fmi3Boolean loggingOn, size_t nCategories,
                               const fmi3String categories[]) {
    ENTER(instance, "fmi3SetDebugLogging");
    return call_set_debug_logging(c, FN, loggingOn, nCategories, categories);
}

static fmi3Instance instantiate(const char* fn, fmi3String name, fmi3String token, fmi3String resourcePath, int me,
                                fmi3Boolean visible, fmi3Boolean loggingOn, fmi3InstanceEnvironment env,
                                fmi3LogMessageCallback logMessage) {
    if (!name || !*name) {
        if (logMessage) logMessage(env, fmi3Error, "logStatusError", "fmi3Instantiate: the instance name is NULL or empty");
        return NULL;
    }
    Host* host = malloc(sizeof *host);
    if (!host) return NULL;
    host->env = env;
    host->log = logMessage;
    /* FMI 3.0 passes a path: one that is not a folder is an error; none, the resources next to the binary */
    return call_instantiate(fn, name, resourcePath, 0, "instantiationToken", token, me, instance_log, host, visible,
                            loggingOn);
}

fmi3Instance fmi3InstantiateModelExchange(fmi3String instanceName, fmi3String instantiationToken,
                                          fmi3String resourcePath, fmi3Boolean visible, fmi3Boolean loggingOn,
                                          fmi3InstanceEnvironment instanceEnvironment,
                                          fmi3LogMessageCallback logMessage) {
    return instantiate("fmi3InstantiateModelExchange", instanceName, instantiationToken, resourcePath, 1, visible,
                       loggingOn, instanceEnvironment, logMessage);
}

fmi3Instance fmi3InstantiateCoSimulation(fmi3String instanceName, fmi3String instantiationToken,
                                         fmi3String resourcePath, fmi3Boolean visible, fmi3Boolean loggingOn,
                                         fmi3Boolean eventModeUsed, fmi3Boolean earlyReturnAllowed,
                                         const fmi3ValueReference requiredIntermediateVariables[],
                                         size_t nRequiredIntermediateVariables,
                                         fmi3InstanceEnvironment instanceEnvironment,
                                         fmi3LogMessageCallback logMessage,
                                         fmi3IntermediateUpdateCallback intermediateUpdate) {
    (void)earlyReturnAllowed; /* never returns early */
    (void)requiredIntermediateVariables;
    (void)intermediateUpdate;
    const char* why = eventModeUsed ? "eventModeUsed is true, but the FMU's co-simulation has no event mode "
                                      "(hasEventMode is false)"
                      : nRequiredIntermediateVariables ? "intermediate variables are required, but the FMU "
                                                         "provides no intermediate update"
                                                       : NULL;
    if (why) {
        char msg[MSG_MAX];
        snprintf(msg, sizeof msg, "fmi3InstantiateCoSimulation: %s", why);
        if (logMessage) logMessage(instanceEnvironment, fmi3Error, "logStatusError", msg);
        return NULL;
    }
    return instantiate("fmi3InstantiateCoSimulation", instanceName, instantiationToken, resourcePath, 0, visible,
                       loggingOn, instanceEnvironment, logMessage);
}

fmi3Instance fmi3InstantiateScheduledExecution(fmi3String instanceName, fmi3String instantiationToken,
                                               fmi3String resourcePath, fmi3Boolean visible, fmi3Boolean loggingOn,
                                               fmi3InstanceEnvironment instanceEnvironment,
                                               fmi3LogMessageCallback logMessage, fmi3ClockUpdateCallback clockUpdate,
                                               fmi3LockPreemptionCallback lockPreemption,
                                               fmi3UnlockPreemptionCallback unlockPreemption) {
    (void)instanceName; (void)instantiationToken; (void)resourcePath; (void)visible; (void)loggingOn;
    (void)clockUpdate; (void)lockPreemption; (void)unlockPreemption;
    if (logMessage) logMessage(instanceEnvironment, fmi3Error, "logStatusError",
                               "fmi3InstantiateScheduledExecution: this FMU has no scheduled execution interface");
    return NULL;
}

void fmi3FreeInstance(fmi3Instance instance) {
    Instance* c = layer_checked(instance);
    if (layer_trace_on()) fprintf(stderr, "cdl-fmu: fmi3FreeInstance(%p)%s\n", instance, c ? "" : " unknown instance");
    if (c) call_free_instance(c);
}

fmi3Status fmi3EnterInitializationMode(fmi3Instance instance, fmi3Boolean toleranceDefined, fmi3Float64 tolerance,
                                       fmi3Float64 startTime, fmi3Boolean stopTimeDefined, fmi3Float64 stopTime) {
    ENTER(instance, "fmi3EnterInitializationMode");
    fmi3Status st = call_setup(c, FN, toleranceDefined, tolerance, startTime, stopTimeDefined, stopTime);
    if (st >= fmi3Error) return st;
    fmi3Status st2 = call_enter_init(c, FN);
    return st2 > st ? st2 : st;
}

fmi3Status fmi3ExitInitializationMode(fmi3Instance instance) {
    ENTER(instance, "fmi3ExitInitializationMode");
    return call_exit_init(c, FN);
}

fmi3Status fmi3EnterEventMode(fmi3Instance instance) {
    ENTER(instance, "fmi3EnterEventMode");
    return call_enter_event_mode(c, FN);
}

fmi3Status fmi3Terminate(fmi3Instance instance) {
    ENTER(instance, "fmi3Terminate");
    return call_terminate(c, FN);
}

fmi3Status fmi3Reset(fmi3Instance instance) {
    ENTER(instance, "fmi3Reset");
    return call_reset(c);
}

/* ------------------------------------------------------------------ get and set */
/* An expanded list (Instance.expanded): the table's value references of an FMI 3.0 call's list with arrays */
typedef struct {
    size_t n;
    LayerVr to[];
} Expansion;

/* The table's value references of an FMI 3.0 call (arrays expanded), checked against nValues; NULL after failing
 * the call. A list with arrays is expanded once and remembered (Instance.expanded): the next call with the same
 * list reuses it. */
static const LayerVr* expand(Instance* c, const char* fn, int type, const fmi3ValueReference vr[], size_t nvr,
                             const void* values, size_t nvalues, size_t* n) {
    if (nvr && !vr) { layer_fail(c, "%s: NULL valueReferences with nValueReferences = %zu", fn, nvr); return NULL; }
    if (nvalues && !values) { layer_fail(c, "%s: NULL values with nValues = %zu", fn, nvalues); return NULL; }
    const Model* m = c->model;
    const unsigned* span = m->span[type];
    if (!span) { /* no arrays of this type: the references are the table's */
        if (nvr != nvalues) {
            layer_fail(c, "%s: nValues = %zu, but the %zu value reference%s address %zu value%s", fn, nvalues, nvr,
                       nvr == 1 ? "" : "s", nvr, nvr == 1 ? "" : "s");
            return NULL;
        }
        *n = nvr;
        return vr;
    }
    VrCacheEntry* seen = vrcache_find(&c->expanded, (unsigned)type, vr, nvr);
    if (seen && ((const Expansion*)seen->value)->n == nvalues) { /* expanded before */
        *n = nvalues;
        return ((const Expansion*)seen->value)->to;
    }
    size_t total = 0;
    for (size_t i = 0; i < nvr; i++) {
        int known = vr[i] < m->nvr[type] && m->vars[type][vr[i]].causality;
        if (known && span[vr[i]] == 0) { /* an array's later element: not a variable of FMI 3.0 */
            layer_fail(c, "%s: no %s variable has value reference %u", fn, layer_type_name(3, type), vr[i]);
            return NULL;
        }
        total += known ? span[vr[i]] : 1; /* an unknown one is reported by the layer's check */
    }
    if (total != nvalues) {
        layer_fail(c, "%s: nValues = %zu, but the %zu value reference%s address %zu value%s", fn, nvalues, nvr,
                   nvr == 1 ? "" : "s", total, total == 1 ? "" : "s");
        return NULL;
    }
    *n = total;
    if (total == nvr) return vr; /* scalars only */
    Expansion* e = malloc(sizeof *e + total * sizeof(LayerVr));
    if (!e) { layer_fail(c, "%s: out of memory", fn); return NULL; }
    e->n = total;
    size_t k = 0;
    for (size_t i = 0; i < nvr; i++) {
        unsigned len = vr[i] < m->nvr[type] && m->vars[type][vr[i]].causality ? span[vr[i]] : 1;
        for (unsigned j = 0; j < len; j++) e->to[k++] = vr[i] + j;
    }
    if (!vrcache_put(&c->expanded, (unsigned)type, vr, nvr, e)) { layer_fail(c, "%s: out of memory", fn); return NULL; }
    return e->to;
}

static fmi3Status get3(Instance* c, const char* fn, int type, const fmi3ValueReference vr[], size_t nvr, void* out,
                       size_t nvalues) {
    size_t n = 0;
    const LayerVr* all = expand(c, fn, type, vr, nvr, out, nvalues, &n);
    if (!all) return fmi3Error;
    fmi3Status st = call_get(c, fn, type, all, n, out);
    if (type == T_REAL && c->model->has_time && st < fmi3Error) { /* the independent variable is the instance's time */
        int asked = 0;
        for (size_t i = 0; i < nvr && !asked; i++) asked = vr[i] == c->model->time_vr;
        for (size_t i = 0; asked && i < n; i++)
            if (all[i] == c->model->time_vr) ((double*)out)[i] = c->time;
    }
    return st;
}

static fmi3Status set3(Instance* c, const char* fn, int type, const fmi3ValueReference vr[], size_t nvr,
                       const void* in, size_t nvalues) {
    size_t n = 0;
    const LayerVr* all = expand(c, fn, type, vr, nvr, in, nvalues, &n);
    if (!all) return fmi3Error;
    return call_set(c, fn, type, all, n, in);
}

/* the types the FMUs have no variable of: any value reference is unknown */
static fmi3Status no_such_type(Instance* c, const char* fn, const char* type, const fmi3ValueReference vr[],
                               size_t nvr) {
    if (nvr == 0) return fmi3OK;
    if (!vr) return layer_fail(c, "%s: NULL valueReferences with nValueReferences = %zu", fn, nvr);
    return layer_fail(c, "%s: no %s variable has value reference %u", fn, type, vr[0]);
}

fmi3Status fmi3GetFloat64(fmi3Instance instance, const fmi3ValueReference valueReferences[], size_t nValueReferences,
                          fmi3Float64 values[], size_t nValues) {
    ENTER(instance, "fmi3GetFloat64");
    return get3(c, FN, T_REAL, valueReferences, nValueReferences, values, nValues);
}
fmi3Status fmi3SetFloat64(fmi3Instance instance, const fmi3ValueReference valueReferences[], size_t nValueReferences,
                          const fmi3Float64 values[], size_t nValues) {
    ENTER(instance, "fmi3SetFloat64");
    return set3(c, FN, T_REAL, valueReferences, nValueReferences, values, nValues);
}
fmi3Status fmi3GetInt32(fmi3Instance instance, const fmi3ValueReference valueReferences[], size_t nValueReferences,
                        fmi3Int32 values[], size_t nValues) {
    ENTER(instance, "fmi3GetInt32");
    return get3(c, FN, T_INTEGER, valueReferences, nValueReferences, values, nValues);
}
fmi3Status fmi3SetInt32(fmi3Instance instance, const fmi3ValueReference valueReferences[], size_t nValueReferences,
                        const fmi3Int32 values[], size_t nValues) {
    ENTER(instance, "fmi3SetInt32");
    return set3(c, FN, T_INTEGER, valueReferences, nValueReferences, values, nValues);
}
fmi3Status fmi3GetString(fmi3Instance instance, const fmi3ValueReference valueReferences[], size_t nValueReferences,
                         fmi3String values[], size_t nValues) {
    ENTER(instance, "fmi3GetString");
    return get3(c, FN, T_STRING, valueReferences, nValueReferences, (void*)values, nValues);
}
fmi3Status fmi3SetString(fmi3Instance instance, const fmi3ValueReference valueReferences[], size_t nValueReferences,
                         const fmi3String values[], size_t nValues) {
    ENTER(instance, "fmi3SetString");
    return set3(c, FN, T_STRING, valueReferences, nValueReferences, values, nValues);
}
/* fmi3Boolean is a C bool; the layer's booleans are ints */
fmi3Status fmi3GetBoolean(fmi3Instance instance, const fmi3ValueReference valueReferences[], size_t nValueReferences,
                          fmi3Boolean values[], size_t nValues) {
    ENTER(instance, "fmi3GetBoolean");
    int* tmp = nValues ? calloc(nValues, sizeof *tmp) : NULL;
    if (nValues && !tmp) return layer_fail(c, "%s: out of memory", FN);
    fmi3Status st = get3(c, FN, T_BOOLEAN, valueReferences, nValueReferences, values ? (void*)tmp : NULL, nValues);
    if (values)
        for (size_t i = 0; i < nValues; i++) values[i] = tmp[i] != 0;
    free(tmp);
    return st;
}
fmi3Status fmi3SetBoolean(fmi3Instance instance, const fmi3ValueReference valueReferences[], size_t nValueReferences,
                          const fmi3Boolean values[], size_t nValues) {
    ENTER(instance, "fmi3SetBoolean");
    int* tmp = nValues ? calloc(nValues, sizeof *tmp) : NULL;
    if (nValues && !tmp) return layer_fail(c, "%s: out of memory", FN);
    if (values)
        for (size_t i = 0; i < nValues; i++) tmp[i] = values[i] ? 1 : 0;
    fmi3Status st = set3(c, FN, T_BOOLEAN, valueReferences, nValueReferences, values ? (void*)tmp : NULL, nValues);
    free(tmp);
    return st;
}

#define NO_SUCH_TYPE(NAME, TYPE, CTYPE)                                                                           \
    fmi3Status fmi3Get##NAME(fmi3Instance instance, const fmi3ValueReference valueReferences[],                   \
                             size_t nValueReferences, CTYPE values[], size_t nValues) {                           \
        ENTER(instance, "fmi3Get" #NAME);                                                                         \
        (void)values; (void)nValues;                                                                              \
        return no_such_type(c, FN, TYPE, valueReferences, nValueReferences);                                      \
    }                                                                                                             \
    fmi3Status fmi3Set##NAME(fmi3Instance instance, const fmi3ValueReference valueReferences[],                   \
                             size_t nValueReferences, const CTYPE values[], size_t nValues) {                     \
        ENTER(instance, "fmi3Set" #NAME);                                                                         \
        (void)values; (void)nValues;                                                                              \
        return no_such_type(c, FN, TYPE, valueReferences, nValueReferences);                                      \
    }
NO_SUCH_TYPE(Float32, "Float32", fmi3Float32)
NO_SUCH_TYPE(Int8, "Int8", fmi3Int8)
NO_SUCH_TYPE(UInt8, "UInt8", fmi3UInt8)
NO_SUCH_TYPE(Int16, "Int16", fmi3Int16)
NO_SUCH_TYPE(UInt16, "UInt16", fmi3UInt16)
NO_SUCH_TYPE(UInt32, "UInt32", fmi3UInt32)
NO_SUCH_TYPE(Int64, "Int64", fmi3Int64)
NO_SUCH_TYPE(UInt64, "UInt64", fmi3UInt64)

fmi3Status fmi3GetBinary(fmi3Instance instance, const fmi3ValueReference valueReferences[], size_t nValueReferences,
                         size_t valueSizes[], fmi3Binary values[], size_t nValues) {
    ENTER(instance, "fmi3GetBinary");
    (void)valueSizes; (void)values; (void)nValues;
    return no_such_type(c, FN, "Binary", valueReferences, nValueReferences);
}
fmi3Status fmi3SetBinary(fmi3Instance instance, const fmi3ValueReference valueReferences[], size_t nValueReferences,
                         const size_t valueSizes[], const fmi3Binary values[], size_t nValues) {
    ENTER(instance, "fmi3SetBinary");
    (void)valueSizes; (void)values; (void)nValues;
    return no_such_type(c, FN, "Binary", valueReferences, nValueReferences);
}
fmi3Status fmi3GetClock(fmi3Instance instance, const fmi3ValueReference valueReferences[], size_t nValueReferences,
                        fmi3Clock values[]) {
    ENTER(instance, "fmi3GetClock");
    (void)values;
    return no_such_type(c, FN, "Clock", valueReferences, nValueReferences);
}
fmi3Status fmi3SetClock(fmi3Instance instance, const fmi3ValueReference valueReferences[], size_t nValueReferences,
                        const fmi3Clock values[]) {
    ENTER(instance, "fmi3SetClock");
    (void)values;
    return no_such_type(c, FN, "Clock", valueReferences, nValueReferences);
}

/* ------------------------------------------------------------------ what the FMUs do not declare */
fmi3Status fmi3GetNumberOfVariableDependencies(fmi3Instance instance, fmi3ValueReference valueReference,
                                               size_t* nDependencies) {
    ENTER(instance, "fmi3GetNumberOfVariableDependencies");
    (void)valueReference; (void)nDependencies;
    UNSUPPORTED("the dependencies are in the modelDescription's ModelStructure");
}
fmi3Status fmi3GetVariableDependencies(fmi3Instance instance, fmi3ValueReference dependent,
                                       size_t elementIndicesOfDependent[], fmi3ValueReference independents[],
                                       size_t elementIndicesOfIndependents[], fmi3DependencyKind dependencyKinds[],
                                       size_t nDependencies) {
    ENTER(instance, "fmi3GetVariableDependencies");
    (void)dependent; (void)elementIndicesOfDependent; (void)independents; (void)elementIndicesOfIndependents;
    (void)dependencyKinds; (void)nDependencies;
    UNSUPPORTED("the dependencies are in the modelDescription's ModelStructure");
}
fmi3Status fmi3GetDirectionalDerivative(fmi3Instance instance, const fmi3ValueReference unknowns[], size_t nUnknowns,
                                        const fmi3ValueReference knowns[], size_t nKnowns, const fmi3Float64 seed[],
                                        size_t nSeed, fmi3Float64 sensitivity[], size_t nSensitivity) {
    ENTER(instance, "fmi3GetDirectionalDerivative");
    (void)unknowns; (void)nUnknowns; (void)knowns; (void)nKnowns; (void)seed; (void)nSeed; (void)sensitivity;
    (void)nSensitivity;
    UNSUPPORTED("providesDirectionalDerivatives is false");
}
fmi3Status fmi3GetAdjointDerivative(fmi3Instance instance, const fmi3ValueReference unknowns[], size_t nUnknowns,
                                    const fmi3ValueReference knowns[], size_t nKnowns, const fmi3Float64 seed[],
                                    size_t nSeed, fmi3Float64 sensitivity[], size_t nSensitivity) {
    ENTER(instance, "fmi3GetAdjointDerivative");
    (void)unknowns; (void)nUnknowns; (void)knowns; (void)nKnowns; (void)seed; (void)nSeed; (void)sensitivity;
    (void)nSensitivity;
    UNSUPPORTED("providesAdjointDerivatives is false");
}
fmi3Status fmi3EnterConfigurationMode(fmi3Instance instance) {
    ENTER(instance, "fmi3EnterConfigurationMode");
    UNSUPPORTED("the FMUs have no structural parameters");
}
fmi3Status fmi3ExitConfigurationMode(fmi3Instance instance) {
    ENTER(instance, "fmi3ExitConfigurationMode");
    UNSUPPORTED("the FMUs have no structural parameters");
}
#define NO_CLOCKS(NAME, UNUSED, ...)                                                                              \
    fmi3Status fmi3##NAME(fmi3Instance instance, const fmi3ValueReference valueReferences[],                      \
                          size_t nValueReferences, __VA_ARGS__) {                                                  \
        ENTER(instance, "fmi3" #NAME);                                                                            \
        UNUSED;                                                                                                   \
        return no_such_type(c, FN, "Clock", valueReferences, nValueReferences);                                   \
    }
NO_CLOCKS(GetIntervalDecimal, (void)intervals; (void)qualifiers, fmi3Float64 intervals[],
          fmi3IntervalQualifier qualifiers[])
NO_CLOCKS(GetIntervalFraction, (void)counters; (void)resolutions; (void)qualifiers, fmi3UInt64 counters[],
          fmi3UInt64 resolutions[], fmi3IntervalQualifier qualifiers[])
NO_CLOCKS(GetShiftDecimal, (void)shifts, fmi3Float64 shifts[])
NO_CLOCKS(GetShiftFraction, (void)counters; (void)resolutions, fmi3UInt64 counters[], fmi3UInt64 resolutions[])
NO_CLOCKS(SetIntervalDecimal, (void)intervals, const fmi3Float64 intervals[])
NO_CLOCKS(SetIntervalFraction, (void)counters; (void)resolutions, const fmi3UInt64 counters[],
          const fmi3UInt64 resolutions[])
NO_CLOCKS(SetShiftDecimal, (void)shifts, const fmi3Float64 shifts[])
NO_CLOCKS(SetShiftFraction, (void)counters; (void)resolutions, const fmi3UInt64 counters[],
          const fmi3UInt64 resolutions[])
fmi3Status fmi3EvaluateDiscreteStates(fmi3Instance instance) {
    ENTER(instance, "fmi3EvaluateDiscreteStates");
    UNSUPPORTED("the FMUs have no clocks");
}
fmi3Status fmi3ActivateModelPartition(fmi3Instance instance, fmi3ValueReference clockReference,
                                      fmi3Float64 activationTime) {
    ENTER(instance, "fmi3ActivateModelPartition");
    (void)clockReference; (void)activationTime;
    UNSUPPORTED("the FMUs have no scheduled execution interface");
}

/* ------------------------------------------------------------------ FMU states */
fmi3Status fmi3GetFMUState(fmi3Instance instance, fmi3FMUState* FMUState) {
    ENTER(instance, "fmi3GetFMUState");
    return call_get_fmu_state(c, FN, FMUState);
}
fmi3Status fmi3SetFMUState(fmi3Instance instance, fmi3FMUState FMUState) {
    ENTER(instance, "fmi3SetFMUState");
    return call_set_fmu_state(c, FN, FMUState);
}
fmi3Status fmi3FreeFMUState(fmi3Instance instance, fmi3FMUState* FMUState) {
    ENTER(instance, "fmi3FreeFMUState");
    return call_free_fmu_state(c, FN, FMUState);
}
fmi3Status fmi3SerializedFMUStateSize(fmi3Instance instance, fmi3FMUState FMUState, size_t* size) {
    ENTER(instance, "fmi3SerializedFMUStateSize");
    return call_serialized_size(c, FN, FMUState, size);
}
fmi3Status fmi3SerializeFMUState(fmi3Instance instance, fmi3FMUState FMUState, fmi3Byte serializedState[],
                                 size_t size) {
    ENTER(instance, "fmi3SerializeFMUState");
    return call_serialize(c, FN, "fmi3SerializedFMUStateSize", FMUState, serializedState, size);
}
fmi3Status fmi3DeserializeFMUState(fmi3Instance instance, const fmi3Byte serializedState[], size_t size,
                                   fmi3FMUState* FMUState) {
    ENTER(instance, "fmi3DeserializeFMUState");
    return call_deserialize(c, FN, serializedState, size, FMUState);
}

/* ------------------------------------------------------------------ model exchange */
fmi3Status fmi3UpdateDiscreteStates(fmi3Instance instance, fmi3Boolean* discreteStatesNeedUpdate,
                                    fmi3Boolean* terminateSimulation, fmi3Boolean* nominalsOfContinuousStatesChanged,
                                    fmi3Boolean* valuesOfContinuousStatesChanged, fmi3Boolean* nextEventTimeDefined,
                                    fmi3Float64* nextEventTime) {
    ENTER(instance, "fmi3UpdateDiscreteStates");
    int all = discreteStatesNeedUpdate && terminateSimulation && nominalsOfContinuousStatesChanged &&
              valuesOfContinuousStatesChanged && nextEventTimeDefined && nextEventTime;
    double next;
    fmi3Status st = call_event_update(c, FN, all ? NULL : "a NULL output argument", &next);
    if (!all) return st;
    *discreteStatesNeedUpdate = fmi3False;
    *terminateSimulation = fmi3False;
    *nominalsOfContinuousStatesChanged = fmi3False;
    *valuesOfContinuousStatesChanged = fmi3False;
    *nextEventTimeDefined = st < fmi3Error && isfinite(next);
    *nextEventTime = *nextEventTimeDefined ? next : 0.0;
    return st;
}
fmi3Status fmi3EnterContinuousTimeMode(fmi3Instance instance) {
    ENTER(instance, "fmi3EnterContinuousTimeMode");
    return call_enter_continuous_time(c, FN);
}
fmi3Status fmi3CompletedIntegratorStep(fmi3Instance instance, fmi3Boolean noSetFMUStatePriorToCurrentPoint,
                                       fmi3Boolean* enterEventMode, fmi3Boolean* terminateSimulation) {
    ENTER(instance, "fmi3CompletedIntegratorStep");
    (void)noSetFMUStatePriorToCurrentPoint;
    const char* missing = !enterEventMode ? "NULL enterEventMode" : !terminateSimulation ? "NULL terminateSimulation" : NULL;
    int enter = 0;
    fmi3Status st = call_completed_step(c, FN, missing, &enter);
    if (missing) return st;
    *enterEventMode = enter != 0;
    *terminateSimulation = fmi3False;
    return st;
}
fmi3Status fmi3SetTime(fmi3Instance instance, fmi3Float64 time) {
    ENTER(instance, "fmi3SetTime");
    return call_set_time(c, FN, time);
}
fmi3Status fmi3SetContinuousStates(fmi3Instance instance, const fmi3Float64 continuousStates[],
                                   size_t nContinuousStates) {
    ENTER(instance, "fmi3SetContinuousStates");
    return call_set_states(c, FN, "nContinuousStates", continuousStates, nContinuousStates);
}
fmi3Status fmi3GetContinuousStateDerivatives(fmi3Instance instance, fmi3Float64 derivatives[],
                                             size_t nContinuousStates) {
    ENTER(instance, "fmi3GetContinuousStateDerivatives");
    return call_get_derivatives(c, FN, "nContinuousStates", derivatives, nContinuousStates);
}
fmi3Status fmi3GetEventIndicators(fmi3Instance instance, fmi3Float64 eventIndicators[], size_t nEventIndicators) {
    ENTER(instance, "fmi3GetEventIndicators");
    return call_get_event_indicators(c, FN, "nEventIndicators", eventIndicators, nEventIndicators);
}
fmi3Status fmi3GetContinuousStates(fmi3Instance instance, fmi3Float64 continuousStates[], size_t nContinuousStates) {
    ENTER(instance, "fmi3GetContinuousStates");
    return call_get_states(c, FN, "nContinuousStates", continuousStates, nContinuousStates);
}
fmi3Status fmi3GetNominalsOfContinuousStates(fmi3Instance instance, fmi3Float64 nominals[], size_t nContinuousStates) {
    ENTER(instance, "fmi3GetNominalsOfContinuousStates");
    return call_get_nominals(c, FN, "nContinuousStates", nominals, nContinuousStates);
}
fmi3Status fmi3GetNumberOfEventIndicators(fmi3Instance instance, size_t* nEventIndicators) {
    ENTER(instance, "fmi3GetNumberOfEventIndicators");
    ME_ONLY();
    if (!nEventIndicators) return layer_fail(c, "%s: NULL nEventIndicators", FN);
    *nEventIndicators = 0;
    return fmi3OK;
}
fmi3Status fmi3GetNumberOfContinuousStates(fmi3Instance instance, size_t* nContinuousStates) {
    ENTER(instance, "fmi3GetNumberOfContinuousStates");
    ME_ONLY();
    if (!nContinuousStates) return layer_fail(c, "%s: NULL nContinuousStates", FN);
    *nContinuousStates = backend_nx(c);
    return fmi3OK;
}

/* ------------------------------------------------------------------ co-simulation */
fmi3Status fmi3EnterStepMode(fmi3Instance instance) {
    ENTER(instance, "fmi3EnterStepMode");
    if (!call_cs_only(c, FN)) return fmi3Error;
    return layer_fail(c, "%s: the instance is in step mode after initialization (there is no event mode)", FN);
}
fmi3Status fmi3GetOutputDerivatives(fmi3Instance instance, const fmi3ValueReference valueReferences[],
                                    size_t nValueReferences, const fmi3Int32 orders[], fmi3Float64 values[],
                                    size_t nValues) {
    ENTER(instance, "fmi3GetOutputDerivatives");
    (void)valueReferences; (void)nValueReferences; (void)orders; (void)values; (void)nValues;
    if (!call_cs_only(c, FN)) return fmi3Error;
    UNSUPPORTED("maxOutputDerivativeOrder is 0");
}
fmi3Status fmi3DoStep(fmi3Instance instance, fmi3Float64 currentCommunicationPoint, fmi3Float64 communicationStepSize,
                      fmi3Boolean noSetFMUStatePriorToCurrentPoint, fmi3Boolean* eventHandlingNeeded,
                      fmi3Boolean* terminateSimulation, fmi3Boolean* earlyReturn, fmi3Float64* lastSuccessfulTime) {
    ENTER(instance, "fmi3DoStep");
    (void)noSetFMUStatePriorToCurrentPoint;
    if (!eventHandlingNeeded || !terminateSimulation || !earlyReturn || !lastSuccessfulTime)
        return layer_fail(c, "%s: a NULL output argument", FN);
    *eventHandlingNeeded = fmi3False;
    *terminateSimulation = fmi3False;
    *earlyReturn = fmi3False;
    fmi3Status st = call_do_step(c, FN, currentCommunicationPoint, communicationStepSize);
    /* refused (fmi3Discard) or failed: the slave is where the step began */
    *lastSuccessfulTime = c->time_known ? c->time : currentCommunicationPoint;
    return st;
}
