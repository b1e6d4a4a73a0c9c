"""A compiled adaptive ODE integrator: Dormand-Prince 8(5,3) with dense output.

``docs/theory.md``, "Monolithic reference". The integrator of the monolithic
reference when its right-hand side is a kernel: scipy's ``DOP853``
(``scipy/integrate/_ivp/rk.py``) step for step, compiled with the
right-hand side, so that no Python runs between two evaluations:

* the tableau (``A``, ``B``, ``C``, ``E3``, ``E5``, ``D``) is scipy's own
  (``scipy.integrate._ivp.dop853_coefficients``), not a copy;
* the first step is scipy's ``select_initial_step`` (Hairer, Norsett and
  Wanner, II.4) for an error estimator of order 7;
* the error norm is DOP853's blend of the 5th- and 3rd-order estimates,
  ``|h| ||e5||^2 / sqrt(N (||e5||^2 + 0.01 ||e3||^2))`` of the errors
  weighted by ``atol_i + rtol max(|y_i|, |y_i+|)``;
* the step-size control is scipy's: a step is accepted when that norm is
  below 1, the next step is ``h min(10, 0.9 err^(-1/8))`` (at most ``h``
  right after a rejection), a rejected step shrinks by
  ``max(0.2, 0.9 err^(-1/8))``, and the integration fails when the step falls
  below ten spacings of the floats at ``t``;
* the solution on the sampling grid is DOP853's 7th-order dense output (three
  more evaluations in each step that holds a sample), as ``solve_ivp`` with
  ``t_eval`` samples it.

Two ways of ending differ from scipy's, which the reference needs:

* a right-hand side that is not finite ends the integration there
  (:data:`NOT_FINITE`, with that evaluation's time and state), where scipy
  would shrink the step until it fails: a kernel returns NaN where the model
  is undefined (out of reach, singular contact), where a Python right-hand
  side raises, and a trajectory that creeps towards such a point would else
  take steps of 1e-11 s for ever;
* Hairer's stiffness test of DOP853 (``dop853.f``; Hairer and Wanner, "Solving
  Ordinary Differential Equations II", IV.2, automatic stiffness detection): ``|h| lambda``
  estimated at each accepted step as ``|h| ||f(y+) - f(y12)|| / ||y+ - y12||``
  (the new point against the last stage's, both at ``t + h``); 15 estimates
  above 6.1 (DOP853's stability boundary) before 6 below end it with
  :data:`STIFF`: an explicit method then crawls at its stability limit, and
  the caller takes a stiff solver.

The right-hand side is bound by :func:`dop853_of`, as
:func:`~plant_models.integrators.rk4_of` binds the FMUs' fixed-step scheme:
``rhs(t, x, *args)`` returns ``x'`` as a new array.
"""

from __future__ import annotations

import math
import os

import numpy as np

from .accel import compile_kernels, jit, jit_enabled
from .integrators import all_finite, bind_rhs


def _scipy_tableau():
    """scipy's DOP853 tableau, ``scipy/integrate/_ivp/dop853_coefficients.py`` (a table of
    numbers that imports numpy alone), executed as a module of its own: imported through
    ``scipy.integrate`` it imports all of that package first, 0.5 s of ``nnhfc
    reference``'s 1.1 s on the kernel library. scipy's own module where it is imported
    already, or where the file is not where scipy keeps it."""
    import importlib
    import importlib.util
    import sys
    name = "scipy.integrate._ivp.dop853_coefficients"
    if name not in sys.modules:
        spec = importlib.util.find_spec("scipy")          # finds, does not import
        folders = list(spec.submodule_search_locations or []) if spec is not None else []
        for folder in folders:
            path = os.path.join(folder, "integrate", "_ivp", "dop853_coefficients.py")
            if os.path.isfile(path):
                own = importlib.util.spec_from_file_location("plant_models._dop853_coefficients", path)
                module = importlib.util.module_from_spec(own)
                own.loader.exec_module(module)
                return module
    return importlib.import_module(name)


