"""Contact models: rigid reduced-order, compliant wall, force sensor.

Rigid contact (``docs/theory.md`` R5-R7)
    The arm is integrated in the free coordinates ``q1`` only, so the
    constraint holds to round-off. With ``L`` the extended Jacobian and
    ``V1 = M L' + V_m L``::

        (L^T M L) q1'' = L^T (tau - h),      h = V1 q1' + F + G + tau_d
        lambda = (J J^T)^-1 J [M L q1'' + h - tau] = B (tau - h)

    with ``B = (J J^T)^-1 J (M L (L^T M L)^-1 L^T - I)``: ``lambda`` is affine
    in ``tau``. Note ``B J^T = -I`` (since ``L^T J^T = 0``): a force command
    ``-J^T f`` shows up one-for-one in the contact force.

Compliant contact (C1)
    Full ``n``-coordinate model with ``lambda = max(0, k_e delta + d_e delta')``
    while ``delta = -phi > 0`` (penetration), else 0: it can lose contact.

Force sensor (C2)
    ``T_s lambda_m' = lambda_true - lambda_m``; ``T_s = 0`` is an ideal sensor.
"""

from __future__ import annotations

import math

import numpy as np

from .accel import carray, compile_kernels, matrix, native
from .arm import ARM_HEAD, PlanarArm, arm_joints, arm_parts, friction_of, gravity_of, mass_and_coriolis
from .integrators import accept_step, all_finite, rk4_of, rk4_work, step_problem
from .linalg import solve, solve_into
from .surfaces import (
    CIRCLE,
    WALL,
    ConstrainedKinematics,
    SingularContactError,
    chain_J,
    chain_J_dot,
    closed_form_q2,
    extended_jacobian,
    extended_jacobian_dot,
    regular_J2,
    surface_grad_dot,
    surface_phi,
    two_joint_position,
)

__all__ = ["RigidTerms", "RigidTerms2", "CompliantTerms", "RigidContact", "CompliantContact", "ForceSensor",
           "TWO_JOINT_FIELDS", "two_joint_constants", "rigid_two_joint", "accel_and_lambda", "sensor_rate", "rates_of_fields", "two_joint_rates",
           "advance_two_joint", "two_joint_outputs", "surface_constants", "rigid_terms_at", "rigid_rates",
           "advance_rigid", "rigid_outputs", "contact_force", "compliant_terms", "compliant_rates",
           "advance_compliant", "compliant_outputs"]


def _tip_and_phi(tip):
    """``(x_tip, y_tip, phi)`` as floats from the constraint terms' ``(x, phi)``."""
    x, phi = tip
    return float(x[0]), float(x[1]), float(phi[0])


class RigidTerms:
    """Everything the rigid reduced model needs at one state.

    Attributes
    ----------
    q, dq : ndarray (n,)
        Full joint position and velocity (``q2 = Omega(q1)``, ``q' = L q1'``).
    J, J_dot, L, L_dot, M, V_m : ndarray
    h : ndarray (n,)
        ``V1 q1' + F + G + tau_d``.
    B : ndarray (m, n)
        ``d lambda / d tau``.
    """

    __slots__ = ("q", "dq", "J", "J_dot", "L", "L_dot", "M", "V_m", "h", "B", "_X", "_tip")

    def tip_and_phi(self):
        """``(x_tip, y_tip, phi)`` as floats."""
        return _tip_and_phi(self._tip)

    def ddq1(self, tau):
        """Tangential acceleration ``q1'' = (L^T M L)^-1 L^T (tau - h)`` (R6)."""
        return self._X @ (tau - self.h)

    def lambda_true(self, tau):
        """Contact force ``lambda = B (tau - h)`` (R7): affine in ``tau``."""
        return self.B @ (tau - self.h)

    def lambda_affine(self):
        """``(lambda0, B)`` with ``lambda = lambda0 + B tau``."""
        return -self.B @ self.h, self.B


#: Fields of the two-joint rigid terms (:func:`rigid_two_joint`), in this order.
TWO_JOINT_FIELDS = ("q2", "dq2", "x", "y", "phi", "J1", "J2", "Jd1", "Jd2", "L2", "Ld2",
                    "M00", "M01", "M11", "V00", "V01", "V10", "h0", "h1", "X0", "X1", "B0", "B1")
N_FIELDS = len(TWO_JOINT_FIELDS)
#: constants of :func:`rigid_two_joint` (``RigidContact.k``), in this order:
#: ``a1^2 (m1 + m2), a1 a2 m2, a2^2 m2, (m1 + m2) g, m2 g, F_v, F_c, 1 / eps, a1, a2,
#: surface kind, its five floats, branch``
N_CONSTANTS = 17
#: the slots of those constants by name: the mass matrix's ``a1^2 (m1 + m2)``, ``a1 a2 m2``,
#: ``a2^2 m2``, gravity's ``(m1 + m2) g``, ``m2 g``, friction's ``F_v``, ``F_c``, ``1 / eps``,
#: the links ``a1, a2``, the surface's kind, its five floats (``K_SP`` to ``K_SP + 4``), the branch
(K_H11, K_H12, K_H22, K_G1, K_G2, K_FV, K_FC, K_INV_EPS, K_A1, K_A2, K_KIND, K_SP) = range(12)
K_BRANCH = K_SP + 5
#: status of :func:`rigid_two_joint`
OK, OUT_OF_REACH, SINGULAR = 0, 1, 2


def two_joint_constants(a, m, g, Fv, Fc, eps, srf, k):
    """The constants of :func:`rigid_two_joint` into ``k`` (:data:`N_CONSTANTS`) from the
    arm (two links ``a``, tip masses ``m``, gravity, friction) and the surface ``srf``
    (``[kind, sp (5), branch]``) (A4-A7)."""
    a1, a2, m1, m2 = a[0], a[1], m[0], m[1]
    k[K_H11], k[K_H12], k[K_H22] = a1 * a1 * (m1 + m2), a1 * a2 * m2, a2 * a2 * m2
    k[K_G1], k[K_G2], k[K_FV], k[K_FC], k[K_INV_EPS] = (m1 + m2) * g, m2 * g, Fv, Fc, 1.0 / eps
    k[K_A1], k[K_A2] = a1, a2
    for i in range(7):
        k[K_KIND + i] = srf[i]


