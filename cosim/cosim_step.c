/*
 * The hot loop of cosim.master.Master: communication steps as a fixed list
 * of FMI calls, run in C.
 *
 * cosim/native_loop.py builds the list once, after instantiation, from the
 * objects the master's Python loop uses (Transfer buffers and value
 * references, the components' version words): one step is
 *
 *     OP_READ, OP_HOLD_SET   linear extrapolation of the inputs (optional): the
 *                            inputs read (stride 0), then set from two points
 *     for each component in the algorithm's order:
 *         OP_STEP  fmi2DoStep(t_k, h)                 (version += 1)
 *         OP_COPY  its Gauss-Seidel forward copies
 *     (k := k + 1)
 *     OP_COPY, OP_LOOP   the exchange at t_{k+1}: copies, and algebraic loops
 *                        solved by Newton's method (nnhfc_loop below)
 *     OP_TIME, OP_READ   the observers' reads into row k+1 of their tables
 *
 * and ``nnhfc_run`` does ``n_steps`` of them. OP_COPY is fmi2GetReal of the
 * source into its buffer and fmi2SetReal of the destination from it, skipped
 * when the source's version is the one of the last copy (Transfer.__call__
 * in master.py: the same rule, on the same words, so the two loops can take
 * turns). Time is on the exact grid t_k = t0 + k h.
 *
 * Nothing here knows Python: it calls the FMU's own exported functions, so
 * any FMI 2.0 or FMI 3.0 co-simulation FMU goes (an op's ``fmi3`` bits say
 * which signature its functions have; FMI 3.0's scalars take nValues = nvr). A status above fmi2Warning stops the
 * loop; the caller learns how many steps completed, which operation failed,
 * in which of its calls, and the status, and reports it with the FMU's log.
 * A read or a time past the last row of its table fails the same way (status
 * fmi2Error), before anything is written. Each operation counts the FMI calls
 * it made (``calls``), for tests.
 *
 * A watch (nnhfc_watch, optional: Master.watch) looks at every value the
 * observers' reads bring in: once one is not finite or above its limit in
 * magnitude, the block ends at the next point k with (k - origin) % every == 0,
 * where the observer that asked for it (the divergence check) looks at the
 * rows. So blocks of steps can be long, and the run stops where it stopped
 * with blocks of ``every`` steps.
 */

#include <math.h>
#include <stddef.h>
#include <stdint.h>

typedef int (*do_step_fn)(void *c, double t, double h, int no_prior);
typedef int (*get_real_fn)(void *c, const unsigned int *vr, size_t n, double *v);
typedef int (*set_real_fn)(void *c, const unsigned int *vr, size_t n, const double *v);
/* FMI 3.0: fmi3DoStep, fmi3GetFloat64, fmi3SetFloat64 (scalar variables: nValues = nvr) */
typedef int (*do_step3_fn)(void *c, double t, double h, _Bool no_prior, _Bool *event,
                           _Bool *terminate, _Bool *early, double *last);
typedef int (*get_real3_fn)(void *c, const unsigned int *vr, size_t n, double *v, size_t nv);
typedef int (*set_real3_fn)(void *c, const unsigned int *vr, size_t n, const double *v, size_t nv);

/* The getReal and setReal of either version: ``fmi3`` says which signature ``fn`` has. */
static int get_real(void *fn, int64_t fmi3, void *c, const unsigned int *vr, size_t n, double *v)
{
    return fmi3 ? ((get_real3_fn)fn)(c, vr, n, v, n) : ((get_real_fn)fn)(c, vr, n, v);
}

static int set_real(void *fn, int64_t fmi3, void *c, const unsigned int *vr, size_t n, const double *v)
{
    return fmi3 ? ((set_real3_fn)fn)(c, vr, n, v, n) : ((set_real_fn)fn)(c, vr, n, v);
}

enum { OP_STEP = 0, OP_COPY = 1, OP_READ = 2, OP_TIME = 3, OP_LOOP = 4, OP_HOLD_SET = 5 };

