/*
 * nnhfc's FMI 3.0 co-simulation binary: the FMI 3.0 functions over the same
 * calls, the same Python slave and the same native kernels as the FMI 2.0
 * binary (fmi2_python.c, included below with NNHFC_FMI3 defined; its own FMI
 * 2.0 functions are left out of this binary).
 *
 * What FMI 3.0 adds is a translation of value references. The slave knows
 * one value reference per scalar (the FMI 2.0 FMU's); an FMI 3.0 variable is
 * an array of them (q, W), a scalar, the independent variable time, or a
 * structural parameter (N_h, n_joints), which the build fixes. nnhfc build
 * writes the table into resources/nnhfc_fmi3.txt (nnhfc/fmi3.py), one line
 * per FMI 3.0 variable:
 *
 *     <vr> <name> <kind> <count> <item>...
 *
 * kind F (Float64), I (Int32), B (Boolean), S (String): the items are the
 * element value references of the slave, in the array's row-major order; T:
 * time, no items; U (UInt64): a structural parameter, the item its value. A
 * first line "token <instantiationToken>" holds the token of the
 * modelDescription.xml written with it.
 *
 * fmi3GetFloat64 and fmi3SetFloat64 expand the value references into the
 * slave's and take the FMI 2.0 binary's path for them, the direct doubles
 * included: an array costs one call, and no Python call when the elements are
 * direct inputs or outputs. Statuses, the state machine, the logging and the
 * FMU state are those of fmi2_python.c, with FMI 3.0's function and state
 * names in the messages, and:
 *
 * - eventModeUsed is refused at instantiation (hasEventMode="false": there
 *   are no events); earlyReturnAllowed is accepted and never used: fmi3DoStep
 *   sets eventHandlingNeeded, terminateSimulation and earlyReturn false and
 *   lastSuccessfulTime to the FMU's time after the call (t + h when the step
 *   was taken, t when it was refused).
 * - ConfigurationMode exists (from Instantiated), and setting a structural
 *   parameter there, or in Instantiated, to the value it was built with is
 *   fmi3OK; any other value is fmi3Error naming it and the built value.
 * - The types without variables (Float32, Int8 ... UInt32, Int64, Binary,
 *   Clock) refuse every value reference with fmi3Error, naming it.
 */

#define NNHFC_FMI3 1

#include "fmi3Functions.h"

/* One FMI 3.0 variable (see the table above). */
struct Var3 {
    char kind;               /* 0: no variable has this value reference */
    char *name;
    size_t n;                /* elements */
    unsigned int *items;     /* the slave's value references (F, I, B, S) */
    unsigned long long value;/* U: the built value */
};

#include "fmi2_python.c"

#define VARS3_FILE "nnhfc_fmi3.txt"

static void freeVars3(Component *c)
{
    for (size_t i = 0; i < c->nVars3; i++) {
        free(c->vars3[i].name);
        free(c->vars3[i].items);
    }
    free(c->vars3);
    free(c->scratch);
    c->vars3 = NULL;
    c->nVars3 = 0;
    c->scratch = NULL;
    c->nScratch = 0;
}

/* Read resources/nnhfc_fmi3.txt; 0, or -1 with the reason logged. The token, when given,
 * must be the file's. */