def rigid_two_joint(k, q1, w1, td0, td1, f):
    """R5-R7 for ``n = 2, m = 1`` in floats, into ``f`` (:data:`TWO_JOINT_FIELDS`), at
    ``q1 = [theta_1]`` (an array of one) and ``q1' = w1``.

    ``q2 = Omega(q1)`` in closed form, ``J``, ``L = [1, L2]``, ``J'``, ``L'``,
    ``M``, ``V_m``, ``h``, ``X = (L^T M L)^-1 L^T`` and
    ``B = (J J^T)^-1 J (M L X - I)``; ``k`` holds the arm's and the surface's
    constants (:data:`N_CONSTANTS`). Returns :data:`OK`, :data:`OUT_OF_REACH`
    or :data:`SINGULAR` (``J2`` below :data:`~plant_models.surfaces.J2_SINGULAR`
    times the reach), leaving ``f`` incomplete in the last two cases.
    """
    a1, a2, kind, sp, branch = k[K_A1], k[K_A2], int(k[K_KIND]), k[K_SP:K_SP + 5], k[K_BRANCH]
    th1 = q1[0]
    q2, c = closed_form_q2(k[K_A1:K_A2 + 1], kind, sp, branch, q1)
    if math.isnan(q2):
        return OUT_OF_REACH
    th2 = th1 + q2
    c1, s1, c2, s2, x, y, gx, gy, J1, J2, L2 = two_joint_position(a1, a2, kind, sp, th1, q2)   # R1, R3
    if not regular_J2(J2, a1 + a2):
        return SINGULAR
    w2 = L2 * w1                                    # q' = L q1'
    dth2 = w1 + w2
    xd, yd = -y * w1 - s2 * w2, x * w1 + c2 * w2
    gdx, gdy = surface_grad_dot(kind, sp, x, y, xd, yd)
    # J' = (grad phi)'^T J_tip + grad phi^T J_tip', J_tip' = -[[c1 w1 + c2 dth2, c2 dth2], [s1 w1 + s2 dth2, s2 dth2]]
    Jd1 = -gdx * y + gdy * x - gx * (c1 * w1 + c2 * dth2) - gy * (s1 * w1 + s2 * dth2)
    Jd2 = -gdx * s2 + gdy * c2 - gx * c2 * dth2 - gy * s2 * dth2
    Ld2 = -(Jd1 + Jd2 * L2) / J2                    # L' = [0; Ld2] (R4)
    # M = S^T H S, V_m = S^T C S for two links (A4, A5)
    d = th1 - th2
    H01 = k[K_H12] * math.cos(d)
    C = k[K_H12] * math.sin(d)
    c11 = k[K_H22]
    M00, M01, M11 = k[K_H11] + 2.0 * H01 + c11, H01 + c11, c11
    C01, C10 = C * dth2, -C * w1
    V00, V01, V10 = C01 + C10, C01, C10
    # h = V1 q1' + F + G + tau_d, V1 = M L' + V_m L, G_k = sum_{l>=k} mu_l g c_l (R5, A6, A7)
    Fv, Fc, ie = k[K_FV], k[K_FC], k[K_INV_EPS]
    h0 = (M01 * Ld2 + V00 + V01 * L2) * w1 + Fv * w1 + Fc * math.tanh(w1 * ie) \
        + k[K_G1] * c1 + k[K_G2] * c2 + td0
    h1 = (M11 * Ld2 + V10) * w1 + Fv * w2 + Fc * math.tanh(w2 * ie) + k[K_G2] * c2 + td1
    # X = (L^T M L)^-1 L^T, B = (J J^T)^-1 J (M L X - I) (R6, R7)
    ML0, ML1 = M00 + M01 * L2, M01 + M11 * L2
    den = ML0 + L2 * ML1
    JML = (J1 * ML0 + J2 * ML1) / den
    JJ = J1 * J1 + J2 * J2
    f[0], f[1], f[2], f[3], f[4] = q2, w2, x, y, surface_phi(kind, sp, x, y)
    f[5], f[6], f[7], f[8], f[9], f[10] = J1, J2, Jd1, Jd2, L2, Ld2
    f[11], f[12], f[13], f[14], f[15], f[16] = M00, M01, M11, V00, V01, V10
    f[17], f[18], f[19], f[20] = h0, h1, 1.0 / den, L2 / den
    f[21], f[22] = (JML - J1) / JJ, (JML * L2 - J2) / JJ
    return OK


def accel_and_lambda(f, tau0, tau1):
    """``(q1'', lambda)`` as floats: ``X (tau - h)`` and ``B (tau - h)`` (R6, R7)."""
    u0, u1 = tau0 - f[17], tau1 - f[18]
    return f[19] * u0 + f[20] * u1, f[21] * u0 + f[22] * u1


def sensor_rate(lam_m, lam_true, T_s):
    """``lambda_m' = (lambda_true - lambda_m) / T_s`` (C2), for arrays or floats."""
    return (lam_true - lam_m) / T_s


def two_joint_rates_into(t, x, out, w, tau, tau_d, k, T_s):
    """Plant state derivative ``[q1', q1'', lambda_m']`` into ``out`` for two joints on one
    surface with a sensor (R5-R7, C2); NaN where :func:`rigid_two_joint` fails. ``w``:
    :data:`N_FIELDS` doubles."""
    f = w[:N_FIELDS]
    if rigid_two_joint(k, x[:1], x[1], tau_d[0], tau_d[1], f) != OK:
        for i in range(3):
            out[i] = math.nan
        return
    rates_of_fields(f, x, tau, T_s, out)


def rates_of_fields(f, x, tau, T_s, out):
    """``[q1', q1'', lambda_m']`` into ``out`` from the fields ``f`` of
    :func:`rigid_two_joint` at ``x``'s ``(q1, q1')`` (R6, R7, C2): what
    :func:`two_joint_rates_into` does once they are computed, for a caller that has them
    (the reference's closed loop)."""
    acc, lam = accel_and_lambda(f, tau[0], tau[1])
    out[0] = x[1]
    out[1] = acc
    out[2] = sensor_rate(x[2], lam, T_s)


def two_joint_rates(t, x, tau, tau_d, k, T_s):
    """:func:`two_joint_rates_into` as a new array."""
    out = np.empty(3)
    two_joint_rates_into(t, x, out, np.empty(N_FIELDS), tau, tau_d, k, T_s)
    return out


def advance_two_joint_into(t, x, h, max_substep, out, w, tau, tau_d, k, T_s):
    """The plant state at ``t + h`` into ``out`` by :func:`~plant_models.integrators.rk4` of
    :func:`two_joint_rates_into` with ``tau`` and ``tau_d`` held; ``w``: ``rk4_work(3,
    N_FIELDS)`` doubles."""
    _rk4_two_joint(t, x, h, max_substep, out, w, (tau, tau_d, k, T_s))


def advance_two_joint(t, x, h, max_substep, tau, tau_d, k, T_s):
    """:func:`advance_two_joint_into` as a new array (one compiled call per step)."""
    out = np.empty(x.size)
    advance_two_joint_into(t, x, h, max_substep, out, np.empty(rk4_work(x.size, N_FIELDS)), tau, tau_d, k, T_s)
    return out


def two_joint_outputs(x, tau, tau_d, k, out, w):
    """The plant FMU's outputs into ``out``: ``[q (2), q' (2), lambda_m, lambda_true, phi,
    x_tip, y_tip]`` (R1-R7); returns the status of :func:`rigid_two_joint`. ``w``:
    :data:`N_FIELDS` doubles."""
    f = w[:N_FIELDS]
    status = rigid_two_joint(k, x[:1], x[1], tau_d[0], tau_d[1], f)
    if status != OK:
        return status
    two_joint_outputs_of(f, x, tau, out)
    return OK