/* Statuses of an algebraic loop, and of an FMI 3.0 step, that are not an FMU's: fmi3DoStep
 * returned OK but asked to terminate, or returned early (lastSuccessfulTime in the op's buf). */
enum { LOOP_NO_CONVERGENCE = 1000, LOOP_SINGULAR = 1001, STEP_TERMINATE = 1002, STEP_EARLY = 1003 };

/* Every field is 8 bytes wide: cosim.master.StepOp mirrors this layout. */
typedef struct {
    int64_t kind;
    void *fn_a;              /* OP_STEP: fmi2DoStep; OP_COPY, OP_READ: fmi2GetReal */
    void *comp_a;            /* the instance stepped or read */
    void *fn_b;              /* OP_COPY: the destination's fmi2SetReal */
    void *comp_b;            /* OP_COPY: the destination instance */
    const unsigned int *vr_a;
    const unsigned int *vr_b;
    int64_t n;               /* number of values */
    double *buf;             /* OP_COPY: the values; OP_READ, OP_TIME: row 0; OP_HOLD_SET:
                                3 n doubles, the inputs now, at the previous step, set */
    int64_t stride;          /* OP_READ, OP_TIME: bytes from one row to the next (0: one row) */
    int64_t rows;            /* OP_READ, OP_TIME: rows of the table (a row past it fails) */
    int64_t *version_a;      /* the stepped or read component's version */
    int64_t *version_b;      /* OP_COPY: the destination's version */
    int64_t *last;           /* OP_COPY: the source's version at the last copy;
                                OP_HOLD_SET: 1 once there is a previous step */
    int64_t calls;           /* FMI calls made by this operation (OP_LOOP: its solves) */
    int64_t fmi3;            /* bit 0: fn_a is FMI 3.0's (fmi3DoStep, fmi3GetFloat64);
                                bit 1: fn_b is (fmi3SetFloat64) */
} nnhfc_op;

/* Master.watch: see the top of this file. cosim.native_loop.Watch mirrors it. */
typedef struct {
    double limit;            /* a value read with |v| > limit, or not finite, trips it */
    int64_t every;           /* once tripped, the block ends at a point k with */
    int64_t origin;          /*   (k - origin) % every == 0 */
    int64_t tripped;         /* 1 from the point it tripped to the end of the block */
} nnhfc_watch;

/*
 * An algebraic loop (OP_LOOP, pointed to by the op's buf): master.py's
 * _solve_loop and _loop_map, call for call. Its tear inputs u (n of them,
 * each an input of a tear component) are set one by one, the tear
 * components' versions bumped, the chain of copies run, and each tear input's
 * source read: that is the loop map g(u). Newton solves g(u) - u = 0 from the
 * inputs' current values (cosim/loops.py's newton, operation for operation,
 * with nnhfc_solve for its linear step), whose last map is at the solution;
 * mode 1 instead applies g to the previous point's result (a one-step delay).
 */
typedef struct {
    int64_t n, mode, maxiter;
    double tol, fd_rel;
    void **in_set, **in_get, **in_comp;      /* per tear input: setReal, getReal, instance */
    const unsigned int *in_vr;
    void **src_get, **src_comp;              /* per tear input: its source's getReal, instance */
    const unsigned int *src_vr;
    int64_t **bump;                          /* the tear components' version words */
    int64_t n_bump;
    nnhfc_op *chain;                         /* copies from the tear inputs to the sources */
    int64_t n_chain;
    double *work;                            /* 5 n + n n doubles */
    double *previous;                        /* mode 1: g at the previous point */
    int64_t has_previous;
    int64_t iterations;                      /* Newton iterations, summed */
    int64_t last_it;                         /* at a failure: the iterations done */
    double residual;                         /* at a failure: max |r| (NaN if not finite) */
    int64_t failed_call;                     /* at an FMU's failure: which call (see loop_calls) */
    const int64_t *in_fmi3, *src_fmi3;       /* per tear input: 1 where its FMU is FMI 3.0
                                                (NULL: FMI 2.0 throughout) */
} nnhfc_loop;

