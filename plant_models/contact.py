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

from .arm import PlanarArm
from .linalg import solve
from .surfaces import ConstrainedKinematics

__all__ = ["RigidTerms", "RigidTerms2", "CompliantTerms", "RigidContact", "CompliantContact", "ForceSensor"]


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


class RigidTerms2:
    """:class:`RigidTerms` of the two-joint arm on one surface, held as floats.

    Same interface; the arrays (``J``, ``L``, ``M``, ...) are built only when
    read. Made by :meth:`RigidContact.terms` for ``n = 2, m = 1``.
    """

    __slots__ = ("q", "dq", "_f")

    def accel_and_lambda(self, tau):
        """``(q1'', lambda)`` as floats: ``X (tau - h)`` and ``B (tau - h)`` (R6, R7)."""
        f = self._f
        u0, u1 = float(tau[0]) - f["h0"], float(tau[1]) - f["h1"]
        return f["X0"] * u0 + f["X1"] * u1, f["B0"] * u0 + f["B1"] * u1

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
        return f["x"], f["y"], f["phi"]

    # the rarely read arrays
    J = property(lambda self: np.array([[self._f["J1"], self._f["J2"]]]))
    J_dot = property(lambda self: np.array([[self._f["Jd1"], self._f["Jd2"]]]))
    L = property(lambda self: np.array([[1.0], [self._f["L2"]]]))
    L_dot = property(lambda self: np.array([[0.0], [self._f["Ld2"]]]))
    M = property(lambda self: np.array([[self._f["M00"], self._f["M01"]], [self._f["M01"], self._f["M11"]]]))
    V_m = property(lambda self: np.array([[self._f["V00"], self._f["V01"]], [self._f["V10"], 0.0]]))
    h = property(lambda self: np.array([self._f["h0"], self._f["h1"]]))
    B = property(lambda self: np.array([[self._f["B0"], self._f["B1"]]]))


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
        self._two = arm.n == 2 and kin.m == 1
        if self._two:
            (a1, a2), (m1, m2) = [float(v) for v in arm.a], [float(v) for v in arm.m]
            self._k = dict(c00=a1 * a1 * (m1 + m2), c01=a1 * a2 * m2, c11=a2 * a2 * m2,
                           mg0=(m1 + m2) * arm.g, mg1=m2 * arm.g,
                           Fv=arm.Fv, Fc=arm.Fc, inv_eps=1.0 / arm.eps)

    def terms(self, q1, dq1, tau_d=0.0, q2_guess=None):
        """Evaluate :class:`RigidTerms` at ``(q1, q1')``.

        Two joints on one surface take :meth:`terms_two_joint`, the same
        equations in floats (equal to the general path to round-off, tested).
        """
        if self._two and q2_guess is None:
            return self.terms_two_joint(q1, dq1, tau_d)
        return self.terms_general(q1, dq1, tau_d, q2_guess)

    def terms_two_joint(self, q1, dq1, tau_d=0.0):
        """R5-R7 for ``n = 2, m = 1`` in floats: ``q2 = Omega(q1)`` in closed form,
        ``J``, ``L = [1, L2]``, ``J'``, ``L'``, ``M``, ``V_m``, ``h``, ``X``, ``B``."""
        k, kin = self._k, self.kin
        srf = kin.surface
        th1 = float(q1[0])
        w1 = float(dq1[0])
        q2 = kin.closed_form_q2_scalar(q1)
        th2 = th1 + q2
        c1, s1, c2, s2, x, y, gx, gy, J1, J2, L2 = kin.two_joint_position(th1, q2)   # R1, R3
        w2 = L2 * w1                                    # q' = L q1'
        dth2 = w1 + w2
        xd, yd = -y * w1 - s2 * w2, x * w1 + c2 * w2
        gdx, gdy = srf.grad_dot_xy(x, y, xd, yd)
        # J' = (grad phi)'^T J_tip + grad phi^T J_tip', J_tip' = -[[c1 w1 + c2 dth2, c2 dth2], [s1 w1 + s2 dth2, s2 dth2]]
        Jd1 = -gdx * y + gdy * x - gx * (c1 * w1 + c2 * dth2) - gy * (s1 * w1 + s2 * dth2)
        Jd2 = -gdx * s2 + gdy * c2 - gx * c2 * dth2 - gy * s2 * dth2
        Ld2 = -(Jd1 + Jd2 * L2) / J2                    # L' = [0; Ld2] (R4)
        # M = S^T H S, V_m = S^T C S for two links (A4, A5)
        d = th1 - th2
        H01 = k["c01"] * math.cos(d)
        C = k["c01"] * math.sin(d)
        c11 = k["c11"]
        M00, M01, M11 = k["c00"] + 2.0 * H01 + c11, H01 + c11, c11
        C01, C10 = C * dth2, -C * w1
        V00, V01, V10 = C01 + C10, C01, C10
        # h = V1 q1' + F + G + tau_d, V1 = M L' + V_m L, G_k = sum_{l>=k} mu_l g c_l (R5, A6, A7)
        Fv, Fc, ie = k["Fv"], k["Fc"], k["inv_eps"]
        if isinstance(tau_d, np.ndarray):
            td0, td1 = float(tau_d[0]), float(tau_d[1])
        else:
            td0 = td1 = float(tau_d)
        h0 = (M01 * Ld2 + V00 + V01 * L2) * w1 + Fv * w1 + Fc * math.tanh(w1 * ie) \
            + k["mg0"] * c1 + k["mg1"] * c2 + td0
        h1 = (M11 * Ld2 + V10) * w1 + Fv * w2 + Fc * math.tanh(w2 * ie) + k["mg1"] * c2 + td1
        # X = (L^T M L)^-1 L^T, B = (J J^T)^-1 J (M L X - I) (R6, R7)
        ML0, ML1 = M00 + M01 * L2, M01 + M11 * L2
        den = ML0 + L2 * ML1
        JML = (J1 * ML0 + J2 * ML1) / den
        JJ = J1 * J1 + J2 * J2
        t = RigidTerms2()
        t.q = np.array([th1, q2])
        t.dq = np.array([w1, w2])
        t._f = dict(x=x, y=y, phi=srf.phi_xy(x, y), J1=J1, J2=J2, Jd1=Jd1, Jd2=Jd2, L2=L2, Ld2=Ld2, M00=M00, M01=M01, M11=M11,
                    V00=V00, V01=V01, V10=V10, h0=h0, h1=h1, X0=1.0 / den, X1=L2 / den,
                    B0=(JML - J1) / JJ, B1=(JML * L2 - J2) / JJ)
        return t

    def terms_general(self, q1, dq1, tau_d=0.0, q2_guess=None):
        """Evaluate :class:`RigidTerms` at ``(q1, q1')`` with matrices, for any ``n``."""
        kin, arm = self.kin, self.arm
        q = np.concatenate([q1, kin.Omega(q1, q2_guess)])
        ct = kin.terms(q, dq1=dq1)
        J, L, dq = ct.J, ct.L, ct.dq
        M, Vm = arm.M_and_V_m(q, dq)
        V1 = M @ ct.L_dot + Vm @ L
        h = V1 @ dq1 + arm.friction(dq) + arm.G(q) + tau_d
        ML = M @ L
        LT = L.T
        X = solve(LT @ ML, LT)
        B = solve(J @ J.T, J @ (ML @ X - self._I))
        t = RigidTerms()
        t.q, t.dq, t.J, t.J_dot, t.L, t.L_dot, t.M, t.V_m = q, dq, J, ct.J_dot, L, ct.L_dot, M, Vm
        t.h, t.B, t._X, t._tip = h, B, X, (ct.x, ct.phi)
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

    def contact_force(self, phi, phi_dot):
        """``lambda = max(0, k_e delta + d_e delta')`` while ``delta = -phi > 0`` (C1)."""
        delta = -phi
        lam = np.where(delta > 0.0, self.k_env * delta - self.d_env * phi_dot, 0.0)
        return np.maximum(lam, 0.0)

    def terms(self, q, dq, tau_d=0.0):
        arm, kin = self.arm, self.kin
        ct = kin.terms(q, with_L=False)
        phi, J = ct.phi, ct.J
        lam = self.contact_force(phi, J @ dq)
        M, Vm = arm.M_and_V_m(q, dq)
        t = CompliantTerms()
        t.q, t.dq, t.J, t.M, t.lam, t.phi, t._tip = q, dq, J, M, lam, phi, (ct.x, ct.phi)
        t.rhs0 = J.T @ lam - Vm @ dq - arm.friction(dq) - arm.G(q) - tau_d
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
        """``lambda_m' = (lambda_true - lambda_m) / T_s`` (C2), for arrays or floats."""
        return (lam_true - lam_m) / self.T_s
