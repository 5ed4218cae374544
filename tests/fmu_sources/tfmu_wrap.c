/*
 * Test FMU (FMI 2.0 co-simulation, C): a native FMU around another FMU's library, that crashes or hangs on request.
 *
 * Every fmi2* call is forwarded to <this file's name without .so>_inner.so beside it (the wrapped FMU's library,
 * renamed by tests/conftest.py `wrap_fmu`), except that fmi2DoStep, from the first step that starts at or after
 * a time given in the environment, does what the environment asks instead:
 *
 *     TFMU_WRAP_CRASH="<what>@<time>"   what: segv (a store through a null pointer), abort, exit (_exit(7)),
 *                                       hang (an endless loop in C); read at each fmi2Instantiate
 *     TFMU_WRAP_TOUCH=<file>            created just before it happens (a test waits for it)
 *
 * Unset, the FMU behaves as the one it wraps. This makes any FMU, the project's own included, a native FMU that
 * fails the way native code fails, at a chosen simulated time.
 */
#define _GNU_SOURCE /* dladdr */
#include <dlfcn.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <unistd.h>

#include "fmi2Functions.h"

#define FORWARDED(X)                                                                                              \
    X(fmi2SetDebugLogging, (fmi2Component c, fmi2Boolean on, size_t n, const fmi2String cat[]), (c, on, n, cat))   \
    X(fmi2SetupExperiment, (fmi2Component c, fmi2Boolean td, fmi2Real tol, fmi2Real t0, fmi2Boolean sd,          \
                            fmi2Real t1), (c, td, tol, t0, sd, t1))                                              \
    X(fmi2EnterInitializationMode, (fmi2Component c), (c))                                                        \
    X(fmi2ExitInitializationMode, (fmi2Component c), (c))                                                         \
    X(fmi2Terminate, (fmi2Component c), (c))                                                                      \
    X(fmi2Reset, (fmi2Component c), (c))                                                                          \
    X(fmi2GetReal, (fmi2Component c, const fmi2ValueReference vr[], size_t n, fmi2Real v[]), (c, vr, n, v))       \
    X(fmi2GetInteger, (fmi2Component c, const fmi2ValueReference vr[], size_t n, fmi2Integer v[]), (c, vr, n, v)) \
    X(fmi2GetBoolean, (fmi2Component c, const fmi2ValueReference vr[], size_t n, fmi2Boolean v[]), (c, vr, n, v)) \
    X(fmi2GetString, (fmi2Component c, const fmi2ValueReference vr[], size_t n, fmi2String v[]), (c, vr, n, v))   \
    X(fmi2SetReal, (fmi2Component c, const fmi2ValueReference vr[], size_t n, const fmi2Real v[]), (c, vr, n, v)) \
    X(fmi2SetInteger, (fmi2Component c, const fmi2ValueReference vr[], size_t n, const fmi2Integer v[]),          \
      (c, vr, n, v))                                                                                              \
    X(fmi2SetBoolean, (fmi2Component c, const fmi2ValueReference vr[], size_t n, const fmi2Boolean v[]),          \
      (c, vr, n, v))                                                                                              \
    X(fmi2SetString, (fmi2Component c, const fmi2ValueReference vr[], size_t n, const fmi2String v[]),            \
      (c, vr, n, v))                                                                                              \
    X(fmi2GetFMUstate, (fmi2Component c, fmi2FMUstate *s), (c, s))                                                \
    X(fmi2SetFMUstate, (fmi2Component c, fmi2FMUstate s), (c, s))                                                 \
    X(fmi2FreeFMUstate, (fmi2Component c, fmi2FMUstate *s), (c, s))                                               \
    X(fmi2SerializedFMUstateSize, (fmi2Component c, fmi2FMUstate s, size_t *size), (c, s, size))                  \
    X(fmi2SerializeFMUstate, (fmi2Component c, fmi2FMUstate s, fmi2Byte b[], size_t size), (c, s, b, size))       \
    X(fmi2DeSerializeFMUstate, (fmi2Component c, const fmi2Byte b[], size_t size, fmi2FMUstate *s),               \
      (c, b, size, s))                                                                                            \
    X(fmi2GetDirectionalDerivative, (fmi2Component c, const fmi2ValueReference u[], size_t nu,                    \
                                     const fmi2ValueReference z[], size_t nz, const fmi2Real du[], fmi2Real dz[]), \
      (c, u, nu, z, nz, du, dz))                                                                                  \
    X(fmi2SetRealInputDerivatives, (fmi2Component c, const fmi2ValueReference vr[], size_t n,                     \
                                    const fmi2Integer order[], const fmi2Real v[]), (c, vr, n, order, v))         \
    X(fmi2GetRealOutputDerivatives, (fmi2Component c, const fmi2ValueReference vr[], size_t n,                    \
                                     const fmi2Integer order[], fmi2Real v[]), (c, vr, n, order, v))              \
    X(fmi2CancelStep, (fmi2Component c), (c))                                                                     \
    X(fmi2GetStatus, (fmi2Component c, const fmi2StatusKind k, fmi2Status *v), (c, k, v))                         \
    X(fmi2GetRealStatus, (fmi2Component c, const fmi2StatusKind k, fmi2Real *v), (c, k, v))                       \
    X(fmi2GetIntegerStatus, (fmi2Component c, const fmi2StatusKind k, fmi2Integer *v), (c, k, v))                 \
    X(fmi2GetBooleanStatus, (fmi2Component c, const fmi2StatusKind k, fmi2Boolean *v), (c, k, v))                 \
    X(fmi2GetStringStatus, (fmi2Component c, const fmi2StatusKind k, fmi2String *v), (c, k, v))

