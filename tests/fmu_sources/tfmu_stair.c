/*
 * Test FMU (FMI 2.0 co-simulation, C): a counter that ends the simulation in the middle of a communication step.
 *
 * It integrates with a fixed internal step of 0.2 s. `counter` starts at 1 and goes up by one at every whole
 * second; when it reaches 10 (at t = 9 s) fmi2DoStep returns fmi2Discard, fmi2GetBooleanStatus(fmi2Terminated)
 * is true and fmi2GetRealStatus(fmi2LastSuccessfulTime) is the internal time it got to (9 s, inside a longer
 * step). `t` is that internal time. tests/test_foreign.py builds it (gcc -shared) with the modelDescription.xml it
 * writes: value references 0 `t` (Real), 1 `counter` (Integer), both outputs.
 */
#include <math.h>
#include <stdlib.h>
#include <string.h>

#include "fmi2Functions.h"

typedef struct {
    double start, time;
    long steps;
    int counter, terminated;
} Stair;

#define INTERNAL_STEP 0.2
#define LAST 10

const char *fmi2GetTypesPlatform(void) { return fmi2TypesPlatform; }
const char *fmi2GetVersion(void) { return fmi2Version; }

fmi2Component fmi2Instantiate(fmi2String name, fmi2Type type, fmi2String guid, fmi2String resources,
                              const fmi2CallbackFunctions *functions, fmi2Boolean visible, fmi2Boolean logging) {
    (void)name, (void)guid, (void)resources, (void)functions, (void)visible, (void)logging;
    if (type != fmi2CoSimulation) return NULL;
    Stair *s = calloc(1, sizeof *s);
    if (s) s->counter = 1;
    return s;
}

void fmi2FreeInstance(fmi2Component c) { free(c); }

fmi2Status fmi2SetDebugLogging(fmi2Component c, fmi2Boolean on, size_t n, const fmi2String categories[]) {
    (void)c, (void)on, (void)n, (void)categories;
    return fmi2OK;
}

fmi2Status fmi2SetupExperiment(fmi2Component c, fmi2Boolean tolerance_defined, fmi2Real tolerance, fmi2Real start,
                               fmi2Boolean stop_defined, fmi2Real stop) {
    (void)tolerance_defined, (void)tolerance, (void)stop_defined, (void)stop;
    Stair *s = c;
    s->start = s->time = start;
    return fmi2OK;
}

fmi2Status fmi2EnterInitializationMode(fmi2Component c) { (void)c; return fmi2OK; }
fmi2Status fmi2ExitInitializationMode(fmi2Component c) { (void)c; return fmi2OK; }
fmi2Status fmi2Terminate(fmi2Component c) { (void)c; return fmi2OK; }

fmi2Status fmi2Reset(fmi2Component c) {
    Stair *s = c;
    s->time = s->start;
    s->steps = s->terminated = 0;
    s->counter = 1;
    return fmi2OK;
}

fmi2Status fmi2GetReal(fmi2Component c, const fmi2ValueReference vr[], size_t n, fmi2Real value[]) {
    const Stair *s = c;
    for (size_t i = 0; i < n; ++i) {
        if (vr[i] != 0) return fmi2Error;
        value[i] = s->time;
    }
    return fmi2OK;
}

fmi2Status fmi2GetInteger(fmi2Component c, const fmi2ValueReference vr[], size_t n, fmi2Integer value[]) {
    const Stair *s = c;
    for (size_t i = 0; i < n; ++i) {
        if (vr[i] != 1) return fmi2Error;
        value[i] = s->counter;
    }
    return fmi2OK;
}

fmi2Status fmi2DoStep(fmi2Component c, fmi2Real t, fmi2Real h, fmi2Boolean no_prior) {
    (void)no_prior;
    Stair *s = c;
    if (s->terminated || fabs(t - s->time) > 1e-9) return fmi2Error;
    const double end = t + h;
    while (s->start + (s->steps + 1) * INTERNAL_STEP <= end + 1e-9) {
        s->steps += 1;
        s->time = s->start + s->steps * INTERNAL_STEP;
        if (fabs(s->time - round(s->time)) < 1e-9) s->counter += 1;   /* a whole second */
        if (s->counter >= LAST) {
            s->terminated = 1;
            return fmi2Discard;
        }
    }
    s->time = end;
    return fmi2OK;
}

