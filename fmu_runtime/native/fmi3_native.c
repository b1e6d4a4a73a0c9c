/*
 * FMI 3.0 co-simulation over the native core (fmu_core.c), the thin ABI file beside
 * fmi2_native.c. What FMI 3.0 adds is a translation of value references: an FMI 3.0
 * variable is an array of the core's (FMI 2.0) value references (q, W), a scalar, the
 * independent variable time, or a structural parameter (N_h, n_joints) that the build
 * fixes. The table (nnhfc_vars3, generated with the FMI 3.0 modelDescription.xml by
 * nnhfc/fmi3.py and nnhfc/native_model.py) has one row per FMI 3.0 value reference.
 *
 * - eventModeUsed is refused at instantiation (hasEventMode="false"); earlyReturnAllowed
 *   is accepted and never used: fmi3DoStep sets eventHandlingNeeded, terminateSimulation
 *   and earlyReturn false and lastSuccessfulTime to the FMU's time after the call.
 * - ConfigurationMode exists (from Instantiated); setting a structural parameter there,
 *   or in Instantiated, to the value it was built with is fmi3OK, any other fmi3Error.
 * - The types without variables (Float32, Int8 ... UInt32, Int64, Binary, Clock) refuse
 *   every value reference with fmi3Error, naming it.
 */
#include <stdbool.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#include "fmi3Functions.h"
#include "fmu_core.h"

typedef struct {
    Instance *core;
    fmi3LogMessageCallback logMessage;
    fmi3InstanceEnvironment env;
    unsigned *scratch;
    size_t nScratch;
    int *ints;
    size_t nInts;
} Component;

static void logger3(void *env, const char *instance, int status, const char *category, const char *message)
{
    (void)instance;
    Component *c = (Component *)env;
    if (c && c->logMessage) c->logMessage(c->env, (fmi3Status)status, category, message);
}

#define emitf(c, status, category, ...) core_log((c)->core, status, category, __VA_ARGS__)
#define fmi2Error ST_ERROR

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

#define ALLOW3(fn, states)                                                       \
    if (!core_allowed(c->core, fn, states)) return core_state(c->core) == S_FATAL ? fmi3Fatal : fmi3Error

#define INSTANCE(name)                                                           \
    Component *c = (Component *)(name);                                          \
    if (!c || !c->core) return fmi3Error

static const Var3 *var3(unsigned vr) { return vr < nnhfc_nvars3 ? &nnhfc_vars3[vr] : NULL; }

/* The core's value references of the FMI 3.0 ones (all of type `kind`), in c->scratch;
 * their number in *n, which must be nValues. 0, or -1 logged (NULL arrays too). */
static int expand(Component *c, const char *fn, char kind, const fmi3ValueReference vr[],
                  size_t nvr, const void *values, size_t nValues, size_t *n)
{
    if (nvr > NNHFC_MAX_NVR || nValues > NNHFC_MAX_NVR) {
        emitf(c, fmi2Error, "logStatusError", "%s: nvr = %zu, nValues = %zu: more than one call can mean "
              "(this FMU has %u variables; at most %u per call)", fn, nvr, nValues, nnhfc_nvars3, NNHFC_MAX_NVR);
        return -1;
    }
    if (nvr && (!vr || !values)) {
        emitf(c, fmi2Error, "logStatusError", "%s: NULL value reference or value array", fn);
        return -1;
    }
    size_t total = 0;
    for (size_t i = 0; i < nvr; i++) {
        const Var3 *v = var3(vr[i]);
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
        unsigned *grown = (unsigned *)realloc(c->scratch, total * sizeof *grown);
        if (!grown) return -1;
        c->scratch = grown;
        c->nScratch = total;
    }
    size_t k = 0;
    for (size_t i = 0; i < nvr; i++) {
        const Var3 *v = var3(vr[i]);
        if (v->items) memcpy(c->scratch + k, v->items, v->n * sizeof *v->items);
        k += v->n;
    }
    *n = total;
    return 0;
}

