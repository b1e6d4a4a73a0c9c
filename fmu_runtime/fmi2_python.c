/*
 * nnhfc's FMI 2.0 co-simulation binary for pythonfmu slaves.
 *
 * It replaces pythonfmu 0.7's binary (src/pythonfmu/fmi2.cpp and
 * PySlaveInstance.cpp, MIT licensed, which this file follows call for call)
 * and keeps pythonfmu's Python side: the same resources/ layout, the same
 * Fmi2Slave methods. It differs where that binary stands in the way of a C
 * host:
 *
 * 1. Status mapping instead of "every exception is fmi2Fatal".
 *    - A callback that returns an int in 0..4 (pythonfmu.enums.Fmi2Status)
 *      gives that status; None gives fmi2OK; do_step's True/False give
 *      fmi2OK/fmi2Discard, as before.
 *    - An exception whose class has an int attribute ``fmi2_status`` gives
 *      that status; any other exception gives fmi2Error (never fmi2Fatal).
 *      The message, "ExceptionType: text", is logged with that status.
 *    - The binary sets ``nnhfc_statuses = True`` on each slave instance, so a
 *      slave can tell that fmi2Error reaches the host (pythonfmu's binary
 *      reads do_step's result as a bool: any int but 0 there is fmi2OK).
 *    - The Python instance is kept: after fmi2Discard the host may restore a
 *      state and go on; after fmi2Error it may reset or free the instance.
 *      fmi2Fatal is left for what the binary itself cannot do (start Python,
 *      load the slave).
 * 2. No finalization of the interpreter. pythonfmu's binary starts Python on
 *    a thread of its own and calls Py_Finalize when the library is unloaded;
 *    with numpy imported, the process then aborts at exit ("free():
 *    corrupted unsorted chunks"): numpy's extension modules and their bundled
 *    libraries cannot be finalized and re-used like that. This binary starts
 *    an interpreter only if the process has none (Py_InitializeEx(0): no
 *    signal handlers in the host), releases the GIL and never finalizes it:
 *    an embedded Python with C extensions lives until the process ends.
 * 3. Errors, warnings and discards are logged even with logging off (the
 *    Reference FMUs do the same); fmi2OK messages only when logging is on
 *    and their category is enabled.
 * 4. Real inputs and outputs without a Python call per value. A slave may
 *    offer ``_nnhfc_fast_reals()`` (fmu_runtime.slave.ArraySlave does):
 *    it returns ``(flags, entries, keep)``, where ``flags`` is the address
 *    of three int64 words [outputs valid, changed-input mask, non-finite-input
 *    mask], each entry is
 *    ``(vr, address of a double, kind, bit)`` (kind 1: an input, 2: an
 *    output) and ``keep`` holds the arrays behind those addresses. Then
 *    fmi2SetReal of inputs writes the doubles and, for a changed value,
 *    clears "outputs valid" and ORs in the input's bit (and, for a NaN or an
 *    infinity, ORs it into the third word, which the slave checks and
 *    clears before it steps); fmi2GetReal copies
 *    the doubles, after one call of ``_nnhfc_refresh()`` if an output is
 *    read while the outputs are not valid. Neither needs the GIL otherwise.
 *    Any other value reference takes the slave's get_real/set_real.
 * 5. Native kernels. A slave may offer ``_nnhfc_native()``: ``(step,
 *    outputs, ptrs, keep)``, the addresses of two C functions
 *    ``long long f(double t, double h, double **ptrs)`` (numba cfuncs of the
 *    slave's kernels) and of their pointer array. While the fourth flag word
 *    is set and no input is non-finite, fmi2DoStep calls ``step`` and stale
 *    outputs are computed by ``outputs``, without the GIL; a result other
 *    than 0 falls back to the Python call, which then names the problem. A
 *    native step ORs STATE_BIT into the changed-input mask, so the slave
 *    drops what it derived from the state when it next runs Python. The
 *    table is read again after initialization, a state restore and a reset.
 *
 * 6. No preloading. The binary is built against Python's stable ABI (3.10
 *    and newer) and not linked against libpython: it uses the Python of a
 *    Python host, and finds and loads one itself in a C host ("finding
 *    Python" below), so no host needs LD_PRELOAD or PYTHONPATH.
 *
 * Built by ``nnhfc build`` (nnhfc/native.py).
 */

#define _GNU_SOURCE                     /* RTLD_DEFAULT */
#define Py_LIMITED_API 0x030A0000
#define PY_SSIZE_T_CLEAN
#include <Python.h>

#include <dlfcn.h>
#include <math.h>
#include <pthread.h>
#include <stdarg.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <sys/stat.h>
#include <time.h>

#include "fmi2Functions.h"

/* ------------------------------------------------------ the Python C API
 *
 * The binary is not linked against libpython, and it does not leave the
 * Python symbols it uses for the host's dynamic linker to resolve (that
 * needed LD_PRELOAD in a C host): every function and object of the C API it
 * uses is looked up with dlsym in the Python it found (findPython below) and
 * called through the pointers here. The names stay those of the C API: each
 * one is a macro for its pointer, and the header's inline helpers that would
 * reach a symbol (Py_DECREF's _Py_Dealloc, the type checks' PyType_GetFlags
 * and type objects) are replaced by their stable-ABI equivalents. nnhfc
 * build checks that the compiled binary has no undefined Py symbol left.
 */

#define PY_FUNCTIONS(X)                                                                     \
    X(int, Py_IsInitialized, (void))                                                        \
    X(void, Py_InitializeEx, (int))                                                         \
    X(PyThreadState *, PyEval_SaveThread, (void))                                           \
    X(PyGILState_STATE, PyGILState_Ensure, (void))                                          \
    X(void, PyGILState_Release, (PyGILState_STATE))                                         \
    X(void, Py_IncRef, (PyObject *))                                                        \
    X(void, Py_DecRef, (PyObject *))                                                        \
    X(unsigned long, PyType_GetFlags, (PyTypeObject *))                                     \
    X(int, PyType_IsSubtype, (PyTypeObject *, PyTypeObject *))                              \
    X(void, PyErr_Clear, (void))                                                            \
    X(PyObject *, PyErr_Occurred, (void))                                                   \
    X(void, PyErr_Fetch, (PyObject **, PyObject **, PyObject **))                           \
    X(void, PyErr_NormalizeException, (PyObject **, PyObject **, PyObject **))              \
    X(void, PyErr_SetString, (PyObject *, const char *))                                    \
    X(PyObject *, PyImport_ImportModule, (const char *))                                    \
    X(PyObject *, PyObject_CallMethod, (PyObject *, const char *, const char *, ...))       \
    X(PyObject *, PyObject_CallFunctionObjArgs, (PyObject *, ...))                          \
    X(PyObject *, PyObject_Call, (PyObject *, PyObject *, PyObject *))                      \
    X(PyObject *, PyObject_GetAttrString, (PyObject *, const char *))                       \
    X(int, PyObject_SetAttrString, (PyObject *, const char *, PyObject *))                  \
    X(int, PyObject_HasAttrString, (PyObject *, const char *))                              \
    X(PyObject *, PyObject_Str, (PyObject *))                                               \
    X(int, PyObject_IsTrue, (PyObject *))                                                   \
    X(PyObject *, Py_BuildValue, (const char *, ...))                                       \
    X(PyObject *, PyTuple_New, (Py_ssize_t))                                                \
    X(Py_ssize_t, PyTuple_Size, (PyObject *))                                               \
    X(PyObject *, PyTuple_GetItem, (PyObject *, Py_ssize_t))                                \
    X(PyObject *, PyList_New, (Py_ssize_t))                                                 \
    X(Py_ssize_t, PyList_Size, (PyObject *))                                                \
    X(PyObject *, PyList_GetItem, (PyObject *, Py_ssize_t))                                 \
    X(int, PyList_SetItem, (PyObject *, Py_ssize_t, PyObject *))                            \
    X(int, PyList_Insert, (PyObject *, Py_ssize_t, PyObject *))                             \
    X(int, PyList_Append, (PyObject *, PyObject *))                                         \
    X(int, PyList_SetSlice, (PyObject *, Py_ssize_t, Py_ssize_t, PyObject *))               \
    X(int, PySequence_Check, (PyObject *))                                                  \
    X(Py_ssize_t, PySequence_Size, (PyObject *))                                            \
    X(PyObject *, PySequence_GetItem, (PyObject *, Py_ssize_t))                             \
    X(int, PySequence_Contains, (PyObject *, PyObject *))                                   \
    X(PyObject *, PyLong_FromLong, (long))                                                  \
    X(PyObject *, PyLong_FromUnsignedLong, (unsigned long))                                 \
    X(long, PyLong_AsLong, (PyObject *))                                                    \
    X(long long, PyLong_AsLongLong, (PyObject *))                                           \
    X(unsigned long, PyLong_AsUnsignedLong, (PyObject *))                                   \
    X(void *, PyLong_AsVoidPtr, (PyObject *))                                               \
    X(PyObject *, PyFloat_FromDouble, (double))                                             \
    X(double, PyFloat_AsDouble, (PyObject *))                                               \
    X(PyObject *, PyBool_FromLong, (long))                                                  \
    X(PyObject *, PyUnicode_FromString, (const char *))                                     \
    X(const char *, PyUnicode_AsUTF8AndSize, (PyObject *, Py_ssize_t *))                    \
    X(PyObject *, PyUnicode_AsUTF8String, (PyObject *))                                     \
    X(PyObject *, PyBytes_FromStringAndSize, (const char *, Py_ssize_t))                    \
    X(Py_ssize_t, PyBytes_Size, (PyObject *))                                               \
    X(char *, PyBytes_AsString, (PyObject *))                                               \
    X(PyObject *, PySys_GetObject, (const char *))

#define PY_OBJECTS(X)                                                                       \
    X(PyObject, _Py_NoneStruct)                                                             \
    X(PyObject, _Py_TrueStruct)                                                             \
    X(PyObject, _Py_FalseStruct)                                                            \
    X(PyTypeObject, PyBool_Type)                                                            \
    X(PyTypeObject, PyFloat_Type)                                                           \
    X(PyObject *, PyExc_TypeError)

#define DECLARE_FUNCTION(ret, name, args) static ret (*nn_##name) args;
#define DECLARE_OBJECT(type, name) static type *nn_##name;
PY_FUNCTIONS(DECLARE_FUNCTION)
PY_OBJECTS(DECLARE_OBJECT)

