/*
 * FMI 2.0 co-simulation loader for the SSMR pythonfmu FMUs on Linux (binaries/linux64/<id>.so).
 *
 * pythonfmu 0.7's export library (renamed by the build to binaries/linux64/<id>_pythonfmu.so) calls the CPython
 * C API but is not linked to libpython (`ldd` shows none): in a process without Python its dlopen fails with
 * "undefined symbol: _Py_NoneStruct" (PythonFMU issue 202), unless the host is started with LD_PRELOAD=libpython.
 * And an embedded interpreter started from a non-Python executable finds "python3" on PATH and takes that
 * Python's prefix for its standard library (measured: /usr, the system Python, "No module named 'math'"), unless
 * PYTHONHOME is set. This library does both itself, at the first fmi2Instantiate:
 *
 *   1. If CPython is already in the process's global symbol scope (a Python host: fmpy, libcosimpy), or a library
 *      with libpython's soname is already loaded, that Python is used and no other is loaded.
 *   2. Otherwise the file named by the environment variable SSMR_COSIM_LIBPYTHON if set (an error if it does not
 *      load: no fallback), else the libpython recorded at build time, is dlopen'ed with RTLD_GLOBAL.
 *   3. If that Python is not initialized yet, PYTHONHOME is not set and the Python in use is the recorded file, the
 *      recorded home (the building interpreter's sys.base_prefix) is given to it with Py_SetPythonHome (the
 *      process environment is left alone; without Py_SetPythonHome, a later Python, PYTHONHOME is set instead).
 *   4. <id>_pythonfmu.so beside this file is dlopen'ed (RTLD_NOW | RTLD_LOCAL), its fmi2* functions resolved once;
 *      every fmi2* function here forwards to it. Neither library is ever dlclose'd.
 *
 * If a step fails, fmi2Instantiate logs what it looked for through the host's logger (stderr if there is none)
 * and returns NULL. fmi2GetTypesPlatform and fmi2GetVersion answer without loading anything; the others return
 * fmi2Error (fmi2FreeInstance: nothing) before a successful fmi2Instantiate.
 *
 * What it also guards the host against (pythonfmu 0.7.0's library; PythonFMU issues #228 and #229):
 *
 *   5. The host's exit. pythonfmu keeps its interpreter state in a static std::shared_ptr that two things
 *      destroy at exit: its C++ static destructor (registered with __cxa_atexit when the library is loaded, run
 *      by exit()'s handlers) and then its __attribute__((destructor)) finalizePythonInterpreter (run by
 *      _dl_fini), which assigns to the pointer already destroyed: a write into the freed 128-byte block of the
 *      shared state (valgrind: "Invalid read ... in finalizePythonInterpreter ... inside a block of size 128
 *      free'd ... by __run_exit_handlers"), which glibc reports now and then as "corrupted double-linked list"
 *      (abort, exit -6), in every host. Right after loading pythonfmu's library this loader registers an exit
 *      handler of its own (atexit: run before the handlers registered earlier, and at dlclose of this loader)
 *      that calls that exported finalizePythonInterpreter once: the state is released while the pointer is
 *      alive, and the two later destructions find it empty.
 *   6. The interpreter's end in a host that is not Python. pythonfmu starts an interpreter it finds
 *      uninitialized on a thread of its own and finalizes it (Py_Finalize) from that same exit-time destructor,
 *      after other libraries' destructors may have run. This loader starts it itself instead (Py_InitializeEx(0):
 *      no signal handlers taken from the host; the GIL then released with PyEval_SaveThread), so pythonfmu finds
 *      it initialized and never finalizes it; at exit the loader's handler flushes sys.stdout and sys.stderr and
 *      leaves the interpreter to the end of the process (nothing is finalized from a destructor).
 *   7. Calls after fmi2Fatal. pythonfmu returns fmi2Fatal after a Python exception, having already released the
 *      instance's Python objects (without forgetting them): any later call on that instance, fmi2FreeInstance
 *      included, releases or uses them again (a crash at a later garbage collection). Each instance is wrapped:
 *      after an fmi2Fatal every call on it returns fmi2Fatal without reaching pythonfmu, and fmi2FreeInstance
 *      frees only the wrapper (the instance is leaked, as FMI 2.0 allows no call after fmi2Fatal).
 *
 * Build (components/loader.py does it): cc -std=c11 -O2 -fPIC -shared -fvisibility=hidden -Wl,--no-undefined
 *   -include <config.h> fmi2_loader.c -o <id>.so -ldl -lpthread, where config.h defines SSMR_LIBPYTHON,
 *   SSMR_PYTHON_SONAME and SSMR_PYTHONHOME as C string literals ("" when unknown).
 */
