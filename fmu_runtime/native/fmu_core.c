/*
 * The native FMUs' core (fmu_core.h): the FMI calls of both FMUs, once, for FMI 2.0
 * and 3.0, over the variable table of one FMU (nnhfc_model.h, generated) and the
 * kernels of the Python core compiled into the same library. It is the C side of
 * fmu_runtime/slave.py (ArraySlave) and the two adapters, call for call: the same
 * statuses and the same one-line messages, so both flavours of an FMU behave alike.
 *
 * C here is the FMI layer and the tables: the state machine as masks, values by
 * value reference, parameter checks by kind, messages, FMU states, the weights
 * files. Every number the models compute comes from a kernel (nnhfc_model.h).
 */
#define _POSIX_C_SOURCE 200809L
#include "fmu_core.h"
#include "nnhfc_layout.h"   /* generated: the kernels' slots and statuses by name */

#include <errno.h>
#include <float.h>
#include <math.h>
#include <stdarg.h>
#include <stdint.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <sys/stat.h>

#ifdef _WIN32
#include <windows.h>
#else
#include <time.h>
#include <unistd.h>
#endif

#define M (&nnhfc_model)

/* the time bound of one step (fmu_runtime.slave: STEP_SECONDS, NATIVE_SUBSTEP_SECONDS) */
#define STEP_SECONDS 0.25
#define NATIVE_SUBSTEP_SECONDS 2e-5
/* plant_models.integrators: MAX_SUBSTEPS, TIME_TOL */
#define MAX_SUBSTEPS 1000000.0
#define TIME_TOL 1e-9
/* fmu_controller.weights.MAX_BYTES */
#define WEIGHTS_MAX_BYTES (16 * 1024 * 1024)
#define STATE_MAGIC "NNHFCST"
#define STATE_VERSION 1u

struct Snapshot {
    struct Snapshot *next;     /* the library's live snapshots (any instance of this FMU may set one) */
    const Instance *owner;     /* the instance that made it: freed with it if the host did not */
    int state, initialized, terminated, has_core;
    double time;
    char *error;
    double *P, *u, *x;
    char **S;
};

struct Instance {
    char *name;
    int fmi;
    core_logger log;
    void *env;
    int loggingOn;
    size_t ncat;
    char **cats;
    int state;
    int initialized, terminated, has_core, outputs_valid, nonfinite;
    double time;
    char *error;               /* an initialization error: sticks until a reset or a state restore */
    double *P, *u, *y, *x, *cfg, *ref, *lamd, *ext, *info, *work, *kwork;
    char **S;
    char **strout;             /* what the last fmi2GetString returned (valid until the next) */
    size_t nstrout;
    double cost;               /* seconds per native sub-step (measured, averaged) */
    unsigned long long steps;  /* fmi2DoStep calls that stepped: which ones measure the cost */
    double *ptrs[CTRL_PTR_COUNT > PLANT_PTR_COUNT ? CTRL_PTR_COUNT : PLANT_PTR_COUNT];
    /* the Real variables by value reference (realSlots; NULL: the general path only) */
    const double **rslot;      /* where each one's value is */
    unsigned char *rkind;      /* RK_NONE .. RK_INPUT */
};

/* what fmi2GetReal and fmi2SetReal may do with a value reference on their short path:
 * nothing (another type, a local, or no such variable: the general path says why), read it,
 * read it once the outputs are computed, or read and set it */
enum { RK_NONE = 0, RK_READ = 1, RK_OUTPUT = 2, RK_INPUT = 3 };

/* The live snapshots of this library, shared by its instances (an FMU state may be set
 * into another instance of the same FMU), behind a spin lock: the critical sections are
 * a few pointer moves. A pointer that is not in the list is refused, never dereferenced. */
static Snapshot *snapshots = NULL;
static volatile int snapshotLock = 0;

static void lockSnapshots(void) { while (__sync_lock_test_and_set(&snapshotLock, 1)) { } }
static void unlockSnapshots(void) { __sync_lock_release(&snapshotLock); }

/* an error status: the instance is in state Error (FMI 2.0, section 4.2.4) */
static int failed(Instance *c)
{
    if (c->state != S_FATAL) c->state = S_ERROR;
    return ST_ERROR;
}

/* ------------------------------------------------------------------ text */

static char *dupstr(const char *s)
{
    if (!s) s = "";
    size_t n = strlen(s) + 1;
    char *d = (char *)malloc(n);
    if (d) memcpy(d, s, n);
    return d;
}

/* Python's repr of a float: the shortest digits that read back the same, in fixed
 * notation for exponents -4..15 and with ".0" for integers, else d.ddde+XX */
static void reprf(char *out, size_t n, double v)
{
    if (isnan(v)) { snprintf(out, n, "nan"); return; }
    if (isinf(v)) { snprintf(out, n, v < 0 ? "-inf" : "inf"); return; }
    if (v == 0.0) { snprintf(out, n, signbit(v) ? "-0.0" : "0.0"); return; }
    char buf[64];
    int prec;
    for (prec = 1; prec <= 17; prec++) {
        snprintf(buf, sizeof buf, "%.*e", prec - 1, v);
        if (strtod(buf, NULL) == v) break;
    }
    /* buf: [-]d.ddde[+-]XX */
    char digits[32];
    int nd = 0, neg = buf[0] == '-';
    const char *p = buf + neg;
    for (; *p && *p != 'e'; p++)
        if (*p != '.') digits[nd++] = *p;
    digits[nd] = '\0';
    int exp = atoi(p + 1);
    while (nd > 1 && digits[nd - 1] == '0') digits[--nd] = '\0';
    char res[64];
    size_t k = 0;
    if (neg) res[k++] = '-';
    if (exp >= -4 && exp < 16) {
        if (exp < 0) {
            res[k++] = '0';
            res[k++] = '.';
            for (int i = 0; i < -exp - 1; i++) res[k++] = '0';
            for (int i = 0; i < nd; i++) res[k++] = digits[i];
        } else {
            for (int i = 0; i <= exp; i++) res[k++] = i < nd ? digits[i] : '0';
            res[k++] = '.';
            if (nd > exp + 1) for (int i = exp + 1; i < nd; i++) res[k++] = digits[i];
            else res[k++] = '0';
        }
        res[k] = '\0';
    } else {
        res[k++] = digits[0];
        if (nd > 1) {
            res[k++] = '.';
            for (int i = 1; i < nd; i++) res[k++] = digits[i];
        }
        res[k] = '\0';
        snprintf(res + k, sizeof res - k, "e%c%02d", exp < 0 ? '-' : '+', exp < 0 ? -exp : exp);
    }
    snprintf(out, n, "%s", res);
}

/* plant_models.surfaces.outside_text: c to 6 digits, or every digit where 6 would round it
 * into [-1, 1] */
static void outsideText(char *out, size_t n, double c)
{
    snprintf(out, n, "%.6g", c);
    double back = strtod(out, NULL);
    if (back >= -1.0 && back <= 1.0) reprf(out, n, c);
}

/* Python's repr of a str: single quotes, backslash escapes (the text cut at 200 bytes) */
static void reprs(char *out, size_t n, const char *s)
{
    size_t k = 0;
    if (n < 8) { if (n) *out = '\0'; return; }
    int dq = strchr(s, '\'') && !strchr(s, '"');
    char q = dq ? '"' : '\'';
    out[k++] = q;
    size_t i = 0;
    for (; s[i] && k + 8 < n && i < 200; i++) {
        unsigned char ch = (unsigned char)s[i];
        if (ch == '\\' || ch == (unsigned char)q) { out[k++] = '\\'; out[k++] = (char)ch; }
        else if (ch == '\n') { out[k++] = '\\'; out[k++] = 'n'; }
        else if (ch == '\t') { out[k++] = '\\'; out[k++] = 't'; }
        else if (ch < 32) k += (size_t)snprintf(out + k, n - k, "\\x%02x", ch);
        else out[k++] = (char)ch;
    }
    if (s[i]) { memcpy(out + k, "...", 3); k += 3; }
    out[k++] = q;
    out[k] = '\0';
}

/* numpy's array2string(q, precision=6) for a few finite floats: '[1.5]', '[0.3 0.6 0.4]' */
static void reprarr(char *out, size_t n, const double *v, int len)
{
    char items[16][40];
    int frac[16], maxfrac = 0;
    if (len > 16) len = 16;
    for (int i = 0; i < len; i++) {
        snprintf(items[i], sizeof items[i], "%.6f", v[i]);
        char *dot = strchr(items[i], '.');
        size_t l = strlen(items[i]);
        while (l > 0 && items[i][l - 1] == '0') items[i][--l] = '\0';
        frac[i] = dot ? (int)(strlen(dot) - 1) : 0;
        if (frac[i] > maxfrac) maxfrac = frac[i];
    }
    size_t k = 0;
    out[k++] = '[';
    for (int i = 0; i < len && k + 48 < n; i++) {
        if (i) out[k++] = ' ';
        k += (size_t)snprintf(out + k, n - k, "%s", items[i]);
        if (i < len - 1) for (int j = frac[i]; j < maxfrac; j++) out[k++] = ' ';
    }
    out[k++] = ']';
    out[k] = '\0';
}

/* ---------------------------------------------------------------- logging */

static int categoryEnabled(const Instance *c, const char *category)
{
    if (!c->loggingOn) return 0;
    if (c->ncat == 0) return 1;
    for (size_t i = 0; i < c->ncat; i++)
        if (category && strcmp(c->cats[i], category) == 0) return 1;
    return 0;
}

