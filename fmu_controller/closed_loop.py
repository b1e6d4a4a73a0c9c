"""The monolithic reference's closed loop as kernels: two joints on one rigid surface.

``docs/theory.md``, "The algebraic loop" and "The monolithic reference". The
state is ``x = [q1, q1', lambda_m, vec W, vec V, z]`` (the plant's rigid state,
then the controller's), as :class:`experiments.reference.MonolithicSystem` lays it
out. At each evaluation:

* the plant's terms at ``(q1, q1')``: :func:`~plant_models.contact.rigid_two_joint`
  (R5-R7), which gives the full ``q = [q1, Omega(q1)]`` and ``q' = L q1'``;
* the law's ``J`` and ``L`` at that measured ``q`` (its own copy of the arm and
  the surface): :func:`~plant_models.surfaces.two_joint_J_L` (R1, R3);
* the measured force: the sensor state (C2), or with ideal sensing the
  solution of the tau <-> lambda loop (:func:`loop_force`, L1), where
  ``lambda0`` is R7's ``lambda`` at ``tau = 0`` and ``T = K_f J^T`` is K3's
  gain on the measured force;
* the torque and the law's outputs: :func:`~fmu_controller.kernels.law_outputs`
  (K0-K4, N1, N2), the controller FMU's;
* the rates: :func:`~plant_models.contact.rates_of_fields` (R6, R7, C2) of those terms, the
  plant FMU's, and :func:`~fmu_controller.kernels.law_rates` (K5-K7), the
  controller FMU's.

Every formula is one of those kernels'; this module only wires them, so the
reference and the FMUs integrate the same equations. :func:`integrate` is the
compiled DOP853 of :mod:`plant_models.ode` bound to :func:`rates_in_work`, which
evaluates :func:`closed_loop_rates_into` in one work array and allocates nothing.

The arguments ``args`` of the kernels are, in this order: the plant's
constants ``k`` (:data:`~plant_models.contact.N_CONSTANTS`), the sensor's
``T_s`` (0: ideal), the law's link lengths, surface kind and surface floats,
its reference ``[offset, amplitude, omega]`` (``(3, 1)``), ``lambda_d`` and
its constants ``c`` (:data:`~fmu_controller.kernels.CONSTANTS`).
"""

from __future__ import annotations

import math

import numpy as np

from plant_models.accel import carray, compile_kernels, matrix, native
from plant_models.contact import (
    N_FIELDS,
    OK,
    SINGULAR,
    TWO_JOINT_FIELDS,
    accel_and_lambda,
    rates_of_fields,
    rigid_two_joint,
)
from plant_models.linalg import solve_into
from plant_models.ode import SUCCESS, dop853_of
from plant_models.surfaces import two_joint_J_L

from .kernels import CFG_N_H, law_outputs_into, law_rates_into, law_work, reference_at

__all__ = ["loop_force_into", "loop_work", "loop_force", "closed_loop_terms", "terms_work", "rates_work", "closed_loop_rates_into",
           "closed_loop_rates", "integration_work", "rates_in_work", "closed_loop_samples", "integrate", "native_reference",
           "PLANT_STATES", "LAW_OUTPUTS", "SIGNALS", "REF_HEAD", "REF_RESULT", "REF_POINTERS"]

#: states of the plant in ``x``: ``q1, q1', lambda_m``
PLANT_STATES = 3
#: entries of :func:`~fmu_controller.kernels.law_outputs` for two joints, one
#: constraint: ``tau (2), e, r, lambda_d - lambda_m, ||W||_F, ||V||_F``
LAW_OUTPUTS = 7
#: columns of :func:`closed_loop_samples` (``MonolithicSystem.signal_names``)
SIGNALS = 19
#: :func:`native_reference`'s head (``ptrs[0]``): the sizes of the states, the samples and
#: the arguments, the integrator's settings, and the sensor's ``T_s`` and surface kind
REF_HEAD = 13
R_N, R_NOUT, R_T0, R_T1, R_RTOL, R_MAX_STEP, R_NK, R_NA, R_NSP, R_NLAMD, R_NC, R_TS, R_KIND = range(REF_HEAD)
#: :func:`native_reference`'s result (``ptrs[12]``) before the state reached: the evaluations,
#: the integrator's status (:mod:`plant_models.ode`), the time reached, the first row of the
#: samples whose signals are undefined (-1: none)
REF_RESULT = 4
#: the arrays of :func:`native_reference`'s ``ptrs``, in order
REF_POINTERS = ("head", "y0", "t_eval", "atol", "k", "a", "sp", "ref", "lam_d", "c", "Y", "rows", "result")
_B0 = TWO_JOINT_FIELDS.index("B0")
_PHI, _X, _Y = TWO_JOINT_FIELDS.index("phi"), TWO_JOINT_FIELDS.index("x"), TWO_JOINT_FIELDS.index("y")


