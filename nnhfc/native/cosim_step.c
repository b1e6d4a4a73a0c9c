/*
 * The hot loop of cosim.master.Master: communication steps as a fixed list
 * of FMI calls, run in C.
 *
 * The master builds the list once, after instantiation, from the same
 * objects its Python loop uses (Transfer buffers and value references, the
 * components' version words): one step is
 *
 *     for each component in the algorithm's order:
 *         OP_STEP  fmi2DoStep(t_k, h)                 (version += 1)
 *         OP_COPY  its Gauss-Seidel forward copies
 *     (k := k + 1)
 *     OP_COPY      the exchange at t_{k+1}
 *     OP_TIME, OP_READ   the observers' reads into row k+1 of their tables
 *
 * and ``nnhfc_run`` does ``n_steps`` of them. OP_COPY is fmi2GetReal of the
 * source into its buffer and fmi2SetReal of the destination from it, skipped
 * when the source's version is the one of the last copy (Transfer.__call__
 * in master.py: the same rule, on the same words, so the two loops can take
 * turns). Time is on the exact grid t_k = t0 + k h.
 *
 * Nothing here knows Python: it calls the FMU's own exported functions, so
 * any FMI 2.0 co-simulation FMU goes. A status above fmi2Warning stops the
 * loop; the caller learns how many steps completed, which operation failed,
 * in which of its calls, and the status, and reports it with the FMU's log.
 * A read or a time past the last row of its table fails the same way (status
 * fmi2Error), before anything is written. Each operation counts the FMI calls
 * it made (``calls``), for tests.
 */

#include <stddef.h>
#include <stdint.h>

typedef int (*do_step_fn)(void *c, double t, double h, int no_prior);
typedef int (*get_real_fn)(void *c, const unsigned int *vr, size_t n, double *v);
typedef int (*set_real_fn)(void *c, const unsigned int *vr, size_t n, const double *v);

enum { OP_STEP = 0, OP_COPY = 1, OP_READ = 2, OP_TIME = 3 };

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
    double *buf;             /* OP_COPY: the values; OP_READ, OP_TIME: row 0 */
    int64_t stride;          /* OP_READ, OP_TIME: bytes from one row to the next */
    int64_t rows;            /* OP_READ, OP_TIME: rows of the table (a row past it fails) */
    int64_t *version_a;      /* the stepped or read component's version */
    int64_t *version_b;      /* OP_COPY: the destination's version */
    int64_t *last;           /* OP_COPY: the source's version at the last copy */
    int64_t calls;           /* FMI calls made by this operation */
} nnhfc_op;

/* out[0]: steps completed; out[1]: index of the failed operation (-1: none);
 * out[2]: which of its calls failed (0: the first, 1: fmi2SetReal);
 * out[3]: the status. Operations from n_before on run after k := k + 1. */
void nnhfc_run(nnhfc_op *ops, int64_t n_ops, int64_t n_before, double t0, double h,
               int64_t k0, int64_t n_steps, int64_t *out)
{
    int64_t s, i, status;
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
                status = ((do_step_fn)op->fn_a)(op->comp_a, t0 + (double)k * h, h, 1);
                if (status > 1) goto failed_a;
                break;
            case OP_COPY:
                if (*op->last == *op->version_a) break;
                op->calls++;
                status = ((get_real_fn)op->fn_a)(op->comp_a, op->vr_a, (size_t)op->n, op->buf);
                if (status > 1) goto failed_a;
                op->calls++;
                status = ((set_real_fn)op->fn_b)(op->comp_b, op->vr_b, (size_t)op->n, op->buf);
                if (status > 1) {
                    out[2] = 1;
                    goto failed_a;
                }
                *op->last = *op->version_a;
                *op->version_b += 1;
                break;
            case OP_READ:
                if (row >= op->rows) {
                    status = 3;
                    goto failed_a;
                }
                op->calls++;
                status = ((get_real_fn)op->fn_a)(op->comp_a, op->vr_a, (size_t)op->n,
                                                 (double *)((char *)op->buf + row * op->stride));
                if (status > 1) goto failed_a;
                break;
            case OP_TIME:
                if (row >= op->rows) {
                    status = 3;
                    goto failed_a;
                }
                *(double *)((char *)op->buf + row * op->stride) = t0 + (double)row * h;
                break;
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
    }
    out[0] = n_steps;
}
