/*
 * The native FMUs' models over the C equations (cdl_core.c): what each Python slave of cdl_fmu/slaves does,
 * with the same parameter checks and messages. The native backend (backend_native.c) owns the value
 * tables, the internal substeps, the finite checks and the FMU states; a model validates, initialises,
 * refreshes its outputs and takes one (sub)step.
 */
#if defined(_WIN32)
#define __USE_MINGW_ANSI_STDIO 1 /* C99 printf (%zu, two-digit exponents) with mingw-w64 */
#endif
#include "native_model.h"

#include <math.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#include "cdl_core.h"

#define R(n, k) ((n)->r[(n)->vr[k]])
#define RP(n, k) (&(n)->r[(n)->vr[k]])

/* Each model keeps its internal state and its derived data as a typed struct (Reference-FMUs' ModelData) over the
 * backend's buffers n->x and n->aux (whole doubles). FMU states copy and serialise n->x as it lies in memory, so a
 * state struct fills whole doubles without padding (STATE_IS_DOUBLES) and its serialised form is its fields in
 * order; the derived data is never copied. */
#define STATE(T, n) ((T*)(n)->x)
#define AUX(T, n) ((T*)(n)->aux)
#define DOUBLES(T) ((sizeof(T) + sizeof(double) - 1) / sizeof(double))
#define STATE_IS_DOUBLES(T) typedef char T##_is_doubles[sizeof(T) % sizeof(double) == 0 ? 1 : -1]
/* a field's place in a serialised state, in doubles: fixed, so that states saved by one build restore in another */
#define FIELD_AT(T, field, k) typedef char T##_##field##_at[offsetof(T, field) == (k) * sizeof(double) ? 1 : -1]

void native_repr(double v, char* out, size_t n) {
    if (isnan(v)) { snprintf(out, n, "nan"); return; }
    if (isinf(v)) { snprintf(out, n, v > 0 ? "inf" : "-inf"); return; }
    char buf[48], digits[24];
    int p = 0;
    for (; p < 17; p++) { /* the shortest decimal that reads back as v, as Python's repr finds it */
        snprintf(buf, sizeof buf, "%.*e", p, v);
        if (strtod(buf, NULL) == v) break;
    }
    const char* q = buf;
    int neg = *q == '-';
    if (neg) q++;
    size_t nd = 0;
    for (; *q && *q != 'e'; q++)
        if (*q != '.') digits[nd++] = *q;
    digits[nd] = 0;
    int e = atoi(q + 1);
    char* o = out;
    size_t left = n;
#define PUT(...) do { int w = snprintf(o, left, __VA_ARGS__); if (w < 0 || (size_t)w >= left) return; o += w; left -= (size_t)w; } while (0)
    if (neg) PUT("-");
    if (e >= -4 && e < 16) { /* fixed notation, with at least one decimal */
        if (e >= 0) {
            for (int i = 0; i <= e; i++) PUT("%c", i < (int)nd ? digits[i] : '0');
            PUT(".");
            if ((int)nd > e + 1) PUT("%s", digits + e + 1); else PUT("0");
        } else {
            PUT("0.");
            for (int i = 0; i < -e - 1; i++) PUT("0");
            PUT("%s", digits);
        }
    } else { /* d.ddde+XX */
        PUT("%c", digits[0]);
        if (nd > 1) PUT(".%s", digits + 1);
        PUT("e%c%02d", e < 0 ? '-' : '+', e < 0 ? -e : e);
    }
#undef PUT
}

/* Python's message for a parameter out of its domain (cdl_fmu/core/params.py) */
static int bad(char* err, size_t errn, const char* name, const char* rule, double v) {
    char rv[40];
    native_repr(v, rv, sizeof rv);
    snprintf(err, errn, "%s must be %s (got %s)", name, rule, rv);
    return 0;
}

static int check_positive(char* err, size_t errn, const char* name, double v) {
    return (isfinite(v) && v > 0.0) ? 1 : bad(err, errn, name, "a finite number > 0", v);
}

static int check_nonnegative(char* err, size_t errn, const char* name, double v) {
    return (isfinite(v) && v >= 0.0) ? 1 : bad(err, errn, name, "a finite number >= 0", v);
}

static int check_finite(char* err, size_t errn, const char* name, double v) {
    return isfinite(v) ? 1 : bad(err, errn, name, "finite", v);
}

