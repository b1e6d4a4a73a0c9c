/* Probe: an FMI 2.0 co-simulation FMU whose answers the tests know in closed form and whose
 * failures they set, for the master's engine (tests/probe_fmu.py builds it; see its docstring).
 *
 *   state      x' = u2                       (forward Euler over each doStep, exact for a
 *                                             held input: x_{k+1} = x_k + h u2)
 *   outputs    y1 = a u1 + p u1^3 + u3 + x + c   (direct feedthrough of u1, u3: an algebraic loop
 *                                             when y1 feeds u1, nonlinear for p != 0)
 *              y2 = x                        (no feedthrough)
 *              steps, sets                   (fmi2DoStep and fmi2SetReal calls since
 *                                             instantiation or reset), time, stop (the
 *                                             stop time set up, -1 for none)
 *
 * Failures on command (Integer parameters, -1 = never): fail_step (the n-th doStep, from 0,
 * returns fail_status), fail_get / fail_set (the n-th fmi2GetReal / fmi2SetReal call, from 0,
 * returns fail_status), fail_get_vr / fail_set_vr (any fmi2GetReal / fmi2SetReal of that value
 * reference once the FMU's time is >= fail_after), exit_status (returned by
 * fmi2ExitInitializationMode), reset_status (fmi2Reset), terminate_status (fmi2Terminate),
 * init_error (1: log an error during initialization but return OK). From fail_after on, y1's
 * gain is a + late_a. An instance named no_instance..., no_setup... or no_enter... refuses
 * fmi2Instantiate, fmi2SetupExperiment or fmi2EnterInitializationMode. A doStep from another
 * time than the FMU's own, or with a noSetFMUStatePriorToCurrentPoint that is no fmi2Boolean,
 * returns fmi2Error (the last flag given is the output no_set_prior). Every refusal is logged,
 * then an info line (with loggingOn, unless quiet = 1; no_instance_silently... logs nothing); log_steps = 1
 * logs each step, in bytes that are not UTF-8. y1 also adds a third input: + u3 (feedthrough).
 */
#include <math.h>
#include <stdarg.h>
#include <stdbool.h>
#include <stdint.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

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
typedef void (*fmi2CallbackLogger)(fmi2ComponentEnvironment, fmi2String, fmi2Status, fmi2String,
                                   fmi2String, ...);
typedef struct {
    fmi2CallbackLogger logger;
    void *(*allocateMemory)(size_t, size_t);
    void (*freeMemory)(void *);
    void (*stepFinished)(fmi2ComponentEnvironment, fmi2Status);
    fmi2ComponentEnvironment componentEnvironment;
} fmi2CallbackFunctions;

#define EXPORT __attribute__((visibility("default")))

enum { U1, U2, Y1, Y2, STEPS, SETS, TIME, U3 = 8, STOP };
enum { A = 10, P, C, X0, LATE_A, FAIL_AFTER, VERSION, X, NO_SET_PRIOR };
enum { FAIL_STEP = 20, FAIL_STATUS, FAIL_GET, FAIL_SET, EXIT_STATUS, RESET_STATUS, INIT_ERROR,
       FAIL_GET_VR, FAIL_SET_VR, QUIET, TERMINATE_STATUS, LOG_STEPS, EARLY_AT, TERMINATE_AT,
       N_INTS = TERMINATE_AT - FAIL_STEP + 1 };
enum { W = 50, V };                       /* FMI 3.0 only: the arrays w[3] (parameter), v[2] = [x, y1] */
typedef void (*fmi3LogMessage)(void *env, int status, const char *category, const char *message);
#define INT(m, vr) ((m)->ints[(vr) - FAIL_STEP])

typedef struct {
    fmi2CallbackFunctions cb;
    char name[128];
    double u1, u2, u3, x, a, p, c, x0, late_a, fail_after, time, stop, no_set_prior;
    long steps, sets, gets;
    int logging;
    int ints[N_INTS];                     /* FAIL_STEP .. TERMINATE_AT */
    double w[3];
    fmi3LogMessage log3;                  /* FMI 3.0's logger, or NULL: FMI 2.0's (cb.logger) */
    void *env3;
} Probe;