def two_joint_outputs_of(f, x, tau, out):
    """:func:`two_joint_outputs` from the fields ``f`` of :func:`rigid_two_joint` at ``x``:
    only ``lambda_true`` depends on ``tau`` (R7)."""
    out[0], out[1], out[2], out[3] = x[0], f[0], x[1], f[1]
    out[4] = x[2]
    out[5] = accel_and_lambda(f, tau[0], tau[1])[1]
    out[6], out[7], out[8] = f[4], f[2], f[3]


# -- n joints on one surface: the rigid reduced model and the compliant wall as kernels --
# (R5-R7, C1, C2; ``arm`` is :func:`~plant_models.arm.arm_constants`' array, ``srf``
# :func:`surface_constants`'). The classes below and the FMU call them.

def surface_constants(kind, sp, branch):
    """The surface as the n-joint kernels take it: ``[kind, sp (5), branch]``; raises
    ``ValueError`` for a kind that is neither ``WALL`` nor ``CIRCLE``."""
    if kind not in (WALL, CIRCLE):
        raise ValueError(f"surface kind {kind!r}: must be WALL (0) or CIRCLE (1)")
    return np.concatenate([[float(kind)], np.asarray(sp, dtype=float), [float(branch)]])


def rigid_terms_work(n):
    """The doubles of :func:`rigid_terms_at`'s work array: the link angles and vectors, the
    absolute rates (twice), ``F``, ``G`` (7n), ``J_tip``, ``J_tip'`` (4n), ``M L``,
    ``L^T`` (2np), ``L^T M L`` and its elimination's copy (2p^2)."""
    p = n - 1
    return 11 * n + 2 * n * p + 2 * p * p


def rigid_terms_at(arm, srf, q, dq1, tau_d, dq, J, Jd, L, Ld, M, Vm, h, X, B, w):
    """R5-R7 at ``q = [q1; q2]`` (``q2`` on the surface) and ``q1'``, into the arrays:
    ``q' = L q1'``, ``J``, ``J'`` (n), ``L``, ``L'`` (n x p), ``M``, ``V_m``, ``h`` (n),
    ``X = (L^T M L)^-1 L^T`` (p x n) and ``B = (J J^T)^-1 J (M L X - I)`` (n). Returns
    ``(status, x_tip, y_tip, phi)``, status :data:`OK` or :data:`SINGULAR` (``J2`` below
    :data:`~plant_models.surfaces.J2_SINGULAR` times the reach, or a singular ``L^T M L``).
    ``w``: :func:`rigid_terms_work` doubles."""
    n, Fv, Fc, ie, a, mga, cm = arm_parts(arm)
    p = n - 1
    kind, sp = int(srf[0]), srf[1:6]
    th, c, s, dth, F, G = w[:n], w[n:2 * n], w[2 * n:3 * n], w[3 * n:4 * n], w[4 * n:5 * n], w[5 * n:6 * n]
    Jt, Jtd = matrix(w[7 * n:], 2, n), matrix(w[9 * n:], 2, n)
    o = 11 * n
    ML, LT = matrix(w[o:], n, p), matrix(w[o + n * p:], p, n)
    o += 2 * n * p
    A, U = matrix(w[o:], p, p), matrix(w[o + p * p:], p, p)
    x, y, phi = chain_J(a, kind, sp, q, th, c, s, Jt, J)                 # R1
    reach = 0.0
    for k in range(n):
        reach += a[k]
    if not regular_J2(J[p], reach):
        return SINGULAR, x, y, phi
    extended_jacobian(J, L)                                              # R3
    for i in range(n):
        acc = 0.0
        for k in range(p):
            acc += L[i, k] * dq1[k]
        dq[i] = acc
    chain_J_dot(kind, sp, x, y, c, s, Jt, dq, Jtd, w[6 * n:7 * n], Jd)
    extended_jacobian_dot(J, Jd, L, Ld)                                  # R4
    acc = 0.0
    for k in range(n):
        acc += dq[k]
        dth[k] = acc
    mass_and_coriolis(cm, th, dth, M, Vm)                                # A4, A5
    friction_of(Fv, Fc, ie, dq, F)                                       # A6
    gravity_of(mga, th, G)                                               # A7
    for i in range(n):                                                   # h = V1 q1' + F + G + tau_d,
        v1 = 0.0                                                         # V1 = M L' + V_m L (R5)
        for k in range(p):
            mlk = 0.0
            v = 0.0
            for l in range(n):
                mlk += M[i, l] * L[l, k]
                v += M[i, l] * Ld[l, k] + Vm[i, l] * L[l, k]
            ML[i, k] = mlk
            v1 += v * dq1[k]
        h[i] = v1 + F[i] + G[i] + tau_d[i]
    for i in range(p):
        for k in range(p):
            acc = 0.0
            for l in range(n):
                acc += L[l, i] * ML[l, k]
            A[i, k] = acc
        for l in range(n):
            LT[i, l] = L[l, i]
    if not solve_into(A, LT, X, U):                                      # R6
        return SINGULAR, x, y, phi
    JJ = 0.0
    for k in range(n):
        JJ += J[k] * J[k]
    for j in range(n):                                                   # R7
        acc = 0.0
        for k in range(n):
            mlx = 0.0
            for i in range(p):
                mlx += ML[k, i] * X[i, j]
            acc += J[k] * (mlx - (1.0 if k == j else 0.0))
        B[j] = acc / JJ
    return OK, x, y, phi


def rigid_state_work(n):
    """The doubles of :func:`_rigid_at_state`'s work array: ``q, q', B, h`` (4n), the tip
    (3), ``X`` (pn), ``J, J'`` (2n), ``L, L'`` (2np), ``M, V_m`` (2n^2), then
    :func:`rigid_terms_work`."""
    p = n - 1
    return 6 * n + 3 + 3 * n * p + 2 * n * n + rigid_terms_work(n)


def _rigid_views(w, n):
    """``q, q', B, h`` (n each) and the tip's ``(x, y, phi)``: the head of
    :func:`_rigid_at_state`'s work array."""
    return w[:n], w[n:2 * n], w[2 * n:3 * n], w[3 * n:4 * n], w[4 * n:4 * n + 3]


def _rigid_at_state(arm, srf, x, tau_d, w):
    """:func:`rigid_terms_at` at the rigid state ``x = [q1, q1', lambda_m]`` with
    ``q2 = Omega(q1)`` in closed form (R2): ``(status, q, q', X, B, h, tip)``, views of
    ``w`` (:func:`rigid_state_work` doubles)."""
    n = arm_joints(arm)
    p = n - 1
    q1, dq1 = x[:p], x[p:2 * p]
    q, dq, B, h, tip = _rigid_views(w, n)
    o = 4 * n + 3
    X = matrix(w[o:], p, n)
    o += p * n
    J, Jd = w[o:o + n], w[o + n:o + 2 * n]
    o += 2 * n
    L, Ld = matrix(w[o:], n, p), matrix(w[o + n * p:], n, p)
    o += 2 * n * p
    M, Vm = matrix(w[o:], n, n), matrix(w[o + n * n:], n, n)
    o += 2 * n * n
    a = arm_parts(arm)[4]
    q2, _c = closed_form_q2(a, int(srf[0]), srf[1:6], srf[6], q1)
    for i in range(3):
        tip[i] = math.nan
    if math.isnan(q2):
        return OUT_OF_REACH, q, dq, X, B, h, tip
    for k in range(p):
        q[k] = q1[k]
    q[p] = q2
    status, tip[0], tip[1], tip[2] = rigid_terms_at(arm, srf, q, dq1, tau_d, dq, J, Jd, L, Ld, M, Vm, h, X, B,
                                                    w[o:o + rigid_terms_work(n)])
    return status, q, dq, X, B, h, tip