/* VehicleParams.validate */
static int vehicle_ok(const double vp[5], char* err, size_t errn) {
    return check_positive(err, errn, "m", vp[0]) && check_positive(err, errn, "I", vp[1]) && check_positive(err, errn, "R", vp[3]) &&
           check_positive(err, errn, "r", vp[4]) && check_nonnegative(err, errn, "d", vp[2]);
}

/* ================================================================ UnicyclePlant (unicycle_plant.py) */
enum { P_TAU, P_X, P_M, P_I, P_D, P_RR, P_RW, P_CV1, P_CV2, P_CW1, P_CW2, P_X0, P_Y0, P_TH0, P_V0, P_W0 };
static const char* const PLANT_VARS[] = {"tau_right", "x", "m", "I", "d", "R", "r", "c_v1", "c_v2", "c_w1", "c_w2",
                                         "x0", "y0", "theta0", "v0", "omega0", NULL};
typedef struct {
    double s[5]; /* [x, y, theta, v, omega] */
} PlantState;
STATE_IS_DOUBLES(PlantState);
typedef struct {
    double vp[5]; /* vehicle (m, I, d, R, r) */
    double fp[4]; /* friction (c_v1, c_v2, c_w1, c_w2) */
} PlantAux;

static int plant_init(NativeInst* n, int fresh, char* err, size_t errn) {
    double* vp = AUX(PlantAux, n)->vp;
    double* fp = AUX(PlantAux, n)->fp;
    static const int V[5] = {P_M, P_I, P_D, P_RR, P_RW};
    static const int F[4] = {P_CV1, P_CV2, P_CW1, P_CW2};
    for (int i = 0; i < 5; i++) vp[i] = R(n, V[i]);
    for (int i = 0; i < 4; i++) fp[i] = R(n, F[i]);
    if (!vehicle_ok(vp, err, errn)) return 0;
    static const char* const FN[4] = {"c_v1", "c_v2", "c_w1", "c_w2"};
    for (int i = 0; i < 4; i++)
        if (!check_finite(err, errn, FN[i], fp[i])) return 0;
    static const char* const INIT[5] = {"initial x", "initial y", "initial theta", "initial v", "initial omega"};
    for (int i = 0; i < 5; i++)
        if (!check_finite(err, errn, INIT[i], R(n, P_X0 + i))) return 0;
    if (fresh)
        for (int i = 0; i < 5; i++) STATE(PlantState, n)->s[i] = R(n, P_X0 + i);
    return 1;
}

static void plant_refresh(NativeInst* n) {
    const PlantAux* a = AUX(PlantAux, n);
    plant_outputs(STATE(PlantState, n)->s, a->vp, a->fp, RP(n, P_X));
}

static int plant_model_step(NativeInst* n, double t, double h, char* err, size_t errn) {
    (void)t; (void)err; (void)errn;
    const PlantAux* a = AUX(PlantAux, n);
    plant_step(STATE(PlantState, n)->s, RP(n, P_TAU), RP(n, P_X), a->vp, a->fp, h);
    return 1;
}

/* model exchange: the state [x, y, theta, v, omega]; `kinematics` and `dynamics_v` with the input torques */
static void plant_get_states(const NativeInst* n, double* z) { memcpy(z, STATE(const PlantState, n)->s, 5 * sizeof(double)); }
static void plant_set_states(NativeInst* n, const double* z) { memcpy(STATE(PlantState, n)->s, z, 5 * sizeof(double)); }

static void plant_derivatives(NativeInst* n, double* dz) {
    const double *vp = AUX(PlantAux, n)->vp, *fp = AUX(PlantAux, n)->fp, *s = STATE(PlantState, n)->s;
    VehicleParams p = {vp[0], vp[1], vp[2], vp[3], vp[4]};
    FrictionParams f = {fp[0], fp[1], fp[2], fp[3]};
    const double* tau = RP(n, P_TAU);
    double tau_v, tau_w;
    wheel_to_body(tau[0], tau[1], &p, &tau_v, &tau_w);
    unicycle_field(s[2], s[3], s[4], tau_v, tau_w, &p, &f, dz);
}

static const NativeMe PLANT_ME = {5, "der(x)", plant_get_states, plant_set_states, plant_derivatives, 0, NULL, NULL,
                                  NULL};