/* Look every name up in `handle`; NULL, or the first name that is missing. */
static const char *resolveApi(void *handle)
{
#define RESOLVE_FUNCTION(ret, name, args)                                                   \
    if (!(*(void **)&nn_##name = dlsym(handle, #name))) return #name;
#define RESOLVE_OBJECT(type, name)                                                          \
    if (!(nn_##name = (type *)dlsym(handle, #name))) return #name;
    PY_FUNCTIONS(RESOLVE_FUNCTION)
    PY_OBJECTS(RESOLVE_OBJECT)
    return NULL;
}

#undef Py_None
#undef Py_True
#undef Py_False
#undef Py_INCREF
#undef Py_DECREF
#undef Py_XDECREF
#undef Py_CLEAR
#undef PyTuple_Check
#undef PyList_Check
#undef PyLong_Check
#undef PyBytes_Check
#undef PyFloat_Check
#undef PyBool_Check
#define Py_None (nn__Py_NoneStruct)
#define Py_True (nn__Py_TrueStruct)
#define Py_False (nn__Py_FalseStruct)
#define Py_INCREF(o) nn_Py_IncRef((PyObject *)(o))
#define Py_DECREF(o) nn_Py_DecRef((PyObject *)(o))
#define Py_XDECREF(o) nn_Py_DecRef((PyObject *)(o))     /* Py_DecRef takes NULL */
#define Py_CLEAR(o) do { PyObject *tmp_ = (PyObject *)(o); (o) = NULL; nn_Py_DecRef(tmp_); } while (0)
#define HAS_FLAG_(o, f) ((nn_PyType_GetFlags(Py_TYPE(o)) & (f)) != 0)
#define PyTuple_Check(o) HAS_FLAG_(o, Py_TPFLAGS_TUPLE_SUBCLASS)
#define PyList_Check(o) HAS_FLAG_(o, Py_TPFLAGS_LIST_SUBCLASS)
#define PyLong_Check(o) HAS_FLAG_(o, Py_TPFLAGS_LONG_SUBCLASS)
#define PyBytes_Check(o) HAS_FLAG_(o, Py_TPFLAGS_BYTES_SUBCLASS)
#define PyFloat_Check(o) (Py_TYPE(o) == nn_PyFloat_Type || nn_PyType_IsSubtype(Py_TYPE(o), nn_PyFloat_Type))
#define PyBool_Check(o) (Py_TYPE(o) == nn_PyBool_Type)
#define PyExc_TypeError (*nn_PyExc_TypeError)

/* the C API's names for the pointers */
#define Py_IsInitialized nn_Py_IsInitialized
#define Py_InitializeEx nn_Py_InitializeEx
#define PyEval_SaveThread nn_PyEval_SaveThread
#define PyGILState_Ensure nn_PyGILState_Ensure
#define PyGILState_Release nn_PyGILState_Release
#define Py_IncRef nn_Py_IncRef
#define Py_DecRef nn_Py_DecRef
#define PyType_GetFlags nn_PyType_GetFlags
#define PyType_IsSubtype nn_PyType_IsSubtype
#define PyErr_Clear nn_PyErr_Clear
#define PyErr_Occurred nn_PyErr_Occurred
#define PyErr_Fetch nn_PyErr_Fetch
#define PyErr_NormalizeException nn_PyErr_NormalizeException
#define PyErr_SetString nn_PyErr_SetString
#define PyImport_ImportModule nn_PyImport_ImportModule
#undef PyObject_CallMethod            /* PY_SSIZE_T_CLEAN's alias: no '#' format is used here */
#define PyObject_CallMethod nn_PyObject_CallMethod
#define PyObject_CallFunctionObjArgs nn_PyObject_CallFunctionObjArgs
#define PyObject_Call nn_PyObject_Call
#define PyObject_GetAttrString nn_PyObject_GetAttrString
#define PyObject_SetAttrString nn_PyObject_SetAttrString
#define PyObject_HasAttrString nn_PyObject_HasAttrString
#define PyObject_Str nn_PyObject_Str
#define PyObject_IsTrue nn_PyObject_IsTrue
#undef Py_BuildValue
#define Py_BuildValue nn_Py_BuildValue
#define PyTuple_New nn_PyTuple_New
#define PyTuple_Size nn_PyTuple_Size
#define PyTuple_GetItem nn_PyTuple_GetItem
#define PyList_New nn_PyList_New
#define PyList_Size nn_PyList_Size
#define PyList_GetItem nn_PyList_GetItem
#define PyList_SetItem nn_PyList_SetItem
#define PyList_Insert nn_PyList_Insert
#define PyList_Append nn_PyList_Append
#define PyList_SetSlice nn_PyList_SetSlice
#define PySequence_Check nn_PySequence_Check
#define PySequence_Size nn_PySequence_Size
#define PySequence_GetItem nn_PySequence_GetItem
#define PySequence_Contains nn_PySequence_Contains
#define PyLong_FromLong nn_PyLong_FromLong
#define PyLong_FromUnsignedLong nn_PyLong_FromUnsignedLong
#define PyLong_AsLong nn_PyLong_AsLong
#define PyLong_AsLongLong nn_PyLong_AsLongLong
#define PyLong_AsUnsignedLong nn_PyLong_AsUnsignedLong
#define PyLong_AsVoidPtr nn_PyLong_AsVoidPtr
#define PyFloat_FromDouble nn_PyFloat_FromDouble
#define PyFloat_AsDouble nn_PyFloat_AsDouble
#define PyBool_FromLong nn_PyBool_FromLong
#define PyUnicode_FromString nn_PyUnicode_FromString
#define PyUnicode_AsUTF8AndSize nn_PyUnicode_AsUTF8AndSize
#define PyUnicode_AsUTF8String nn_PyUnicode_AsUTF8String
#define PyBytes_FromStringAndSize nn_PyBytes_FromStringAndSize
#define PyBytes_Size nn_PyBytes_Size
#define PyBytes_AsString nn_PyBytes_AsString
#define PySys_GetObject nn_PySys_GetObject

#define BOOT_MODULE "nnhfc_fmi2_boot"

/* The FMI 2.0 co-simulation states (section 4.2.4), one bit each */
enum {
    S_INSTANTIATED = 1, S_INIT = 2, S_STEP_COMPLETE = 4, S_STEP_FAILED = 8, S_TERMINATED = 16,
    S_ERROR = 32, S_FATAL = 64,
    S_CONFIG = 128                      /* FMI 3.0's ConfigurationMode (fmi3_python.c) */
};
#define ANY_BUT_FATAL (S_INSTANTIATED | S_INIT | S_STEP_COMPLETE | S_STEP_FAILED | S_TERMINATED | S_ERROR | S_CONFIG)
/* fmi2Get{Real,Integer,Boolean,String} */
#define GET_STATES (S_INIT | S_STEP_COMPLETE | S_STEP_FAILED | S_TERMINATED | S_ERROR)
/* fmi2Set{Real,Integer,Boolean,String}: not after a Discard, until a state is restored */
#define SET_STATES (S_INSTANTIATED | S_INIT | S_STEP_COMPLETE)
/* fmi2Get*Status */
#define STATUS_STATES (S_STEP_COMPLETE | S_STEP_FAILED | S_TERMINATED | S_ERROR)

static const char *stateName(int state)
{
#ifdef NNHFC_FMI3
    /* FMI 3.0's names of the same states (section 4.2 of the FMI 3.0 standard) */
    switch (state) {
    case S_INSTANTIATED: return "Instantiated";
    case S_CONFIG: return "ConfigurationMode";
    case S_INIT: return "InitializationMode";
    case S_STEP_COMPLETE: return "StepMode";
    case S_STEP_FAILED: return "StepMode after fmi3Discard";
    case S_TERMINATED: return "Terminated";
    case S_ERROR: return "Error";
    default: return "Fatal";
    }
#endif
    switch (state) {
    case S_INSTANTIATED: return "Instantiated";
    case S_INIT: return "InitializationMode";
    case S_STEP_COMPLETE: return "StepComplete";
    case S_STEP_FAILED: return "StepFailed (after fmi2Discard)";
    case S_TERMINATED: return "Terminated";
    case S_ERROR: return "Error";
    default: return "Fatal";
    }
}

typedef struct {
    char *instanceName;
    char *resources;
    fmi2CallbackFunctions functions; /* a copy: hosts may pass a struct that does not outlive fmi2Instantiate */
    fmi2Boolean visible;
    fmi2Boolean loggingOn;
    size_t nCategories;
    char **categories;
    int state;           /* the FMI state (S_*) */
    int initialized;     /* fmi2ExitInitializationMode succeeded since instantiation or reset */
    PyObject *cls;       /* the slave class */
    PyObject *inst;      /* the slave instance */
    PyObject *queue;     /* inst.log_queue (list of LogMsg) */
    PyObject *stateBytes;/* cache between SerializedFMUstateSize and SerializeFMUstate */
    PyObject *stateFor;  /* the state stateBytes was made from */
    PyObject *doStep;    /* inst.do_step, bound once */
    /* direct real inputs and outputs (4. above) */
    PyObject *fastKeep;  /* keeps the arrays behind the addresses alive */
    long long *fastFlags;/* [outputs valid, changed-input mask, non-finite-input mask, native usable, over budget] */
    size_t nFast;        /* table size: largest direct value reference + 1 */
    double **fastPtr;    /* per value reference: its double, or NULL */
    unsigned char *fastKind;
    long long *fastBit;
    double **outPtr;     /* every direct output, for the finiteness check */
    size_t nOut;
    /* native kernels (5. above) */
    long long (*nativeStep)(double, double, double **);
    long long (*nativeOutputs)(double, double, double **);
    double **nativePtrs;
    double *budget;      /* [s per native sub-step, s per Python sub-step, max_substep, s per call] */
    PyObject *nativeKeep;
#ifdef NNHFC_FMI3
    fmi3LogMessageCallback logMessage;  /* the FMI 3.0 host's logger (emit calls it) */
    void *instanceEnvironment;
    struct Var3 *vars3;  /* per FMI 3.0 value reference: its type and element value references */
    size_t nVars3;
    unsigned int *scratch;               /* expanded value references of one call */
    size_t nScratch;
#endif
} Component;

#ifdef NNHFC_FMI3
static void freeVars3(Component *c);    /* fmi3_python.c */
#endif

/* in the changed-input mask: the state changed in a native step */
#define STATE_BIT (1LL << 62)

/* ---------------------------------------------------------------- logging */

static int categoryEnabled(const Component *c, const char *category)
{
    if (!c->loggingOn) return 0;
    if (c->nCategories == 0) return 1;
    for (size_t i = 0; i < c->nCategories; i++)
        if (category && strcmp(c->categories[i], category) == 0) return 1;
    return 0;
}

/* The FMI 2 logger takes a printf format: '%' in a message is doubled. */
static void emit(const Component *c, fmi2Status status, const char *category, const char *msg)
{
#ifdef NNHFC_FMI3
    /* FMI 3.0's logger takes the message as it is (same status numbers) */
    if (!c || !c->logMessage) return;
    if (status == fmi2OK && !categoryEnabled(c, category)) return;
    c->logMessage(c->instanceEnvironment, (fmi3Status)status, category ? category : "", msg);
    return;
#endif
    if (!c || !c->functions.logger) return;
    if (status == fmi2OK && !categoryEnabled(c, category)) return;
    size_t n = strlen(msg), extra = 0;
    for (size_t i = 0; i < n; i++) extra += msg[i] == '%';
    char *buf = (char *)malloc(n + extra + 1);
    if (!buf) return;
    char *p = buf;
    for (size_t i = 0; i < n; i++) {
        *p++ = msg[i];
        if (msg[i] == '%') *p++ = '%';
    }
    *p = '\0';
    c->functions.logger(c->functions.componentEnvironment, c->instanceName, status,
                        category ? category : "", buf);
    free(buf);
}

static void emitf(const Component *c, fmi2Status status, const char *category, const char *fmt, ...)
{
    char buf[1024];
    va_list ap;
    va_start(ap, fmt);
    vsnprintf(buf, sizeof buf, fmt, ap);
    va_end(ap);
    emit(c, status, category, buf);
}

/* UTF-8 text of an object (new C string; NULL-safe), GIL held. */
static char *text(PyObject *o)
{
    if (!o) return NULL;
    PyObject *s = PyObject_Str(o);
    if (!s) { PyErr_Clear(); return NULL; }
    Py_ssize_t n;
    const char *u = PyUnicode_AsUTF8AndSize(s, &n);
    char *out = NULL;
    if (u) {
        out = (char *)malloc((size_t)n + 1);
        if (out) memcpy(out, u, (size_t)n + 1);
    } else {
        PyErr_Clear();
    }
    Py_DECREF(s);
    return out;
}

static long intAttr(PyObject *o, const char *name, long fallback)
{
    if (!o || !PyObject_HasAttrString(o, name)) return fallback;
    PyObject *v = PyObject_GetAttrString(o, name);
    long r = fallback;
    if (v && PyLong_Check(v)) {
        r = PyLong_AsLong(v);
        if (PyErr_Occurred()) { PyErr_Clear(); r = fallback; }
    }
    Py_XDECREF(v);
    PyErr_Clear();
    return r;
}

/* Forward the slave's queued LogMsg objects to the host, GIL held. */
static void flushLog(Component *c)
{
    if (!c->queue || !PyList_Check(c->queue)) return;
    Py_ssize_t n = PyList_Size(c->queue);
    for (Py_ssize_t i = 0; i < n; i++) {
        PyObject *m = PyList_GetItem(c->queue, i);   /* borrowed */
        long status = intAttr(m, "status", fmi2OK);
        PyObject *cat = PyObject_GetAttrString(m, "category");
        PyObject *msg = PyObject_GetAttrString(m, "msg");
        PyErr_Clear();
        char *ccat = (cat && cat != Py_None) ? text(cat) : NULL;
        char *cmsg = text(msg);
        if (status < fmi2OK || status > fmi2Pending) status = fmi2Error;
        emit(c, (fmi2Status)status, ccat, cmsg ? cmsg : "");
        free(ccat);
        free(cmsg);
        Py_XDECREF(cat);
        Py_XDECREF(msg);
    }
    if (n > 0 && PyList_SetSlice(c->queue, 0, n, NULL) != 0) PyErr_Clear();
}

/* ------------------------------------------------------- status mapping */

/* Status of a raised exception (fetched and cleared here), logged. */
static fmi2Status exceptionStatus(Component *c, const char *what)
{
    PyObject *type, *value, *tb;
    PyErr_Fetch(&type, &value, &tb);
    PyErr_NormalizeException(&type, &value, &tb);
    long status = intAttr(value ? value : type, "fmi2_status", fmi2Error);
    if (status < fmi2OK || status > fmi2Fatal) status = fmi2Error;
    char *tname = NULL;
    if (type) {
        PyObject *n = PyObject_GetAttrString(type, "__name__");
        PyErr_Clear();
        tname = text(n);
        Py_XDECREF(n);
    }
    char *tmsg = text(value);
    flushLog(c);
    static const char *categories[] = {"logAll", "logStatusWarning", "logStatusDiscard",
                                       "logStatusError", "logStatusFatal"};
    emitf(c, (fmi2Status)status, categories[status], "%s: %s: %s", what,
          tname ? tname : "exception", tmsg ? tmsg : "");
    free(tname);
    free(tmsg);
    Py_XDECREF(type);
    Py_XDECREF(value);
    Py_XDECREF(tb);
    PyErr_Clear();
    return (fmi2Status)status;
}

/* Status of a callback's result (a new reference, consumed), GIL held. */
static fmi2Status resultStatus(Component *c, PyObject *result, const char *what, int isStep)
{
    fmi2Status status = fmi2OK;
    if (!result) {
        status = exceptionStatus(c, what);
    } else {
        if (PyBool_Check(result)) {
            status = (result == Py_True || !isStep) ? fmi2OK : fmi2Discard;
        } else if (PyLong_Check(result)) {
            long v = PyLong_AsLong(result);
            if (PyErr_Occurred()) { PyErr_Clear(); v = fmi2Error; }
            status = (v >= fmi2OK && v <= fmi2Fatal) ? (fmi2Status)v : fmi2Error;
        }
        Py_DECREF(result);
        flushLog(c);
    }
    if (status == fmi2Error && c->state != S_FATAL) c->state = S_ERROR;
    if (status == fmi2Fatal) c->state = S_FATAL;
    return status;
}

static char *dupstr(const char *s);

/* ------------------------------------------------------------- finding Python
 *
 * A Python host (fmpy, libcosim's or OMSimulator's Python API) has an
 * interpreter in the process: its symbols are found with dlsym(RTLD_DEFAULT)
 * and used. A C host (OMSimulator's command line, the FMU Compliance
 * Checker, Dymola, Simulink) has none, and the binary loads a libpython
 * itself, RTLD_GLOBAL (numpy's extension modules need its symbols), from the
 * first of:
 *
 *   1. NNHFC_PYTHON: a Python interpreter, or its libpython*.so. When it is
 *      set it is the only candidate: an explicit choice is never overridden.
 *   2. The interpreter that built the FMU (resources/nnhfc_python.txt), if it
 *      still exists.
 *   3. python3 on PATH.
 *   4. The libpython of the interpreter that built the FMU, if it still
 *      exists: last, since a library alone cannot be asked whether its
 *      Python has numpy (the boot module then adds the build's package
 *      folders where they still exist).
 *
 * An interpreter is asked (one short `python -c`) for its version, its
 * shared libpython and its sys.path; it must be 3.10 or newer, have a
 * shared libpython and numpy. Its sys.path entries are added to the started
 * interpreter's, so a virtual environment's packages are found. If nothing
 * fits, fmi2Instantiate logs one message naming each candidate and why it
 * was refused, and returns NULL.
 */

static pthread_mutex_t pyLock = PTHREAD_MUTEX_INITIALIZER;
static int apiReady = 0;        /* the pointers above are set */
static char *pyPaths = NULL;    /* sys.path entries of the interpreter found (newline-separated) */
static char pyWhich[1024];      /* which Python this is, for the log */

/* append "what: why; " to the buffer of what was searched */
static void searched(char *buf, size_t n, const char *what, const char *why)
{
    size_t len = strlen(buf);
    snprintf(buf + len, n > len ? n - len : 0, "%s%.1200s: %.1200s", len ? "; " : "", what, why);
}

static int isFile(const char *path)
{
    struct stat st;
    return path && *path && stat(path, &st) == 0 && S_ISREG(st.st_mode);
}

/* A libpython: opened, version >= 3.10, every symbol found. 0, or -1 with `why`. */
static int tryLibrary(const char *path, char *why, size_t n)
{
    if (!isFile(path)) { snprintf(why, n, "no such file"); return -1; }
    void *h = dlopen(path, RTLD_NOW | RTLD_GLOBAL);
    if (!h) { snprintf(why, n, "cannot be loaded (%s)", dlerror()); return -1; }
    const char *(*version)(void) = (const char *(*)(void))dlsym(h, "Py_GetVersion");
    int major = 0, minor = 0;
    if (!version || sscanf(version(), "%d.%d", &major, &minor) != 2 || major != 3 || minor < 10) {
        snprintf(why, n, "Python %d.%d, not 3.10 or newer", major, minor);
        return -1;                      /* left loaded: unloading a libpython is not safe */
    }
    const char *missing = resolveApi(h);
    if (missing) { snprintf(why, n, "has no %s", missing); return -1; }
    return 0;
}

/* the shell's single-quoted form of s */
static void shellQuote(char *out, size_t n, const char *s)
{
    size_t k = 0;
    if (k + 1 < n) out[k++] = '\'';
    for (; *s && k + 5 < n; s++) {
        if (*s == '\'') { memcpy(out + k, "'\\''", 4); k += 4; }
        else out[k++] = *s;
    }
    if (k + 1 < n) out[k++] = '\'';
    out[k] = '\0';
}

#define QUERY                                                                            \
    "import sys,os,sysconfig as s,importlib.util as u;g=s.get_config_var;L=g(\"LIBDIR\") or \"\";" \
    "c=[os.path.join(d,x) for x in (g(\"INSTSONAME\") or \"\",g(\"LDLIBRARY\") or \"\") "          \
    "for d in (L,os.path.join(L,g(\"MULTIARCH\") or \"\"))];"                                      \
    "print(\"%d.%d\"%sys.version_info[:2]);"                                                      \
    "print(next((p for p in c if \".so\" in os.path.basename(p) and os.path.isfile(p)),\"\"));"   \
    "print(\"numpy\" if u.find_spec(\"numpy\") else \"\");"                                      \
    "[print(p) for p in sys.path if p]"

/* An interpreter: asked for its version, libpython, numpy and sys.path, then its
 * libpython tried. 0 (pyPaths set), or -1 with `why`. */
static int tryInterpreter(const char *exe, char *why, size_t n)
{
    char quoted[4096], cmd[8192];
    shellQuote(quoted, sizeof quoted, exe);
    snprintf(cmd, sizeof cmd, "%s -c '%s' 2>/dev/null", quoted, QUERY);
    FILE *f = popen(cmd, "r");
    if (!f) { snprintf(why, n, "cannot be run"); return -1; }
    size_t cap = 4096, len = 0;
    char *out = (char *)malloc(cap);
    if (!out) { pclose(f); snprintf(why, n, "out of memory"); return -1; }
    size_t got;
    while ((got = fread(out + len, 1, cap - len - 1, f)) > 0) {
        len += got;
        if (cap - len < 2) {
            char *bigger = (char *)realloc(out, cap * 2);
            if (!bigger) break;
            out = bigger;
            cap *= 2;
        }
    }
    out[len] = '\0';
    int rc = pclose(f);
    char *version = out, *lib = strchr(version, '\n'), *numpy = NULL, *paths = NULL;
    if (lib) { *lib++ = '\0'; numpy = strchr(lib, '\n'); }
    if (numpy) { *numpy++ = '\0'; paths = strchr(numpy, '\n'); }
    if (paths) *paths++ = '\0';
    int major = 0, minor = 0;
    int status = -1;
    if (rc != 0 || !paths || sscanf(version, "%d.%d", &major, &minor) != 2)
        snprintf(why, n, "not found, or not a Python that answers");
    else if (major != 3 || minor < 10)
        snprintf(why, n, "Python %d.%d, not 3.10 or newer", major, minor);
    else if (!*lib)
        snprintf(why, n, "Python %d.%d without a shared libpython", major, minor);
    else if (!*numpy)
        snprintf(why, n, "Python %d.%d without numpy", major, minor);
    else {
        char libWhy[512];
        if (tryLibrary(lib, libWhy, sizeof libWhy) != 0) {
            snprintf(why, n, "its %s %s", lib, libWhy);
        } else {
            free(pyPaths);
            pyPaths = dupstr(paths);
            snprintf(pyWhich, sizeof pyWhich, "%s (%s)", exe, lib);
            status = 0;
        }
    }
    free(out);
    return status;
}

/* "key=value" lines of resources/nnhfc_python.txt: the value of `key`, or "" */
static void hint(const char *resources, const char *key, char *out, size_t n)
{
    char path[4096], line[4096];
    out[0] = '\0';
    snprintf(path, sizeof path, "%s/nnhfc_python.txt", resources);
    FILE *f = fopen(path, "r");
    if (!f) return;
    size_t k = strlen(key);
    while (fgets(line, sizeof line, f)) {
        if (strncmp(line, key, k) == 0 && line[k] == '=') {
            line[strcspn(line, "\r\n")] = '\0';
            snprintf(out, n, "%s", line + k + 1);
            break;
        }
    }
    fclose(f);
}

/* The C API's pointers set, from the process or a libpython found as above.
 * 0, or -1 with the message of what was searched in `msg`. Lock held. */
static int findPython(const char *resources, char *msg, size_t n)
{
    msg[0] = '\0';
    if (dlsym(RTLD_DEFAULT, "Py_IsInitialized")) {
        const char *missing = resolveApi(RTLD_DEFAULT);
        if (!missing) { snprintf(pyWhich, sizeof pyWhich, "the process's own"); return 0; }
        searched(msg, n, "the Python in the process", "it has no ");
        strncat(msg, missing, n - strlen(msg) - 1);
        return -1;
    }
    char why[1024], what[4200];
    const char *env = getenv("NNHFC_PYTHON");
    if (env && *env) {
        int ok = strstr(env, ".so") ? tryLibrary(env, why, sizeof why) : tryInterpreter(env, why, sizeof why);
        if (ok == 0) { if (strstr(env, ".so")) snprintf(pyWhich, sizeof pyWhich, "%s", env); return 0; }
        snprintf(what, sizeof what, "NNHFC_PYTHON=%s", env);
        searched(msg, n, what, why);
        return -1;
    }
    searched(msg, n, "NNHFC_PYTHON", "not set");
    char exe[4096], lib[4096];
    hint(resources, "executable", exe, sizeof exe);
    hint(resources, "libpython", lib, sizeof lib);
    if (*exe) {
        if (isFile(exe) && tryInterpreter(exe, why, sizeof why) == 0) return 0;
        snprintf(what, sizeof what, "the building Python %s", exe);
        searched(msg, n, what, isFile(exe) ? why : "no longer exists");
    }
    if (tryInterpreter("python3", why, sizeof why) == 0) return 0;
    searched(msg, n, "python3 on PATH", why);
    if (*lib) {
        /* last: a library alone cannot be asked whether its Python has numpy */
        if (tryLibrary(lib, why, sizeof why) == 0) { snprintf(pyWhich, sizeof pyWhich, "%s", lib); return 0; }
        snprintf(what, sizeof what, "the building Python's libpython %s", lib);
        searched(msg, n, what, why);
    }
    return -1;
}

/* 1 if the interpreter was started here, 0 if it was running, -1 (msg set) if
 * there is no Python to start. */
static int ensurePython(const char *resources, char *msg, size_t n)
{
    int started = 0;
    pthread_mutex_lock(&pyLock);
    if (!apiReady && findPython(resources, msg, n) == 0) apiReady = 1;
    if (!apiReady) { pthread_mutex_unlock(&pyLock); return -1; }
    if (!Py_IsInitialized()) {
        /* Started here, in a host without Python: never finalized (see above). */
        Py_InitializeEx(0);
        if (!Py_IsInitialized()) {
            snprintf(msg, n, "%s Python did not start", pyWhich);
            pthread_mutex_unlock(&pyLock);
            return -1;
        }
        /* the found interpreter's sys.path (its venv's packages), after the started one's */
        PyObject *path = PySys_GetObject("path");          /* borrowed */
        for (char *p = pyPaths; p && *p && path;) {
            char *end = strchr(p, '\n');
            if (end) *end = '\0';
            PyObject *s = PyUnicode_FromString(p);
            if (s && PySequence_Contains(path, s) == 0) PyList_Append(path, s);
            Py_XDECREF(s);
            PyErr_Clear();
            if (!end) break;
            *end = '\n';
            p = end + 1;
        }
        PyEval_SaveThread();
        started = 1;
    }
    pthread_mutex_unlock(&pyLock);
    return started;
}

/* resources/<BOOT_MODULE>.py finds the slave class: boot.load(resources, started) */
static PyObject *loadClass(Component *c, int started)
{
    PyObject *sys_path = NULL, *dir = NULL, *boot = NULL, *cls = NULL;
    PyObject *sys = PyImport_ImportModule("sys");
    if (!sys) return NULL;
    sys_path = PyObject_GetAttrString(sys, "path");
    Py_DECREF(sys);
    if (!sys_path) return NULL;
    dir = PyUnicode_FromString(c->resources);
    if (!dir) goto done;
    int has = PySequence_Contains(sys_path, dir);
    if (has < 0) goto done;
    if (!has && PyList_Insert(sys_path, 0, dir) != 0) goto done;
    boot = PyImport_ImportModule(BOOT_MODULE);
    if (!boot) goto done;
    cls = PyObject_CallMethod(boot, "load", "(Oi)", dir, started);
done:
    Py_XDECREF(boot);
    Py_XDECREF(dir);
    Py_XDECREF(sys_path);
    return cls;
}

enum { FAST_INPUT = 1, FAST_OUTPUT = 2 };

static void clearFast(Component *c)
{
    Py_CLEAR(c->nativeKeep);
    c->nativeStep = NULL;
    c->nativeOutputs = NULL;
    c->nativePtrs = NULL;
    c->budget = NULL;
    Py_CLEAR(c->fastKeep);
    free(c->fastPtr);
    free(c->fastKind);
    free(c->fastBit);
    free(c->outPtr);
    c->outPtr = NULL;
    c->nOut = 0;
    c->fastPtr = NULL;
    c->fastKind = NULL;
    c->fastBit = NULL;
    c->fastFlags = NULL;
    c->nFast = 0;
}

/* The native kernels from inst._nnhfc_native(), GIL held (none on any mismatch). */
static void setupNative(Component *c)
{
    if (!PyObject_HasAttrString(c->inst, "_nnhfc_native")) return;
    PyObject *r = PyObject_CallMethod(c->inst, "_nnhfc_native", NULL);
    if (!r || !PyTuple_Check(r) || PyTuple_Size(r) != 5) goto bad;
    void *step = PyLong_AsVoidPtr(PyTuple_GetItem(r, 0));
    void *outputs = PyLong_AsVoidPtr(PyTuple_GetItem(r, 1));
    void *ptrs = PyLong_AsVoidPtr(PyTuple_GetItem(r, 2));
    void *budget = PyLong_AsVoidPtr(PyTuple_GetItem(r, 3));
    if (PyErr_Occurred() || !step || !outputs || !ptrs || !budget) goto bad;
    c->budget = (double *)budget;
    *(void **)&c->nativeStep = step;
    *(void **)&c->nativeOutputs = outputs;
    c->nativePtrs = (double **)ptrs;
    c->nativeKeep = r;
    return;
bad:
    Py_XDECREF(r);                                       /* None: no native kernels */
    PyErr_Clear();
}

/* The table of direct reals from inst._nnhfc_fast_reals(), GIL held; on any
 * mismatch the slave keeps the Python path (no table), and no error is left. */
static void setupFast(Component *c)
{
    clearFast(c);
    if (!PyObject_HasAttrString(c->inst, "_nnhfc_fast_reals")) return;
    PyObject *r = PyObject_CallMethod(c->inst, "_nnhfc_fast_reals", NULL);
    PyObject *entries = NULL;
    if (!r || !PyTuple_Check(r) || PyTuple_Size(r) != 3) goto bad;
    entries = PyTuple_GetItem(r, 1);                     /* borrowed */
    if (!PyList_Check(entries)) goto bad;
    Py_ssize_t n = PyList_Size(entries);
    size_t size = 0;
    for (Py_ssize_t i = 0; i < n; i++) {
        PyObject *e = PyList_GetItem(entries, i);
        if (!PyTuple_Check(e) || PyTuple_Size(e) != 4) goto bad;
        unsigned long vr = PyLong_AsUnsignedLong(PyTuple_GetItem(e, 0));
        if (PyErr_Occurred()) goto bad;
        if (vr + 1 > size) size = vr + 1;
    }
    c->fastPtr = (double **)calloc(size ? size : 1, sizeof(double *));
    c->fastKind = (unsigned char *)calloc(size ? size : 1, 1);
    c->fastBit = (long long *)calloc(size ? size : 1, sizeof(long long));
    if (!c->fastPtr || !c->fastKind || !c->fastBit) goto bad;
    for (Py_ssize_t i = 0; i < n; i++) {
        PyObject *e = PyList_GetItem(entries, i);
        unsigned long vr = PyLong_AsUnsignedLong(PyTuple_GetItem(e, 0));
        void *addr = PyLong_AsVoidPtr(PyTuple_GetItem(e, 1));
        long kind = PyLong_AsLong(PyTuple_GetItem(e, 2));
        long long bit = PyLong_AsLongLong(PyTuple_GetItem(e, 3));
        if (PyErr_Occurred() || !addr || (kind != FAST_INPUT && kind != FAST_OUTPUT)) goto bad;
        c->fastPtr[vr] = (double *)addr;
        c->fastKind[vr] = (unsigned char)kind;
        c->fastBit[vr] = bit;
    }
    c->outPtr = (double **)calloc(n ? (size_t)n : 1, sizeof(double *));
    if (!c->outPtr) goto bad;
    for (size_t vr = 0; vr < size; vr++)
        if (c->fastKind[vr] == FAST_OUTPUT) c->outPtr[c->nOut++] = c->fastPtr[vr];
    c->fastFlags = (long long *)PyLong_AsVoidPtr(PyTuple_GetItem(r, 0));
    if (PyErr_Occurred() || !c->fastFlags) goto bad;
    c->nFast = size;
    c->fastKeep = r;                                     /* owns the arrays */
    setupNative(c);
    return;
bad:
    Py_XDECREF(r);
    clearFast(c);
    PyErr_Clear();
}

static int newInstance(Component *c)
{
    clearFast(c);
    Py_CLEAR(c->doStep);
    Py_CLEAR(c->inst);
    Py_CLEAR(c->queue);
    PyObject *args = PyTuple_New(0);
    PyObject *kwargs = Py_BuildValue("{ss,ss,sO}", "instance_name", c->instanceName,
                                     "resources", c->resources,
                                     "visible", c->visible ? Py_True : Py_False);
    if (args && kwargs) c->inst = PyObject_Call(c->cls, args, kwargs);
    Py_XDECREF(args);
    Py_XDECREF(kwargs);
    if (!c->inst) return -1;
    c->queue = PyObject_GetAttrString(c->inst, "log_queue");
    if (!c->queue) PyErr_Clear();
    c->doStep = PyObject_GetAttrString(c->inst, "do_step");
    if (!c->doStep) return -1;
    /* tells the slave that a status it returns reaches the host (1. above) */
    if (PyObject_SetAttrString(c->inst, "nnhfc_statuses", Py_True) < 0) PyErr_Clear();
#ifdef NNHFC_FMI3
    /* and that it speaks FMI 3.0 (the slave writes FMI 3.0's names in its messages) */
    PyObject *three = PyLong_FromLong(3);
    if (!three || PyObject_SetAttrString(c->inst, "nnhfc_fmi", three) < 0) PyErr_Clear();
    Py_XDECREF(three);
#endif
    setupFast(c);
    return 0;
}

static char *dupstr(const char *s)
{
    if (!s) s = "";
    size_t n = strlen(s) + 1;
    char *d = (char *)malloc(n);
    if (d) memcpy(d, s, n);
    return d;
}

/* file:///a%20b/ -> /a b/ ; anything else is taken as a path */
static char *resourcePath(const char *uri)
{
    if (!uri) return NULL;
    const char *s = uri;
    if (strncmp(s, "file://", 7) == 0) {
        s += 7;
        if (strncmp(s, "localhost/", 10) == 0) s += 9;
    } else if (strncmp(s, "file:", 5) == 0) {
        s += 5;
    }
    size_t n = strlen(s);
    char *out = (char *)malloc(n + 1), *p = out;
    if (!out) return NULL;
    for (size_t i = 0; i < n; i++) {
        if (s[i] == '%' && i + 2 < n) {
            char hex[3] = {s[i + 1], s[i + 2], 0};
            char *end;
            long v = strtol(hex, &end, 16);
            if (*end == '\0') { *p++ = (char)v; i += 2; continue; }
        }
        *p++ = s[i];
    }
    *p = '\0';
    while (p > out + 1 && p[-1] == '/') *--p = '\0';
#ifdef _WIN32
    if (out[0] == '/' && out[2] == ':') memmove(out, out + 1, strlen(out));
#endif
    return out;
}

static void freeCategories(Component *c)
{
    for (size_t i = 0; i < c->nCategories; i++) free(c->categories[i]);
    free(c->categories);
    c->categories = NULL;
    c->nCategories = 0;
}

/* --------------------------------------------------------- call plumbing */

#define COMPONENT(name)                                                          \
    Component *c = (Component *)(name);                                          \
    if (!c) return fmi2Error

/* The state machine of FMI 2.0 (section 4.2.4), as the Reference FMUs implement it:
 * a call the current state does not allow is logged and returns fmi2Error, and
 * the instance is then in state Error, from which fmi2SetFMUstate (of a state saved
 * before), fmi2Reset and fmi2FreeInstance lead on; after fmi2Fatal only
 * fmi2FreeInstance. */
static int allowed(Component *c, const char *fn, int states)
{
    if (c->state & states) return 1;
    char list[256] = "";
    for (int bit = S_INSTANTIATED; bit <= S_CONFIG; bit <<= 1)
        if ((states & bit) && bit != S_FATAL) {
            if (*list) strncat(list, ", ", sizeof list - strlen(list) - 1);
            strncat(list, stateName(bit), sizeof list - strlen(list) - 1);
        }
    if (c->state == S_FATAL)
#ifdef NNHFC_FMI3
        emitf(c, fmi2Error, "logStatusError", "%s: not allowed after fmi3Fatal (only fmi3FreeInstance)", fn);
#else
        emitf(c, fmi2Error, "logStatusError", "%s: not allowed after fmi2Fatal (only fmi2FreeInstance)", fn);
#endif
    else
        emitf(c, fmi2Error, "logStatusError", "%s: not allowed in state %s (only in %s)", fn,
              stateName(c->state), *list ? list : "no state: it is not provided");
    if (c->state != S_FATAL) c->state = S_ERROR;
    return 0;
}

#define ALLOW(fn, states)                                                        \
    if (!allowed(c, fn, states)) return c->state == S_FATAL ? fmi2Fatal : fmi2Error

/* The state a restored FMU state puts the instance in: its phase, where the slave
 * records one (fmu_runtime.slave.ArraySlave does), else StepComplete once the
 * instance was initialized. GIL held. */
static int restoredState(Component *c)
{
    if (!PyObject_HasAttrString(c->inst, "initialized"))
        return c->initialized ? S_STEP_COMPLETE : S_INSTANTIATED;
    static const char *names[] = {"error", "terminated", "initialized", "in_initialization"};
    int flag[4] = {0, 0, 0, 0};
    for (int i = 0; i < 4; i++) {
        PyObject *v = PyObject_GetAttrString(c->inst, names[i]);
        flag[i] = v && v != Py_None && PyObject_IsTrue(v) == 1;
        Py_XDECREF(v);
        PyErr_Clear();
    }
    return flag[0] ? S_ERROR : flag[1] ? S_TERMINATED : flag[2] ? S_STEP_COMPLETE
         : flag[3] ? S_INIT : S_INSTANTIATED;
}

static PyObject *vrList(const fmi2ValueReference vr[], size_t nvr)
{
    PyObject *l = PyList_New((Py_ssize_t)nvr);
    if (!l) return NULL;
    for (size_t i = 0; i < nvr; i++) {
        PyObject *v = PyLong_FromUnsignedLong(vr[i]);
        if (!v) { Py_DECREF(l); return NULL; }
        PyList_SetItem(l, (Py_ssize_t)i, v);
    }
    return l;
}

/* ------------------------------------------------------- the calls
 *
 * Each FMI call is implemented once here, on a Component and the name of the
 * function the host called (for its messages); the FMI 2.0 functions at the
 * end of this file and the FMI 3.0 ones of fmi3_python.c (which includes this
 * file) are thin wrappers over them. */

/* The part of instantiation after the host's logger is in c: the interpreter,
 * the slave class and its instance. 0, or -1 with the reason logged. */
static int instantiate(Component *c, const char *fn, const char *resourceLocation)
{
    c->resources = resourcePath(resourceLocation);
    if (!c->resources || !*c->resources) {
        emitf(c, fmi2Error, "logStatusError", "%s: bad resource location %s", fn,
              resourceLocation ? resourceLocation : "(null)");
        return -1;
    }
    char searchedFor[4096];
    int started = ensurePython(c->resources, searchedFor, sizeof searchedFor);
    if (started < 0) {
        emitf(c, fmi2Error, "logStatusError", "%s: no Python to run the FMU: %s. Set "
              "NNHFC_PYTHON to a Python 3.10 or newer with numpy (its executable or libpython)",
              fn, searchedFor);
        return -1;
    }
    PyGILState_STATE g = PyGILState_Ensure();
    c->cls = loadClass(c, started);
    int ok = c->cls && newInstance(c) == 0;
    c->state = S_INSTANTIATED;
    if (!ok) exceptionStatus(c, fn);
    PyGILState_Release(g);
    return ok ? 0 : -1;
}

/* Everything the component holds, and the component. */
static void freeComponent(Component *c)
{
    if (!c) return;
    if (apiReady && Py_IsInitialized() && (c->cls || c->inst)) {
        PyGILState_STATE g = PyGILState_Ensure();
        flushLog(c);
        Py_CLEAR(c->stateBytes);
        Py_CLEAR(c->stateFor);
        clearFast(c);
        Py_CLEAR(c->doStep);
        Py_CLEAR(c->queue);
        Py_CLEAR(c->inst);
        Py_CLEAR(c->cls);
        PyGILState_Release(g);
    }
    freeCategories(c);
#ifdef NNHFC_FMI3
    freeVars3(c);
#endif
    free(c->resources);
    free(c->instanceName);
    free(c);
}

static fmi2Status setDebugLogging(Component *c, const char *fn, int loggingOn, size_t nCategories,
                                  const char *const categories[])
{
    ALLOW(fn, ANY_BUT_FATAL);
    freeCategories(c);
    c->loggingOn = loggingOn;
    if (nCategories > 0 && categories) {
        c->categories = (char **)calloc(nCategories, sizeof(char *));
        if (!c->categories) return fmi2Error;
        for (size_t i = 0; i < nCategories; i++) c->categories[i] = dupstr(categories[i]);
        c->nCategories = nCategories;
    }
    return fmi2OK;
}

/* A method call without arguments, mapped to a status. */
static fmi2Status callMethod(Component *c, const char *fn, const char *method, int states)
{
    ALLOW(fn, states);
    PyGILState_STATE g = PyGILState_Ensure();
    PyObject *result = PyObject_CallMethod(c->inst, method, NULL);
    fmi2Status s = resultStatus(c, result, fn, 0);
    PyGILState_Release(g);
    return s;
}

static fmi2Status setupExperiment(Component *c, const char *fn, int toleranceDefined,
                                  double tolerance, double startTime, int stopTimeDefined,
                                  double stopTime)
{
    ALLOW(fn, S_INSTANTIATED);
    PyGILState_STATE g = PyGILState_Ensure();
    PyObject *stop = stopTimeDefined ? PyFloat_FromDouble(stopTime) : (Py_INCREF(Py_None), Py_None);
    PyObject *tol = toleranceDefined ? PyFloat_FromDouble(tolerance) : (Py_INCREF(Py_None), Py_None);
    PyObject *r = PyObject_CallMethod(c->inst, "setup_experiment", "(dOO)", startTime, stop, tol);
    Py_XDECREF(stop);
    Py_XDECREF(tol);
    fmi2Status s = resultStatus(c, r, fn, 0);
    PyGILState_Release(g);
    return s;
}

static fmi2Status enterInitializationMode(Component *c, const char *fn)
{
    fmi2Status s = callMethod(c, fn, "enter_initialization_mode", S_INSTANTIATED);
    if (s <= fmi2Warning) c->state = S_INIT;
    return s;
}

static fmi2Status exitInitializationMode(Component *c, const char *fn)
{
    if (!(c->state & S_INIT)) {
        ALLOW(fn, S_INIT);
    }
    fmi2Status s = callMethod(c, fn, "exit_initialization_mode", S_INIT);
    if (s <= fmi2Warning) c->state = S_STEP_COMPLETE, c->initialized = 1;
    PyGILState_STATE g = PyGILState_Ensure();
    setupFast(c);                        /* the core (and its arrays) is built now */
    PyGILState_Release(g);
    return s;
}

static fmi2Status terminate(Component *c, const char *fn)
{
    fmi2Status s = callMethod(c, fn, "terminate", S_STEP_COMPLETE | S_STEP_FAILED);
    if (s <= fmi2Warning) c->state = S_TERMINATED;
    return s;
}

static fmi2Status reset(Component *c, const char *fn)
{
    ALLOW(fn, ANY_BUT_FATAL);
    PyGILState_STATE g = PyGILState_Ensure();
    Py_CLEAR(c->stateBytes);
    Py_CLEAR(c->stateFor);
    fmi2Status s = fmi2OK;
    if (newInstance(c) != 0) {
        exceptionStatus(c, fn);
        c->state = S_FATAL;   /* no instance left */
        s = fmi2Fatal;
    } else {
        c->state = S_INSTANTIATED;
        c->initialized = 0;
    }
    PyGILState_Release(g);
    return s;
}

/* ---------------------------------------------------------- get and set */

/* kind: 'r' double, 'i' int (fmi2Integer, fmi3Int32), 'b' fmi2Boolean (int), 'B' bool (fmi3Boolean) */
static fmi2Status getValues(Component *c, const char *fn, const char *method,
                            const fmi2ValueReference vr[], size_t nvr, void *out, char kind)
{
    ALLOW(fn, GET_STATES);
    if (nvr == 0) return fmi2OK;
    if (!vr || !out) {
        emitf(c, fmi2Error, "logStatusError", "%s: NULL value reference or value array", fn);
        return fmi2Error;
    }
    PyGILState_STATE g = PyGILState_Ensure();
    PyObject *vrs = vrList(vr, nvr);
    PyObject *r = vrs ? PyObject_CallMethod(c->inst, method, "(O)", vrs) : NULL;
    Py_XDECREF(vrs);
    fmi2Status s = fmi2OK;
    if (!r) {
        s = resultStatus(c, NULL, fn, 0);
    } else if (!PySequence_Check(r) || PySequence_Size(r) != (Py_ssize_t)nvr) {
        Py_DECREF(r);
        PyErr_Clear();
        emitf(c, fmi2Error, "logStatusError", "%s: %s returned no sequence of %zu values", fn,
              method, nvr);
        c->state = S_ERROR;
        s = fmi2Error;
    } else {
        for (size_t i = 0; i < nvr && s == fmi2OK; i++) {
            PyObject *v = PySequence_GetItem(r, (Py_ssize_t)i);
            if (!v) { s = fmi2Error; break; }
            switch (kind) {
            case 'r': ((double *)out)[i] = PyFloat_AsDouble(v); break;
            case 'i': ((int *)out)[i] = (int)PyLong_AsLong(v); break;
            case 'b': ((int *)out)[i] = PyObject_IsTrue(v) == 1; break;
            case 'B': ((unsigned char *)out)[i] = PyObject_IsTrue(v) == 1; break;
            default: break;
            }
            Py_DECREF(v);
            if (PyErr_Occurred()) s = fmi2Error;
        }
        Py_DECREF(r);
        if (s != fmi2OK) s = resultStatus(c, NULL, fn, 0);
        else flushLog(c);
    }
    PyGILState_Release(g);
    return s;
}

static int allFinite(double *const *p, size_t n)
{
    for (size_t i = 0; i < n; i++)
        if (!isfinite(*p[i])) return 0;
    return 1;
}

/* 1 if every value reference is a direct real (of kind `kind`, or any if 0);
 * *outputs tells whether one of them is an output. */
static int allFast(const Component *c, const fmi2ValueReference vr[], size_t nvr, int kind,
                   int *outputs)
{
    int out = 0;
    for (size_t i = 0; i < nvr; i++) {
        if (vr[i] >= c->nFast || !c->fastPtr[vr[i]]) return 0;
        if (kind && c->fastKind[vr[i]] != kind) return 0;
        out |= c->fastKind[vr[i]] == FAST_OUTPUT;
    }
    if (outputs) *outputs = out;
    return 1;
}

static fmi2Status getReal(Component *c, const char *fn, const fmi2ValueReference vr[], size_t nvr,
                          double value[])
{
    int outputs = 0;
    if (c->nFast && (c->state & GET_STATES) && nvr && vr && value
        && allFast(c, vr, nvr, 0, &outputs)) {
        if (outputs && !c->fastFlags[0] && c->nativeOutputs && c->fastFlags[3]
            && !c->fastFlags[2] && (c->state & (S_STEP_COMPLETE | S_STEP_FAILED))
            && c->nativeOutputs(0.0, 0.0, c->nativePtrs) == 0 && allFinite(c->outPtr, c->nOut))
            c->fastFlags[0] = 1;         /* else Python computes them again and names the problem */
        if (outputs && !c->fastFlags[0]) {
            /* outputs stale: one Python call computes all of them */
            PyGILState_STATE g = PyGILState_Ensure();
            PyObject *r = PyObject_CallMethod(c->inst, "_nnhfc_refresh", NULL);
            fmi2Status s = resultStatus(c, r, fn, 0);
            PyGILState_Release(g);
            if (s > fmi2Warning) return s;
        }
        for (size_t i = 0; i < nvr; i++) value[i] = *c->fastPtr[vr[i]];
        return fmi2OK;
    }
    return getValues(c, fn, "get_real", vr, nvr, value, 'r');
}

/* Strings stay valid until the next call on this instance: kept in inst. */
static fmi2Status getString(Component *c, const char *fn, const fmi2ValueReference vr[], size_t nvr,
                            const char *value[])
{
    ALLOW(fn, GET_STATES);
    if (nvr == 0) return fmi2OK;
    if (!vr || !value) {
        emitf(c, fmi2Error, "logStatusError", "%s: NULL value reference or value array", fn);
        return fmi2Error;
    }
    PyGILState_STATE g = PyGILState_Ensure();
    PyObject *vrs = vrList(vr, nvr);
    PyObject *r = vrs ? PyObject_CallMethod(c->inst, "get_string", "(O)", vrs) : NULL;
    Py_XDECREF(vrs);
    fmi2Status s = fmi2OK;
    PyObject *keep = r ? PyList_New((Py_ssize_t)nvr) : NULL;
    if (!keep) {
        Py_XDECREF(r);
        s = resultStatus(c, NULL, fn, 0);
    } else {
        for (size_t i = 0; i < nvr; i++) {
            PyObject *v = PySequence_GetItem(r, (Py_ssize_t)i);
            PyObject *b = v ? PyUnicode_AsUTF8String(v) : NULL;
            Py_XDECREF(v);
            if (!b) { s = fmi2Error; break; }
            value[i] = PyBytes_AsString(b);
            PyList_SetItem(keep, (Py_ssize_t)i, b);
        }
        Py_DECREF(r);
        if (s == fmi2OK) {
            /* the bytes live on the instance until the next get of strings */
            if (PyObject_SetAttrString(c->inst, "_nnhfc_strings", keep) != 0) s = fmi2Error;
        }
        Py_DECREF(keep);
        if (s != fmi2OK) s = resultStatus(c, NULL, fn, 0);
        else flushLog(c);
    }
    PyGILState_Release(g);
    return s;
}

/* kind as getValues', and 's' for strings */
static fmi2Status setValues(Component *c, const char *fn, const char *method,
                            const fmi2ValueReference vr[], size_t nvr, const void *in, char kind)
{
    ALLOW(fn, SET_STATES);
    if (nvr == 0) return fmi2OK;
    if (!vr || !in) {
        emitf(c, fmi2Error, "logStatusError", "%s: NULL value reference or value array", fn);
        return fmi2Error;
    }
    PyGILState_STATE g = PyGILState_Ensure();
    PyObject *vrs = vrList(vr, nvr);
    PyObject *vals = PyList_New((Py_ssize_t)nvr);
    int ok = vrs && vals;
    for (size_t i = 0; ok && i < nvr; i++) {
        PyObject *v = NULL;
        switch (kind) {
        case 'r': v = PyFloat_FromDouble(((const double *)in)[i]); break;
        case 'i': v = PyLong_FromLong(((const int *)in)[i]); break;
        case 'b': v = PyBool_FromLong(((const int *)in)[i]); break;
        case 'B': v = PyBool_FromLong(((const unsigned char *)in)[i]); break;
        case 's': {
            const char *s = ((const char *const *)in)[i];
            v = PyUnicode_FromString(s ? s : "");
            break;
        }
        default: break;
        }
        if (!v) { ok = 0; break; }
        PyList_SetItem(vals, (Py_ssize_t)i, v);
    }
    PyObject *r = ok ? PyObject_CallMethod(c->inst, method, "(OO)", vrs, vals) : NULL;
    Py_XDECREF(vrs);
    Py_XDECREF(vals);
    fmi2Status s = resultStatus(c, r, fn, 0);
    PyGILState_Release(g);
    return s;
}

static fmi2Status setReal(Component *c, const char *fn, const fmi2ValueReference vr[], size_t nvr,
                          const double value[])
{
    if (c->nFast && (c->state & SET_STATES) && nvr && vr && value
        && allFast(c, vr, nvr, FAST_INPUT, NULL)) {
        long long changed = 0, nonfinite = 0;
        for (size_t i = 0; i < nvr; i++) {
            double *p = c->fastPtr[vr[i]];
            if (*p != value[i] || value[i] != value[i]) {   /* NaN counts as a change */
                *p = value[i];
                changed |= c->fastBit[vr[i]];
            }
            if (!isfinite(value[i])) nonfinite |= c->fastBit[vr[i]];
        }
        if (changed) {
            c->fastFlags[0] = 0;
            c->fastFlags[1] |= changed;
        }
        if (nonfinite) c->fastFlags[2] |= nonfinite;
        return fmi2OK;
    }
    return setValues(c, fn, "set_real", vr, nvr, value, 'r');
}

/* ------------------------------------------------------------ FMU state
 *
 * Every state handed to a host is recorded (GIL held), so that a pointer that is no
 * state of this binary is refused with a message instead of being dereferenced: a
 * garbage or stale pointer, or the state itself where its address is due. fmusim
 * 0.0.39 passes the state itself to fmi3FreeFMUState; that one is recognized and
 * freed. */

/* The record is a Python set of addresses, sys._nnhfc_fmu_states, shared by every
 * copy of this binary in the process (an FMU extracted twice is two copies, and a state
 * of one may go to an instance of the other). */
static PyObject *stateRecord = NULL;

static PyObject *liveStates(void)
{
    if (stateRecord) return stateRecord;
    PyObject *sys = PyImport_ImportModule("sys");
    if (!sys) return NULL;
    PyObject *rec = PyObject_GetAttrString(sys, "_nnhfc_fmu_states");
    if (!rec) {
        PyErr_Clear();
        PyObject *builtins = PyImport_ImportModule("builtins");
        rec = builtins ? PyObject_CallMethod(builtins, "set", NULL) : NULL;
        Py_XDECREF(builtins);
        if (rec && PyObject_SetAttrString(sys, "_nnhfc_fmu_states", rec) != 0) Py_CLEAR(rec);
    }
    Py_DECREF(sys);
    if (!rec) PyErr_Clear();
    stateRecord = rec;                   /* kept for the life of the process */
    return rec;
}

/* "add", "discard" or the test of a state's address in the record: 1/0, or -1 */
static int recordState(const char *what, const void *p)
{
    PyObject *rec = liveStates();
    PyObject *key = rec ? PyLong_FromUnsignedLong((unsigned long)(size_t)p) : NULL;
    int r = -1;
    if (key && !what) {
        r = PySequence_Contains(rec, key);
    } else if (key) {
        PyObject *done = PyObject_CallMethod(rec, what, "(O)", key);
        r = done ? 0 : -1;
        Py_XDECREF(done);
    }
    Py_XDECREF(key);
    if (r < 0) PyErr_Clear();
    return r;
}

static int isLiveState(const void *p) { return p && recordState(NULL, p) == 1; }
static int addLiveState(void *p) { return recordState("add", p); }
static void dropLiveState(const void *p) { recordState("discard", p); }

/* A state argument of a host: 0 if it is a live state, else -1 with the refusal logged. */
static int knownState(Component *c, const char *fn, const void *state)
{
    if (!state) {
        emitf(c, fmi2Error, "logStatusError", "%s: NULL state", fn);
        return -1;
    }
    if (isLiveState(state)) return 0;
    emitf(c, fmi2Error, "logStatusError", "%s: %p is no FMU state of this FMU (freed already, "
          "or never made by it)", fn, state);
    return -1;
}

static fmi2Status getFMUstate(Component *c, const char *fn, void **state)
{
    ALLOW(fn, ANY_BUT_FATAL);
    if (!state) return fmi2Error;
    PyGILState_STATE g = PyGILState_Ensure();
    PyObject *r = PyObject_CallMethod(c->inst, "_get_fmu_state", NULL);
    fmi2Status s;
    if (!r) {
        s = resultStatus(c, NULL, fn, 0);
    } else if (addLiveState(r) != 0) {
        Py_DECREF(r);
        emitf(c, fmi2Error, "logStatusError", "%s: out of memory", fn);
        s = fmi2Error;
    } else {
        if (isLiveState(*state)) {        /* a state passed in again is overwritten */
            dropLiveState(*state);
            Py_DECREF((PyObject *)*state);
        }
        *state = r;
        flushLog(c);
        s = fmi2OK;
    }
    PyGILState_Release(g);
    return s;
}

static fmi2Status setFMUstate(Component *c, const char *fn, void *state)
{
    ALLOW(fn, ANY_BUT_FATAL);
    PyGILState_STATE g = PyGILState_Ensure();
    if (knownState(c, fn, state) != 0) {
        PyGILState_Release(g);
        return fmi2Error;
    }
    PyObject *r = PyObject_CallMethod(c->inst, "_set_fmu_state", "(O)", (PyObject *)state);
    int before = c->state;
    fmi2Status s = resultStatus(c, r, fn, 0);
    /* restored: the state of its phase; refused (nothing applied): as before, but Error */
    c->state = s <= fmi2Warning ? restoredState(c) : (s == fmi2Fatal ? S_FATAL : (before == S_FATAL ? S_FATAL : S_ERROR));
    setupFast(c);                        /* the restored state may live in new arrays */
    PyGILState_Release(g);
    return s;
}

static fmi2Status freeFMUstate(Component *c, const char *fn, void **state)
{
    ALLOW(fn, ANY_BUT_FATAL);
    if (!state) return fmi2OK;
    PyGILState_STATE g = PyGILState_Ensure();
    /* the state itself where its address is due (fmusim 0.0.39): freed all the same */
    int itself = !isLiveState(*state) && isLiveState(state);
    PyObject *p = itself ? (PyObject *)state : (PyObject *)*state;
    if (!itself && !p) {
        PyGILState_Release(g);
        return fmi2OK;
    }
    if (!itself && !isLiveState(p)) {
        knownState(c, fn, p);
        PyGILState_Release(g);
        return fmi2Error;
    }
    if (c->stateFor == p) {
        Py_CLEAR(c->stateBytes);
        Py_CLEAR(c->stateFor);
    }
    dropLiveState(p);
    Py_DECREF(p);
    if (!itself) *state = NULL;
    PyGILState_Release(g);
    return fmi2OK;
}

/* bytes of a state, cached for the size-then-serialize call pair; GIL held */
static PyObject *stateBytes(Component *c, PyObject *state)
{
    if (c->stateFor == state && c->stateBytes) return c->stateBytes;
    PyObject *b = PyObject_CallMethod(c->cls, "_fmu_state_to_bytes", "(O)", state);
    if (!b) return NULL;
    if (!PyBytes_Check(b)) {
        Py_DECREF(b);
        PyErr_SetString(PyExc_TypeError, "_fmu_state_to_bytes did not return bytes");
        return NULL;
    }
    Py_XDECREF(c->stateBytes);
    Py_XDECREF(c->stateFor);
    c->stateBytes = b;
    Py_INCREF(state);
    c->stateFor = state;
    return b;
}

static fmi2Status serializedFMUstateSize(Component *c, const char *fn, void *state, size_t *size)
{
    ALLOW(fn, ANY_BUT_FATAL);
    if (!size) return fmi2Error;
    PyGILState_STATE g = PyGILState_Ensure();
    PyObject *b = knownState(c, fn, state) == 0 ? stateBytes(c, (PyObject *)state) : NULL;
    if (!b && !PyErr_Occurred()) {
        PyGILState_Release(g);
        return fmi2Error;
    }
    fmi2Status s = fmi2OK;
    if (!b) s = resultStatus(c, NULL, fn, 0);
    else *size = (size_t)PyBytes_Size(b);
    PyGILState_Release(g);
    return s;
}

static fmi2Status serializeFMUstate(Component *c, const char *fn, void *state, char bytes[],
                                    size_t size)
{
    ALLOW(fn, ANY_BUT_FATAL);
    if (!bytes) return fmi2Error;
    PyGILState_STATE g = PyGILState_Ensure();
    PyObject *b = knownState(c, fn, state) == 0 ? stateBytes(c, (PyObject *)state) : NULL;
    if (!b && !PyErr_Occurred()) {
        PyGILState_Release(g);
        return fmi2Error;
    }
    fmi2Status s = fmi2OK;
    if (!b) {
        s = resultStatus(c, NULL, fn, 0);
    } else if ((size_t)PyBytes_Size(b) > size) {
        emitf(c, fmi2Error, "logStatusError", "%s: buffer of %zu bytes, the state needs %zd", fn,
              size, PyBytes_Size(b));
        s = fmi2Error;
    } else {
        memcpy(bytes, PyBytes_AsString(b), (size_t)PyBytes_Size(b));
    }
    PyGILState_Release(g);
    return s;
}

static fmi2Status deserializeFMUstate(Component *c, const char *fn, const char serializedState[],
                                      size_t size, void **state)
{
    ALLOW(fn, ANY_BUT_FATAL);
    if (!serializedState || !state) return fmi2Error;
    PyGILState_STATE g = PyGILState_Ensure();
    PyObject *b = PyBytes_FromStringAndSize(serializedState, (Py_ssize_t)size);
    PyObject *r = b ? PyObject_CallMethod(c->cls, "_fmu_state_from_bytes", "(O)", b) : NULL;
    Py_XDECREF(b);
    fmi2Status s;
    if (!r) {
        s = resultStatus(c, NULL, fn, 0);
    } else if (addLiveState(r) != 0) {
        Py_DECREF(r);
        emitf(c, fmi2Error, "logStatusError", "%s: out of memory", fn);
        s = fmi2Error;
    } else {
        if (isLiveState(*state)) {        /* a state passed in again is overwritten */
            dropLiveState(*state);
            Py_DECREF((PyObject *)*state);
        }
        *state = r;
        s = fmi2OK;
    }
    PyGILState_Release(g);
    return s;
}

/* ------------------------------------------------------- co-simulation */

/* The time bound of one step (fmu_runtime.slave.ArraySlave._step_budget): its sub-steps
 * times the measured cost of one native sub-step within the seconds per call. A step
 * over it (or an h that is not a number) takes the Python path, which refuses it with
 * the reason. */
static int withinBudget(const double *b, double h)
{
    if (!(h > 0.0)) return 0;
    double n = ceil(h / b[2] - 1e-9);
    return (n < 1.0 ? 1.0 : n) * b[0] <= b[3];
}

/* _cost_update of the slave, for a native step of h that took `seconds` */
static void measured(double *b, double h, double seconds)
{
    double n = ceil(h / b[2] - 1e-9);
    double per = seconds / (n < 1.0 ? 1.0 : n);
    if (per > 4.0 * b[0]) per = 4.0 * b[0];
    b[0] = 0.9 * b[0] + 0.1 * per;
}

/* One communication step; *native tells whether the native kernels took it (the FMU's
 * time is then t + h). */
static fmi2Status doStep(Component *c, const char *fn, double currentCommunicationPoint,
                         double communicationStepSize, int *native)
{
    *native = 0;
    ALLOW(fn, S_STEP_COMPLETE);
    if (c->nativeStep && c->fastFlags[3] && c->fastFlags[2]) {
        /* an input was set to a non-finite value, or a state was restored: the slave
         * checks the inputs (and clears the mark) so that the step can still be native */
        PyGILState_STATE g = PyGILState_Ensure();
        PyObject *r = PyObject_CallMethod(c->inst, "_nnhfc_inputs_finite", NULL);
        if (!r) PyErr_Clear();
        Py_XDECREF(r);
        PyGILState_Release(g);
    }
    int overBudget = c->nativeStep && c->fastFlags[3] && !c->fastFlags[2]
                     && !withinBudget(c->budget, communicationStepSize);
    if (overBudget) c->fastFlags[4] = 1;    /* the Python path says why, with the native cost */
    if (c->nativeStep && c->fastFlags[3] && !c->fastFlags[2] && !overBudget) {
        struct timespec t0, t1;
        clock_gettime(CLOCK_MONOTONIC, &t0);
        if (c->nativeStep(currentCommunicationPoint, communicationStepSize, c->nativePtrs) == 0) {
            clock_gettime(CLOCK_MONOTONIC, &t1);
            measured(c->budget, communicationStepSize,
                     (double)(t1.tv_sec - t0.tv_sec) + 1e-9 * (double)(t1.tv_nsec - t0.tv_nsec));
            c->fastFlags[0] = 0;
            c->fastFlags[1] |= STATE_BIT;
            *native = 1;
            return fmi2OK;
        }
    }
    PyGILState_STATE g = PyGILState_Ensure();
    PyObject *t = PyFloat_FromDouble(currentCommunicationPoint);
    PyObject *h = PyFloat_FromDouble(communicationStepSize);
    PyObject *r = (t && h) ? PyObject_CallFunctionObjArgs(c->doStep, t, h, NULL) : NULL;
    Py_XDECREF(t);
    Py_XDECREF(h);
    fmi2Status s = resultStatus(c, r, fn, 1);
    PyGILState_Release(g);
    if (s <= fmi2Warning) c->state = S_STEP_COMPLETE;
    else if (s == fmi2Discard) c->state = S_STEP_FAILED;
    return s;
}

/* The slave's time (its attribute ``time``): 0 and *value set, or -1. */
static int slaveTime(Component *c, double *value)
{
    if (!c->inst || !value) return -1;
    PyGILState_STATE g = PyGILState_Ensure();
    PyObject *t = PyObject_GetAttrString(c->inst, "time");
    int ok = -1;
    if (t && PyFloat_Check(t)) { *value = PyFloat_AsDouble(t); ok = 0; }
    Py_XDECREF(t);
    PyErr_Clear();
    PyGILState_Release(g);
    return ok;
}

/* A function the FMU does not provide: logged, and the instance is left as it was. */
static fmi2Status notProvided(Component *c, const char *fn, const char *why)
{
    emitf(c, fmi2Error, "logStatusError", "%s is not provided%s%s", fn, why ? ": " : "",
          why ? why : "");
    return fmi2Error;
}

#ifndef NNHFC_FMI3
/* ------------------------------------------------------- FMI 2.0 functions */

const char *fmi2GetTypesPlatform(void) { return fmi2TypesPlatform; }

const char *fmi2GetVersion(void) { return fmi2Version; }

fmi2Component fmi2Instantiate(fmi2String instanceName, fmi2Type fmuType, fmi2String fmuGUID,
                              fmi2String fmuResourceLocation,
                              const fmi2CallbackFunctions *functions, fmi2Boolean visible,
                              fmi2Boolean loggingOn)
{
    (void)fmuGUID;
    Component *c = (Component *)calloc(1, sizeof(Component));
    if (!c) return NULL;
    c->instanceName = dupstr(instanceName);
    if (functions) c->functions = *functions;
    c->visible = visible;
    c->loggingOn = loggingOn;
    if (fmuType != fmi2CoSimulation) {
        emit(c, fmi2Error, "logStatusError", "fmi2Instantiate: only co-simulation is supported");
        freeComponent(c);
        return NULL;
    }
    if (instantiate(c, "fmi2Instantiate", fmuResourceLocation) != 0) {
        freeComponent(c);
        return NULL;
    }
    return c;
}

void fmi2FreeInstance(fmi2Component comp) { freeComponent((Component *)comp); }

fmi2Status fmi2SetDebugLogging(fmi2Component comp, fmi2Boolean loggingOn, size_t nCategories,
                               const fmi2String categories[])
{
    COMPONENT(comp);
    return setDebugLogging(c, "fmi2SetDebugLogging", loggingOn, nCategories, categories);
}

fmi2Status fmi2SetupExperiment(fmi2Component comp, fmi2Boolean toleranceDefined,
                               fmi2Real tolerance, fmi2Real startTime,
                               fmi2Boolean stopTimeDefined, fmi2Real stopTime)
{
    COMPONENT(comp);
    return setupExperiment(c, "fmi2SetupExperiment", toleranceDefined, tolerance, startTime,
                           stopTimeDefined, stopTime);
}

fmi2Status fmi2EnterInitializationMode(fmi2Component comp)
{
    COMPONENT(comp);
    return enterInitializationMode(c, "fmi2EnterInitializationMode");
}

fmi2Status fmi2ExitInitializationMode(fmi2Component comp)
{
    COMPONENT(comp);
    return exitInitializationMode(c, "fmi2ExitInitializationMode");
}

fmi2Status fmi2Terminate(fmi2Component comp)
{
    COMPONENT(comp);
    return terminate(c, "fmi2Terminate");
}

fmi2Status fmi2Reset(fmi2Component comp)
{
    COMPONENT(comp);
    return reset(c, "fmi2Reset");
}

fmi2Status fmi2GetReal(fmi2Component comp, const fmi2ValueReference vr[], size_t nvr,
                       fmi2Real value[])
{
    COMPONENT(comp);
    return getReal(c, "fmi2GetReal", vr, nvr, value);
}

fmi2Status fmi2GetInteger(fmi2Component comp, const fmi2ValueReference vr[], size_t nvr,
                          fmi2Integer value[])
{
    COMPONENT(comp);
    return getValues(c, "fmi2GetInteger", "get_integer", vr, nvr, value, 'i');
}

fmi2Status fmi2GetBoolean(fmi2Component comp, const fmi2ValueReference vr[], size_t nvr,
                          fmi2Boolean value[])
{
    COMPONENT(comp);
    return getValues(c, "fmi2GetBoolean", "get_boolean", vr, nvr, value, 'b');
}

fmi2Status fmi2GetString(fmi2Component comp, const fmi2ValueReference vr[], size_t nvr,
                         fmi2String value[])
{
    COMPONENT(comp);
    return getString(c, "fmi2GetString", vr, nvr, value);
}

fmi2Status fmi2SetReal(fmi2Component comp, const fmi2ValueReference vr[], size_t nvr,
                       const fmi2Real value[])
{
    COMPONENT(comp);
    return setReal(c, "fmi2SetReal", vr, nvr, value);
}

fmi2Status fmi2SetInteger(fmi2Component comp, const fmi2ValueReference vr[], size_t nvr,
                          const fmi2Integer value[])
{
    COMPONENT(comp);
    return setValues(c, "fmi2SetInteger", "set_integer", vr, nvr, value, 'i');
}

fmi2Status fmi2SetBoolean(fmi2Component comp, const fmi2ValueReference vr[], size_t nvr,
                          const fmi2Boolean value[])
{
    COMPONENT(comp);
    return setValues(c, "fmi2SetBoolean", "set_boolean", vr, nvr, value, 'b');
}

fmi2Status fmi2SetString(fmi2Component comp, const fmi2ValueReference vr[], size_t nvr,
                         const fmi2String value[])
{
    COMPONENT(comp);
    return setValues(c, "fmi2SetString", "set_string", vr, nvr, value, 's');
}

fmi2Status fmi2GetFMUstate(fmi2Component comp, fmi2FMUstate *state)
{
    COMPONENT(comp);
    return getFMUstate(c, "fmi2GetFMUstate", state);
}

fmi2Status fmi2SetFMUstate(fmi2Component comp, fmi2FMUstate state)
{
    COMPONENT(comp);
    return setFMUstate(c, "fmi2SetFMUstate", state);
}

fmi2Status fmi2FreeFMUstate(fmi2Component comp, fmi2FMUstate *state)
{
    COMPONENT(comp);
    return freeFMUstate(c, "fmi2FreeFMUstate", state);
}

fmi2Status fmi2SerializedFMUstateSize(fmi2Component comp, fmi2FMUstate state, size_t *size)
{
    COMPONENT(comp);
    return serializedFMUstateSize(c, "fmi2SerializedFMUstateSize", state, size);
}

fmi2Status fmi2SerializeFMUstate(fmi2Component comp, fmi2FMUstate state, fmi2Byte bytes[],
                                 size_t size)
{
    COMPONENT(comp);
    return serializeFMUstate(c, "fmi2SerializeFMUstate", state, bytes, size);
}

fmi2Status fmi2DeSerializeFMUstate(fmi2Component comp, const fmi2Byte serializedState[],
                                   size_t size, fmi2FMUstate *state)
{
    COMPONENT(comp);
    return deserializeFMUstate(c, "fmi2DeSerializeFMUstate", serializedState, size, state);
}

fmi2Status fmi2DoStep(fmi2Component comp, fmi2Real currentCommunicationPoint,
                      fmi2Real communicationStepSize, fmi2Boolean noSetFMUStatePriorToCurrentPoint)
{
    (void)noSetFMUStatePriorToCurrentPoint;
    COMPONENT(comp);
    int native;
    return doStep(c, "fmi2DoStep", currentCommunicationPoint, communicationStepSize, &native);
}

fmi2Status fmi2CancelStep(fmi2Component comp)
{
    COMPONENT(comp);
    /* allowed only while a step is pending (StepInProgress), which never happens here */
    emit(c, fmi2Error, "logStatusError", "fmi2CancelStep: not allowed: no step is pending "
         "(fmi2DoStep always completes synchronously)");
    if (c->state != S_FATAL) c->state = S_ERROR;
    return c->state == S_FATAL ? fmi2Fatal : fmi2Error;
}

static fmi2Status noStatus(Component *c, const char *fn)
{
    emitf(c, fmi2Discard, "logStatusDiscard", "%s: no asynchronous step is pending", fn);
    return fmi2Discard;
}

fmi2Status fmi2GetStatus(fmi2Component comp, const fmi2StatusKind s, fmi2Status *value)
{
    (void)s; (void)value;
    COMPONENT(comp);
    ALLOW("fmi2GetStatus", STATUS_STATES);
    return noStatus(c, "fmi2GetStatus");
}

fmi2Status fmi2GetRealStatus(fmi2Component comp, const fmi2StatusKind s, fmi2Real *value)
{
    COMPONENT(comp);
    ALLOW("fmi2GetRealStatus", STATUS_STATES);
    if (s == fmi2LastSuccessfulTime && slaveTime(c, value) == 0) return fmi2OK;
    return noStatus(c, "fmi2GetRealStatus");
}

fmi2Status fmi2GetIntegerStatus(fmi2Component comp, const fmi2StatusKind s, fmi2Integer *value)
{
    (void)s; (void)value;
    COMPONENT(comp);
    ALLOW("fmi2GetIntegerStatus", STATUS_STATES);
    return noStatus(c, "fmi2GetIntegerStatus");
}

fmi2Status fmi2GetBooleanStatus(fmi2Component comp, const fmi2StatusKind s, fmi2Boolean *value)
{
    COMPONENT(comp);
    ALLOW("fmi2GetBooleanStatus", STATUS_STATES);
    if (s == fmi2Terminated && value) {
        *value = fmi2False;   /* the slaves never ask to end the simulation */
        return fmi2OK;
    }
    return noStatus(c, "fmi2GetBooleanStatus");
}

fmi2Status fmi2GetStringStatus(fmi2Component comp, const fmi2StatusKind s, fmi2String *value)
{
    (void)s; (void)value;
    COMPONENT(comp);
    ALLOW("fmi2GetStringStatus", STATUS_STATES);
    return noStatus(c, "fmi2GetStringStatus");
}

/* ------------------------------------------- not provided (capability flags off) */

fmi2Status fmi2GetDirectionalDerivative(fmi2Component comp, const fmi2ValueReference vUnknown_ref[],
                                        size_t nUnknown, const fmi2ValueReference vKnown_ref[],
                                        size_t nKnown, const fmi2Real dvKnown[],
                                        fmi2Real dvUnknown[])
{
    (void)vUnknown_ref; (void)nUnknown; (void)vKnown_ref; (void)nKnown; (void)dvKnown;
    (void)dvUnknown;
    COMPONENT(comp);
    return notProvided(c, "fmi2GetDirectionalDerivative", NULL);
}

fmi2Status fmi2SetRealInputDerivatives(fmi2Component comp, const fmi2ValueReference vr[],
                                       size_t nvr, const fmi2Integer order[],
                                       const fmi2Real value[])
{
    (void)vr; (void)nvr; (void)order; (void)value;
    COMPONENT(comp);
    return notProvided(c, "fmi2SetRealInputDerivatives", NULL);
}

fmi2Status fmi2GetRealOutputDerivatives(fmi2Component comp, const fmi2ValueReference vr[],
                                        size_t nvr, const fmi2Integer order[], fmi2Real value[])
{
    (void)vr; (void)nvr; (void)order; (void)value;
    COMPONENT(comp);
    return notProvided(c, "fmi2GetRealOutputDerivatives", NULL);
}
#endif /* NNHFC_FMI3 */
