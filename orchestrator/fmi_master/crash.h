/* A crash inside an FMU named in one line (crash.c): what the master leaves for the signal handler before each FMI
 * call, and the tables it names the call from. Shared by crash.c and the compiled loop (loop.c); mirrored by
 * orchestrator/fmi_master/crash.py, which owns the breadcrumb's memory. */
#ifndef CDL_CRASH_H
#define CDL_CRASH_H

#include <stdint.h>

/* the FMI functions the master can name (a call's code: instance * CDL_CRASH_FUNCTIONS + function + 1) */
#define CDL_CRASH_FUNCTIONS 128

/* The compiled loop's plan as the handler names its calls, made once when the plan is compiled (compiled.py). */
typedef struct CdlCrashPlan {
    const void* ops;              /* the loop's rows of ops (loop.c's Op) */
    int64_t op_size;              /* the bytes of a row */
    int64_t n_ops;
    const int64_t* site;          /* per row: its FMI call's code (as CdlCrumb.call), 0: no FMU call, -1: the
                                   * instances' events (CdlCrumb.event_who and event_fn say which call) */
    int64_t step_first, step_n;   /* the rows of the step program: their time is the step's start, t_{k-1} */
    const int64_t* ids;           /* per instance of the loop: its name (crash.py's instance id) */
    int64_t n_ids;                /* the loop's instances */
    const uint8_t* fmi3;          /* per instance of the loop: its functions are FMI 3.0's (NULL: none is) */
    int64_t event_fn[2][3];       /* an event's calls, FMI 2.0 and 3.0: enter event mode, the discrete states,
                                   * enter continuous-time mode (function indices) */
} CdlCrashPlan;

/* The breadcrumb: one store before an FMI call says which it is. */
typedef struct CdlCrumb {
    int64_t call;                 /* the master's own call under way (Python: set-up, FMU states, the interpreted
                                   * loop): instance * CDL_CRASH_FUNCTIONS + function + 1; 0: none */
    int64_t k;                    /* the communication point under way: t = k h */
    double h;                     /* the communication step (0 before a run) */
    const void* op;               /* the compiled loop: the row of the op under way (NULL: none) */
    const CdlCrashPlan* plan;     /* the compiled loop running, with its tables (NULL: none runs) */
    int64_t event_who;            /* an events op: the instance whose event is handled */
    int64_t event_fn;             /* and its call: 0 enter event mode, 1 the discrete states, 2 continuous time */
} CdlCrumb;

#endif