_dop853 = _scipy_tableau()

__all__ = ["dop853_of", "dop853", "rms_norm", "combine", "SUCCESS", "TOO_SMALL_STEP", "NOT_FINITE", "STIFF",
           "STAGES", "ORDER", "ERROR_ORDER"]

#: status of the integrators of :func:`dop853_of`: the end was reached; the
#: step fell below ten spacings of the floats at ``t`` (scipy's "Required step
#: size is less than spacing between numbers"); the right-hand side was not
#: finite; the problem became stiff (the module docstring)
SUCCESS, TOO_SMALL_STEP, NOT_FINITE, STIFF = 0, -1, -2, -3
#: Hairer's stiffness test: ``|h| lambda`` above :data:`STIFF_HLAMBDA` at
#: :data:`STIFF_STEPS` accepted steps, unless :data:`NONSTIFF_STEPS` below come between
STIFF_HLAMBDA, STIFF_STEPS, NONSTIFF_STEPS = 6.1, 15, 6
#: the method's order, its error estimator's, and its stages per step (the 13th
#: evaluation, at the new point, is the next step's first: FSAL)
ORDER, ERROR_ORDER, STAGES = 8, 7, _dop853.N_STAGES
#: scipy's step-size control (``rk.py``)
SAFETY, MIN_FACTOR, MAX_FACTOR = 0.9, 0.2, 10.0

# the tableau, read into arrays of this module (numba freezes them as constants)
_A = np.ascontiguousarray(_dop853.A, dtype=np.float64)
_B = np.ascontiguousarray(_dop853.B, dtype=np.float64)
_C = np.ascontiguousarray(_dop853.C, dtype=np.float64)
_E3 = np.ascontiguousarray(_dop853.E3, dtype=np.float64)
_E5 = np.ascontiguousarray(_dop853.E5, dtype=np.float64)
_D = np.ascontiguousarray(_dop853.D, dtype=np.float64)
_EXTENDED = _dop853.N_STAGES_EXTENDED

#: the right-hand side of :func:`_dop853`, bound in a copy of this module's globals by :func:`dop853_of`
RHS = None


def rms_norm(v):
    """``||v||_2 / sqrt(N)``: scipy's ``norm``, summed in order."""
    s = 0.0
    for i in range(v.size):
        s += v[i] * v[i]
    return math.sqrt(s) / math.sqrt(v.size)


def combine(K, w, rows, out):
    """``out = sum_{r < rows} w_r K[r]``, row by row in the order of ``r`` (the sums of
    scipy's ``np.dot(K.T, w)``; zero weights of the tableau are skipped, which
    changes no finite sum)."""
    out[:] = 0.0
    for r in range(rows):
        a = w[r]
        if a != 0.0:
            for j in range(out.size):
                out[j] += K[r, j] * a


