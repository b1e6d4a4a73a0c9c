"""The controller law's array kernels (``docs/theory.md`` K0-K7, N1-N2).

Plain numpy functions of arrays and numbers, compiled by numba where it is
installed (:mod:`plant_models.accel`). :class:`fmu_controller.law.NNHybridLaw`
evaluates the law with them (the monolithic reference and the FMU's
computed-torque mode go that way), and the controller FMU computes its
outputs with :func:`law_outputs` and integrates its weights over a
communication step with :func:`advance_weights`: one compiled call each, with
the same functions inside. One implementation of each formula.

The controller state is ``xc = [vec W, vec V, z]`` (row-major), ``W`` of
shape ``(N_h + 1, n)`` and ``V`` of shape ``(5p + 1, N_h)``. The constants
``c`` of the step kernels are, in this order (:data:`CONSTANTS`):
``Lambda, F, G, kappa, K_v, K_f, K_I, K_z, Z_B, N_h, learning, external``;
``ref`` is the ``(3, p)`` array ``[offset, amplitude, omega]`` of the
built-in reference, or ``[q1d, q1d', q1d'']`` of an external one.
"""

from __future__ import annotations

import math

import numpy as np

from plant_models.accel import carray, compile_kernels, matrix, native
from plant_models.arm import ARM_HEAD, arm_parts, friction_of, gravity_of, mass_and_coriolis
from plant_models.integrators import accept_step, rk4_of, rk4_work, step_problem
from plant_models.surfaces import (
    chain_J,
    chain_J_dot,
    extended_jacobian,
    extended_jacobian_dot,
    regular_J2,
    two_joint_J_L,
)

from .network import hidden_into, nn_input_into

__all__ = ["CONSTANTS", "reference_into", "reference", "errors_into", "errors", "force_term_into", "force_term",
           "torque0_into", "torque0", "weight_rates", "reference_at_into", "reference_at", "law_work",
           "law_rates_into", "law_rates", "advance_weights_into", "advance_weights", "law_outputs_into",
           "law_outputs", "exact_work", "exact_model_term", "measured_work", "measured_J_L",
           "computed_torque_outputs", "controller_work", "controller_advance_into", "controller_advance",
           "controller_outputs_into", "controller_outputs"]

#: the order of the constants array ``c`` of :func:`law_rates` and :func:`law_outputs`
CONSTANTS = ("Lambda", "F", "G", "kappa", "Kv", "Kf", "KI", "Kz", "ZB", "N_h", "learning", "external")


def reference_into(t, offset, A, w, q1d, dq1d, ddq1d):
    """``(q1d, q1d', q1d'')`` of ``q1d = offset + A sin(w t)`` at ``t`` into the arrays (K0)."""
    for i in range(offset.size):
        # sin and cos of one argument before any store: compiled for glibc, one sincos call
        # (the same doubles as sin and cos there; a store to q1d could alias w, and reading
        # w[i] again after it kept the two calls apart)
        Aw = A[i] * w[i]
        wt = w[i] * t
        st, ct = math.sin(wt), math.cos(wt)
        q1d[i] = offset[i] + A[i] * st
        dq1d[i] = Aw * ct
        ddq1d[i] = -(Aw * w[i]) * st


def reference(t, offset, A, w):
    """:func:`reference_into` as new arrays (K0)."""
    p = offset.size
    q1d, dq1d, ddq1d = np.empty(p), np.empty(p), np.empty(p)
    reference_into(t, offset, A, w, q1d, dq1d, ddq1d)
    return q1d, dq1d, ddq1d


def errors_into(q1d, dq1d, q1, dq1, Lambda, L, e, de, r, Lr):
    """``e = q1d - q1``, ``e' = q1d' - q1'``, ``r = e' + Lambda e`` and ``L r`` into the
    arrays (K1)."""
    n, p = L.shape
    for i in range(p):
        e[i] = q1d[i] - q1[i]
        de[i] = dq1d[i] - dq1[i]
        r[i] = de[i] + Lambda * e[i]
    for i in range(n):
        acc = 0.0
        for j in range(p):
            acc += L[i, j] * r[j]
        Lr[i] = acc


def errors(q1d, dq1d, q1, dq1, Lambda, L):
    """:func:`errors_into` as new arrays: ``(e, e', r, L r)`` (K1)."""
    n, p = L.shape
    e, de, r, Lr = np.empty(p), np.empty(p), np.empty(p), np.empty(n)
    errors_into(q1d, dq1d, q1, dq1, Lambda, L, e, de, r, Lr)
    return e, de, r, Lr


