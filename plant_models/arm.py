"""Planar serial arm with a point mass at the tip of each link.

Implements equations (A1)-(A7) of ``docs/theory.md``. Joint angles ``q`` are
relative; the absolute angle of link ``k`` is ``theta_k = q_1 + ... + q_k``
(``theta = S q`` with ``S`` the lower-triangular matrix of ones). Gravity acts
along ``-y``.

For ``n = 2`` the general formulas reduce exactly to Lewis's two-link arm of
``benchmark.md`` (tested to 1e-12).
"""

from __future__ import annotations

import math

import numpy as np

from .accel import compile_kernels, matrix

__all__ = ["PlanarKinematics", "PlanarArm", "arm_joints", "link_vectors_of", "tip_jacobian_of", "tip_jacobian_dot_of", "mass_and_coriolis",
           "gravity_of", "friction_of", "arm_constants", "ARM_HEAD"]


# -- the arm's kernels (A1-A7): loops over the links, compiled by numba where it is
# installed; the classes below and every native entry point call them --------------

def link_vectors_of(a, q, th, c, s):
    """``theta = S q`` (the absolute angles), ``c = a cos theta``, ``s = a sin theta`` into
    ``th``, ``c``, ``s`` (A1)."""
    acc = 0.0
    for k in range(q.size):
        acc += q[k]
        th[k] = acc
        c[k] = a[k] * math.cos(acc)
        s[k] = a[k] * math.sin(acc)


def tip_jacobian_of(c, s, Jt):
    """Tip Jacobian ``dx/dq`` (2 x n) into ``Jt``: column ``j`` is ``sum_{k>=j} [-s_k, c_k]`` (A3)."""
    n = c.size
    sx = sy = 0.0
    for j in range(n - 1, -1, -1):
        sx += s[j]
        sy += c[j]
        Jt[0, j] = -sx
        Jt[1, j] = sy


def tip_jacobian_dot_of(c, s, dth, Jtd):
    """``d/dt J_tip`` into ``Jtd`` (2 x n): column ``j`` is ``-sum_{k>=j} [c_k, s_k] theta_k'`` (A3)."""
    sx = sy = 0.0
    for j in range(c.size - 1, -1, -1):
        sx += c[j] * dth[j]
        sy += s[j] * dth[j]
        Jtd[0, j] = -sx
        Jtd[1, j] = -sy


def _congruence_S(X):
    """``S^T X S`` in place, ``S`` the lower-triangular ones: suffix sums over both indices."""
    n = X.shape[0]
    for k in range(n):
        for l in range(n - 2, -1, -1):
            X[k, l] += X[k, l + 1]
    for l in range(n):
        for k in range(n - 2, -1, -1):
            X[k, l] += X[k + 1, l]


def mass_and_coriolis(cm, th, dth, M, Vm):
    """``M = S^T H S`` and ``V_m = S^T C S`` into ``M``, ``Vm`` (A4, A5), with
    ``H_kl = cm_kl cos(theta_k - theta_l)``, ``C_kl = cm_kl sin(theta_k - theta_l) theta_l'``
    and ``cm_kl = mu_max(k,l) a_k a_l`` (:func:`arm_constants`)."""
    n = th.size
    for k in range(n):
        for l in range(n):
            d = th[k] - th[l]
            M[k, l] = cm[k, l] * math.cos(d)
            Vm[k, l] = cm[k, l] * math.sin(d) * dth[l]
    _congruence_S(M)
    _congruence_S(Vm)


def gravity_of(mga, th, G):
    """Gravity torques ``G_j = sum_{k>=j} mu_k g a_k cos theta_k`` into ``G`` (A7)."""
    acc = 0.0
    for j in range(th.size - 1, -1, -1):
        acc += mga[j] * math.cos(th[j])
        G[j] = acc


def friction_of(Fv, Fc, inv_eps, dq, F):
    """Viscous plus smoothed Coulomb friction ``F_v q' + F_c tanh(q' / eps)`` into ``F`` (A6)."""
    for j in range(dq.size):
        F[j] = Fv * dq[j] + Fc * math.tanh(dq[j] * inv_eps)


#: the scalars at the head of :func:`arm_constants`: ``n, F_v, F_c, 1 / eps``
ARM_HEAD = 4


def arm_constants_into(a, m, g, Fv, Fc, eps, k):
    """The arm as one flat array for the kernels, into ``k`` (``4 + 2 n + n^2``): ``[n, F_v,
    F_c, 1/eps, a (n), mu g a (n), cm (n x n, row-major)]`` with ``mu_k`` the mass at or
    beyond link ``k``'s tip and ``cm_kl = mu_max(k,l) a_k a_l`` (A4-A7)."""
    n = a.size
    k[0], k[1], k[2], k[3] = n, Fv, Fc, 1.0 / eps
    mu = np.empty(n)
    acc = 0.0
    for j in range(n - 1, -1, -1):
        acc += m[j]
        mu[j] = acc
    o = ARM_HEAD
    for j in range(n):
        k[o + j] = a[j]
        k[o + n + j] = mu[j] * g * a[j]
        for l in range(n):
            k[o + 2 * n + j * n + l] = a[j] * a[l] * mu[max(j, l)]


def arm_constants(a, m, g, Fv, Fc, eps):
    """:func:`arm_constants_into` as a new array."""
    a = np.ascontiguousarray(a, dtype=float)
    k = np.empty(ARM_HEAD + 2 * a.size + a.size * a.size)
    arm_constants_into(a, np.ascontiguousarray(m, dtype=float), float(g), float(Fv), float(Fc), float(eps), k)
    return k