def rigid_rates_into(t, x, out, w, tau, tau_d, arm, srf, T_s):
    """Rigid plant state derivative ``[q1', q1'', lambda_m']`` into ``out`` for n joints on
    one surface with a sensor (R5-R7, C2): ``q1'' = X (tau - h)``, ``lambda = B (tau - h)``;
    NaN where the state is out of reach or singular. ``w``: :func:`rigid_state_work` doubles."""
    n = arm_joints(arm)
    p = n - 1
    status, q, dq, X, B, h, tip = _rigid_at_state(arm, srf, x, tau_d, w)
    if status != OK:
        for i in range(2 * p + 1):
            out[i] = math.nan
        return
    lam = 0.0
    for j in range(n):
        lam += B[j] * (tau[j] - h[j])
    for i in range(p):
        out[i] = x[p + i]
        acc = 0.0
        for j in range(n):
            acc += X[i, j] * (tau[j] - h[j])
        out[p + i] = acc
    out[2 * p] = sensor_rate(x[2 * p], lam, T_s)


def rigid_rates(t, x, tau, tau_d, arm, srf, T_s):
    """:func:`rigid_rates_into` as a new array."""
    out = np.empty(x.size)
    rigid_rates_into(t, x, out, np.empty(rigid_state_work(int(arm[0]))), tau, tau_d, arm, srf, T_s)
    return out


def rigid_outputs(x, tau, tau_d, arm, srf, out, w):
    """The plant FMU's outputs in rigid contact into ``out``: ``[q (n), q' (n), lambda_m,
    lambda_true, phi, x_tip, y_tip]`` (R1-R7); returns the status of :func:`rigid_terms_at`.
    ``w``: :func:`rigid_state_work` doubles."""
    status, q, dq, X, B, h, tip = _rigid_at_state(arm, srf, x, tau_d, w)
    if status != OK:
        return status
    rigid_outputs_of(arm, x, tau, w, out)
    return OK


def rigid_outputs_of(arm, x, tau, w, out):
    """:func:`rigid_outputs` from the terms :func:`_rigid_at_state` left in ``w`` at ``x``:
    only ``lambda_true = B (tau - h)`` depends on ``tau`` (R7)."""
    n = arm_joints(arm)
    p = n - 1
    q, dq, B, h, tip = _rigid_views(w, n)
    lam = 0.0
    for j in range(n):
        lam += B[j] * (tau[j] - h[j])
        out[j] = q[j]
        out[n + j] = dq[j]
    out[2 * n] = x[2 * p]
    out[2 * n + 1] = lam
    out[2 * n + 2], out[2 * n + 3], out[2 * n + 4] = tip[2], tip[0], tip[1]


def contact_force(k_env, d_env, phi, phi_dot):
    """``lambda = max(0, k_e delta + d_e delta')`` while ``delta = -phi > 0``, else 0 (C1)."""
    delta = -phi
    lam = k_env * delta - d_env * phi_dot if delta > 0.0 else 0.0
    return max(lam, 0.0)


def compliant_terms_work(n):
    """The doubles of :func:`compliant_terms`' work array: the link angles and vectors,
    the absolute rates, ``F``, ``G`` (6n), ``J_tip`` (2n) and ``V_m`` (n^2)."""
    return 8 * n + n * n


def compliant_terms(arm, srf, k_env, d_env, q, dq, tau_d, J, M, rhs0, w):
    """The compliant model at ``(q, q')`` (P1, C1), into ``J`` (n), ``M`` (n x n) and
    ``rhs0 = J^T lambda - V_m q' - F - G - tau_d`` (n): ``M q'' = tau + rhs0``.
    Returns ``(lambda, x_tip, y_tip, phi)``. ``w``: :func:`compliant_terms_work` doubles."""
    n, Fv, Fc, ie, a, mga, cm = arm_parts(arm)
    kind, sp = int(srf[0]), srf[1:6]
    th, c, s, dth, F, G = w[:n], w[n:2 * n], w[2 * n:3 * n], w[3 * n:4 * n], w[4 * n:5 * n], w[5 * n:6 * n]
    Jt = matrix(w[6 * n:], 2, n)
    Vm = matrix(w[8 * n:], n, n)
    x, y, phi = chain_J(a, kind, sp, q, th, c, s, Jt, J)
    phi_dot = 0.0
    for k in range(n):
        phi_dot += J[k] * dq[k]
    lam = contact_force(k_env, d_env, phi, phi_dot)
    acc = 0.0
    for k in range(n):
        acc += dq[k]
        dth[k] = acc
    mass_and_coriolis(cm, th, dth, M, Vm)
    friction_of(Fv, Fc, ie, dq, F)
    gravity_of(mga, th, G)
    for i in range(n):
        v = 0.0
        for l in range(n):
            v += Vm[i, l] * dq[l]
        rhs0[i] = J[i] * lam - v - F[i] - G[i] - tau_d[i]
    return lam, x, y, phi


def compliant_work(n):
    """The doubles of :func:`compliant_rates_into`'s and :func:`compliant_outputs`' work
    array: ``J``, ``rhs0``, the right-hand side and ``q''`` (4n), ``M`` and the
    elimination's copy (2n^2), then :func:`compliant_terms_work`."""
    return 4 * n + 2 * n * n + compliant_terms_work(n)


def _compliant_scratch(w, n):
    """``(J, M, rhs0, b, ddq, U, rest)`` of :func:`compliant_work` in ``w``."""
    o = 4 * n + 2 * n * n
    return (w[:n], matrix(w[4 * n:], n, n), w[n:2 * n], matrix(w[2 * n:], n, 1),
            matrix(w[3 * n:], n, 1), matrix(w[4 * n + n * n:], n, n), w[o:o + compliant_terms_work(n)])


def compliant_rates_into(t, x, out, w, tau, tau_d, arm, srf, env):
    """Compliant plant state derivative ``[q', q'', lambda_m']`` into ``out`` (P1, C1, C2),
    ``env = [k_env, d_env, T_s]``: ``q'' = M^-1 (tau + rhs0)``; NaN for a singular ``M``.
    ``w``: :func:`compliant_work` doubles."""
    n = arm_joints(arm)
    J, M, rhs0, b, ddq, U, rest = _compliant_scratch(w, n)
    lam, _, _, _ = compliant_terms(arm, srf, env[0], env[1], x[:n], x[n:2 * n], tau_d, J, M, rhs0, rest)
    for i in range(n):
        b[i, 0] = tau[i] + rhs0[i]
    if not solve_into(M, b, ddq, U):
        for i in range(2 * n + 1):
            out[i] = math.nan
        return
    for i in range(n):
        out[i] = x[n + i]
        out[n + i] = ddq[i, 0]
    out[2 * n] = sensor_rate(x[2 * n], lam, env[2])