def _dop853(t0, t1, y0, t_eval, rtol, atol, max_step, args):
    """Integrate ``y' = RHS(t, y, *args)`` from ``t0`` to ``t1`` by DOP853 and sample
    it at ``t_eval`` (ascending, within ``[t0, t1]``) from its dense output.

    Returns ``(Y, nfev, status, t, y)``: the samples ``Y[k] = y(t_eval[k])`` (rows
    past a failure are NaN), the number of evaluations of ``RHS``, the status
    (:data:`SUCCESS`, :data:`TOO_SMALL_STEP`, :data:`NOT_FINITE`, :data:`STIFF`),
    and the time and state reached, or for :data:`NOT_FINITE` those of the
    evaluation that was not finite. ``atol`` holds one absolute tolerance per state.
    """
    n = y0.size
    n_out = t_eval.size
    Y = np.full((n_out, n), np.nan)
    K = np.empty((_EXTENDED, n))
    F = np.empty((7, n))
    ys, acc, a5, a3 = np.empty(n), np.empty(n), np.empty(n), np.empty(n)
    y = y0.copy()
    y_new = np.empty(n)
    t = t0
    i_out = 0
    f = RHS(t, y, *args).copy()       # RHS may return a view of a work array of its own
    nfev = 1
    if not all_finite(f):
        return Y, nfev, NOT_FINITE, t, y
    if t1 == t0:
        while i_out < n_out:
            Y[i_out, :] = y
            i_out += 1
        return Y, nfev, SUCCESS, t, y
    # select_initial_step (scipy's common.py) for an error estimator of order 7
    interval = t1 - t0
    scale = atol + np.abs(y) * rtol
    d0, d1 = rms_norm(y / scale), rms_norm(f / scale)
    h0 = 1e-6 if (d0 < 1e-5 or d1 < 1e-5) else 0.01 * d0 / d1
    h0 = min(h0, interval)
    y1 = y + h0 * f
    f1 = RHS(t + h0, y1, *args)
    nfev += 1
    if not all_finite(f1):
        return Y, nfev, NOT_FINITE, t + h0, y1
    d2 = rms_norm((f1 - f) / scale) / h0
    if d1 <= 1e-15 and d2 <= 1e-15:
        h1 = max(1e-6, h0 * 1e-3)
    else:
        h1 = (0.01 / max(d1, d2)) ** (1.0 / (ERROR_ORDER + 1))
    h_abs = min(100.0 * h0, h1, interval, max_step)
    exponent = -1.0 / (ERROR_ORDER + 1)
    stiff, nonstiff = 0, 0
    while t < t1:
        min_step = 10.0 * abs(np.nextafter(t, np.inf) - t)
        if h_abs > max_step:
            h_abs = max_step
        elif h_abs < min_step:
            h_abs = min_step
        rejected = False
        while True:
            if h_abs < min_step:
                return Y, nfev, TOO_SMALL_STEP, t, y
            t_new = t + h_abs
            if t_new > t1:
                t_new = t1
            h = t_new - t
            h_abs = abs(h)
            # the step (scipy's rk_step): 12 stages, the solution, and f at the new point
            K[0, :] = f
            for s in range(1, STAGES):
                combine(K, _A[s], s, acc)
                for j in range(n):
                    ys[j] = y[j] + acc[j] * h
                K[s, :] = RHS(t + _C[s] * h, ys, *args)
                if not all_finite(K[s]):
                    return Y, nfev + s, NOT_FINITE, t + _C[s] * h, ys
            combine(K, _B, STAGES, acc)
            for j in range(n):
                y_new[j] = y[j] + h * acc[j]
            K[STAGES, :] = RHS(t + h, y_new, *args)
            nfev += STAGES
            if not all_finite(K[STAGES]):
                return Y, nfev, NOT_FINITE, t + h, y_new
            # the error norm (DOP853._estimate_error_norm)
            combine(K, _E5, STAGES + 1, a5)
            combine(K, _E3, STAGES + 1, a3)
            e5 = 0.0
            e3 = 0.0
            for j in range(n):
                sc = atol[j] + max(abs(y[j]), abs(y_new[j])) * rtol
                v5, v3 = a5[j] / sc, a3[j] / sc
                e5 += v5 * v5
                e3 += v3 * v3
            if e5 == 0.0 and e3 == 0.0:
                err = 0.0
            else:
                err = abs(h) * e5 / math.sqrt((e5 + 0.01 * e3) * n)
            if err < 1.0:
                factor = MAX_FACTOR if err == 0.0 else min(MAX_FACTOR, SAFETY * err ** exponent)
                if rejected:
                    factor = min(1.0, factor)
                h_abs *= factor
                break
            factor = SAFETY * err ** exponent
            h_abs *= factor if factor > MIN_FACTOR else MIN_FACTOR      # NaN -> MIN_FACTOR
            rejected = True
        # Hairer's stiffness test: ys still holds the last stage's point (c = 1, at t + h)
        num = 0.0
        den = 0.0
        for j in range(n):
            num += (K[STAGES, j] - K[STAGES - 1, j]) ** 2
            den += (y_new[j] - ys[j]) ** 2
        if den > 0.0 and abs(h) * math.sqrt(num / den) > STIFF_HLAMBDA:
            nonstiff = 0
            stiff += 1
            if stiff == STIFF_STEPS:
                return Y, nfev, STIFF, t, y
        else:
            nonstiff += 1
            if nonstiff == NONSTIFF_STEPS:
                stiff = 0
        t_old = t
        t = t_new
        if i_out < n_out and t_eval[i_out] <= t:
            # DOP853's dense output: three more stages, then the interpolant F
            for s in range(STAGES + 1, _EXTENDED):
                combine(K, _A[s], s, acc)
                for j in range(n):
                    ys[j] = y[j] + acc[j] * h
                K[s, :] = RHS(t_old + _C[s] * h, ys, *args)
                if not all_finite(K[s]):
                    return Y, nfev + s - STAGES, NOT_FINITE, t_old + _C[s] * h, ys
            nfev += _EXTENDED - STAGES - 1
            for j in range(n):
                dy = y_new[j] - y[j]
                F[0, j] = dy
                F[1, j] = h * K[0, j] - dy
                F[2, j] = 2.0 * dy - h * (K[STAGES, j] + K[0, j])
            for i in range(4):
                combine(K, _D[i], _EXTENDED, acc)
                for j in range(n):
                    F[3 + i, j] = h * acc[j]
            while i_out < n_out and t_eval[i_out] <= t:
                # Dop853DenseOutput: Horner in x and 1 - x over F reversed, then + y_old
                x = (t_eval[i_out] - t_old) / h
                xm = 1.0 - x
                row = Y[i_out]
                for j in range(n):
                    v = F[6, j] * x
                    v = (v + F[5, j]) * xm
                    v = (v + F[4, j]) * x
                    v = (v + F[3, j]) * xm
                    v = (v + F[2, j]) * x
                    v = (v + F[1, j]) * xm
                    v = (v + F[0, j]) * x
                    row[j] = v + y[j]
                i_out += 1
        y[:] = y_new
        f[:] = K[STAGES]
    return Y, nfev, SUCCESS, t, y