/* Gaussian elimination with partial pivoting: cosim/loops.py's solve_small,
 * operation for operation. A (n x n, row-major) and b are overwritten; x in b.
 * Returns 0, or 1 on a zero pivot. */
static int nnhfc_solve(int64_t n, double *a, double *b)
{
    int64_t i, j, k, p;
    for (k = 0; k < n; k++) {
        double best = fabs(a[k * n + k]);
        p = k;
        for (i = k + 1; i < n; i++) {
            if (fabs(a[i * n + k]) > best) {
                p = i;
                best = fabs(a[i * n + k]);
            }
        }
        if (a[p * n + k] == 0.0) return 1;
        if (p != k) {
            for (j = 0; j < n; j++) {
                double t = a[k * n + j];
                a[k * n + j] = a[p * n + j];
                a[p * n + j] = t;
            }
            double t = b[k];
            b[k] = b[p];
            b[p] = t;
        }
        for (i = k + 1; i < n; i++) {
            double f = a[i * n + k] / a[k * n + k];
            for (j = k + 1; j < n; j++) a[i * n + j] = a[i * n + j] - f * a[k * n + j];
            b[i] = b[i] - f * b[k];
        }
    }
    for (i = n - 1; i >= 0; i--) {
        double s = b[i];
        for (j = i + 1; j < n; j++) s = s - a[i * n + j] * b[j];
        b[i] = s / a[i * n + i];
    }
    return 0;
}

static int64_t run_copy(nnhfc_op *op, int64_t *which);

/* The calls of a loop, numbered for failed_call: setReal of tear input j is
 * j, the read of its source n + j, the read of its current value 2 n + j;
 * the chain's copy c makes calls 3 n + 2 c (getReal) and 3 n + 2 c + 1. */
static int64_t loop_map(nnhfc_loop *lp, const double *u, double *g)
{
    int64_t j, n = lp->n, status, which;
    for (j = 0; j < n; j++) {
        status = set_real(lp->in_set[j], lp->in_fmi3 ? lp->in_fmi3[j] : 0, lp->in_comp[j], &lp->in_vr[j], 1, &u[j]);
        if (status > 1) { lp->failed_call = j; return status; }
    }
    for (j = 0; j < lp->n_bump; j++) *lp->bump[j] += 1;
    for (j = 0; j < lp->n_chain; j++) {
        status = run_copy(&lp->chain[j], &which);
        if (status > 1) { lp->failed_call = 3 * n + 2 * j + which; return status; }
    }
    for (j = 0; j < n; j++) {
        status = get_real(lp->src_get[j], lp->src_fmi3 ? lp->src_fmi3[j] : 0, lp->src_comp[j], &lp->src_vr[j], 1, &g[j]);
        if (status > 1) { lp->failed_call = n + j; return status; }
    }
    return 0;
}

static int all_finite(int64_t n, const double *v)
{
    int64_t i;
    for (i = 0; i < n; i++) if (!isfinite(v[i])) return 0;
    return 1;
}

/* max |v_i|, 0 for n = 0, NaN if any v_i is (numpy's max with initial=0) */
static double max_abs(int64_t n, const double *v)
{
    int64_t i;
    double m = 0.0;
    for (i = 0; i < n; i++) {
        if (isnan(v[i])) return NAN;
        if (fabs(v[i]) > m) m = fabs(v[i]);
    }
    return m;
}

/* residual r = g(u) - u */
static int64_t residual(nnhfc_loop *lp, const double *u, double *r)
{
    int64_t j, status = loop_map(lp, u, r);
    if (status > 1) return status;
    for (j = 0; j < lp->n; j++) r[j] = r[j] - u[j];
    return 0;
}

