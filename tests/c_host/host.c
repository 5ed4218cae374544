/*
 * A minimal FMI 2.0 co-simulation host: loads one unzipped FMU, sets start values, steps it with a fixed step
 * and prints the requested variables as CSV.
 *
 *   host FMU_DIR STEP STOP [-n INSTANCE] [-s TYPE VR=VALUE]... [-o TYPE VR]...
 *
 *   FMU_DIR   an unzipped FMU: modelDescription.xml, binaries/linux64/<modelIdentifier>.so, resources/
 *   STEP      communication step [s]; STOP: stop time [s]; the start time is 0
 *   -n        instance name (default "instance")
 *   -s        a start value set after fmi2SetupExperiment, before fmi2EnterInitializationMode
 *             (parameters, and inputs, which then hold for the whole run); TYPE is r, i or b
 *   -o        a variable printed after initialization and after every step; TYPE is r, i or b
 *
 * Output on stdout: a header "time,<TYPE><VR>,..." and one row per communication point (t = 0 after
 * initialization, then t_k = k * STEP), numbers with 17 significant digits. FMU log messages go to stderr.
 * The call sequence is the one of orchestration.master for a one-instance system: fmi2Instantiate (not
 * visible, logging on), fmi2SetupExperiment (no tolerance, stop time defined), fmi2Set*, fmi2EnterInitialization
 * Mode, fmi2ExitInitializationMode, then fmi2DoStep(t_k, STEP, fmi2True) with t_k = 0 + k * STEP (never
 * accumulated), fmi2Terminate, fmi2FreeInstance. The guid and model identifier are read from
 * modelDescription.xml. Exit code 0 on success, 1 on a usage or FMU error.
 *
 * Build: gcc -std=c11 -O2 -Wall -Wextra -I<fmi2 headers> host.c -o host -ldl
 * (fmpy ships the FMI 2.0 headers in fmpy/c-code; without them the minimal declarations below are used).
 */
#define _XOPEN_SOURCE 700 /* realpath */
#include <dlfcn.h>
#include <limits.h>
#include <math.h>
#include <stdarg.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#if defined(__has_include)
#if __has_include("fmi2FunctionTypes.h")
#include "fmi2FunctionTypes.h"
#define HOST_HAVE_FMI2_HEADERS 1
#endif
#endif

#ifndef HOST_HAVE_FMI2_HEADERS
/* the subset of fmi2TypesPlatform.h and fmi2FunctionTypes.h (FMI 2.0.x) used here */
typedef void *fmi2Component;
typedef void *fmi2ComponentEnvironment;
typedef unsigned int fmi2ValueReference;
typedef double fmi2Real;
typedef int fmi2Integer;
typedef int fmi2Boolean;
typedef const char *fmi2String;
#define fmi2True 1
#define fmi2False 0
typedef enum { fmi2OK, fmi2Warning, fmi2Discard, fmi2Error, fmi2Fatal, fmi2Pending } fmi2Status;
typedef enum { fmi2ModelExchange, fmi2CoSimulation } fmi2Type;
typedef void (*fmi2CallbackLogger)(fmi2ComponentEnvironment, fmi2String, fmi2Status, fmi2String, fmi2String, ...);
typedef void *(*fmi2CallbackAllocateMemory)(size_t, size_t);
typedef void (*fmi2CallbackFreeMemory)(void *);
typedef void (*fmi2StepFinished)(fmi2ComponentEnvironment, fmi2Status);
typedef struct {
    const fmi2CallbackLogger logger;
    const fmi2CallbackAllocateMemory allocateMemory;
    const fmi2CallbackFreeMemory freeMemory;
    const fmi2StepFinished stepFinished;
    const fmi2ComponentEnvironment componentEnvironment;
} fmi2CallbackFunctions;
typedef fmi2Component fmi2InstantiateTYPE(fmi2String, fmi2Type, fmi2String, fmi2String,
                                          const fmi2CallbackFunctions *, fmi2Boolean, fmi2Boolean);
typedef void fmi2FreeInstanceTYPE(fmi2Component);
typedef fmi2Status fmi2SetupExperimentTYPE(fmi2Component, fmi2Boolean, fmi2Real, fmi2Real, fmi2Boolean, fmi2Real);
typedef fmi2Status fmi2EnterInitializationModeTYPE(fmi2Component);
typedef fmi2Status fmi2ExitInitializationModeTYPE(fmi2Component);
typedef fmi2Status fmi2TerminateTYPE(fmi2Component);
typedef fmi2Status fmi2GetRealTYPE(fmi2Component, const fmi2ValueReference[], size_t, fmi2Real[]);
typedef fmi2Status fmi2GetIntegerTYPE(fmi2Component, const fmi2ValueReference[], size_t, fmi2Integer[]);
typedef fmi2Status fmi2GetBooleanTYPE(fmi2Component, const fmi2ValueReference[], size_t, fmi2Boolean[]);
typedef fmi2Status fmi2SetRealTYPE(fmi2Component, const fmi2ValueReference[], size_t, const fmi2Real[]);
typedef fmi2Status fmi2SetIntegerTYPE(fmi2Component, const fmi2ValueReference[], size_t, const fmi2Integer[]);
typedef fmi2Status fmi2SetBooleanTYPE(fmi2Component, const fmi2ValueReference[], size_t, const fmi2Boolean[]);
typedef fmi2Status fmi2DoStepTYPE(fmi2Component, fmi2Real, fmi2Real, fmi2Boolean);
#endif

