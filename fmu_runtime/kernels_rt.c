/*
 * The run-time support of the FMUs' kernel library (binaries/linux64/nnhfc_kernels.so).
 *
 * nnhfc build compiles the native entry points of the kernels (numba, ahead of
 * time: nnhfc/kernels_aot.py) to object code. That code calls a few functions
 * of numba's runtime, which numba provides in its own extension modules when
 * it compiles in the process; here they are, in plain C, so the library needs
 * libc and libm only: no numba, no Python, no BLAS.
 *
 * - NRT_Allocate, NRT_Free, NRT_MemInfo_alloc, NRT_MemInfo_alloc_aligned,
 *   NRT_MemInfo_call_dtor: the allocation of the arrays a kernel creates
 *   (np.empty, np.zeros). The MemInfo layout is numba's (numba/core/runtime/
 *   nrt.cpp: refct, dtor, dtor_info, data, size, external_allocator); the
 *   object code's own NRT_incref/NRT_decref count references in it.
 * - NRT_MemInfo_new_varsize_dtor, NRT_MemInfo_varsize_realloc: the strings
 *   of the messages of numba's shape errors (a slice assigned from an array
 *   of another shape), which the reference's integrator (the host's kernel
 *   library, experiments/native_reference.py) contains: a MemInfo whose data
 *   is a block of its own, as numba's nrt.cpp makes it.
 * - numba_nextafter: the C library's nextafter, as numba/_helperlib.c calls it
 *   for np.nextafter (the integrator's smallest step).
 * - numba_attempt_nocopy_reshape: numba's copy of NumPy's
 *   _attempt_nocopy_reshape (numba/_helperlib.c; BSD 2-clause, Copyright (c)
 *   2012, Anaconda, Inc.; NumPy's BSD 3-clause), for ndarray.reshape.
 * - The Python C API functions that numba's exception-unwrapping helper
 *   (__excinfo_unwrap_args*) references. That helper is called only by
 *   numba's cfunc wrapper when it turns a kernel's exception into a Python
 *   one; the library's entry points (generated beside this file) call the
 *   kernels without that wrapper and return 1 ("take the Python path") on
 *   any exception, so these are never reached. They are local symbols: the
 *   version script exports nnhfc_* only, so they cannot shadow a real Python
 *   in the process.
 */

#include <math.h>
#include <stddef.h>
#include <stdint.h>
#include <stdlib.h>
#include <string.h>

typedef void (*NRT_dtor_function)(void *ptr, size_t size, void *info);

typedef struct {
    size_t refct;
    NRT_dtor_function dtor;
    void *dtor_info;
    void *data;
    size_t size;
    void *external_allocator;
} NRT_MemInfo;

void *NRT_Allocate(size_t size) { return malloc(size); }

void NRT_Free(void *ptr) { free(ptr); }

/* the MemInfo and its data in one block, the data aligned to `align` (0: none) */
static NRT_MemInfo *allocate(size_t size, unsigned align)
{
    char *base = (char *)malloc(sizeof(NRT_MemInfo) + size + 2 * (size_t)align);
    if (!base) return NULL;
    NRT_MemInfo *mi = (NRT_MemInfo *)base;
    char *data = base + sizeof(NRT_MemInfo);
    if (align) {
        size_t rem = (size_t)data % align;
        if (rem) data += align - rem;
    }
    mi->refct = 1;
    mi->dtor = NULL;
    mi->dtor_info = NULL;
    mi->data = data;
    mi->size = size;
    mi->external_allocator = NULL;
    return mi;
}

NRT_MemInfo *NRT_MemInfo_alloc(size_t size) { return allocate(size, 0); }

void NRT_MemInfo_call_dtor(NRT_MemInfo *mi);

/* NRT_decref for the objects emitted for other platforms (nnhfc/kernels_aot.py declares
 * it there instead of numba's host definition): one instance's arrays are used by one
 * thread at a time (FMI), so a plain count does. The host's objects define their own,
 * which the linker takes first (this one is weak). */
#ifndef _WIN32
__attribute__((weak))
#endif
void NRT_decref(NRT_MemInfo *mi)
{
    if (mi && --mi->refct == 0) NRT_MemInfo_call_dtor(mi);
}

NRT_MemInfo *NRT_MemInfo_alloc_aligned(size_t size, unsigned align) { return allocate(size, align); }

NRT_MemInfo *NRT_MemInfo_alloc_safe_aligned(size_t size, unsigned align) { return allocate(size, align); }

