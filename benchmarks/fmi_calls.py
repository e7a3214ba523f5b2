"""What one FMI call costs in our FMI layer: a C program times fmi2SetTime, fmi2GetReal of three outputs and
fmi2GetDerivatives on the native plant as model exchange, millions of times each, and prints ns per call.

    python benchmarks/fmi_calls.py [--calls N]

The layer's own work per call (the instance check, the state machine, the value references) is what this
measures, with the backend's least (no refresh: nothing changed between the calls; the derivatives include
`unicycle_field`). Needs a C compiler; uses the native FMUs of the build cache (built if needed).
"""
import argparse
import subprocess
import sys
import tempfile
import zipfile
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

PROGRAM = r"""
#include <dlfcn.h>
#include <stdio.h>
#include <stdlib.h>
#include <time.h>
#include "fmi2Functions.h"
static void quiet(fmi2ComponentEnvironment e, fmi2String n, fmi2Status s, fmi2String c, fmi2String m, ...) {
    (void)e; (void)n; (void)s; (void)c; (void)m;
}
static double now(void) { struct timespec t; clock_gettime(CLOCK_MONOTONIC, &t); return t.tv_sec + 1e-9 * t.tv_nsec; }
#define SYM(T, name) T* name##_ = (T*)dlsym(h, #name); if (!name##_) { fprintf(stderr, "no %s\n", #name); return 3; }
int main(int argc, char** argv) {
    const char* so = argv[1]; const char* guid = argv[2]; const char* uri = argv[3]; long n = atol(argv[4]);
    unsigned vr[3] = {(unsigned)atoi(argv[5]), (unsigned)atoi(argv[6]), (unsigned)atoi(argv[7])};
    void* h = dlopen(so, RTLD_NOW);
    if (!h) { fprintf(stderr, "%s\n", dlerror()); return 3; }
    SYM(fmi2InstantiateTYPE, fmi2Instantiate) SYM(fmi2SetupExperimentTYPE, fmi2SetupExperiment)
    SYM(fmi2EnterInitializationModeTYPE, fmi2EnterInitializationMode)
    SYM(fmi2ExitInitializationModeTYPE, fmi2ExitInitializationMode) SYM(fmi2GetRealTYPE, fmi2GetReal)
    SYM(fmi2SetTimeTYPE, fmi2SetTime) SYM(fmi2GetDerivativesTYPE, fmi2GetDerivatives)
    SYM(fmi2NewDiscreteStatesTYPE, fmi2NewDiscreteStates)
    SYM(fmi2EnterContinuousTimeModeTYPE, fmi2EnterContinuousTimeMode)
    fmi2CallbackFunctions cb = {quiet, calloc, free, NULL, NULL};
    fmi2Component c = fmi2Instantiate_("plant", fmi2ModelExchange, guid, uri, &cb, fmi2False, fmi2False);
    if (!c) return 3;
    fmi2EventInfo info;
    if (fmi2SetupExperiment_(c, fmi2False, 0, 0, fmi2False, 0) || fmi2EnterInitializationMode_(c) ||
        fmi2ExitInitializationMode_(c) || fmi2NewDiscreteStates_(c, &info) || fmi2EnterContinuousTimeMode_(c))
        return 3;
    double v[5];
    double t0 = now();
    for (long i = 0; i < n; i++) fmi2SetTime_(c, 1e-3 * (double)i);
    double t1 = now();
    for (long i = 0; i < n; i++) fmi2GetReal_(c, vr, 3, v);
    double t2 = now();
    for (long i = 0; i < n; i++) fmi2GetDerivatives_(c, v, 5);
    double t3 = now();
    printf("fmi2SetTime %.1f ns, fmi2GetReal of 3 outputs %.1f ns, fmi2GetDerivatives %.1f ns per call\n",
           (t1 - t0) / n * 1e9, (t2 - t1) / n * 1e9, (t3 - t2) / n * 1e9);
    return 0;
}
"""


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--calls", type=int, default=5_000_000)
    a = ap.parse_args()
    import fmpy
    from fmpy import read_model_description

    from orchestrator.fmu_cache import ensure_built

    fmu = ensure_built(quiet=True, flavour="native") / "UnicyclePlant.fmu"
    md = read_model_description(str(fmu))
    vr = {v.name: v.valueReference for v in md.modelVariables}
    with tempfile.TemporaryDirectory(prefix="cdl_calls_") as tmp:
        tmp = Path(tmp)
        with zipfile.ZipFile(fmu) as zf:
            zf.extractall(tmp / "fmu")
        (tmp / "calls.c").write_text(PROGRAM)
        headers = Path(fmpy.__file__).resolve().parent / "c-code"
        subprocess.run(["cc", "-O2", f"-I{headers}", "-o", str(tmp / "calls"), str(tmp / "calls.c"), "-ldl"],
                       check=True)
        so = tmp / "fmu" / "binaries" / "linux64" / "UnicyclePlant.so"
        r = subprocess.run([str(tmp / "calls"), str(so), md.guid, (tmp / "fmu" / "resources").as_uri(), str(a.calls),
                            *(str(vr[k]) for k in ("x", "y", "theta"))], capture_output=True, text=True)
        if r.returncode != 0:
            raise SystemExit(f"fmi_calls: the timing program failed ({r.returncode}): {r.stderr.strip()}")
        print(r.stdout.strip())
    return 0


if __name__ == "__main__":
    sys.exit(main())