typedef struct {
    char type; /* 'r', 'i' or 'b' */
    fmi2ValueReference vr;
    double value;
} Variable;

static const char *STATUS[] = {"ok", "warning", "discard", "error", "fatal", "pending"};

static void logger(fmi2ComponentEnvironment env, fmi2String instance, fmi2Status status, fmi2String category,
                   fmi2String message, ...) {
    (void)env;
    va_list args;
    va_start(args, message);
    fprintf(stderr, "[%s] %s (%s): ", instance ? instance : "?",
            (unsigned)status <= fmi2Pending ? STATUS[status] : "?", category ? category : "");
    vfprintf(stderr, message ? message : "", args);
    fputc('\n', stderr);
    va_end(args);
}

static int fail(const char *what, const char *detail) {
    fprintf(stderr, "host: %s%s%s\n", what, detail ? ": " : "", detail ? detail : "");
    return 1;
}

/* the value of attribute `name` (e.g. "guid") after `from` in `text`, copied to `out` */
static int attribute(const char *text, const char *from, const char *name, char *out, size_t size) {
    const char *start = from ? strstr(text, from) : text;
    if (!start) return 0;
    char key[64];
    snprintf(key, sizeof key, " %s=\"", name);
    const char *p = strstr(start, key);
    if (!p) return 0;
    p += strlen(key);
    const char *end = strchr(p, '"');
    if (!end || (size_t)(end - p) >= size) return 0;
    memcpy(out, p, (size_t)(end - p));
    out[end - p] = '\0';
    return 1;
}

static char *read_file(const char *path) {
    FILE *f = fopen(path, "rb");
    if (!f) return NULL;
    fseek(f, 0, SEEK_END);
    long n = ftell(f);
    fseek(f, 0, SEEK_SET);
    char *text = malloc((size_t)n + 1);
    if (text && fread(text, 1, (size_t)n, f) != (size_t)n) {
        free(text);
        text = NULL;
    }
    if (text) text[n] = '\0';
    fclose(f);
    return text;
}

/* file:// URI of an absolute path, percent-encoding everything but unreserved characters and '/' */
static void file_uri(const char *path, char *out, size_t size) {
    static const char *hex = "0123456789ABCDEF";
    size_t n = (size_t)snprintf(out, size, "file://");
    for (const unsigned char *p = (const unsigned char *)path; *p && n + 4 < size; ++p) {
        if ((*p >= 'a' && *p <= 'z') || (*p >= 'A' && *p <= 'Z') || (*p >= '0' && *p <= '9') ||
            strchr("/-._~", *p)) {
            out[n++] = (char)*p;
        } else {
            out[n++] = '%';
            out[n++] = hex[*p >> 4];
            out[n++] = hex[*p & 15];
        }
    }
    out[n] = '\0';
}

static int parse_variable(char type, const char *text, int with_value, Variable *v) {
    char *end;
    if (type != 'r' && type != 'i' && type != 'b') return 0;
    v->type = type;
    unsigned long vr = strtoul(text, &end, 10);
    if (end == text || vr > UINT_MAX) return 0;
    v->vr = (fmi2ValueReference)vr;
    if (!with_value) return *end == '\0';
    if (*end != '=') return 0;
    const char *value = end + 1;
    v->value = strtod(value, &end);
    return end != value && *end == '\0';
}

