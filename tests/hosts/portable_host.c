/*
 * A portable FMI 2.0 host (Linux and Windows) for the native FMUs: the same plan file as c_host.c.
 *
 *   portable_host PLAN loop STEPS     one vehicle's closed loop (plant, observer, controller, reference) at
 *                                     h = 1 ms; prints t, x, y, theta and both torques every 50 steps (%.17g)
 *   portable_host PLAN misuse         host misuse on the plant: wrong state, unknown value references, NULL
 *                                     pointers, a garbage FMU state; prints one line per case with the status
 *
 * Built here with the system compiler for linux64, and with mingw-w64 for win64, where it runs under wine with
 * the FMUs' binaries/win64 DLLs. Exit 0 on success, 3 when an FMI call fails where it should not.
 */
#define __USE_MINGW_ANSI_STDIO 1
#include <stdarg.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#include "fmi2Functions.h"

#if defined(_WIN32)
#include <windows.h>
typedef HMODULE lib_t;
static lib_t lib_open(const char* p) { return LoadLibraryA(p); }
static void* lib_sym(lib_t l, const char* n) { return (void*)GetProcAddress(l, n); }
#define PLATFORM "win64"
#define SUFFIX ".dll"
#else
#include <dlfcn.h>
typedef void* lib_t;
static lib_t lib_open(const char* p) { return dlopen(p, RTLD_NOW | RTLD_LOCAL); }
static void* lib_sym(lib_t l, const char* n) { return dlsym(l, n); }
#define PLATFORM "linux64"
#define SUFFIX ".so"
#endif

static const char* ROLES[] = {"plant", "observer", "controller", "reference"};
#define NROLES 4

typedef struct {
    char dir[4096], model[256], guid[128];
    lib_t lib;
    fmi2Component c;
    fmi2InstantiateTYPE* instantiate;
    fmi2FreeInstanceTYPE* free_instance;
    fmi2SetupExperimentTYPE* setup;
    fmi2EnterInitializationModeTYPE* enter_init;
    fmi2ExitInitializationModeTYPE* exit_init;
    fmi2TerminateTYPE* terminate;
    fmi2GetRealTYPE* get;
    fmi2SetRealTYPE* set;
    fmi2DoStepTYPE* step;
    fmi2GetFMUstateTYPE* get_state;
    fmi2SetFMUstateTYPE* set_state;
    fmi2DeSerializeFMUstateTYPE* deserialize;
    fmi2ValueReference pvr[64];
    fmi2Real pval[64];
    int nparams;
} Fmu;

static Fmu F[NROLES];
static struct { int role; char name[64]; fmi2ValueReference vr; } VRS[64];
static int NVRS = 0;

static void logger(fmi2ComponentEnvironment env, fmi2String name, fmi2Status status, fmi2String category,
                   fmi2String message, ...) {
    (void)env; (void)category;
    if (status < fmi2Error) return;
    va_list ap;
    va_start(ap, message);
    fprintf(stderr, "[%s] status %d: ", name ? name : "", (int)status);
    vfprintf(stderr, message, ap);
    fputc('\n', stderr);
    va_end(ap);
}

static fmi2CallbackFunctions CALLBACKS = {logger, calloc, free, NULL, NULL};

static int role_of(const char* s) {
    for (int i = 0; i < NROLES; i++)
        if (strcmp(s, ROLES[i]) == 0) return i;
    return -1;
}

static fmi2ValueReference vr_of(int role, const char* name) {
    for (int i = 0; i < NVRS; i++)
        if (VRS[i].role == role && strcmp(VRS[i].name, name) == 0) return VRS[i].vr;
    fprintf(stderr, "portable_host: the plan has no vr for %s.%s\n", ROLES[role], name);
    exit(2);
}

