"""A third-party model-exchange FMU of our own making for the tests: a ball bouncing on the floor (FMI 2.0, one
event indicator, its height), written in C like the Reference FMUs' BouncingBall and compiled with the machine's C
compiler; and its event times in closed form."""
from __future__ import annotations

import math
import subprocess
import zipfile
from pathlib import Path

import fmpy

from cdl_fmu.toolchain import find_compiler

GUID = "{b0c1d2e3-0000-4000-8000-0000ba11ba11}"

SOURCE = r"""
#include <float.h>
#include <math.h>
#include <stdlib.h>
#include <string.h>
#include "fmi2Functions.h"

/* value references: h, der(h), v, der(v), g, e, v_min; FAIL_AT: a time after which the derivatives are NaN;
 * STEP_EVERY: a period of step events (fmi2CompletedIntegratorStep asks for one, 0: never); EVENTS: the events
 * entered */
enum { H, DH, V, DV, G, E, VMIN, FAIL_AT, STEP_EVERY, EVENTS, NV };
typedef struct { double r[NV]; double time; double next_step_event; } Ball;

static void derivatives(Ball* b) { b->r[DH] = b->r[V]; b->r[DV] = b->r[G]; }

fmi2Component fmi2Instantiate(fmi2String name, fmi2Type type, fmi2String guid, fmi2String res,
                              const fmi2CallbackFunctions* f, fmi2Boolean vis, fmi2Boolean log) {
    (void)name; (void)res; (void)f; (void)vis; (void)log;
    if (type != fmi2ModelExchange || strcmp(guid, "GUID") != 0) return NULL;
    Ball* b = calloc(1, sizeof(Ball));
    b->r[H] = 1.0; b->r[V] = 0.0; b->r[G] = -9.81; b->r[E] = 0.7; b->r[VMIN] = 0.1; b->r[FAIL_AT] = INFINITY;
    b->r[STEP_EVERY] = 0.0; b->r[EVENTS] = 0.0;
    derivatives(b);
    return b;
}
void fmi2FreeInstance(fmi2Component c) { free(c); }
const char* fmi2GetTypesPlatform(void) { return fmi2TypesPlatform; }
const char* fmi2GetVersion(void) { return fmi2Version; }
fmi2Status fmi2SetDebugLogging(fmi2Component c, fmi2Boolean on, size_t n, const fmi2String cat[]) {
    (void)c; (void)on; (void)n; (void)cat; return fmi2OK; }
fmi2Status fmi2SetupExperiment(fmi2Component c, fmi2Boolean tol, fmi2Real rtol, fmi2Real t0, fmi2Boolean stop,
                               fmi2Real t1) {
    (void)tol; (void)rtol; (void)stop; (void)t1; ((Ball*)c)->time = t0; return fmi2OK; }
fmi2Status fmi2EnterInitializationMode(fmi2Component c) { (void)c; return fmi2OK; }
fmi2Status fmi2ExitInitializationMode(fmi2Component c) {
    Ball* b = c;
    b->next_step_event = b->r[STEP_EVERY];
    derivatives(b);
    return fmi2OK;
}
fmi2Status fmi2Terminate(fmi2Component c) { (void)c; return fmi2OK; }
fmi2Status fmi2Reset(fmi2Component c) { (void)c; return fmi2OK; }
fmi2Status fmi2GetReal(fmi2Component c, const fmi2ValueReference vr[], size_t n, fmi2Real v[]) {
    Ball* b = c;
    for (size_t i = 0; i < n; i++) { if (vr[i] >= NV) return fmi2Error; v[i] = b->r[vr[i]]; }
    return fmi2OK;
}
fmi2Status fmi2SetReal(fmi2Component c, const fmi2ValueReference vr[], size_t n, const fmi2Real v[]) {
    Ball* b = c;
    for (size_t i = 0; i < n; i++) { if (vr[i] >= NV) return fmi2Error; b->r[vr[i]] = v[i]; }
    return fmi2OK;
}
fmi2Status fmi2GetInteger(fmi2Component c, const fmi2ValueReference vr[], size_t n, fmi2Integer v[]) {
    (void)c; (void)vr; (void)v; return n ? fmi2Error : fmi2OK; }
fmi2Status fmi2SetInteger(fmi2Component c, const fmi2ValueReference vr[], size_t n, const fmi2Integer v[]) {
    (void)c; (void)vr; (void)v; return n ? fmi2Error : fmi2OK; }
fmi2Status fmi2GetBoolean(fmi2Component c, const fmi2ValueReference vr[], size_t n, fmi2Boolean v[]) {
    (void)c; (void)vr; (void)v; return n ? fmi2Error : fmi2OK; }
fmi2Status fmi2SetBoolean(fmi2Component c, const fmi2ValueReference vr[], size_t n, const fmi2Boolean v[]) {
    (void)c; (void)vr; (void)v; return n ? fmi2Error : fmi2OK; }
fmi2Status fmi2GetString(fmi2Component c, const fmi2ValueReference vr[], size_t n, fmi2String v[]) {
    (void)c; (void)vr; (void)v; return n ? fmi2Error : fmi2OK; }
fmi2Status fmi2SetString(fmi2Component c, const fmi2ValueReference vr[], size_t n, const fmi2String v[]) {
    (void)c; (void)vr; (void)v; return n ? fmi2Error : fmi2OK; }
fmi2Status fmi2EnterEventMode(fmi2Component c) { ((Ball*)c)->r[EVENTS] += 1.0; return fmi2OK; }
fmi2Status fmi2NewDiscreteStates(fmi2Component c, fmi2EventInfo* info) {
    Ball* b = c;
    info->newDiscreteStatesNeeded = fmi2False;
    info->terminateSimulation = fmi2False;
    info->nominalsOfContinuousStatesChanged = fmi2False;
    info->valuesOfContinuousStatesChanged = fmi2False;
    info->nextEventTimeDefined = fmi2False;
    info->nextEventTime = 0.0;
    if (b->r[H] <= 0.0 && b->r[V] < 0.0) { /* the bounce */
        b->r[H] = DBL_MIN;
        b->r[V] = -b->r[E] * b->r[V];
        if (b->r[V] < b->r[VMIN]) { b->r[V] = 0.0; b->r[G] = 0.0; } /* at rest */
        info->valuesOfContinuousStatesChanged = fmi2True;
    }
    derivatives(b);
    return fmi2OK;
}
fmi2Status fmi2EnterContinuousTimeMode(fmi2Component c) { (void)c; return fmi2OK; }
fmi2Status fmi2CompletedIntegratorStep(fmi2Component c, fmi2Boolean noSet, fmi2Boolean* enter,
                                       fmi2Boolean* terminate) {
    Ball* b = c;
    (void)noSet;
    *enter = fmi2False;
    *terminate = fmi2False;
    if (b->r[STEP_EVERY] > 0.0 && b->time >= b->next_step_event) { /* a step event */
        *enter = fmi2True;
        b->next_step_event += b->r[STEP_EVERY];
    }
    return fmi2OK;
}
fmi2Status fmi2SetTime(fmi2Component c, fmi2Real t) { ((Ball*)c)->time = t; return fmi2OK; }
fmi2Status fmi2SetContinuousStates(fmi2Component c, const fmi2Real x[], size_t n) {
    Ball* b = c;
    if (n != 2) return fmi2Error;
    b->r[H] = x[0]; b->r[V] = x[1];
    derivatives(b);
    return fmi2OK;
}
fmi2Status fmi2GetContinuousStates(fmi2Component c, fmi2Real x[], size_t n) {
    Ball* b = c;
    if (n != 2) return fmi2Error;
    x[0] = b->r[H]; x[1] = b->r[V];
    return fmi2OK;
}
fmi2Status fmi2GetDerivatives(fmi2Component c, fmi2Real dx[], size_t n) {
    Ball* b = c;
    if (n != 2) return fmi2Error;
    dx[0] = b->r[DH]; dx[1] = b->r[DV];
    if (b->time >= b->r[FAIL_AT]) dx[1] = NAN;
    return fmi2OK;
}
fmi2Status fmi2GetEventIndicators(fmi2Component c, fmi2Real z[], size_t n) {
    Ball* b = c;
    if (n != 1) return fmi2Error;
    z[0] = (b->r[H] == 0.0 && b->r[V] == 0.0) ? 1.0 : b->r[H];
    return fmi2OK;
}
fmi2Status fmi2GetNominalsOfContinuousStates(fmi2Component c, fmi2Real x[], size_t n) {
    (void)c; for (size_t i = 0; i < n; i++) x[i] = 1.0; return fmi2OK; }
"""