static int64_t run_loop(nnhfc_loop *lp)
{
    int64_t j, c, it, status, n = lp->n;
    double *u = lp->work, *r = u + n, *up = r + n, *rp = up + n, *step = rp + n, *J = step + n;
    for (j = 0; j < n; j++) {
        status = get_real(lp->in_get[j], lp->in_fmi3 ? lp->in_fmi3[j] : 0, lp->in_comp[j], &lp->in_vr[j], 1, &u[j]);
        if (status > 1) { lp->failed_call = 2 * n + j; return status; }
    }
    if (lp->mode == 1) {
        if (lp->has_previous)
            for (j = 0; j < n; j++) u[j] = lp->previous[j];
        status = loop_map(lp, u, lp->previous);
        if (status > 1) return status;
        lp->has_previous = 1;
        return 0;
    }
    status = residual(lp, u, r);
    if (status > 1) return status;
    for (it = 0; it <= lp->maxiter; it++) {
        int finite = all_finite(n, r);
        if (finite && max_abs(n, r) <= lp->tol * (1.0 + max_abs(n, u))) {
            lp->iterations += it;
            return 0;                 /* the last map was at u: the FMUs hold the solution */
        }
        if (it == lp->maxiter || !finite) break;
        for (c = 0; c < n; c++) {
            double du = lp->fd_rel * (fabs(u[c]) > 1.0 ? fabs(u[c]) : 1.0);
            for (j = 0; j < n; j++) up[j] = u[j];
            up[c] += du;
            status = residual(lp, up, rp);
            if (status > 1) return status;
            for (j = 0; j < n; j++) J[j * n + c] = (rp[j] - r[j]) / du;
        }
        for (j = 0; j < n; j++) step[j] = r[j];
        if (nnhfc_solve(n, J, step)) {
            lp->last_it = it;
            return LOOP_SINGULAR;
        }
        for (j = 0; j < n; j++) u[j] = u[j] - step[j];
        status = residual(lp, u, r);
        if (status > 1) return status;
    }
    lp->last_it = it;
    lp->residual = all_finite(n, r) ? max_abs(n, r) : NAN;
    return LOOP_NO_CONVERGENCE;
}

/* OP_COPY: returns the status, *which = 0 (getReal) or 1 (setReal) */
static int64_t run_copy(nnhfc_op *op, int64_t *which)
{
    int64_t status;
    *which = 0;
    if (*op->last == *op->version_a) return 0;
    op->calls++;
    status = get_real(op->fn_a, op->fmi3 & 1, op->comp_a, op->vr_a, (size_t)op->n, op->buf);
    if (status > 1) return status;
    op->calls++;
    *which = 1;
    status = set_real(op->fn_b, op->fmi3 & 2, op->comp_b, op->vr_b, (size_t)op->n, op->buf);
    if (status > 1) return status;
    *which = 0;
    *op->last = *op->version_a;
    *op->version_b += 1;
    return 0;
}

/* out[0]: steps completed; out[1]: index of the failed operation (-1: none);
 * out[2]: which of its calls failed (0: the first, 1: fmi2SetReal);
 * out[3]: the status. Operations from n_before on run after k := k + 1.
 * watch: NULL, or the watch that may end the block early (out[0] < n_steps,
 * out[1] = -1; its ``tripped`` is cleared then). */
