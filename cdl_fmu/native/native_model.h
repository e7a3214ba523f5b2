/*
 * A native FMU's model, as the native backend (cdl_fmu/fmi_layer/backend_native.c) runs it: the value
 * tables by value reference (as the Python slaves' table-backed base keeps them), an internal state
 * that FMU states copy, and four functions per model, one model per file (plant.c, observer.c, reference.c,
 * controller.c, sensor.c, exchange.c; models.c finds them by modelName). The variables a model uses are found
 * by name in the modelDescription's declarations once per model (the backend shares them among its instances),
 * so the C code does not depend on the order of the declarations (cdl_fmu/slaves/interface.py).
 */
#ifndef CDLFMU_NATIVE_MODEL_H
#define CDLFMU_NATIVE_MODEL_H

#include <stddef.h>

#include "slave.h"

#define NATIVE_MAX_VARS 48
/* the RBF network's neurons: the 5 x 5 lattice (N_V x N_OMEGA of cdl_fmu/slaves/interface.py); a weight matrix is
 * NN x 2 */
#define NN 25
#define NATIVE_ERR 1024
#define NATIVE_DIRTY(n) ((n)->flags[SLAVE_DIRTY])

/* A model's variables are declared once, as X(its name for one, its name in the declarations) in a list macro; the
 * enum of its names and the table of declared names follow from the list (a name prefixed "I:" or "S:" is an
 * Integer or String variable, else a Real one). */
#define NATIVE_ENUM(id, name) id,
#define NATIVE_NAME(id, name) name,

/* the Real value of a model's variable k, and its address (a block of values from there on) */
#define R(n, k) ((n)->r[(n)->vr[k]])
#define RP(n, k) (&(n)->r[(n)->vr[k]])

/* Each model keeps its internal state and its derived data as a typed struct (Reference-FMUs' ModelData) over the
 * backend's buffers n->state and n->aux (whole doubles). FMU states copy and serialise n->state as it lies in memory, so
 * a state struct fills whole doubles without padding (STATE_IS_DOUBLES) and its serialised form is its fields in
 * order; the derived data is never copied. */
#define STATE(T, n) ((T*)(n)->state)
#define AUX(T, n) ((T*)(n)->aux)
#define DOUBLES(T) ((sizeof(T) + sizeof(double) - 1) / sizeof(double))
#define STATE_IS_DOUBLES(T) typedef char T##_is_doubles[sizeof(T) % sizeof(double) == 0 ? 1 : -1]
/* a field's place in a serialised state, in doubles: fixed, so that states saved by one build restore in another */
#define FIELD_AT(T, field, k) typedef char T##_##field##_at[offsetof(T, field) == (k) * sizeof(double) ? 1 : -1]

struct NativeModel;
struct NativeInst;

/* Model exchange of a model (FMI 2.0 and FMI 3.0): its continuous states, their derivatives and its events. The
 * derivatives are the very functions the co-simulation step integrates (cdl_core.c); a host's solver integrates
 * them instead. */
typedef struct NativeMe {
    size_t nx;             /* continuous states */
    const char* der_first; /* the first of the nx derivative variables der(...) (consecutive value references) */
    void (*get_states)(const struct NativeInst* n, double* z);
    void (*set_states)(struct NativeInst* n, const double* z);
    /* dz at the current time, states and inputs (after a refresh where refreshed is set) */
    void (*derivatives)(struct NativeInst* n, double* dz);
    int refreshed; /* the derivatives use what refresh computes (the controller's S(X) and u_tilde) */
    /* the time of the next time event after the current time (INFINITY: none) */
    double (*next_event)(const struct NativeInst* n);
    /* an integrator step was completed at the current time: 1 when that is an event (a step event) */
    int (*completed)(struct NativeInst* n);
    /* the discrete states at an event at the current time */
    void (*event)(struct NativeInst* n);
} NativeMe;