static int hasTime(const fmi3ValueReference vr[], size_t nvr, const void *values)
{
    for (size_t i = 0; vr && values && i < nvr && i < NNHFC_MAX_NVR; i++)
        if (var3(vr[i]) && var3(vr[i])->kind == 'T') return 1;
    return 0;
}

static fmi3Status refused(Component *c)
{
    core_enter_error(c->core);
    return core_state(c->core) == S_FATAL ? fmi3Fatal : fmi3Error;
}

static int *intScratch(Component *c, size_t n)
{
    if (n > c->nInts) {
        int *grown = (int *)realloc(c->ints, (n ? n : 1) * sizeof *grown);
        if (!grown) return NULL;
        c->ints = grown;
        c->nInts = n;
    }
    return c->ints;
}

static fmi3Status notProvided(Component *c, const char *fn, const char *why)
{
    emitf(c, fmi2Error, "logStatusError", "%s is not provided%s%s", fn, why ? ": " : "", why ? why : "");
    return fmi3Error;
}

/* ------------------------------------------------------- FMI 3.0 functions */

const char *fmi3GetVersion(void) { return fmi3Version; }

fmi3Status fmi3SetDebugLogging(fmi3Instance instance, fmi3Boolean loggingOn, size_t nCategories,
                               const fmi3String categories[])
{
    INSTANCE(instance);
    return (fmi3Status)core_set_debug_logging(c->core, "fmi3SetDebugLogging", loggingOn, nCategories, categories);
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
    (void)resources; (void)visible; (void)earlyReturnAllowed; (void)requiredIntermediateVariables;
    (void)nRequiredIntermediateVariables; (void)intermediateUpdate;
    const char *fn = "fmi3InstantiateCoSimulation";
    Component *c = (Component *)calloc(1, sizeof(Component));
    if (!c) return NULL;
    c->logMessage = logMessage;
    c->env = instanceEnvironment;
    if (instantiationToken && *instantiationToken && strcmp(instantiationToken, nnhfc_token3) != 0) {
        if (logMessage) {
            char msg[512];
            /* the token quoted to 200 bytes, a longer one marked cut (as fmu_core's reprs) */
            snprintf(msg, sizeof msg, "%s: instantiationToken %.200s%s is not this FMU's (%s)", fn,
                     instantiationToken, strlen(instantiationToken) > 200 ? "..." : "", nnhfc_token3);
            logMessage(instanceEnvironment, fmi3Error, "logStatusError", msg);
        }
        free(c);
        return NULL;
    }
    c->core = core_instantiate(instanceName, NULL, 3, logger3, c, loggingOn);
    if (!c->core) { free(c); return NULL; }
    if (eventModeUsed) {
        emitf(c, fmi2Error, "logStatusError", "%s: eventModeUsed = true, but the FMU has no event "
              "mode (hasEventMode=\"false\")", fn);
        core_free(c->core);
        free(c);
        return NULL;
    }
    return c;
}

void fmi3FreeInstance(fmi3Instance instance)
{
    Component *c = (Component *)instance;
    if (!c) return;
    core_free(c->core);
    free(c->scratch);
    free(c->ints);
    free(c);
}

fmi3Status fmi3EnterInitializationMode(fmi3Instance instance, fmi3Boolean toleranceDefined,
                                       fmi3Float64 tolerance, fmi3Float64 startTime,
                                       fmi3Boolean stopTimeDefined, fmi3Float64 stopTime)
{
    INSTANCE(instance);
    const char *fn = "fmi3EnterInitializationMode";
    (void)toleranceDefined; (void)tolerance; (void)stopTimeDefined; (void)stopTime;
    int s = core_setup(c->core, fn, startTime);
    if (s > ST_WARNING) return (fmi3Status)s;
    return (fmi3Status)core_enter_init(c->core, fn);
}

fmi3Status fmi3ExitInitializationMode(fmi3Instance instance)
{
    INSTANCE(instance);
    return (fmi3Status)core_exit_init(c->core, "fmi3ExitInitializationMode");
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
    return (fmi3Status)core_terminate(c->core, "fmi3Terminate");
}