def compliant_rates(t, x, tau, tau_d, arm, srf, env):
    """:func:`compliant_rates_into` as a new array."""
    out = np.empty(x.size)
    compliant_rates_into(t, x, out, np.empty(compliant_work(int(arm[0]))), tau, tau_d, arm, srf, env)
    return out


def compliant_outputs(x, tau, tau_d, arm, srf, env, out, w):
    """The plant FMU's outputs on a compliant surface into ``out`` (as :func:`rigid_outputs`'s:
    ``lambda_true`` is the spring-damper force, which does not depend on ``tau``); ``w``:
    :func:`compliant_work` doubles."""
    n = arm_joints(arm)
    J, M, rhs0, _, _, _, rest = _compliant_scratch(w, n)
    lam, xt, yt, phi = compliant_terms(arm, srf, env[0], env[1], x[:n], x[n:2 * n], tau_d, J, M, rhs0, rest)
    for j in range(2 * n + 1):
        out[j] = x[j]
    out[2 * n + 1] = lam
    out[2 * n + 2], out[2 * n + 3], out[2 * n + 4] = phi, xt, yt
    return OK


def advance_rigid_into(t, x, h, max_substep, out, w, tau, tau_d, arm, srf, T_s):
    """The rigid plant state at ``t + h`` into ``out``: :func:`~plant_models.integrators.rk4`
    of :func:`rigid_rates_into` with ``tau`` and ``tau_d`` held; ``w``: ``rk4_work(x.size,
    rigid_state_work(n))`` doubles."""
    _rk4_rigid(t, x, h, max_substep, out, w, (tau, tau_d, arm, srf, T_s))


def advance_rigid(t, x, h, max_substep, tau, tau_d, arm, srf, T_s):
    """:func:`advance_rigid_into` as a new array."""
    out = np.empty(x.size)
    w = np.empty(rk4_work(x.size, rigid_state_work(int(arm[0]))))
    advance_rigid_into(t, x, h, max_substep, out, w, tau, tau_d, arm, srf, T_s)
    return out


def advance_compliant_into(t, x, h, max_substep, out, w, tau, tau_d, arm, srf, env):
    """The compliant plant state at ``t + h`` into ``out``: :func:`~plant_models.integrators.rk4`
    of :func:`compliant_rates_into` with ``tau`` and ``tau_d`` held; ``w``: ``rk4_work(x.size,
    compliant_work(n))`` doubles."""
    _rk4_compliant(t, x, h, max_substep, out, w, (tau, tau_d, arm, srf, env))


def advance_compliant(t, x, h, max_substep, tau, tau_d, arm, srf, env):
    """:func:`advance_compliant_into` as a new array."""
    out = np.empty(x.size)
    w = np.empty(rk4_work(x.size, compliant_work(int(arm[0]))))
    advance_compliant_into(t, x, h, max_substep, out, w, tau, tau_d, arm, srf, env)
    return out


class RigidTerms2:
    """:class:`RigidTerms` of the two-joint arm on one surface, held as floats.

    Same interface; the arrays (``J``, ``L``, ``M``, ...) are built only when
    read. Made by :meth:`RigidContact.terms` for ``n = 2, m = 1``; ``_f``
    holds :data:`TWO_JOINT_FIELDS`.
    """

    __slots__ = ("q", "dq", "_f")

    def accel_and_lambda(self, tau):
        """``(q1'', lambda)`` as floats: ``X (tau - h)`` and ``B (tau - h)`` (R6, R7)."""
        return accel_and_lambda(self._f, float(tau[0]), float(tau[1]))

    def ddq1(self, tau):
        """``q1'' = X (tau - h)``, ``X = (L^T M L)^-1 L^T`` (R6)."""
        return np.array([self.accel_and_lambda(tau)[0]])

    def lambda_true(self, tau):
        """``lambda = B (tau - h)`` (R7)."""
        return np.array([self.accel_and_lambda(tau)[1]])

    def lambda_affine(self):
        return -self.B @ self.h, self.B

    def tip_and_phi(self):
        """``(x_tip, y_tip, phi)`` as floats."""
        f = self._f
        return float(f[2]), float(f[3]), float(f[4])

    # the rarely read arrays
    J = property(lambda self: self._arr(((5, 6),)))
    J_dot = property(lambda self: self._arr(((7, 8),)))
    L = property(lambda self: np.array([[1.0], [self._f[9]]]))
    L_dot = property(lambda self: np.array([[0.0], [self._f[10]]]))
    M = property(lambda self: self._arr(((11, 12), (12, 13))))
    V_m = property(lambda self: np.array([[self._f[14], self._f[15]], [self._f[16], 0.0]]))
    h = property(lambda self: self._f[17:19].copy())
    B = property(lambda self: self._arr(((21, 22),)))

    def _arr(self, index):
        return self._f[np.array(index)]


class CompliantTerms:
    """The compliant model at one state: ``lambda`` does not depend on ``tau``."""

    __slots__ = ("q", "dq", "J", "M", "lam", "rhs0", "phi", "_tip")

    def tip_and_phi(self):
        """``(x_tip, y_tip, phi)`` as floats."""
        return _tip_and_phi(self._tip)

    def ddq(self, tau):
        """``q'' = M^-1 (tau + J^T lambda - V_m q' - F - G - tau_d)`` (P1)."""
        return solve(self.M, tau + self.rhs0)

    def lambda_true(self, tau=None):
        return self.lam