typedef struct NativeInst {
    const char* instance_name;
    double* r;               /* Real values, by value reference */
    int* iv;                 /* Integer values, by value reference */
    char** sv;               /* String values, by value reference */
    size_t nr, ni, ns;
    double* state;           /* the internal state (part of an FMU state) */
    size_t n_state;
    double* aux;             /* derived from the parameters at initialization (not part of an FMU state) */
    size_t naux;
    unsigned char flags[3];  /* the slave protocol's [SLAVE_DIRTY, SLAVE_INITIALIZED, SLAVE_FAILED] (slave.h) */
    char* failure;           /* the first failure: later steps are refused with it */
    const double* start_time; /* the layer's (Instance.start_time) */
    const double* time;      /* the layer's (Instance.time): model exchange, the time the host set */
    int me;                  /* instantiated for model exchange */
    double solver_step;      /* 0: the model has no internal step */
    const struct NativeModel* m;
    const size_t* vr;        /* the model's variables (first value reference of each block), shared by its instances */
    size_t der_vr;           /* model exchange: the first derivative variable's value reference */
    SlaveProtocol protocol;  /* the slave protocol over the tables (backend_native.c) */
    double step_limit;       /* solver_step, or inf for a model without one */
} NativeInst;

typedef struct NativeModel {
    const char* name;  /* the modelName it implements */
    size_t n_state, naux; /* doubles of internal state and of derived data */
    /* names of the model's variables, in the order of vr[] (NULL-terminated): see NATIVE_NAME */
    const char* const* vars;
    /* exit of initialization (fresh = 1) or a restored state (fresh = 0: keep x and the outputs): validate
     * the parameters, set up aux, and with fresh the initial state and outputs; 0 with a message on error */
    int (*init)(NativeInst* n, int fresh, char* err, size_t errn);
    /* every output from the inputs and the state */
    void (*refresh)(NativeInst* n);
    /* one (sub)step from t over h with the inputs held; 0 with a message when the step is refused */
    int (*step)(NativeInst* n, double t, double h, char* err, size_t errn);
    /* the only outputs refresh computes, with direct feedthrough: vars[ft_var] and the ft_count after it (ft_count
     * 0: refresh computes every output); the others stay in the table between refreshes */
    int ft_var;
    size_t ft_count;
    /* model exchange; a model without continuous states or events has only set_time, or nothing */
    const NativeMe* me;
    void (*set_time)(NativeInst* n, double t); /* NULL: its outputs do not depend on time */
} NativeModel;

/* the models, one per file */
extern const NativeModel NATIVE_UNICYCLE_PLANT, NATIVE_HIGH_GAIN_OBSERVER, NATIVE_ELLIPSE_REFERENCE,
    NATIVE_CDL_CONTROLLER, NATIVE_TRAINED_CDL_CONTROLLER, NATIVE_POSE_SENSOR, NATIVE_LAPLACIAN_EXCHANGE;

/* the models by modelName (NULL: none) */
const NativeModel* native_model(const char* model_name);
/* the model's internal state resized to n_state doubles (its length may follow a parameter); 0: out of memory */
int native_resize_state(NativeInst* n, size_t n_state);
/* Python's repr() of a float, for messages that read as the Python flavour's */
void native_repr(double v, char* out, size_t n);
/* The Python flavour's checks of a parameter (cdl_fmu/core/params.py), word for word: 1 when it holds, else 0 with
 * the message "<name> must be <rule> (got <repr>)" */
int native_bad(char* err, size_t errn, const char* name, const char* rule, double v);
int native_check_positive(char* err, size_t errn, const char* name, double v);
int native_check_nonnegative(char* err, size_t errn, const char* name, double v);
int native_check_finite(char* err, size_t errn, const char* name, double v);
/* VehicleParams.validate: m, I, R, r > 0, d >= 0 */
int native_vehicle_ok(const double vp[5], char* err, size_t errn);

#endif