void nnhfc_run(nnhfc_op *ops, int64_t n_ops, int64_t n_before, double t0, double h,
               int64_t k0, int64_t n_steps, int64_t *out, nnhfc_watch *watch)
{
    int64_t s, i, status, which;
    out[1] = -1;
    out[2] = 0;
    out[3] = 0;
    for (s = 0; s < n_steps; s++) {
        int64_t k = k0 + s;
        for (i = 0; i < n_ops; i++) {
            nnhfc_op *op = &ops[i];
            int64_t row = (i < n_before) ? k : k + 1;
            switch (op->kind) {
            case OP_STEP:
                *op->version_a += 1;
                op->calls++;
                if (op->fmi3 & 1) {
                    _Bool event = 0, terminate = 0, early = 0;
                    status = ((do_step3_fn)op->fn_a)(op->comp_a, t0 + (double)k * h, h, 1, &event,
                                                     &terminate, &early, op->buf);
                    if (status > 1) goto failed_a;
                    if (terminate) { status = STEP_TERMINATE; goto failed_a; }
                    if (early) { status = STEP_EARLY; goto failed_a; }
                    break;
                }
                status = ((do_step_fn)op->fn_a)(op->comp_a, t0 + (double)k * h, h, 1);
                if (status > 1) goto failed_a;
                break;
            case OP_COPY:
                status = run_copy(op, &which);
                if (status > 1) {
                    out[2] = which;
                    goto failed_a;
                }
                break;
            case OP_LOOP: {
                nnhfc_loop *lp = (nnhfc_loop *)op->buf;
                op->calls++;
                status = run_loop(lp);
                if (status > 1) {
                    out[2] = status >= LOOP_NO_CONVERGENCE ? 0 : lp->failed_call;
                    goto failed_a;
                }
                break;
            }
            case OP_HOLD_SET: {
                double *now = op->buf, *prev = now + op->n, *value = prev + op->n;
                int64_t j;
                if (*op->last) {
                    for (j = 0; j < op->n; j++) value[j] = now[j] + 0.5 * (now[j] - prev[j]);
                    op->calls++;
                    status = set_real(op->fn_b, op->fmi3 & 2, op->comp_b, op->vr_b, (size_t)op->n, value);
                    if (status > 1) goto failed_a;
                    *op->version_b += 1;
                }
                for (j = 0; j < op->n; j++) prev[j] = now[j];
                *op->last = 1;
                break;
            }
            case OP_READ:
            case OP_TIME: {
                double *dst;
                if (row >= op->rows) {
                    status = 3;
                    goto failed_a;
                }
                dst = (double *)((char *)op->buf + row * op->stride);
                if (op->kind == OP_TIME) {
                    *dst = t0 + (double)row * h;
                    break;
                }
                op->calls++;
                status = get_real(op->fn_a, op->fmi3 & 1, op->comp_a, op->vr_a, (size_t)op->n, dst);
                if (status > 1) goto failed_a;
                if (watch && i >= n_before && !watch->tripped) {
                    int64_t j;
                    for (j = 0; j < op->n; j++)
                        if (!(fabs(dst[j]) <= watch->limit)) watch->tripped = 1;   /* NaN too */
                }
                break;
            }
            default:
                status = 3;
                goto failed_a;
            }
            continue;
        failed_a:
            out[0] = s;
            out[1] = i;
            out[3] = status;
            return;
        }
        if (watch && watch->tripped && (k + 1 - watch->origin) % watch->every == 0) {
            watch->tripped = 0;
            out[0] = s + 1;
            return;
        }
    }
    out[0] = n_steps;
}

/* ------------------------------------------------ FMI 3.0 arrays, element by element
 *
 * The master addresses variables one scalar at a time (q[1], q[2]); an FMI 3.0 FMU's
 * Float64 arrays are one value reference each. An nnhfc_elements stands between the
 * two: element e of the master is value `index[e]` of the array `vr[e]`, which holds
 * `size[e]` values, and the elements of one array are numbered consecutively from its
 * first. nnhfc_elements_get and _set have fmi2GetReal's and fmi2SetReal's signature,
 * with the nnhfc_elements as the instance, so every path of the master (and of this
 * loop) calls them as it calls an FMI 2.0 FMU. Elements that make up whole arrays, in
 * order, are read or set in one fmi3GetFloat64 / fmi3SetFloat64 call; any other
 * element is read through its whole array, and set by reading its array, changing
 * it and setting it back. The status is the worst of the calls made. */

typedef struct {
    void *instance;          /* the FMI 3.0 instance */
    void *get, *set;         /* its fmi3GetFloat64 and fmi3SetFloat64 */
    int64_t n;               /* elements */
    const unsigned int *vr;  /* per element: its array's value reference */
    const int64_t *index;    /* per element: its place in the array */
    const int64_t *size;     /* per element: its array's number of values */
    double *scratch;         /* as many doubles as the largest array */
    unsigned int *vrs;       /* n value references */
    int64_t calls;           /* FMI calls made, for tests */
} nnhfc_elements;