def force_term_into(J, lam_d, z, Kf, KI, out):
    """``J^T ((1 + K_f) lambda_d + K_I z)`` into ``out``: the force terms of K3 without the
    measured force."""
    m, n = J.shape
    for j in range(n):
        acc = 0.0
        for k in range(m):
            acc += J[k, j] * ((1.0 + Kf) * lam_d[k] + KI * z[k])
        out[j] = acc


def force_term(J, lam_d, z, Kf, KI):
    """:func:`force_term_into` as a new array (K3)."""
    out = np.empty(J.shape[1])
    force_term_into(J, lam_d, z, Kf, KI, out)
    return out


def torque0_into(W, sigma_hat, Lr, J, lam_d, z, W_norm, V_norm, Kv, Kf, KI, Kz, ZB, tau0):
    """``tau0`` of ``tau = tau0 + K_f J^T lambda_m`` into ``tau0`` (K3, K4)::

        tau0 = W^T sigma_hat + (K_v + K_z (||Z||_F + Z_B)) L r - J^T ((1 + K_f) lambda_d + K_I z)
    """
    Zn = math.sqrt(W_norm * W_norm + V_norm * V_norm)
    gain = Kv + Kz * (Zn + ZB)
    nh, n = W.shape
    force_term_into(J, lam_d, z, Kf, KI, tau0)
    for j in range(n):
        acc = gain * Lr[j]
        for i in range(nh):
            acc += W[i, j] * sigma_hat[i]
        tau0[j] = acc - tau0[j]


def torque0(W, sigma_hat, Lr, J, lam_d, z, W_norm, V_norm, Kv, Kf, KI, Kz, ZB):
    """:func:`torque0_into` as a new array (K3, K4)."""
    tau0 = np.empty(W.shape[1])
    torque0_into(W, sigma_hat, Lr, J, lam_d, z, W_norm, V_norm, Kv, Kf, KI, Kz, ZB, tau0)
    return tau0


def weight_rates(W, V, x, z, s, sigma_hat, Lr, F, G, kappa, out):
    """``[vec W', vec V']`` of the tuning laws into ``out`` (K5, K6).

    ``W' = F sigma_hat (Lr)^T - F sigma_hat' V^T x (Lr)^T - kappa F ||Lr|| W``,
    ``V' = G x (sigma_hat'^T W L r)^T - kappa G ||Lr|| V``, where
    ``sigma_hat' V^T x = [ds * z; 0]`` and ``sigma_hat'^T W L r = ds * (W[:N_h] L r)``
    with ``ds = s (1 - s)``. Written as loops over ``W'`` and ``V'`` as matrices, row by
    row (``W'`` column by column: its rows are ``n`` long): compiled, they allocate nothing and
    index nothing that could be negative.
    ``b = G ds (W[:N_h] L r)`` waits in ``V'``'s first row, which is written last.
    """
    nh, n = W.shape
    rows, cols = V.shape
    nLr = 0.0
    for j in range(n):
        nLr += Lr[j] * Lr[j]
    ck = -kappa * math.sqrt(nLr)
    dW = matrix(out, nh, n)
    dV = matrix(out[nh * n:], rows, cols)
    for j in range(n):                 # column by column: a row has only n entries
        for i in range(nh - 1):
            a = sigma_hat[i] - s[i] * (1.0 - s[i]) * z[i]
            dW[i, j] = F * (ck * W[i, j] + a * Lr[j])
        dW[nh - 1, j] = F * (ck * W[nh - 1, j] + sigma_hat[nh - 1] * Lr[j])
    b = dV[0]
    for j in range(cols):
        acc = 0.0
        for l in range(n):
            acc += W[j, l] * Lr[l]
        b[j] = G * s[j] * (1.0 - s[j]) * acc
    for i in range(1, rows):
        for j in range(cols):
            dV[i, j] = G * ck * V[i, j] + x[i] * b[j]
    for j in range(cols):
        dV[0, j] = G * ck * V[0, j] + x[0] * b[j]


def frobenius(a):
    """``sqrt(sum a_i^2)`` of a flat array (the Frobenius norm of the matrix it holds),
    summed in order: the same doubles compiled and as Python (a BLAS dot product sums
    in an order of its own, and needs BLAS in native code)."""
    s = 0.0
    for i in range(a.size):
        s += a[i] * a[i]
    return math.sqrt(s)