static void defaults(Probe *m) {
    m->u1 = m->u2 = m->u3 = m->a = m->p = m->c = m->x0 = m->x = m->time = m->late_a = m->fail_after = 0.0;
    m->stop = m->no_set_prior = -1.0;
    m->steps = m->sets = m->gets = 0;
    int d[N_INTS] = {-1, fmi2Error, -1, -1, fmi2OK, fmi2OK, 0, -1, -1, 0, fmi2OK, 0, -1, -1};
    memcpy(m->ints, d, sizeof d);
    m->w[0] = 1.0, m->w[1] = 2.0, m->w[2] = 3.0;
}

static fmi2Status say(Probe *m, fmi2Status status, const char *fmt, ...) {
    char text[256];
    va_list ap;
    va_start(ap, fmt);
    vsnprintf(text, sizeof text, fmt, ap);
    va_end(ap);
    if (!m->logging || INT(m, QUIET))
        return status;
    for (int after = 0; after < (status > fmi2Warning ? 2 : 1); after++) {
        /* a refusal is followed by an info line, as FMUs go on logging: a host must pick the
         * message of the error, not the last one */
        const char *line = after ? "(the state is kept)" : text;
        fmi2Status level = after ? fmi2OK : status;
        if (m->log3)
            m->log3(m->env3, level, level > fmi2Warning ? "logStatusError" : "logEvents", line);
        else if (m->cb.logger)
            /* the text as the format, no arguments: a host's logger need not format (fmpy's
             * does not), and the text holds no '%' */
            m->cb.logger(m->cb.componentEnvironment, m->name, level, level > fmi2Warning ? "logError" : "logInfo",
                         line);
    }
    return status;
}

static int late(Probe *m) { return m->time >= m->fail_after; }

static double y1(Probe *m) {
    double a = m->a + (late(m) ? m->late_a : 0.0);
    return a * m->u1 + m->p * m->u1 * m->u1 * m->u1 + m->u3 + m->x + m->c;
}

/* A new instance (FMI 2.0's logger cb, or FMI 3.0's log3), or NULL for one named no_instance... */
static Probe *new_probe(const char *name, int logging, const fmi2CallbackFunctions *cb, fmi3LogMessage log3,
                        void *env3) {
    Probe *m = calloc(1, sizeof *m);
    if (!m)
        return NULL;
    if (cb)
        m->cb = *cb;
    m->env3 = env3;
    m->log3 = log3;
    m->logging = logging;
    snprintf(m->name, sizeof m->name, "%s", name ? name : "probe");
    defaults(m);
    if (strncmp(m->name, "no_instance", 11) == 0) {
        if (strstr(m->name, "silently") == NULL)
            say(m, fmi2Error, "instance name %s refused", m->name);
        free(m);
        return NULL;
    }
    return m;
}

EXPORT const char *fmi2GetTypesPlatform(void) { return "default"; }
EXPORT const char *fmi2GetVersion(void) { return "2.0"; }
EXPORT fmi2Status fmi2SetDebugLogging(fmi2Component c, fmi2Boolean on, size_t n, const fmi2String cat[]) {
    return fmi2OK;
}

EXPORT fmi2Component fmi2Instantiate(fmi2String name, fmi2Type type, fmi2String guid, fmi2String location,
                                     const fmi2CallbackFunctions *cb, fmi2Boolean visible, fmi2Boolean logging) {
    if (type != fmi2CoSimulation || !guid || strcmp(guid, "{probe-0001}") != 0)
        return NULL;
    return new_probe(name, logging, cb, NULL, NULL);
}

EXPORT void fmi2FreeInstance(fmi2Component c) { free(c); }

EXPORT fmi2Status fmi2SetupExperiment(fmi2Component c, fmi2Boolean tolDefined, fmi2Real tol, fmi2Real t0,
                                      fmi2Boolean stopDefined, fmi2Real stop) {
    Probe *m = c;
    if (strncmp(m->name, "no_setup", 8) == 0)
        return say(m, fmi2Error, "fmi2SetupExperiment refused for %s", m->name);
    m->time = t0;
    m->stop = stopDefined ? stop : -1.0;
    return fmi2OK;
}