def dop853_of(rhs, name=None, compile=True, cache=True):
    """``integrate(t0, t1, y0, t_eval, rtol, atol, max_step, args)``: :func:`_dop853`
    for ``y' = rhs(t, y, *args)``.

    With ``compile`` (and numba installed) it is compiled with ``rhs``, which
    must then be a kernel; ``name`` (default ``dop853_<rhs name>``) keeps its
    disk cache apart from other right-hand sides'. ``cache=False`` compiles
    without a disk cache: for a right-hand side outside the core, whose
    changes the cache's key (:func:`~plant_models.accel.core_digest`) does not see.
    """
    fn = bind_rhs(_dop853, rhs, name or f"dop853_{getattr(rhs, '__name__', 'rhs')}")
    if not compile:
        return fn
    if cache or not jit_enabled():
        return jit(fn)
    import numba
    return numba.njit(error_model="numpy")(fn)


def dop853(f, t_span, y0, t_eval, rtol=1e-9, atol=1e-9, max_step=math.inf, args=()):
    """:func:`dop853_of` for a Python callable ``f(t, y, *args)``, uncompiled;
    ``atol`` a number or one per state."""
    y0 = np.asarray(y0, dtype=float)
    atol = np.broadcast_to(np.asarray(atol, dtype=float), y0.shape).copy()
    return dop853_of(f, compile=False)(float(t_span[0]), float(t_span[1]), y0,
                                       np.asarray(t_eval, dtype=float), float(rtol), atol,
                                       float(max_step), tuple(args))


compile_kernels(globals(), ["rms_norm", "combine"])
