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
* the rates: :func:`~plant_models.contact.two_joint_rates` (R5-R7, C2), the
  plant FMU's, and :func:`~fmu_controller.kernels.law_rates` (K5-K7), the
  controller FMU's.

Every formula is one of those kernels'; this module only wires them, so the
reference and the FMUs integrate the same equations. :data:`integrate` is the
compiled DOP853 of :mod:`plant_models.ode` bound to :func:`closed_loop_rates`.

The arguments ``args`` of the kernels are, in this order: the plant's
constants ``k`` (:data:`~plant_models.contact.N_CONSTANTS`), the sensor's
``T_s`` (0: ideal), the law's link lengths, surface kind and surface floats,
its reference ``[offset, amplitude, omega]`` (``(3, 1)``), ``lambda_d`` and
its constants ``c`` (:data:`~fmu_controller.kernels.CONSTANTS`).
"""

from __future__ import annotations

import math

import numpy as np

from plant_models.accel import compile_kernels
from plant_models.contact import (
    N_FIELDS,
    OK,
    SINGULAR,
    TWO_JOINT_FIELDS,
    accel_and_lambda,
    rigid_two_joint,
    two_joint_rates,
)
from plant_models.ode import dop853_of
from plant_models.surfaces import two_joint_J_L

from .kernels import law_outputs, law_rates, reference_at

__all__ = ["loop_force", "closed_loop_terms", "closed_loop_rates", "closed_loop_samples", "integrate",
           "PLANT_STATES", "LAW_OUTPUTS", "SIGNALS"]

#: states of the plant in ``x``: ``q1, q1', lambda_m``
PLANT_STATES = 3
#: entries of :func:`~fmu_controller.kernels.law_outputs` for two joints, one
#: constraint: ``tau (2), e, r, lambda_d - lambda_m, ||W||_F, ||V||_F``
LAW_OUTPUTS = 7
#: columns of :func:`closed_loop_samples` (``MonolithicSystem.signal_names``)
SIGNALS = 19
_B0 = TWO_JOINT_FIELDS.index("B0")
_PHI, _X, _Y = TWO_JOINT_FIELDS.index("phi"), TWO_JOINT_FIELDS.index("x"), TWO_JOINT_FIELDS.index("y")


def loop_force(lam0, B, tau0, T):
    """``lambda`` of the affine tau <-> lambda loop (L1)::

        lambda = lambda0 + B (tau0 + T lambda)   <=>   (I - B T) lambda = lambda0 + B tau0

    ``lam0`` (m), ``B`` (m x n), ``tau0`` (n), ``T`` (n x m); in closed form
    for one constraint, else by LU.
    """
    m, n = B.shape
    A = np.empty((m, m))
    b = np.empty(m)
    for i in range(m):
        Bt = 0.0
        for j in range(n):
            Bt += B[i, j] * tau0[j]
        b[i] = lam0[i] + Bt
        for k in range(m):
            BT = 0.0
            for j in range(n):
                BT += B[i, j] * T[j, k]
            A[i, k] = (1.0 if i == k else 0.0) - BT
    if m == 1:
        out = np.empty(1)
        out[0] = b[0] / A[0, 0]
        return out
    return np.linalg.solve(A, b)


def closed_loop_terms(t, x, k, T_s, a, kind, sp, ref, lam_d, c, f, q, dq, J, L, lam, lo):
    """The closed loop at ``(t, x)`` into the given arrays; returns the status of
    :func:`~plant_models.contact.rigid_two_joint`, or ``SINGULAR`` for a singular
    ``J2`` at the law's measured ``q`` (the arrays are then incomplete).

    ``f``: the plant's :data:`~plant_models.contact.TWO_JOINT_FIELDS` (R5-R7);
    ``q``, ``q'``: the full joint state; ``J``, ``L``: the law's at ``q`` (R1,
    R3); ``lam = [lambda_m, lambda_true]``: the sensor state and R7's force, or
    both L1's solution with ideal sensing; ``lo``: the law's outputs with that
    ``lambda_m`` (:data:`LAW_OUTPUTS`, K0-K4).
    """
    status = rigid_two_joint(k, x[:1], x[1], 0.0, 0.0, f)
    if status != OK:
        return status
    q[0], q[1] = x[0], f[0]
    dq[0], dq[1] = x[1], f[1]
    if not two_joint_J_L(a, kind, sp, q, J, L):
        return SINGULAR
    xc = x[PLANT_STATES:]
    if T_s > 0.0:
        lam[0] = x[2]                                       # C2: the sensor's state
        law_outputs(t, xc, q[:1], dq[:1], J, L, lam[:1], lam_d, ref, c, lo)
        lam[1] = accel_and_lambda(f, lo[0], lo[1])[1]       # R7
        return OK
    # ideal sensing: tau0 is the torque at lambda_m = 0, lambda0 R7's lambda at tau = 0 (L1)
    law_outputs(t, xc, q[:1], dq[:1], J, L, np.zeros(1), lam_d, ref, c, lo)
    lam0 = np.empty(1)
    lam0[0] = accel_and_lambda(f, 0.0, 0.0)[1]
    lam[:] = loop_force(lam0, f[_B0:_B0 + 2].reshape((1, 2)), lo[:2], c[5] * J.T)[0]
    law_outputs(t, xc, q[:1], dq[:1], J, L, lam[:1], lam_d, ref, c, lo)
    return OK


def closed_loop_rates(t, x, k, T_s, a, kind, sp, ref, lam_d, c):
    """``x'`` of the closed loop (R5-R7, C2, K0-K7, L1); NaN where
    :func:`closed_loop_terms` fails (the integrator then shrinks its step until it
    gives up, and the Python path names the reason)."""
    f, q, dq = np.empty(N_FIELDS), np.empty(2), np.empty(2)
    J, L, lam, lo = np.empty((1, 2)), np.empty((2, 1)), np.empty(2), np.empty(LAW_OUTPUTS)
    out = np.empty(x.size)
    if closed_loop_terms(t, x, k, T_s, a, kind, sp, ref, lam_d, c, f, q, dq, J, L, lam, lo) != OK:
        out[:] = math.nan
        return out
    # the plant FMU's rates; an ideal sensor's state is unused and held: (lambda - lambda_m) / inf = 0
    out[:PLANT_STATES] = two_joint_rates(t, x[:PLANT_STATES], lo[:2], np.zeros(2), k,
                                         T_s if T_s > 0.0 else math.inf)
    out[PLANT_STATES:] = law_rates(t, x[PLANT_STATES:], q[:1], dq[:1], L, lam[:1], lam_d, ref, c)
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
    for i in range(t_eval.size):
        t = t_eval[i]
        if closed_loop_terms(t, Y[i], k, T_s, a, kind, sp, ref, lam_d, c, f, q, dq, J, L, lam, lo) != OK:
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


compile_kernels(globals(), ["loop_force", "closed_loop_terms", "closed_loop_rates", "closed_loop_samples"])
#: the compiled DOP853 (:func:`plant_models.ode.dop853_of`) of :func:`closed_loop_rates`
integrate = dop853_of(closed_loop_rates, name="dop853_closed_loop_rates")