def reference_at_into(t, ref, external, q1d, dq1d, ddq1d):
    """``(q1d, q1d', q1d'')`` at ``t`` (K0): :func:`reference_into` of ``ref = [offset, A, w]``
    into the given arrays, which are returned, or the rows of ``ref`` when ``external``."""
    if external:
        return ref[0], ref[1], ref[2]
    reference_into(t, ref[0], ref[1], ref[2], q1d, dq1d, ddq1d)
    return q1d, dq1d, ddq1d


def reference_at(t, ref, external):
    """:func:`reference_at_into` into new arrays (K0)."""
    p = ref.shape[1]
    return reference_at_into(t, ref, external, np.empty(p), np.empty(p), np.empty(p))


def state_offsets(n, p, N_h):
    """Where ``V`` and ``z`` start in the controller state ``xc = [vec W, vec V, z]``:
    ``((N_h + 1) n, (N_h + 1) n + (5p + 1) N_h)``."""
    sW = (N_h + 1) * n
    return sW, sW + (5 * p + 1) * N_h


def state_size(n, p, m, N_h):
    """The doubles of the controller state ``xc = [vec W, vec V, z]``:
    ``(N_h + 1) n + (5p + 1) N_h + m``."""
    return state_offsets(n, p, N_h)[1] + m


def hidden_units(nx, n, p, m):
    """``N_h`` of a controller state of ``nx`` doubles (:func:`state_size` solved for it).
    The step kernels take it from the state's size rather than from the constants ``c``: a
    size the compiled code can know, where the sizes are constants (:func:`native_step`)."""
    return (nx - n - m) // (n + 5 * p + 1)


def _unpack(xc, n, p, N_h):
    sW, sWV = state_offsets(n, p, N_h)
    return matrix(xc, N_h + 1, n), matrix(xc[sW:sWV], 5 * p + 1, N_h), sWV


def law_work(n, p, N_h):
    """The doubles of the work array of :func:`law_rates_into` and :func:`law_outputs_into`:
    the reference (3p), ``e, e', r`` (3p), ``L r`` (n), the NN input (5p + 1), ``z`` and
    ``sigma_hat`` (2 N_h + 1) and the torque (n)."""
    return 11 * p + 2 * n + 2 * N_h + 2


def _law_scratch(w, n, p, N_h):
    """The arrays of :func:`law_work` in ``w``: ``q1d, q1d', q1d'', e, e', r, L r, x, z,
    sigma_hat, tau``."""
    o = 6 * p
    x0 = o + n
    z0 = x0 + 5 * p + 1
    s0 = z0 + N_h
    t0 = s0 + N_h + 1
    return (w[:p], w[p:2 * p], w[2 * p:3 * p], w[3 * p:4 * p], w[4 * p:5 * p], w[5 * p:o], w[o:x0],
            w[x0:z0], w[z0:s0], w[s0:t0], w[t0:t0 + n])


def law_rates_into(t, xc, out, w, q1, dq1, L, lam_m, lam_d, ref, c):
    """``xc'`` at ``t`` with the measurements held into ``out`` (K0, K1, N1, N2, K5-K7);
    ``w``: :func:`law_work` doubles.

    ``L`` is the ``n x p`` matrix at the measured ``q``; ``z' = lambda_d - lambda_m`` (K7).
    """
    n, p = L.shape[0], q1.size
    N_h = hidden_units(xc.size, n, p, lam_d.size)
    W, V, sWV = _unpack(xc, n, p, N_h)
    for i in range(lam_d.size):
        out[sWV + i] = lam_d[i] - lam_m[i]
    if c[10] == 0.0:                   # learning off: W and V frozen
        for i in range(sWV):
            out[i] = 0.0
        return
    rq, rdq, rddq, e, de, r, Lr, x, z, sh, _ = _law_scratch(w, n, p, N_h)
    q1d, dq1d, ddq1d = reference_at_into(t, ref, c[11] != 0.0, rq, rdq, rddq)
    errors_into(q1d, dq1d, q1, dq1, c[0], L, e, de, r, Lr)
    nn_input_into(e, de, q1d, dq1d, ddq1d, x)
    hidden_into(V, x, z, sh)
    weight_rates(W, V, x, z, sh[:N_h], sh, Lr, c[1], c[2], c[3], out)


