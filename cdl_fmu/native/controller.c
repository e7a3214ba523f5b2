/*
 * The native CdlController FMU (cdl_controller.py): `uc`, `input_actual`, `weight_updating_law`, `W_bar` and `input_exp`, over the C equations (cdl_core.c), with the Python slave's parameter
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
#define CONTROLLER_VARIABLES(X) \
    X(CTL_POSE, "x") \
    X(CTL_EST, "v_hat") \
    X(CTL_REF, "x_r") \
    X(CTL_NSUM, "neighbour_sum[1,1]") \
    X(CTL_FT, "tau_right") \
    X(CTL_NORMS, "W_hat_norm1_v") \
    X(CTL_COVERED, "wbar_covered") \
    X(CTL_W, "W_hat[1,1]") \
    X(CTL_WBAR, "W_bar[1,1]") \
    X(CTL_KX, "Kx") \
    X(CTL_KY, "Ky") \
    X(CTL_KTH, "Kth") \
    X(CTL_KU, "Ku") \
    X(CTL_GAMMA, "Gamma") \
    X(CTL_GAMMA_L, "gamma") \
    X(CTL_BETA, "beta") \
    X(CTL_DEGREE, "degree") \
    X(CTL_M, "m") \
    X(CTL_I, "I") \
    X(CTL_D, "d") \
    X(CTL_RR, "R") \
    X(CTL_RW, "r") \
    X(CTL_VMIN, "rbf_v_min") \
    X(CTL_VMAX, "rbf_v_max") \
    X(CTL_WMIN, "rbf_omega_min") \
    X(CTL_WMAX, "rbf_omega_max") \
    X(CTL_SIGMA, "rbf_sigma") \
    X(CTL_TA, "wbar_start") \
    X(CTL_TB, "wbar_end") \
    X(CTL_WL, "W_learned[1,1]") \
    X(CTL_MODE, "S:mode")
enum { CONTROLLER_VARIABLES(NATIVE_ENUM) };
static const char* const CONTROLLER_VARS[] = {CONTROLLER_VARIABLES(NATIVE_NAME) NULL};
typedef struct {
    double integral[2 * NN]; /* the integral of W_hat over the part of the window [t_a, t_b] passed so far */
    double covered;          /* the length of that part: W_bar = integral / covered */
    double W_prev[2 * NN];   /* the weights at the last completed step (where model exchange goes on) */
    double t_prev;           /* and its time */
} ControllerState;
STATE_IS_DOUBLES(ControllerState);
FIELD_AT(ControllerState, covered, 2 * NN);
FIELD_AT(ControllerState, W_prev, 2 * NN + 1);
FIELD_AT(ControllerState, t_prev, 4 * NN + 1);
typedef struct {
    int learning;      /* mode 'learning' (else 'experience': the weights are held) */
    double vp[5];      /* vehicle (m, I, d, R, r) */
    double cp[7];      /* controller (Kx, Ky, Kth, Ku, Gamma, gamma, beta) */
    double mu_v[NN];   /* the RBF centres */
    double mu_w[NN];
    double S[NN];      /* S(X) at the current inputs */
    double u_tilde[2]; /* and u_tilde */
    double work[2 * NN];
} ControllerAux;

static void publish_wbar(NativeInst* n) {
    const ControllerState* x = STATE(ControllerState, n);
    double covered = x->covered;
    R(n, CTL_COVERED) = covered;
    double* Wbar = RP(n, CTL_WBAR);
    for (int i = 0; i < 2 * NN; i++) Wbar[i] = covered <= 0.0 ? 0.0 : x->integral[i] / covered;
}