#define LOAD(name)                                                              \
    name##TYPE *name = (name##TYPE *)dlsym(lib, #name);                         \
    if (!name) return fail("missing FMI function", #name)

int main(int argc, char **argv) {
    if (argc < 4) {
        fprintf(stderr, "usage: %s FMU_DIR STEP STOP [-n INSTANCE] [-s r|i|b VR=VALUE]... [-o r|i|b VR]...\n",
                argv[0]);
        return 1;
    }
    char dir[PATH_MAX];
    if (!realpath(argv[1], dir)) return fail("no such FMU folder", argv[1]);
    char *end;
    const double step = strtod(argv[2], &end);
    if (*end || !(step > 0)) return fail("STEP must be a number > 0, got", argv[2]);
    const double stop = strtod(argv[3], &end);
    if (*end || !(stop > 0)) return fail("STOP must be a number > 0, got", argv[3]);
    const char *instance = "instance";
    Variable *sets = calloc((size_t)argc, sizeof *sets), *outs = calloc((size_t)argc, sizeof *outs);
    int n_sets = 0, n_outs = 0;
    for (int i = 4; i < argc; ++i) {
        if (!strcmp(argv[i], "-n") && i + 1 < argc) {
            instance = argv[++i];
        } else if (!strcmp(argv[i], "-s") && i + 2 < argc && strlen(argv[i + 1]) == 1) {
            if (!parse_variable(argv[i + 1][0], argv[i + 2], 1, &sets[n_sets++])) return fail("bad -s", argv[i + 2]);
            i += 2;
        } else if (!strcmp(argv[i], "-o") && i + 2 < argc && strlen(argv[i + 1]) == 1) {
            if (!parse_variable(argv[i + 1][0], argv[i + 2], 0, &outs[n_outs++])) return fail("bad -o", argv[i + 2]);
            i += 2;
        } else {
            return fail("unexpected argument", argv[i]);
        }
    }

    char path[PATH_MAX + 512], guid[256], id[256], uri[4 * PATH_MAX];
    snprintf(path, sizeof path, "%s/modelDescription.xml", dir);
    char *md = read_file(path);
    if (!md) return fail("cannot read", path);
    if (!attribute(md, "<fmiModelDescription", "guid", guid, sizeof guid)) return fail("no guid in", path);
    if (!attribute(md, "<CoSimulation", "modelIdentifier", id, sizeof id))
        return fail("not a co-simulation FMU", path);
    free(md);
    snprintf(path, sizeof path, "%s/binaries/linux64/%s.so", dir, id);
    void *lib = dlopen(path, RTLD_NOW | RTLD_LOCAL);
    if (!lib) return fail("dlopen failed", dlerror());
    LOAD(fmi2Instantiate);
    LOAD(fmi2SetupExperiment);
    LOAD(fmi2EnterInitializationMode);
    LOAD(fmi2ExitInitializationMode);
    LOAD(fmi2SetReal);
    LOAD(fmi2SetInteger);
    LOAD(fmi2SetBoolean);
    LOAD(fmi2GetReal);
    LOAD(fmi2GetInteger);
    LOAD(fmi2GetBoolean);
    LOAD(fmi2DoStep);
    LOAD(fmi2Terminate);
    LOAD(fmi2FreeInstance);

    snprintf(path, sizeof path, "%s/resources", dir);
    file_uri(path, uri, sizeof uri);
    const fmi2CallbackFunctions callbacks = {logger, calloc, free, NULL, NULL};
    fmi2Component c = fmi2Instantiate(instance, fmi2CoSimulation, guid, uri, &callbacks, fmi2False, fmi2True);
    if (!c) return fail("fmi2Instantiate returned NULL", uri);
    fmi2Status st = fmi2SetupExperiment(c, fmi2False, 0.0, 0.0, fmi2True, stop);
    if (st > fmi2Warning) return fail("fmi2SetupExperiment failed", STATUS[st]);
    for (int i = 0; i < n_sets; ++i) {
        const Variable *v = &sets[i];
        if (v->type == 'r') {
            st = fmi2SetReal(c, &v->vr, 1, &v->value);
        } else {
            const fmi2Integer value = (fmi2Integer)v->value;
            if ((double)value != v->value) return fail("integer or boolean value expected", NULL);
            st = v->type == 'i' ? fmi2SetInteger(c, &v->vr, 1, &value) : fmi2SetBoolean(c, &v->vr, 1, &value);
        }
        if (st > fmi2Warning) return fail("setting a start value failed", STATUS[st]);
    }
    st = fmi2EnterInitializationMode(c);
    if (st > fmi2Warning) return fail("fmi2EnterInitializationMode failed", STATUS[st]);
    st = fmi2ExitInitializationMode(c);
    if (st > fmi2Warning) return fail("fmi2ExitInitializationMode failed", STATUS[st]);

    printf("time");
    for (int i = 0; i < n_outs; ++i) printf(",%c%u", outs[i].type, outs[i].vr);
    printf("\n");
    const long n_steps = lround(stop / step);
    for (long k = 0;; ++k) {
        const double t = 0.0 + (double)k * step;
        printf("%.17g", t);
        for (int i = 0; i < n_outs; ++i) {
            const Variable *v = &outs[i];
            fmi2Real r = 0.0;
            fmi2Integer n = 0;
            st = v->type == 'r' ? fmi2GetReal(c, &v->vr, 1, &r)
                 : v->type == 'i' ? fmi2GetInteger(c, &v->vr, 1, &n) : fmi2GetBoolean(c, &v->vr, 1, &n);
            if (st > fmi2Warning) return fail("getting an output failed", STATUS[st]);
            if (v->type == 'r') printf(",%.17g", r); else printf(",%d", n);
        }
        printf("\n");
        if (k == n_steps) break;
        st = fmi2DoStep(c, t, step, fmi2True);
        if (st > fmi2Warning) {
            fprintf(stderr, "host: fmi2DoStep(t=%.17g, h=%.17g) returned %s\n", t, step, STATUS[st]);
            return 1;
        }
    }
    fflush(stdout);
    st = fmi2Terminate(c);
    if (st > fmi2Warning) return fail("fmi2Terminate failed", STATUS[st]);
    fmi2FreeInstance(c);
    free(sets);
    free(outs);
    return 0; /* the library stays loaded: unloading an embedded interpreter is not safe */
}
