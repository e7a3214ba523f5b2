/*
 * The native FMUs' models by modelName (one file each: plant.c, observer.c, reference.c, controller.c, sensor.c,
 * exchange.c), and what they share: the Python flavour's words for a parameter out of its domain. The native backend
 * (backend_native.c) owns the value tables, the internal substeps, the finite checks and the FMU states; a model
 * validates, initialises, refreshes its outputs and takes one (sub)step. See native_model.h.
 */
#if defined(_WIN32)
#define __USE_MINGW_ANSI_STDIO 1 /* C99 printf (%zu, two-digit exponents) with mingw-w64 */
#endif
#include "native_model.h"

#include <math.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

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
int native_bad(char* err, size_t errn, const char* name, const char* rule, double v) {
    char rv[40];
    native_repr(v, rv, sizeof rv);
    snprintf(err, errn, "%s must be %s (got %s)", name, rule, rv);
    return 0;
}

int native_check_positive(char* err, size_t errn, const char* name, double v) {
    return (isfinite(v) && v > 0.0) ? 1 : native_bad(err, errn, name, "a finite number > 0", v);
}

int native_check_nonnegative(char* err, size_t errn, const char* name, double v) {
    return (isfinite(v) && v >= 0.0) ? 1 : native_bad(err, errn, name, "a finite number >= 0", v);
}

int native_check_finite(char* err, size_t errn, const char* name, double v) {
    return isfinite(v) ? 1 : native_bad(err, errn, name, "finite", v);
}

/* VehicleParams.validate */
int native_vehicle_ok(const double vp[5], char* err, size_t errn) {
    return native_check_positive(err, errn, "m", vp[0]) && native_check_positive(err, errn, "I", vp[1]) && native_check_positive(err, errn, "R", vp[3]) &&
           native_check_positive(err, errn, "r", vp[4]) && native_check_nonnegative(err, errn, "d", vp[2]);
}

/* ================================================================ the models */
static const NativeModel* const MODELS[] = {&NATIVE_UNICYCLE_PLANT, &NATIVE_HIGH_GAIN_OBSERVER, &NATIVE_ELLIPSE_REFERENCE,
                                            &NATIVE_CDL_CONTROLLER, &NATIVE_TRAINED_CDL_CONTROLLER, &NATIVE_POSE_SENSOR};

const NativeModel* native_model(const char* model_name) {
    if (!model_name) return NULL;
    for (size_t i = 0; i < sizeof MODELS / sizeof MODELS[0]; i++)
        if (strcmp(MODELS[i]->name, model_name) == 0) return MODELS[i];
    if (strncmp(model_name, "LaplacianExchange", 17) == 0) return &NATIVE_LAPLACIAN_EXCHANGE; /* LaplacianExchange<n> */
    return NULL;
}