def loop_force_into(lam0, B, tau0, T, out, w):
    """``lambda`` of the affine tau <-> lambda loop (L1) into ``out`` (m)::

        lambda = lambda0 + B (tau0 + T lambda)   <=>   (I - B T) lambda = lambda0 + B tau0

    ``lam0`` (m), ``B`` (m x n), ``tau0`` (n), ``T`` (n x m); in closed form for one
    constraint, else by Gaussian elimination (:func:`~plant_models.linalg.solve_into`,
    False where ``I - B T`` is exactly singular). ``w``: :func:`loop_work` doubles.
    """
    m, n = B.shape
    A, b, U = matrix(w, m, m), matrix(w[m * m:], m, 1), matrix(w[m * m + m:], m, m)
    for i in range(m):
        Bt = 0.0
        for j in range(n):
            Bt += B[i, j] * tau0[j]
        b[i, 0] = lam0[i] + Bt
        for k in range(m):
            BT = 0.0
            for j in range(n):
                BT += B[i, j] * T[j, k]
            A[i, k] = (1.0 if i == k else 0.0) - BT
    if m == 1:
        out[0] = b[0, 0] / A[0, 0]
        return True
    return solve_into(A, b, matrix(out, m, 1), U)


def loop_work(m):
    """The doubles of :func:`loop_force_into`'s work array: ``I - B T``, the right-hand side
    and the elimination's copy."""
    return 2 * m * m + m


def loop_force(lam0, B, tau0, T):
    """:func:`loop_force_into` as a new array (L1)."""
    m = B.shape[0]
    out = np.empty(m)
    loop_force_into(lam0, B, tau0, T, out, np.empty(loop_work(m)))
    return out


def closed_loop_terms(t, x, k, T_s, a, kind, sp, ref, lam_d, c, f, q, dq, J, L, lam, lo, w):
    """The closed loop at ``(t, x)`` into the given arrays; returns the status of
    :func:`~plant_models.contact.rigid_two_joint`, or ``SINGULAR`` for a singular
    ``J2`` at the law's measured ``q`` (the arrays are then incomplete).

    ``f``: the plant's :data:`~plant_models.contact.TWO_JOINT_FIELDS` (R5-R7);
    ``q``, ``q'``: the full joint state; ``J``, ``L``: the law's at ``q`` (R1,
    R3); ``lam = [lambda_m, lambda_true]``: the sensor state and R7's force, or
    both L1's solution with ideal sensing; ``lo``: the law's outputs with that
    ``lambda_m`` (:data:`LAW_OUTPUTS`, K0-K4); ``w``: :func:`terms_work` doubles.
    """
    status = rigid_two_joint(k, x[:1], x[1], 0.0, 0.0, f)
    if status != OK:
        return status
    q[0], q[1] = x[0], f[0]
    dq[0], dq[1] = x[1], f[1]
    if not two_joint_J_L(a, kind, sp, q, J, L):
        return SINGULAR
    xc = x[PLANT_STATES:]
    lw = w[5 + loop_work(1):]
    if T_s > 0.0:
        lam[0] = x[2]                                       # C2: the sensor's state
        law_outputs_into(t, xc, q[:1], dq[:1], J, L, lam[:1], lam_d, ref, c, lo, lw)
        lam[1] = accel_and_lambda(f, lo[0], lo[1])[1]       # R7
        return OK
    # ideal sensing: tau0 is the torque at lambda_m = 0, lambda0 R7's lambda at tau = 0 (L1)
    zero, lam0, T, lam_loop = w[:1], w[1:2], matrix(w[2:], 2, 1), w[4:5]
    zero[0] = 0.0
    law_outputs_into(t, xc, q[:1], dq[:1], J, L, zero, lam_d, ref, c, lo, lw)
    lam0[0] = accel_and_lambda(f, 0.0, 0.0)[1]
    for j in range(2):
        T[j, 0] = c[5] * J[0, j]                            # K3's T = K_f J^T
    loop_force_into(lam0, matrix(f[_B0:], 1, 2), lo[:2], T, lam_loop, w[5:])
    lam[:] = lam_loop[0]
    law_outputs_into(t, xc, q[:1], dq[:1], J, L, lam[:1], lam_d, ref, c, lo, lw)
    return OK