EXPORT fmi2Status fmi2EnterInitializationMode(fmi2Component c) {
    Probe *m = c;
    if (strncmp(m->name, "no_enter", 8) == 0)
        return say(m, fmi2Error, "fmi2EnterInitializationMode refused for %s", m->name);
    return fmi2OK;
}

EXPORT fmi2Status fmi2ExitInitializationMode(fmi2Component c) {
    Probe *m = c;
    m->x = m->x0;
    if (INT(m, INIT_ERROR))
        say(m, fmi2Error, "init_error: an error logged during initialization");
    if (INT(m, EXIT_STATUS) != fmi2OK)
        return say(m, (fmi2Status)INT(m, EXIT_STATUS), "exit_status: initialization refused");
    return fmi2OK;
}

EXPORT fmi2Status fmi2Terminate(fmi2Component c) {
    Probe *m = c;
    if (INT(m, TERMINATE_STATUS) != fmi2OK)
        return say(m, (fmi2Status)INT(m, TERMINATE_STATUS), "terminate_status: fmi2Terminate refused");
    return fmi2OK;
}

EXPORT fmi2Status fmi2Reset(fmi2Component c) {
    Probe *m = c;
    int status = INT(m, RESET_STATUS);
    if (status != fmi2OK)
        return say(m, (fmi2Status)status, "reset_status: reset refused");
    defaults(m);
    return fmi2OK;
}

EXPORT fmi2Status fmi2GetReal(fmi2Component c, const fmi2ValueReference vr[], size_t n, fmi2Real v[]) {
    Probe *m = c;
    if (m->gets++ == INT(m, FAIL_GET))
        return say(m, (fmi2Status)INT(m, FAIL_STATUS), "fail_get: GetReal call %ld refused",
                   m->gets - 1);
    for (size_t i = 0; i < n; i++)
        if ((int)vr[i] == INT(m, FAIL_GET_VR) && late(m))
            return say(m, (fmi2Status)INT(m, FAIL_STATUS), "fail_get_vr: GetReal of %u at t = %g refused", vr[i],
                       m->time);
    for (size_t i = 0; i < n; i++) {
        switch (vr[i]) {
        case U1: v[i] = m->u1; break;
        case U3: v[i] = m->u3; break;
        case STOP: v[i] = m->stop; break;
        case VERSION: v[i] = 1.0; break;
        case X: v[i] = m->x; break;
        case NO_SET_PRIOR: v[i] = m->no_set_prior; break;
        case LATE_A: v[i] = m->late_a; break;
        case FAIL_AFTER: v[i] = m->fail_after; break;
        case U2: v[i] = m->u2; break;
        case Y1: v[i] = y1(m); break;
        case Y2: v[i] = m->x; break;
        case STEPS: v[i] = (double)m->steps; break;
        case SETS: v[i] = (double)m->sets; break;
        case TIME: v[i] = m->time; break;
        case A: v[i] = m->a; break;
        case P: v[i] = m->p; break;
        case C: v[i] = m->c; break;
        case X0: v[i] = m->x0; break;
        default: return say(m, fmi2Error, "GetReal: no Real variable %u", vr[i]);
        }
    }
    return fmi2OK;
}

EXPORT fmi2Status fmi2SetReal(fmi2Component c, const fmi2ValueReference vr[], size_t n, const fmi2Real v[]) {
    Probe *m = c;
    if (m->sets++ == INT(m, FAIL_SET))
        return say(m, (fmi2Status)INT(m, FAIL_STATUS), "fail_set: SetReal call %ld refused",
                   m->sets - 1);
    for (size_t i = 0; i < n; i++)
        if ((int)vr[i] == INT(m, FAIL_SET_VR) && late(m))
            return say(m, (fmi2Status)INT(m, FAIL_STATUS), "fail_set_vr: SetReal of %u at t = %g refused", vr[i],
                       m->time);
    for (size_t i = 0; i < n; i++) {
        switch (vr[i]) {
        case U1: m->u1 = v[i]; break;
        case U3: m->u3 = v[i]; break;
        case LATE_A: m->late_a = v[i]; break;
        case FAIL_AFTER: m->fail_after = v[i]; break;
        case U2: m->u2 = v[i]; break;
        case A: m->a = v[i]; break;
        case P: m->p = v[i]; break;
        case C: m->c = v[i]; break;
        case X0: m->x0 = v[i]; break;
        default: return say(m, fmi2Error, "SetReal: variable %u cannot be set", vr[i]);
        }
    }
    return fmi2OK;
}