class RigidContact:
    """Rigid reduced-order model of the arm on the surface (R5-R7)."""

    def __init__(self, arm: PlanarArm, kin: ConstrainedKinematics):
        self.arm = arm
        self.kin = kin
        self._I = np.eye(arm.n)
        self.two_joint = arm.n == 2 and kin.m == 1
        #: the surface as the n-joint kernels take it (:func:`surface_constants`)
        self.srf = surface_constants(kin.surface.kind, kin.surface.sp, kin.branch)
        if self.two_joint:
            #: the constants of :func:`rigid_two_joint` (:data:`N_CONSTANTS`)
            self.k = np.empty(N_CONSTANTS)
            two_joint_constants(arm.a, arm.m, arm.g, arm.Fv, arm.Fc, arm.eps, self.srf, self.k)

    def terms(self, q1, dq1, tau_d=0.0, q2_guess=None):
        """Evaluate :class:`RigidTerms` at ``(q1, q1')``.

        Two joints on one surface take :meth:`terms_two_joint`, the same
        equations in floats (equal to the general path to round-off, tested).
        """
        if self.two_joint and q2_guess is None:
            return self.terms_two_joint(q1, dq1, tau_d)
        return self.terms_general(q1, dq1, tau_d, q2_guess)

    def terms_two_joint(self, q1, dq1, tau_d=0.0):
        """R5-R7 for ``n = 2, m = 1`` in floats (:func:`rigid_two_joint`), with the
        errors of the general path (out of reach, singular ``J2``) raised by name."""
        th1 = float(q1[0])
        if isinstance(tau_d, np.ndarray):
            td0, td1 = float(tau_d[0]), float(tau_d[1])
        else:
            td0 = td1 = float(tau_d)
        f = np.empty(N_FIELDS)
        status = rigid_two_joint(self.k, np.array([th1]), float(dq1[0]), td0, td1, f)
        if status != OK:
            q2 = self.kin.closed_form_q2_scalar(q1)           # raises UnreachableError
            self.kin.check_J2_two_joint(self.kin.two_joint_position(th1, q2, False)[9], th1, q2)
        t = RigidTerms2()
        t.q = np.array([th1, f[0]])
        t.dq = np.array([float(dq1[0]), f[1]])
        t._f = f
        return t

    def terms_general(self, q1, dq1, tau_d=0.0, q2_guess=None):
        """Evaluate :class:`RigidTerms` at ``(q1, q1')`` for any ``n``: ``q2 = Omega(q1)``
        (closed form, or Newton from ``q2_guess``), then :func:`rigid_terms_at`; the errors
        (out of reach, singular ``J2``) raised by name."""
        kin, n, p = self.kin, self.arm.n, self.kin.p
        q = np.concatenate([np.asarray(q1, dtype=float), kin.Omega(q1, q2_guess)])
        dq1 = np.ascontiguousarray(dq1, dtype=float)
        td = np.ascontiguousarray(np.broadcast_to(np.asarray(tau_d, dtype=float), (n,)))
        t = RigidTerms()
        t.dq, J, Jd = np.empty(n), np.empty(n), np.empty(n)
        t.L, t.L_dot, t.M, t.V_m = np.empty((n, p)), np.empty((n, p)), np.empty((n, n)), np.empty((n, n))
        t.h, t._X, B = np.empty(n), np.empty((p, n)), np.empty(n)
        status, x, y, phi = rigid_terms_at(self.arm.k, self.srf, q, dq1, td, t.dq, J, Jd, t.L, t.L_dot,
                                           t.M, t.V_m, t.h, t._X, B, np.empty(rigid_terms_work(n)))
        if status != OK:
            kin.L(J.reshape(1, n), q)             # raises SingularContactError by name
            raise SingularContactError(f"L^T M L is singular at q = {np.array2string(q, precision=6)}")
        t.q, t.J, t.J_dot, t.B = q, J.reshape(1, n), Jd.reshape(1, n), B.reshape(1, n)
        t._tip = (np.array([x, y]), np.array([phi]))
        return t


class CompliantContact:
    """Full model with a spring-damper surface (C1).

    Parameters
    ----------
    k_env, d_env : float
        Stiffness (N/m) and damping (N s/m) of the surface.
    """

    def __init__(self, arm: PlanarArm, kin: ConstrainedKinematics, k_env=1e4, d_env=100.0):
        self.arm = arm
        self.kin = kin
        self.k_env = float(k_env)
        self.d_env = float(d_env)
        self.srf = surface_constants(kin.surface.kind, kin.surface.sp, kin.branch)

    def contact_force(self, phi, phi_dot):
        """``lambda = max(0, k_e delta + d_e delta')`` while ``delta = -phi > 0`` (C1,
        :func:`contact_force` elementwise)."""
        phi, phi_dot = np.broadcast_arrays(np.asarray(phi, dtype=float), np.asarray(phi_dot, dtype=float))
        return np.array([contact_force(self.k_env, self.d_env, float(a), float(b))
                         for a, b in zip(phi.ravel(), phi_dot.ravel())]).reshape(phi.shape)

    def terms(self, q, dq, tau_d=0.0):
        """:class:`CompliantTerms` at ``(q, q')`` (P1, C1, :func:`compliant_terms`)."""
        n = self.arm.n
        q, dq = np.ascontiguousarray(q, dtype=float), np.ascontiguousarray(dq, dtype=float)
        td = np.ascontiguousarray(np.broadcast_to(np.asarray(tau_d, dtype=float), (n,)))
        J, M, rhs0 = np.empty(n), np.empty((n, n)), np.empty(n)
        lam, x, y, phi = compliant_terms(self.arm.k, self.srf, self.k_env, self.d_env, q, dq, td, J, M, rhs0,
                                         np.empty(compliant_terms_work(n)))
        t = CompliantTerms()
        t.q, t.dq, t.J, t.M, t.lam, t.phi = q, dq, J.reshape(1, n), M, np.array([lam]), np.array([phi])
        t._tip = (np.array([x, y]), np.array([phi]))
        t.rhs0 = rhs0
        return t


class ForceSensor:
    """First-order force sensor ``T_s lambda_m' = lambda_true - lambda_m`` (C2)."""

    def __init__(self, T_s=0.02):
        self.T_s = float(T_s)
        if self.T_s < 0:
            raise ValueError(f"sensor_tau = {T_s!r}: must be >= 0")

    @property
    def ideal(self):
        return self.T_s == 0.0

    def derivative(self, lam_m, lam_true):
        if self.ideal:
            return np.zeros_like(lam_m)
        return self.rate(lam_m, lam_true)

    def rate(self, lam_m, lam_true):
        """``lambda_m' = (lambda_true - lambda_m) / T_s`` (C2, :func:`sensor_rate`)."""
        return sensor_rate(lam_m, lam_true, self.T_s)


compile_kernels(globals(), ["two_joint_constants", "rigid_two_joint", "accel_and_lambda", "sensor_rate",
                            "rates_of_fields", "two_joint_rates_into", "two_joint_rates", "two_joint_outputs",
                            "two_joint_outputs_of", "rigid_terms_work", "rigid_terms_at", "rigid_state_work",
                            "_rigid_views", "_rigid_at_state", "rigid_rates_into", "rigid_rates", "rigid_outputs", "rigid_outputs_of",
                            "contact_force", "compliant_terms_work",
                            "compliant_terms", "compliant_work", "_compliant_scratch", "compliant_rates_into",
                            "compliant_rates", "compliant_outputs"])
_rk4_two_joint = rk4_of(two_joint_rates_into, name="rk4_two_joint_rates")
_rk4_rigid = rk4_of(rigid_rates_into, name="rk4_rigid_rates")
_rk4_compliant = rk4_of(compliant_rates_into, name="rk4_compliant_rates")
compile_kernels(globals(), ["advance_two_joint_into", "advance_two_joint", "advance_rigid_into", "advance_rigid",
                            "advance_compliant_into", "advance_compliant"])


