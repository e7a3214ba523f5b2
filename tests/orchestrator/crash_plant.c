/*
 * The native UnicyclePlant (cdl_fmu/native/plant.c, included as it is) that crashes on purpose, for
 * tests/orchestrator/test_crash.py: compiled with the FMI layer in place of plant.c. Without CDL_TEST_CRASH it is the
 * plant; with CDL_TEST_CRASH=KIND[:INSTANCE][@T|@init] its instances (or only INSTANCE) crash in their step
 * (co-simulation) or their derivatives (model exchange) from t = T s on (0.05 s when not given), or, with @init,
 * when they leave initialization; with /states after T, in fmi2GetContinuousStates (model exchange: what CVODE calls
 * at its first point and at every restart) instead. KIND:
 *
 *   segv   a write through a NULL pointer (SIGSEGV)
 *   bus    a write into a file mapping that was truncated under it (SIGBUS)
 *   abort  abort() (SIGABRT)
 *   fpe    a division by zero with the trap enabled (feenableexcept: SIGFPE)
 *   ill    a trap instruction (__builtin_trap: SIGILL on x86_64)
 *   stack  a recursion without end (a stack overflow: SIGSEGV)
 */
#define _GNU_SOURCE /* feenableexcept, mkstemp */
#include <fenv.h>
#include <stdlib.h>
#include <string.h>
#include <sys/mman.h>
#include <unistd.h>

#define NATIVE_UNICYCLE_PLANT NATIVE_UNICYCLE_PLANT_AS_SHIPPED
#include "plant.c"
#undef NATIVE_UNICYCLE_PLANT

#define T_CRASH 0.05 /* when @T does not say */

static volatile int g_never; /* keeps the recursion below from being seen as infinite */

static int deeper(volatile char* above) {
    volatile char frame[4096];
    frame[0] = (char)(above ? above[0] + 1 : 1);
    frame[sizeof frame - 1] = frame[0];
    if (g_never) return frame[0];
    return deeper(frame) + frame[sizeof frame - 1]; /* not a tail call: every frame stays */
}

static void crash_now(const char* kind) {
    if (strncmp(kind, "segv", 4) == 0) {
        volatile int* volatile nowhere = NULL;
        *nowhere = 1;
    } else if (strncmp(kind, "bus", 3) == 0) {
        char path[] = "/tmp/cdl_crash_plant_XXXXXX";
        int fd = mkstemp(path);
        if (fd >= 0 && ftruncate(fd, 4096) == 0) {
            unlink(path);
            volatile char* page = mmap(NULL, 4096, PROT_READ | PROT_WRITE, MAP_SHARED, fd, 0);
            if (page != MAP_FAILED && ftruncate(fd, 0) == 0) page[0] = 1;
        }
    } else if (strncmp(kind, "abort", 5) == 0) {
        abort();
    } else if (strncmp(kind, "fpe", 3) == 0) {
        feenableexcept(FE_DIVBYZERO);
        volatile double zero = 0.0, one = 1.0;
        volatile double inf = one / zero;
        (void)inf;
    } else if (strncmp(kind, "ill", 3) == 0) {
        __builtin_trap();
    } else if (strncmp(kind, "stack", 5) == 0) {
        g_never = deeper(NULL);
    }
}

/* whether this instance crashes now (at_init: it leaves initialization; else it steps or is integrated at time t,
 * or with states, its states are read) */
static const char* crashing(const NativeInst* n, int at_init, double t, int states) {
    const char* spec = getenv("CDL_TEST_CRASH");
    if (!spec || !*spec) return NULL;
    if ((strstr(spec, "/states") != NULL) != states) return NULL;
    const char* at = strchr(spec, '@');
    int init = at != NULL && strcmp(at, "@init") == 0;
    if (init != at_init) return NULL;
    if (!init && t < (at ? strtod(at + 1, NULL) : T_CRASH) - 1e-12) return NULL;
    const char* colon = strchr(spec, ':');
    if (colon && (!at || colon < at)) {
        size_t len = (at ? (size_t)(at - colon - 1) : strlen(colon + 1));
        if (strlen(n->instance_name) != len || strncmp(n->instance_name, colon + 1, len) != 0) return NULL;
    }
    return spec;
}

static int crash_init(NativeInst* n, int fresh, char* err, size_t errn) {
    const char* kind = fresh ? crashing(n, 1, 0.0, 0) : NULL;
    if (kind) crash_now(kind);
    return plant_init(n, fresh, err, errn);
}

static int crash_step(NativeInst* n, double t, double h, char* err, size_t errn) {
    const char* kind = crashing(n, 0, t, 0);
    if (kind) crash_now(kind);
    return plant_step(n, t, h, err, errn);
}

static void crash_derivatives(NativeInst* n, double* dz) {
    const char* kind = crashing(n, 0, *n->time, 0);
    if (kind) crash_now(kind);
    plant_derivatives(n, dz);
}

static void crash_get_states(const NativeInst* n, double* z) {
    const char* kind = crashing(n, 0, *n->time, 1);
    if (kind) crash_now(kind);
    plant_get_states(n, z);
}

static const NativeMe CRASH_ME = {5, "der(x)", crash_get_states, plant_set_states, crash_derivatives, 0, NULL, NULL,
                                  NULL};

const NativeModel NATIVE_UNICYCLE_PLANT = {"UnicyclePlant", DOUBLES(PlantState), DOUBLES(PlantAux), PLANT_VARS,
                                          crash_init, plant_refresh, crash_step, 0, 0, &CRASH_ME, NULL};
