"""The controller law's array kernels (``docs/theory.md`` K0-K7, N1-N2).

Plain numpy functions of arrays and numbers, compiled by numba where it is
installed (:mod:`fmu_runtime.accel`). :class:`fmu_controller.law.NNHybridLaw`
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

from fmu_runtime.accel import carray, compile_kernels, native
from plant_models.integrators import accept_step, rk4_of, step_problem
from plant_models.surfaces import two_joint_J_L

from .network import hidden, nn_input

__all__ = ["CONSTANTS", "reference", "errors", "force_term", "torque0", "weight_rates", "reference_at",
           "law_rates", "advance_weights", "law_outputs"]

#: the order of the constants array ``c`` of :func:`law_rates` and :func:`law_outputs`
CONSTANTS = ("Lambda", "F", "G", "kappa", "Kv", "Kf", "KI", "Kz", "ZB", "N_h", "learning", "external")


def reference(t, offset, A, w):
    """``(q1d, q1d', q1d'')`` of ``q1d = offset + A sin(w t)`` at ``t`` (K0)."""
    p = offset.size
    q1d, dq1d, ddq1d = np.empty(p), np.empty(p), np.empty(p)
    for i in range(p):
        Aw = A[i] * w[i]
        st = math.sin(w[i] * t)
        q1d[i] = offset[i] + A[i] * st
        dq1d[i] = Aw * math.cos(w[i] * t)
        ddq1d[i] = -(Aw * w[i]) * st
    return q1d, dq1d, ddq1d


def errors(q1d, dq1d, q1, dq1, Lambda, L):
    """``(e, e', r, L r)`` with ``e = q1d - q1``, ``r = e' + Lambda e`` (K1)."""
    e = q1d - q1
    de = dq1d - dq1
    r = de + Lambda * e
    n, p = L.shape
    Lr = np.zeros(n)
    for i in range(n):
        for j in range(p):
            Lr[i] += L[i, j] * r[j]
    return e, de, r, Lr


def force_term(J, lam_d, z, Kf, KI):
    """``J^T ((1 + K_f) lambda_d + K_I z)``: the force terms of K3 without the measured force."""
    m, n = J.shape
    f = (1.0 + Kf) * lam_d + KI * z
    out = np.zeros(n)
    for j in range(n):
        for k in range(m):
            out[j] += J[k, j] * f[k]
    return out


def torque0(W, sigma_hat, Lr, J, lam_d, z, W_norm, V_norm, Kv, Kf, KI, Kz, ZB):
    """``tau0`` of ``tau = tau0 + K_f J^T lambda_m`` (K3, K4)::

        tau0 = W^T sigma_hat + (K_v + K_z (||Z||_F + Z_B)) L r - J^T ((1 + K_f) lambda_d + K_I z)
    """
    Zn = math.sqrt(W_norm * W_norm + V_norm * V_norm)
    gain = Kv + Kz * (Zn + ZB)
    nh, n = W.shape
    tau0 = gain * Lr
    for j in range(n):
        for i in range(nh):
            tau0[j] += W[i, j] * sigma_hat[i]
    return tau0 - force_term(J, lam_d, z, Kf, KI)


def weight_rates(W, V, x, z, s, sigma_hat, Lr, F, G, kappa, out):
    """``[vec W', vec V']`` of the tuning laws into ``out`` (K5, K6).

    ``W' = F sigma_hat (Lr)^T - F sigma_hat' V^T x (Lr)^T - kappa F ||Lr|| W``,
    ``V' = G x (sigma_hat'^T W L r)^T - kappa G ||Lr|| V``, where
    ``sigma_hat' V^T x = [ds * z; 0]`` and ``sigma_hat'^T W L r = ds * (W[:N_h] L r)``
    with ``ds = s (1 - s)``. Written as loops: compiled, they allocate nothing.
    """
    nh, n = W.shape
    nLr = 0.0
    for j in range(n):
        nLr += Lr[j] * Lr[j]
    ck = -kappa * math.sqrt(nLr)
    k = 0
    for i in range(nh):
        a = sigma_hat[i]
        if i < nh - 1:
            a -= s[i] * (1.0 - s[i]) * z[i]
        for j in range(n):
            out[k] = F * (ck * W[i, j] + a * Lr[j])
            k += 1
    rows, cols = V.shape
    for j in range(cols):
        acc = 0.0
        for l in range(n):
            acc += W[j, l] * Lr[l]
        b = G * s[j] * (1.0 - s[j]) * acc
        for i in range(rows):
            out[k + i * cols + j] = G * ck * V[i, j] + x[i] * b


def frobenius(a):
    """``sqrt(sum a_i^2)`` of a flat array (the Frobenius norm of the matrix it holds),
    summed in order: the same doubles compiled and as Python (a BLAS dot product sums
    in an order of its own, and needs BLAS in native code)."""
    s = 0.0
    for i in range(a.size):
        s += a[i] * a[i]
    return math.sqrt(s)


def reference_at(t, ref, external):
    """``(q1d, q1d', q1d'')`` at ``t``: :func:`reference` of ``ref = [offset, A, w]``,
    or the rows of ``ref`` when ``external`` (K0)."""
    if external:
        return ref[0], ref[1], ref[2]
    return reference(t, ref[0], ref[1], ref[2])


def _unpack(xc, n, p, N_h):
    sW = (N_h + 1) * n
    sWV = sW + (5 * p + 1) * N_h
    return xc[:sW].reshape((N_h + 1, n)), xc[sW:sWV].reshape((5 * p + 1, N_h)), sWV


def law_rates(t, xc, q1, dq1, L, lam_m, lam_d, ref, c):
    """``xc'`` at ``t`` with the measurements held (K0, K1, N1, N2, K5-K7).

    ``L`` is the ``n x p`` matrix at the measured ``q``; ``z' = lambda_d - lambda_m`` (K7).
    """
    out = np.empty(xc.size)
    N_h = int(c[9])
    W, V, sWV = _unpack(xc, L.shape[0], q1.size, N_h)
    out[sWV:] = lam_d - lam_m
    if c[10] == 0.0:                   # learning off: W and V frozen
        out[:sWV] = 0.0
        return out
    q1d, dq1d, ddq1d = reference_at(t, ref, c[11] != 0.0)
    e, de, r, Lr = errors(q1d, dq1d, q1, dq1, c[0], L)
    x = nn_input(e, de, q1d, dq1d, ddq1d)
    z, s, sh = hidden(V, x)
    weight_rates(W, V, x, z, s, sh, Lr, c[1], c[2], c[3], out)
    return out


def advance_weights(t, xc, h, max_substep, q1, dq1, L, lam_m, lam_d, ref, c):
    """``xc`` at ``t + h``: :func:`~plant_models.integrators.rk4` of :func:`law_rates`
    with the measurements held (one compiled call per communication step)."""
    return _rk4_law(t, xc, h, max_substep, (q1, dq1, L, lam_m, lam_d, ref, c))


def law_outputs(t, xc, q1, dq1, J, L, lam_m, lam_d, ref, c, out):
    """The controller FMU's outputs into ``out``: ``[tau (n), e (p), r (p),
    lambda_d - lambda_m (m), ||W||_F, ||V||_F]`` (K0-K4, N1, N2)."""
    n, p, m = L.shape[0], q1.size, lam_m.size
    N_h = int(c[9])
    W, V, sWV = _unpack(xc, n, p, N_h)
    q1d, dq1d, ddq1d = reference_at(t, ref, c[11] != 0.0)
    e, de, r, Lr = errors(q1d, dq1d, q1, dq1, c[0], L)
    _, _, sh = hidden(V, nn_input(e, de, q1d, dq1d, ddq1d))
    W_norm = frobenius(xc[:W.size])
    V_norm = frobenius(xc[W.size:sWV])
    tau = torque0(W, sh, Lr, J, lam_d, xc[sWV:], W_norm, V_norm, c[4], c[5], c[6], c[7], c[8])
    for j in range(n):                     # + K_f J^T lambda_m
        for k in range(m):
            tau[j] += c[5] * J[k, j] * lam_m[k]
    out[:n] = tau
    out[n:n + p] = e
    out[n + p:n + 2 * p] = r
    out[n + 2 * p:n + 2 * p + m] = lam_d - lam_m
    out[n + 2 * p + m] = W_norm
    out[n + 2 * p + m + 1] = V_norm


compile_kernels(globals(), ["reference", "errors", "force_term", "torque0", "weight_rates", "frobenius", "reference_at",
                            "law_rates", "law_outputs", "_unpack"])
_rk4_law = rk4_of(law_rates)
compile_kernels(globals(), ["advance_weights"])


# -- native entry points of the controller FMU (nnhfc's FMI binary calls them) --
#: ``cfg`` of the native kernels: the law's constants (``CONSTANTS``), then
#: ``nx, n, p, m, max_substep, a1, a2, surface kind`` and the surface's five floats
NATIVE_CONFIG = 25


def _native_arrays(ptrs):
    cfg = carray(ptrs[0], NATIVE_CONFIG)
    nx, n, p, m = int(cfg[12]), int(cfg[13]), int(cfg[14]), int(cfg[15])
    return (cfg, carray(ptrs[1], 1), carray(ptrs[2], nx), carray(ptrs[3], n), carray(ptrs[4], n),
            carray(ptrs[5], m), carray(ptrs[6], m), carray(ptrs[7], (3, p)), p)


def _measured_J_L(cfg, q):
    """``(regular, J, L)`` at the measured ``q`` (:func:`two_joint_J_L` with ``cfg``'s arm and surface)."""
    J = np.empty((1, 2))
    L = np.empty((2, 1))
    return two_joint_J_L(cfg[17:19], int(cfg[19]), cfg[20:25], q, J, L), J, L


def native_step(t, h, ptrs):
    """``fmi2DoStep`` of the controller FMU, two joints, built-in reference
    (``ptrs``: cfg, time, xc, q, q', lambda, lambda_d, ref): :func:`advance_weights`
    with ``J``, ``L`` at the measured ``q``; 1 for a singular ``J2`` or non-finite
    weights (the state is then left as it was)."""
    cfg, time, xc, q, dq, lam, lam_d, ref, p = _native_arrays(ptrs)
    if step_problem(t, h, time[0], cfg[16]):
        return 1
    regular, J, L = _measured_J_L(cfg, q)
    if not regular:
        return 1
    new = advance_weights(t, xc, h, cfg[16], q[:p], dq[:p], L, lam, lam_d, ref, cfg[:12])
    return accept_step(new, xc, time, t + h)


def native_outputs(t, h, ptrs):
    """The controller FMU's outputs (``ptrs`` as :func:`native_step`'s, then the
    output buffer): :func:`law_outputs` at the FMU's time; 1 for a singular ``J2``."""
    cfg, time, xc, q, dq, lam, lam_d, ref, p = _native_arrays(ptrs)
    out = carray(ptrs[8], q.size + 2 * p + lam.size + 2)
    regular, J, L = _measured_J_L(cfg, q)
    if not regular:
        return 1
    law_outputs(time[0], xc, q[:p], dq[:p], J, L, lam, lam_d, ref, cfg[:12], out)
    return 0


compile_kernels(globals(), ["_native_arrays", "_measured_J_L"])
native_step = native(native_step)
native_outputs = native(native_outputs)
