/*
 * The native PoseSensor FMU (pose_sensor.py, core/sensor.py): noise, sampling with hold, quantization and latency, over the C equations (cdl_core.c), with the Python slave's parameter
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

/* y_n = q(p(t_n) + sigma z_n) at the sample instants t_n = n T (T = 0: every communication point), held, L samples
 * late; z_n three standard normals per sample from PCG64(SeedSequence(seed, spawn_key=(stream,))), as NumPy draws */
/* the variables the model uses: its names for them, and their names in the declarations (cdl_fmu/slaves/interface.py),
 * once: the enum and the name table follow from it */
#define SENSOR_VARIABLES(X) \
    X(SEN_POSE, "x") \
    X(SEN_OUT, "x_meas") \
    X(SEN_SX, "noise_std_x") \
    X(SEN_SY, "noise_std_y") \
    X(SEN_STH, "noise_std_theta") \
    X(SEN_PERIOD, "period") \
    X(SEN_QX, "quant_x") \
    X(SEN_QY, "quant_y") \
    X(SEN_QTH, "quant_theta") \
    X(SEN_LATENCY, "I:latency") \
    X(SEN_SEED, "I:seed") \
    X(SEN_STREAM, "I:stream")
enum { SENSOR_VARIABLES(NATIVE_ENUM) };
static const char* const SENSOR_VARS[] = {SENSOR_VARIABLES(NATIVE_NAME) NULL};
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
        cdl_standard_normal_fill(&x->rng, &aux->zig, 3, x->z);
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
        if (!native_check_nonnegative(err, errn, RN[i], R(n, SEN_SX + i))) return 0;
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
    cdl_ziggurat_init(&aux->zig);
    for (int c = 0; c < 3; c++) {
        aux->sigma[c] = R(n, SEN_SX + c);
        aux->delta[c] = R(n, SEN_QX + c);
    }
    aux->period = R(n, SEN_PERIOD);
    aux->L = (size_t)L;
    if (fresh) {
        memset(n->state, 0, n->n_state * sizeof(double));
        cdl_pcg64_seed_sequence((uint32_t)n->iv[n->vr[SEN_SEED]], (uint32_t)n->iv[n->vr[SEN_STREAM]], &x->rng);
        x->t = *n->start_time;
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
    const double* y = sensor_measure(n, *n->time);
    for (int c = 0; c < 3; c++) RP(n, SEN_OUT)[c] = y[c];
}

static const NativeMe SENSOR_ME = {0, NULL, NULL, NULL, NULL, 0, sensor_next_event, sensor_completed, sensor_event};

/* the sensor's state for latency 0; sensor_init resizes it to the latency's */
const NativeModel NATIVE_POSE_SENSOR = {"PoseSensor", DOUBLES(SensorState) + 3, DOUBLES(SensorAux), SENSOR_VARS,
                                       sensor_init, sensor_refresh, sensor_step, 0, 0, &SENSOR_ME, sensor_set_time};