static void read_plan(const char* path) {
    FILE* f = fopen(path, "r");
    if (!f) { fprintf(stderr, "portable_host: cannot open %s\n", path); exit(2); }
    char kind[16], role[32], a[4096], b[256], c[128];
    while (fscanf(f, "%15s", kind) == 1) {
        if (strcmp(kind, "fmu") == 0 && fscanf(f, "%31s %4095s %255s %127s", role, a, b, c) == 4) {
            int r = role_of(role);
            if (r < 0) continue; /* a sensor line: this host runs the loop of four */
            snprintf(F[r].dir, sizeof F[r].dir, "%s", a);
            snprintf(F[r].model, sizeof F[r].model, "%s", b);
            snprintf(F[r].guid, sizeof F[r].guid, "%s", c);
        } else if (strcmp(kind, "vr") == 0 && fscanf(f, "%31s %255s %127s", role, b, c) == 3) {
            if (role_of(role) < 0 || NVRS >= 64) continue;
            VRS[NVRS].role = role_of(role);
            snprintf(VRS[NVRS].name, sizeof VRS[NVRS].name, "%s", b);
            VRS[NVRS].vr = (fmi2ValueReference)strtoul(c, NULL, 10);
            NVRS++;
        } else if (strcmp(kind, "param") == 0 && fscanf(f, "%31s %255s %127s", role, b, c) == 3) {
            int r = role_of(role);
            if (r < 0) continue;
            F[r].pvr[F[r].nparams] = (fmi2ValueReference)strtoul(b, NULL, 10);
            F[r].pval[F[r].nparams] = strtod(c, NULL);
            F[r].nparams++;
        } else {
            fprintf(stderr, "portable_host: malformed plan line (%s)\n", kind);
            exit(2);
        }
    }
    fclose(f);
}

#define SYM(m, field, name)                                                             \
    do {                                                                                \
        *(void**)(&(m)->field) = lib_sym((m)->lib, name);                               \
        if (!(m)->field) { fprintf(stderr, "portable_host: no %s\n", name); exit(3); } \
    } while (0)

static void load(Fmu* m) {
    char so[8192];
    snprintf(so, sizeof so, "%s/binaries/%s/%s%s", m->dir, PLATFORM, m->model, SUFFIX);
    m->lib = lib_open(so);
    if (!m->lib) { fprintf(stderr, "portable_host: cannot load %s\n", so); exit(3); }
    SYM(m, instantiate, "fmi2Instantiate"); SYM(m, free_instance, "fmi2FreeInstance");
    SYM(m, setup, "fmi2SetupExperiment"); SYM(m, enter_init, "fmi2EnterInitializationMode");
    SYM(m, exit_init, "fmi2ExitInitializationMode"); SYM(m, terminate, "fmi2Terminate");
    SYM(m, get, "fmi2GetReal"); SYM(m, set, "fmi2SetReal"); SYM(m, step, "fmi2DoStep");
    SYM(m, get_state, "fmi2GetFMUstate"); SYM(m, set_state, "fmi2SetFMUstate");
    SYM(m, deserialize, "fmi2DeSerializeFMUstate");
}

static void check(fmi2Status s, const Fmu* m, const char* what) {
    if (s > fmi2Warning) { fprintf(stderr, "portable_host: %s of %s returned %d\n", what, m->model, (int)s); exit(3); }
}

static fmi2Component make(Fmu* m, const char* name) {
    char uri[8300];
    snprintf(uri, sizeof uri, "file:///%s/resources", m->dir[0] == '/' ? m->dir + 1 : m->dir);
    fmi2Component c = m->instantiate(name, fmi2CoSimulation, m->guid, uri, &CALLBACKS, fmi2False, fmi2False);
    if (!c) { fprintf(stderr, "portable_host: fmi2Instantiate of %s returned NULL\n", m->model); exit(3); }
    return c;
}

static void start(Fmu* m, const char* name) {
    m->c = make(m, name);
    check(m->setup(m->c, fmi2False, 0.0, 0.0, fmi2False, 0.0), m, "fmi2SetupExperiment");
    check(m->enter_init(m->c), m, "fmi2EnterInitializationMode");
    if (m->nparams) check(m->set(m->c, m->pvr, (size_t)m->nparams, m->pval), m, "fmi2SetReal");
    check(m->exit_init(m->c), m, "fmi2ExitInitializationMode");
}

static void get(Fmu* m, int role, const char* const* names, int n, double* out) {
    fmi2ValueReference vr[16];
    for (int i = 0; i < n; i++) vr[i] = vr_of(role, names[i]);
    check(m->get(m->c, vr, (size_t)n, out), m, "fmi2GetReal");
}

static void set(Fmu* m, int role, const char* const* names, int n, const double* in) {
    fmi2ValueReference vr[16];
    for (int i = 0; i < n; i++) vr[i] = vr_of(role, names[i]);
    check(m->set(m->c, vr, (size_t)n, in), m, "fmi2SetReal");
}