def law_rates(t, xc, q1, dq1, L, lam_m, lam_d, ref, c):
    """:func:`law_rates_into` as a new array."""
    out = np.empty(xc.size)
    law_rates_into(t, xc, out, np.empty(law_work(L.shape[0], q1.size, int(c[9]))), q1, dq1, L, lam_m,
                   lam_d, ref, c)
    return out


def advance_weights_into(t, xc, h, max_substep, out, w, q1, dq1, L, lam_m, lam_d, ref, c):
    """``xc`` at ``t + h`` into ``out``: :func:`~plant_models.integrators.rk4` of
    :func:`law_rates_into` with the measurements held; ``w``: ``rk4_work(xc.size,
    law_work(n, p, N_h))`` doubles."""
    _rk4_law(t, xc, h, max_substep, out, w, (q1, dq1, L, lam_m, lam_d, ref, c))


def advance_weights(t, xc, h, max_substep, q1, dq1, L, lam_m, lam_d, ref, c):
    """:func:`advance_weights_into` as a new array (one compiled call per communication step)."""
    out = np.empty(xc.size)
    w = np.empty(rk4_work(xc.size, law_work(L.shape[0], q1.size, int(c[9]))))
    advance_weights_into(t, xc, h, max_substep, out, w, q1, dq1, L, lam_m, lam_d, ref, c)
    return out


def _pack_outputs(tau, e, r, J, lam_m, lam_d, Kf, W_norm, V_norm, out):
    """``tau + K_f J^T lambda_m`` and the other outputs into ``out`` (K3): ``[tau (n), e (p),
    r (p), lambda_d - lambda_m (m), ||W||_F, ||V||_F]``."""
    m, n = J.shape
    p = e.size
    for j in range(n):                     # + K_f J^T lambda_m
        for k in range(m):
            tau[j] += Kf * J[k, j] * lam_m[k]
        out[j] = tau[j]
    for i in range(p):
        out[n + i] = e[i]
        out[n + p + i] = r[i]
    for k in range(m):
        out[n + 2 * p + k] = lam_d[k] - lam_m[k]
    out[n + 2 * p + m] = W_norm
    out[n + 2 * p + m + 1] = V_norm


def law_outputs_into(t, xc, q1, dq1, J, L, lam_m, lam_d, ref, c, out, w):
    """The controller FMU's outputs into ``out``: ``[tau (n), e (p), r (p),
    lambda_d - lambda_m (m), ||W||_F, ||V||_F]`` (K0-K4, N1, N2); ``w``: :func:`law_work`
    doubles."""
    n, p = L.shape[0], q1.size
    N_h = hidden_units(xc.size, n, p, lam_d.size)
    W, V, sWV = _unpack(xc, n, p, N_h)
    rq, rdq, rddq, e, de, r, Lr, x, z, sh, tau = _law_scratch(w, n, p, N_h)
    q1d, dq1d, ddq1d = reference_at_into(t, ref, c[11] != 0.0, rq, rdq, rddq)
    errors_into(q1d, dq1d, q1, dq1, c[0], L, e, de, r, Lr)
    nn_input_into(e, de, q1d, dq1d, ddq1d, x)
    hidden_into(V, x, z, sh)
    W_norm = frobenius(xc[:W.size])
    V_norm = frobenius(xc[W.size:sWV])
    torque0_into(W, sh, Lr, J, lam_d, xc[sWV:], W_norm, V_norm, c[4], c[5], c[6], c[7], c[8], tau)
    _pack_outputs(tau, e, r, J, lam_m, lam_d, c[5], W_norm, V_norm, out)


def law_outputs(t, xc, q1, dq1, J, L, lam_m, lam_d, ref, c, out):
    """:func:`law_outputs_into` with a work array of its own."""
    law_outputs_into(t, xc, q1, dq1, J, L, lam_m, lam_d, ref, c, out,
                     np.empty(law_work(L.shape[0], q1.size, int(c[9]))))


def measured_work(n):
    """The doubles of :func:`measured_J_L`'s work array: the link angles and vectors (3n),
    ``J_tip`` (2n) and ``J`` (n)."""
    return 6 * n