static int controller_init(NativeInst* n, int fresh, char* err, size_t errn) {
    const char* mode = n->sv[n->vr[CTL_MODE]];
    int learning = strcmp(mode, "learning") == 0;
    if (!learning && strcmp(mode, "experience") != 0) {
        snprintf(err, errn, "mode must be 'learning' or 'experience' (got '%s')", mode);
        return 0;
    }
    ControllerAux* aux = AUX(ControllerAux, n);
    ControllerState* x = STATE(ControllerState, n);
    aux->learning = learning;
    double* cp = aux->cp;
    double* vp = aux->vp;
    for (int i = 0; i < 7; i++) cp[i] = R(n, CTL_KX + i);
    static const char* const CN[7] = {"Kx", "Ky", "Kth", "Ku", "Gamma", "gamma", "beta"};
    for (int i = 0; i < 5; i++)
        if (!native_check_positive(err, errn, CN[i], cp[i])) return 0;
    for (int i = 5; i < 7; i++)
        if (!native_check_nonnegative(err, errn, CN[i], cp[i])) return 0;
    static const int V[5] = {CTL_M, CTL_I, CTL_D, CTL_RR, CTL_RW};
    for (int i = 0; i < 5; i++) vp[i] = R(n, V[i]);
    if (!native_vehicle_ok(vp, err, errn)) return 0;
    double v_min = R(n, CTL_VMIN), v_max = R(n, CTL_VMAX), w_min = R(n, CTL_WMIN), w_max = R(n, CTL_WMAX), sigma = R(n, CTL_SIGMA);
    if (!native_check_positive(err, errn, "sigma", sigma) || !native_check_finite(err, errn, "v_min", v_min) || !native_check_finite(err, errn, "v_max", v_max) ||
        !native_check_finite(err, errn, "omega_min", w_min) || !native_check_finite(err, errn, "omega_max", w_max))
        return 0;
    if (!(v_max > v_min)) {
        char a[40], b[40];
        native_repr(v_min, a, sizeof a);
        native_repr(v_max, b, sizeof b);
        snprintf(err, errn, "v_max must be > v_min (got %s, %s)", a, b);
        return 0;
    }
    if (!(w_max > w_min)) {
        char a[40], b[40];
        native_repr(w_min, a, sizeof a);
        native_repr(w_max, b, sizeof b);
        snprintf(err, errn, "omega_max must be > omega_min (got %s, %s)", a, b);
        return 0;
    }
    double degree = R(n, CTL_DEGREE);
    if (!(isfinite(degree) && degree >= 0)) return native_bad(err, errn, "degree", "a finite number >= 0", degree);
    cdl_centres(5, 5, v_min, v_max, w_min, w_max, aux->mu_v, aux->mu_w);
    const double* WL = RP(n, CTL_WL);
    for (int i = 0; i < 2 * NN; i++)
        if (!isfinite(WL[i])) { snprintf(err, errn, "W_learned must be finite"); return 0; }
    double t_a = R(n, CTL_TA), t_b = R(n, CTL_TB);
    if (!(isfinite(t_a) && isfinite(t_b) && t_b > t_a)) {
        char a[40], b[40];
        native_repr(t_a, a, sizeof a);
        native_repr(t_b, b, sizeof b);
        snprintf(err, errn, "wbar_end must be > wbar_start (got %s, %s)", a, b);
        return 0;
    }
    if (fresh) {
        double* W = RP(n, CTL_W); /* the weights live in the W_hat outputs */
        for (int i = 0; i < 2 * NN; i++) W[i] = learning ? 0.0 : WL[i];
        for (int i = 0; i < 2 * NN; i++) x->integral[i] = 0.0;
        x->covered = 0.0;
        for (int i = 0; i < 2 * NN; i++) x->W_prev[i] = W[i];
        x->t_prev = *n->start_time;
        for (int i = 0; i < NN; i++) aux->S[i] = 0.0;
        aux->u_tilde[0] = aux->u_tilde[1] = 0.0;
    }
    cdl_weight_norm1(RP(n, CTL_W), NN, RP(n, CTL_NORMS));
    publish_wbar(n);
    return 1;
}

static void controller_refresh(NativeInst* n) {
    ControllerAux* a = AUX(ControllerAux, n);
    cdl_controller_outputs(RP(n, CTL_POSE), RP(n, CTL_EST), RP(n, CTL_REF), RP(n, CTL_W), a->mu_v, a->mu_w, NN,
                       R(n, CTL_SIGMA), a->vp, a->cp, a->S, a->u_tilde, RP(n, CTL_FT));
}

