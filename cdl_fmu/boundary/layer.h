/*
 * cdl-fmu's FMI 2.0 layer and its backends.
 *
 * fmi2_layer.c is the FMI layer every FMU of ours ships, whatever computes its equations: the
 * per-instance state machine, argument and value-reference checks against the modelDescription,
 * resource locations, logging as "%s", the registries of instances and FMU states, the serialised
 * form of a state (GUID and checksum) and the statuses (never fmi2Fatal, never a NaN with fmi2OK).
 * A backend computes: backend_python.c runs a PythonFMU slave through the CPython stable ABI,
 * backend_native.c runs the equations compiled from C (cdl_fmu/native). One of them is linked
 * with the layer into each binary; this header is all they share.
 */
#ifndef CDLFMU_LAYER_H
#define CDLFMU_LAYER_H

#include <stddef.h>
#include <stdint.h>

#include "fmi2Functions.h"

#define CONFIG_FILE "cdlfmu_boundary.txt"
#define MSG_MAX 2048

/* ------------------------------------------------------------------ the model, from the config file */
enum { T_REAL, T_INTEGER, T_BOOLEAN, T_STRING, N_TYPES };
enum { C_PARAMETER = 1, C_CALCULATED, C_INPUT, C_OUTPUT, C_LOCAL, C_INDEPENDENT };
enum { V_CONSTANT = 1, V_FIXED, V_TUNABLE, V_DISCRETE, V_CONTINUOUS };

typedef struct {
    unsigned char causality, variability, has_start;
    char* name;
    char* start; /* the start value as written in the modelDescription, or NULL */
} VarInfo;

typedef struct {
    char* guid;
    char* model;
    char* backend; /* "python" or "native" */
    char* python_executable;
    char* python_library;
    char* python_home;
    char* python_version;
    int me; /* the binary serves model exchange too (the modelDescription declares it) */
    int n_categories;
    char** categories;
    unsigned nvr[N_TYPES];  /* size of the table of each type (max vr + 1) */
    VarInfo* vars[N_TYPES]; /* indexed by value reference; causality 0: not a variable of that type */
} Model;

/* ------------------------------------------------------------------ instances */
/* co-simulation: step complete and step failed; model exchange: event mode and continuous-time mode */
typedef enum { S_INSTANTIATED, S_INIT, S_STEP_COMPLETE, S_STEP_FAILED, S_TERMINATED, S_ERROR, S_EVENT, S_CONT } FsmState;

typedef struct Instance {
    uint64_t magic;
    char* name;
    char* resources;
    fmi2CallbackFunctions cb;
    int logging_on;
    unsigned long long category_mask; /* enabled categories when logging is on (bit i: category i) */
    Model model;
    void* slave; /* the backend's */
    FsmState state;
    int visible;
    int me;      /* instantiated for model exchange */
    double time; /* co-simulation: the next expected communication point; model exchange: the time set */
    int time_known;
    double start_time;
    char** strings; /* the strings of the last fmi2GetString */
    size_t n_strings;
} Instance;

/* ------------------------------------------------------------------ what the layer offers backends */
/* A message to the host for this instance: user text is passed as "%s", never as a format. Messages
 * with fmi2OK are shown only with logging on and their category enabled. */
void layer_log(Instance* c, fmi2Status status, const char* category, const char* text);
/* The same, formatted here (the format is ours, never user text). */
void layer_logf(Instance* c, fmi2Status status, const char* fmt, ...)
#if defined(__GNUC__)
    __attribute__((format(printf, 3, 4)))
#endif
    ;
const char* layer_status_category(fmi2Status s);
char* layer_strdup(const char* s);

/* ------------------------------------------------------------------ what a backend provides
 * Each returns the worst status it logged; fmi2Error means the call failed (the layer then puts the
 * instance in its error state). The layer has checked the state machine and the arguments before. */
int backend_ready(const Model* m, char* err, size_t errn);  /* once per process; 0 with err: unusable */
fmi2Status backend_create(Instance* c);                      /* c->slave, a fresh slave */
void backend_destroy(Instance* c);                           /* frees c->slave */
fmi2Status backend_reset(Instance* c);                       /* a fresh slave in place of c->slave */
fmi2Status backend_setup_experiment(Instance* c, int tolerance_defined, double tolerance, double start,
                                    int stop_defined, double stop);
fmi2Status backend_enter_init(Instance* c);
fmi2Status backend_exit_init(Instance* c);
fmi2Status backend_terminate(Instance* c);
/* values of vr[0..n) into out (T_STRING: *strings gets n malloc'd strings, which the layer keeps) */
fmi2Status backend_get(Instance* c, const char* fn, int type, const fmi2ValueReference vr[], size_t n, void* out,
                       char*** strings);
fmi2Status backend_set(Instance* c, const char* fn, int type, const fmi2ValueReference vr[], size_t n,
                       const void* in);
/* *completed = 0: the slave refused the step (it logged why) and stays consistent (fmi2Discard) */
fmi2Status backend_do_step(Instance* c, double t, double h, int* completed);
/* FMU states: an opaque copy of everything the slave holds */
void* backend_state_get(Instance* c, fmi2Status* st);
fmi2Status backend_state_set(Instance* c, void* state);
void backend_state_free(void* state);
/* Model exchange (called only for an instance of a model that declares it). Non-finite states or derivatives
 * answer fmi2Discard (logged, nothing changed). */
size_t backend_nx(Instance* c);                           /* continuous states */
fmi2Status backend_set_time(Instance* c, double t);
fmi2Status backend_get_states(Instance* c, double* x);    /* backend_nx(c) values */
fmi2Status backend_set_states(Instance* c, const double* x);
fmi2Status backend_derivatives(Instance* c, double* dx);
fmi2Status backend_nominals(Instance* c, double* x);
/* an event at the current time: the discrete states updated; *next: the next time event (INFINITY: none) */
fmi2Status backend_event(Instance* c, double* next);
/* an integrator step accepted at the current time; *enter_event: a step event is due */
fmi2Status backend_completed_step(Instance* c, int* enter_event);
fmi2Status backend_state_to_bytes(Instance* c, void* state, unsigned char** data, size_t* n); /* malloc'd */
void* backend_state_from_bytes(Instance* c, const unsigned char* data, size_t n, fmi2Status* st);

#endif