def measured_J_L(arm, srf, q, J, L, w):
    """``J`` (1 x n) and ``L`` (n x p) at the measured ``q`` into the arrays (R1, R3): the
    closed forms of :func:`~plant_models.surfaces.two_joint_J_L` for two joints, the
    n-joint kernels otherwise; False where ``J2`` is singular (``L`` then unusable).
    ``arm``: :func:`~plant_models.arm.arm_constants`, ``srf``: ``[kind, sp (5), branch]``;
    ``w``: :func:`measured_work` doubles."""
    n, _, _, _, a, _, _ = arm_parts(arm)
    kind = int(srf[0])
    if n == 2:
        return two_joint_J_L(a, kind, srf[1:6], q, J, L)
    th, cc, ss, Jrow = w[:n], w[n:2 * n], w[2 * n:3 * n], w[3 * n:4 * n]
    Jt = matrix(w[4 * n:], 2, n)
    chain_J(a, kind, srf[1:6], q, th, cc, ss, Jt, Jrow)
    reach = 0.0
    for k in range(n):
        reach += a[k]
        J[0, k] = Jrow[k]
    if not regular_J2(Jrow[n - 1], reach):
        return False
    extended_jacobian(Jrow, L)
    return True


def exact_work(n, p):
    """The doubles of :func:`exact_model_term`'s work array: the link angles and vectors,
    ``J``, ``J'``, ``J_tip``, ``J_tip'``, the absolute rates (twice), ``F``, ``G``, ``L u``
    (14n), ``L``, ``L'`` (2np), ``M``, ``V_m`` (2n^2) and ``u``, ``v`` (2p)."""
    return 14 * n + 2 * n * p + 2 * n * n + 2 * p


def exact_model_term(arm, srf, q, dq, e, de, dq1d, ddq1d, Lambda, out, w):
    """``f(x) = M L (q1d'' + Lambda e') + V1 (q1d' + Lambda e) + F(q') + G(q)`` into ``out`` (K2),
    ``V1 = M L' + V_m L``, with ``L``, ``L'`` at the measured ``(q, q')`` (R3, R4) and the
    controller's own copy of the arm; False where ``J2`` is singular. ``w``:
    :func:`exact_work` doubles."""
    n, Fv, Fc, ie, a, mga, cm = arm_parts(arm)
    p = e.size
    kind, sp = int(srf[0]), srf[1:6]
    th, cc, ss, J, Jd = w[:n], w[n:2 * n], w[2 * n:3 * n], w[3 * n:4 * n], w[4 * n:5 * n]
    Jt, Jtd = matrix(w[5 * n:], 2, n), matrix(w[7 * n:], 2, n)
    dth, F, G, Lu = w[9 * n:10 * n], w[10 * n:11 * n], w[11 * n:12 * n], w[12 * n:13 * n]
    o = 14 * n
    L, Ld = matrix(w[o:], n, p), matrix(w[o + n * p:], n, p)
    o += 2 * n * p
    M, Vm = matrix(w[o:], n, n), matrix(w[o + n * n:], n, n)
    o += 2 * n * n
    u, v = w[o:o + p], w[o + p:o + 2 * p]
    x, y, _ = chain_J(a, kind, sp, q, th, cc, ss, Jt, J)
    reach = 0.0
    for k in range(n):
        reach += a[k]
    if not regular_J2(J[n - 1], reach):
        return False
    extended_jacobian(J, L)
    chain_J_dot(kind, sp, x, y, cc, ss, Jt, dq, Jtd, w[13 * n:14 * n], Jd)
    extended_jacobian_dot(J, Jd, L, Ld)
    acc = 0.0
    for k in range(n):
        acc += dq[k]
        dth[k] = acc
    mass_and_coriolis(cm, th, dth, M, Vm)
    friction_of(Fv, Fc, ie, dq, F)
    gravity_of(mga, th, G)
    for k in range(p):
        u[k] = ddq1d[k] + Lambda * de[k]
        v[k] = dq1d[k] + Lambda * e[k]
    for i in range(n):
        acc = 0.0
        for k in range(p):
            acc += L[i, k] * u[k]
        Lu[i] = acc
    for i in range(n):
        mlu = 0.0
        for l in range(n):
            mlu += M[i, l] * Lu[l]
        v1w = 0.0
        for k in range(p):
            vk = 0.0
            for l in range(n):
                vk += M[i, l] * Ld[l, k] + Vm[i, l] * L[l, k]
            v1w += vk * v[k]
        out[i] = mlu + v1w + F[i] + G[i]
    return True