static int readVars3(Component *c, const char *fn, const char *token)
{
    char path[4200];
    snprintf(path, sizeof path, "%s/%s", c->resources, VARS3_FILE);
    FILE *f = fopen(path, "r");
    if (!f) {
        emitf(c, fmi2Error, "logStatusError", "%s: %s is missing: the FMU was not built by nnhfc "
              "build --fmi 3", fn, path);
        return -1;
    }
    char word[512];
    int ok = fscanf(f, "%511s", word) == 1 && strcmp(word, "token") == 0
             && fscanf(f, "%511s", word) == 1;
    if (ok && token && *token && strcmp(token, word) != 0) {
        emitf(c, fmi2Error, "logStatusError", "%s: instantiationToken %s is not this FMU's (%s)",
              fn, token, word);
        fclose(f);
        return -1;
    }
    unsigned long vr;
    char name[512], kind[4];
    size_t n;
    while (ok && fscanf(f, "%lu %511s %3s %zu", &vr, name, kind, &n) == 4) {
        if (vr > 1000000 || n > 100000000) { ok = 0; break; }
        if (vr >= c->nVars3) {
            struct Var3 *grown = (struct Var3 *)realloc(c->vars3, (vr + 1) * sizeof *grown);
            if (!grown) { ok = 0; break; }
            memset(grown + c->nVars3, 0, (vr + 1 - c->nVars3) * sizeof *grown);
            c->vars3 = grown;
            c->nVars3 = vr + 1;
        }
        struct Var3 *v = &c->vars3[vr];
        v->kind = kind[0];
        v->name = dupstr(name);
        v->n = kind[0] == 'T' || kind[0] == 'U' ? 1 : n;
        if (kind[0] == 'U') {
            ok = fscanf(f, "%llu", &v->value) == 1;
        } else if (kind[0] != 'T') {
            v->items = (unsigned int *)calloc(n ? n : 1, sizeof(unsigned int));
            for (size_t i = 0; ok && v->items && i < n; i++) ok = fscanf(f, "%u", &v->items[i]) == 1;
            ok = ok && v->items;
        }
    }
    ok = ok && feof(f);
    fclose(f);
    if (!ok) {
        emitf(c, fmi2Error, "logStatusError", "%s: %s cannot be read", fn, path);
        return -1;
    }
    return 0;
}

static const char *typeName(char kind)
{
    switch (kind) {
    case 'F': case 'T': return "Float64";
    case 'I': return "Int32";
    case 'B': return "Boolean";
    case 'S': return "String";
    case 'U': return "UInt64";
    default: return "no";
    }
}

/* fmi2_python.c's ALLOW, with FMI 3.0's statuses */
#define ALLOW3(fn, states)                                                       \
    if (!allowed(c, fn, states)) return c->state == S_FATAL ? fmi3Fatal : fmi3Error

#define INSTANCE(name)                                                           \
    Component *c = (Component *)(name);                                          \
    if (!c) return fmi3Error

/* The slave's value references of the FMI 3.0 ones (all of type `kind`), in
 * c->scratch; their number in *n, which must be nValues. 0, or -1 logged (NULL arrays
 * too: every get and set of every type comes through here first). */
static int expand(Component *c, const char *fn, char kind, const fmi3ValueReference vr[],
                  size_t nvr, const void *values, size_t nValues, size_t *n)
{
    if (nvr && (!vr || !values)) {
        emitf(c, fmi2Error, "logStatusError", "%s: NULL value reference or value array", fn);
        return -1;
    }
    size_t total = 0;
    for (size_t i = 0; i < nvr; i++) {
        const struct Var3 *v = vr[i] < c->nVars3 ? &c->vars3[vr[i]] : NULL;
        if (!v || v->kind != kind) {
            if (v && v->kind)
                emitf(c, fmi2Error, "logStatusError", "%s: value reference %u is %s, a %s variable",
                      fn, vr[i], v->name, typeName(v->kind));
            else
                emitf(c, fmi2Error, "logStatusError", "%s: value reference %u is no variable of "
                      "this FMU", fn, vr[i]);
            return -1;
        }
        total += v->n;
    }
    if (total != nValues) {
        emitf(c, fmi2Error, "logStatusError", "%s: nValues = %zu, but the %zu value references "
              "have %zu elements", fn, nValues, nvr, total);
        return -1;
    }
    if (total > c->nScratch) {
        unsigned int *grown = (unsigned int *)realloc(c->scratch, total * sizeof *grown);
        if (!grown) return -1;
        c->scratch = grown;
        c->nScratch = total;
    }
    size_t k = 0;
    for (size_t i = 0; i < nvr; i++) {
        const struct Var3 *v = &c->vars3[vr[i]];
        if (v->items) memcpy(c->scratch + k, v->items, v->n * sizeof *v->items);   /* U, T: none */
        k += v->n;
    }
    *n = total;
    return 0;
}

/* 1 if one of the value references is time (none of NULL arrays: expand refuses those). */
static int hasTime(const Component *c, const fmi3ValueReference vr[], size_t nvr, const void *values)
{
    for (size_t i = 0; vr && values && i < nvr; i++)
        if (vr[i] < c->nVars3 && c->vars3[vr[i]].kind == 'T') return 1;
    return 0;
}

/* A refused call's status: fmi3Error, and the state Error (as fmi2_python.c's calls). */
static fmi3Status refused(Component *c)
{
    if (c->state != S_FATAL) c->state = S_ERROR;
    return c->state == S_FATAL ? fmi3Fatal : fmi3Error;
}