# -- native entry points of the plant FMU (nnhfc's FMI binary calls them) --
#: the head of ``cfg`` of the native kernels: ``contact (0 rigid, 1 compliant), n, nx,
#: max_substep, k_env, d_env, T_s``; the two-joint constants (:data:`N_CONSTANTS`, zeros
#: where they do not apply), the surface's seven floats (``[kind, sp (5), branch]``) and the
#: arm (``arm_constants``) follow
NATIVE_HEAD = 7
#: the slots of ``cfg`` by name (``CFG_MAX_SUBSTEP`` is read by the C layer too: nnhfc_layout.h)
CFG_COMPLIANT, CFG_N, CFG_NX, CFG_MAX_SUBSTEP, CFG_K_ENV, CFG_D_ENV, CFG_T_S = range(NATIVE_HEAD)
#: the arrays of ``ptrs`` of :func:`native_step`, :func:`native_outputs` and
#: :func:`plant_diagnose`, by slot (the C layer fills them by these names: nnhfc_layout.h)
PTRS = ("CFG", "TIME", "STATE", "TAU", "TAU_D", "OUTPUTS", "INFO", "WORK")
P_CFG, P_TIME, P_STATE, P_TAU, P_TAU_D, P_OUTPUTS, P_INFO, P_WORK = range(len(PTRS))


def native_config(compliant, n, nx, max_substep, k_env, d_env, T_s, k, srf, arm):
    """The ``cfg`` array of :func:`native_step` and :func:`native_outputs`."""
    k = np.zeros(N_CONSTANTS) if k is None else k
    return np.concatenate([[float(compliant), n, nx, max_substep, k_env, d_env, T_s], k, srf, arm])


def config_parts(cfg):
    """``cfg``'s two-joint constants (:data:`N_CONSTANTS`), surface (7) and arm, as views."""
    o = NATIVE_HEAD + N_CONSTANTS
    return cfg[NATIVE_HEAD:o], cfg[o:o + 7], cfg[o + 7:]


def config_size(n):
    """The doubles of :func:`native_config`'s ``cfg`` for ``n`` joints."""
    return NATIVE_HEAD + N_CONSTANTS + 7 + ARM_HEAD + 2 * n + n * n


def step_work(n):
    """The doubles of the work of the plant's step, outputs and diagnosis: the step's new
    state and its RK4 of the rates of any of the three models (the outputs need less)."""
    nx = 2 * n + 1
    return nx + rk4_work(nx, max(N_FIELDS, rigid_state_work(n), compliant_work(n)))


def plant_work(n):
    """The doubles of the work array of :func:`native_step`, :func:`native_outputs` and
    :func:`plant_diagnose` (the FMU's C layer allocates it once, zeroed, and zeroes it
    whenever it configures the kernels anew): :func:`step_work`, then the outputs' key,
    ``[1, x (2n + 1), tau_d (n)]`` (:func:`outputs_reusing`)."""
    return step_work(n) + 1 + 3 * n + 1


#: the sizes ``(n, nx)`` that the plant's step and outputs are also compiled for as
#: constants (as the controller's, :data:`fmu_controller.kernels.CONSTANT_SIZES`): the
#: rigid contact of two and of three joints (tests/test_native_sizes.py holds them to the
#: SSP's arms)
CONSTANT_SIZES = ((2, 3), (3, 5))


def _sizes(ptrs):
    """``(n, nx)`` of the plant, from ``cfg``'s head."""
    head = carray(ptrs[P_CFG], NATIVE_HEAD)
    return int(head[CFG_N]), int(head[CFG_NX])


def _plant_arrays(ptrs, n, nx):
    cfg = carray(ptrs[P_CFG], config_size(n))
    return (cfg, carray(ptrs[P_TIME], 1), carray(ptrs[P_STATE], nx), carray(ptrs[P_TAU], n),
            carray(ptrs[P_TAU_D], n), n, carray(ptrs[P_WORK], plant_work(n)))


def plant_advance_into(cfg, t, x, h, tau, tau_d, out, w):
    """The plant's state at ``t + h`` into ``out`` with ``tau`` and ``tau_d`` held:
    :func:`advance_two_joint_into` (two joints, rigid), :func:`advance_rigid_into` or
    :func:`advance_compliant_into` (NaN where the state leaves the model). ``cfg``:
    :func:`native_config`; ``w``: :func:`plant_work` doubles."""
    n = tau.size
    k, srf, arm = config_parts(cfg)
    if cfg[CFG_COMPLIANT] != 0.0:
        advance_compliant_into(t, x, h, cfg[CFG_MAX_SUBSTEP], out, w, tau, tau_d, arm, srf, cfg[CFG_K_ENV:CFG_T_S + 1])
    elif n == 2:
        advance_two_joint_into(t, x, h, cfg[CFG_MAX_SUBSTEP], out, w, tau, tau_d, k, cfg[CFG_T_S])
    else:
        advance_rigid_into(t, x, h, cfg[CFG_MAX_SUBSTEP], out, w, tau, tau_d, arm, srf, cfg[CFG_T_S])


def plant_advance(cfg, t, x, h, tau, tau_d):
    """:func:`plant_advance_into` as a new array."""
    out = np.empty(x.size)
    plant_advance_into(cfg, t, x, h, tau, tau_d, out, np.empty(plant_work(int(cfg[CFG_N]))))
    return out


def plant_outputs_into(cfg, x, tau, tau_d, out, w):
    """The plant FMU's outputs into ``out``: :func:`two_joint_outputs`, :func:`rigid_outputs`
    or :func:`compliant_outputs`; their status. ``cfg``: :func:`native_config`; ``w``:
    :func:`plant_work` doubles."""
    n = tau.size
    k, srf, arm = config_parts(cfg)
    if cfg[CFG_COMPLIANT] != 0.0:
        return compliant_outputs(x, tau, tau_d, arm, srf, cfg[CFG_K_ENV:CFG_T_S + 1], out, w)
    if n == 2:
        return two_joint_outputs(x, tau, tau_d, k, out, w)
    return rigid_outputs(x, tau, tau_d, arm, srf, out, w)


def plant_outputs(cfg, x, tau, tau_d, out):
    """:func:`plant_outputs_into` with a work array of its own."""
    return plant_outputs_into(cfg, x, tau, tau_d, out, np.empty(plant_work(int(cfg[CFG_N]))))


#: the statuses of :func:`plant_diagnose`: the rates first failed out of reach, at a
#: singular ``J2``, or otherwise (a compliant model's non-finite rates)
DIAG_OUT_OF_REACH, DIAG_SINGULAR, DIAG_OTHER = 2, 3, 5