def computed_torque_outputs(t, xc, q, dq, J, L, lam_m, lam_d, ref, c, arm, srf, out, w):
    """The controller FMU's outputs in mode ``computed_torque`` into ``out`` (as
    :func:`law_outputs_into`'): the NN output replaced by :func:`exact_model_term` (K2),
    ``tau0 = f + K_v L r - J^T ((1 + K_f) lambda_d + K_I z)`` (K3); False where ``J2`` is
    singular. ``w``: :func:`law_work` + ``n`` + :func:`exact_work` doubles."""
    n, p = L.shape[0], L.shape[1]
    N_h = hidden_units(xc.size, n, p, lam_d.size)
    W, V, sWV = _unpack(xc, n, p, N_h)
    rq, rdq, rddq, e, de, r, Lr, _, _, _, tau = _law_scratch(w, n, p, N_h)
    o = law_work(n, p, N_h)
    f = w[o:o + n]
    q1d, dq1d, ddq1d = reference_at_into(t, ref, c[11] != 0.0, rq, rdq, rddq)
    errors_into(q1d, dq1d, q[:p], dq[:p], c[0], L, e, de, r, Lr)
    if not exact_model_term(arm, srf, q, dq, e, de, dq1d, ddq1d, c[0], f, w[o + n:]):
        return False
    W_norm = frobenius(xc[:W.size])
    V_norm = frobenius(xc[W.size:sWV])
    force_term_into(J, lam_d, xc[sWV:], c[5], c[6], tau)
    for j in range(n):
        tau[j] = (f[j] + c[4] * Lr[j]) - tau[j]
    _pack_outputs(tau, e, r, J, lam_m, lam_d, c[5], W_norm, V_norm, out)
    return True


compile_kernels(globals(), ["reference_into", "reference", "errors_into", "errors", "force_term_into", "force_term",
                            "torque0_into", "torque0", "weight_rates", "frobenius", "reference_at_into",
                            "reference_at", "state_offsets", "state_size", "hidden_units", "_unpack", "law_work",
                            "_law_scratch", "law_rates_into", "law_rates",
                            "_pack_outputs", "law_outputs_into", "law_outputs", "measured_work", "measured_J_L",
                            "exact_work", "exact_model_term", "computed_torque_outputs"])
_rk4_law = rk4_of(law_rates_into, name="rk4_law_rates")
compile_kernels(globals(), ["advance_weights_into", "advance_weights"])


# -- native entry points of the controller FMU (nnhfc's FMI binary calls them) --
#: the head of ``cfg`` of the native kernels: the law's constants (``CONSTANTS``), then
#: ``nx, n, p, m, max_substep, computed torque (0 or 1)``; the surface's seven floats
#: (``[kind, sp (5), branch]``) and the controller's arm (``arm_constants``) follow
NATIVE_HEAD = 18
#: the slots of ``cfg`` by name (``CFG_MAX_SUBSTEP`` is read by the C layer too: nnhfc_layout.h)
CFG_N_H, CFG_LEARNING, CFG_EXTERNAL = CONSTANTS.index("N_h"), CONSTANTS.index("learning"), CONSTANTS.index("external")
CFG_NX, CFG_N, CFG_P, CFG_M, CFG_MAX_SUBSTEP, CFG_COMPUTED_TORQUE = range(len(CONSTANTS), NATIVE_HEAD)
#: the arrays of ``ptrs`` of :func:`native_step` and :func:`native_outputs`, by slot (the C layer
#: fills them by these names: nnhfc/native_model.py writes them into nnhfc_layout.h)
PTRS = ("CFG", "TIME", "STATE", "Q", "DQ", "LAMBDA", "LAMBDA_D", "REF", "OUTPUTS", "Q1_REF", "DQ1_REF",
        "DDQ1_REF", "WORK")
(P_CFG, P_TIME, P_STATE, P_Q, P_DQ, P_LAMBDA, P_LAMBDA_D, P_REF, P_OUTPUTS, P_Q1_REF, P_DQ1_REF, P_DDQ1_REF,
 P_WORK) = range(len(PTRS))


def native_config(c, nx, n, p, m, max_substep, computed_torque, srf, arm):
    """The ``cfg`` array of :func:`native_step` and :func:`native_outputs`."""
    return np.concatenate([c, [nx, n, p, m, max_substep, float(computed_torque)], srf, arm])


def config_size(n):
    """The doubles of :func:`native_config`'s ``cfg`` for ``n`` joints."""
    return NATIVE_HEAD + 7 + ARM_HEAD + 2 * n + n * n


def config_parts(cfg):
    """``cfg``'s surface (7) and arm, as views."""
    return cfg[NATIVE_HEAD:NATIVE_HEAD + 7], cfg[NATIVE_HEAD + 7:]


