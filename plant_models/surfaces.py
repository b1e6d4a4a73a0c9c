"""Constraint surfaces and the reduced-order kinematics on them.

One module for the plant and the controller (``docs/theory.md``, section
"Reduced coordinates", equations R1-R6). A surface is given in task space by
``phi(x)``, positive in free space; in joint space ``phi(q) = phi(x(q))``,
``J = dphi/dq = grad phi(x)^T J_tip(q)`` (m x n).

The joint vector is split ``q = [q1; q2]``: ``q1`` (the first ``p = n - m``
joints) is free, ``q2 = Omega(q1)`` (the last ``m`` joints) follows from
``phi(q1, Omega(q1)) = 0``.

Elbow branch
------------
For one constraint (m = 1) the last link closes the chain: with ``P`` the
position of its base joint, the tip lies on the surface when
``cos(theta_n - psi) = c`` for a direction ``psi`` and a number ``c`` that the
surface gives (``psi`` points from ``P`` towards the surface: the wall's foot
point or the circle's centre). ``branch = -1`` (the default) takes
``theta_n = psi - arccos(c)``: the last link turned clockwise from that
direction, which is the elbow of ``benchmark.md`` for both the wall and the
circle; ``branch = +1`` takes the mirror image. Newton's method then polishes
the closed form (or, given a guess, follows the previous solution).
"""

from __future__ import annotations

import math

import numpy as np

from .accel import compile_kernels
from .arm import PlanarKinematics, link_vectors_of, tip_jacobian_dot_of, tip_jacobian_of
from .linalg import solve

__all__ = [
    "ConstraintError", "UnreachableError", "SingularContactError",
    "Wall", "Circle", "ConstrainedKinematics", "ConstraintTerms", "make_surface",
    "WALL", "CIRCLE", "surface_phi", "surface_grad", "surface_grad_dot", "surface_closing_angle",
    "closed_form_q2", "two_joint_position", "two_joint_J_L", "wrap_angle", "wall_parameters", "surface_into", "J2_SINGULAR", "regular_J2",
    "chain_J", "chain_J_dot", "extended_jacobian", "extended_jacobian_dot",
]


class ConstraintError(ValueError):
    """The constraint has no usable solution at the requested point."""


class UnreachableError(ConstraintError):
    """No joint configuration puts the tip on the surface."""


class SingularContactError(ConstraintError):
    """``J2 = dphi/dq2`` is singular: the reduced coordinates break down."""


# -- the surface kernels (S1, S2), shared by the classes below and the compiled plant ---
#: surface kinds of the kernels: ``sp`` (five floats) holds a wall's
#: ``[n_x, n_y, point_x, point_y, psi]`` or a circle's ``[centre_x, centre_y, R, 0, 0]``
WALL, CIRCLE = 0, 1


def surface_phi(kind, sp, x, y):
    """Signed distance ``phi`` at ``(x, y)``, > 0 in free space: ``n . (x - point)`` (S1)
    or ``|x - centre| - R`` (S2)."""
    if kind == WALL:
        return sp[0] * (x - sp[2]) + sp[1] * (y - sp[3])
    if kind == CIRCLE:
        return math.hypot(x - sp[0], y - sp[1]) - sp[2]
    raise ValueError("unknown surface kind: not WALL (0) or CIRCLE (1)")


def surface_grad(kind, sp, x, y):
    """``grad phi = d phi / d x`` at ``(x, y)`` as two floats: ``n`` (S1) or the unit
    vector ``u = (x - centre) / |x - centre|`` (S2)."""
    if kind == WALL:
        return sp[0], sp[1]
    if kind != CIRCLE:
        raise ValueError("unknown surface kind: not WALL (0) or CIRCLE (1)")
    dx, dy = x - sp[0], y - sp[1]
    rho = math.hypot(dx, dy)
    return dx / rho, dy / rho