def terms_work(N_h):
    """The doubles of :func:`closed_loop_terms`' work array: ideal sensing's ``lambda_m = 0``,
    ``lambda0``, ``T = K_f J^T``, the loop's ``lambda`` and :func:`loop_work`, then the
    law's (:func:`~fmu_controller.kernels.law_work` of two joints and one constraint)."""
    return 5 + loop_work(1) + law_work(2, 1, N_h)


def rates_work(N_h):
    """The doubles of :func:`closed_loop_rates_into`'s work array: the plant's fields,
    ``q``, ``q'``, ``J``, ``L``, ``lambda``, the law's outputs, then :func:`terms_work`,
    whose law's part the law's rates use after it."""
    return N_FIELDS + 10 + LAW_OUTPUTS + terms_work(N_h)


def closed_loop_rates_into(t, x, out, w, k, T_s, a, kind, sp, ref, lam_d, c):
    """``x'`` of the closed loop into ``out`` (R5-R7, C2, K0-K7, L1); NaN where
    :func:`closed_loop_terms` fails (the integrator then shrinks its step until it
    gives up, and the Python path names the reason). ``w``: :func:`rates_work` doubles;
    nothing is allocated."""
    f = w[:N_FIELDS]
    o = N_FIELDS
    q, dq, J, L, lam = w[o:o + 2], w[o + 2:o + 4], matrix(w[o + 4:], 1, 2), matrix(w[o + 6:], 2, 1), w[o + 8:o + 10]
    o += 10
    lo, rest = w[o:o + LAW_OUTPUTS], w[o + LAW_OUTPUTS:]
    if closed_loop_terms(t, x, k, T_s, a, kind, sp, ref, lam_d, c, f, q, dq, J, L, lam, lo, rest) != OK:
        for i in range(x.size):
            out[i] = math.nan
        return
    # the plant FMU's rates (two_joint_rates_into's) from the fields f the terms computed at
    # this (q1, q1') with tau_d = 0; an ideal sensor's state is unused and held:
    # (lambda - lambda_m) / inf = 0
    rates_of_fields(f, x[:PLANT_STATES], lo[:2], T_s if T_s > 0.0 else math.inf, out[:PLANT_STATES])
    law_rates_into(t, x[PLANT_STATES:], out[PLANT_STATES:], rest, q[:1], dq[:1], L, lam[:1], lam_d, ref, c)


def closed_loop_rates(t, x, k, T_s, a, kind, sp, ref, lam_d, c):
    """:func:`closed_loop_rates_into` as a new array."""
    out = np.empty(x.size)
    closed_loop_rates_into(t, x, out, np.empty(rates_work(int(c[CFG_N_H]))), k, T_s, a, kind, sp, ref, lam_d, c)
    return out


def integration_work(n, c):
    """The doubles of the work array of :func:`rates_in_work` for ``n`` states and the law's
    constants ``c``: the rates, then :func:`rates_work`."""
    return n + rates_work(int(c[CFG_N_H]))


def rates_in_work(t, x, k, T_s, a, kind, sp, ref, lam_d, c, w):
    """:func:`closed_loop_rates_into` into the first ``x.size`` doubles of ``w``, which it
    returns (a view), the rest of ``w`` its work (:func:`rates_work`): the right-hand side
    :func:`integrate` evaluates, allocating nothing. ``w``: ``x.size + rates_work(N_h)``
    doubles."""
    out = w[:x.size]
    closed_loop_rates_into(t, x, out, w[x.size:], k, T_s, a, kind, sp, ref, lam_d, c)
    return out