/* ================================================================ HighGainObserver (high_gain_observer.py) */
enum { O_POSE, O_OUT, O_EPS, O_L1, O_L2, O_VMAX, O_WMAX, O_RAW_W, O_RAW_V };
static const char* const OBSERVER_VARS[] = {"x", "v_hat", "eps", "l1", "l2", "v_max", "omega_max", "omega_hat_unsat",
                                            "v_hat_unsat", NULL};
typedef struct {
    double x_hat[4]; /* [theta_hat, omega_hat, p_x_hat, v_hat] */
} ObserverState;
STATE_IS_DOUBLES(ObserverState);
typedef struct {
    double op[5]; /* observer (eps, l1, l2, v_max, omega_max) */
    double h_max; /* the RK4 stability limit of a step */
} ObserverAux;

static int observer_model_init(NativeInst* n, int fresh, char* err, size_t errn) {
    ObserverAux* aux = AUX(ObserverAux, n);
    double* op = aux->op;
    for (int i = 0; i < 5; i++) op[i] = R(n, O_EPS + i);
    if (!check_positive(err, errn, "eps", op[0]) || !check_positive(err, errn, "v_max", op[3]) ||
        !check_positive(err, errn, "omega_max", op[4]) || !check_finite(err, errn, "l1", op[1]) || !check_finite(err, errn, "l2", op[2]))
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
    aux->h_max = rk4_stable_step(&p);
    if (n->solver_step > aux->h_max) {
        snprintf(err, errn, "solver_step = %g s is beyond the observer's RK4 stability limit %.3g s (about 2.6 eps, "
                 "eps = %g s): its estimates would diverge; set solver_step below the limit, or a larger eps",
                 n->solver_step, aux->h_max, op[0]);
        return 0;
    }
    if (fresh) {
        const double* pose = RP(n, O_POSE); /* theta_hat(0) = theta(0), p_x_hat(0) = p_x(0), no peaking */
        observer_init(pose[0], pose[1], pose[2], STATE(ObserverState, n)->x_hat);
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
    observer_outputs(STATE(ObserverState, n)->x_hat, AUX(ObserverAux, n)->op, RP(n, O_OUT));
    observer_publish_raw(n);
}

static int observer_model_step(NativeInst* n, double t, double h, char* err, size_t errn) {
    (void)t;
    const ObserverAux* a = AUX(ObserverAux, n);
    if (h > a->h_max) {
        snprintf(err, errn, "%s: the step h = %g s is beyond the observer's RK4 stability limit %.3g s (about 2.6 eps, "
                 "eps = %g s): its estimates would diverge; use a shorter communication step or a larger eps",
                 n->instance_name, h, a->h_max, a->op[0]);
        return 0;
    }
    observer_step(STATE(ObserverState, n)->x_hat, RP(n, O_POSE), RP(n, O_OUT), a->op, h);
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
    observer_field(x_hat[0], x_hat[1], x_hat[2], x_hat[3], pose[0], pose[1], pose[2], &p, dz);
}

static const NativeMe OBSERVER_ME = {4, "der(theta_hat)", observer_get_states, observer_set_states,
                                     observer_derivatives, 0, NULL, NULL, NULL};

/* ================================================================ EllipseReference (ellipse_reference.py) */
enum { E_OUT, E_CX, E_CY, E_AX, E_AY, E_PHASE, E_RATE };
static const char* const REFERENCE_VARS[] = {"x_r", "c_x", "c_y", "a_x", "a_y", "phase", "rate", NULL};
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
    if (!check_finite(err, errn, "c_x", ep[0]) || !check_finite(err, errn, "c_y", ep[1]) || !check_finite(err, errn, "phase", ep[4]))
        return 0;
    if (!check_positive(err, errn, "a_x", ep[2]) || !check_positive(err, errn, "a_y", ep[3])) return 0;
    if (!(isfinite(ep[5]) && ep[5] != 0.0)) return bad(err, errn, "rate", "finite and non-zero", ep[5]);
    if (fresh) STATE(ReferenceState, n)->t = n->start_time;
    return 1;
}

static void reference_refresh(NativeInst* n) {
    reference_outputs(STATE(ReferenceState, n)->t, AUX(ReferenceAux, n)->ep, RP(n, E_OUT));
}