def surface_grad_dot(kind, sp, x, y, xd, yd):
    """``d/dt grad phi`` along ``(x', y')``: 0 for a wall (S1),
    ``(x' - u (u . x')) / |x - centre|`` for a circle (S2)."""
    if kind == WALL:
        return 0.0, 0.0
    if kind != CIRCLE:
        raise ValueError("unknown surface kind: not WALL (0) or CIRCLE (1)")
    dx, dy = x - sp[0], y - sp[1]
    rho = math.hypot(dx, dy)
    ux, uy = dx / rho, dy / rho
    ud = ux * xd + uy * yd
    return (xd - ux * ud) / rho, (yd - uy * ud) / rho


def surface_closing_angle(kind, sp, Px, Py, a_n):
    """``(psi, c)``: a last link of length ``a_n`` from ``P`` puts the tip on the surface
    iff ``cos(theta_n - psi) = c`` (``c = phi(P) / a_n`` for a wall, the law of cosines
    for a circle; ``c`` is NaN when ``P`` is the circle's centre)."""
    if kind == WALL:
        return sp[4], surface_phi(kind, sp, Px, Py) / a_n
    if kind != CIRCLE:
        raise ValueError("unknown surface kind: not WALL (0) or CIRCLE (1)")
    dx, dy = sp[0] - Px, sp[1] - Py
    D = math.hypot(dx, dy)
    if D == 0.0:
        return 0.0, math.nan
    return math.atan2(dy, dx), (a_n * a_n + D * D - sp[2] * sp[2]) / (2.0 * a_n * D)


def wall_parameters(px, py, nx, ny, sp):
    """A wall's ``sp`` of the kernels into ``sp``: the unit normal ``n / |n|``, the point and
    ``psi = atan2(-n_y, -n_x)``, the direction from the arm towards the wall (S1); False
    (``sp`` unusable) for a normal that is zero or not finite."""
    length = math.hypot(nx, ny)
    if not (length > 0.0 and length < math.inf):
        return False
    ux, uy = nx / length, ny / length
    sp[0], sp[1], sp[2], sp[3] = ux, uy, px, py
    sp[4] = math.atan2(-uy, -ux)
    return True


def surface_into(kind, px, py, nx, ny, cx, cy, R, branch, srf):
    """The surface as the n-joint kernels take it, into ``srf``: ``[kind, sp (5), branch]``
    (``sp`` of :func:`wall_parameters` or ``[cx, cy, R, 0, 0]``, ``branch`` -1 or +1);
    False for a wall whose normal is zero or not finite; raises ``ValueError`` for a kind
    that is neither :data:`WALL` nor :data:`CIRCLE`."""
    srf[0] = kind
    if kind == WALL:
        if not wall_parameters(px, py, nx, ny, srf[1:6]):
            return False
    elif kind == CIRCLE:
        srf[1], srf[2], srf[3], srf[4], srf[5] = cx, cy, R, 0.0, 0.0
    else:
        raise ValueError("unknown surface kind: not WALL (0) or CIRCLE (1)")
    srf[6] = -1.0 if branch < 0 else 1.0
    return True


def outside_text(c):
    """``c`` to 6 digits, or every digit where 6 would round it into [-1, 1] (a message that
    says cos = 1 is outside [-1, 1] contradicts itself)."""
    text = f"{c:.6g}"
    return repr(float(c)) if -1.0 <= float(text) <= 1.0 else text


def wrap_angle(angle):
    """``angle`` wrapped into ``[-pi, pi]``."""
    return angle - 2.0 * math.pi * round(angle / (2.0 * math.pi))


def closed_form_q2(a, kind, sp, branch, q1):
    """``(q2, c)``: the closed-form ``Omega(q1)`` of one constraint on the chosen branch
    (the module docstring), NaN with ``c`` outside ``[-1, 1]`` (out of reach) (R2)."""
    th = Px = Py = 0.0
    for k in range(q1.size):
        th += q1[k]
        Px += a[k] * math.cos(th)
        Py += a[k] * math.sin(th)
    psi, c = surface_closing_angle(kind, sp, Px, Py, a[a.size - 1])
    if not -1.0 <= c <= 1.0:
        return math.nan, c
    return wrap_angle(psi + branch * math.acos(c) - th), c


