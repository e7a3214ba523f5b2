/*
 * cdl-fmu's FMI layer, its fronts and its backends.
 *
 * The layer is what every FMU of ours ships, whatever computes its equations: the per-instance state machine,
 * argument and value-reference checks against the modelDescription, resource locations, logging as "%s", the
 * registries of instances and FMU states, the serialised form of a state (GUID and checksum) and the statuses
 * (never fatal, never a NaN with OK). layer.c is its part that does not depend on the FMI version; a front is
 * one FMI version's functions over it (fmi2_layer.c: FMI 2.0; fmi3_layer.c: FMI 3.0), and calls.c what those
 * functions do, in the layer's terms, written once for both. A backend computes: backend_python.c runs a
 * PythonFMU slave through the CPython stable ABI, backend_native.c the equations compiled from C
 * (cdl_fmu/native); both run the slave protocol (slave.c). One backend is linked with the layer into each
 * binary. This header speaks no FMI version's types: statuses are numbered as FMI 2.0 and 3.0 number theirs.
 */
#ifndef CDLFMU_LAYER_H
#define CDLFMU_LAYER_H

#include <stddef.h>
#include <stdint.h>

/* the statuses, as FMI 2.0 (fmi2OK ... fmi2Fatal) and FMI 3.0 number theirs */
typedef int LayerStatus;
enum { LAYER_OK = 0, LAYER_WARNING = 1, LAYER_DISCARD = 2, LAYER_ERROR = 3, LAYER_FATAL = 4 };
typedef unsigned int LayerVr; /* a value reference */

#define CONFIG_FILE "cdlfmu_layer.txt"

/* a function whose arguments from `fmt` on are a printf format and its values (checked by the compiler; mingw-w64
 * checks C99 formats, which the layer uses, as gnu_printf) */
#if defined(__MINGW32__)
#define LAYER_PRINTF(fmt, first) __attribute__((format(gnu_printf, fmt, first)))
#elif defined(__GNUC__)
#define LAYER_PRINTF(fmt, first) __attribute__((format(printf, fmt, first)))
#else
#define LAYER_PRINTF(fmt, first)
#endif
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

/* a value-reference list found valid for a model (layer_check_vrs), with its tag (type, direction, state) */
typedef struct {
    LayerVr* key;
    size_t n;
    unsigned tag;
} CheckedList;
#define CHECKED_MAX 32

typedef struct Model {
    char* guid;
    char* model;
    char* backend; /* "python" or "native" */
    char* python_executable;
    char* python_library;
    char* python_home;
    char* python_version;
    int me;  /* the binary serves model exchange too (the modelDescription declares it) */
    int fmi; /* the FMI version of the modelDescription (2 or 3) */
    /* FMI 3.0: per value reference of a type, how many of the table's values (from that one on) it addresses:
     * 1 for a scalar, n for an array of n values, 0 for an array's later elements (NULL: every one is a scalar) */
    unsigned* span[N_TYPES];
    int has_time;    /* FMI 3.0: the independent variable `time` has value reference time_vr (Float64) */
    unsigned time_vr;
    int n_categories;
    char** categories;
    unsigned nvr[N_TYPES];  /* size of the table of each type (max vr + 1) */
    VarInfo* vars[N_TYPES]; /* indexed by value reference; causality 0: not a variable of that type */
    /* shared by every instance of the model in the process (layer_model_acquire): read once, freed with the last
     * instance; what the backend derives from it once for all of them, and how that is freed */
    char* key;
    int refs;
    /* the lists layer_check_vrs found valid, shared by the model's instances (a list is valid or not for the model,
     * its type, direction and state alike): appended under a lock, n_checked stored with release, read without a
     * lock; once CHECKED_MAX are kept, further lists are checked at every call */
    CheckedList checked[CHECKED_MAX];
    size_t n_checked;
    void* backend_data;
    void (*backend_data_free)(void*);
} Model;

/* the type names by FMI version (2: FMI 2.0's, which the configuration file uses; 3: FMI 3.0's) */
const char* layer_type_name(int fmi, int type);

/* ------------------------------------------------------------------ value-reference lists seen before
 * A master repeats a few value-reference lists every step; what the layer or a backend derives from a list (its
 * check, its expansion into an FMI 3.0 array's elements, a Python list) is kept for the last VRCACHE_SIZE lists,
 * keyed by a tag and the list. */
