/*
 * The native UnicyclePlant FMU (unicycle_plant.py): `kinematics` and `dynamics_v` driven by the wheel torques, over the C equations (cdl_core.c), with the Python slave's parameter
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
#define PLANT_VARIABLES(X) \
    X(P_TAU, "tau_right") \
    X(P_X, "x") \
    X(P_M, "m") \
    X(P_I, "I") \
    X(P_D, "d") \
    X(P_RR, "R") \
    X(P_RW, "r") \
    X(P_CV1, "c_v1") \
    X(P_CV2, "c_v2") \
    X(P_CW1, "c_w1") \
    X(P_CW2, "c_w2") \
    X(P_X0, "x0") \
    X(P_Y0, "y0") \
    X(P_TH0, "theta0") \
    X(P_V0, "v0") \
    X(P_W0, "omega0")
enum { PLANT_VARIABLES(NATIVE_ENUM) };
static const char* const PLANT_VARS[] = {PLANT_VARIABLES(NATIVE_NAME) NULL};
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
    if (!native_vehicle_ok(vp, err, errn)) return 0;
    static const char* const FN[4] = {"c_v1", "c_v2", "c_w1", "c_w2"};
    for (int i = 0; i < 4; i++)
        if (!native_check_finite(err, errn, FN[i], fp[i])) return 0;
    static const char* const INIT[5] = {"initial x", "initial y", "initial theta", "initial v", "initial omega"};
    for (int i = 0; i < 5; i++)
        if (!native_check_finite(err, errn, INIT[i], R(n, P_X0 + i))) return 0;
    if (fresh)
        for (int i = 0; i < 5; i++) STATE(PlantState, n)->s[i] = R(n, P_X0 + i);
    return 1;
}

static void plant_refresh(NativeInst* n) {
    const PlantAux* a = AUX(PlantAux, n);
    cdl_plant_outputs(STATE(PlantState, n)->s, a->vp, a->fp, RP(n, P_X));
}

static int plant_step(NativeInst* n, double t, double h, char* err, size_t errn) {
    (void)t; (void)err; (void)errn;
    const PlantAux* a = AUX(PlantAux, n);
    cdl_plant_step(STATE(PlantState, n)->s, RP(n, P_TAU), RP(n, P_X), a->vp, a->fp, h);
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
    cdl_wheel_to_body(tau[0], tau[1], &p, &tau_v, &tau_w);
    cdl_unicycle_field(s[2], s[3], s[4], tau_v, tau_w, &p, &f, dz);
}

static const NativeMe PLANT_ME = {5, "der(x)", plant_get_states, plant_set_states, plant_derivatives, 0, NULL, NULL,
                                  NULL};

const NativeModel NATIVE_UNICYCLE_PLANT = {"UnicyclePlant", DOUBLES(PlantState), DOUBLES(PlantAux), PLANT_VARS,
                                          plant_init, plant_refresh, plant_step, 0, 0, &PLANT_ME, NULL};