def two_joint_position(a1, a2, kind, sp, th1, q2):
    """Two joints on one surface, in floats: link vectors, tip, ``J`` and ``L2`` (R1, R3, A1-A3).

    Returns ``(c1, s1, c2, s2, x, y, gx, gy, J1, J2, L2)``: ``c_k = a_k cos theta_k``,
    ``s_k = a_k sin theta_k``, tip ``(x, y)``, ``grad phi = (gx, gy)`` there,
    ``J = [J1, J2] = grad phi^T J_tip`` and ``L = [1; L2]``, ``L2 = -J1 / J2``
    (not checked here: see :meth:`ConstrainedKinematics.two_joint_position`).
    """
    th2 = th1 + q2
    c1, s1, c2, s2 = a1 * math.cos(th1), a1 * math.sin(th1), a2 * math.cos(th2), a2 * math.sin(th2)
    x, y = c1 + c2, s1 + s2
    # J = grad phi^T J_tip, J_tip = [[-y, -s2], [x, c2]]
    gx, gy = surface_grad(kind, sp, x, y)
    J1, J2 = -gx * y + gy * x, -gx * s2 + gy * c2
    return c1, s1, c2, s2, x, y, gx, gy, J1, J2, (-J1 / J2 if J2 != 0.0 else math.inf)


#: ``|J2| < J2_SINGULAR * (sum of link lengths)``: singular contact (R3)
J2_SINGULAR = 1e-9


def regular_J2(J2, reach):
    """False where ``J2 = dphi/dq2`` (one constraint) is singular: ``|J2| < J2_SINGULAR``
    times the arm's reach (or NaN) (R3)."""
    return abs(J2) >= J2_SINGULAR * reach


def two_joint_J_L(a, kind, sp, q, J, L):
    """``J`` (1 x 2) and ``L = [1; L2]`` (2 x 1) at ``q`` into the given arrays, two joints
    on one surface (R1, R3); False where ``J2`` is singular (``L`` then unusable)."""
    r = two_joint_position(a[0], a[1], kind, sp, q[0], q[1])
    J[0, 0], J[0, 1] = r[8], r[9]
    L[0, 0], L[1, 0] = 1.0, r[10]
    return regular_J2(r[9], a[0] + a[1])


# -- n joints on one surface (m = 1), for the kernels of the plant and the controller --

def chain_J(a, kind, sp, q, th, c, s, Jt, J):
    """``J = grad phi^T J_tip`` (n) at ``q`` into ``J`` (R1), with the link angles and
    vectors into ``th``, ``c``, ``s`` and ``J_tip`` into ``Jt`` (A1, A3); returns the tip
    ``(x, y)`` and ``phi`` there (S1, S2)."""
    link_vectors_of(a, q, th, c, s)
    tip_jacobian_of(c, s, Jt)
    x = y = 0.0
    for k in range(q.size):
        x += c[k]
        y += s[k]
    gx, gy = surface_grad(kind, sp, x, y)
    for j in range(q.size):
        J[j] = gx * Jt[0, j] + gy * Jt[1, j]
    return x, y, surface_phi(kind, sp, x, y)


def chain_J_dot(kind, sp, x, y, c, s, Jt, dq, Jtd, dth, Jd):
    """``J' = (grad phi)'^T J_tip + grad phi^T J_tip'`` (n) along ``q'`` into ``Jd`` (R1),
    from :func:`chain_J`'s tip, link vectors and ``J_tip``; ``J_tip'`` into ``Jtd`` and the
    absolute rates ``theta'`` into ``dth`` (A3)."""
    n = dq.size
    xd = yd = 0.0
    for j in range(n):
        xd += Jt[0, j] * dq[j]
        yd += Jt[1, j] * dq[j]
    gdx, gdy = surface_grad_dot(kind, sp, x, y, xd, yd)
    gx, gy = surface_grad(kind, sp, x, y)
    acc = 0.0
    for j in range(n):
        acc += dq[j]
        dth[j] = acc
    tip_jacobian_dot_of(c, s, dth, Jtd)
    for j in range(n):
        Jd[j] = (gdx * Jt[0, j] + gdy * Jt[1, j]) + (gx * Jtd[0, j] + gy * Jtd[1, j])


