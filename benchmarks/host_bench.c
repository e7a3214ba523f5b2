/*
 * Time per FMU-step in a plain C host (used by benchmarks/hosts.py).
 *
 *   host_bench SO GUID RESOURCE_URI IN_VR OUT_VR STEPS
 *
 * Each step: fmi2SetReal(one input), fmi2DoStep, fmi2GetReal(one output), as a master does at the
 * least. Prints "us_per_step <value>" after a warm-up of STEPS/10 steps.
 */
#include <dlfcn.h>
#include <stdio.h>
#include <stdlib.h>
#include <time.h>

#include "fmi2Functions.h"

static void logger(fmi2ComponentEnvironment e, fmi2String n, fmi2Status s, fmi2String c, fmi2String m, ...) {
    (void)e; (void)c;
    if (s > fmi2Warning) fprintf(stderr, "[%s] %d: %s\n", n, (int)s, m);
}

int main(int argc, char** argv) {
    if (argc < 7) return 2;
    void* lib = dlopen(argv[1], RTLD_NOW | RTLD_LOCAL);
    if (!lib) { fprintf(stderr, "%s\n", dlerror()); return 3; }
    fmi2InstantiateTYPE* inst = (fmi2InstantiateTYPE*)dlsym(lib, "fmi2Instantiate");
    fmi2SetupExperimentTYPE* setup = (fmi2SetupExperimentTYPE*)dlsym(lib, "fmi2SetupExperiment");
    fmi2EnterInitializationModeTYPE* enter = (fmi2EnterInitializationModeTYPE*)dlsym(lib, "fmi2EnterInitializationMode");
    fmi2ExitInitializationModeTYPE* exit_ = (fmi2ExitInitializationModeTYPE*)dlsym(lib, "fmi2ExitInitializationMode");
    fmi2SetRealTYPE* set = (fmi2SetRealTYPE*)dlsym(lib, "fmi2SetReal");
    fmi2GetRealTYPE* get = (fmi2GetRealTYPE*)dlsym(lib, "fmi2GetReal");
    fmi2DoStepTYPE* step = (fmi2DoStepTYPE*)dlsym(lib, "fmi2DoStep");
    fmi2CallbackFunctions cb = {logger, calloc, free, NULL, NULL};
    fmi2Component c = inst("bench", fmi2CoSimulation, argv[2], argv[3], &cb, fmi2False, fmi2False);
    if (!c) { fprintf(stderr, "fmi2Instantiate failed\n"); return 3; }
    if (setup(c, fmi2False, 0, 0, fmi2False, 0) > fmi2Warning || enter(c) > fmi2Warning || exit_(c) > fmi2Warning) return 3;
    fmi2ValueReference in = (fmi2ValueReference)atoi(argv[4]), out = (fmi2ValueReference)atoi(argv[5]);
    int steps = atoi(argv[6]), warm = steps / 10;
    double u = 0.0, y = 0.0, h = 1e-3;
    struct timespec t0 = {0}, t1;
    for (int k = 0; k < warm + steps; k++) {
        if (k == warm) clock_gettime(CLOCK_MONOTONIC, &t0);
        u = 1e-3 * (k % 7);
        if (set(c, &in, 1, &u) > fmi2Warning || step(c, k * h, h, fmi2True) > fmi2Warning ||
            get(c, &out, 1, &y) > fmi2Warning) { fprintf(stderr, "call failed at %d\n", k); return 3; }
    }
    clock_gettime(CLOCK_MONOTONIC, &t1);
    double us = ((t1.tv_sec - t0.tv_sec) * 1e9 + (t1.tv_nsec - t0.tv_nsec)) / 1e3 / steps;
    printf("us_per_step %.3f last_output %.17g\n", us, y);
    fflush(stdout);
    return 0;
}