EXPORT fmi2Status fmi2GetInteger(fmi2Component c, const fmi2ValueReference vr[], size_t n, fmi2Integer v[]) {
    Probe *m = c;
    for (size_t i = 0; i < n; i++) {
        if (vr[i] < FAIL_STEP || vr[i] > TERMINATE_AT)
            return say(m, fmi2Error, "GetInteger: no Integer variable %u", vr[i]);
        v[i] = m->ints[vr[i] - FAIL_STEP];
    }
    return fmi2OK;
}

EXPORT fmi2Status fmi2SetInteger(fmi2Component c, const fmi2ValueReference vr[], size_t n, const fmi2Integer v[]) {
    Probe *m = c;
    for (size_t i = 0; i < n; i++) {
        if (vr[i] < FAIL_STEP || vr[i] > TERMINATE_AT)
            return say(m, fmi2Error, "SetInteger: no Integer variable %u", vr[i]);
        m->ints[vr[i] - FAIL_STEP] = v[i];
    }
    return fmi2OK;
}

EXPORT fmi2Status fmi2DoStep(fmi2Component c, fmi2Real t, fmi2Real h, fmi2Boolean noSetPrior) {
    Probe *m = c;
    if (noSetPrior != 0 && noSetPrior != 1)
        return say(m, fmi2Error, "noSetFMUStatePriorToCurrentPoint = %d is not an fmi2Boolean", noSetPrior);
    m->no_set_prior = noSetPrior;
    if (fabs(t - m->time) > 1e-12 * (1.0 + fabs(t)))
        return say(m, fmi2Error, "doStep from t = %.17g, but the FMU is at %.17g", t, m->time);
    if (m->steps == INT(m, FAIL_STEP)) {
        fmi2Status status = (fmi2Status)INT(m, FAIL_STATUS);
        if (status > fmi2Warning) {
            m->steps++;
            return say(m, status, "fail_step: doStep %ld at t = %g refused", m->steps - 1, t);
        }
        say(m, status, "fail_step: doStep %ld at t = %g with a warning", m->steps, t);   /* and done */
    }
    m->steps++;
    m->x += h * m->u2;
    m->time = t + h;
    if (INT(m, LOG_STEPS))
        say(m, fmi2OK, "doStep %ld done \xff", m->steps - 1);     /* not UTF-8: a host decodes it */
    return fmi2OK;
}

static fmi2Status unsupported(fmi2Component c, const char *what) {
    return say(c, fmi2Error, "%s is not supported", what);
}