/* ------------------------------------------------------- FMI 3.0 functions */

const char *fmi3GetVersion(void) { return fmi3Version; }

fmi3Status fmi3SetDebugLogging(fmi3Instance instance, fmi3Boolean loggingOn, size_t nCategories,
                               const fmi3String categories[])
{
    INSTANCE(instance);
    return (fmi3Status)setDebugLogging(c, "fmi3SetDebugLogging", loggingOn, nCategories, categories);
}

fmi3Instance fmi3InstantiateModelExchange(fmi3String instanceName, fmi3String instantiationToken,
                                          fmi3String resourcePath, fmi3Boolean visible,
                                          fmi3Boolean loggingOn,
                                          fmi3InstanceEnvironment instanceEnvironment,
                                          fmi3LogMessageCallback logMessage)
{
    (void)instanceName; (void)instantiationToken; (void)resourcePath; (void)visible;
    (void)loggingOn;
    if (logMessage)
        logMessage(instanceEnvironment, fmi3Error, "logStatusError",
                   "fmi3InstantiateModelExchange: only co-simulation is supported");
    return NULL;
}

fmi3Instance fmi3InstantiateScheduledExecution(
    fmi3String instanceName, fmi3String instantiationToken, fmi3String resourcePath,
    fmi3Boolean visible, fmi3Boolean loggingOn, fmi3InstanceEnvironment instanceEnvironment,
    fmi3LogMessageCallback logMessage, fmi3ClockUpdateCallback clockUpdate,
    fmi3LockPreemptionCallback lockPreemption, fmi3UnlockPreemptionCallback unlockPreemption)
{
    (void)instanceName; (void)instantiationToken; (void)resourcePath; (void)visible;
    (void)loggingOn; (void)clockUpdate; (void)lockPreemption; (void)unlockPreemption;
    if (logMessage)
        logMessage(instanceEnvironment, fmi3Error, "logStatusError",
                   "fmi3InstantiateScheduledExecution: only co-simulation is supported");
    return NULL;
}

fmi3Instance fmi3InstantiateCoSimulation(fmi3String instanceName, fmi3String instantiationToken,
                                         fmi3String resources, fmi3Boolean visible,
                                         fmi3Boolean loggingOn, fmi3Boolean eventModeUsed,
                                         fmi3Boolean earlyReturnAllowed,
                                         const fmi3ValueReference requiredIntermediateVariables[],
                                         size_t nRequiredIntermediateVariables,
                                         fmi3InstanceEnvironment instanceEnvironment,
                                         fmi3LogMessageCallback logMessage,
                                         fmi3IntermediateUpdateCallback intermediateUpdate)
{
    (void)earlyReturnAllowed; (void)requiredIntermediateVariables;
    (void)nRequiredIntermediateVariables; (void)intermediateUpdate;
    const char *fn = "fmi3InstantiateCoSimulation";
    Component *c = (Component *)calloc(1, sizeof(Component));
    if (!c) return NULL;
    c->instanceName = dupstr(instanceName);
    c->logMessage = logMessage;
    c->instanceEnvironment = instanceEnvironment;
    c->visible = visible;
    c->loggingOn = loggingOn;
    if (eventModeUsed) {
        emitf(c, fmi2Error, "logStatusError", "%s: eventModeUsed = true, but the FMU has no event "
              "mode (hasEventMode=\"false\")", fn);
        freeComponent(c);
        return NULL;
    }
    /* the table first (instantiate() finds the resources again, from the same path) */
    c->resources = resourcePath(resources);
    int ok = c->resources && *c->resources;
    if (!ok)
        emitf(c, fmi2Error, "logStatusError", "%s: bad resource path %s", fn,
              resources ? resources : "(null)");
    ok = ok && readVars3(c, fn, instantiationToken) == 0;
    free(c->resources);
    c->resources = NULL;
    if (!ok || instantiate(c, fn, resources) != 0) {
        freeComponent(c);
        return NULL;
    }
    return c;
}

void fmi3FreeInstance(fmi3Instance instance) { freeComponent((Component *)instance); }

