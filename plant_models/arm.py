"""Planar serial arm with a point mass at the tip of each link.

Implements equations (A1)-(A7) of ``docs/theory.md``. Joint angles ``q`` are
relative; the absolute angle of link ``k`` is ``theta_k = q_1 + ... + q_k``
(``theta = S q`` with ``S`` the lower-triangular matrix of ones). Gravity acts
along ``-y``.

For ``n = 2`` the general formulas reduce exactly to Lewis's two-link arm of
``benchmark.md`` (tested to 1e-12).
"""

from __future__ import annotations

import numpy as np

__all__ = ["PlanarKinematics", "PlanarArm"]


class PlanarKinematics:
    """Forward kinematics and tip Jacobian of a planar serial chain.

    Parameters
    ----------
    a : array_like, shape (n,)
        Link lengths (m).
    """

    def __init__(self, a):
        a = np.asarray(a, dtype=float)
        if a.ndim != 1 or a.size < 2:
            raise ValueError(f"a = {a!r}: need at least two link lengths")
        self.a = a
        self.n = a.size
        # theta = S q, S lower-triangular ones
        self.S = np.tril(np.ones((self.n, self.n)))

    def angles(self, q):
        """Absolute link angles ``theta = S q`` (A1)."""
        return self.S @ q

    def joint_positions(self, q):
        """Positions of the base, every joint and the tip, shape (n+1, 2) (A2)."""
        c, s = self.link_vectors(q)
        pts = np.zeros((self.n + 1, 2))
        pts[1:, 0] = np.cumsum(c)
        pts[1:, 1] = np.cumsum(s)
        return pts

    def link_vectors(self, q):
        """``c = a cos theta``, ``s = a sin theta``: the links as vectors (A1)."""
        th = self.S @ q
        return self.a * np.cos(th), self.a * np.sin(th)

    def forward_kinematics(self, q):
        """Tip position ``x(q) = sum_k a_k [cos theta_k, sin theta_k]`` (A2)."""
        c, s = self.link_vectors(q)
        return np.array([c.sum(), s.sum()])

    def tip_jacobian(self, q):
        """Tip Jacobian ``dx/dq`` (2 x n) (A3): column j sums the links k >= j."""
        c, s = self.link_vectors(q)
        return np.array([-s, c]) @ self.S

    def tip_jacobian_dot(self, c, s, dq):
        """``d/dt J_tip``: column j is ``-sum_{k>=j} [c_k, s_k] theta_k'`` (A3)."""
        dth = self.S @ dq
        return np.array([-c * dth, -s * dth]) @ self.S

    def tip_kinematics(self, q, dq):
        """Tip position, velocity, Jacobian and its time derivative (A2, A3).

        Returns
        -------
        x, xdot : ndarray, shape (2,)
        Jt, Jt_dot : ndarray, shape (2, n)
        """
        c, s = self.link_vectors(q)
        Jt = np.array([-s, c]) @ self.S
        return np.array([c.sum(), s.sum()]), Jt @ dq, Jt, self.tip_jacobian_dot(c, s, dq)


class PlanarArm(PlanarKinematics):
    """Dynamics of a planar arm with point masses ``m_i`` at the link tips.

    ``M(q) q'' + V_m(q, q') q' + F(q') + G(q) + tau_d = tau + J^T lambda``
    (eq. P1 of ``docs/theory.md``).

    Parameters
    ----------
    m : array_like, shape (n,)
        Tip masses (kg).
    a : array_like, shape (n,)
        Link lengths (m).
    g : float
        Gravity (m/s^2), acting along -y.
    Fv, Fc, eps : float
        Friction ``F(q') = Fv q' + Fc tanh(q'/eps)`` (A6).
    """

    def __init__(self, m, a, g=9.8, Fv=0.5, Fc=0.5, eps=0.05):
        super().__init__(a)
        m = np.asarray(m, dtype=float)
        if m.shape != self.a.shape:
            raise ValueError(f"m has {m.size} entries, a has {self.a.size}")
        self.m = m
        self.g = float(g)
        self.Fv = float(Fv)
        self.Fc = float(Fc)
        self.eps = float(eps)
        # mu_k: mass at or beyond the tip of link k
        mu = np.cumsum(m[::-1])[::-1]
        idx = np.arange(self.n)
        self._c = np.outer(self.a, self.a) * mu[np.maximum.outer(idx, idx)]
        self._mga = mu * self.g * self.a

    def M(self, q):
        """Mass matrix ``M = S^T H S``, ``H_kl = mu_max(k,l) a_k a_l cos(theta_k - theta_l)`` (A4)."""
        th = self.S @ q
        H = self._c * np.cos(th[:, None] - th[None, :])
        return self.S.T @ H @ self.S

    def V_m(self, q, dq):
        """Coriolis/centrifugal matrix in Christoffel form (A5).

        ``V_m = S^T C S`` with ``C_kl = mu_max(k,l) a_k a_l sin(theta_k - theta_l) dtheta_l``,
        so that ``M' - 2 V_m`` is skew-symmetric.
        """
        th = self.S @ q
        dth = self.S @ dq
        C = self._c * np.sin(th[:, None] - th[None, :]) * dth[None, :]
        return self.S.T @ C @ self.S

    def M_and_V_m(self, q, dq):
        """``M(q)`` and ``V_m(q, q')`` sharing the trigonometry (A4, A5)."""
        th = self.S @ q
        dth = self.S @ dq
        d = th[:, None] - th[None, :]
        H = self._c * np.cos(d)
        C = self._c * np.sin(d) * dth[None, :]
        ST = self.S.T
        return ST @ H @ self.S, ST @ C @ self.S

    def M_dot(self, q, dq):
        """Time derivative of ``M`` along ``q'`` (used to check skew symmetry)."""
        th = self.S @ q
        dth = self.S @ dq
        d = th[:, None] - th[None, :]
        Hd = -self._c * np.sin(d) * (dth[:, None] - dth[None, :])
        return self.S.T @ Hd @ self.S

    def G(self, q):
        """Gravity torques ``G = S^T [mu_k g a_k cos theta_k]`` (A7)."""
        return (self._mga * np.cos(self.S @ q)) @ self.S

    def friction(self, dq):
        """Viscous plus smoothed Coulomb friction ``Fv q' + Fc tanh(q'/eps)`` (A6)."""
        dq = np.asarray(dq, dtype=float)
        return self.Fv * dq + self.Fc * np.tanh(dq * (1.0 / self.eps))

    def kinetic_energy(self, q, dq):
        """``T = 1/2 q'^T M q'``."""
        return 0.5 * dq @ self.M(q) @ dq

    def potential_energy(self, q):
        """``U = sum_i m_i g y_i``."""
        pts = self.joint_positions(q)
        return self.g * float(self.m @ pts[1:, 1])

    def forward_dynamics(self, q, dq, tau, tau_d=0.0, J=None, lam=None):
        """Free (or externally loaded) joint acceleration from (P1)."""
        M, V = self.M_and_V_m(q, dq)
        rhs = np.asarray(tau, dtype=float) - V @ dq - self.friction(dq) - self.G(q) - tau_d
        if J is not None and lam is not None:
            rhs = rhs + J.T @ lam
        return np.linalg.solve(M, rhs)