/* FMI 2.0's names in a message become FMI 3.0's in an FMI 3.0 FMU (fmu_runtime.slave.fmi3_names) */
static const char *const FMI3_NAMES[][2] = {
    {"GetReal", "GetFloat64"}, {"SetReal", "SetFloat64"}, {"GetInteger", "GetInt32"},
    {"SetInteger", "SetInt32"}, {"GetFMUstate", "GetFMUState"}, {"SetFMUstate", "SetFMUState"},
    {"FreeFMUstate", "FreeFMUState"}, {"SerializeFMUstate", "SerializeFMUState"},
    {"DeSerializeFMUstate", "DeserializeFMUState"}, {"SetupExperiment", "EnterInitializationMode"},
    {"Instantiate", "InstantiateCoSimulation"}, {"SerializedFMUstateSize", "SerializedFMUStateSize"}};

static void fmi3Names(char *msg, size_t n)
{
    char out[NNHFC_MAX_MESSAGE + 64];
    size_t k = 0;
    for (const char *p = msg; *p && k + 40 < sizeof out;) {
        if (strncmp(p, "fmi2", 4) == 0 && p[4] >= 'A' && p[4] <= 'Z') {
            const char *w = p + 4;
            size_t wl = 0;
            while ((w[wl] >= 'A' && w[wl] <= 'Z') || (w[wl] >= 'a' && w[wl] <= 'z')) wl++;
            const char *rep = NULL;
            for (size_t i = 0; i < sizeof FMI3_NAMES / sizeof FMI3_NAMES[0]; i++)
                if (strlen(FMI3_NAMES[i][0]) == wl && strncmp(w, FMI3_NAMES[i][0], wl) == 0) rep = FMI3_NAMES[i][1];
            k += (size_t)snprintf(out + k, sizeof out - k, "fmi3%.*s", (int)(rep ? strlen(rep) : wl), rep ? rep : w);
            p = w + wl;
        } else {
            out[k++] = *p++;
        }
    }
    out[k] = '\0';
    snprintf(msg, n, "%s", out);
}

void core_log(const Instance *c, int status, const char *category, const char *fmt, ...)
{
    if (!c || !c->log) return;
    if (status == ST_OK && !categoryEnabled(c, category)) return;
    char msg[NNHFC_MAX_MESSAGE + 64];
    va_list ap;
    va_start(ap, fmt);
    int len = vsnprintf(msg, NNHFC_MAX_MESSAGE + 1, fmt, ap);
    va_end(ap);
    if (len > NNHFC_MAX_MESSAGE) strcpy(msg + NNHFC_MAX_MESSAGE - 10, " [... cut]");
    if (c->fmi == 3) fmi3Names(msg, sizeof msg);
    c->log(c->env, c->name, status, category ? category : "", msg);
}

#define LOG_ERROR(c, ...) core_log(c, ST_ERROR, "logStatusError", __VA_ARGS__)
#define LOG_DISCARD(c, ...) core_log(c, ST_DISCARD, "logStatusDiscard", __VA_ARGS__)
#define LOG_WARNING(c, ...) core_log(c, ST_WARNING, "logStatusWarning", __VA_ARGS__)

static void fail(Instance *c, const char *msg, int recoverable)
{
    LOG_ERROR(c, "%s", msg);
    if (!recoverable && !c->error) c->error = dupstr(msg);
}

/* ---------------------------------------------------------- state machine */