def plant_rates_checked(t, x, r, w, tau, tau_d, cfg, info):
    """The plant's rates into ``r`` (as in :func:`plant_advance_into`); where they are first
    not finite, why into ``info``: ``[status, c, q1 (p)]`` out of reach (the closed form's
    ``c``), ``[status, 0, q (n)]`` at a singular ``J2``, ``[status]`` otherwise (R2, R3)."""
    n = int(cfg[CFG_N])
    k, srf, arm = config_parts(cfg)
    if cfg[CFG_COMPLIANT] != 0.0:
        compliant_rates_into(t, x, r, w, tau, tau_d, arm, srf, cfg[CFG_K_ENV:CFG_T_S + 1])
    elif n == 2:
        two_joint_rates_into(t, x, r, w, tau, tau_d, k, cfg[CFG_T_S])
    else:
        rigid_rates_into(t, x, r, w, tau, tau_d, arm, srf, cfg[CFG_T_S])
    if info[0] == 0.0 and not all_finite(r):
        if cfg[CFG_COMPLIANT] != 0.0:
            info[0] = DIAG_OTHER
        else:
            p = n - 1
            q2, c = closed_form_q2(arm_parts(arm)[4], int(srf[0]), srf[1:6], srf[6], x[:p])
            if math.isnan(q2):
                info[0], info[1] = DIAG_OUT_OF_REACH, c
                for i in range(p):
                    info[2 + i] = x[i]
            else:
                info[0] = DIAG_SINGULAR
                for i in range(p):
                    info[2 + i] = x[i]
                info[2 + p] = q2


def plant_diagnose(t, h, ptrs):
    """Why the plant's step from ``t`` by ``h`` failed (``ptrs`` as :func:`native_step`'s;
    ``info``, n + 3 doubles, see :func:`plant_rates_checked`): the same RK4 stages again,
    stopping at nothing; the status of the first stage whose rates were not finite, or 0.
    Leaves the state as it was."""
    cfg, time, x, tau, tau_d, n, work = _plant_arrays(ptrs, *_sizes(ptrs))
    info = carray(ptrs[P_INFO], n + 3)
    info[:] = 0.0
    nx = x.size
    w, key = _work_and_key(work, n)
    key[0] = 0.0                                  # the outputs' terms (outputs_reusing): this writes w
    _rk4_checked(t, x, h, cfg[CFG_MAX_SUBSTEP], w[w.size - nx:], w[:w.size - nx], (tau, tau_d, cfg, info))
    return int(info[0])


def _work_and_key(work, n):
    """The :func:`plant_work` array as the step's, outputs' and diagnosis' work
    (:func:`step_work`) and the outputs' key behind it (:func:`outputs_reusing`)."""
    size = step_work(n)
    return work[:size], work[size:]


def outputs_reusing(cfg, x, tau, tau_d, out, w, key):
    """:func:`plant_outputs_into`, reusing the terms of its last call where the state and
    ``tau_d`` are those of that call, bit for bit, in ``key`` (``[1, x, tau_d]``: it is
    written after a call whose terms were computed and were finite; :func:`native_step`
    and :func:`plant_diagnose` clear it, the C layer zeroes it with every configuration).
    In rigid contact only ``lambda_true`` depends on ``tau`` (R7), and a master that sets
    the torques after reading the state asks for the outputs twice a step: the second time
    costs :func:`two_joint_outputs_of` (or :func:`rigid_outputs_of`), not
    :func:`rigid_two_joint` again. Compliant contact computes them every time."""
    n = tau.size
    nx = x.size
    rigid = cfg[CFG_COMPLIANT] == 0.0
    if rigid and key[0] == 1.0 and same_bits(key[1:1 + nx], x) and same_bits(key[1 + nx:1 + nx + n], tau_d):
        if n == 2:
            two_joint_outputs_of(w[:N_FIELDS], x, tau, out)
        else:
            rigid_outputs_of(config_parts(cfg)[2], x, tau, w, out)
        return OK
    key[0] = 0.0
    status = plant_outputs_into(cfg, x, tau, tau_d, out, w)
    if status == OK and rigid:
        for i in range(nx):
            key[1 + i] = x[i]
        for i in range(n):
            key[1 + nx + i] = tau_d[i]
        key[0] = 1.0
    return status


def same_bits(a, b):
    """Whether the arrays ``a`` and ``b`` hold the same doubles bit for bit (``-0.0`` is
    not ``0.0`` here, and a NaN matches nothing)."""
    for i in range(a.size):
        if a[i] != b[i] or math.copysign(1.0, a[i]) != math.copysign(1.0, b[i]):
            return False
    return True


def _step_sized(t, h, ptrs, n, nx):
    """:func:`native_step` for ``n`` joints and ``nx`` states."""
    cfg, time, x, tau, tau_d, n, work = _plant_arrays(ptrs, n, nx)
    w, key = _work_and_key(work, n)
    key[0] = 0.0                                  # the outputs' terms (outputs_reusing): the step writes w
    if step_problem(t, h, time[0], cfg[CFG_MAX_SUBSTEP]):
        return 1
    new = w[w.size - nx:]
    plant_advance_into(cfg, t, x, h, tau, tau_d, new, w[:w.size - nx])
    return accept_step(new, x, time, t + h)


def _outputs_sized(t, h, ptrs, n, nx):
    """:func:`native_outputs` for ``n`` joints and ``nx`` states."""
    cfg, time, x, tau, tau_d, n, work = _plant_arrays(ptrs, n, nx)
    w, key = _work_and_key(work, n)
    return outputs_reusing(cfg, x, tau, tau_d, carray(ptrs[P_OUTPUTS], 2 * n + 5), w, key)


def native_step(t, h, ptrs):
    """``fmi2DoStep`` of the plant FMU (``ptrs`` by :data:`PTRS`: cfg, time, x, tau, tau_d,
    outputs, info, then the work array of :func:`plant_work`): :func:`plant_advance_into`; 1 where it fails
    (the state is then left as it was, and :func:`plant_diagnose` names the reason).
    Compiled for each of :data:`CONSTANT_SIZES` as constants and for any sizes (as the
    controller's :func:`fmu_controller.kernels.native_step`)."""
    n, nx = _sizes(ptrs)
    a, b = CONSTANT_SIZES
    if n == a[0] and nx == a[1]:
        return _step_sized(t, h, ptrs, a[0], a[1])
    if n == b[0] and nx == b[1]:
        return _step_sized(t, h, ptrs, b[0], b[1])
    return _step_sized(t, h, ptrs, n, nx)


def native_outputs(t, h, ptrs):
    """The plant FMU's outputs (``ptrs`` as :func:`native_step`'s): :func:`plant_outputs_into`;
    compiled as :func:`native_step`."""
    n, nx = _sizes(ptrs)
    a, b = CONSTANT_SIZES
    if n == a[0] and nx == a[1]:
        return _outputs_sized(t, h, ptrs, a[0], a[1])
    if n == b[0] and nx == b[1]:
        return _outputs_sized(t, h, ptrs, b[0], b[1])
    return _outputs_sized(t, h, ptrs, n, nx)


compile_kernels(globals(), ["config_parts", "config_size", "step_work", "plant_work", "_sizes", "_plant_arrays", "_work_and_key", "same_bits",
                            "outputs_reusing", "_step_sized", "_outputs_sized", "plant_advance_into", "plant_advance",
                            "plant_outputs_into", "plant_outputs", "plant_rates_checked"])
_rk4_checked = rk4_of(plant_rates_checked)
native_step = native(native_step)
native_outputs = native(native_outputs)
plant_diagnose = native(plant_diagnose)