#define VRCACHE_SIZE 8
typedef struct {
    LayerVr* key;
    size_t n, cap;
    unsigned tag;
    int used;
    void* value;
} VrCacheEntry;
typedef struct {
    VrCacheEntry e[VRCACHE_SIZE];
    unsigned next;
    void (*free_value)(void*); /* NULL: the values are not owned */
} VrCache;
/* the entry of this tag and list, or NULL */
VrCacheEntry* vrcache_find(VrCache* cache, unsigned tag, const LayerVr vr[], size_t n);
/* remember this tag and list with a value (the oldest entry's value freed); NULL when out of memory (the value is
 * then freed) */
VrCacheEntry* vrcache_put(VrCache* cache, unsigned tag, const LayerVr vr[], size_t n, void* value);
void vrcache_clear(VrCache* cache);

/* ------------------------------------------------------------------ instances */
/* co-simulation: step complete and step failed; model exchange: event mode and continuous-time mode */
typedef enum { S_INSTANTIATED, S_INIT, S_STEP_COMPLETE, S_STEP_FAILED, S_TERMINATED, S_ERROR, S_EVENT, S_CONT } FsmState;

typedef struct Instance {
    /* the one field that says whether a handle is a live instance: set once it is instantiated (layer_register),
     * cleared when it is freed; a handle is checked by its place in the layer's pool and this flag, read without a
     * lock */
    int live;
    struct Instance* next_free;    /* in the pool's free list (a freed instance's place) */
    char* name;
    char* resources;
    /* the front's: how a message reaches the host (user text as "%s"), and what it needs for that (freed with the
     * instance) */
    void (*host_log)(const struct Instance* c, LayerStatus status, const char* category, const char* text);
    void* host;
    int logging_on;
    unsigned long long category_mask; /* enabled categories when logging is on (bit i: category i) */
    Model* model; /* shared with the other instances of the model (layer_model_acquire) */
    void* backend; /* the backend's record of the instance (NativeInst, PyInst) */
    FsmState state;
    int visible;
    int me;      /* instantiated for model exchange */
    double time; /* co-simulation: the next expected communication point; model exchange: the time set */
    int time_known;
    double start_time;
    char** strings; /* the strings of the last fmi2GetString */
    size_t n_strings;
    const char* fn;   /* the FMI function being called, for the backend's messages */
    VrCache expanded; /* FMI 3.0: the lists with arrays and the table's references each expands to */
} Instance;

/* An FMU state: the backend's copy of the slave, and the state machine's and the time's */
typedef struct State { /* live while it is in the layer's registry of states (layer_state_checked) */
    char* guid;
    void* data; /* the backend's */
    FsmState fsm;
    double time;
    int time_known;
    double start_time;
    unsigned char* blob; /* serialised form, made when a host asks for its size */
    size_t blob_size;
} State;

/* ------------------------------------------------------------------ what the layer offers backends */
/* A message to the host for this instance: user text is passed as "%s", never as a format. Messages
 * with LAYER_OK are shown only with logging on and their category enabled. */
void layer_log(Instance* c, LayerStatus status, const char* category, const char* text);
/* The same, formatted here (the format is ours, never user text). */
void layer_logf(Instance* c, LayerStatus status, const char* fmt, ...) LAYER_PRINTF(3, 4);
const char* layer_status_category(LayerStatus s);
char* layer_strdup(const char* s);

/* ------------------------------------------------------------------ what the layer offers its fronts */
extern const char* const layer_state_names[]; /* by FsmState */
/* The start of every FMI function of a front on an instance: the instance checked (NULL, freed or foreign: the
 * call answers `error` with nothing to log to), the call traced when CDL_FMU_TRACE is set, its name in FN and in
 * the instance for the backend's messages. */
#define LAYER_ENTER(comp, fname, error)                                                                        \
    Instance* c = layer_checked(comp);                                                                         \
    if (layer_trace_on())                                                                                      \
        fprintf(stderr, "cdl-fmu: %s(%p)%s%s\n", fname, (void*)(comp), c ? " " : " unknown instance",           \
                c ? layer_state_names[c->state] : "");                                                         \
    if (!c) return error;                                                                                      \
    static const char* const FN = fname;                                                                       \
    c->fn = FN
