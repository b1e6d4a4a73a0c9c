"""The compiled reference without numba: the closed loop's DOP853 and its sampling as the
host's kernel library runs them.

``nnhfc build`` compiles :func:`fmu_controller.closed_loop.native_reference` ahead of
time with the FMUs' kernels (:mod:`nnhfc.kernels_aot`, the same numba code as the
JIT-compiled :func:`fmu_controller.closed_loop.integrate`, for the baseline CPU) and links
the host's objects into :func:`library_path`, named after the core
(:func:`plant_models.digest.core_digest`): a library of another core is never used.
:func:`experiments.reference.simulate_reference` calls it where it exists; ``nnhfc
reference`` then imports neither numba nor scipy, and loads no JIT-compiled kernel: its
loading was 0.4-0.5 s of its 0.55 s.
"""

from __future__ import annotations

import ctypes
import sys
from pathlib import Path

import numpy as np

from ssp.validated import switched_off

__all__ = ["library_path", "available", "integrate_and_sample", "LIBRARY_ENV"]

#: in the environment, "0": the reference integrates with numba's kernels, library or not
LIBRARY_ENV = "NNHFC_KERNEL_LIBRARY"

_ENTRY = "nnhfc_fmu_controller__closed_loop__native_reference"


def library_path() -> Path:
    """Where ``nnhfc build`` links the host's kernel library of this core (the user's cache,
    :func:`cosim.ccompiler.user_cache`)."""
    from cosim.ccompiler import user_cache
    from plant_models.digest import core_digest
    ext = ".dll" if sys.platform == "win32" else ".dylib" if sys.platform == "darwin" else ".so"
    return user_cache() / f"nnhfc_kernels-core-{core_digest()}{ext}"


def available() -> bool:
    """Whether this core's kernel library has been built here (and ``NNHFC_KERNEL_LIBRARY``
    is not ``0``: numba's kernels then integrate, as where no library was built)."""
    if switched_off(LIBRARY_ENV):
        return False
    try:
        return library_path().is_file()
    except OSError:
        return False


_function = None


def _entry():
    global _function
    if _function is None:
        lib = ctypes.CDLL(str(library_path()))
        fn = getattr(lib, _ENTRY)
        fn.argtypes = [ctypes.c_double, ctypes.c_double, ctypes.POINTER(ctypes.POINTER(ctypes.c_double))]
        fn.restype = ctypes.c_longlong
        _function = fn
    return _function


def integrate_and_sample(t0, t1, y0, t_eval, rtol, atol, max_step, args):
    """:func:`fmu_controller.closed_loop.integrate` of the closed loop, then
    :func:`~fmu_controller.closed_loop.closed_loop_samples` of its samples, in the library.

    Returns ``(Y, rows, nfev, status, t, y, bad)``: the states and the signals at
    ``t_eval`` (the signals for status :data:`~plant_models.ode.SUCCESS` only), the
    evaluations, the integrator's
    status, the time and state reached, and the first row whose signals are undefined
    (-1: none).
    """
    from fmu_controller import closed_loop as cl
    k, T_s, a, kind, sp, ref, lam_d, c = args
    f64 = np.ascontiguousarray
    y0, t_eval, atol = f64(y0, dtype=float), f64(t_eval, dtype=float), f64(atol, dtype=float)
    k, a, sp, ref, lam_d, c = (f64(v, dtype=float) for v in (k, a, sp, ref, lam_d, c))
    if ref.shape != (3, 1) or atol.shape != y0.shape or t_eval.ndim != 1:
        raise ValueError(f"native_reference: ref {ref.shape}, atol {atol.shape} for {y0.shape} states")
    head = np.zeros(cl.REF_HEAD)
    for i, v in ((cl.R_N, y0.size), (cl.R_NOUT, t_eval.size), (cl.R_T0, t0), (cl.R_T1, t1), (cl.R_RTOL, rtol),
                 (cl.R_MAX_STEP, max_step), (cl.R_NK, k.size), (cl.R_NA, a.size), (cl.R_NSP, sp.size),
                 (cl.R_NLAMD, lam_d.size), (cl.R_NC, c.size), (cl.R_TS, T_s), (cl.R_KIND, kind)):
        head[i] = v
    Y, rows = np.empty((t_eval.size, y0.size)), np.empty((t_eval.size, cl.SIGNALS))
    result = np.zeros(cl.REF_RESULT + y0.size)
    arrays = dict(head=head, y0=y0, t_eval=t_eval, atol=atol, k=k, a=a, sp=sp, ref=ref, lam_d=lam_d, c=c,
                  Y=Y, rows=rows, result=result)
    pd = ctypes.POINTER(ctypes.c_double)
    ptrs = (pd * len(cl.REF_POINTERS))(*[arrays[name].ctypes.data_as(pd) for name in cl.REF_POINTERS])
    if _entry()(0.0, 0.0, ptrs) != 0:
        raise RuntimeError("the kernel library's reference failed (numba raised inside it)")
    return (Y, rows, int(result[0]), int(result[1]), float(result[2]), result[cl.REF_RESULT:].copy(),
            int(result[3]))