fmi3Status fmi3EnterInitializationMode(fmi3Instance instance, fmi3Boolean toleranceDefined,
                                       fmi3Float64 tolerance, fmi3Float64 startTime,
                                       fmi3Boolean stopTimeDefined, fmi3Float64 stopTime)
{
    INSTANCE(instance);
    const char *fn = "fmi3EnterInitializationMode";
    fmi2Status s = setupExperiment(c, fn, toleranceDefined, tolerance, startTime, stopTimeDefined,
                                   stopTime);
    if (s > fmi2Warning) return (fmi3Status)s;
    fmi2Status s2 = enterInitializationMode(c, fn);
    return (fmi3Status)(s2 > s ? s2 : s);
}

fmi3Status fmi3ExitInitializationMode(fmi3Instance instance)
{
    INSTANCE(instance);
    return (fmi3Status)exitInitializationMode(c, "fmi3ExitInitializationMode");
}

fmi3Status fmi3EnterEventMode(fmi3Instance instance)
{
    INSTANCE(instance);
    notProvided(c, "fmi3EnterEventMode", "the FMU has no event mode (hasEventMode=\"false\")");
    return refused(c);
}

fmi3Status fmi3Terminate(fmi3Instance instance)
{
    INSTANCE(instance);
    return (fmi3Status)terminate(c, "fmi3Terminate");
}

fmi3Status fmi3Reset(fmi3Instance instance)
{
    INSTANCE(instance);
    return (fmi3Status)reset(c, "fmi3Reset");
}

/* ---------------------------------------------------------- get and set */

fmi3Status fmi3GetFloat64(fmi3Instance instance, const fmi3ValueReference vr[], size_t nvr,
                          fmi3Float64 values[], size_t nValues)
{
    INSTANCE(instance);
    const char *fn = "fmi3GetFloat64";
    if (hasTime(c, vr, nvr, values)) {
        /* time, the independent variable, read on its own */
        ALLOW3(fn, GET_STATES);
        size_t k = 0;
        for (size_t j = 0; j < nvr; j++) {
            const struct Var3 *v = vr[j] < c->nVars3 ? &c->vars3[vr[j]] : NULL;
            size_t n = v && v->kind ? v->n : 0;
            if (k + (n ? n : 1) > nValues) break;
            fmi3Status s = v && v->kind == 'T'
                ? (slaveTime(c, &values[k]) == 0 ? fmi3OK : fmi3Error)
                : fmi3GetFloat64(instance, &vr[j], 1, &values[k], n);
            if (s > fmi3Warning) return s;
            k += n;
        }
        if (k != nValues) {
            emitf(c, fmi2Error, "logStatusError", "%s: nValues = %zu, but the %zu value "
                  "references have %zu elements", fn, nValues, nvr, k);
            return refused(c);
        }
        return fmi3OK;
    }
    size_t n;
    if (expand(c, fn, 'F', vr, nvr, values, nValues, &n) != 0) return refused(c);
    return (fmi3Status)getReal(c, fn, c->scratch, n, values);
}

fmi3Status fmi3SetFloat64(fmi3Instance instance, const fmi3ValueReference vr[], size_t nvr,
                          const fmi3Float64 values[], size_t nValues)
{
    INSTANCE(instance);
    const char *fn = "fmi3SetFloat64";
    if (hasTime(c, vr, nvr, values)) {
        emitf(c, fmi2Error, "logStatusError", "%s: time is the independent variable: it is set by "
              "fmi3EnterInitializationMode and fmi3DoStep", fn);
        return refused(c);
    }
    size_t n;
    if (expand(c, fn, 'F', vr, nvr, values, nValues, &n) != 0) return refused(c);
    return (fmi3Status)setReal(c, fn, c->scratch, n, values);
}