#define _GNU_SOURCE /* dladdr, RTLD_DEFAULT, RTLD_NOLOAD */
#include <dlfcn.h>
#include <limits.h>
#include <pthread.h>
#include <stdarg.h>
#include <stddef.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <wchar.h>

#if !defined(SSMR_LIBPYTHON) || !defined(SSMR_PYTHON_SONAME) || !defined(SSMR_PYTHONHOME)
#error "define SSMR_LIBPYTHON, SSMR_PYTHON_SONAME and SSMR_PYTHONHOME (C string literals)"
#endif

#define SSMR_ENV_LIBPYTHON "SSMR_COSIM_LIBPYTHON"
#define SSMR_EXPORT __attribute__((visibility("default")))

/* FMI 2.0 types: the standard headers if the compiler finds them (the build passes fmpy's), else the subset
 * of fmi2TypesPlatform.h and fmi2FunctionTypes.h used here */
#if defined(__has_include)
#if __has_include("fmi2FunctionTypes.h")
#include "fmi2FunctionTypes.h"
#define SSMR_HAVE_FMI2_HEADERS 1
#endif
#endif

#ifndef SSMR_HAVE_FMI2_HEADERS
typedef void *fmi2Component;
typedef void *fmi2ComponentEnvironment;
typedef void *fmi2FMUstate;
typedef unsigned int fmi2ValueReference;
typedef double fmi2Real;
typedef int fmi2Integer;
typedef int fmi2Boolean;
typedef char fmi2Char;
typedef const fmi2Char *fmi2String;
typedef char fmi2Byte;
typedef enum { fmi2OK, fmi2Warning, fmi2Discard, fmi2Error, fmi2Fatal, fmi2Pending } fmi2Status;
typedef enum { fmi2ModelExchange, fmi2CoSimulation } fmi2Type;
typedef enum { fmi2DoStepStatus, fmi2PendingStatus, fmi2LastSuccessfulTime, fmi2Terminated } fmi2StatusKind;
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

#endif

typedef const fmi2ValueReference *VRs;

/* X(name, parameters, arguments): every fmi2* function that takes a component and returns fmi2Status */
#define SSMR_FORWARDED(X)                                                                                     \
    X(fmi2SetDebugLogging, (fmi2Component c, fmi2Boolean on, size_t n, const fmi2String cat[]), (c, on, n, cat)) \
    X(fmi2SetupExperiment, (fmi2Component c, fmi2Boolean tolDef, fmi2Real tol, fmi2Real start, fmi2Boolean stopDef, \
                            fmi2Real stop), (c, tolDef, tol, start, stopDef, stop))                          \
    X(fmi2EnterInitializationMode, (fmi2Component c), (c))                                                   \
    X(fmi2ExitInitializationMode, (fmi2Component c), (c))                                                    \
    X(fmi2Terminate, (fmi2Component c), (c))                                                                 \
    X(fmi2Reset, (fmi2Component c), (c))                                                                     \
    X(fmi2GetReal, (fmi2Component c, VRs vr, size_t n, fmi2Real v[]), (c, vr, n, v))                         \
    X(fmi2GetInteger, (fmi2Component c, VRs vr, size_t n, fmi2Integer v[]), (c, vr, n, v))                   \
    X(fmi2GetBoolean, (fmi2Component c, VRs vr, size_t n, fmi2Boolean v[]), (c, vr, n, v))                   \
    X(fmi2GetString, (fmi2Component c, VRs vr, size_t n, fmi2String v[]), (c, vr, n, v))                     \
    X(fmi2SetReal, (fmi2Component c, VRs vr, size_t n, const fmi2Real v[]), (c, vr, n, v))                   \
    X(fmi2SetInteger, (fmi2Component c, VRs vr, size_t n, const fmi2Integer v[]), (c, vr, n, v))             \
    X(fmi2SetBoolean, (fmi2Component c, VRs vr, size_t n, const fmi2Boolean v[]), (c, vr, n, v))             \
    X(fmi2SetString, (fmi2Component c, VRs vr, size_t n, const fmi2String v[]), (c, vr, n, v))               \
    X(fmi2GetFMUstate, (fmi2Component c, fmi2FMUstate *s), (c, s))                                           \
    X(fmi2SetFMUstate, (fmi2Component c, fmi2FMUstate s), (c, s))                                            \
    X(fmi2FreeFMUstate, (fmi2Component c, fmi2FMUstate *s), (c, s))                                          \
    X(fmi2SerializedFMUstateSize, (fmi2Component c, fmi2FMUstate s, size_t *size), (c, s, size))            \
    X(fmi2SerializeFMUstate, (fmi2Component c, fmi2FMUstate s, fmi2Byte b[], size_t size), (c, s, b, size))  \
    X(fmi2DeSerializeFMUstate, (fmi2Component c, const fmi2Byte b[], size_t size, fmi2FMUstate *s),          \
      (c, b, size, s))                                                                                        \
    X(fmi2GetDirectionalDerivative, (fmi2Component c, VRs u, size_t nu, VRs z, size_t nz, const fmi2Real du[], \
                                     fmi2Real dz[]), (c, u, nu, z, nz, du, dz))                              \
    X(fmi2SetRealInputDerivatives, (fmi2Component c, VRs vr, size_t n, const fmi2Integer order[],            \
                                    const fmi2Real v[]), (c, vr, n, order, v))                               \
    X(fmi2GetRealOutputDerivatives, (fmi2Component c, VRs vr, size_t n, const fmi2Integer order[],           \
                                     fmi2Real v[]), (c, vr, n, order, v))                                    \
    X(fmi2DoStep, (fmi2Component c, fmi2Real t, fmi2Real h, fmi2Boolean noSetPrior), (c, t, h, noSetPrior))   \
    X(fmi2CancelStep, (fmi2Component c), (c))                                                                \
    X(fmi2GetStatus, (fmi2Component c, const fmi2StatusKind s, fmi2Status *v), (c, s, v))                    \
    X(fmi2GetRealStatus, (fmi2Component c, const fmi2StatusKind s, fmi2Real *v), (c, s, v))                  \
    X(fmi2GetIntegerStatus, (fmi2Component c, const fmi2StatusKind s, fmi2Integer *v), (c, s, v))            \
    X(fmi2GetBooleanStatus, (fmi2Component c, const fmi2StatusKind s, fmi2Boolean *v), (c, s, v))            \
    X(fmi2GetStringStatus, (fmi2Component c, const fmi2StatusKind s, fmi2String *v), (c, s, v))

