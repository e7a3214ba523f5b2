/*
 * The native LaplacianExchange<n> FMU (laplacian_exchange.py): the graph's message exchange of an exported SSP, over the C equations (cdl_core.c), with the Python slave's parameter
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

/* inputs W_<i>[k,j], outputs neighbour_sum_<i>[k,j] = sum_m a_im W_m (neighbours m in increasing order, one term at
 * a time, as cdl_fmu.core.graph.neighbour_sums), parameters a[i,m]; n from the declarations (n^2 parameters) */
/* the variables the model uses: its names for them, and their names in the declarations (cdl_fmu/slaves/interface.py),
 * once: the enum and the name table follow from it */
#define EXCHANGE_VARIABLES(X) \
    X(LAP_IN, "W_1[1,1]") \
    X(LAP_OUT, "neighbour_sum_1[1,1]") \
    X(LAP_A, "a[1,1]")
enum { EXCHANGE_VARIABLES(NATIVE_ENUM) };
static const char* const EXCHANGE_VARS[] = {EXCHANGE_VARIABLES(NATIVE_NAME) NULL};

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

const NativeModel NATIVE_LAPLACIAN_EXCHANGE = {"LaplacianExchange", 0, DOUBLES(ExchangeAux), EXCHANGE_VARS,
                                              exchange_init, exchange_refresh, exchange_step, 0, 0, NULL, NULL};
