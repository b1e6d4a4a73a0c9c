"""Fixed-step integration over a communication step (used inside the FMUs).

The step ``h`` is split into ``k = ceil(h / max_substep)`` equal sub-steps, so
the last one lands exactly on ``t + h`` (``docs/theory.md``, "FMU stepping").

:func:`rk4_of` binds the scheme to one right-hand side and compiles it with
numba where it is installed (:mod:`plant_models.accel`), so that an FMU
integrates a compiled right-hand side over a whole step in one call.
:func:`rk4` is the same scheme for any Python callable.
"""

from __future__ import annotations

import math
import types

import numpy as np

from .accel import compile_kernels, jit

__all__ = ["bind_rhs", "substeps", "step_problem", "rk4", "rk4_of", "all_finite", "accept_step", "rk4_work",
           "MAX_SUBSTEPS", "TIME_TOL", "STEP_SIZE", "STEP_TIME", "STEP_WORK"]


def substeps(h, max_substep):
    """``(k, h/k)`` with the fewest sub-steps no longer than ``max_substep``."""
    k = max(1, math.ceil(h / max_substep - 1e-9))
    return k, h / k


#: the most sub-steps one communication step may take: a longer step is refused
#: (fmi2Discard) instead of holding the host for hours (1e6 steps of the FMUs'
#: RK4 take about 2 s compiled)
MAX_SUBSTEPS = 1_000_000
#: ``|t - time|`` allowed between fmi2DoStep's ``currentCommunicationPoint`` and
#: the FMU's time, relative to ``max(1, |time|)``: rounding of a master's grid
#: ``t0 + k h`` against the FMU's ``t + h``, not a missed or repeated step
TIME_TOL = 1e-9
#: the codes of :func:`step_problem`
STEP_SIZE, STEP_TIME, STEP_WORK = 1, 2, 3


def step_problem(t, h, time, max_substep):
    """0 if an FMU at ``time`` may step from ``t`` by ``h``, else the first check that fails:
    :data:`STEP_SIZE` (``h`` not finite and > 0), :data:`STEP_TIME` (``t`` not the FMU's
    ``time`` within :data:`TIME_TOL`) or :data:`STEP_WORK` (more than
    :data:`MAX_SUBSTEPS` sub-steps of ``max_substep``)."""
    if not (h > 0.0 and h < math.inf):
        return STEP_SIZE
    if not abs(t - time) <= TIME_TOL * max(1.0, abs(time)):
        return STEP_TIME
    if h / max_substep > MAX_SUBSTEPS:
        return STEP_WORK
    return 0


def all_finite(x):
    """True if every element of the array ``x`` is finite (a loop: compiled, it allocates
    nothing)."""
    for i in range(x.size):
        if not math.isfinite(x[i]):
            return False
    return True


def accept_step(new, state, time, t_end):
    """End of a native step: 1 (and nothing written) if ``new`` is not finite, else
    ``state[:] = new``, ``time[0] = t_end`` and 0."""
    if not all_finite(new):
        return 1
    for i in range(state.size):
        state[i] = new[i]
    time[0] = t_end
    return 0


#: the right-hand side of :func:`_rk4`, bound in a copy of this module's globals by :func:`rk4_of`
RHS = None


def rk4_work(nx, rhs_work):
    """The doubles of :func:`_rk4`'s work array for ``nx`` states and a right-hand side that
    needs ``rhs_work``: the four stages, the stage point, then the right-hand
    side's."""
    return 5 * nx + rhs_work


def _rk4(t, x, h, max_substep, out, w, args):
    """Classical Runge-Kutta from ``t`` to ``t + h`` in equal sub-steps of
    ``x' = RHS(t, x, out, w, *args)`` (the rates into ``out``, scratch in ``w``), ``RHS``
    bound by :func:`rk4_of`; the state at ``t + h`` into ``out`` (``x`` unchanged)::

        x+ = x + dt/6 (k1 + 2 (k2 + k3) + k4)

    ``w``: :func:`rk4_work` doubles; nothing is allocated.
    """
    n = x.size
    k, dt = substeps(h, max_substep)
    k1, k2, k3, k4 = w[:n], w[n:2 * n], w[2 * n:3 * n], w[3 * n:4 * n]
    xs, wr = w[4 * n:5 * n], w[5 * n:]
    for j in range(n):
        out[j] = x[j]
    for i in range(k):
        ti = t + i * dt
        RHS(ti, out, k1, wr, *args)
        for j in range(n):
            xs[j] = out[j] + k1[j] * (0.5 * dt)
        RHS(ti + 0.5 * dt, xs, k2, wr, *args)
        for j in range(n):
            xs[j] = out[j] + k2[j] * (0.5 * dt)
        RHS(ti + 0.5 * dt, xs, k3, wr, *args)
        for j in range(n):
            xs[j] = out[j] + k3[j] * dt
        RHS(ti + dt, xs, k4, wr, *args)
        for j in range(n):
            acc = (k2[j] + k3[j]) * 2.0 + k1[j] + k4[j]
            out[j] = out[j] + acc * (dt / 6.0)


def bind_rhs(template, rhs, name):
    """A copy of the scheme ``template`` whose global ``RHS`` is ``rhs``, named ``name``
    (its own function for numba, and its own disk cache): how :func:`rk4_of` and
    :func:`plant_models.ode.dop853_of` bind a scheme to one right-hand side."""
    g = dict(template.__globals__)
    g["RHS"] = rhs
    fn = types.FunctionType(template.__code__, g, name, template.__defaults__, template.__closure__)
    fn.__qualname__ = name
    fn.__doc__ = template.__doc__
    return fn


def rk4_of(rhs, name=None, compile=True):
    """``step(t, x, h, max_substep, out, w, args)``: the classical Runge-Kutta scheme for
    ``x' = rhs(t, x, out, w, *args)`` from ``t`` to ``t + h`` in equal sub-steps, the state
    at ``t + h`` into ``out``, ``w`` of :func:`rk4_work` doubles.

    With ``compile`` (and numba installed) it is compiled, ``rhs`` must be a
    kernel, and ``name`` (default ``rk4_<rhs name>``) keeps its disk cache apart
    from other right-hand sides'.
    """
    fn = bind_rhs(_rk4, rhs, name or f"rk4_{getattr(rhs, '__name__', 'rhs')}")
    return jit(fn) if compile else fn


def _returned_rates(f):
    """``f(t, x, *args)`` (rates returned) as the right-hand side of :func:`_rk4`."""
    def rhs(t, x, out, w, *args):
        out[:] = f(t, x, *args)
    return rhs


def rk4(f, t, x, h, max_substep, args=()):
    """:func:`rk4_of` for a Python callable ``f(t, x, *args)`` that returns the rates,
    uncompiled: the state at ``t + h`` as a new array."""
    x = np.asarray(x, dtype=float)
    out = np.empty_like(x)
    rk4_of(_returned_rates(f), compile=False)(t, x, h, max_substep, out, np.empty(rk4_work(x.size, 0)), args)
    return out


compile_kernels(globals(), ["substeps", "step_problem", "all_finite", "accept_step", "rk4_work"])