/* A usage error or failure: logged, the instance in its error state, LAYER_ERROR. */
LayerStatus layer_fail(Instance* c, const char* fmt, ...) LAYER_PRINTF(2, 3);
int layer_trace_on(void);                      /* CDL_FMU_TRACE=1: every call on stderr */
int layer_is_dir(const char* p);
char* layer_uri_to_path(const char* uri);      /* a resource location (file URI or path) as a path (malloc'd) */
char* layer_resources_next_to_library(void);   /* the FMU's resources folder found from the binary, or NULL */
int layer_model_read(Model* m, const char* resources, char* err, size_t errn);
void layer_model_free(Model* m);
/* the model of a resources folder, read once per process and shared (NULL with err); released by each instance */
Model* layer_model_acquire(const char* resources, char* err, size_t errn);
void layer_model_release(Model* m);
Instance* layer_instance_new(const char* name, char* resources,
                             void (*host_log)(const Instance*, LayerStatus, const char*, const char*), void* host,
                             int visible, int logging_on);
void layer_instance_free(Instance* c);
int layer_backend_ready(const Model* m, char* err, size_t errn); /* backend_ready, once at a time */
int layer_register(Instance* c);               /* the instance among the live ones (0: out of memory) */
void layer_unregister(Instance* c);
Instance* layer_checked(const void* comp);     /* a live instance of this binary, or NULL */
/* whether the instance is in one of the states of mask (bit s: FsmState s); logs and fails the call if not */
int layer_in_state(Instance* c, const char* fn, unsigned mask);
/* value references of a type (and, setting, whether the state admits setting them); logs and fails if not */
int layer_check_vrs(Instance* c, const char* fn, int type, const LayerVr vr[], size_t nvr, const void* values,
                    int setting);
/* FMU states: the registry, and the serialised form's checksum, fields and header size */
State* layer_state_checked(void* s);
State* layer_state_new(Instance* c);
void layer_state_release(State* s);
void layer_state_delete(State* s);
State* layer_own_state(Instance* c, const char* fn, void* p); /* a state of this model, or NULL (logged) */
LayerStatus layer_state_store(Instance* c, State* s, void* data, FsmState fsm, double t, int known, double t0,
                              void** FMUstate);
extern const char LAYER_BLOB_MAGIC[8];
size_t layer_blob_head(size_t guid_length); /* the bytes before the backend's, for a GUID of that length */
uint64_t layer_fnv1a(const unsigned char* p, size_t n);
void layer_put_u32(unsigned char* p, uint32_t v);
void layer_put_u64(unsigned char* p, uint64_t v);
uint32_t layer_get_u32(const unsigned char* p);
uint64_t layer_get_u64(const unsigned char* p);

/* ------------------------------------------------------------------ what calls.c offers its fronts
 * Each is an FMI function's work after the front has found the instance; fn names that function in messages.
 * The statuses are the layer's; the value arrays are the layer's types (double, int, int as a boolean, const
 * char*). */
Instance* call_instantiate(const char* fn, const char* name, const char* resource_location, int fallback,
                           const char* token_kind, const char* token, int me,
                           void (*host_log)(const Instance*, LayerStatus, const char*, const char*), void* host,
                           int visible, int logging_on); /* NULL after a message; host is freed then */
void call_free_instance(Instance* c);
LayerStatus call_set_debug_logging(Instance* c, const char* fn, int on, size_t n, const char* const categories[]);
LayerStatus call_setup(Instance* c, const char* fn, int tolerance_defined, double tolerance, double start,
                       int stop_defined, double stop);
LayerStatus call_enter_init(Instance* c, const char* fn);
LayerStatus call_exit_init(Instance* c, const char* fn);
LayerStatus call_terminate(Instance* c, const char* fn);
LayerStatus call_reset(Instance* c);
LayerStatus call_get(Instance* c, const char* fn, int type, const LayerVr vr[], size_t nvr, void* out);
LayerStatus call_set(Instance* c, const char* fn, int type, const LayerVr vr[], size_t nvr, const void* in);
int call_cs_only(Instance* c, const char* fn); /* 0 (logged, failed) on a model-exchange instance */
int call_me_only(Instance* c, const char* fn); /* 0 (logged, failed) on a co-simulation instance */
int call_check_vector(Instance* c, const char* fn, const char* what, const void* p, size_t n, size_t expected);
LayerStatus call_do_step(Instance* c, const char* fn, double t, double h);
LayerStatus call_enter_event_mode(Instance* c, const char* fn);
/* missing: what the front found NULL among its output arguments, as the message says it (NULL: none), refused after
 * the mode and state checks */