MODEL_DESCRIPTION = """<?xml version="1.0" encoding="UTF-8"?>
<fmiModelDescription fmiVersion="2.0" modelName="BouncingBall" guid="GUID" numberOfEventIndicators="1"
  variableNamingConvention="structured" generationTool="cdl-fmu tests">
  <ModelExchange modelIdentifier="BouncingBall"/>
  <DefaultExperiment startTime="0" stopTime="3" stepSize="0.01"/>
  <ModelVariables>
    <ScalarVariable name="h" valueReference="0" causality="output" variability="continuous" initial="exact">
      <Real start="1"/></ScalarVariable>
    <ScalarVariable name="der(h)" valueReference="1" causality="local" variability="continuous" initial="calculated">
      <Real derivative="1"/></ScalarVariable>
    <ScalarVariable name="v" valueReference="2" causality="output" variability="continuous" initial="exact">
      <Real start="0"/></ScalarVariable>
    <ScalarVariable name="der(v)" valueReference="3" causality="local" variability="continuous" initial="calculated">
      <Real derivative="3"/></ScalarVariable>
    <ScalarVariable name="g" valueReference="4" causality="parameter" variability="fixed" initial="exact">
      <Real start="-9.81"/></ScalarVariable>
    <ScalarVariable name="e" valueReference="5" causality="parameter" variability="tunable" initial="exact">
      <Real start="0.7"/></ScalarVariable>
    <ScalarVariable name="v_min" valueReference="6" causality="parameter" variability="fixed" initial="exact">
      <Real start="0.1"/></ScalarVariable>
    <ScalarVariable name="fail_at" valueReference="7" causality="parameter" variability="fixed" initial="exact">
      <Real start="1e300"/></ScalarVariable>
    <ScalarVariable name="step_event_every" valueReference="8" causality="parameter" variability="fixed"
      initial="exact"><Real start="0"/></ScalarVariable>
    <ScalarVariable name="events" valueReference="9" causality="output" variability="discrete" initial="exact">
      <Real start="0"/></ScalarVariable>
  </ModelVariables>
  <ModelStructure>
    <Outputs><Unknown index="1" dependencies=""/><Unknown index="3" dependencies=""/>
      <Unknown index="10" dependencies=""/></Outputs>
    <Derivatives><Unknown index="2"/><Unknown index="4"/></Derivatives>
    <InitialUnknowns><Unknown index="2"/><Unknown index="4"/></InitialUnknowns>
  </ModelStructure>
</fmiModelDescription>
"""


