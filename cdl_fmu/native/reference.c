/*
 * The native EllipseReference FMU (ellipse_reference.py): the reference ellipse and its signals (section 5), over the C equations (cdl_core.c), with the Python slave's parameter
 * checks and messages. See native_model.h.
 */
#if defined(_WIN32)
#define __USE_MINGW_ANSI_STDIO 1 /* C99 printf (%zu, two-digit exponents) with mingw-w64 */
#endif
#include <math.h>
#include <stddef.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#include "cdl_core.h"
#include "native_model.h"

/* the variables the model uses: its names for them, and their names in the declarations (cdl_fmu/slaves/interface.py),
 * once: the enum and the name table follow from it */
#define REFERENCE_VARIABLES(X) \
    X(E_OUT, "x_r") \
    X(E_CX, "c_x") \
    X(E_CY, "c_y") \
    X(E_AX, "a_x") \
    X(E_AY, "a_y") \
    X(E_PHASE, "phase") \
    X(E_RATE, "rate")
enum { REFERENCE_VARIABLES(NATIVE_ENUM) };
static const char* const REFERENCE_VARS[] = {REFERENCE_VARIABLES(NATIVE_NAME) NULL};
typedef struct {
    double t; /* the current time */
} ReferenceState;
STATE_IS_DOUBLES(ReferenceState);
typedef struct {
    double ep[6]; /* ellipse (c_x, c_y, a_x, a_y, phase, rate) */
} ReferenceAux;

static int reference_init(NativeInst* n, int fresh, char* err, size_t errn) {
    double* ep = AUX(ReferenceAux, n)->ep;
    for (int i = 0; i < 6; i++) ep[i] = R(n, E_CX + i);
    if (!native_check_finite(err, errn, "c_x", ep[0]) || !native_check_finite(err, errn, "c_y", ep[1]) || !native_check_finite(err, errn, "phase", ep[4]))
        return 0;
    if (!native_check_positive(err, errn, "a_x", ep[2]) || !native_check_positive(err, errn, "a_y", ep[3])) return 0;
    if (!(isfinite(ep[5]) && ep[5] != 0.0)) return native_bad(err, errn, "rate", "finite and non-zero", ep[5]);
    if (fresh) STATE(ReferenceState, n)->t = *n->start_time;
    return 1;
}

static void reference_refresh(NativeInst* n) {
    cdl_reference_outputs(STATE(ReferenceState, n)->t, AUX(ReferenceAux, n)->ep, RP(n, E_OUT));
}

static int reference_step(NativeInst* n, double t, double h, char* err, size_t errn) {
    (void)err; (void)errn;
    STATE(ReferenceState, n)->t = t + h;
    reference_refresh(n);
    return 1;
}

static void reference_set_time(NativeInst* n, double t) { STATE(ReferenceState, n)->t = t; }

const NativeModel NATIVE_ELLIPSE_REFERENCE = {"EllipseReference", DOUBLES(ReferenceState), DOUBLES(ReferenceAux),
                                             REFERENCE_VARS, reference_init, reference_refresh, reference_step, 0, 0,
                                             NULL, reference_set_time};
