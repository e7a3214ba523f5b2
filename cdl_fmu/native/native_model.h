/*
 * A native FMU's model, as the native backend (cdl_fmu/boundary/backend_native.c) runs it: the value
 * tables by value reference (as the Python slaves' table-backed base keeps them), an internal state
 * that FMU states copy, and four functions per model (models.c). The variables a model uses are found
 * by name in the modelDescription's declarations when an instance is made, so the C code does not
 * depend on the order of the declarations (cdl_fmu/fmi/interface.py).
 */
#ifndef CDLFMU_NATIVE_MODEL_H
#define CDLFMU_NATIVE_MODEL_H

#include <stddef.h>

#define NATIVE_MAX_VARS 48
#define NATIVE_ERR 1024

struct NativeModel;

typedef struct NativeInst {
    const char* instance_name;
    const void* model_info;  /* the layer's Model (the declarations) */
    double* r;               /* Real values, by value reference */
    int* iv;                 /* Integer values, by value reference */
    char** sv;               /* String values, by value reference */
    size_t nr, ni, ns;
    double* x;               /* the internal state (part of an FMU state) */
    size_t nx;
    double* aux;             /* derived from the parameters at initialization (not part of an FMU state) */
    size_t naux;
    int initialized, dirty;
    char* failure;           /* the first failure: later steps are refused with it */
    double start_time;
    double solver_step;      /* 0: the model has no internal step */
    const struct NativeModel* m;
    size_t vr[NATIVE_MAX_VARS]; /* the model's variables (first value reference of each block) */
} NativeInst;

typedef struct NativeModel {
    const char* name;  /* the modelName it implements */
    size_t nx, naux;   /* doubles of internal state and of derived data */
    /* names of the model's variables, in the order of vr[] (NULL-terminated); each name must exist as a Real
     * variable, or as an Integer/String one when prefixed by "I:" or "S:" */
    const char* const* vars;
    /* exit of initialization (fresh = 1) or a restored state (fresh = 0: keep x and the outputs): validate
     * the parameters, set up aux, and with fresh the initial state and outputs; 0 with a message on error */
    int (*init)(NativeInst* n, int fresh, char* err, size_t errn);
    /* every output from the inputs and the state */
    void (*refresh)(NativeInst* n);
    /* one (sub)step from t over h with the inputs held; 0 with a message when the step is refused */
    int (*step)(NativeInst* n, double t, double h, char* err, size_t errn);
} NativeModel;

/* the models of models.c, by modelName (NULL: none) */
const NativeModel* native_model(const char* model_name);
/* the model's internal state resized to nx doubles (its length may follow a parameter); 0: out of memory */
int native_resize_state(NativeInst* n, size_t nx);
/* Python's repr() of a float, for messages that read as the Python flavour's */
void native_repr(double v, char* out, size_t n);

#endif