EXPORT fmi2Status fmi2GetBoolean(fmi2Component c, const fmi2ValueReference vr[], size_t n, fmi2Boolean v[]) {
    return unsupported(c, "fmi2GetBoolean");
}
EXPORT fmi2Status fmi2SetBoolean(fmi2Component c, const fmi2ValueReference vr[], size_t n, const fmi2Boolean v[]) {
    return unsupported(c, "fmi2SetBoolean");
}
EXPORT fmi2Status fmi2GetString(fmi2Component c, const fmi2ValueReference vr[], size_t n, fmi2String v[]) {
    return unsupported(c, "fmi2GetString");
}
EXPORT fmi2Status fmi2SetString(fmi2Component c, const fmi2ValueReference vr[], size_t n, const fmi2String v[]) {
    return unsupported(c, "fmi2SetString");
}
EXPORT fmi2Status fmi2GetFMUstate(fmi2Component c, fmi2FMUstate *s) { return unsupported(c, "fmi2GetFMUstate"); }
EXPORT fmi2Status fmi2SetFMUstate(fmi2Component c, fmi2FMUstate s) { return unsupported(c, "fmi2SetFMUstate"); }
EXPORT fmi2Status fmi2FreeFMUstate(fmi2Component c, fmi2FMUstate *s) { return unsupported(c, "fmi2FreeFMUstate"); }
EXPORT fmi2Status fmi2SerializedFMUstateSize(fmi2Component c, fmi2FMUstate s, size_t *n) {
    return unsupported(c, "fmi2SerializedFMUstateSize");
}
EXPORT fmi2Status fmi2SerializeFMUstate(fmi2Component c, fmi2FMUstate s, fmi2Byte b[], size_t n) {
    return unsupported(c, "fmi2SerializeFMUstate");
}
EXPORT fmi2Status fmi2DeSerializeFMUstate(fmi2Component c, const fmi2Byte b[], size_t n, fmi2FMUstate *s) {
    return unsupported(c, "fmi2DeSerializeFMUstate");
}
EXPORT fmi2Status fmi2GetDirectionalDerivative(fmi2Component c, const fmi2ValueReference u[], size_t nu,
                                               const fmi2ValueReference z[], size_t nz, const fmi2Real dv[],
                                               fmi2Real dz[]) {
    return unsupported(c, "fmi2GetDirectionalDerivative");
}
EXPORT fmi2Status fmi2SetRealInputDerivatives(fmi2Component c, const fmi2ValueReference vr[], size_t n,
                                              const fmi2Integer order[], const fmi2Real v[]) {
    return unsupported(c, "fmi2SetRealInputDerivatives");
}
EXPORT fmi2Status fmi2GetRealOutputDerivatives(fmi2Component c, const fmi2ValueReference vr[], size_t n,
                                               const fmi2Integer order[], fmi2Real v[]) {
    return unsupported(c, "fmi2GetRealOutputDerivatives");
}
EXPORT fmi2Status fmi2CancelStep(fmi2Component c) { return unsupported(c, "fmi2CancelStep"); }
EXPORT fmi2Status fmi2GetStatus(fmi2Component c, const fmi2StatusKind s, fmi2Status *v) {
    return unsupported(c, "fmi2GetStatus");
}
EXPORT fmi2Status fmi2GetRealStatus(fmi2Component c, const fmi2StatusKind s, fmi2Real *v) {
    return unsupported(c, "fmi2GetRealStatus");
}
EXPORT fmi2Status fmi2GetIntegerStatus(fmi2Component c, const fmi2StatusKind s, fmi2Integer *v) {
    return unsupported(c, "fmi2GetIntegerStatus");
}
EXPORT fmi2Status fmi2GetBooleanStatus(fmi2Component c, const fmi2StatusKind s, fmi2Boolean *v) {
    return unsupported(c, "fmi2GetBooleanStatus");
}
EXPORT fmi2Status fmi2GetStringStatus(fmi2Component c, const fmi2StatusKind s, fmi2String *v) {
    return unsupported(c, "fmi2GetStringStatus");
}

/* -- FMI 3.0 co-simulation: the same model (the arrays w and v besides), the same refusals;
 * early_at / terminate_at: the n-th doStep returns early at t + h/2 / asks to terminate -- */

typedef void *fmi3Instance;

static size_t elements3(fmi2ValueReference vr) { return vr == W ? 3 : vr == V ? 2 : 1; }

EXPORT const char *fmi3GetVersion(void) { return "3.0"; }
EXPORT int fmi3SetDebugLogging(fmi3Instance c, bool on, size_t n, const char *const cat[]) { return fmi2OK; }

EXPORT fmi3Instance fmi3InstantiateCoSimulation(const char *name, const char *token, const char *resources,
                                                bool visible, bool logging, bool eventModeUsed,
                                                bool earlyReturnAllowed, const uint32_t required[], size_t nRequired,
                                                void *env, fmi3LogMessage log, void *intermediateUpdate) {
    if (!token || strcmp(token, "{probe-0001}") != 0)
        return NULL;
    return new_probe(name, logging, NULL, log, env);
}