/* The arrays of elements ev[0..n) into e->vrs when they are whole arrays in order:
 * their number, or -1. */
static long whole_arrays(nnhfc_elements *e, const unsigned int *ev, size_t n)
{
    size_t k = 0;
    long m = 0;
    while (k < n) {
        unsigned int first = ev[k];
        if ((int64_t)first >= e->n || e->index[first] != 0) return -1;
        size_t size = (size_t)e->size[first];
        if (k + size > n) return -1;
        for (size_t j = 1; j < size; j++)
            if (ev[k + j] != first + j) return -1;
        e->vrs[m++] = e->vr[first];
        k += size;
    }
    return m;
}

int nnhfc_elements_get(void *p, const unsigned int *ev, size_t n, double *out)
{
    nnhfc_elements *e = (nnhfc_elements *)p;
    get_real3_fn get = (get_real3_fn)e->get;
    long m = whole_arrays(e, ev, n);
    if (m >= 0) {
        e->calls++;
        return get(e->instance, e->vrs, (size_t)m, out, n);
    }
    int worst = 0;
    for (size_t k = 0; k < n; k++) {
        unsigned int el = ev[k];
        if ((int64_t)el >= e->n) return 3;                    /* fmi2Error: no such element */
        e->calls++;
        int status = get(e->instance, &e->vr[el], 1, e->scratch, (size_t)e->size[el]);
        if (status > worst) worst = status;
        if (status > 1) return status;
        out[k] = e->scratch[e->index[el]];
    }
    return worst;
}

int nnhfc_elements_set(void *p, const unsigned int *ev, size_t n, const double *in)
{
    nnhfc_elements *e = (nnhfc_elements *)p;
    get_real3_fn get = (get_real3_fn)e->get;
    set_real3_fn set = (set_real3_fn)e->set;
    long m = whole_arrays(e, ev, n);
    if (m >= 0) {
        e->calls++;
        return set(e->instance, e->vrs, (size_t)m, in, n);
    }
    int worst = 0;
    for (size_t k = 0; k < n; k++) {
        unsigned int el = ev[k];
        if ((int64_t)el >= e->n) return 3;
        size_t size = (size_t)e->size[el];
        int status = 0;
        if (size > 1) {
            e->calls++;
            status = get(e->instance, &e->vr[el], 1, e->scratch, size);
            if (status > worst) worst = status;
            if (status > 1) return status;
        }
        e->scratch[e->index[el]] = in[k];
        e->calls++;
        status = set(e->instance, &e->vr[el], 1, e->scratch, size);
        if (status > worst) worst = status;
        if (status > 1) return status;
    }
    return worst;
}

/* ------------------------------------------------ the layout, by name
 *
 * cosim/native_loop.py mirrors these structures in ctypes; nnhfc_layout says what this
 * compiler made of them (each structure's size, then each field's offset, in declaration
 * order) and the constants' values, and native_loop.check_layout refuses the library on
 * any difference before a step runs (tests/test_master.py checks it too). */

typedef struct {
    const char *name;
    int64_t value;
} nnhfc_layout_entry;

#define NNHFC_STRUCT(s) {#s, (int64_t)sizeof(s)}
#define NNHFC_FIELD(s, f) {#s "." #f, (int64_t)offsetof(s, f)}
#define NNHFC_CONSTANT(c) {#c, (int64_t)(c)}