typedef fmi2Component (*InstantiateFn)(fmi2String, fmi2Type, fmi2String, fmi2String, const fmi2CallbackFunctions *,
                                       fmi2Boolean, fmi2Boolean);
typedef void (*FreeInstanceFn)(fmi2Component);
#define SSMR_POINTER(name, params, args) static fmi2Status(*p_##name) params;
SSMR_FORWARDED(SSMR_POINTER)
static InstantiateFn p_fmi2Instantiate;
static FreeInstanceFn p_fmi2FreeInstance;

static pthread_mutex_t load_mutex = PTHREAD_MUTEX_INITIALIZER;
static int loaded; /* set once, under load_mutex, after every p_* is resolved */
static void (*p_finalizePythonInterpreter)(void); /* pythonfmu's exported release of its state (step 5) */
static int owns_python; /* this loader started the interpreter (step 6) */

/* Python C API functions called here (the first three callable before Py_Initialize) */
typedef int (*IsInitializedFn)(void);
typedef wchar_t *(*DecodeLocaleFn)(const char *, size_t *);
typedef void (*SetPythonHomeFn)(const wchar_t *);
typedef void (*InitializeExFn)(int);
typedef void *(*SaveThreadFn)(void);
typedef int (*GILStateEnsureFn)(void);
typedef void (*GILStateReleaseFn)(int);
typedef int (*RunSimpleStringFn)(const char *);

/* the instance handed to the host: pythonfmu's, and whether it returned fmi2Fatal (step 7) */
typedef struct {
    fmi2Component inner;
    volatile int fatal;
} Instance;

static int report(char *msg, size_t size, const char *format, ...) {
    va_list args;
    va_start(args, format);
    vsnprintf(msg, size, format, args);
    va_end(args);
    return -1;
}

/* this library's own file, from the address of a hidden function (an exported one could be interposed) */
static int own_path(char *out, size_t size) {
    Dl_info info;
    if (!dladdr((void *)&own_path, &info) || !info.dli_fname || strlen(info.dli_fname) >= size) return 0;
    strcpy(out, info.dli_fname);
    return 1;
}

/* 1 if the file that defines `symbol` is `path` (same file after resolving links) */
static int defined_in(void *symbol, const char *path) {
    Dl_info info;
    char a[PATH_MAX], b[PATH_MAX];
    if (!path[0] || !dladdr(symbol, &info) || !info.dli_fname) return 0;
    return realpath(info.dli_fname, a) && realpath(path, b) && !strcmp(a, b);
}