fmi3Status fmi3Reset(fmi3Instance instance)
{
    INSTANCE(instance);
    return (fmi3Status)core_reset(c->core, "fmi3Reset");
}

/* ---------------------------------------------------------- get and set */

fmi3Status fmi3GetFloat64(fmi3Instance instance, const fmi3ValueReference vr[], size_t nvr,
                          fmi3Float64 values[], size_t nValues)
{
    INSTANCE(instance);
    const char *fn = "fmi3GetFloat64";
    if (hasTime(vr, nvr, values)) {
        /* time, the independent variable, read on its own */
        ALLOW3(fn, GET_STATES);
        size_t k = 0;
        for (size_t j = 0; j < nvr; j++) {
            const Var3 *v = var3(vr[j]);
            size_t n = v && v->kind ? v->n : 0;
            if (v && v->kind == 'T') n = 1;
            if (k + (n ? n : 1) > nValues) break;
            fmi3Status s = fmi3OK;
            if (v && v->kind == 'T') values[k] = core_time(c->core);
            else s = fmi3GetFloat64(instance, &vr[j], 1, &values[k], n);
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
    return (fmi3Status)core_get(c->core, fn, 'R', c->scratch, n, values);
}

fmi3Status fmi3SetFloat64(fmi3Instance instance, const fmi3ValueReference vr[], size_t nvr,
                          const fmi3Float64 values[], size_t nValues)
{
    INSTANCE(instance);
    const char *fn = "fmi3SetFloat64";
    if (hasTime(vr, nvr, values)) {
        emitf(c, fmi2Error, "logStatusError", "%s: time is the independent variable: it is set by "
              "fmi3EnterInitializationMode and fmi3DoStep", fn);
        return refused(c);
    }
    size_t n;
    if (expand(c, fn, 'F', vr, nvr, values, nValues, &n) != 0) return refused(c);
    return (fmi3Status)core_set(c->core, fn, 'R', c->scratch, n, values);
}

fmi3Status fmi3GetInt32(fmi3Instance instance, const fmi3ValueReference vr[], size_t nvr, fmi3Int32 values[],
                        size_t nValues)
{
    INSTANCE(instance);
    size_t n;
    if (expand(c, "fmi3GetInt32", 'I', vr, nvr, values, nValues, &n) != 0) return refused(c);
    return (fmi3Status)core_get(c->core, "fmi3GetInt32", 'I', c->scratch, n, values);
}

fmi3Status fmi3SetInt32(fmi3Instance instance, const fmi3ValueReference vr[], size_t nvr,
                        const fmi3Int32 values[], size_t nValues)
{
    INSTANCE(instance);
    size_t n;
    if (expand(c, "fmi3SetInt32", 'I', vr, nvr, values, nValues, &n) != 0) return refused(c);
    return (fmi3Status)core_set(c->core, "fmi3SetInt32", 'I', c->scratch, n, values);
}

fmi3Status fmi3GetBoolean(fmi3Instance instance, const fmi3ValueReference vr[], size_t nvr,
                          fmi3Boolean values[], size_t nValues)
{
    INSTANCE(instance);
    size_t n;
    if (expand(c, "fmi3GetBoolean", 'B', vr, nvr, values, nValues, &n) != 0) return refused(c);
    int *tmp = intScratch(c, n);
    if (!tmp) return fmi3Error;
    int s = core_get(c->core, "fmi3GetBoolean", 'B', c->scratch, n, tmp);
    for (size_t i = 0; i < n && s <= ST_WARNING; i++) values[i] = tmp[i] != 0;
    return (fmi3Status)s;
}

fmi3Status fmi3SetBoolean(fmi3Instance instance, const fmi3ValueReference vr[], size_t nvr,
                          const fmi3Boolean values[], size_t nValues)
{
    INSTANCE(instance);
    size_t n;
    if (expand(c, "fmi3SetBoolean", 'B', vr, nvr, values, nValues, &n) != 0) return refused(c);
    int *tmp = intScratch(c, n);
    if (!tmp) return fmi3Error;
    for (size_t i = 0; i < n; i++) tmp[i] = values[i] ? 1 : 0;
    return (fmi3Status)core_set(c->core, "fmi3SetBoolean", 'B', c->scratch, n, tmp);
}

fmi3Status fmi3SetString(fmi3Instance instance, const fmi3ValueReference vr[], size_t nvr,
                         const fmi3String values[], size_t nValues)
{
    INSTANCE(instance);
    size_t n;
    if (expand(c, "fmi3SetString", 'S', vr, nvr, values, nValues, &n) != 0) return refused(c);
    return (fmi3Status)core_set(c->core, "fmi3SetString", 'S', c->scratch, n, values);
}

fmi3Status fmi3GetString(fmi3Instance instance, const fmi3ValueReference vr[], size_t nvr,
                         fmi3String values[], size_t nValues)
{
    INSTANCE(instance);
    size_t n;
    if (expand(c, "fmi3GetString", 'S', vr, nvr, values, nValues, &n) != 0) return refused(c);
    return (fmi3Status)core_get(c->core, "fmi3GetString", 'S', c->scratch, n, (void *)values);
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
    for (size_t i = 0; i < nvr; i++) values[i] = var3(vr[i])->value;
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
        const Var3 *v = var3(vr[i]);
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
    return (fmi3Status)core_enter_config(c->core, "fmi3EnterConfigurationMode");
}

fmi3Status fmi3ExitConfigurationMode(fmi3Instance instance)
{
    INSTANCE(instance);
    return (fmi3Status)core_exit_config(c->core, "fmi3ExitConfigurationMode");
}

/* ------------------------------------------------------------ FMU state */

fmi3Status fmi3GetFMUState(fmi3Instance instance, fmi3FMUState *state)
{
    INSTANCE(instance);
    return (fmi3Status)core_get_state(c->core, "fmi3GetFMUState", (Snapshot **)state);
}

fmi3Status fmi3SetFMUState(fmi3Instance instance, fmi3FMUState state)
{
    INSTANCE(instance);
    return (fmi3Status)core_set_state(c->core, "fmi3SetFMUState", (const Snapshot *)state);
}

fmi3Status fmi3FreeFMUState(fmi3Instance instance, fmi3FMUState *state)
{
    INSTANCE(instance);
    return (fmi3Status)core_free_state(c->core, "fmi3FreeFMUState", (Snapshot **)state);
}

fmi3Status fmi3SerializedFMUStateSize(fmi3Instance instance, fmi3FMUState state, size_t *size)
{
    INSTANCE(instance);
    return (fmi3Status)core_state_size(c->core, "fmi3SerializedFMUStateSize", (const Snapshot *)state, size);
}

fmi3Status fmi3SerializeFMUState(fmi3Instance instance, fmi3FMUState state,
                                 fmi3Byte serializedState[], size_t size)
{
    INSTANCE(instance);
    return (fmi3Status)core_serialize(c->core, "fmi3SerializeFMUState", (const Snapshot *)state,
                                      (unsigned char *)serializedState, size);
}

fmi3Status fmi3DeserializeFMUState(fmi3Instance instance, const fmi3Byte serializedState[],
                                   size_t size, fmi3FMUState *state)
{
    INSTANCE(instance);
    return (fmi3Status)core_deserialize(c->core, "fmi3DeserializeFMUState",
                                        (const unsigned char *)serializedState, size, (Snapshot **)state);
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
    int s = core_do_step(c->core, "fmi3DoStep", currentCommunicationPoint, communicationStepSize);
    if (eventHandlingNeeded) *eventHandlingNeeded = fmi3False;
    if (terminateSimulation) *terminateSimulation = fmi3False;
    if (earlyReturn) *earlyReturn = fmi3False;
    if (lastSuccessfulTime) *lastSuccessfulTime = core_time(c->core);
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