void NRT_MemInfo_call_dtor(NRT_MemInfo *mi)
{
    if (mi->dtor) mi->dtor(mi->data, mi->size, mi->dtor_info);
    free(mi);
}

/* numba's nrt_varsize_dtor: the elements' destructor (info) on the data, then the data */
static void varsize_dtor(void *ptr, size_t size, void *info)
{
    (void)size;
    if (info) ((void (*)(void *))info)(ptr);
    free(ptr);
}

NRT_MemInfo *NRT_MemInfo_new_varsize_dtor(size_t size, NRT_dtor_function dtor)
{
    NRT_MemInfo *mi = (NRT_MemInfo *)malloc(sizeof(NRT_MemInfo));
    if (!mi) return NULL;
    mi->data = malloc(size ? size : 1);
    if (!mi->data) {
        free(mi);
        return NULL;
    }
    mi->refct = 1;
    mi->dtor = varsize_dtor;
    mi->dtor_info = (void *)dtor;
    mi->size = size;
    mi->external_allocator = NULL;
    return mi;
}

void *NRT_MemInfo_varsize_realloc(NRT_MemInfo *mi, size_t size)
{
    void *data = realloc(mi->data, size ? size : 1);
    if (!data) return NULL;
    mi->data = data;
    mi->size = size;
    return data;
}

double numba_nextafter(double a, double b) { return nextafter(a, b); }

#define MAXDIMS 64

static int nocopy_empty_reshape(int64_t newnd, int64_t *newstrides, int64_t itemsize)
{
    for (int64_t i = 0; i < newnd; i++) newstrides[i] = itemsize;
    return 1;
}

int numba_attempt_nocopy_reshape(int64_t nd, const int64_t *dims, const int64_t *strides,
                                 int64_t newnd, const int64_t *newdims, int64_t *newstrides,
                                 int64_t itemsize, int is_f_order)
{
    int oldnd = 0;
    int64_t olddims[MAXDIMS], oldstrides[MAXDIMS];
    int64_t np_, op, last_stride;
    int oi, oj, ok, ni, nj, nk;

    if (nd > MAXDIMS) return 0;
    for (oi = 0; oi < nd; oi++) {
        if (dims[oi] != 1) {
            olddims[oldnd] = dims[oi];
            oldstrides[oldnd] = strides[oi];
            oldnd++;
        }
    }
    np_ = 1;
    for (ni = 0; ni < newnd; ni++) np_ *= newdims[ni];
    op = 1;
    for (oi = 0; oi < oldnd; oi++) op *= olddims[oi];
    if (np_ != op) return 0;
    if (np_ == 0) return nocopy_empty_reshape(newnd, newstrides, itemsize);

    oi = 0; oj = 1; ni = 0; nj = 1;
    while (ni < newnd && oi < oldnd) {
        np_ = newdims[ni];
        op = olddims[oi];
        while (np_ != op) {
            if (np_ < op) np_ *= newdims[nj++];
            else op *= olddims[oj++];
        }
        for (ok = oi; ok < oj - 1; ok++) {
            if (is_f_order) {
                if (oldstrides[ok + 1] != olddims[ok] * oldstrides[ok]) return 0;
            } else {
                if (oldstrides[ok] != olddims[ok + 1] * oldstrides[ok + 1]) return 0;
            }
        }
        if (is_f_order) {
            newstrides[ni] = oldstrides[oi];
            for (nk = ni + 1; nk < nj; nk++) newstrides[nk] = newstrides[nk - 1] * newdims[nk - 1];
        } else {
            newstrides[nj - 1] = oldstrides[oj - 1];
            for (nk = nj - 1; nk > ni; nk--) newstrides[nk - 1] = newstrides[nk] * newdims[nk];
        }
        ni = nj++;
        oi = oj++;
    }
    last_stride = ni >= 1 ? newstrides[ni - 1] : itemsize;
    if (is_f_order && ni >= 1) last_stride *= newdims[ni - 1];
    for (nk = ni; nk < newnd; nk++) newstrides[nk] = last_stride;
    return 1;
}

/* never reached (see the header): numba's exception-unwrapping helper only */
void *PyExc_RuntimeError = NULL;
void PyErr_SetString(void *type, const char *msg) { (void)type; (void)msg; }
int64_t PyObject_Hash(void *o) { (void)o; return -1; }
void *PyTuple_Pack(int64_t n, ...) { (void)n; return NULL; }
void *PyUnicode_FromKindAndData(int kind, const void *buffer, int64_t size)
{
    (void)kind; (void)buffer; (void)size;
    return NULL;
}
void Py_FatalError(const char *msg) { (void)msg; abort(); }