fmi2Status fmi2GetBooleanStatus(fmi2Component c, const fmi2StatusKind kind, fmi2Boolean *value) {
    const Stair *s = c;
    if (kind != fmi2Terminated) return fmi2Discard;
    *value = s->terminated ? fmi2True : fmi2False;
    return fmi2OK;
}

fmi2Status fmi2GetRealStatus(fmi2Component c, const fmi2StatusKind kind, fmi2Real *value) {
    const Stair *s = c;
    if (kind != fmi2LastSuccessfulTime) return fmi2Discard;
    *value = s->time;
    return fmi2OK;
}

/* the rest of the FMI 2.0 co-simulation interface: not supported */
#define UNSUPPORTED(call, params) \
    fmi2Status call params { return fmi2Error; }
#pragma GCC diagnostic ignored "-Wunused-parameter"
UNSUPPORTED(fmi2GetBoolean, (fmi2Component c, const fmi2ValueReference vr[], size_t n, fmi2Boolean v[]))
UNSUPPORTED(fmi2GetString, (fmi2Component c, const fmi2ValueReference vr[], size_t n, fmi2String v[]))
UNSUPPORTED(fmi2SetReal, (fmi2Component c, const fmi2ValueReference vr[], size_t n, const fmi2Real v[]))
UNSUPPORTED(fmi2SetInteger, (fmi2Component c, const fmi2ValueReference vr[], size_t n, const fmi2Integer v[]))
UNSUPPORTED(fmi2SetBoolean, (fmi2Component c, const fmi2ValueReference vr[], size_t n, const fmi2Boolean v[]))
UNSUPPORTED(fmi2SetString, (fmi2Component c, const fmi2ValueReference vr[], size_t n, const fmi2String v[]))
UNSUPPORTED(fmi2GetFMUstate, (fmi2Component c, fmi2FMUstate *state))
UNSUPPORTED(fmi2SetFMUstate, (fmi2Component c, fmi2FMUstate state))
UNSUPPORTED(fmi2FreeFMUstate, (fmi2Component c, fmi2FMUstate *state))
UNSUPPORTED(fmi2SerializedFMUstateSize, (fmi2Component c, fmi2FMUstate state, size_t *size))
UNSUPPORTED(fmi2SerializeFMUstate, (fmi2Component c, fmi2FMUstate state, fmi2Byte bytes[], size_t size))
UNSUPPORTED(fmi2DeSerializeFMUstate, (fmi2Component c, const fmi2Byte bytes[], size_t size, fmi2FMUstate *state))
UNSUPPORTED(fmi2GetDirectionalDerivative, (fmi2Component c, const fmi2ValueReference u[], size_t nu,
                                           const fmi2ValueReference z[], size_t nz, const fmi2Real du[],
                                           fmi2Real dz[]))
UNSUPPORTED(fmi2SetRealInputDerivatives, (fmi2Component c, const fmi2ValueReference vr[], size_t n,
                                          const fmi2Integer order[], const fmi2Real v[]))
UNSUPPORTED(fmi2GetRealOutputDerivatives, (fmi2Component c, const fmi2ValueReference vr[], size_t n,
                                           const fmi2Integer order[], fmi2Real v[]))
UNSUPPORTED(fmi2CancelStep, (fmi2Component c))
UNSUPPORTED(fmi2GetStatus, (fmi2Component c, const fmi2StatusKind kind, fmi2Status *value))
UNSUPPORTED(fmi2GetIntegerStatus, (fmi2Component c, const fmi2StatusKind kind, fmi2Integer *value))
UNSUPPORTED(fmi2GetStringStatus, (fmi2Component c, const fmi2StatusKind kind, fmi2String *value))