/* step 6: start the interpreter found uninitialized, here, for good (never finalized), the GIL released */
static int start_python(void *is_initialized, char *msg, size_t size) {
    InitializeExFn initialize = (InitializeExFn)dlsym(RTLD_DEFAULT, "Py_InitializeEx");
    SaveThreadFn save_thread = (SaveThreadFn)dlsym(RTLD_DEFAULT, "PyEval_SaveThread");
    if (!initialize || !save_thread)
        return report(msg, size, "the libpython in the process has no Py_InitializeEx or PyEval_SaveThread");
    initialize(0); /* 0: the host keeps its own signal handlers */
    if (!((IsInitializedFn)is_initialized)()) return report(msg, size, "Py_InitializeEx did not start Python");
    save_thread();
    owns_python = 1;
    return 0;
}

/* step 5 (and 6 at exit): release pythonfmu's state before its two destructors run; flush the interpreter's
 * standard streams if this loader started it (it is never finalized) */
static void at_exit(void) {
    if (p_finalizePythonInterpreter) {
        void (*release)(void) = p_finalizePythonInterpreter;
        p_finalizePythonInterpreter = NULL;
        release();
    }
    if (owns_python) {
        GILStateEnsureFn ensure = (GILStateEnsureFn)dlsym(RTLD_DEFAULT, "PyGILState_Ensure");
        GILStateReleaseFn release = (GILStateReleaseFn)dlsym(RTLD_DEFAULT, "PyGILState_Release");
        RunSimpleStringFn run = (RunSimpleStringFn)dlsym(RTLD_DEFAULT, "PyRun_SimpleString");
        if (ensure && release && run) {
            const int state = ensure();
            run("import sys\nfor _s in (sys.stdout, sys.stderr):\n    try:\n        _s.flush()\n"
                "    except Exception:\n        pass\n");
            release(state);
        }
    }
}

/* steps 1-3: a CPython in the global scope, with its home set if this loader started it */
static int find_python(char *msg, size_t size) {
    void *is_initialized = dlsym(RTLD_DEFAULT, "Py_IsInitialized");
    if (!is_initialized && SSMR_PYTHON_SONAME[0]) {
        void *lib = dlopen(SSMR_PYTHON_SONAME, RTLD_NOW | RTLD_GLOBAL | RTLD_NOLOAD);
        if (lib) is_initialized = dlsym(lib, "Py_IsInitialized");
    }
    if (is_initialized) { /* a Python is already in the process: use it, load none */
        if (((IsInitializedFn)is_initialized)()) return 0;
    } else {
        const char *override = getenv(SSMR_ENV_LIBPYTHON);
        const int overridden = override && override[0];
        const char *path = overridden ? override : SSMR_LIBPYTHON;
        if (!path[0])
            return report(msg, size, "no libpython to load: the building Python had no shared libpython and %s is "
                          "not set (set it to the full path of a libpython3.11.so)", SSMR_ENV_LIBPYTHON);
        void *lib = dlopen(path, RTLD_NOW | RTLD_GLOBAL);
        if (!lib)
            return report(msg, size, "cannot load libpython %s (%s): %s; set %s to the full path of a CPython 3.11 "
                          "libpython3.11.so", path, overridden ? "from " SSMR_ENV_LIBPYTHON : "recorded at build "
                          "time, " SSMR_ENV_LIBPYTHON " not set", dlerror(), SSMR_ENV_LIBPYTHON);
        is_initialized = dlsym(lib, "Py_IsInitialized");
        if (!is_initialized)
            return report(msg, size, "%s (%s) is not a libpython: it has no Py_IsInitialized", path,
                          overridden ? "from " SSMR_ENV_LIBPYTHON : "recorded at build time");
        if (((IsInitializedFn)is_initialized)()) return 0;
    }
    const char *home = getenv("PYTHONHOME");
    if (!(home && home[0]) && SSMR_PYTHONHOME[0] && defined_in(is_initialized, SSMR_LIBPYTHON)) {
        SetPythonHomeFn set_home = (SetPythonHomeFn)dlsym(RTLD_DEFAULT, "Py_SetPythonHome");
        DecodeLocaleFn decode = (DecodeLocaleFn)dlsym(RTLD_DEFAULT, "Py_DecodeLocale");
        wchar_t *wide = set_home && decode ? decode(SSMR_PYTHONHOME, NULL) : NULL;
        if (wide) {
            set_home(wide); /* kept for the life of the process, as Py_SetPythonHome requires */
        } else if (setenv("PYTHONHOME", SSMR_PYTHONHOME, 0) != 0) {
            return report(msg, size, "cannot set the Python home %s", SSMR_PYTHONHOME);
        }
    }
    return start_python(is_initialized, msg, size);
}