EXPORT void fmi3FreeInstance(fmi3Instance c) { fmi2FreeInstance(c); }

EXPORT int fmi3EnterInitializationMode(fmi3Instance c, bool tolDefined, double tol, double t0, bool stopDefined,
                                       double stop) {
    int status = fmi2SetupExperiment(c, tolDefined, tol, t0, stopDefined, stop);
    return status != fmi2OK ? status : (int)fmi2EnterInitializationMode(c);
}

EXPORT int fmi3ExitInitializationMode(fmi3Instance c) { return fmi2ExitInitializationMode(c); }
EXPORT int fmi3Terminate(fmi3Instance c) { return fmi2Terminate(c); }
EXPORT int fmi3Reset(fmi3Instance c) { return fmi2Reset(c); }

EXPORT int fmi3GetFloat64(fmi3Instance c, const uint32_t vr[], size_t n, double v[], size_t nValues) {
    Probe *m = c;
    size_t k = 0;
    for (size_t i = 0; i < n; i++) {
        if (k + elements3(vr[i]) > nValues)
            return say(m, fmi2Error, "fmi3GetFloat64: nValues = %zu is too few", nValues);
        if (vr[i] == W) {
            memcpy(v + k, m->w, sizeof m->w);
            k += 3;
        } else if (vr[i] == V) {
            v[k++] = m->x;
            v[k++] = y1(m);
        } else if (vr[i] == 1000) {             /* the independent variable */
            v[k++] = m->time;
        } else {
            int status = fmi2GetReal(c, &vr[i], 1, v + k++);
            if (status > fmi2Warning)
                return status;
        }
    }
    return k == nValues ? fmi2OK : say(m, fmi2Error, "fmi3GetFloat64: nValues = %zu, the variables have %zu",
                                       nValues, k);
}

EXPORT int fmi3SetFloat64(fmi3Instance c, const uint32_t vr[], size_t n, const double v[], size_t nValues) {
    Probe *m = c;
    size_t k = 0;
    int worst = fmi2OK;                   /* a warning of one variable is the call's */
    for (size_t i = 0; i < n; i++) {
        if (k + elements3(vr[i]) > nValues)
            return say(m, fmi2Error, "fmi3SetFloat64: nValues = %zu is too few", nValues);
        if (vr[i] == W) {
            memcpy(m->w, v + k, sizeof m->w);
            k += 3;
        } else if (vr[i] == V) {
            return say(m, fmi2Error, "fmi3SetFloat64: v is an output");
        } else {
            int status = fmi2SetReal(c, &vr[i], 1, v + k++);
            if (status > fmi2Warning)
                return status;
            worst = status > worst ? status : worst;
        }
    }
    return worst;
}

EXPORT int fmi3GetInt32(fmi3Instance c, const uint32_t vr[], size_t n, int32_t v[], size_t nValues) {
    return fmi2GetInteger(c, vr, n, v);
}

EXPORT int fmi3SetInt32(fmi3Instance c, const uint32_t vr[], size_t n, const int32_t v[], size_t nValues) {
    return fmi2SetInteger(c, vr, n, v);
}

EXPORT int fmi3DoStep(fmi3Instance c, double t, double h, bool noSetPrior, bool *eventHandlingNeeded,
                      bool *terminateSimulation, bool *earlyReturn, double *lastSuccessfulTime) {
    Probe *m = c;
    long n = m->steps;
    *eventHandlingNeeded = *terminateSimulation = *earlyReturn = false;
    *lastSuccessfulTime = t;
    if (n == INT(m, TERMINATE_AT)) {
        m->steps++;
        *terminateSimulation = true;
        return fmi2OK;
    }
    int status = fmi2DoStep(c, t, n == INT(m, EARLY_AT) ? h / 2 : h, noSetPrior ? 1 : 0);
    if (status <= fmi2Warning) {
        *lastSuccessfulTime = m->time;
        *earlyReturn = n == INT(m, EARLY_AT);
    }
    return status;
}