static const nnhfc_layout_entry NNHFC_LAYOUT[] = {
    NNHFC_STRUCT(nnhfc_op),
    NNHFC_FIELD(nnhfc_op, kind), NNHFC_FIELD(nnhfc_op, fn_a), NNHFC_FIELD(nnhfc_op, comp_a),
    NNHFC_FIELD(nnhfc_op, fn_b), NNHFC_FIELD(nnhfc_op, comp_b), NNHFC_FIELD(nnhfc_op, vr_a),
    NNHFC_FIELD(nnhfc_op, vr_b), NNHFC_FIELD(nnhfc_op, n), NNHFC_FIELD(nnhfc_op, buf),
    NNHFC_FIELD(nnhfc_op, stride), NNHFC_FIELD(nnhfc_op, rows), NNHFC_FIELD(nnhfc_op, version_a),
    NNHFC_FIELD(nnhfc_op, version_b), NNHFC_FIELD(nnhfc_op, last), NNHFC_FIELD(nnhfc_op, calls),
    NNHFC_FIELD(nnhfc_op, fmi3),
    NNHFC_STRUCT(nnhfc_loop),
    NNHFC_FIELD(nnhfc_loop, n), NNHFC_FIELD(nnhfc_loop, mode), NNHFC_FIELD(nnhfc_loop, maxiter),
    NNHFC_FIELD(nnhfc_loop, tol), NNHFC_FIELD(nnhfc_loop, fd_rel), NNHFC_FIELD(nnhfc_loop, in_set),
    NNHFC_FIELD(nnhfc_loop, in_get), NNHFC_FIELD(nnhfc_loop, in_comp), NNHFC_FIELD(nnhfc_loop, in_vr),
    NNHFC_FIELD(nnhfc_loop, src_get), NNHFC_FIELD(nnhfc_loop, src_comp), NNHFC_FIELD(nnhfc_loop, src_vr),
    NNHFC_FIELD(nnhfc_loop, bump), NNHFC_FIELD(nnhfc_loop, n_bump), NNHFC_FIELD(nnhfc_loop, chain),
    NNHFC_FIELD(nnhfc_loop, n_chain), NNHFC_FIELD(nnhfc_loop, work), NNHFC_FIELD(nnhfc_loop, previous),
    NNHFC_FIELD(nnhfc_loop, has_previous), NNHFC_FIELD(nnhfc_loop, iterations),
    NNHFC_FIELD(nnhfc_loop, last_it), NNHFC_FIELD(nnhfc_loop, residual),
    NNHFC_FIELD(nnhfc_loop, failed_call), NNHFC_FIELD(nnhfc_loop, in_fmi3),
    NNHFC_FIELD(nnhfc_loop, src_fmi3),
    NNHFC_STRUCT(nnhfc_watch),
    NNHFC_FIELD(nnhfc_watch, limit), NNHFC_FIELD(nnhfc_watch, every), NNHFC_FIELD(nnhfc_watch, origin),
    NNHFC_FIELD(nnhfc_watch, tripped),
    NNHFC_STRUCT(nnhfc_elements),
    NNHFC_FIELD(nnhfc_elements, instance), NNHFC_FIELD(nnhfc_elements, get),
    NNHFC_FIELD(nnhfc_elements, set), NNHFC_FIELD(nnhfc_elements, n), NNHFC_FIELD(nnhfc_elements, vr),
    NNHFC_FIELD(nnhfc_elements, index), NNHFC_FIELD(nnhfc_elements, size),
    NNHFC_FIELD(nnhfc_elements, scratch), NNHFC_FIELD(nnhfc_elements, vrs),
    NNHFC_FIELD(nnhfc_elements, calls),
    NNHFC_CONSTANT(OP_STEP), NNHFC_CONSTANT(OP_COPY), NNHFC_CONSTANT(OP_READ), NNHFC_CONSTANT(OP_TIME),
    NNHFC_CONSTANT(OP_LOOP), NNHFC_CONSTANT(OP_HOLD_SET),
    NNHFC_CONSTANT(LOOP_NO_CONVERGENCE), NNHFC_CONSTANT(LOOP_SINGULAR),
    NNHFC_CONSTANT(STEP_TERMINATE), NNHFC_CONSTANT(STEP_EARLY),
    {0, 0}
};

const nnhfc_layout_entry *nnhfc_layout(void)
{
    return NNHFC_LAYOUT;
}