/* step 4: the pythonfmu library beside this one, and its functions */
static int load_pythonfmu(char *msg, size_t size) {
    char path[PATH_MAX];
    if (!own_path(path, sizeof path)) return report(msg, size, "cannot find the loader's own file (dladdr)");
    const size_t n = strlen(path);
    if (n < 3 || strcmp(path + n - 3, ".so") != 0 || n - 3 + strlen("_pythonfmu.so") >= sizeof path)
        return report(msg, size, "the loader's file %s does not end in .so", path);
    strcpy(path + n - 3, "_pythonfmu.so");
    void *lib = dlopen(path, RTLD_NOW | RTLD_LOCAL);
    if (!lib) return report(msg, size, "cannot load the pythonfmu library %s: %s", path, dlerror());
#define SSMR_RESOLVE(name, params, args)                                                         \
    p_##name = (__typeof__(p_##name))dlsym(lib, #name);                                          \
    if (!p_##name) return report(msg, size, "%s has no function %s", path, #name);
    SSMR_FORWARDED(SSMR_RESOLVE)
    SSMR_RESOLVE(fmi2Instantiate, , )
    SSMR_RESOLVE(fmi2FreeInstance, , )
    /* step 5: registered after pythonfmu's static destructors (registered as it loaded), so run before them */
    p_finalizePythonInterpreter = (__typeof__(p_finalizePythonInterpreter))dlsym(lib, "finalizePythonInterpreter");
    if (atexit(at_exit) != 0) return report(msg, size, "cannot register the loader's exit handler");
    return 0;
}

static int load(char *msg, size_t size) {
    pthread_mutex_lock(&load_mutex);
    int status = 0;
    if (!loaded) {
        status = find_python(msg, size);
        if (status == 0) status = load_pythonfmu(msg, size);
        if (status == 0) loaded = 1;
    }
    pthread_mutex_unlock(&load_mutex);
    return status;
}

SSMR_EXPORT const char *fmi2GetTypesPlatform(void) { return "default"; }

SSMR_EXPORT const char *fmi2GetVersion(void) { return "2.0"; }

SSMR_EXPORT fmi2Component fmi2Instantiate(fmi2String instanceName, fmi2Type fmuType, fmi2String fmuGUID,
                                          fmi2String fmuResourceLocation, const fmi2CallbackFunctions *functions,
                                          fmi2Boolean visible, fmi2Boolean loggingOn) {
    char msg[2 * PATH_MAX + 512];
    if (load(msg, sizeof msg) != 0) {
        if (functions && functions->logger) {
            functions->logger(functions->componentEnvironment, instanceName, fmi2Error, "logStatusError",
                              "%s", msg);
        } else {
            fprintf(stderr, "[%s] fmi2Instantiate: %s\n", instanceName ? instanceName : "?", msg);
        }
        return NULL;
    }
    Instance *instance = calloc(1, sizeof *instance);
    if (!instance) return NULL;
    instance->inner =
        p_fmi2Instantiate(instanceName, fmuType, fmuGUID, fmuResourceLocation, functions, visible, loggingOn);
    if (!instance->inner) {
        free(instance);
        return NULL;
    }
    return instance;
}

SSMR_EXPORT void fmi2FreeInstance(fmi2Component c) {
    Instance *instance = c;
    if (!instance) return;
    if (!instance->fatal && p_fmi2FreeInstance) p_fmi2FreeInstance(instance->inner);
    free(instance);
}

/* every other function: pythonfmu's on the wrapped instance, unless it returned fmi2Fatal before (step 7) */
#define SSMR_FORWARD(name, params, args)                                    \
    SSMR_EXPORT fmi2Status name params {                                    \
        Instance *instance = c;                                             \
        if (!p_##name || !instance) return fmi2Error;                       \
        if (instance->fatal) return fmi2Fatal;                              \
        c = instance->inner;                                                \
        const fmi2Status status = p_##name args;                            \
        if (status == fmi2Fatal) instance->fatal = 1;                       \
        return status;                                                      \
    }
SSMR_FORWARDED(SSMR_FORWARD)

#ifdef SSMR_HAVE_FMI2_HEADERS
/* the functions above have the types the FMI 2.0 standard gives them */
#define SSMR_CHECK(name, params, args) \
    _Static_assert(__builtin_types_compatible_p(__typeof__(name), name##TYPE), #name " differs from FMI 2.0");
SSMR_FORWARDED(SSMR_CHECK)
SSMR_CHECK(fmi2Instantiate, , )
SSMR_CHECK(fmi2FreeInstance, , )
SSMR_CHECK(fmi2GetTypesPlatform, , )
SSMR_CHECK(fmi2GetVersion, , )
#endif