/* fmpy binds every function of the FMI 3.0 API when it loads a binary: the rest are here for
 * that alone (the master never calls them on a co-simulation FMU) and return fmi3Error. */
#define UNSUPPORTED3(name) EXPORT int name(void) { return fmi2Error; }
UNSUPPORTED3(fmi3ActivateModelPartition) UNSUPPORTED3(fmi3CompletedIntegratorStep)
UNSUPPORTED3(fmi3DeserializeFMUState) UNSUPPORTED3(fmi3EnterConfigurationMode)
UNSUPPORTED3(fmi3EnterContinuousTimeMode) UNSUPPORTED3(fmi3EnterEventMode) UNSUPPORTED3(fmi3EnterStepMode)
UNSUPPORTED3(fmi3EvaluateDiscreteStates) UNSUPPORTED3(fmi3ExitConfigurationMode) UNSUPPORTED3(fmi3FreeFMUState)
UNSUPPORTED3(fmi3GetAdjointDerivative) UNSUPPORTED3(fmi3GetBinary) UNSUPPORTED3(fmi3GetBoolean)
UNSUPPORTED3(fmi3GetClock) UNSUPPORTED3(fmi3GetContinuousStateDerivatives) UNSUPPORTED3(fmi3GetContinuousStates)
UNSUPPORTED3(fmi3GetDirectionalDerivative) UNSUPPORTED3(fmi3GetEventIndicators) UNSUPPORTED3(fmi3GetFMUState)
UNSUPPORTED3(fmi3GetFloat32) UNSUPPORTED3(fmi3GetInt16) UNSUPPORTED3(fmi3GetInt64) UNSUPPORTED3(fmi3GetInt8)
UNSUPPORTED3(fmi3GetIntervalDecimal) UNSUPPORTED3(fmi3GetIntervalFraction)
UNSUPPORTED3(fmi3GetNominalsOfContinuousStates) UNSUPPORTED3(fmi3GetNumberOfContinuousStates)
UNSUPPORTED3(fmi3GetNumberOfEventIndicators) UNSUPPORTED3(fmi3GetNumberOfVariableDependencies)
UNSUPPORTED3(fmi3GetOutputDerivatives) UNSUPPORTED3(fmi3GetShiftDecimal) UNSUPPORTED3(fmi3GetShiftFraction)
UNSUPPORTED3(fmi3GetString) UNSUPPORTED3(fmi3GetUInt16) UNSUPPORTED3(fmi3GetUInt32) UNSUPPORTED3(fmi3GetUInt64)
UNSUPPORTED3(fmi3GetUInt8) UNSUPPORTED3(fmi3GetVariableDependencies) UNSUPPORTED3(fmi3SerializeFMUState)
UNSUPPORTED3(fmi3SerializedFMUStateSize) UNSUPPORTED3(fmi3SetBinary) UNSUPPORTED3(fmi3SetBoolean)
UNSUPPORTED3(fmi3SetClock) UNSUPPORTED3(fmi3SetContinuousStates) UNSUPPORTED3(fmi3SetFMUState)
UNSUPPORTED3(fmi3SetFloat32) UNSUPPORTED3(fmi3SetInt16) UNSUPPORTED3(fmi3SetInt64) UNSUPPORTED3(fmi3SetInt8)
UNSUPPORTED3(fmi3SetIntervalDecimal) UNSUPPORTED3(fmi3SetIntervalFraction) UNSUPPORTED3(fmi3SetShiftDecimal)
UNSUPPORTED3(fmi3SetShiftFraction) UNSUPPORTED3(fmi3SetString) UNSUPPORTED3(fmi3SetTime)
UNSUPPORTED3(fmi3SetUInt16) UNSUPPORTED3(fmi3SetUInt32) UNSUPPORTED3(fmi3SetUInt64) UNSUPPORTED3(fmi3SetUInt8)
UNSUPPORTED3(fmi3UpdateDiscreteStates) UNSUPPORTED3(fmi3InstantiateModelExchange)
UNSUPPORTED3(fmi3InstantiateScheduledExecution)