def extended_jacobian(J, L):
    """``L = [I_p; -J2^-1 J1]`` (n x p) into ``L``, one constraint: ``J L = 0`` (R3)."""
    n, p = L.shape
    for i in range(p):
        for k in range(p):
            L[i, k] = 1.0 if i == k else 0.0
        L[p, i] = -(J[i] / J[p])


def extended_jacobian_dot(J, Jd, L, Ld):
    """``L' = [0; -J2^-1 J' L]`` (n x p) into ``Ld``, one constraint (R4)."""
    n, p = L.shape
    for i in range(p):
        for k in range(p):
            Ld[i, k] = 0.0
        acc = 0.0
        for k in range(n):
            acc += Jd[k] * L[k, i]
        Ld[p, i] = -(acc / J[p])


class Wall:
    """Straight wall through ``point`` with unit ``normal`` into free space.

    ``phi(x) = normal . (x - point)`` (S1). The benchmark's wall ``x = c``
    is ``Wall(point=(c, 0), normal=(-1, 0))``.
    """

    m = 1
    kind = WALL

    def __init__(self, point=(1.2, 0.0), normal=(-1.0, 0.0)):
        self.point = np.asarray(point, dtype=float)
        nrm = np.asarray(normal, dtype=float)
        self.sp = np.empty(5)
        if not wall_parameters(float(self.point[0]), float(self.point[1]), float(nrm[0]), float(nrm[1]), self.sp):
            raise ValueError(f"wall normal = {tuple(normal)}: must be a non-zero vector")
        self.normal = self.sp[:2].copy()
        self._grad = self.normal[None, :]
        self._zero = np.zeros((1, 2))

    def phi_x(self, x):
        """Signed distance from the wall, > 0 in free space (S1)."""
        return np.array([self.phi_xy(float(x[0]), float(x[1]))])

    def phi_xy(self, x, y):
        """:meth:`phi_x` at ``(x, y)`` as a float."""
        return surface_phi(WALL, self.sp, x, y)

    def grad_x(self, x):
        """``d phi / d x`` (1 x 2)."""
        return self._grad

    def grad_dot_x(self, x, xdot):
        """``d/dt (d phi/dx) = (Hess phi  x')^T``: zero for a plane."""
        return self._zero


class Circle:
    """Circle of ``radius`` about ``centre``; ``phi = |x - centre| - radius`` (S2)."""

    m = 1
    kind = CIRCLE

    def __init__(self, centre=(1.0, 0.2), radius=0.4):
        self.centre = np.asarray(centre, dtype=float)
        self.radius = float(radius)
        if not self.radius > 0:
            raise ValueError(f"circle radius = {radius!r}: must be > 0")
        self.sp = np.array([self.centre[0], self.centre[1], self.radius, 0.0, 0.0])

    def phi_x(self, x):
        """Distance from the circle, > 0 outside (S2)."""
        return np.array([self.phi_xy(float(x[0]), float(x[1]))])

    def phi_xy(self, x, y):
        """:meth:`phi_x` at ``(x, y)`` as a float: ``|x - centre| - radius`` (S2)."""
        return surface_phi(CIRCLE, self.sp, x, y)

    def grad_x(self, x):
        """``d phi / d x`` (1 x 2), the outward unit normal (S2)."""
        return np.array([surface_grad(CIRCLE, self.sp, float(x[0]), float(x[1]))])

    def grad_dot_x(self, x, xdot):
        """``d/dt (d phi/dx)`` along ``x'`` (1 x 2) (S2)."""
        return np.array([surface_grad_dot(CIRCLE, self.sp, float(x[0]), float(x[1]),
                                          float(xdot[0]), float(xdot[1]))])


def make_surface(params):
    """Build the surface named by ``params.surface`` from its parameters."""
    kind = params.surface
    if kind == "wall":
        return Wall((params.wall_x, params.wall_y), (params.wall_nx, params.wall_ny))
    if kind == "circle":
        return Circle((params.circle_x, params.circle_y), params.circle_R)
    raise ValueError(f"surface = {kind!r}: must be 'wall' or 'circle'")