LayerStatus call_event_update(Instance* c, const char* fn, const char* missing, double* next); /* *next: INFINITY when none */
LayerStatus call_enter_continuous_time(Instance* c, const char* fn);
LayerStatus call_completed_step(Instance* c, const char* fn, const char* missing, int* enter_event);
LayerStatus call_set_time(Instance* c, const char* fn, double t);
/* what: the count's name in the version's signature (nx, nContinuousStates) */
LayerStatus call_set_states(Instance* c, const char* fn, const char* what, const double x[], size_t nx);
LayerStatus call_get_derivatives(Instance* c, const char* fn, const char* what, double dx[], size_t nx);
LayerStatus call_get_states(Instance* c, const char* fn, const char* what, double x[], size_t nx);
LayerStatus call_get_nominals(Instance* c, const char* fn, const char* what, double x[], size_t nx);
LayerStatus call_get_event_indicators(Instance* c, const char* fn, const char* what, double z[], size_t nz);
LayerStatus call_get_fmu_state(Instance* c, const char* fn, void** FMUstate);
LayerStatus call_set_fmu_state(Instance* c, const char* fn, void* FMUstate);
LayerStatus call_free_fmu_state(Instance* c, const char* fn, void** FMUstate);
LayerStatus call_serialized_size(Instance* c, const char* fn, void* FMUstate, size_t* size);
LayerStatus call_serialize(Instance* c, const char* fn, const char* size_fn, void* FMUstate, unsigned char* out,
                           size_t size);
LayerStatus call_deserialize(Instance* c, const char* fn, const unsigned char* p, size_t size, void** FMUstate);

/* ------------------------------------------------------------------ what a backend provides
 * Each returns the worst status it logged; LAYER_ERROR means the call failed (the layer then puts the
 * instance in its error state). The layer has checked the state machine and the arguments before. */
int backend_ready(const Model* m, char* err, size_t errn);  /* once per process; 0 with err: unusable */
LayerStatus backend_create(Instance* c);                      /* c->backend, a fresh slave */
void backend_destroy(Instance* c);                           /* frees c->backend */
LayerStatus backend_reset(Instance* c);                       /* a fresh slave in place of c->backend */
LayerStatus backend_setup_experiment(Instance* c, int tolerance_defined, double tolerance, double start,
                                    int stop_defined, double stop);
LayerStatus backend_enter_init(Instance* c);
LayerStatus backend_exit_init(Instance* c);
LayerStatus backend_terminate(Instance* c);
/* values of vr[0..n) into out (T_STRING: *strings gets n malloc'd strings, which the layer keeps) */
LayerStatus backend_get(Instance* c, const char* fn, int type, const LayerVr vr[], size_t n, void* out,
                       char*** strings);
LayerStatus backend_set(Instance* c, const char* fn, int type, const LayerVr vr[], size_t n,
                       const void* in);
/* *completed = 0: the slave refused the step (it logged why) and stays consistent (LAYER_DISCARD) */
LayerStatus backend_do_step(Instance* c, double t, double h, int* completed);
/* FMU states: an opaque copy of everything the slave holds */
void* backend_state_get(Instance* c, LayerStatus* st);
LayerStatus backend_state_set(Instance* c, void* state);
void backend_state_free(void* state);
/* Model exchange (called only for an instance of a model that declares it). Non-finite states or derivatives
 * answer LAYER_DISCARD (logged, nothing changed). */
size_t backend_nx(Instance* c);                           /* continuous states */
LayerStatus backend_set_time(Instance* c, double t);
LayerStatus backend_get_states(Instance* c, double* x);    /* backend_nx(c) values */
LayerStatus backend_set_states(Instance* c, const double* x);
LayerStatus backend_derivatives(Instance* c, double* dx);
LayerStatus backend_nominals(Instance* c, double* x);
/* an event at the current time: the discrete states updated; *next: the next time event (INFINITY: none) */
LayerStatus backend_event(Instance* c, double* next);
/* an integrator step accepted at the current time; *enter_event: a step event is due */
LayerStatus backend_completed_step(Instance* c, int* enter_event);
/* the serialised form of a state (malloc'd); s->data is the backend's, s->time and s->start_time the layer's */
LayerStatus backend_state_to_bytes(Instance* c, const State* s, unsigned char** data, size_t* n);
void* backend_state_from_bytes(Instance* c, const unsigned char* data, size_t n, LayerStatus* st);

#endif