static int reference_step(NativeInst* n, double t, double h, char* err, size_t errn) {
    (void)err; (void)errn;
    STATE(ReferenceState, n)->t = t + h;
    reference_refresh(n);
    return 1;
}

static void reference_set_time(NativeInst* n, double t) { STATE(ReferenceState, n)->t = t; }

/* ================================================================ CdlController (cdl_controller.py) */
#define NN 25
enum {
    CTL_POSE, CTL_EST, CTL_REF, CTL_NSUM, CTL_FT, CTL_NORMS, CTL_COVERED, CTL_W, CTL_WBAR, CTL_KX, CTL_KY, CTL_KTH, CTL_KU, CTL_GAMMA, CTL_GAMMA_L,
    CTL_BETA, CTL_DEGREE, CTL_M, CTL_I, CTL_D, CTL_RR, CTL_RW, CTL_VMIN, CTL_VMAX, CTL_WMIN, CTL_WMAX, CTL_SIGMA, CTL_TA, CTL_TB, CTL_WL, CTL_MODE
};
static const char* const CONTROLLER_VARS[] = {
    "x", "v_hat", "x_r", "neighbour_sum[1,1]", "tau_right", "W_hat_norm1_v", "wbar_covered", "W_hat[1,1]",
    "W_bar[1,1]", "Kx", "Ky", "Kth", "Ku", "Gamma", "gamma", "beta", "degree", "m", "I", "d", "R", "r",
    "rbf_v_min", "rbf_v_max", "rbf_omega_min", "rbf_omega_max", "rbf_sigma", "wbar_start", "wbar_end",
    "W_learned[1,1]", "S:mode", NULL};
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
        if (!check_positive(err, errn, CN[i], cp[i])) return 0;
    for (int i = 5; i < 7; i++)
        if (!check_nonnegative(err, errn, CN[i], cp[i])) return 0;
    static const int V[5] = {CTL_M, CTL_I, CTL_D, CTL_RR, CTL_RW};
    for (int i = 0; i < 5; i++) vp[i] = R(n, V[i]);
    if (!vehicle_ok(vp, err, errn)) return 0;
    double v_min = R(n, CTL_VMIN), v_max = R(n, CTL_VMAX), w_min = R(n, CTL_WMIN), w_max = R(n, CTL_WMAX), sigma = R(n, CTL_SIGMA);
    if (!check_positive(err, errn, "sigma", sigma) || !check_finite(err, errn, "v_min", v_min) || !check_finite(err, errn, "v_max", v_max) ||
        !check_finite(err, errn, "omega_min", w_min) || !check_finite(err, errn, "omega_max", w_max))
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
    if (!(isfinite(degree) && degree >= 0)) return bad(err, errn, "degree", "a finite number >= 0", degree);
    centres(5, 5, v_min, v_max, w_min, w_max, aux->mu_v, aux->mu_w);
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
        x->t_prev = n->start_time;
        for (int i = 0; i < NN; i++) aux->S[i] = 0.0;
        aux->u_tilde[0] = aux->u_tilde[1] = 0.0;
    }
    weight_norm1(RP(n, CTL_W), NN, RP(n, CTL_NORMS));
    publish_wbar(n);
    return 1;
}

static void controller_refresh(NativeInst* n) {
    ControllerAux* a = AUX(ControllerAux, n);
    controller_outputs(RP(n, CTL_POSE), RP(n, CTL_EST), RP(n, CTL_REF), RP(n, CTL_W), a->mu_v, a->mu_w, NN,
                       R(n, CTL_SIGMA), a->vp, a->cp, a->S, a->u_tilde, RP(n, CTL_FT));
}