def controller_work(nx, n, p, N_h):
    """The doubles of the work array of the controller's step and outputs (the FMU's C
    layer allocates it once): ``J`` and ``L`` at the measured ``q`` with
    :func:`measured_work`, then the step's new state and its RK4 (:func:`advance_weights_into`)
    or the outputs' (:func:`computed_torque_outputs`, which needs the most)."""
    step = nx + rk4_work(nx, law_work(n, p, N_h))
    outputs = law_work(n, p, N_h) + n + exact_work(n, p)
    return n + n * p + measured_work(n) + max(step, outputs)


def _native_arrays(ptrs, n, m, N_h):
    """The arrays of ``ptrs`` (by :data:`PTRS`) for ``n`` joints, ``m`` constraints and
    ``N_h`` hidden units (every size of the step computed from these three)."""
    p = n - m
    nx = state_size(n, p, m, N_h)
    cfg = carray(ptrs[P_CFG], config_size(n))
    ref = carray(ptrs[P_REF], (3, p))
    if cfg[CFG_EXTERNAL] != 0.0:        # the external reference: its inputs into ref's rows
        r0, r1, r2 = carray(ptrs[P_Q1_REF], p), carray(ptrs[P_DQ1_REF], p), carray(ptrs[P_DDQ1_REF], p)
        for i in range(p):
            ref[0, i], ref[1, i], ref[2, i] = r0[i], r1[i], r2[i]
    work = carray(ptrs[P_WORK], controller_work(nx, n, p, N_h))
    return (cfg, carray(ptrs[P_TIME], 1), carray(ptrs[P_STATE], nx), carray(ptrs[P_Q], n), carray(ptrs[P_DQ], n),
            carray(ptrs[P_LAMBDA], m), carray(ptrs[P_LAMBDA_D], m), ref, p, work)


#: the sizes ``(n, m, N_h)`` that the native entry points are also compiled for as constants:
#: the SSP's two arms (two and three joints on one surface) with the default ten hidden
#: units (tests/test_native_sizes.py holds them to the parameters' defaults)
CONSTANT_SIZES = ((2, 1, 10), (3, 1, 10))


def _sizes(ptrs):
    """``(n, m, N_h)`` of the controller, from ``cfg``'s head."""
    head = carray(ptrs[P_CFG], NATIVE_HEAD)
    return int(head[CFG_N]), int(head[CFG_M]), int(head[CFG_N_H])


def _J_L(cfg, q, p, w):
    """``(regular, J, L, rest of w)`` at the measured ``q`` (:func:`measured_J_L` with
    ``cfg``'s arm and surface), ``J`` and ``L`` in ``w``."""
    n = q.size
    J = matrix(w, 1, n)
    L = matrix(w[n:], n, p)
    o = n + n * p
    srf, arm = config_parts(cfg)
    regular = measured_J_L(arm, srf, q, J, L, w[o:o + measured_work(n)])
    return regular, J, L, w[o + measured_work(n):]


def controller_advance_into(cfg, t, xc, h, q, dq, lam, lam_d, ref, out, w):
    """The controller's state at ``t + h`` into ``out`` (:func:`advance_weights_into` with
    ``J``, ``L`` at the measured ``q``); False where ``J2`` is singular there. ``cfg``:
    :func:`native_config`; ``w``: :func:`controller_work` doubles."""
    p = int(cfg[CFG_P])
    regular, J, L, rest = _J_L(cfg, q, p, w)
    if not regular:
        return False
    advance_weights_into(t, xc, h, cfg[CFG_MAX_SUBSTEP], out, rest, q[:p], dq[:p], L, lam, lam_d, ref, cfg[:12])
    return True


def controller_advance(cfg, t, xc, h, q, dq, lam, lam_d, ref):
    """:func:`controller_advance_into` as a new array, or None where ``J2`` is singular."""
    out = np.empty(xc.size)
    w = np.empty(controller_work(xc.size, q.size, int(cfg[CFG_P]), int(cfg[CFG_N_H])))
    if not controller_advance_into(cfg, t, xc, h, q, dq, lam, lam_d, ref, out, w):
        return None
    return out