const char *core_state_name(const Instance *c, int state)
{
    if (c && c->fmi == 3) {
        switch (state) {
        case S_INSTANTIATED: return "Instantiated";
        case S_INIT: return "InitializationMode";
        case S_STEP_COMPLETE: return "StepMode";
        case S_STEP_FAILED: return "StepMode after fmi3Discard";
        case S_TERMINATED: return "Terminated";
        case S_ERROR: return "Error";
        case S_CONFIG: return "ConfigurationMode";
        default: return "Fatal";
        }
    }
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

int core_state(const Instance *c) { return c->state; }

double core_time(const Instance *c) { return c->time; }

/* A call the current state does not allow: logged, fmi2Error, and the instance is in
 * state Error (the Reference FMUs' rule); 1 if allowed. */
int core_allowed(Instance *c, const char *fn, int states)
{
    if (c->state & states) return 1;
    char list[256] = "";
    for (int bit = S_INSTANTIATED; bit <= S_CONFIG; bit <<= 1)
        if ((states & bit) && bit != S_FATAL) {
            if (*list) strncat(list, ", ", sizeof list - strlen(list) - 1);
            strncat(list, core_state_name(c, bit), sizeof list - strlen(list) - 1);
        }
    if (c->state == S_FATAL)
        LOG_ERROR(c, "%s: not allowed after fmi2Fatal (only fmi2FreeInstance)", fn);   /* fmi3 in FMI 3.0 */
    else
        LOG_ERROR(c, "%s: not allowed in state %s (only in %s)", fn, core_state_name(c, c->state),
                  *list ? list : "no state: it is not provided");
    if (c->state != S_FATAL) c->state = S_ERROR;
    return 0;
}

void core_enter_error(Instance *c)
{
    if (c->state != S_FATAL) c->state = S_ERROR;
}

#define ALLOW(fn, states) \
    if (!core_allowed(c, fn, states)) return c->state == S_FATAL ? ST_FATAL : ST_ERROR

/* ------------------------------------------------------------ instances */

static const Var *findVar(unsigned vr)
{
    /* pythonfmu numbers the variables 0, 1, ... in the table's order: then vr is the index */
    if (vr < (unsigned)M->nvars && M->vars[vr].vr == vr) return &M->vars[vr];
    int lo = 0, hi = M->nvars - 1;
    while (lo <= hi) {
        int mid = (lo + hi) / 2;
        if (M->vars[mid].vr == vr) return &M->vars[mid];
        if (M->vars[mid].vr < vr) lo = mid + 1;
        else hi = mid - 1;
    }
    return NULL;
}

static void startValues(Instance *c)
{
    for (int i = 0; i < M->nvars; i++) {
        const Var *v = &M->vars[i];
        if (v->role == R_PARAM) {
            c->P[v->index] = v->start;
            if (v->sindex >= 0) {
                free(c->S[v->sindex]);
                c->S[v->sindex] = dupstr(v->sstart);
            }
        } else if (v->role == R_INPUT) {
            c->u[v->index] = v->start;
        }
    }
    for (int i = 0; i < M->ny; i++) c->y[i] = NAN;
    c->time = 0.0;
    c->initialized = c->terminated = c->has_core = c->outputs_valid = 0;
    c->nonfinite = 0;
    free(c->error);
    c->error = NULL;
    c->cost = NATIVE_SUBSTEP_SECONDS;
    c->steps = 0;
}

static void setupPointers(Instance *c)
{
    double **p = c->ptrs;
    if (M->kind == MODEL_CONTROLLER) {
        int ext = c->P[M->external_index] != 0.0;
        p[CTRL_PTR_CFG] = c->cfg; p[CTRL_PTR_TIME] = &c->time; p[CTRL_PTR_STATE] = c->x;
        p[CTRL_PTR_Q] = c->u; p[CTRL_PTR_DQ] = c->u + M->n; p[CTRL_PTR_LAMBDA] = c->u + 2 * M->n;
        p[CTRL_PTR_LAMBDA_D] = ext ? c->u + M->lambda_ref_start : c->lamd;
        p[CTRL_PTR_REF] = ext ? c->ext : c->ref;
        p[CTRL_PTR_OUTPUTS] = c->y;
        p[CTRL_PTR_Q1_REF] = c->u + M->q1_ref_start; p[CTRL_PTR_DQ1_REF] = c->u + M->dq1_ref_start;
        p[CTRL_PTR_DDQ1_REF] = c->u + M->ddq1_ref_start;
        p[CTRL_PTR_WORK] = c->kwork;
    } else {
        p[PLANT_PTR_CFG] = c->cfg; p[PLANT_PTR_TIME] = &c->time; p[PLANT_PTR_STATE] = c->x;
        p[PLANT_PTR_TAU] = c->u; p[PLANT_PTR_TAU_D] = c->u + M->n; p[PLANT_PTR_OUTPUTS] = c->y;
        p[PLANT_PTR_INFO] = c->info; p[PLANT_PTR_WORK] = c->kwork;
    }
}

/*
 * The Real variables of the table as two arrays by value reference: the slot of each one's
 * value (P, u, y, or a constant's start; the instance's arrays never move) and what a get or
 * a set may do with it. With them, fmi2GetReal and fmi2SetReal of the variables a master
 * exchanges every step (inputs, outputs, parameters) check and copy each value in a few
 * instructions (core_get, core_set); anything else takes the general path. Only for a table
 * numbered 0, 1, ... (value reference = index, as native_model.py writes it); else, or out
 * of memory, the arrays stay NULL and every call takes the general path.
 */
static void realSlots(Instance *c)
{
    for (int i = 0; i < M->nvars; i++)
        if (M->vars[i].vr != (unsigned)i) return;
    c->rslot = (const double **)calloc((size_t)M->nvars + 1, sizeof(double *));
    c->rkind = (unsigned char *)calloc((size_t)M->nvars + 1, 1);
    if (!c->rslot || !c->rkind) {
        free(c->rslot); free(c->rkind);
        c->rslot = NULL; c->rkind = NULL;
        return;
    }
    for (int i = 0; i < M->nvars; i++) {
        const Var *v = &M->vars[i];
        if (v->type != T_REAL) continue;
        switch (v->role) {
        case R_PARAM: c->rslot[i] = &c->P[v->index]; c->rkind[i] = RK_READ; break;
        case R_CONST: c->rslot[i] = &v->start; c->rkind[i] = RK_READ; break;
        case R_OUTPUT: c->rslot[i] = &c->y[v->index]; c->rkind[i] = RK_OUTPUT; break;
        case R_INPUT: c->rslot[i] = &c->u[v->index]; c->rkind[i] = RK_INPUT; break;
        case R_LOCAL: break;    /* the weights: read from the core, which may not exist yet */
        }
    }
}

Instance *core_instantiate(const char *name, const char *token, int fmi, core_logger log, void *env,
                           int loggingOn)
{
    Instance *c = (Instance *)calloc(1, sizeof(Instance));
    if (!c) return NULL;
    c->name = dupstr(name ? name : "");
    c->fmi = fmi;
    c->log = log;
    c->env = env;
    c->loggingOn = loggingOn;
    c->state = S_INSTANTIATED;
    if (token && *token && strcmp(token, M->guid) != 0) {
        LOG_ERROR(c, "fmi2Instantiate: the GUID %s is not this FMU's (%s): its modelDescription.xml "
                     "and its binary are of different builds", token, M->guid);
        core_free(c);
        return NULL;
    }
    c->P = (double *)calloc((size_t)M->nP + 1, sizeof(double));
    c->S = (char **)calloc((size_t)M->nS + 1, sizeof(char *));
    c->strout = NULL;
    c->u = (double *)calloc((size_t)M->nu + 1, sizeof(double));
    c->y = (double *)calloc((size_t)M->ny + 1, sizeof(double));
    c->x = (double *)calloc((size_t)M->nx + 1, sizeof(double));
    c->cfg = (double *)calloc((size_t)M->ncfg + 1, sizeof(double));
    c->ref = (double *)calloc(3 * (size_t)M->p + 1, sizeof(double));
    c->ext = (double *)calloc(3 * (size_t)M->p + 1, sizeof(double));
    c->lamd = (double *)calloc((size_t)M->m + 1, sizeof(double));
    c->info = (double *)calloc((size_t)M->n + 4, sizeof(double));
    c->work = (double *)calloc((size_t)M->nx + 1, sizeof(double));
    c->kwork = (double *)calloc((size_t)M->nwork + 1, sizeof(double));
    if (!c->P || !c->S || !c->u || !c->y || !c->x || !c->cfg || !c->ref || !c->ext || !c->lamd
        || !c->info || !c->work || !c->kwork) {
        LOG_ERROR(c, "fmi2Instantiate: out of memory");
        core_free(c);
        return NULL;
    }
    startValues(c);
    realSlots(c);
    return c;
}

static void freeSnapshot(Snapshot *s);

void core_free(Instance *c)
{
    if (!c) return;
    lockSnapshots();
    for (Snapshot **pp = &snapshots; *pp;) {
        Snapshot *s = *pp;
        if (s->owner == c) {
            *pp = s->next;
            freeSnapshot(s);
        } else {
            pp = &s->next;
        }
    }
    unlockSnapshots();
    for (int i = 0; i < M->nS && c->S; i++) free(c->S[i]);
    for (size_t i = 0; i < c->nstrout; i++) free(c->strout[i]);
    for (size_t i = 0; i < c->ncat; i++) free(c->cats[i]);
    free(c->cats);
    free(c->S); free(c->strout); free(c->P); free(c->u); free(c->y); free(c->x); free(c->cfg);
    free(c->ref); free(c->ext); free(c->lamd); free(c->info); free(c->work); free(c->kwork);
    free(c->rslot); free(c->rkind);
    free(c->error);
    free(c->name);
    free(c);
}

int core_set_debug_logging(Instance *c, const char *fn, int on, size_t n, const char *const cats[])
{
    ALLOW(fn, ANY_BUT_FATAL);
    for (size_t i = 0; i < c->ncat; i++) free(c->cats[i]);
    free(c->cats);
    c->cats = NULL;
    c->ncat = 0;
    c->loggingOn = on;
    if (n > 0 && cats) {
        if (n > 64) n = 64;
        c->cats = (char **)calloc(n, sizeof(char *));
        if (!c->cats) return ST_ERROR;
        for (size_t i = 0; i < n; i++) c->cats[i] = dupstr(cats[i]);
        c->ncat = n;
    }
    return ST_OK;
}

/* ------------------------------------------------------ parameter checks */

/* the value of a parameter as Python's repr shows it in a message */
static void paramRepr(const Instance *c, const Var *v, char *out, size_t n)
{
    double x = c->P[v->index];
    switch (v->type) {
    case T_REAL: reprf(out, n, x); break;
    case T_INTEGER: snprintf(out, n, "%d", (int)x); break;
    case T_BOOLEAN: snprintf(out, n, "%s", x != 0.0 ? "True" : "False"); break;
    default: reprs(out, n, v->sindex >= 0 && c->S[v->sindex] ? c->S[v->sindex] : ""); break;
    }
}

/* ParameterSet._check: why the value of v is refused, or NULL */
static const char *checkValue(const Instance *c, const Var *v, char *buf, size_t n)
{
    double x = c->P[v->index];
    switch (v->check) {
    case CK_CHOICE:
        if (x < 0) {
            snprintf(buf, n, "must be one of ");
            for (const char *p = v->choices; *p; p++)
                strncat(buf, *p == '|' ? ", " : (char[]){*p, 0}, n - strlen(buf) - 1);
            return buf;
        }
        return NULL;
    case CK_FINITE: return isfinite(x) ? NULL : "must be finite";
    case CK_POSITIVE:
        if (v->type == T_REAL && !isfinite(x)) return "must be finite";
        return x > 0 ? NULL : "must be > 0";
    case CK_NONNEG:
        if (v->type == T_REAL && !isfinite(x)) return "must be finite";
        return x >= 0 ? NULL : "must be >= 0";
    case CK_POSINT: return x > 0 ? NULL : "must be > 0";
    case CK_SEED: return x < 0 ? "must be >= 0" : NULL;
    case CK_BRANCH:
        if (!isfinite(x)) return "must be finite";
        return (x == 1.0 || x == -1.0) ? NULL : "must be +1 or -1";
    case CK_MAXSUBSTEP: return (x > 0 && isfinite(x)) ? NULL : "must be > 0";
    default: return NULL;
    }
}

/* ParameterSet.validate and the adapters' own checks: the message of the first bad value */
static int validate(const Instance *c, char *msg, size_t n)
{
    const Var *order[1024];
    int k = 0;
    /* in the vector's order, which is the declarations' (ParameterSet.items) */
    for (int i = 0; i < M->nvars && k < 1024; i++)
        if (M->vars[i].role == R_PARAM) order[k++] = &M->vars[i];
    for (int a = 1; a < k; a++)
        for (int b = a; b > 0 && order[b - 1]->index > order[b]->index; b--) {
            const Var *t = order[b]; order[b] = order[b - 1]; order[b - 1] = t;
        }
    char why[256], val[256];
    for (int i = 0; i < k; i++) {
        const Var *v = order[i];
        const char *w = checkValue(c, v, why, sizeof why);
        if (!w) continue;
        paramRepr(c, v, val, sizeof val);
        if (v->check == CK_MAXSUBSTEP) snprintf(msg, n, "%s = %s: %s", v->name, val, w);
        else snprintf(msg, n, "%s.%s = %s: %s", M->component, v->name, val, w);
        return 1;
    }
    if (M->kind == MODEL_PLANT && !(c->P[M->sensor_tau_index] > 0)) {
        reprf(val, sizeof val, c->P[M->sensor_tau_index]);
        snprintf(msg, n, "sensor_tau = %s: must be > 0 in the FMU (for ideal sensing connect lambda_true)", val);
        return 1;
    }
    return 0;
}

/* ------------------------------------------------------------ weights files */

static const char *kindOfFile(mode_t mode)
{
    if (S_ISDIR(mode)) return "a directory";
#ifdef S_ISFIFO
    if (S_ISFIFO(mode)) return "a FIFO";
#endif
    if (S_ISCHR(mode)) return "a device";
#ifdef S_ISBLK
    if (S_ISBLK(mode)) return "a device";
#endif
    return "of another kind";
}

/* the numbers of the JSON array of arrays after "key": in doc, rows x cols into out (the
 * checks and messages of fmu_controller.weights.load_weights); 0, or a message */
static int jsonMatrix(const char *doc, const char *key, int rows, int cols, double *out, char *msg, size_t n,
                      const char *name)
{
    char pat[32];
    snprintf(pat, sizeof pat, "\"%s\"", key);
    const char *p = strstr(doc, pat);
#define SKIP_WS(q) while (*(q) == ' ' || *(q) == '\n' || *(q) == '\t' || *(q) == '\r') (q)++
    if (p) { p += strlen(pat); SKIP_WS(p); }
    if (!p || *p != ':') goto missing;
    p++;
    SKIP_WS(p);
    if (*p != '[') goto missing;
    p++;
    int r = 0, width = -1, ragged = 0, nonfinite = 0;
    for (;;) {
        SKIP_WS(p);
        if (*p == ',') { p++; continue; }
        if (*p == ']') break;
        if (*p != '[') goto missing;
        p++;
        int col = 0;
        for (;;) {
            SKIP_WS(p);
            if (*p == ',') { p++; continue; }
            if (*p == ']') { p++; break; }
            char *end;
            double v = strtod(p, &end);
            if (end == p) goto missing;
            if (r < rows && col < cols) out[r * cols + col] = v;
            if (!isfinite(v)) nonfinite = 1;
            col++;
            p = end;
        }
        if (width < 0) width = col;
        else if (col != width) ragged = 1;
        r++;
    }
    if (ragged) goto missing;
    if (r != rows || width != cols) {
        if (r == 0) snprintf(msg, n, "%s: %s has shape (0,), this controller needs (%d, %d)", name, key, rows, cols);
        else snprintf(msg, n, "%s: %s has shape (%d, %d), this controller needs (%d, %d)", name, key, r, width,
                      rows, cols);
        return 1;
    }
    if (nonfinite) {
        snprintf(msg, n, "%s: %s has non-finite entries", name, key);
        return 1;
    }
    return 0;
missing:
    snprintf(msg, n, "%s: %s is missing or not numeric", name, key);
    return 1;
#undef SKIP_WS
}

/* how deep the brackets and braces of a JSON text nest (strings skipped) */
static int jsonDepth(const char *doc)
{
    int depth = 0, most = 0, inString = 0;
    for (const char *p = doc; *p; p++) {
        if (inString) {
            if (*p == '\\' && p[1]) p++;
            else if (*p == '"') inString = 0;
        } else if (*p == '"') {
            inString = 1;
        } else if (*p == '[' || *p == '{') {
            if (++depth > most) most = depth;
        } else if (*p == ']' || *p == '}') {
            depth--;
        }
    }
    return most;
}

/* fmu_controller.weights.load_weights into the state's W and V: 0, or the message */
static int loadWeights(Instance *c, const char *path, char *msg, size_t n)
{
    char name[600], q[560];
    reprs(q, sizeof q, path);
    snprintf(name, sizeof name, "weights_file = %s", q);
    struct stat st;
    if (stat(path, &st) != 0) {
        if (errno == ENOENT) snprintf(msg, n, "%s: no such file", name);
        else snprintf(msg, n, "%s: cannot be opened (%s)", name, strerror(errno));
        return 1;
    }
    if (!S_ISREG(st.st_mode)) {
        snprintf(msg, n, "%s: is %s, not a regular file", name, kindOfFile(st.st_mode));
        return 1;
    }
    if (st.st_size > WEIGHTS_MAX_BYTES) {
        snprintf(msg, n, "%s: is %lld bytes, more than a weights file's %d at most", name,
                 (long long)st.st_size, WEIGHTS_MAX_BYTES);
        return 1;
    }
    FILE *f = fopen(path, "rb");
    if (!f) { snprintf(msg, n, "%s: cannot be opened (%s)", name, strerror(errno)); return 1; }
    char *doc = (char *)malloc((size_t)st.st_size + 1);
    size_t got = doc ? fread(doc, 1, (size_t)st.st_size, f) : 0;
    fclose(f);
    if (!doc) { snprintf(msg, n, "%s: cannot be read (out of memory)", name); return 1; }
    doc[got] = '\0';
    int bad = 0;
    if (jsonDepth(doc) > 900) {          /* Python's json gives up at about 1000 levels */
        snprintf(msg, n, "%s: not a JSON weights file (nested too deeply)", name);
        bad = 1;
    }
    const char *fmt = bad ? NULL : strstr(doc, "\"format\"");
    if (!bad && (!fmt || !strstr(fmt, "\"nnhfc-weights/1\""))) {
        snprintf(msg, n, "%s: format is not 'nnhfc-weights/1'", name);
        bad = 1;
    }
    int nW = (M->N_h + 1) * M->n;
    if (!bad) bad = jsonMatrix(doc, "W", M->N_h + 1, M->n, c->work, msg, n, name);
    if (!bad) bad = jsonMatrix(doc, "V", 5 * M->p + 1, M->N_h, c->work + nW, msg, n, name);
    free(doc);
    if (bad) return 1;
    memcpy(c->x, c->work, sizeof(double) * (size_t)(nW + (5 * M->p + 1) * M->N_h));
    return 0;
}

/* fmu_controller.weights.save_weights: into a temporary file beside it, then renamed */
static int saveWeights(Instance *c, const char *path, char *msg, size_t n)
{
    char tmp[4200];
    snprintf(tmp, sizeof tmp, "%s.nnhfc-tmp", path);
    struct stat st;
    char q[560];
    reprs(q, sizeof q, path);
    if (stat(path, &st) == 0 && !S_ISREG(st.st_mode)) {
        snprintf(msg, n, "weights_out = %s: cannot be written (it is %s)", q,
                 S_ISDIR(st.st_mode) ? "a directory" : "not a regular file");
        return 1;
    }
    FILE *f = fopen(tmp, "wb");
    if (!f) { snprintf(msg, n, "weights_out = %s: cannot be written (%s)", q, strerror(errno)); return 1; }
    int nr[2] = {M->N_h + 1, 5 * M->p + 1}, nc[2] = {M->n, M->N_h};
    fprintf(f, "{\n \"format\": \"nnhfc-weights/1\",\n \"n\": %d,\n \"p\": %d,\n \"N_h\": %d,\n"
               " \"shape_W\": [%d, %d],\n \"shape_V\": [%d, %d],\n", M->n, M->p, M->N_h, nr[0], nc[0], nr[1], nc[1]);
    const double *w = c->x;
    for (int k = 0; k < 2; k++) {
        fprintf(f, " \"%s\": [", k ? "V" : "W");
        for (int i = 0; i < nr[k]; i++) {
            fprintf(f, "%s[", i ? ", " : "");
            for (int j = 0; j < nc[k]; j++) {
                char num[40];
                reprf(num, sizeof num, *w++);
                fprintf(f, "%s%s", j ? ", " : "", num);
            }
            fprintf(f, "]");
        }
        fprintf(f, "],\n");
    }
    char tnum[40];
    reprf(tnum, sizeof tnum, c->time);
    fprintf(f, " \"time\": %s,\n \"parameters\": {", tnum);
    int first = 1;
    for (int i = 0; i < M->nvars; i++) {
        const Var *v = &M->vars[i];
        if (v->role != R_PARAM || v->check == CK_MAXSUBSTEP) continue;
        char val[600];
        if (v->type == T_STRING) {
            const char *s = v->check == CK_CHOICE ? NULL : c->S[v->sindex];
            char esc[560] = "";
            if (v->check == CK_CHOICE) {
                int idx = (int)c->P[v->index], k2 = 0;
                const char *p = v->choices;
                while (k2 < idx && (p = strchr(p, '|'))) { p++; k2++; }
                size_t l = p ? strcspn(p, "|") : 0;
                snprintf(esc, sizeof esc, "%.*s", (int)l, p ? p : "");
            } else {
                size_t e = 0;
                for (const char *p = s ? s : ""; *p && e + 3 < sizeof esc; p++) {
                    if (*p == '"' || *p == '\\') esc[e++] = '\\';
                    esc[e++] = *p;
                }
                esc[e] = '\0';
            }
            snprintf(val, sizeof val, "\"%s\"", esc);
        } else if (v->type == T_BOOLEAN) {
            snprintf(val, sizeof val, "%s", c->P[v->index] != 0 ? "true" : "false");
        } else if (v->type == T_INTEGER) {
            snprintf(val, sizeof val, "%d", (int)c->P[v->index]);
        } else {
            double x = c->P[v->index];
            if (isfinite(x)) reprf(val, sizeof val, x);
            else snprintf(val, sizeof val, "%s", isnan(x) ? "NaN" : x > 0 ? "Infinity" : "-Infinity");
        }
        fprintf(f, "%s\n  \"%s\": %s", first ? "" : ",", v->name, val);
        first = 0;
    }
    fprintf(f, "\n }\n}");
    int err = ferror(f);
    if (fflush(f) != 0) err = 1;
    if (fclose(f) != 0) err = 1;
    if (err) {
        remove(tmp);
        snprintf(msg, n, "weights_out = %s: cannot be written (%s)", q, strerror(errno));
        return 1;
    }
#ifdef _WIN32
    if (!MoveFileExA(tmp, path, MOVEFILE_REPLACE_EXISTING)) {
#else
    if (rename(tmp, path) != 0) {
#endif
        remove(tmp);
        snprintf(msg, n, "weights_out = %s: cannot be written (%s)", q, strerror(errno));
        return 1;
    }
    return 0;
}

/* ------------------------------------------------------------------ the core */

/* The configure kernel over the current parameters (ArraySlave.ensure_core, initialize):
 * cfg and the start state; 0, or the message (without the instance's name) */
static int buildCore(Instance *c, char *msg, size_t n)
{
    if (validate(c, msg, n)) return 1;
    double *ptrs[8];
    long long st;
    ptrs[CONF_PTR_PARAMS] = c->P;
    ptrs[CONF_PTR_LAYOUT] = (double *)M->layout;
    ptrs[CONF_PTR_CFG] = c->cfg;
    ptrs[CONF_PTR_STATE] = c->x;
    if (M->kind == MODEL_CONTROLLER) {
        ptrs[CONF_PTR_REF] = c->ref;
        ptrs[CONF_PTR_LAMBDA_D] = c->lamd;
    } else {
        ptrs[CONF_PTR_INFO] = c->info;
    }
    st = M->configure(0.0, 0.0, ptrs);
    char q[512];
    switch (st) {
    case START_OK: break;
    case START_NORMAL: {
        /* make_surface's Wall: the normal as Python prints a tuple of floats */
        const Var *nx = NULL, *ny = NULL;
        for (int i = 0; i < M->nvars; i++) {
            if (strcmp(M->vars[i].name, "wall_nx") == 0) nx = &M->vars[i];
            if (strcmp(M->vars[i].name, "wall_ny") == 0) ny = &M->vars[i];
        }
        char a[40] = "?", b[40] = "?";
        if (nx) reprf(a, sizeof a, c->P[nx->index]);
        if (ny) reprf(b, sizeof b, c->P[ny->index]);
        snprintf(msg, n, "wall normal = (%s, %s): must be a non-zero vector", a, b);
        return 1;
    }
    case START_OUT_OF_REACH: {
        const Var *q1 = NULL;
        for (int i = 0; i < M->nvars && !q1; i++)
            if (strncmp(M->vars[i].name, "q1_start", 8) == 0) q1 = &M->vars[i];
        double v[16];
        int base = q1 ? q1->index : 0;
        for (int i = 0; i < M->p && i < 16; i++) v[i] = c->P[base + i];
        reprarr(q, sizeof q, v, M->p);
        char cs[40];
        outsideText(cs, sizeof cs, c->info[0]);
        snprintf(msg, n, "q1 = %s: the surface is out of reach of the last link (cos = %s outside [-1, 1])", q, cs);
        return 1;
    }
    case START_SINGULAR:
        reprarr(q, sizeof q, c->info, M->n);
        snprintf(msg, n, "J2 = dphi/dq2 is singular at q = %s (the last link is tangent to the surface)", q);
        return 1;
    case START_CENTRE:
        snprintf(msg, n, "the last joint sits at the circle's centre");
        return 1;
    default:
        snprintf(msg, n, "the configuration kernel failed (status %lld)", st);
        return 1;
    }
    if (M->kind == MODEL_CONTROLLER) {
        const char *wf = M->weights_file_slot >= 0 ? c->S[M->weights_file_slot] : NULL;
        if (wf && *wf) {
            if (loadWeights(c, wf, msg, n)) return 1;
            /* learning off in mode nn: W frozen at 0 (the adapter's initialize) */
            if (c->P[M->learning_index] == 0.0 && c->P[M->mode_index] == 0.0)
                memset(c->x, 0, sizeof(double) * (size_t)((M->N_h + 1) * M->n));
        }
    }
    /* the kernels' work array starts zeroed with each configuration: what a kernel keeps
     * there between calls (the plant's outputs_reusing) belongs to one configuration */
    memset(c->kwork, 0, sizeof(double) * ((size_t)M->nwork + 1));
    setupPointers(c);
    c->has_core = 1;
    c->outputs_valid = 0;
    return 0;
}

static int ensureCore(Instance *c, char *msg, size_t n)
{
    if (c->has_core) return 0;
    return buildCore(c, msg, n);
}

/* the name of output element k ("tau[1]", "phi") */
static void outputName(int k, char *out, size_t n)
{
    for (int f = 0; f < M->noutfamilies; f++) {
        int s = M->out_family_start[f], z = M->out_family_size[f];
        if (k >= s && k < s + z) {
            if (M->out_family_scalar[f]) snprintf(out, n, "%s", M->out_family_names[f]);
            else snprintf(out, n, "%s[%d]", M->out_family_names[f], k - s + 1);
            return;
        }
    }
    snprintf(out, n, "y[%d]", k);
}

static void inputName(int k, char *out, size_t n)
{
    for (int f = 0; f < M->nfamilies; f++) {
        int s = M->family_start[f], z = M->family_size[f];
        if (k >= s && k < s + z) { snprintf(out, n, "%s[%d]", M->family_names[f], k - s + 1); return; }
    }
    snprintf(out, n, "u[%d]", k);
}

/* the first non-finite input, as ArraySlave.check_finite names it, or 0 */
static int nonfiniteInput(const Instance *c, char *msg, size_t n, int upto)
{
    for (int i = 0; i < upto; i++)
        if (!isfinite(c->u[i])) {
            char nm[64], v[40];
            inputName(i, nm, sizeof nm);
            reprf(v, sizeof v, c->u[i]);
            snprintf(msg, n, "input %s = %s is not finite", nm, v);
            return 1;
        }
    return 0;
}

/* why the outputs cannot be computed at the current inputs (the Python path's messages) */
static void outputsProblem(Instance *c, char *msg, size_t n)
{
    if (M->kind == MODEL_CONTROLLER) {
        if (nonfiniteInput(c, msg, n, M->n)) return;
        char q[512];
        reprarr(q, sizeof q, c->u, M->n);
        snprintf(msg, n, "J2 = dphi/dq2 is singular at q = %s (the last link is tangent to the surface)", q);
    } else {
        snprintf(msg, n, "the plant state has left the surface's reach or its contact is singular");
    }
}

/* ArraySlave._nnhfc_refresh: every output, or ST_ERROR (logged; the outputs NaN) */
static int refresh(Instance *c)
{
    if (c->outputs_valid) return ST_OK;
    char msg[1024], t[40];
    if (ensureCore(c, msg, sizeof msg)) {
        reprf(t, sizeof t, c->time);
        for (int i = 0; i < M->ny; i++) c->y[i] = NAN;
        LOG_ERROR(c, "cannot compute the outputs at t = %s: %s", t, msg);
        return ST_ERROR;
    }
    long long st = M->outputs(c->time, 0.0, c->ptrs);
    if (st != 0) {
        outputsProblem(c, msg, sizeof msg);
    } else {
        int bad = -1;
        for (int i = 0; i < M->ny && bad < 0; i++)
            if (!isfinite(c->y[i])) bad = i;
        if (bad < 0) {
            c->outputs_valid = 1;
            return ST_OK;
        }
        char nm[64], v[40];
        outputName(bad, nm, sizeof nm);
        reprf(v, sizeof v, c->y[bad]);
        snprintf(msg, sizeof msg, "output %s = %s is not finite (a parameter or input out of range)", nm, v);
    }
    for (int i = 0; i < M->ny; i++) c->y[i] = NAN;
    reprf(t, sizeof t, c->time);
    LOG_ERROR(c, "cannot compute the outputs at t = %s: %s", t, msg);
    return ST_ERROR;
}

/* ------------------------------------------------------------ life cycle */

int core_setup(Instance *c, const char *fn, double start)
{
    ALLOW(fn, S_INSTANTIATED);
    c->time = start;
    c->outputs_valid = 0;
    return ST_OK;
}

int core_enter_config(Instance *c, const char *fn)
{
    ALLOW(fn, S_INSTANTIATED);
    c->state = S_CONFIG;
    return ST_OK;
}

int core_exit_config(Instance *c, const char *fn)
{
    ALLOW(fn, S_CONFIG);
    c->state = S_INSTANTIATED;
    return ST_OK;
}

int core_enter_init(Instance *c, const char *fn)
{
    ALLOW(fn, S_INSTANTIATED);
    c->state = S_INIT;
    return ST_OK;
}

int core_exit_init(Instance *c, const char *fn)
{
    ALLOW(fn, S_INIT);
    c->initialized = 1;
    c->has_core = 0;
    char msg[1024];
    if (buildCore(c, msg, sizeof msg)) {
        char full[1200];
        snprintf(full, sizeof full, "%s: %s", c->name, msg);
        fail(c, full, 0);
        c->outputs_valid = 0;
        c->state = S_ERROR;
        return ST_ERROR;
    }
    c->state = S_STEP_COMPLETE;
    return ST_OK;
}

int core_terminate(Instance *c, const char *fn)
{
    ALLOW(fn, S_STEP_COMPLETE | S_STEP_FAILED);
    c->terminated = 1;
    c->state = S_TERMINATED;
    if (M->kind == MODEL_CONTROLLER && M->weights_out_slot >= 0) {
        const char *path = c->S[M->weights_out_slot];
        if (path && *path && c->has_core) {
            char msg[1024];
            if (saveWeights(c, path, msg, sizeof msg)) {
                LOG_ERROR(c, "fmi2Terminate: the weights are not saved: %s", msg);
                return failed(c);
            }
        }
    }
    return ST_OK;
}

int core_reset(Instance *c, const char *fn)
{
    ALLOW(fn, ANY_BUT_FATAL);
    startValues(c);
    c->state = S_INSTANTIATED;
    return ST_OK;
}

/* ---------------------------------------------------------------- stepping */

static double now(void)
{
#ifdef _WIN32
    LARGE_INTEGER f, t;
    QueryPerformanceFrequency(&f);
    QueryPerformanceCounter(&t);
    return (double)t.QuadPart / (double)f.QuadPart;
#else
    struct timespec ts;
    clock_gettime(CLOCK_MONOTONIC, &ts);
    return (double)ts.tv_sec + 1e-9 * (double)ts.tv_nsec;
#endif
}

static double substeps(double h, double max_substep)
{
    double k = ceil(h / max_substep - 1e-9);
    return k < 1 ? 1 : k;
}

static int hostError(Instance *c, const char *msg)
{
    fail(c, msg, 0);
    c->state = S_ERROR;
    return ST_ERROR;
}

int core_do_step(Instance *c, const char *fn, double t, double h)
{
    ALLOW(fn, S_STEP_COMPLETE);
    char msg[1200], a[40], b[40], d[40];
    if (c->error) {
        LOG_DISCARD(c, "cannot step: %s", c->error);
        c->state = S_STEP_FAILED;
        return ST_DISCARD;
    }
    double ms = c->cfg[M->kind == MODEL_CONTROLLER ? CTRL_CFG_MAX_SUBSTEP : PLANT_CFG_MAX_SUBSTEP];
    if (!(h > 0.0 && h < INFINITY)) {
        reprf(a, sizeof a, h);
        snprintf(msg, sizeof msg, "fmi2DoStep: communicationStepSize = %s: must be > 0 and finite", a);
        return hostError(c, msg);
    }
    if (!(fabs(t - c->time) <= TIME_TOL * fmax(1.0, fabs(c->time)))) {
        reprf(a, sizeof a, t);
        reprf(b, sizeof b, c->time);
        snprintf(msg, sizeof msg, "fmi2DoStep: currentCommunicationPoint = %s, but the FMU is at t = %s", a, b);
        return hostError(c, msg);
    }
    if (h / ms > MAX_SUBSTEPS) {
        reprf(a, sizeof a, h);
        reprf(b, sizeof b, ms);
        LOG_DISCARD(c, "fmi2DoStep: communicationStepSize = %s would take %.3g sub-steps of max_substep = %s;"
                       " at most 1e+06", a, h / ms, b);
        c->state = S_STEP_FAILED;
        return ST_DISCARD;
    }
    double n = substeps(h, ms);
    if (n * c->cost > STEP_SECONDS) {
        reprf(a, sizeof a, h);
        reprf(b, sizeof b, ms);
        snprintf(d, sizeof d, "%g", STEP_SECONDS);
        LOG_DISCARD(c, "fmi2DoStep: communicationStepSize = %s would take %.0f sub-steps of max_substep = %s, "
                       "about %.3g s at %.3g us each; at most %s s per call: take shorter steps",
                    a, n, b, n * c->cost, c->cost * 1e6, d);
        c->state = S_STEP_FAILED;
        return ST_DISCARD;
    }
    if (nonfiniteInput(c, msg, sizeof msg, M->nu)) {
        LOG_DISCARD(c, "%s", msg);
        c->state = S_STEP_FAILED;
        return ST_DISCARD;
    }
    /* the cost of a sub-step, averaged: measured in every step of 8 sub-steps or more, and in
     * the first 8 steps and every 8th of the others (two clock reads were 2.5 % of a step of
     * one sub-step, about 3 us) */
    int timed = n >= 8.0 || c->steps < 8 || (c->steps & 7) == 0;
    c->steps++;
    double start = timed ? now() : 0.0;
    long long st = M->step(t, h, c->ptrs);
    if (timed) {
        double per = (now() - start) / n;
        c->cost = 0.9 * c->cost + 0.1 * fmin(per, 4.0 * c->cost);
    }
    if (st != 0) {
        reprf(a, sizeof a, t);
        if (M->kind == MODEL_CONTROLLER) {
            char why[1024];
            outputsProblem(c, why, sizeof why);
            int singular = strncmp(why, "J2", 2) == 0 || strncmp(why, "input", 5) == 0;
            if (singular) LOG_DISCARD(c, "step at t = %s failed: %s", a, why);
            else LOG_DISCARD(c, "the weights became non-finite in the step from t = %s", a);
        } else {
            long long why = M->diagnose ? M->diagnose(t, h, c->ptrs) : 0;
            char q[512];
            if (why == DIAG_OUT_OF_REACH) {
                char cs[40];
                reprarr(q, sizeof q, c->info + 2, M->p);
                outsideText(cs, sizeof cs, c->info[1]);
                LOG_DISCARD(c, "step at t = %s failed: q1 = %s: the surface is out of reach of the last link "
                               "(cos = %s outside [-1, 1])", a, q, cs);
            } else if (why == DIAG_SINGULAR) {
                reprarr(q, sizeof q, c->info + 2, M->n);
                LOG_DISCARD(c, "step at t = %s failed: J2 = dphi/dq2 is singular at q = %s (the last link is "
                               "tangent to the surface)", a, q);
            } else {
                LOG_DISCARD(c, "the plant state became non-finite in the step from t = %s", a);
            }
        }
        c->state = S_STEP_FAILED;
        return ST_DISCARD;
    }
    c->outputs_valid = 0;
    return ST_OK;
}

/* --------------------------------------------------------------- get and set */

static const char *typeName(VarType t)
{
    return t == T_REAL ? "Real" : t == T_INTEGER ? "Integer" : t == T_BOOLEAN ? "Boolean" : "String";
}

static VarType kindType(char kind)
{
    return kind == 'R' ? T_REAL : kind == 'I' ? T_INTEGER : kind == 'B' ? T_BOOLEAN : T_STRING;
}

/* ArraySlave.variables: every value reference checked before anything is read or set */
static int checkVrs(Instance *c, const char *fn, char kind, const unsigned vr[], size_t nvr, int setting)
{
    VarType t = kindType(kind);
    for (size_t i = 0; i < nvr; i++) {
        const Var *v = findVar(vr[i]);
        if (!v) {
            LOG_ERROR(c, "%s: LookupError: value reference %u: no such variable", fn, vr[i]);
            return 0;
        }
        if (v->type != t) {
            LOG_ERROR(c, "%s: TypeError: %s (value reference %u) is %s, not %s", fn, v->name, vr[i],
                      typeName(v->type), typeName(t));
            return 0;
        }
        if (!setting) continue;
        if (v->role == R_CONST || v->role == R_OUTPUT || v->role == R_LOCAL) {
            LOG_ERROR(c, "%s: TypeError: %s is %s: it cannot be set", fn, v->name,
                      v->role == R_CONST ? "a constant" : v->role == R_OUTPUT ? "an output" : "an local");
            return 0;
        }
        if (v->role == R_PARAM && c->initialized) {
            LOG_ERROR(c, "%s: TypeError: %s is a fixed parameter: it can be set only before "
                         "fmi2ExitInitializationMode (or after fmi2Reset)", fn, v->name);
            return 0;
        }
    }
    return 1;
}

static int sizeCheck(Instance *c, const char *fn, size_t nvr, const void *vr, const void *values)
{
    if (nvr > NNHFC_MAX_NVR) {
        LOG_ERROR(c, "%s: nvr = %zu: more value references than one call can mean (this FMU has %d "
                     "variables; at most %u per call)", fn, nvr, M->nvars, NNHFC_MAX_NVR);
        return 0;
    }
    if (nvr && (!vr || !values)) {
        LOG_ERROR(c, "%s: NULL value reference or value array", fn);
        return 0;
    }
    return 1;
}

/* the outputs computed for a get, or its error (refresh logged why): 1 if they are */
static int outputsFor(Instance *c, const char *fn)
{
    if (c->outputs_valid || refresh(c) == ST_OK) return 1;
    LOG_ERROR(c, "%s: FloatingPointError: the outputs cannot be computed (see the message before)", fn);
    return 0;
}

/* an input set: the outputs computed at the old value are stale (a NaN always counts as new) */
static void setInput(Instance *c, double *slot, double x)
{
    if (*slot != x || isnan(x)) {
        *slot = x;
        c->outputs_valid = 0;
    }
}

int core_get(Instance *c, const char *fn, char kind, const unsigned vr[], size_t nvr, void *values)
{
    ALLOW(fn, GET_STATES);
    if (!sizeCheck(c, fn, nvr, vr, values)) return failed(c);
    if (kind == 'R' && c->rslot) {             /* the short path (realSlots) */
        size_t i;
        int outputs = 0;
        for (i = 0; i < nvr; i++) {
            unsigned r = vr[i];
            if (r >= (unsigned)M->nvars || c->rkind[r] == RK_NONE) break;
            outputs |= c->rkind[r] == RK_OUTPUT;
        }
        if (i == nvr) {
            if (outputs && !outputsFor(c, fn)) return failed(c);
            double *out = (double *)values;
            for (i = 0; i < nvr; i++) out[i] = *c->rslot[vr[i]];
            return ST_OK;
        }
    }
    if (!checkVrs(c, fn, kind, vr, nvr, 0)) return failed(c);
    if (kind == 'S' && nvr > c->nstrout) {
        char **grown = (char **)realloc(c->strout, nvr * sizeof(char *));
        if (!grown) { LOG_ERROR(c, "%s: out of memory", fn); return failed(c); }
        for (size_t i = c->nstrout; i < nvr; i++) grown[i] = NULL;
        c->strout = grown;
        c->nstrout = nvr;
    }
    int status = ST_OK;
    for (size_t i = 0; i < nvr; i++) {
        const Var *v = findVar(vr[i]);
        double x = NAN;
        switch (v->role) {
        case R_PARAM: x = c->P[v->index]; break;
        case R_INPUT: x = c->u[v->index]; break;
        case R_CONST: x = v->start; break;
        case R_OUTPUT:
            if (!outputsFor(c, fn)) return failed(c);
            x = c->y[v->index];
            break;
        case R_LOCAL: {
            const char *wf = M->weights_file_slot >= 0 ? c->S[M->weights_file_slot] : NULL;
            if (!c->has_core && wf && *wf) {
                char q[560];
                reprs(q, sizeof q, wf);
                LOG_WARNING(c, "%s: the start weights come from weights_file = %s, read at "
                               "fmi2ExitInitializationMode", v->name, q);
                if (status < ST_WARNING) status = ST_WARNING;
                break;
            }
            char msg[1024];
            if (ensureCore(c, msg, sizeof msg)) {
                LOG_ERROR(c, "cannot read %s: %s", v->name, msg);
                if (status < ST_WARNING) status = ST_WARNING;
                break;
            }
            x = c->x[v->index];
            break;
        }
        }
        switch (kind) {
        case 'R': ((double *)values)[i] = x; break;
        case 'I': ((int *)values)[i] = (int)x; break;
        case 'B': ((int *)values)[i] = x != 0.0; break;
        default: {
            const char *s = "";
            char buf[64];
            if (v->check == CK_CHOICE) {
                int idx = (int)x, k = 0;
                const char *p = v->choices;
                while (k < idx && p && (p = strchr(p, '|'))) { p++; k++; }
                if (idx < 0 || !p) p = "";
                size_t l = strcspn(p, "|");
                if (v->sindex >= 0 && c->S[v->sindex]) s = c->S[v->sindex];
                else { snprintf(buf, sizeof buf, "%.*s", (int)l, p); s = buf; }
            } else if (v->sindex >= 0 && c->S[v->sindex]) {
                s = c->S[v->sindex];
            }
            free(c->strout[i]);
            c->strout[i] = dupstr(s);
            ((const char **)values)[i] = c->strout[i];
        }
        }
    }
    return status;
}

static void parameterChanged(Instance *c)
{
    c->has_core = 0;
    c->outputs_valid = 0;
}

/* a String for a string parameter: its choice index in P (-1: none), its text in S */
static int setString(Instance *c, const Var *v, const char *s)
{
    if (!s) s = "";
    size_t len = strlen(s);
    if (len > 4096) {
        LOG_ERROR(c, "fmi2SetString: %s: a string of %zu bytes; at most 4096", v->name, len);
        return ST_ERROR;
    }
    free(c->S[v->sindex]);
    c->S[v->sindex] = dupstr(s);
    if (v->check == CK_CHOICE) {
        int idx = -1, k = 0;
        for (const char *p = v->choices; p; k++) {
            size_t l = strcspn(p, "|");
            if (l == len && strncmp(p, s, l) == 0) { idx = k; break; }
            p = strchr(p, '|');
            if (p) p++;
        }
        c->P[v->index] = idx;
    }
    return ST_OK;
}

int core_set(Instance *c, const char *fn, char kind, const unsigned vr[], size_t nvr, const void *values)
{
    ALLOW(fn, SET_STATES);
    if (!sizeCheck(c, fn, nvr, vr, values)) return failed(c);
    if (kind == 'R' && c->rslot) {             /* the short path (realSlots): inputs only */
        size_t i;
        for (i = 0; i < nvr; i++) {
            unsigned r = vr[i];
            if (r >= (unsigned)M->nvars || c->rkind[r] != RK_INPUT) break;
        }
        if (i == nvr) {
            const double *in = (const double *)values;
            for (i = 0; i < nvr; i++) setInput(c, (double *)c->rslot[vr[i]], in[i]);
            return ST_OK;
        }
    }
    if (!checkVrs(c, fn, kind, vr, nvr, 1)) return failed(c);
    for (size_t i = 0; i < nvr; i++) {
        const Var *v = findVar(vr[i]);
        double x = 0.0;
        if (kind == 'R') x = ((const double *)values)[i];
        else if (kind == 'I') x = ((const int *)values)[i];
        else if (kind == 'B') x = ((const int *)values)[i] != 0;
        if (v->role == R_INPUT) {
            setInput(c, &c->u[v->index], x);
            continue;
        }
        if (kind == 'S') {
            if (setString(c, v, ((const char *const *)values)[i]) != ST_OK) return failed(c);
        } else {
            c->P[v->index] = x;
        }
        parameterChanged(c);
    }
    return ST_OK;
}

/* ------------------------------------------------------------------ FMU states */

static void freeSnapshot(Snapshot *s)
{
    if (!s) return;
    for (int i = 0; i < M->nS && s->S; i++) free(s->S[i]);
    free(s->S); free(s->P); free(s->u); free(s->x); free(s->error);
    free(s);
}

static Snapshot *newSnapshot(void)
{
    Snapshot *s = (Snapshot *)calloc(1, sizeof(Snapshot));
    if (!s) return NULL;
    s->P = (double *)calloc((size_t)M->nP + 1, sizeof(double));
    s->u = (double *)calloc((size_t)M->nu + 1, sizeof(double));
    s->x = (double *)calloc((size_t)M->nx + 1, sizeof(double));
    s->S = (char **)calloc((size_t)M->nS + 1, sizeof(char *));
    if (!s->P || !s->u || !s->x || !s->S) { freeSnapshot(s); return NULL; }
    return s;
}

static int knownSnapshot(const Instance *c, const Snapshot *s)
{
    (void)c;
    int found = 0;
    lockSnapshots();
    for (const Snapshot *p = snapshots; p && !found; p = p->next) found = p == s;
    unlockSnapshots();
    return found;
}

static void addSnapshot(Instance *c, Snapshot *s)
{
    s->owner = c;
    lockSnapshots();
    s->next = snapshots;
    snapshots = s;
    unlockSnapshots();
}

static void capture(const Instance *c, Snapshot *s)
{
    s->state = c->state;
    s->initialized = c->initialized;
    s->terminated = c->terminated;
    s->has_core = c->has_core;
    s->time = c->time;
    free(s->error);
    s->error = c->error ? dupstr(c->error) : NULL;
    memcpy(s->P, c->P, sizeof(double) * (size_t)M->nP);
    memcpy(s->u, c->u, sizeof(double) * (size_t)M->nu);
    memcpy(s->x, c->x, sizeof(double) * (size_t)M->nx);
    for (int i = 0; i < M->nS; i++) {
        free(s->S[i]);
        s->S[i] = dupstr(c->S[i]);
    }
}

int core_get_state(Instance *c, const char *fn, Snapshot **state)
{
    ALLOW(fn, ANY_BUT_FATAL);
    if (!state) { LOG_ERROR(c, "%s: NULL state pointer", fn); return failed(c); }
    Snapshot *s = *state;
    if (s && !knownSnapshot(c, s)) {
        LOG_ERROR(c, "%s: the state given to update is not one of this instance's", fn);
        return failed(c);
    }
    if (!s) {
        s = newSnapshot();
        if (!s) { LOG_ERROR(c, "%s: out of memory", fn); return failed(c); }
        addSnapshot(c, s);
    }
    capture(c, s);
    *state = s;
    return ST_OK;
}

/* why a state cannot be applied to this instance (ArraySlave._apply_state), or NULL */
static const char *stateProblem(const Instance *c, const Snapshot *s, char *buf, size_t n)
{
    if (!isfinite(s->time)) {
        char t[40];
        reprf(t, sizeof t, s->time);
        snprintf(buf, n, "its time %s is not finite", t);
        return buf;
    }
    for (int i = 0; i < M->nx; i++)
        if (!isfinite(s->x[i]) && s->has_core) {
            snprintf(buf, n, "its state has a non-finite value (element %d)", i + 1);
            return buf;
        }
    if (c->initialized && s->initialized) {
        for (int i = 0; i < M->nvars; i++) {
            const Var *v = &M->vars[i];
            if (v->role != R_PARAM) continue;
            double a = s->P[v->index], b = c->P[v->index];
            int same = a == b || (isnan(a) && isnan(b));
            if (v->sindex >= 0 && v->check != CK_CHOICE)
                same = strcmp(s->S[v->sindex] ? s->S[v->sindex] : "", c->S[v->sindex] ? c->S[v->sindex] : "") == 0;
            if (!same) {
                char x1[256], x2[256];
                Instance tmp = *c;
                tmp.P = s->P;
                tmp.S = s->S;
                paramRepr(&tmp, v, x1, sizeof x1);
                paramRepr(c, v, x2, sizeof x2);
                snprintf(buf, n, "it was made with %s = %s, this instance has %s = %s: parameters are fixed "
                                 "after initialization (reset first)", v->name, x1, v->name, x2);
                return buf;
            }
        }
    }
    return NULL;
}

/* a state argument of the host: 1 if it is one of this library's, else 0 with the refusal logged */
static int knownState(Instance *c, const char *fn, const Snapshot *s)
{
    if (!s) {
        LOG_ERROR(c, "%s: NULL state", fn);
        return 0;
    }
    if (knownSnapshot(c, s)) return 1;
    LOG_ERROR(c, "%s: %p is no FMU state of this FMU (freed already, or never made by it)", fn, (const void *)s);
    return 0;
}

/* Apply a snapshot: 0, or 1 with msg (its parameters fail the checks of
 * fmi2ExitInitializationMode: the instance is then half applied, see core_set_state) */
static int apply(Instance *c, const Snapshot *s, char *msg, size_t n)
{
    c->time = s->time;
    free(c->error);
    c->error = s->error ? dupstr(s->error) : NULL;
    c->initialized = s->initialized;
    c->terminated = s->terminated;
    memcpy(c->P, s->P, sizeof(double) * (size_t)M->nP);
    memcpy(c->u, s->u, sizeof(double) * (size_t)M->nu);
    for (int i = 0; i < M->nS; i++) {
        free(c->S[i]);
        c->S[i] = s->S[i] ? dupstr(s->S[i]) : NULL;
    }
    c->has_core = 0;
    c->outputs_valid = 0;
    c->state = s->state == S_STEP_FAILED ? S_STEP_COMPLETE : s->state;
    if (c->error) c->state = S_ERROR;
    if (s->has_core) {
        if (buildCore(c, msg, n)) return 1;      /* validated as at fmi2ExitInitializationMode */
        memcpy(c->x, s->x, sizeof(double) * (size_t)M->nx);
    }
    return 0;
}

int core_set_state(Instance *c, const char *fn, const Snapshot *s)
{
    ALLOW(fn, ANY_BUT_FATAL);
    if (!knownState(c, fn, s)) return failed(c);
    char buf[1024];
    const char *why = stateProblem(c, s, buf, sizeof buf);
    if (why) {
        LOG_ERROR(c, "fmi2SetFMUstate: it does not fit this instance (%s)", why);
        return failed(c);
    }
    Snapshot *back = newSnapshot();
    if (!back) { LOG_ERROR(c, "%s: out of memory", fn); return failed(c); }
    capture(c, back);
    int bad = apply(c, s, buf, sizeof buf);
    if (bad) {
        char ignore[1024];
        apply(c, back, ignore, sizeof ignore);   /* the instance's own, which fitted */
        LOG_ERROR(c, "fmi2SetFMUstate: it does not fit this instance (%s)", buf);
    }
    freeSnapshot(back);
    return bad ? failed(c) : ST_OK;
}

int core_free_state(Instance *c, const char *fn, Snapshot **state)
{
    ALLOW(fn, ANY_BUT_FATAL);
    if (!state) return ST_OK;
    /* fmusim 0.0.39 passes the state itself, not its address (the standard's): a pointer
     * that is one of the live states is that state; *state is read only otherwise */
    Snapshot *target = knownSnapshot(c, (const Snapshot *)state) ? (Snapshot *)state : *state;
    int direct = target == (Snapshot *)state;
    if (!target) return ST_OK;
    lockSnapshots();
    Snapshot **pp = &snapshots;
    while (*pp && *pp != target) pp = &(*pp)->next;
    Snapshot *found = *pp;
    if (found) *pp = found->next;
    unlockSnapshots();
    if (!found) {
        knownState(c, fn, target);
        return failed(c);
    }
    freeSnapshot(found);
    if (direct) return ST_OK;
    *state = NULL;
    return ST_OK;
}

/* The serialized state: "NNHFCST" + version (u32) + the model's GUID + sizes, the fields,
 * and an FNV-1a 64-bit checksum of everything before it. Little-endian doubles. */
static uint64_t fnv1a(const unsigned char *p, size_t n)
{
    uint64_t h = 1469598103934665603ull;
    for (size_t i = 0; i < n; i++) { h ^= p[i]; h *= 1099511628211ull; }
    return h;
}

typedef struct { unsigned char *p; size_t n, cap; int bad; } Buf;

static void put(Buf *b, const void *d, size_t n)
{
    if (b->p && b->n + n <= b->cap) memcpy(b->p + b->n, d, n);
    else if (b->p) b->bad = 1;
    b->n += n;
}

static void putU32(Buf *b, uint32_t v) { unsigned char x[4] = {(unsigned char)v, (unsigned char)(v >> 8), (unsigned char)(v >> 16), (unsigned char)(v >> 24)}; put(b, x, 4); }

static void putF64(Buf *b, double v)
{
    uint64_t u;
    memcpy(&u, &v, 8);
    unsigned char x[8];
    for (int i = 0; i < 8; i++) x[i] = (unsigned char)(u >> (8 * i));
    put(b, x, 8);
}

static void putStr(Buf *b, const char *s)
{
    if (!s) { putU32(b, 0xFFFFFFFFu); return; }
    uint32_t n = (uint32_t)strlen(s);
    putU32(b, n);
    put(b, s, n);
}

static void encode(const Snapshot *s, Buf *b)
{
    put(b, STATE_MAGIC, 7);
    putU32(b, STATE_VERSION);
    putStr(b, M->guid);
    putStr(b, M->identifier);
    putU32(b, (uint32_t)M->nP); putU32(b, (uint32_t)M->nS); putU32(b, (uint32_t)M->nu); putU32(b, (uint32_t)M->nx);
    putU32(b, (uint32_t)s->state); putU32(b, (uint32_t)s->initialized); putU32(b, (uint32_t)s->terminated);
    putU32(b, (uint32_t)s->has_core);
    putF64(b, s->time);
    putStr(b, s->error);
    for (int i = 0; i < M->nP; i++) putF64(b, s->P[i]);
    for (int i = 0; i < M->nu; i++) putF64(b, s->u[i]);
    for (int i = 0; i < M->nx; i++) putF64(b, s->x[i]);
    for (int i = 0; i < M->nS; i++) putStr(b, s->S[i]);
    if (b->p && !b->bad) {
        uint64_t h = fnv1a(b->p, b->n);
        putF64(b, 0.0);     /* room */
        b->n -= 8;
        unsigned char x[8];
        for (int i = 0; i < 8; i++) x[i] = (unsigned char)(h >> (8 * i));
        put(b, x, 8);
    } else {
        b->n += 8;
    }
}

int core_state_size(Instance *c, const char *fn, const Snapshot *s, size_t *size)
{
    ALLOW(fn, ANY_BUT_FATAL);
    if (!knownState(c, fn, s)) return failed(c);
    if (!size) { LOG_ERROR(c, "%s: NULL size", fn); return failed(c); }
    Buf b = {NULL, 0, 0, 0};
    encode(s, &b);
    *size = b.n;
    return ST_OK;
}

int core_serialize(Instance *c, const char *fn, const Snapshot *s, unsigned char *bytes, size_t size)
{
    ALLOW(fn, ANY_BUT_FATAL);
    if (!knownState(c, fn, s)) return failed(c);
    if (!bytes) { LOG_ERROR(c, "%s: NULL bytes", fn); return failed(c); }
    Buf b = {bytes, 0, size, 0};
    encode(s, &b);
    if (b.bad || b.n != size) {
        LOG_ERROR(c, "%s: size = %zu bytes, the state has %zu", fn, size, b.n);
        return failed(c);
    }
    return ST_OK;
}

typedef struct { const unsigned char *p; size_t n, at; int bad; } In;

static void get(In *r, void *d, size_t n)
{
    if (r->bad || r->at + n > r->n) { r->bad = 1; memset(d, 0, n); return; }
    memcpy(d, r->p + r->at, n);
    r->at += n;
}

static uint32_t getU32(In *r)
{
    unsigned char x[4];
    get(r, x, 4);
    return (uint32_t)x[0] | ((uint32_t)x[1] << 8) | ((uint32_t)x[2] << 16) | ((uint32_t)x[3] << 24);
}

static double getF64(In *r)
{
    unsigned char x[8];
    get(r, x, 8);
    uint64_t u = 0;
    for (int i = 0; i < 8; i++) u |= (uint64_t)x[i] << (8 * i);
    double v;
    memcpy(&v, &u, 8);
    return v;
}

static char *getStr(In *r)
{
    uint32_t n = getU32(r);
    if (r->bad || n == 0xFFFFFFFFu) return NULL;
    if (n > r->n - r->at) { r->bad = 1; return NULL; }
    char *s = (char *)malloc((size_t)n + 1);
    if (!s) { r->bad = 1; return NULL; }
    get(r, s, n);
    s[n] = '\0';
    return s;
}

int core_deserialize(Instance *c, const char *fn, const unsigned char *bytes, size_t size, Snapshot **state)
{
    ALLOW(fn, ANY_BUT_FATAL);
    if (!state || (!bytes && size)) { LOG_ERROR(c, "%s: NULL state or bytes", fn); return failed(c); }
    if (size < 7 + 4 + 8 || memcmp(bytes, STATE_MAGIC, 7) != 0) {
        LOG_ERROR(c, "%s: %zu bytes that are not a serialized FMU state of this FMU", fn, size);
        return failed(c);
    }
    uint64_t h = fnv1a(bytes, size - 8), stored = 0;
    for (int i = 0; i < 8; i++) stored |= (uint64_t)bytes[size - 8 + i] << (8 * i);
    if (h != stored) {
        LOG_ERROR(c, "%s: the serialized state's checksum does not match: it was changed or cut", fn);
        return failed(c);
    }
    In r = {bytes, size - 8, 7, 0};
    uint32_t version = getU32(&r);
    if (version != STATE_VERSION) {
        LOG_ERROR(c, "%s: a state of format version %u, this FMU reads version %u", fn, version, STATE_VERSION);
        return failed(c);
    }
    char *guid = getStr(&r), *ident = getStr(&r);
    int same = guid && strcmp(guid, M->guid) == 0;
    uint32_t nP = getU32(&r), nS = getU32(&r), nu = getU32(&r), nx = getU32(&r);
    if (ident && strcmp(ident, M->identifier) != 0) {
        LOG_ERROR(c, "%s: a state of %.100s, not of %s", fn, ident, M->identifier);
        free(guid); free(ident);
        return failed(c);
    }
    if (!same || nP != (uint32_t)M->nP || nS != (uint32_t)M->nS || nu != (uint32_t)M->nu || nx != (uint32_t)M->nx) {
        LOG_ERROR(c, "%s: a state of another build of %s (GUID %.60s, this one's %s)", fn, M->identifier,
                  guid ? guid : "?", M->guid);
        free(guid); free(ident);
        return failed(c);
    }
    free(guid);
    free(ident);
    Snapshot *s = newSnapshot();
    if (!s) { LOG_ERROR(c, "%s: out of memory", fn); return failed(c); }
    s->state = (int)getU32(&r);
    s->initialized = (int)getU32(&r);
    s->terminated = (int)getU32(&r);
    s->has_core = (int)getU32(&r);
    s->time = getF64(&r);
    s->error = getStr(&r);
    for (int i = 0; i < M->nP; i++) s->P[i] = getF64(&r);
    for (int i = 0; i < M->nu; i++) s->u[i] = getF64(&r);
    for (int i = 0; i < M->nx; i++) s->x[i] = getF64(&r);
    for (int i = 0; i < M->nS; i++) s->S[i] = getStr(&r);
    int okState = s->state == S_INSTANTIATED || s->state == S_INIT || s->state == S_STEP_COMPLETE
                  || s->state == S_STEP_FAILED || s->state == S_TERMINATED || s->state == S_ERROR;
    if (r.bad || r.at != r.n || !okState) {
        freeSnapshot(s);
        LOG_ERROR(c, "%s: %zu bytes that are not a serialized FMU state of this FMU", fn, size);
        return failed(c);
    }
    char buf[512];
    if (!isfinite(s->time)) {
        reprf(buf, sizeof buf, s->time);
        LOG_ERROR(c, "%s: the state's time %s is not finite", fn, buf);
        freeSnapshot(s);
        return failed(c);
    }
    if (*state && knownSnapshot(c, *state)) {
        Snapshot *old = *state;
        capture(c, old);          /* reuse the slot: copy the decoded fields into it */
        old->state = s->state; old->initialized = s->initialized; old->terminated = s->terminated;
        old->has_core = s->has_core; old->time = s->time;
        free(old->error); old->error = s->error ? dupstr(s->error) : NULL;
        memcpy(old->P, s->P, sizeof(double) * (size_t)M->nP);
        memcpy(old->u, s->u, sizeof(double) * (size_t)M->nu);
        memcpy(old->x, s->x, sizeof(double) * (size_t)M->nx);
        for (int i = 0; i < M->nS; i++) { free(old->S[i]); old->S[i] = s->S[i] ? dupstr(s->S[i]) : NULL; }
        freeSnapshot(s);
        return ST_OK;
    }
    addSnapshot(c, s);
    *state = s;
    return ST_OK;
}
