/*
 * The slave protocol: what a slave of ours does between FMI calls, whatever computes its equations and whatever
 * FMI version calls it. One implementation for both backends (backend_native.c over the C models,
 * backend_python.c's fast path over a Python slave's _step and _refresh):
 *
 *   - a table of the Real values by value reference, shared with what computes them;
 *   - outputs with direct feedthrough computed again (refresh) when read after an input changed;
 *   - a step: refused while the instance has failed (the failure latch), refused for a non-finite input, split
 *     into the fewest equal substeps no longer than the step limit (t = t0 + j dt, inputs held), then every value
 *     checked finite.
 *
 * The Python slaves' base class (TableSlave, cdl_fmu/slaves/base.py) does the same where PythonFMU's own binary
 * runs them; tests hold the two to the same bits and messages.
 */
#ifndef CDLFMU_SLAVE_H
#define CDLFMU_SLAVE_H

#include <stddef.h>
#include <stdint.h>

/* the flags of a slave's table (one byte each, shared with the Python slave's table) */
enum { SLAVE_DIRTY = 0, SLAVE_INITIALIZED = 1, SLAVE_FAILED = 2 };

/* why slave_step refuses a step before or after it (SlaveProtocol.refuse) */
enum { SLAVE_LATCHED = 1, SLAVE_NONFINITE_INPUT = 2, SLAVE_NONFINITE_AFTER = 3 };

/* the protocol's answers (a substep, a refusal, a step): the step was done; it was refused (the backend recorded
 * why, the slave is consistent); an error (not a refusal); or deferred: refused before it began, and the backend
 * takes the step its own way (the Python backend's entry point, which words the cause itself) */
enum { SLAVE_ERROR = -1, SLAVE_REFUSED = 0, SLAVE_DONE = 1, SLAVE_DEFERRED = 2 };

typedef struct SlaveProtocol {
    const char* name;                 /* the instance's, for messages */
    const char* const* names;         /* the Real variables' names by value reference, for messages (NULL: the
                                       * backend words its own) */
    double* r;                        /* the Real values by value reference */
    size_t nr;
    unsigned char* flags;             /* [SLAVE_DIRTY, SLAVE_INITIALIZED, SLAVE_FAILED] */
    const unsigned char* feedthrough; /* per Real value reference: computed by refresh (read after a change) */
    const intptr_t* inputs;           /* the value references of the Real inputs */
    size_t n_inputs;
    const double* limit;              /* the step limit (solver_step; inf: none) */
    void* self;                       /* the backend's */
    /* one substep from t over h, inputs held: SLAVE_DONE, SLAVE_REFUSED (the backend recorded why) or SLAVE_ERROR */
    int (*step)(void* self, double t, double h);
    /* every output refresh computes, from the inputs and the state: 1 done, 0 failed (recorded by the backend) */
    int (*refresh)(void* self);
    /* a step this protocol refuses (why, the step, the message naming the cause; NULL for SLAVE_LATCHED, whose
     * message is the recorded failure's): the backend records or reports it and returns slave_step's answer
     * (SLAVE_REFUSED, SLAVE_ERROR, or SLAVE_DEFERRED for a refusal before the step) */
    int (*refuse)(void* self, int why, double t, double h, const char* message);
} SlaveProtocol;

/* Whether reading these value references needs a refresh first (a feedthrough output after an input changed). */
int slave_needs_refresh(const SlaveProtocol* s, const unsigned int vr[], size_t n);
/* The refresh, if a read of these needs one: 1 done (or none needed), 0 it failed. */
int slave_prepare_read(SlaveProtocol* s, const unsigned int vr[], size_t n);
/* Values into the table (an input changed: the feedthrough outputs are computed again when read). */
void slave_write(SlaveProtocol* s, const unsigned int vr[], size_t n, const double* in);
/* The fewest equal substeps of h no longer than the step limit, and their length. */
size_t slave_substeps(const SlaveProtocol* s, double h, double* dt);
/* A step from t over h: one of the protocol's answers (see above). */
int slave_step(SlaveProtocol* s, double t, double h);

#endif