static int controller_step(NativeInst* n, double t, double h, char* err, size_t errn) {
    (void)err; (void)errn;
    ControllerAux* a = AUX(ControllerAux, n);
    ControllerState* x = STATE(ControllerState, n);
    if (!a->learning) return 1;
    if (NATIVE_DIRTY(n)) controller_refresh(n); /* S(X) and u_tilde at the current inputs, held over the step */
    double covered = cdl_controller_learn(RP(n, CTL_W), a->S, a->u_tilde, RP(n, CTL_NSUM), NN, R(n, CTL_DEGREE), a->cp, t,
                                      h, x->integral, R(n, CTL_TA), R(n, CTL_TB), RP(n, CTL_NORMS), a->work);
    if (covered > 0.0) { /* the mean only moves while the window is open */
        x->covered += covered;
        publish_wbar(n);
    }
    /* the window's last point, where a model-exchange instance restored from this state goes on */
    memcpy(x->W_prev, RP(n, CTL_W), 2 * NN * sizeof(double));
    x->t_prev = t + h;
    return 1;
}

/* model exchange: the state W_hat (its outputs); `weight_updating_law` as W_hat' = c - a W_hat with S(X), u_tilde
 * at the current inputs (learning; zero in experience: `input_exp`) */
static void controller_get_states(const NativeInst* n, double* z) { memcpy(z, &n->r[n->vr[CTL_W]], 2 * NN * sizeof(double)); }

static void controller_set_states(NativeInst* n, const double* z) {
    memcpy(RP(n, CTL_W), z, 2 * NN * sizeof(double));
    cdl_weight_norm1(RP(n, CTL_W), NN, RP(n, CTL_NORMS));
}

static void controller_derivatives(NativeInst* n, double* dz) {
    const ControllerAux* aux = AUX(ControllerAux, n);
    if (!aux->learning) {
        for (int i = 0; i < 2 * NN; i++) dz[i] = 0.0;
        return;
    }
    const double* cp = aux->cp; /* Kx, Ky, Kth, Ku, Gamma, gamma, beta */
    const double *S = aux->S, *u_tilde = aux->u_tilde, *nsum = RP(n, CTL_NSUM), *W = RP(n, CTL_W);
    double a = cp[5] + cp[6] * R(n, CTL_DEGREE);
    for (int i = 0; i < NN; i++)
        for (int j = 0; j < 2; j++) {
            double c = cp[4] * S[i] * u_tilde[j] + cp[6] * nsum[2 * i + j];
            dz[2 * i + j] = c - a * W[2 * i + j];
        }
}

/* W_bar: the trapezoid of W_hat over the completed step inside the window (`W_bar`, as in co-simulation) */
static int controller_completed(NativeInst* n) {
    ControllerState* x = STATE(ControllerState, n);
    double* W = RP(n, CTL_W);
    double covered = cdl_window_segment(x->integral, 2 * NN, R(n, CTL_TA), R(n, CTL_TB), x->t_prev, x->W_prev, *n->time, W);
    if (covered > 0.0) {
        x->covered += covered;
        publish_wbar(n);
    }
    memcpy(x->W_prev, W, 2 * NN * sizeof(double));
    x->t_prev = *n->time;
    return 0;
}

/* the window's start and end are time events */
static double controller_next_event(const NativeInst* n) {
    double t_a = R(n, CTL_TA), t_b = R(n, CTL_TB);
    if (*n->time < t_a) return t_a;
    if (*n->time < t_b) return t_b;
    return INFINITY;
}

static void controller_event(NativeInst* n) { publish_wbar(n); }

static const NativeMe CONTROLLER_ME = {2 * NN, "der(W_hat[1,1])", controller_get_states, controller_set_states,
                                       controller_derivatives, 1, controller_next_event, controller_completed,
                                       controller_event};

/* the controller's outputs with direct feedthrough (tau_right, tau_left, x_e, y_e, theta_e, nn_v, nn_omega): its
 * weights, their norms and W_bar are kept in the table as they change */
const NativeModel NATIVE_CDL_CONTROLLER = {"CdlController", DOUBLES(ControllerState), DOUBLES(ControllerAux),
                                          CONTROLLER_VARS, controller_init, controller_refresh, controller_step,
                                          CTL_FT, 7, &CONTROLLER_ME, NULL};
/* a trained controller (cdl-cosim export-controller): the same model under its own name */
const NativeModel NATIVE_TRAINED_CDL_CONTROLLER = {"TrainedCdlController", DOUBLES(ControllerState),
                                                  DOUBLES(ControllerAux), CONTROLLER_VARS, controller_init,
                                                  controller_refresh, controller_step, CTL_FT, 7, &CONTROLLER_ME,
                                                  NULL};