#define GET3(Type, kind, method, ckind)                                                     \
    fmi3Status fmi3Get##Type(fmi3Instance instance, const fmi3ValueReference vr[],          \
                             size_t nvr, fmi3##Type values[], size_t nValues)               \
    {                                                                                       \
        INSTANCE(instance);                                                                 \
        size_t n;                                                                           \
        if (expand(c, "fmi3Get" #Type, kind, vr, nvr, values, nValues, &n) != 0) return refused(c); \
        return (fmi3Status)getValues(c, "fmi3Get" #Type, method, c->scratch, n, values, ckind); \
    }

#define SET3(Type, kind, method, ckind)                                                     \
    fmi3Status fmi3Set##Type(fmi3Instance instance, const fmi3ValueReference vr[],          \
                             size_t nvr, const fmi3##Type values[], size_t nValues)         \
    {                                                                                       \
        INSTANCE(instance);                                                                 \
        size_t n;                                                                           \
        if (expand(c, "fmi3Set" #Type, kind, vr, nvr, values, nValues, &n) != 0) return refused(c); \
        return (fmi3Status)setValues(c, "fmi3Set" #Type, method, c->scratch, n, values, ckind); \
    }

GET3(Int32, 'I', "get_integer", 'i')
SET3(Int32, 'I', "set_integer", 'i')
GET3(Boolean, 'B', "get_boolean", 'B')
SET3(Boolean, 'B', "set_boolean", 'B')
SET3(String, 'S', "set_string", 's')

fmi3Status fmi3GetString(fmi3Instance instance, const fmi3ValueReference vr[], size_t nvr,
                         fmi3String values[], size_t nValues)
{
    INSTANCE(instance);
    size_t n;
    if (expand(c, "fmi3GetString", 'S', vr, nvr, values, nValues, &n) != 0) return refused(c);
    return (fmi3Status)getString(c, "fmi3GetString", c->scratch, n, values);
}

/* Structural parameters: fixed by the build. */
fmi3Status fmi3GetUInt64(fmi3Instance instance, const fmi3ValueReference vr[], size_t nvr,
                         fmi3UInt64 values[], size_t nValues)
{
    INSTANCE(instance);
    const char *fn = "fmi3GetUInt64";
    ALLOW3(fn, ANY_BUT_FATAL);
    size_t n;
    if (expand(c, fn, 'U', vr, nvr, values, nValues, &n) != 0) return refused(c);
    for (size_t i = 0; i < nvr; i++) values[i] = c->vars3[vr[i]].value;
    return fmi3OK;
}

fmi3Status fmi3SetUInt64(fmi3Instance instance, const fmi3ValueReference vr[], size_t nvr,
                         const fmi3UInt64 values[], size_t nValues)
{
    INSTANCE(instance);
    const char *fn = "fmi3SetUInt64";
    ALLOW3(fn, S_INSTANTIATED | S_CONFIG);
    size_t n;
    if (expand(c, fn, 'U', vr, nvr, values, nValues, &n) != 0) return refused(c);
    for (size_t i = 0; i < nvr; i++) {
        const struct Var3 *v = &c->vars3[vr[i]];
        if (values[i] != v->value) {
            emitf(c, fmi2Error, "logStatusError", "%s: %s = %llu: the structural parameters are "
                  "fixed when the FMU is built (%s = %llu); build another with nnhfc build --fmi 3 "
                  "--joints N", fn, v->name, (unsigned long long)values[i], v->name, v->value);
            return refused(c);
        }
    }
    return fmi3OK;
}

/* The types no variable of these FMUs has: every value reference is refused. */
#define NONE3(Type)                                                                         \
    fmi3Status fmi3Get##Type(fmi3Instance instance, const fmi3ValueReference vr[],          \
                             size_t nvr, fmi3##Type values[], size_t nValues)               \
    {                                                                                       \
        INSTANCE(instance);                                                                 \
        size_t n;                                                                           \
        if (expand(c, "fmi3Get" #Type, 'x', vr, nvr, values, nValues, &n) != 0) return refused(c);  \
        return fmi3OK;                                                                      \
    }                                                                                       \
    fmi3Status fmi3Set##Type(fmi3Instance instance, const fmi3ValueReference vr[],          \
                             size_t nvr, const fmi3##Type values[], size_t nValues)         \
    {                                                                                       \
        INSTANCE(instance);                                                                 \
        size_t n;                                                                           \
        if (expand(c, "fmi3Set" #Type, 'x', vr, nvr, values, nValues, &n) != 0) return refused(c);  \
        return fmi3OK;                                                                      \
    }

NONE3(Float32)
NONE3(Int8)
NONE3(UInt8)
NONE3(Int16)
NONE3(UInt16)
NONE3(UInt32)
NONE3(Int64)

fmi3Status fmi3GetBinary(fmi3Instance instance, const fmi3ValueReference vr[], size_t nvr,
                         size_t valueSizes[], fmi3Binary values[], size_t nValues)
{
    (void)valueSizes;
    INSTANCE(instance);
    size_t n;
    if (expand(c, "fmi3GetBinary", 'x', vr, nvr, values, nValues, &n) != 0) return refused(c);
    return fmi3OK;
}

fmi3Status fmi3SetBinary(fmi3Instance instance, const fmi3ValueReference vr[], size_t nvr,
                         const size_t valueSizes[], const fmi3Binary values[], size_t nValues)
{
    (void)valueSizes;
    INSTANCE(instance);
    size_t n;
    if (expand(c, "fmi3SetBinary", 'x', vr, nvr, values, nValues, &n) != 0) return refused(c);
    return fmi3OK;
}

fmi3Status fmi3GetClock(fmi3Instance instance, const fmi3ValueReference vr[], size_t nvr,
                        fmi3Clock values[])
{
    INSTANCE(instance);
    size_t n;
    if (expand(c, "fmi3GetClock", 'x', vr, nvr, values, nvr, &n) != 0) return refused(c);
    return fmi3OK;
}

fmi3Status fmi3SetClock(fmi3Instance instance, const fmi3ValueReference vr[], size_t nvr,
                        const fmi3Clock values[])
{
    INSTANCE(instance);
    size_t n;
    if (expand(c, "fmi3SetClock", 'x', vr, nvr, values, nvr, &n) != 0) return refused(c);
    return fmi3OK;
}

/* ------------------------------------------------ configuration mode */

fmi3Status fmi3EnterConfigurationMode(fmi3Instance instance)
{
    INSTANCE(instance);
    ALLOW3("fmi3EnterConfigurationMode", S_INSTANTIATED);
    c->state = S_CONFIG;
    return fmi3OK;
}

fmi3Status fmi3ExitConfigurationMode(fmi3Instance instance)
{
    INSTANCE(instance);
    ALLOW3("fmi3ExitConfigurationMode", S_CONFIG);
    c->state = S_INSTANTIATED;
    return fmi3OK;
}

/* ------------------------------------------------------------ FMU state */

fmi3Status fmi3GetFMUState(fmi3Instance instance, fmi3FMUState *state)
{
    INSTANCE(instance);
    return (fmi3Status)getFMUstate(c, "fmi3GetFMUState", state);
}

fmi3Status fmi3SetFMUState(fmi3Instance instance, fmi3FMUState state)
{
    INSTANCE(instance);
    return (fmi3Status)setFMUstate(c, "fmi3SetFMUState", state);
}

fmi3Status fmi3FreeFMUState(fmi3Instance instance, fmi3FMUState *state)
{
    INSTANCE(instance);
    return (fmi3Status)freeFMUstate(c, "fmi3FreeFMUState", state);
}

fmi3Status fmi3SerializedFMUStateSize(fmi3Instance instance, fmi3FMUState state, size_t *size)
{
    INSTANCE(instance);
    return (fmi3Status)serializedFMUstateSize(c, "fmi3SerializedFMUStateSize", state, size);
}

fmi3Status fmi3SerializeFMUState(fmi3Instance instance, fmi3FMUState state,
                                 fmi3Byte serializedState[], size_t size)
{
    INSTANCE(instance);
    return (fmi3Status)serializeFMUstate(c, "fmi3SerializeFMUState", state,
                                         (char *)serializedState, size);
}

fmi3Status fmi3DeserializeFMUState(fmi3Instance instance, const fmi3Byte serializedState[],
                                   size_t size, fmi3FMUState *state)
{
    INSTANCE(instance);
    return (fmi3Status)deserializeFMUstate(c, "fmi3DeserializeFMUState",
                                           (const char *)serializedState, size, state);
}

/* ------------------------------------------------------- co-simulation */

fmi3Status fmi3DoStep(fmi3Instance instance, fmi3Float64 currentCommunicationPoint,
                      fmi3Float64 communicationStepSize,
                      fmi3Boolean noSetFMUStatePriorToCurrentPoint,
                      fmi3Boolean *eventHandlingNeeded, fmi3Boolean *terminateSimulation,
                      fmi3Boolean *earlyReturn, fmi3Float64 *lastSuccessfulTime)
{
    (void)noSetFMUStatePriorToCurrentPoint;
    INSTANCE(instance);
    int native;
    fmi2Status s = doStep(c, "fmi3DoStep", currentCommunicationPoint, communicationStepSize,
                          &native);
    if (eventHandlingNeeded) *eventHandlingNeeded = fmi3False;
    if (terminateSimulation) *terminateSimulation = fmi3False;
    if (earlyReturn) *earlyReturn = fmi3False;
    if (lastSuccessfulTime) {
        /* a step taken ends at t + h; a refused one leaves the FMU's time where it was */
        if (native || slaveTime(c, lastSuccessfulTime) != 0)
            *lastSuccessfulTime = s <= fmi2Warning ? currentCommunicationPoint + communicationStepSize
                                                   : currentCommunicationPoint;
    }
    return (fmi3Status)s;
}

fmi3Status fmi3EnterStepMode(fmi3Instance instance)
{
    INSTANCE(instance);
    notProvided(c, "fmi3EnterStepMode", "the FMU has no event mode and is in step mode after "
                "fmi3ExitInitializationMode");
    return refused(c);
}

/* ------------------------------------------- not provided (capability flags off) */

fmi3Status fmi3GetOutputDerivatives(fmi3Instance instance, const fmi3ValueReference vr[],
                                    size_t nvr, const fmi3Int32 orders[], fmi3Float64 values[],
                                    size_t nValues)
{
    (void)vr; (void)nvr; (void)orders; (void)values; (void)nValues;
    INSTANCE(instance);
    return (fmi3Status)notProvided(c, "fmi3GetOutputDerivatives", "maxOutputDerivativeOrder is 0");
}

fmi3Status fmi3GetNumberOfVariableDependencies(fmi3Instance instance, fmi3ValueReference vr,
                                               size_t *n)
{
    (void)vr; (void)n;
    INSTANCE(instance);
    return (fmi3Status)notProvided(c, "fmi3GetNumberOfVariableDependencies",
                                   "the dependencies are those of modelDescription.xml");
}

fmi3Status fmi3GetVariableDependencies(fmi3Instance instance, fmi3ValueReference dependent,
                                       size_t elementIndicesOfDependent[],
                                       fmi3ValueReference independents[],
                                       size_t elementIndicesOfIndependents[],
                                       fmi3DependencyKind dependencyKinds[], size_t n)
{
    (void)dependent; (void)elementIndicesOfDependent; (void)independents;
    (void)elementIndicesOfIndependents; (void)dependencyKinds; (void)n;
    INSTANCE(instance);
    return (fmi3Status)notProvided(c, "fmi3GetVariableDependencies",
                                   "the dependencies are those of modelDescription.xml");
}

fmi3Status fmi3GetDirectionalDerivative(fmi3Instance instance, const fmi3ValueReference unknowns[],
                                        size_t nUnknowns, const fmi3ValueReference knowns[],
                                        size_t nKnowns, const fmi3Float64 seed[], size_t nSeed,
                                        fmi3Float64 sensitivity[], size_t nSensitivity)
{
    (void)unknowns; (void)nUnknowns; (void)knowns; (void)nKnowns; (void)seed; (void)nSeed;
    (void)sensitivity; (void)nSensitivity;
    INSTANCE(instance);
    return (fmi3Status)notProvided(c, "fmi3GetDirectionalDerivative", NULL);
}

fmi3Status fmi3GetAdjointDerivative(fmi3Instance instance, const fmi3ValueReference unknowns[],
                                    size_t nUnknowns, const fmi3ValueReference knowns[],
                                    size_t nKnowns, const fmi3Float64 seed[], size_t nSeed,
                                    fmi3Float64 sensitivity[], size_t nSensitivity)
{
    (void)unknowns; (void)nUnknowns; (void)knowns; (void)nKnowns; (void)seed; (void)nSeed;
    (void)sensitivity; (void)nSensitivity;
    INSTANCE(instance);
    return (fmi3Status)notProvided(c, "fmi3GetAdjointDerivative", NULL);
}

/* Clocks, events and model exchange: none of them exist in these FMUs. */
#define ABSENT3(name, params, unused)                                                       \
    fmi3Status name params                                                                  \
    {                                                                                       \
        unused;                                                                             \
        INSTANCE(instance);                                                                 \
        notProvided(c, #name, "the FMU has no clocks, events or model exchange");           \
        return refused(c);                                                                  \
    }

ABSENT3(fmi3GetIntervalDecimal, (fmi3Instance instance, const fmi3ValueReference vr[], size_t nvr,
        fmi3Float64 intervals[], fmi3IntervalQualifier qualifiers[]),
        (void)vr; (void)nvr; (void)intervals; (void)qualifiers)
ABSENT3(fmi3GetIntervalFraction, (fmi3Instance instance, const fmi3ValueReference vr[], size_t nvr,
        fmi3UInt64 counters[], fmi3UInt64 resolutions[], fmi3IntervalQualifier qualifiers[]),
        (void)vr; (void)nvr; (void)counters; (void)resolutions; (void)qualifiers)
ABSENT3(fmi3GetShiftDecimal, (fmi3Instance instance, const fmi3ValueReference vr[], size_t nvr,
        fmi3Float64 shifts[]), (void)vr; (void)nvr; (void)shifts)
ABSENT3(fmi3GetShiftFraction, (fmi3Instance instance, const fmi3ValueReference vr[], size_t nvr,
        fmi3UInt64 counters[], fmi3UInt64 resolutions[]),
        (void)vr; (void)nvr; (void)counters; (void)resolutions)
ABSENT3(fmi3SetIntervalDecimal, (fmi3Instance instance, const fmi3ValueReference vr[], size_t nvr,
        const fmi3Float64 intervals[]), (void)vr; (void)nvr; (void)intervals)
ABSENT3(fmi3SetIntervalFraction, (fmi3Instance instance, const fmi3ValueReference vr[], size_t nvr,
        const fmi3UInt64 counters[], const fmi3UInt64 resolutions[]),
        (void)vr; (void)nvr; (void)counters; (void)resolutions)
ABSENT3(fmi3SetShiftDecimal, (fmi3Instance instance, const fmi3ValueReference vr[], size_t nvr,
        const fmi3Float64 shifts[]), (void)vr; (void)nvr; (void)shifts)
ABSENT3(fmi3SetShiftFraction, (fmi3Instance instance, const fmi3ValueReference vr[], size_t nvr,
        const fmi3UInt64 counters[], const fmi3UInt64 resolutions[]),
        (void)vr; (void)nvr; (void)counters; (void)resolutions)
ABSENT3(fmi3EvaluateDiscreteStates, (fmi3Instance instance), (void)0)
ABSENT3(fmi3UpdateDiscreteStates, (fmi3Instance instance, fmi3Boolean *discreteStatesNeedUpdate,
        fmi3Boolean *terminateSimulation, fmi3Boolean *nominalsOfContinuousStatesChanged,
        fmi3Boolean *valuesOfContinuousStatesChanged, fmi3Boolean *nextEventTimeDefined,
        fmi3Float64 *nextEventTime),
        (void)discreteStatesNeedUpdate; (void)terminateSimulation;
        (void)nominalsOfContinuousStatesChanged; (void)valuesOfContinuousStatesChanged;
        (void)nextEventTimeDefined; (void)nextEventTime)
ABSENT3(fmi3EnterContinuousTimeMode, (fmi3Instance instance), (void)0)
ABSENT3(fmi3CompletedIntegratorStep, (fmi3Instance instance, fmi3Boolean noSetFMUStatePriorToCurrentPoint,
        fmi3Boolean *enterEventMode, fmi3Boolean *terminateSimulation),
        (void)noSetFMUStatePriorToCurrentPoint; (void)enterEventMode; (void)terminateSimulation)
ABSENT3(fmi3SetTime, (fmi3Instance instance, fmi3Float64 time), (void)time)
ABSENT3(fmi3SetContinuousStates, (fmi3Instance instance, const fmi3Float64 x[], size_t nx),
        (void)x; (void)nx)
ABSENT3(fmi3GetContinuousStateDerivatives, (fmi3Instance instance, fmi3Float64 derivatives[],
        size_t nx), (void)derivatives; (void)nx)
ABSENT3(fmi3GetEventIndicators, (fmi3Instance instance, fmi3Float64 eventIndicators[], size_t ni),
        (void)eventIndicators; (void)ni)
ABSENT3(fmi3GetContinuousStates, (fmi3Instance instance, fmi3Float64 x[], size_t nx),
        (void)x; (void)nx)
ABSENT3(fmi3GetNominalsOfContinuousStates, (fmi3Instance instance, fmi3Float64 nominals[],
        size_t nx), (void)nominals; (void)nx)
ABSENT3(fmi3GetNumberOfEventIndicators, (fmi3Instance instance, size_t *nEventIndicators),
        (void)nEventIndicators)
ABSENT3(fmi3GetNumberOfContinuousStates, (fmi3Instance instance, size_t *nContinuousStates),
        (void)nContinuousStates)
ABSENT3(fmi3ActivateModelPartition, (fmi3Instance instance, fmi3ValueReference clockReference,
        fmi3Float64 activationTime), (void)clockReference; (void)activationTime)