def build_bouncing_ball(dest: Path) -> Path:
    """BouncingBall.fmu (linux64) in ``dest``, compiled with the machine's C compiler against fmpy's FMI headers."""
    dest = Path(dest)
    dest.mkdir(parents=True, exist_ok=True)
    src = dest / "bouncing_ball.c"
    src.write_text(SOURCE.replace('"GUID"', f'"{GUID}"'))
    so = dest / "BouncingBall.so"
    headers = Path(fmpy.__file__).resolve().parent / "c-code"
    r = subprocess.run([find_compiler(), "-std=c99", "-O2", "-fPIC", "-shared", "-Wall", "-Wextra", "-Werror",
                        f"-I{headers}", "-o", str(so), str(src), "-lm"], capture_output=True, text=True)
    assert r.returncode == 0, r.stderr
    fmu = dest / "BouncingBall.fmu"
    with zipfile.ZipFile(fmu, "w") as z:
        z.writestr("modelDescription.xml", MODEL_DESCRIPTION.replace('guid="GUID"', f'guid="{GUID}"'))
        z.write(so, f"binaries/{fmpy.platform}/BouncingBall.so")
        z.write(src, "sources/bouncing_ball.c")
    return fmu


def bounce_times(h0: float = 1.0, g: float = 9.81, e: float = 0.7, v_min: float = 0.1, until: float = 3.0):
    """The ball's impacts in closed form: the first at sqrt(2 h0 / g), then every 2 v / g with v = e^n v_1, until
    the rebound speed falls below v_min (the ball then rests)."""
    t = math.sqrt(2.0 * h0 / g)
    v = g * t
    times = []
    while t <= until:
        times.append(t)
        v *= e
        if v < v_min:
            break
        t += 2.0 * v / g
    return times