#define POINTER(name, params, args) static name##TYPE *p_##name;
FORWARDED(POINTER)
static fmi2GetTypesPlatformTYPE *p_fmi2GetTypesPlatform;
static fmi2GetVersionTYPE *p_fmi2GetVersion;
static fmi2InstantiateTYPE *p_fmi2Instantiate;
static fmi2FreeInstanceTYPE *p_fmi2FreeInstance;
static fmi2DoStepTYPE *p_fmi2DoStep;

static enum { NONE, SEGV, ABORT, EXIT, HANG } what = NONE;
static double when = 1e300;

static int load(void) {
    static int loaded = 0;
    if (loaded) return 1;
    Dl_info info;
    char path[4096];
    if (!dladdr((void *)&load, &info) || !info.dli_fname) return 0;
    size_t n = strlen(info.dli_fname);
    if (n < 3 || n + 8 >= sizeof path) return 0;
    memcpy(path, info.dli_fname, n - 3);
    strcpy(path + n - 3, "_inner.so");
    void *lib = dlopen(path, RTLD_NOW | RTLD_LOCAL);
    if (!lib) {
        fprintf(stderr, "tfmu_wrap: %s\n", dlerror());
        return 0;
    }
#define RESOLVE(name, params, args) *(void **)&p_##name = dlsym(lib, #name);
    FORWARDED(RESOLVE)
    RESOLVE(fmi2GetTypesPlatform, , )
    RESOLVE(fmi2GetVersion, , )
    RESOLVE(fmi2Instantiate, , )
    RESOLVE(fmi2FreeInstance, , )
    RESOLVE(fmi2DoStep, , )
    loaded = p_fmi2Instantiate && p_fmi2DoStep;
    return loaded;
}

#define DEFINE(name, params, args) \
    fmi2Status name params { return p_##name ? p_##name args : fmi2Error; }
FORWARDED(DEFINE)

const char *fmi2GetTypesPlatform(void) { return fmi2TypesPlatform; }
const char *fmi2GetVersion(void) { return fmi2Version; }

fmi2Component fmi2Instantiate(fmi2String name, fmi2Type type, fmi2String guid, fmi2String resources,
                              const fmi2CallbackFunctions *functions, fmi2Boolean visible, fmi2Boolean logging) {
    if (!load()) return NULL;
    const char *crash = getenv("TFMU_WRAP_CRASH");
    what = NONE;
    if (crash && *crash) {
        const char *at = strchr(crash, '@');
        size_t len = at ? (size_t)(at - crash) : 0;
        if (len == 4 && strncmp(crash, "segv", 4) == 0) what = SEGV;
        else if (len == 5 && strncmp(crash, "abort", 5) == 0) what = ABORT;
        else if (len == 4 && strncmp(crash, "exit", 4) == 0) what = EXIT;
        else if (len == 4 && strncmp(crash, "hang", 4) == 0) what = HANG;
        else {
            fprintf(stderr, "tfmu_wrap: TFMU_WRAP_CRASH=%s: expected segv|abort|exit|hang@<time>\n", crash);
            return NULL;
        }
        when = atof(at + 1);
    }
    return p_fmi2Instantiate(name, type, guid, resources, functions, visible, logging);
}

void fmi2FreeInstance(fmi2Component c) {
    if (p_fmi2FreeInstance) p_fmi2FreeInstance(c);
}

fmi2Status fmi2DoStep(fmi2Component c, fmi2Real t, fmi2Real h, fmi2Boolean no_prior) {
    if (what != NONE && t >= when - 1e-12) {
        const char *touch = getenv("TFMU_WRAP_TOUCH");
        if (touch && *touch) {
            FILE *f = fopen(touch, "w");
            if (f) fclose(f);
        }
        if (what == SEGV) {
            volatile int *volatile nowhere = NULL;
            *nowhere = 1;
        } else if (what == ABORT) {
            abort();
        } else if (what == EXIT) {
            _exit(7);
        } else {
            for (volatile unsigned long n = 0;; ++n) {
            }
        }
    }
    return p_fmi2DoStep(c, t, h, no_prior);
}
