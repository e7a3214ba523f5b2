/*
 * The slave protocol (slave.h): the table reads and writes, the step with its checks and substeps, for every
 * backend. The messages are the Python slaves' (cdl_fmu/slaves/base.py), word for word.
 */
#if defined(_WIN32)
#define __USE_MINGW_ANSI_STDIO 1 /* C99 printf (%zu, two-digit exponents) with mingw-w64 */
#endif
#include "slave.h"

#include <math.h>
#include <stdint.h>
#include <stdio.h>
#include <string.h>

#define MESSAGE_MAX 2048

int slave_needs_refresh(const SlaveProtocol* s, const unsigned int vr[], size_t n) {
    if (!s->flags[SLAVE_DIRTY] || !s->flags[SLAVE_INITIALIZED]) return 0;
    for (size_t i = 0; i < n; i++)
        if (vr[i] < s->nr && s->feedthrough[vr[i]]) return 1;
    return 0;
}

int slave_prepare_read(SlaveProtocol* s, const unsigned int vr[], size_t n) {
    if (!slave_needs_refresh(s, vr, n)) return 1;
    if (!s->refresh(s->self)) return 0;
    s->flags[SLAVE_DIRTY] = 0;
    return 1;
}

void slave_write(SlaveProtocol* s, const unsigned int vr[], size_t n, const double* in) {
    for (size_t i = 0; i < n; i++) s->r[vr[i]] = in[i];
    s->flags[SLAVE_DIRTY] = 1;
}

size_t slave_substeps(const SlaveProtocol* s, double h, double* dt) {
    double limit = *s->limit;
    *dt = h;
    if (!(h > limit)) return 1;
    size_t steps = (size_t)ceil(h / limit - 1e-9); /* h an integer multiple of the limit up to rounding: that many */
    *dt = h / (double)steps;
    return steps;
}

/* Whether every one of x[0..n) is finite: its exponent bits are not all ones (an integer test the compiler
 * vectorises; the values are never read as floats, so the check cannot trap or round). */
static int all_finite(const double* x, size_t n) {
    uint64_t bad = 0;
    for (size_t i = 0; i < n; i++) {
        uint64_t bits;
        memcpy(&bits, &x[i], sizeof bits);
        bad |= (~bits & 0x7ff0000000000000ULL) == 0;
    }
    return !bad;
}

/* "name, name, ..." of the first five of the Real values (or of the inputs) that are not finite; their count */
static int nonfinite(const SlaveProtocol* s, int inputs_only, char* out, size_t n) {
    out[0] = 0;
    if (!inputs_only && all_finite(s->r, s->nr)) return 0; /* the usual answer, without a name looked at */
    int count = 0;
    size_t m = inputs_only ? s->n_inputs : s->nr;
    for (size_t i = 0; i < m && count < 5; i++) {
        size_t k = inputs_only ? (size_t)s->inputs[i] : i;
        if (isfinite(s->r[k]) || (s->names && !s->names[k])) continue;
        if (count++) strncat(out, ", ", n - strlen(out) - 1);
        if (s->names) strncat(out, s->names[k], n - strlen(out) - 1);
    }
    return count;
}

int slave_step(SlaveProtocol* s, double t, double h) {
    char names[512], msg[MESSAGE_MAX];
    if (s->flags[SLAVE_FAILED]) return s->refuse(s->self, SLAVE_LATCHED, t, h, NULL);
    if (nonfinite(s, 1, names, sizeof names)) {
        snprintf(msg, sizeof msg, "%s: non-finite input %s at t=%g", s->name, names, t);
        return s->refuse(s->self, SLAVE_NONFINITE_INPUT, t, h, msg);
    }
    double dt;
    size_t steps = slave_substeps(s, h, &dt);
    for (size_t j = 0; j < steps; j++) { /* t = t0 + j dt, not accumulated */
        int done = s->step(s->self, steps == 1 ? t : t + (double)j * dt, dt);
        if (done != SLAVE_DONE) return done;
    }
    s->flags[SLAVE_DIRTY] = 1;
    if (nonfinite(s, 0, names, sizeof names)) {
        snprintf(msg, sizeof msg, "%s: %s not finite after the step from t=%g with h=%g (step too large, or inputs "
                 "out of range)", s->name, names, t, h);
        return s->refuse(s->self, SLAVE_NONFINITE_AFTER, t, h, msg);
    }
    return SLAVE_DONE;
}
