/*
 * Test FMU (FMI 2.0 co-simulation, C): a clock that takes its host process down, or never returns, inside a call.
 *
 * Parameters: `mode` 0 none, 1 a segmentation fault (a store through a null pointer), 2 abort() (SIGABRT),
 * 3 _exit(7), 4 an endless loop in C (no signal handler of the host runs: the call never returns), 5 a
 * segmentation fault in fmi2ExitInitializationMode; `crash_time` [s]: the first doStep starting at or after it
 * does it (modes 1-4); `touch`: a file created just before it happens (empty: none; a test waits for it).
 * Outputs: `y` the time at the end of the last step, `u_seen` the input `u` at the last step.
 * tests/conftest.py builds it (gcc -shared) with the modelDescription.xml it writes: value references 0 `mode`
 * (Integer), 1 `crash_time` (Real), 2 `touch` (String), 3 `u` (Real input), 4 `y`, 5 `u_seen` (Real outputs).
 */
#define _POSIX_C_SOURCE 200809L
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <unistd.h>

#include "fmi2Functions.h"

typedef struct {
    int mode;
    double crash_time, u, y, u_seen;
    char touch[4096];
} Crasher;

enum { NONE, SEGFAULT, ABORT, EXIT, LOOP, SEGFAULT_AT_INIT };

static void die(const Crasher *s, int mode) {
    if (s->touch[0]) {
        FILE *f = fopen(s->touch, "w");
        if (f) fclose(f);
    }
    if (mode == SEGFAULT || mode == SEGFAULT_AT_INIT) {
        volatile int *volatile nowhere = NULL;
        *nowhere = 1;
    } else if (mode == ABORT) {
        abort();
    } else if (mode == EXIT) {
        _exit(7);
    } else if (mode == LOOP) {
        for (volatile unsigned long n = 0;; ++n) {
        }
    }
}

const char *fmi2GetTypesPlatform(void) { return fmi2TypesPlatform; }
const char *fmi2GetVersion(void) { return fmi2Version; }

fmi2Component fmi2Instantiate(fmi2String name, fmi2Type type, fmi2String guid, fmi2String resources,
                              const fmi2CallbackFunctions *functions, fmi2Boolean visible, fmi2Boolean logging) {
    (void)name, (void)guid, (void)resources, (void)functions, (void)visible, (void)logging;
    if (type != fmi2CoSimulation) return NULL;
    Crasher *s = calloc(1, sizeof *s);
    if (s) s->crash_time = 1e300;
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
    Crasher *s = c;
    s->y = start;
    return fmi2OK;
}

fmi2Status fmi2EnterInitializationMode(fmi2Component c) { (void)c; return fmi2OK; }

fmi2Status fmi2ExitInitializationMode(fmi2Component c) {
    const Crasher *s = c;
    if (s->mode == SEGFAULT_AT_INIT) die(s, SEGFAULT_AT_INIT);
    return fmi2OK;
}

fmi2Status fmi2Terminate(fmi2Component c) { (void)c; return fmi2OK; }
fmi2Status fmi2Reset(fmi2Component c) { (void)c; return fmi2Error; }

fmi2Status fmi2GetReal(fmi2Component c, const fmi2ValueReference vr[], size_t n, fmi2Real value[]) {
    const Crasher *s = c;
    for (size_t i = 0; i < n; ++i) {
        switch (vr[i]) {
            case 1: value[i] = s->crash_time; break;
            case 3: value[i] = s->u; break;
            case 4: value[i] = s->y; break;
            case 5: value[i] = s->u_seen; break;
            default: return fmi2Error;
        }
    }
    return fmi2OK;
}

fmi2Status fmi2SetReal(fmi2Component c, const fmi2ValueReference vr[], size_t n, const fmi2Real value[]) {
    Crasher *s = c;
    for (size_t i = 0; i < n; ++i) {
        if (vr[i] == 1) s->crash_time = value[i];
        else if (vr[i] == 3) s->u = value[i];
        else return fmi2Error;
    }
    return fmi2OK;
}

fmi2Status fmi2GetInteger(fmi2Component c, const fmi2ValueReference vr[], size_t n, fmi2Integer value[]) {
    const Crasher *s = c;
    for (size_t i = 0; i < n; ++i) {
        if (vr[i] != 0) return fmi2Error;
        value[i] = s->mode;
    }
    return fmi2OK;
}

fmi2Status fmi2SetInteger(fmi2Component c, const fmi2ValueReference vr[], size_t n, const fmi2Integer value[]) {
    Crasher *s = c;
    for (size_t i = 0; i < n; ++i) {
        if (vr[i] != 0 || value[i] < NONE || value[i] > SEGFAULT_AT_INIT) return fmi2Error;
        s->mode = value[i];
    }
    return fmi2OK;
}

fmi2Status fmi2SetString(fmi2Component c, const fmi2ValueReference vr[], size_t n, const fmi2String value[]) {
    Crasher *s = c;
    for (size_t i = 0; i < n; ++i) {
        if (vr[i] != 2 || !value[i] || strlen(value[i]) >= sizeof s->touch) return fmi2Error;
        strcpy(s->touch, value[i]);
    }
    return fmi2OK;
}

fmi2Status fmi2GetString(fmi2Component c, const fmi2ValueReference vr[], size_t n, fmi2String value[]) {
    const Crasher *s = c;
    for (size_t i = 0; i < n; ++i) {
        if (vr[i] != 2) return fmi2Error;
        value[i] = s->touch;
    }
    return fmi2OK;
}

fmi2Status fmi2DoStep(fmi2Component c, fmi2Real t, fmi2Real h, fmi2Boolean no_prior) {
    (void)no_prior;
    Crasher *s = c;
    if (s->mode >= SEGFAULT && s->mode <= LOOP && t >= s->crash_time - 1e-12) die(s, s->mode);
    s->y = t + h;
    s->u_seen = s->u;
    return fmi2OK;
}

/* the rest of the FMI 2.0 co-simulation interface: not supported */
#define UNSUPPORTED(call, params) \
    fmi2Status call params { return fmi2Error; }
#pragma GCC diagnostic ignored "-Wunused-parameter"
UNSUPPORTED(fmi2GetBoolean, (fmi2Component c, const fmi2ValueReference vr[], size_t n, fmi2Boolean v[]))
UNSUPPORTED(fmi2SetBoolean, (fmi2Component c, const fmi2ValueReference vr[], size_t n, const fmi2Boolean v[]))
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
UNSUPPORTED(fmi2GetRealStatus, (fmi2Component c, const fmi2StatusKind kind, fmi2Real *value))
UNSUPPORTED(fmi2GetIntegerStatus, (fmi2Component c, const fmi2StatusKind kind, fmi2Integer *value))
UNSUPPORTED(fmi2GetBooleanStatus, (fmi2Component c, const fmi2StatusKind kind, fmi2Boolean *value))
UNSUPPORTED(fmi2GetStringStatus, (fmi2Component c, const fmi2StatusKind kind, fmi2String *value))