def closed_loop_samples(t_eval, Y, k, T_s, a, kind, sp, ref, lam_d, c):
    """The signals of ``MonolithicSystem.signal_names`` at the states ``Y[i]`` at
    ``t_eval[i]``: ``(rows, first failing row or -1)``.

    Columns: ``time, q (2), q' (2), lambda_m, lambda_true, tau (2), e, r,
    lambda_d - lambda_m, lambda_d, q1d, ||W||_F, ||V||_F, phi, x_tip, y_tip``.
    """
    rows = np.empty((t_eval.size, SIGNALS))
    f, q, dq = np.empty(N_FIELDS), np.empty(2), np.empty(2)
    J, L, lam, lo = np.empty((1, 2)), np.empty((2, 1)), np.empty(2), np.empty(LAW_OUTPUTS)
    w = np.empty(terms_work(int(c[CFG_N_H])))
    for i in range(t_eval.size):
        t = t_eval[i]
        if closed_loop_terms(t, Y[i], k, T_s, a, kind, sp, ref, lam_d, c, f, q, dq, J, L, lam, lo, w) != OK:
            return rows, i
        row = rows[i]
        row[0] = t
        row[1:3] = q
        row[3:5] = dq
        row[5:7] = lam
        row[7:12] = lo[:5]                       # tau, e, r, lambda_d - lambda_m
        row[12] = lam_d[0]
        row[13] = reference_at(t, ref, c[11] != 0.0)[0][0]
        row[14:16] = lo[5:7]                     # ||W||_F, ||V||_F
        row[16], row[17], row[18] = f[_PHI], f[_X], f[_Y]
    return rows, -1


compile_kernels(globals(), ["loop_force_into", "loop_work", "loop_force", "closed_loop_terms", "terms_work", "rates_work", "closed_loop_rates_into",
                            "closed_loop_rates", "integration_work", "rates_in_work", "closed_loop_samples"])
_integrate = dop853_of(rates_in_work, name="dop853_closed_loop_rates")


def native_reference(t, h, ptrs):
    """The whole compiled reference as one native entry point (``nnhfc build`` compiles it
    ahead of time into the host's kernel library, :mod:`experiments.native_reference`):
    :func:`integrate` of the closed loop from ``head[R_T0]`` to ``head[R_T1]``, then
    :func:`closed_loop_samples` of its samples, the same kernels as the JIT-compiled path.

    ``ptrs`` (:data:`REF_POINTERS`): the head (:data:`REF_HEAD` doubles: sizes and
    settings), ``y0``, ``t_eval``, ``atol``, the arguments ``k, a, sp, ref (3 x 1),
    lam_d, c`` of :func:`closed_loop_rates`, the samples of the state (``t_eval.size x
    y0.size``), the signals' rows (``t_eval.size x`` :data:`SIGNALS`), and the result
    (:data:`REF_RESULT` doubles, then the state reached).
    ``t`` and ``h`` are unused. Returns 0 (the status is in the result).
    """
    head = carray(ptrs[0], REF_HEAD)
    n, n_out = int(head[R_N]), int(head[R_NOUT])
    y0, t_eval, atol = carray(ptrs[1], n), carray(ptrs[2], n_out), carray(ptrs[3], n)
    k, a, sp = carray(ptrs[4], int(head[R_NK])), carray(ptrs[5], int(head[R_NA])), carray(ptrs[6], int(head[R_NSP]))
    ref = carray(ptrs[7], (3, 1))
    lam_d, c = carray(ptrs[8], int(head[R_NLAMD])), carray(ptrs[9], int(head[R_NC]))
    Ys, rows, result = carray(ptrs[10], (n_out, n)), carray(ptrs[11], (n_out, SIGNALS)), carray(ptrs[12], REF_RESULT + n)
    T_s, kind = head[R_TS], int(head[R_KIND])
    work = np.empty(integration_work(n, c))
    Y, nfev, status, t_end, y_end = _integrate(head[R_T0], head[R_T1], y0, t_eval, head[R_RTOL], atol,
                                               head[R_MAX_STEP], (k, T_s, a, kind, sp, ref, lam_d, c, work))
    result[0], result[1], result[2], result[3] = nfev, status, t_end, -1
    for j in range(n):
        result[REF_RESULT + j] = y_end[j]
    Ys[:, :] = Y
    if status == SUCCESS:
        data, bad = closed_loop_samples(t_eval, Y, k, T_s, a, kind, sp, ref, lam_d, c)
        result[3] = bad
        rows[:, :] = data
    return 0


native_reference = native(native_reference, cross=False, inline=False)


def integrate(t0, t1, y0, t_eval, rtol, atol, max_step, args):
    """The compiled DOP853 (:func:`plant_models.ode.dop853_of`) of the closed loop from
    ``t0`` to ``t1``, sampled at ``t_eval``: ``(Y, nfev, status, t, y)``, ``args`` those of
    :func:`closed_loop_rates`. It evaluates :func:`rates_in_work` in one work array, made
    here: no evaluation allocates."""
    work = np.empty(integration_work(y0.size, args[-1]))
    return _integrate(t0, t1, y0, t_eval, rtol, atol, max_step, tuple(args) + (work,))
