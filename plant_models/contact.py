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

import numpy as np

from .arm import PlanarArm
from .linalg import solve
from .surfaces import ConstrainedKinematics

__all__ = ["RigidTerms", "CompliantTerms", "RigidContact", "CompliantContact", "ForceSensor"]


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

    __slots__ = ("q", "dq", "J", "J_dot", "L", "L_dot", "M", "V_m", "h", "B", "_X")

    def ddq1(self, tau):
        """Tangential acceleration ``q1'' = (L^T M L)^-1 L^T (tau - h)`` (R6)."""
        return self._X @ (tau - self.h)

    def lambda_true(self, tau):
        """Contact force ``lambda = B (tau - h)`` (R7): affine in ``tau``."""
        return self.B @ (tau - self.h)

    def lambda_affine(self):
        """``(lambda0, B)`` with ``lambda = lambda0 + B tau``."""
        return -self.B @ self.h, self.B


class CompliantTerms:
    """The compliant model at one state: ``lambda`` does not depend on ``tau``."""

    __slots__ = ("q", "dq", "J", "M", "lam", "rhs0", "phi")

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

    def terms(self, q1, dq1, tau_d=0.0, q2_guess=None):
        """Evaluate :class:`RigidTerms` at ``(q1, q1')``."""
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
        t.h, t.B, t._X = h, B, X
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
        t.q, t.dq, t.J, t.M, t.lam, t.phi = q, dq, J, M, lam, phi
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
        return (lam_true - lam_m) / self.T_s