def controller_outputs_into(cfg, t, xc, q, dq, lam, lam_d, ref, out, w):
    """The controller FMU's outputs into ``out`` at ``t``: :func:`law_outputs_into`, or
    :func:`computed_torque_outputs` in mode ``computed_torque``; False where ``J2`` is
    singular at the measured ``q``. ``cfg``: :func:`native_config`; ``w``:
    :func:`controller_work` doubles."""
    p = int(cfg[CFG_P])
    regular, J, L, rest = _J_L(cfg, q, p, w)
    if not regular:
        return False
    if cfg[CFG_COMPUTED_TORQUE] != 0.0:
        srf, arm = config_parts(cfg)
        return computed_torque_outputs(t, xc, q, dq, J, L, lam, lam_d, ref, cfg[:12], arm, srf, out, rest)
    law_outputs_into(t, xc, q[:p], dq[:p], J, L, lam, lam_d, ref, cfg[:12], out, rest)
    return True


def controller_outputs(cfg, t, xc, q, dq, lam, lam_d, ref, out):
    """:func:`controller_outputs_into` with a work array of its own."""
    w = np.empty(controller_work(xc.size, q.size, int(cfg[CFG_P]), int(cfg[CFG_N_H])))
    return controller_outputs_into(cfg, t, xc, q, dq, lam, lam_d, ref, out, w)


def _step_sized(t, h, ptrs, n, m, N_h):
    """:func:`native_step` for ``n`` joints, ``m`` constraints and ``N_h`` hidden units."""
    cfg, time, xc, q, dq, lam, lam_d, ref, p, work = _native_arrays(ptrs, n, m, N_h)
    if step_problem(t, h, time[0], cfg[CFG_MAX_SUBSTEP]):
        return 1
    nx = xc.size
    new = work[work.size - nx:]
    if not controller_advance_into(cfg, t, xc, h, q, dq, lam, lam_d, ref, new, work[:work.size - nx]):
        return 1
    return accept_step(new, xc, time, t + h)


def _outputs_sized(t, h, ptrs, n, m, N_h):
    """:func:`native_outputs` for ``n`` joints, ``m`` constraints and ``N_h`` hidden units."""
    cfg, time, xc, q, dq, lam, lam_d, ref, p, work = _native_arrays(ptrs, n, m, N_h)
    out = carray(ptrs[P_OUTPUTS], n + 2 * p + m + 2)
    return 0 if controller_outputs_into(cfg, time[0], xc, q, dq, lam, lam_d, ref, out, work) else 1


def native_step(t, h, ptrs):
    """``fmi2DoStep`` of the controller FMU (``ptrs`` by :data:`PTRS`: cfg, time, xc, q, q',
    lambda, lambda_d, ref, outputs, the external reference's q1_ref, dq1_ref, ddq1_ref, then
    the work array of :func:`controller_work`): :func:`controller_advance_into`; 1 for a
    singular ``J2`` or non-finite weights (the state is then left as it was).

    The same function is compiled into the entry point for each of :data:`CONSTANT_SIZES`
    as constants, and for any sizes: with every loop's length known, LLVM unrolls the loops
    and drops their bounds and overlap checks, and does the same operations on the same
    doubles in the same order."""
    n, m, N_h = _sizes(ptrs)
    a, b = CONSTANT_SIZES
    if n == a[0] and m == a[1] and N_h == a[2]:
        return _step_sized(t, h, ptrs, a[0], a[1], a[2])
    if n == b[0] and m == b[1] and N_h == b[2]:
        return _step_sized(t, h, ptrs, b[0], b[1], b[2])
    return _step_sized(t, h, ptrs, n, m, N_h)


def native_outputs(t, h, ptrs):
    """The controller FMU's outputs (``ptrs`` as :func:`native_step`'s):
    :func:`controller_outputs_into` at the FMU's time; 1 for a singular ``J2``. Compiled for
    each of :data:`CONSTANT_SIZES` and for any sizes, as :func:`native_step`."""
    n, m, N_h = _sizes(ptrs)
    a, b = CONSTANT_SIZES
    if n == a[0] and m == a[1] and N_h == a[2]:
        return _outputs_sized(t, h, ptrs, a[0], a[1], a[2])
    if n == b[0] and m == b[1] and N_h == b[2]:
        return _outputs_sized(t, h, ptrs, b[0], b[1], b[2])
    return _outputs_sized(t, h, ptrs, n, m, N_h)


compile_kernels(globals(), ["config_size", "config_parts", "controller_work", "_native_arrays", "_sizes", "_J_L", "controller_advance_into",
                            "controller_advance", "controller_outputs_into", "controller_outputs", "_step_sized",
                            "_outputs_sized"])
native_step = native(native_step)
native_outputs = native(native_outputs)
