/*
 * The native HighGainObserver FMU (high_gain_observer.py): `observer_omega` and `observer_v` from the measured pose, over the C equations (cdl_core.c), with the Python slave's parameter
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
#define OBSERVER_VARIABLES(X) \
    X(O_POSE, "x") \
    X(O_OUT, "v_hat") \
    X(O_EPS, "eps") \
    X(O_L1, "l1") \
    X(O_L2, "l2") \
    X(O_VMAX, "v_max") \
    X(O_WMAX, "omega_max") \
    X(O_RAW_W, "omega_hat_unsat") \
    X(O_RAW_V, "v_hat_unsat")
enum { OBSERVER_VARIABLES(NATIVE_ENUM) };
static const char* const OBSERVER_VARS[] = {OBSERVER_VARIABLES(NATIVE_NAME) NULL};
typedef struct {
    double x_hat[4]; /* [theta_hat, omega_hat, p_x_hat, v_hat] */
} ObserverState;
STATE_IS_DOUBLES(ObserverState);
typedef struct {
    double op[5]; /* observer (eps, l1, l2, v_max, omega_max) */
    double h_max; /* the RK4 stability limit of a step */
} ObserverAux;

static int observer_init(NativeInst* n, int fresh, char* err, size_t errn) {
    ObserverAux* aux = AUX(ObserverAux, n);
    double* op = aux->op;
    for (int i = 0; i < 5; i++) op[i] = R(n, O_EPS + i);
    if (!native_check_positive(err, errn, "eps", op[0]) || !native_check_positive(err, errn, "v_max", op[3]) ||
        !native_check_positive(err, errn, "omega_max", op[4]) || !native_check_finite(err, errn, "l1", op[1]) || !native_check_finite(err, errn, "l2", op[2]))
        return 0;
    if (!(op[1] > 0.0 && op[2] > 0.0)) {
        char a[40], b[40];
        native_repr(op[1], a, sizeof a);
        native_repr(op[2], b, sizeof b);
        snprintf(err, errn, "l1, l2 must make [[-l1, 1], [-l2, 0]] Hurwitz, i.e. l1 > 0 and l2 > 0 (got l1=%s, l2=%s)",
                 a, b);
        return 0;
    }
    ObserverParams p = {op[0], op[1], op[2], op[3], op[4]};
    aux->h_max = cdl_rk4_stable_step(&p);
    if (n->solver_step > aux->h_max) {
        snprintf(err, errn, "solver_step = %g s is beyond the observer's RK4 stability limit %.3g s (about 2.6 eps, "
                 "eps = %g s): its estimates would diverge; set solver_step below the limit, or a larger eps",
                 n->solver_step, aux->h_max, op[0]);
        return 0;
    }
    if (fresh) {
        const double* pose = RP(n, O_POSE); /* theta_hat(0) = theta(0), p_x_hat(0) = p_x(0), no peaking */
        cdl_observer_init(pose[0], pose[1], pose[2], STATE(ObserverState, n)->x_hat);
    }
    return 1;
}

/* the estimates before the saturation: the states a model-exchange host integrates */
static void observer_publish_raw(NativeInst* n) {
    const double* x_hat = STATE(ObserverState, n)->x_hat;
    R(n, O_RAW_W) = x_hat[1];
    R(n, O_RAW_V) = x_hat[3];
}

static void observer_refresh(NativeInst* n) {
    cdl_observer_outputs(STATE(ObserverState, n)->x_hat, AUX(ObserverAux, n)->op, RP(n, O_OUT));
    observer_publish_raw(n);
}

static int observer_step(NativeInst* n, double t, double h, char* err, size_t errn) {
    (void)t;
    const ObserverAux* a = AUX(ObserverAux, n);
    if (h > a->h_max) {
        snprintf(err, errn, "%s: the step h = %g s is beyond the observer's RK4 stability limit %.3g s (about 2.6 eps, "
                 "eps = %g s): its estimates would diverge; use a shorter communication step or a larger eps",
                 n->instance_name, h, a->h_max, a->op[0]);
        return 0;
    }
    cdl_observer_step(STATE(ObserverState, n)->x_hat, RP(n, O_POSE), RP(n, O_OUT), a->op, h);
    observer_publish_raw(n);
    return 1;
}

/* model exchange: the state x_hat = [theta_hat, omega_hat, p_x_hat, v_hat]; `observer_omega`, `observer_v` driven
 * by the measured pose */
static void observer_get_states(const NativeInst* n, double* z) {
    memcpy(z, STATE(const ObserverState, n)->x_hat, 4 * sizeof(double));
}
static void observer_set_states(NativeInst* n, const double* z) { memcpy(STATE(ObserverState, n)->x_hat, z, 4 * sizeof(double)); }

static void observer_derivatives(NativeInst* n, double* dz) {
    const double *op = AUX(ObserverAux, n)->op, *x_hat = STATE(ObserverState, n)->x_hat;
    ObserverParams p = {op[0], op[1], op[2], op[3], op[4]};
    const double* pose = RP(n, O_POSE);
    cdl_observer_field(x_hat[0], x_hat[1], x_hat[2], x_hat[3], pose[0], pose[1], pose[2], &p, dz);
}

static const NativeMe OBSERVER_ME = {4, "der(theta_hat)", observer_get_states, observer_set_states,
                                     observer_derivatives, 0, NULL, NULL, NULL};

const NativeModel NATIVE_HIGH_GAIN_OBSERVER = {"HighGainObserver", DOUBLES(ObserverState), DOUBLES(ObserverAux),
                                              OBSERVER_VARS, observer_init, observer_refresh, observer_step, 0, 0,
                                              &OBSERVER_ME, NULL};