static int controller_step(NativeInst* n, double t, double h, char* err, size_t errn) {
    (void)err; (void)errn;
    ControllerAux* a = AUX(ControllerAux, n);
    ControllerState* x = STATE(ControllerState, n);
    if (!a->learning) return 1;
    if (NATIVE_DIRTY(n)) controller_refresh(n); /* S(X) and u_tilde at the current inputs, held over the step */
    double covered = controller_learn(RP(n, CTL_W), a->S, a->u_tilde, RP(n, CTL_NSUM), NN, R(n, CTL_DEGREE), a->cp, t,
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
    weight_norm1(RP(n, CTL_W), NN, RP(n, CTL_NORMS));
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
    double covered = window_segment(x->integral, 2 * NN, R(n, CTL_TA), R(n, CTL_TB), x->t_prev, x->W_prev, n->time, W);
    if (covered > 0.0) {
        x->covered += covered;
        publish_wbar(n);
    }
    memcpy(x->W_prev, W, 2 * NN * sizeof(double));
    x->t_prev = n->time;
    return 0;
}

/* the window's start and end are time events */
static double controller_next_event(const NativeInst* n) {
    double t_a = R(n, CTL_TA), t_b = R(n, CTL_TB);
    if (n->time < t_a) return t_a;
    if (n->time < t_b) return t_b;
    return INFINITY;
}

static void controller_event(NativeInst* n) { publish_wbar(n); }

static const NativeMe CONTROLLER_ME = {2 * NN, "der(W_hat[1,1])", controller_get_states, controller_set_states,
                                       controller_derivatives, 1, controller_next_event, controller_completed,
                                       controller_event};

/* ================================================================ PoseSensor (pose_sensor.py, core/sensor.py) */
/* y_n = q(p(t_n) + sigma z_n) at the sample instants t_n = n T (T = 0: every communication point), held, L samples
 * late; z_n three standard normals per sample from PCG64(SeedSequence(seed, spawn_key=(stream,))), as NumPy draws */
enum { SEN_POSE, SEN_OUT, SEN_SX, SEN_SY, SEN_STH, SEN_PERIOD, SEN_QX, SEN_QY, SEN_QTH, SEN_LATENCY, SEN_SEED, SEN_STREAM };
static const char* const SENSOR_VARS[] = {"x", "x_meas", "noise_std_x", "noise_std_y", "noise_std_theta", "period",
                                          "quant_x", "quant_y", "quant_theta", "I:latency", "I:seed", "I:stream",
                                          NULL};
typedef struct {
    Pcg64 rng;          /* the generator, four 64-bit words */
    double t;           /* the current time */
    double n_next;      /* the index n of the next sample instant n T (T > 0) */
    double z[3];        /* the last sample's standard normals */
    double has_sampled; /* 1 once a sample was drawn */
    double sampled_at;  /* the last sample's instant */
    double count;       /* the samples kept, at most L + 1 */
    double held[3];     /* the output: the sample L samples late */
    double samples[];   /* 3 (L + 1): the last L + 1 samples, oldest first (the state's length follows L) */
} SensorState;
STATE_IS_DOUBLES(SensorState);
FIELD_AT(SensorState, t, 4);
FIELD_AT(SensorState, z, 6);
FIELD_AT(SensorState, held, 12);
FIELD_AT(SensorState, samples, 15);
typedef struct {
    Ziggurat zig;
    double sigma[3]; /* noise_std_x, _y, _theta */
    double delta[3]; /* quant_x, _y, _theta (0: none) */
    double period;   /* T (0: every communication point) */
    size_t L;        /* latency, in samples */
} SensorAux;

static const double* sensor_measure(NativeInst* n, double t) {
    SensorState* x = STATE(SensorState, n);
    const SensorAux* aux = AUX(SensorAux, n);
    double period = aux->period;
    size_t cap = aux->L + 1;
    int has = x->has_sampled != 0.0, due;
    if (period == 0.0) {
        due = !has || t > x->sampled_at;
    } else {
        double due_at = x->n_next * period;
        due = t >= due_at - 1e-9 * fmax(1.0, fabs(due_at)) && (!has || t > x->sampled_at);
    }
    if (due) { /* a new sample instant: draw its noise once */
        standard_normal_fill(&x->rng, &aux->zig, 3, x->z);
        x->sampled_at = t;
        x->has_sampled = 1.0;
        has = 1;
        if (period > 0.0) x->n_next = floor(t / period + 1e-9) + 1.0;
        size_t count = (size_t)x->count;
        if (count == cap) memmove(x->samples, x->samples + 3, 3 * (cap - 1) * sizeof(double));
        else x->count = (double)(count + 1);
    }
    if (has && x->sampled_at == t) { /* (re)compute this instant's sample from the current input */
        double* slot = x->samples + 3 * ((size_t)x->count - 1);
        const double* pose = RP(n, SEN_POSE);
        for (int c = 0; c < 3; c++) {
            double a = pose[c] + aux->sigma[c] * x->z[c];
            double d = aux->delta[c];
            slot[c] = d > 0.0 ? d * nearbyint(a / d) : a; /* round half to even, as np.round */
        }
    }
    for (int c = 0; c < 3; c++) x->held[c] = x->samples[c]; /* L samples late; the first until L more exist */
    return x->held;
}

static int sensor_init(NativeInst* n, int fresh, char* err, size_t errn) {
    static const char* const RN[7] = {"noise_std_x", "noise_std_y", "noise_std_theta", "period", "quant_x", "quant_y",
                                      "quant_theta"};
    for (int i = 0; i < 7; i++)
        if (!check_nonnegative(err, errn, RN[i], R(n, SEN_SX + i))) return 0;
    static const char* const IN[3] = {"latency", "seed", "stream"};
    for (int i = 0; i < 3; i++) {
        int v = n->iv[n->vr[SEN_LATENCY + i]];
        if (v < 0) { snprintf(err, errn, "%s must be an integer >= 0 (got %d)", IN[i], v); return 0; }
    }
    int L = n->iv[n->vr[SEN_LATENCY]];
    if (!native_resize_state(n, DOUBLES(SensorState) + 3 * ((size_t)L + 1))) {
        snprintf(err, errn, "latency %d: out of memory", L);
        return 0;
    }
    SensorAux* aux = AUX(SensorAux, n);
    SensorState* x = STATE(SensorState, n);
    ziggurat_init(&aux->zig);
    for (int c = 0; c < 3; c++) {
        aux->sigma[c] = R(n, SEN_SX + c);
        aux->delta[c] = R(n, SEN_QX + c);
    }
    aux->period = R(n, SEN_PERIOD);
    aux->L = (size_t)L;
    if (fresh) {
        memset(n->x, 0, n->nx * sizeof(double));
        pcg64_seed_sequence((uint32_t)n->iv[n->vr[SEN_SEED]], (uint32_t)n->iv[n->vr[SEN_STREAM]], &x->rng);
        x->t = n->start_time;
    } else {
        for (int c = 0; c < 3; c++) RP(n, SEN_OUT)[c] = x->held[c];
    }
    return 1;
}

static void sensor_refresh(NativeInst* n) {
    /* model exchange: a new sample at events only (sensor_event); the first one when initialization ends */
    SensorState* x = STATE(SensorState, n);
    const double* y = (!n->me || x->has_sampled == 0.0) ? sensor_measure(n, x->t) : x->held;
    for (int c = 0; c < 3; c++) RP(n, SEN_OUT)[c] = y[c];
}

static int sensor_step(NativeInst* n, double t, double h, char* err, size_t errn) {
    (void)err; (void)errn;
    sensor_measure(n, t); /* the sample at t, if a host stepped without reading it */
    STATE(SensorState, n)->t = t + h;
    return 1;
}

/* model exchange: the samples are events, at t_n = n T (time events), or at every completed integrator step when
 * T = 0 (step events: the co-simulation's every communication point); between events the outputs are constant */
static void sensor_set_time(NativeInst* n, double t) { STATE(SensorState, n)->t = t; }

static double sensor_next_event(const NativeInst* n) {
    double period = AUX(const SensorAux, n)->period;
    return period > 0.0 ? STATE(const SensorState, n)->n_next * period : INFINITY;
}

static int sensor_completed(NativeInst* n) { return AUX(SensorAux, n)->period == 0.0; }

static void sensor_event(NativeInst* n) {
    const double* y = sensor_measure(n, n->time);
    for (int c = 0; c < 3; c++) RP(n, SEN_OUT)[c] = y[c];
}

static const NativeMe SENSOR_ME = {0, NULL, NULL, NULL, NULL, 0, sensor_next_event, sensor_completed, sensor_event};

/* ================================================================ LaplacianExchange<n> (laplacian_exchange.py) */
/* inputs W_<i>[k,j], outputs neighbour_sum_<i>[k,j] = sum_m a_im W_m (neighbours m in increasing order, one term at
 * a time, as cdl_fmu.core.graph.neighbour_sums), parameters a[i,m]; n from the declarations (n^2 parameters) */
enum { LAP_IN, LAP_OUT, LAP_A };
static const char* const EXCHANGE_VARS[] = {"W_1[1,1]", "neighbour_sum_1[1,1]", "a[1,1]", NULL};

typedef struct {
    size_t vehicles; /* n, found at initialization from the a[i,m] block, which runs from its first value reference
                      * to the end of the Real table */
} ExchangeAux;

static size_t exchange_n(const NativeInst* n) { return AUX(const ExchangeAux, n)->vehicles; }

static int exchange_init(NativeInst* n, int fresh, char* err, size_t errn) {
    (void)fresh;
    size_t count = n->nr - n->vr[LAP_A], v = 0;
    while ((v + 1) * (v + 1) <= count) v++;
    AUX(ExchangeAux, n)->vehicles = v;
    const double* A = RP(n, LAP_A);
    for (size_t i = 0; i < v; i++)
        for (size_t m = 0; m < v; m++) {
            double a = A[i * v + m];
            if (!(isfinite(a) && a >= 0.0 && a == A[m * v + i] && !(i == m && a != 0.0))) {
                snprintf(err, errn, "a[i,j] must be a finite, non-negative, symmetric adjacency without self-loops");
                return 0;
            }
        }
    return 1;
}

static void exchange_refresh(NativeInst* n) {
    size_t v = exchange_n(n), width = 2 * NN;
    const double* A = RP(n, LAP_A);
    const double* W = RP(n, LAP_IN);
    double* out = RP(n, LAP_OUT);
    for (size_t i = 0; i < v; i++)
        for (size_t k = 0; k < width; k++) {
            double acc = 0.0;
            for (size_t m = 0; m < v; m++)
                if (A[i * v + m] != 0.0) acc += A[i * v + m] * W[m * width + k];
            out[i * width + k] = acc;
        }
}

static int exchange_step(NativeInst* n, double t, double h, char* err, size_t errn) {
    (void)n; (void)t; (void)h; (void)err; (void)errn;
    return 1; /* no state: every output is a direct function of the inputs */
}

/* ================================================================ the table */
/* the controller's outputs with direct feedthrough (tau_right, tau_left, x_e, y_e, theta_e, nn_v, nn_omega): its
 * weights, their norms and W_bar are kept in the table as they change */
#define CONTROLLER_FT CTL_FT, 7

static const NativeModel MODELS[] = {
    {"UnicyclePlant", DOUBLES(PlantState), DOUBLES(PlantAux), PLANT_VARS, plant_init, plant_refresh, plant_model_step,
     0, 0, &PLANT_ME, NULL},
    {"HighGainObserver", DOUBLES(ObserverState), DOUBLES(ObserverAux), OBSERVER_VARS, observer_model_init,
     observer_refresh, observer_model_step, 0, 0, &OBSERVER_ME, NULL},
    {"EllipseReference", DOUBLES(ReferenceState), DOUBLES(ReferenceAux), REFERENCE_VARS, reference_init,
     reference_refresh, reference_step, 0, 0, NULL, reference_set_time},
    {"CdlController", DOUBLES(ControllerState), DOUBLES(ControllerAux), CONTROLLER_VARS, controller_init,
     controller_refresh, controller_step, CONTROLLER_FT, &CONTROLLER_ME, NULL},
    {"TrainedCdlController", DOUBLES(ControllerState), DOUBLES(ControllerAux), CONTROLLER_VARS, controller_init,
     controller_refresh, controller_step, CONTROLLER_FT, &CONTROLLER_ME, NULL},
    /* the sensor's state for latency 0; sensor_init resizes it to the latency's */
    {"PoseSensor", DOUBLES(SensorState) + 3, DOUBLES(SensorAux), SENSOR_VARS, sensor_init, sensor_refresh, sensor_step,
     0, 0, &SENSOR_ME, sensor_set_time},
};

static const NativeModel EXCHANGE = {"LaplacianExchange", 0, DOUBLES(ExchangeAux), EXCHANGE_VARS, exchange_init,
                                     exchange_refresh, exchange_step, 0, 0, NULL, NULL};

const NativeModel* native_model(const char* model_name) {
    if (!model_name) return NULL;
    for (size_t i = 0; i < sizeof MODELS / sizeof MODELS[0]; i++)
        if (strcmp(MODELS[i].name, model_name) == 0) return &MODELS[i];
    if (strncmp(model_name, "LaplacianExchange", 17) == 0) return &EXCHANGE; /* LaplacianExchange<n> */
    return NULL;
}