def arm_joints(k):
    """``n`` of the arm array ``k`` (:func:`arm_constants_into`: ``4 + 2n + n^2 = 3 + (n + 1)^2``
    doubles), from its size rather than from ``k[0]``: a size is what compiled code knows
    as a constant where the arrays' sizes are (the FMUs' step for the SSP's arms)."""
    return int(math.sqrt(k.size - ARM_HEAD + 1.0) + 0.5) - 1


def arm_parts(k):
    """``(n, F_v, F_c, 1/eps, a, mu g a, cm)``: views of :func:`arm_constants`' array ``k``."""
    n = arm_joints(k)
    o = ARM_HEAD
    return n, k[1], k[2], k[3], k[o:o + n], k[o + n:o + 2 * n], matrix(k[o + 2 * n:], n, n)


compile_kernels(globals(), ["arm_constants_into", "link_vectors_of", "tip_jacobian_of", "tip_jacobian_dot_of", "_congruence_S", "mass_and_coriolis",
                            "gravity_of", "friction_of", "arm_joints", "arm_parts"])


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

    def _angles(self, q):
        """``(theta, c, s)`` of :func:`link_vectors_of` at ``q``."""
        q = np.ascontiguousarray(q, dtype=float)
        th, c, s = np.empty(self.n), np.empty(self.n), np.empty(self.n)
        link_vectors_of(self.a, q, th, c, s)
        return th, c, s

    def link_vectors(self, q):
        """``c = a cos theta``, ``s = a sin theta``: the links as vectors (A1, :func:`link_vectors_of`)."""
        _, c, s = self._angles(q)
        return c, s

    def forward_kinematics(self, q):
        """Tip position ``x(q) = sum_k a_k [cos theta_k, sin theta_k]`` (A2)."""
        c, s = self.link_vectors(q)
        return np.array([c.sum(), s.sum()])

    def tip_jacobian(self, q):
        """Tip Jacobian ``dx/dq`` (2 x n) (A3, :func:`tip_jacobian_of`): column j sums the links k >= j."""
        c, s = self.link_vectors(q)
        Jt = np.empty((2, self.n))
        tip_jacobian_of(c, s, Jt)
        return Jt

    def tip_jacobian_dot(self, c, s, dq):
        """``d/dt J_tip``: column j is ``-sum_{k>=j} [c_k, s_k] theta_k'`` (A3, :func:`tip_jacobian_dot_of`)."""
        Jtd = np.empty((2, self.n))
        tip_jacobian_dot_of(c, s, np.cumsum(np.asarray(dq, dtype=float)), Jtd)
        return Jtd

    def tip_kinematics(self, q, dq):
        """Tip position, velocity, Jacobian and its time derivative (A2, A3).

        Returns
        -------
        x, xdot : ndarray, shape (2,)
        Jt, Jt_dot : ndarray, shape (2, n)
        """
        c, s = self.link_vectors(q)
        Jt = np.empty((2, self.n))
        tip_jacobian_of(c, s, Jt)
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
        #: the arm as the kernels take it (:func:`arm_constants`)
        self.k = arm_constants(self.a, m, self.g, self.Fv, self.Fc, self.eps)
        *_, self._mga, self._c = arm_parts(self.k)

    def M(self, q):
        """Mass matrix ``M = S^T H S``, ``H_kl = mu_max(k,l) a_k a_l cos(theta_k - theta_l)`` (A4)."""
        return self.M_and_V_m(q, np.zeros(self.n))[0]

    def V_m(self, q, dq):
        """Coriolis/centrifugal matrix in Christoffel form (A5).

        ``V_m = S^T C S`` with ``C_kl = mu_max(k,l) a_k a_l sin(theta_k - theta_l) dtheta_l``,
        so that ``M' - 2 V_m`` is skew-symmetric.
        """
        return self.M_and_V_m(q, dq)[1]

    def M_and_V_m(self, q, dq):
        """``M(q)`` and ``V_m(q, q')`` sharing the trigonometry (A4, A5, :func:`mass_and_coriolis`)."""
        th, _, _ = self._angles(q)
        dth = np.cumsum(np.asarray(dq, dtype=float))
        M, Vm = np.empty((self.n, self.n)), np.empty((self.n, self.n))
        mass_and_coriolis(self._c, th, dth, M, Vm)
        return M, Vm

    def M_dot(self, q, dq):
        """Time derivative of ``M`` along ``q'`` (used to check skew symmetry)."""
        th = self.S @ q
        dth = self.S @ dq
        d = th[:, None] - th[None, :]
        Hd = -self._c * np.sin(d) * (dth[:, None] - dth[None, :])
        return self.S.T @ Hd @ self.S

    def G(self, q):
        """Gravity torques ``G = S^T [mu_k g a_k cos theta_k]`` (A7, :func:`gravity_of`)."""
        th, _, _ = self._angles(q)
        G = np.empty(self.n)
        gravity_of(self._mga, th, G)
        return G

    def friction(self, dq):
        """Viscous plus smoothed Coulomb friction ``Fv q' + Fc tanh(q'/eps)`` (A6, :func:`friction_of`)."""
        dq = np.ascontiguousarray(np.broadcast_to(np.asarray(dq, dtype=float), (self.n,)))
        F = np.empty(self.n)
        friction_of(self.Fv, self.Fc, 1.0 / self.eps, dq, F)
        return F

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