static int run_loop(int steps) {
    static const char* const POSE[] = {"x", "y", "theta"};
    static const char* const EST[] = {"v_hat", "omega_hat"};
    static const char* const REF[] = {"x_r", "y_r", "theta_r", "v_r", "omega_r", "v_r_dot", "omega_r_dot"};
    static const char* const CIN[] = {"x", "y", "theta", "v_hat", "omega_hat", "x_r", "y_r", "theta_r", "v_r",
                                      "omega_r", "v_r_dot", "omega_r_dot"};
    static const char* const TAU[] = {"tau_right", "tau_left"};
    for (int r = 0; r < NROLES; r++) { load(&F[r]); start(&F[r], ROLES[r]); }
    Fmu *P = &F[0], *O = &F[1], *C = &F[2], *R = &F[3];
    const double h = 1e-3;
    for (int k = 0; k < steps; k++) {
        double t = k * h, y[3], ref[7], o[2], cin[12], tau[2];
        get(P, 0, POSE, 3, y);
        get(R, 3, REF, 7, ref);
        set(O, 1, POSE, 3, y);
        get(O, 1, EST, 2, o);
        memcpy(cin, y, sizeof y); memcpy(cin + 3, o, sizeof o); memcpy(cin + 5, ref, sizeof ref);
        set(C, 2, CIN, 12, cin);
        get(C, 2, TAU, 2, tau);
        set(P, 0, TAU, 2, tau);
        if (k % 50 == 0) printf("%.17g %.17g %.17g %.17g %.17g %.17g\n", t, y[0], y[1], y[2], tau[0], tau[1]);
        for (int r = 0; r < NROLES; r++) check(F[r].step(F[r].c, t, h, fmi2True), &F[r], "fmi2DoStep");
    }
    for (int r = 0; r < NROLES; r++) {
        check(F[r].terminate(F[r].c), &F[r], "fmi2Terminate");
        F[r].free_instance(F[r].c);
    }
    return 0;
}

/* each case prints "name status" (fmi2Error = 3 expected) */
static int run_misuse(void) {
    Fmu* P = &F[0];
    load(P);
    fmi2Component c = make(P, "misuse");
    fmi2Real v[2] = {0, 0};
    fmi2ValueReference bad[1] = {987654};
    printf("exit_init_before_enter %d\n", (int)P->exit_init(c)); /* wrong state */
    P->free_instance(c);
    c = make(P, "misuse");
    check(P->setup(c, fmi2False, 0.0, 0.0, fmi2False, 0.0), P, "fmi2SetupExperiment");
    check(P->enter_init(c), P, "fmi2EnterInitializationMode");
    check(P->exit_init(c), P, "fmi2ExitInitializationMode");
    printf("unknown_value_reference %d\n", (int)P->get(c, bad, 1, v));
    P->free_instance(c);
    c = make(P, "misuse");
    printf("null_value_array %d\n", (int)P->get(c, bad, 1, NULL));
    P->free_instance(c);
    c = make(P, "misuse");
    printf("null_state_pointer %d\n", (int)P->get_state(c, NULL));
    P->free_instance(c);
    c = make(P, "misuse");
    fmi2Byte garbage[64];
    memset(garbage, 0x5a, sizeof garbage);
    fmi2FMUstate st = NULL;
    printf("garbage_state %d\n", (int)P->deserialize(c, garbage, sizeof garbage, &st));
    P->free_instance(c);
    c = make(P, "misuse");
    printf("invented_state %d\n", (int)P->set_state(c, (fmi2FMUstate)garbage));
    P->free_instance(c);
    printf("null_instance %d\n", (int)P->exit_init(NULL));
    /* the FMU still works after all of that */
    start(P, "after");
    check(P->step(P->c, 0.0, 1e-3, fmi2True), P, "fmi2DoStep");
    P->free_instance(P->c);
    printf("works_after 0\n");
    return 0;
}

int main(int argc, char** argv) {
    if (argc < 3) { fprintf(stderr, "usage: portable_host PLAN loop STEPS | misuse\n"); return 2; }
    read_plan(argv[1]);
    if (strcmp(argv[2], "loop") == 0 && argc >= 4) return run_loop(atoi(argv[3]));
    if (strcmp(argv[2], "misuse") == 0) return run_misuse();
    fprintf(stderr, "portable_host: unknown command %s\n", argv[2]);
    return 2;
}