class ConstraintTerms:
    """Constraint quantities at one configuration (R1-R4).

    Attributes
    ----------
    q, dq : ndarray (n,)
    x : ndarray (2,)
        Tip position.
    phi : ndarray (m,)
    J, J_dot : ndarray (m, n)
    L, L_dot : ndarray (n, p)
    """

    __slots__ = ("q", "dq", "x", "phi", "J", "J_dot", "L", "L_dot")


class ConstrainedKinematics:
    """Joint-space constraint ``phi(q) = 0`` of a planar chain on a surface.

    Parameters
    ----------
    kinematics : PlanarKinematics
    surface : Wall or Circle
    branch : {-1, +1}
        Elbow branch of ``Omega`` (see the module docstring).
    """

    newton_tol = 1e-13
    newton_maxiter = 30

    def __init__(self, kinematics: PlanarKinematics, surface, branch=-1):
        self.kin = kinematics
        self.surface = surface
        self.branch = -1.0 if branch < 0 else 1.0
        self.n = kinematics.n
        self.m = surface.m
        self.p = self.n - self.m
        if self.p < 1:
            raise ValueError(f"n = {self.n} joints leave no free coordinate for m = {self.m}")
        self._scale = float(np.sum(kinematics.a))
        self.a = np.array(kinematics.a, dtype=float)
        self._two = self.n == 2 and self.m == 1
        #: one constraint of a kernel surface (a Wall or a Circle): the n-joint kernels apply
        self._kernel_surface = self.m == 1 and getattr(surface, "kind", None) in (WALL, CIRCLE)
        self._eye_p = np.eye(self.p)
        self._zeros_pp = np.zeros((self.p, self.p))

    # -- phi, J, J' -------------------------------------------------------
    def phi(self, q):
        """Signed distance ``phi(q) = phi(x(q))`` (m,) (S1, S2)."""
        return self.surface.phi_x(self.kin.forward_kinematics(q))

    def J(self, q):
        """Constraint Jacobian ``J = dphi/dq = grad phi^T J_tip`` (m x n) (R1, :func:`chain_J`)."""
        if self._kernel_surface:
            return self.terms(q, with_L=False).J if not self._two else self._terms_two_joint(q, False).J
        x = self.kin.forward_kinematics(q)
        return self.surface.grad_x(x) @ self.kin.tip_jacobian(q)

    def J_and_J_dot(self, q, dq):
        """``J`` and ``J' = dJ/dt`` (R1)."""
        t = self.terms(q, dq, with_L=False)
        return t.J, t.J_dot

    def terms(self, q, dq=None, dq1=None, with_L=True):
        """:class:`ConstraintTerms` at ``q`` from one pass of the tip kinematics.

        Give ``dq`` (full joint velocity) or ``dq1`` (tangential velocity, then
        ``dq = L dq1``) to get ``J_dot`` and ``L_dot`` too.
        """
        if self._two and dq is None and dq1 is None:
            return self._terms_two_joint(q, with_L)
        if not self._kernel_surface:
            return self._terms_any_surface(q, dq, dq1, with_L)
        srf, n = self.surface, self.n
        q = np.ascontiguousarray(q, dtype=float)
        th, c, s, Jt, Jrow = np.empty(n), np.empty(n), np.empty(n), np.empty((2, n)), np.empty(n)
        x, y, phi = chain_J(self.a, srf.kind, srf.sp, q, th, c, s, Jt, Jrow)
        t = ConstraintTerms()
        t.q, t.x = q, np.array([x, y])
        t.J = J = Jrow.reshape(1, n)
        t.phi = np.array([phi])
        if with_L or dq1 is not None:
            t.L = self.L(J, q)
        if dq1 is not None:
            dq = t.L @ np.asarray(dq1, dtype=float)
        t.dq = dq
        if dq is not None:
            Jd = np.empty(n)
            chain_J_dot(srf.kind, srf.sp, x, y, c, s, Jt, np.ascontiguousarray(dq, dtype=float),
                        np.empty((2, n)), np.empty(n), Jd)
            t.J_dot = Jd.reshape(1, n)
            if with_L:
                t.L_dot = self.L_dot(J, t.J_dot, t.L)
        return t

    def _terms_any_surface(self, q, dq, dq1, with_L):
        """:meth:`terms` for a surface object of any number of constraints that is not one
        of the kernels' (:data:`WALL`, :data:`CIRCLE`): through its ``phi_x``, ``grad_x``
        and ``grad_dot_x``."""
        kin, srf = self.kin, self.surface
        c, s = kin.link_vectors(q)
        x = np.array([c.sum(), s.sum()])
        Jt = kin.tip_jacobian(q)
        gr = srf.grad_x(x)
        t = ConstraintTerms()
        t.q, t.x = q, x
        t.J = J = gr @ Jt
        t.phi = srf.phi_x(x)
        if with_L or dq1 is not None:
            t.L = self.L(J, q)
        if dq1 is not None:
            dq = t.L @ dq1
        t.dq = dq
        if dq is not None:
            xd = Jt @ dq
            t.J_dot = srf.grad_dot_x(x, xd) @ Jt + gr @ kin.tip_jacobian_dot(c, s, dq)
            if with_L:
                t.L_dot = self.L_dot(J, t.J_dot, t.L)
        return t

    def two_joint_position(self, th1, q2, with_L=True):
        """:func:`two_joint_position` of this arm and surface, with ``J2`` checked (R1, R3).

        Returns ``(c1, s1, c2, s2, x, y, gx, gy, J1, J2, L2)`` (``L2`` None
        without ``with_L``). Shared by :meth:`terms` and the plant's
        :meth:`~plant_models.contact.RigidContact.terms_two_joint`.
        """
        srf = self.surface
        *head, J2, L2 = two_joint_position(self.a[0], self.a[1], srf.kind, srf.sp, th1, q2)
        if not with_L:
            return (*head, J2, None)
        self.check_J2_two_joint(J2, th1, q2)
        return (*head, J2, L2)

    def check_J2_two_joint(self, J2, th1, q2):
        """Raise :class:`SingularContactError` if ``|J2|`` is below ``J2_SINGULAR`` times the arm's reach."""
        if not regular_J2(J2, self._scale):
            self._check_J2(np.array([[J2]]), np.array([th1, q2]))

    def _terms_two_joint(self, q, with_L):
        """:meth:`terms` at a position only, two joints on one surface, in floats (R1, R3)."""
        *_, x, y, _, _, J1, J2, L2 = self.two_joint_position(float(q[0]), float(q[1]), with_L)
        t = ConstraintTerms()
        t.q, t.dq, t.x = q, None, np.array([x, y])
        t.J = np.array([[J1, J2]])
        t.phi = np.array([self.surface.phi_xy(x, y)])
        if with_L:
            t.L = np.array([[1.0], [L2]])
        return t

    # -- reduced coordinates ---------------------------------------------
    def _check_J2(self, J2, q):
        if self.m == 1:
            if regular_J2(float(J2[0, 0]), self._scale):
                return
            why = "the last link is tangent to the surface"
        else:
            cond = np.linalg.cond(J2)
            if not cond > 1e12:
                return
            why = f"cond(J2) = {cond:.3g} > 1e12: the constraints do not fix the last {self.m} joints"
        raise SingularContactError(
            f"J2 = dphi/dq2 is singular at q = {np.array2string(np.asarray(q), precision=6)} ({why})")

    def L(self, J, q=None):
        """Extended Jacobian ``L = [I_p; -J2^-1 J1]`` (n x p), ``J L = 0`` (R3,
        :func:`extended_jacobian`)."""
        self._check_J2(J[:, self.p:], q if q is not None else [])
        if self.m != 1:
            return np.concatenate((self._eye_p, -solve(J[:, self.p:], J[:, :self.p])))
        L = np.empty((self.n, self.p))
        extended_jacobian(np.ascontiguousarray(J[0], dtype=float), L)
        return L

    def L_dot(self, J, J_dot, L):
        """``L' = [0; -J2^-1 J' L]`` (R4, :func:`extended_jacobian_dot`)."""
        if self.m != 1:
            return np.concatenate((self._zeros_pp, -solve(J[:, self.p:], J_dot @ L)))
        Ld = np.empty((self.n, self.p))
        extended_jacobian_dot(np.ascontiguousarray(J[0], dtype=float), np.ascontiguousarray(J_dot[0], dtype=float),
                              np.ascontiguousarray(L, dtype=float), Ld)
        return Ld

    def closed_form_q2(self, q1):
        """Closed-form ``Omega(q1)`` for one constraint (see the module docstring)."""
        return np.array([self.closed_form_q2_scalar(q1)])

    def closed_form_q2_scalar(self, q1):
        """:meth:`closed_form_q2` as a float (:func:`closed_form_q2`), or the reason it has none."""
        srf = self.surface
        q2, c = closed_form_q2(self.a, srf.kind, srf.sp, self.branch, np.asarray(q1, dtype=float))
        if math.isnan(c):
            raise UnreachableError("the last joint sits at the circle's centre")
        if math.isnan(q2):
            raise UnreachableError(
                f"q1 = {np.array2string(np.asarray(q1, dtype=float), precision=6)}: the surface is out of reach"
                f" of the last link (cos = {outside_text(c)} outside [-1, 1])")
        return q2

    def Omega(self, q1, guess=None):
        """Solve ``phi(q1, q2) = 0`` for ``q2 = Omega(q1)`` (R2).

        Without a guess: the closed form of the chosen branch (one
        constraint), exact to round-off. With ``guess`` (the previous
        solution, to stay on its branch): Newton's method from it.
        ``J2`` is checked where the solution is used (:meth:`L`).

        Raises
        ------
        UnreachableError
            No solution (the surface is out of reach, or Newton diverges).
        SingularContactError
            ``J2`` is singular on the way.
        """
        q1 = np.asarray(q1, dtype=float)
        if q1.shape != (self.p,):
            raise ValueError(f"q1 has shape {q1.shape}, expected ({self.p},)")
        if guess is None:
            if self.m != 1:
                raise ConstraintError("Omega needs a guess for more than one constraint")
            # exact up to round-off: no Newton step needed
            return self.closed_form_q2(q1)
        q = np.concatenate([q1, np.array(guess, dtype=float)])
        tol = self.newton_tol * self._scale
        for _ in range(self.newton_maxiter):
            ph = self.phi(q)
            if np.max(np.abs(ph)) <= tol:
                return q[self.p:]
            J2 = self.J(q)[:, self.p:]
            self._check_J2(J2, q)
            q[self.p:] -= solve(J2, ph)
        raise UnreachableError(
            f"q1 = {np.array2string(q1, precision=6)}: Newton found no point on the surface"
            f" (|phi| = {np.max(np.abs(self.phi(q))):.3g} after {self.newton_maxiter} iterations)")

    def full_state(self, q1, dq1, guess=None):
        """``q = [q1; Omega(q1)]`` and ``q' = L q1'`` (R2, R3)."""
        q2 = self.Omega(q1, guess)
        q = np.concatenate([np.asarray(q1, dtype=float), q2])
        L = self.L(self.J(q), q)
        if not self._kernel_surface:
            return q, L @ np.asarray(dq1, dtype=float)
        dq = np.zeros(self.n)                 # L q1' summed in order, as the native start does
        for i in range(self.n):
            for k in range(self.p):
                dq[i] += L[i, k] * float(np.asarray(dq1, dtype=float)[k])
        return q, dq


compile_kernels(globals(), ["wall_parameters", "surface_into", "surface_phi", "surface_grad", "surface_grad_dot", "surface_closing_angle",
                            "wrap_angle", "closed_form_q2", "two_joint_position", "regular_J2",
                            "two_joint_J_L", "chain_J", "chain_J_dot", "extended_jacobian", "extended_jacobian_dot"])
