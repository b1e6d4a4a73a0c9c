"""The constrained arm as one plant: arm + surface + contact + force sensor.

This is the numerical core behind the ``ConstrainedArm`` FMU and the plant
half of the monolithic reference. State layout (``docs/theory.md``, section
"Plant state")::

    rigid:      x = [q1 (p), q1' (p), lambda_m (m)]
    compliant:  x = [q  (n), q'  (n), lambda_m (m)]

``lambda_m`` is the force sensor's state (unused when ``sensor_tau = 0``).
"""

from __future__ import annotations

import math

import numpy as np

from .accel import carray, compile_kernels, native
from .arm import PlanarArm, PlanarKinematics, arm_constants_into
from .contact import (
    CFG_COMPLIANT,
    CFG_D_ENV,
    CFG_K_ENV,
    CFG_MAX_SUBSTEP,
    CFG_N,
    CFG_NX,
    CFG_T_S,
    OK,
    SINGULAR,
    CompliantContact,
    ForceSensor,
    RigidContact,
    RigidTerms2,
    _rigid_at_state,
    config_parts,
    config_size,
    rigid_state_work,
    two_joint_constants,
)
from .parameters import Param, ParameterSet, branch_check, sizes_for
from .surfaces import (
    ConstrainedKinematics,
    chain_J,
    closed_form_q2,
    extended_jacobian,
    make_surface,
    regular_J2,
    surface_into,
)

__all__ = ["GEOMETRY", "ARM_DYNAMICS", "PlantParameters", "ConstrainedArmPlant",
           "make_kinematics", "plant_configure", "START_OK", "START_NORMAL", "START_OUT_OF_REACH",
           "START_SINGULAR", "START_CENTRE"]

#: Kinematics and surface: shared by the plant and the controller (same names).
GEOMETRY = (
    Param("a", 1.0, "n", check="positive", unit="m", description="link lengths"),
    Param("surface", "wall", kind="string", choices=("wall", "circle"),
          description="constraint surface: 'wall' or 'circle'"),
    Param("wall_x", 1.2, unit="m", description="a point of the wall, x", active=("surface", ("wall",))),
    Param("wall_y", 0.0, unit="m", description="a point of the wall, y", active=("surface", ("wall",))),
    Param("wall_nx", -1.0, description="wall normal into free space, x component", active=("surface", ("wall",))),
    Param("wall_ny", 0.0, description="wall normal into free space, y component", active=("surface", ("wall",))),
    Param("circle_x", 1.0, unit="m", description="circle centre, x", active=("surface", ("circle",))),
    Param("circle_y", 0.2, unit="m", description="circle centre, y", active=("surface", ("circle",))),
    Param("circle_R", 0.4, check="positive", unit="m", description="circle radius", active=("surface", ("circle",))),
    Param("branch", -1.0, check=branch_check,
          description="elbow branch of Omega: -1 last link clockwise from the surface direction"),
)

#: Arm dynamics (the controller's computed-torque baseline needs them too).
ARM_DYNAMICS = (
    Param("m", 1.0, "n", check="positive", unit="kg", description="tip masses"),
    Param("g", 9.8, unit="m/s2", description="gravity along -y"),
    Param("Fv", 0.5, check="nonnegative", unit="N.m.s/rad", description="viscous friction"),
    Param("Fc", 0.5, check="nonnegative", unit="N.m", description="Coulomb friction"),
    Param("Fc_eps", 0.05, check="positive", unit="rad/s", description="Coulomb smoothing"),
)


class PlantParameters(ParameterSet):
    """Parameters of the constrained arm (names of the ``ConstrainedArm`` FMU)."""

    component = "plant"
    declarations = ARM_DYNAMICS + GEOMETRY + (
        Param("contact", "rigid", kind="string", choices=("rigid", "compliant"),
              description="rigid reduced model or compliant spring-damper surface"),
        Param("k_env", 1e4, check="positive", unit="N/m", description="surface stiffness", active=("contact", ("compliant",))),
        Param("d_env", 100.0, check="nonnegative", unit="N.s/m", description="surface damping", active=("contact", ("compliant",))),
        Param("sensor_tau", 0.02, check="nonnegative", unit="s",
              description="force-sensor time constant (0: ideal sensor)"),
        Param("q1_start", 1.1, "p", unit="rad", description="initial free joint angles"),
        Param("dq1_start", 0.0, "p", unit="rad/s", description="initial free joint velocities"),
        Param("lambda_start", 0.0, "m", unit="N", description="initial force-sensor output"),
    )

    def __init__(self, n: int = 2, **values):
        super().__init__(sizes_for(n), **values)


def make_kinematics(params) -> ConstrainedKinematics:
    """Constraint kinematics from the ``GEOMETRY`` parameters."""
    return ConstrainedKinematics(PlanarKinematics(params.a), make_surface(params), params.branch)


class ConstrainedArmPlant:
    """Arm on a surface with contact and sensor models (P1, R5-R7, C1, C2).

    Parameters
    ----------
    params : PlantParameters
        Validated on construction (raises ``ParameterError`` naming the value).
    """

    def __init__(self, params: PlantParameters):
        params.validate()
        self.params = params
        self.arm = PlanarArm(params.m, params.a, params.g, params.Fv, params.Fc, params.Fc_eps)
        self.kin = ConstrainedKinematics(self.arm, make_surface(params), params.branch)
        self.n, self.m, self.p = self.kin.n, self.kin.m, self.kin.p
        self.rigid = params.contact == "rigid"
        if self.rigid:
            self.contact = RigidContact(self.arm, self.kin)
            self.nc = self.p
        else:
            self.contact = CompliantContact(self.arm, self.kin, params.k_env, params.d_env)
            self.nc = self.n
        self.sensor = ForceSensor(params.sensor_tau)
        self.nx = 2 * self.nc + self.m
        self._q2 = None  # last Omega solution: Newton follows the branch

    # -- state ----------------------------------------------------------
    def initial_state(self):
        """``x0`` from ``q1_start``, ``dq1_start`` with ``q2 = Omega(q1)``."""
        P = self.params
        q1 = np.array(P.q1_start, dtype=float)
        dq1 = np.array(P.dq1_start, dtype=float)
        if self.rigid:
            self._q2 = self.kin.Omega(q1)
            coords = np.concatenate([q1, dq1])
        else:
            q, dq = self.kin.full_state(q1, dq1)
            self._q2 = q[self.p:]
            coords = np.concatenate([q, dq])
        x0 = np.concatenate([coords, np.array(P.lambda_start, dtype=float)])
        self.terms(x0)      # a singular contact configuration is reported here, not later
        return x0

    def split(self, x):
        nc = self.nc
        return x[:nc], x[nc:2 * nc], x[2 * nc:]

    def terms(self, x, tau_d=0.0):
        """Model terms at state ``x`` (``RigidTerms`` or ``CompliantTerms``)."""
        c, dc, _ = self.split(x)
        if self.rigid:
            # one constraint: closed form on the chosen branch; else follow the last solution
            guess = None if self.m == 1 else self._q2
            t = self.contact.terms(c, dc, tau_d, guess)
            self._q2 = t.q[self.p:]
            return t
        return self.contact.terms(c, dc, tau_d)

    def derivative(self, x, terms, tau, lam_true=None):
        """``x'`` given the torque ``tau`` (and ``lambda_true`` if known)."""
        if lam_true is None and type(terms) is RigidTerms2 and not self.sensor.ideal:
            # two joints, one surface, a sensor: [q1', q1'', (lambda - lambda_m) / T_s] in floats
            acc, lam = terms.accel_and_lambda(tau)
            return np.array([float(x[1]), acc, self.sensor.rate(float(x[2]), lam)])
        _, dc, lam_m = self.split(x)
        if lam_true is None:
            lam_true = terms.lambda_true(tau)
        acc = terms.ddq1(tau) if self.rigid else terms.ddq(tau)
        return np.concatenate([dc, acc, self.sensor.derivative(lam_m, lam_true)])

    def measured_force(self, x, lam_true):
        """The sensor's output: its state, or ``lambda_true`` when ideal."""
        return lam_true if self.sensor.ideal else self.split(x)[2]



# -- the plant FMU's configuration and start as a native entry point ---------------------
#: the statuses of :func:`plant_configure` (and of the controller's configuration)
START_OK, START_NORMAL, START_OUT_OF_REACH, START_SINGULAR, START_CENTRE = 0, 1, 2, 3, 4
_PI = {d.name: i for i, d in enumerate(PlantParameters.declarations)}
_P_M, _P_G, _P_FV, _P_FC, _P_EPS, _P_A = _PI["m"], _PI["g"], _PI["Fv"], _PI["Fc"], _PI["Fc_eps"], _PI["a"]
_P_SURFACE, _P_WX, _P_WY, _P_WNX, _P_WNY = _PI["surface"], _PI["wall_x"], _PI["wall_y"], _PI["wall_nx"], _PI["wall_ny"]
_P_CX, _P_CY, _P_CR, _P_BRANCH = _PI["circle_x"], _PI["circle_y"], _PI["circle_R"], _PI["branch"]
_P_CONTACT, _P_KENV, _P_DENV, _P_TS = _PI["contact"], _PI["k_env"], _PI["d_env"], _PI["sensor_tau"]
_P_Q1, _P_DQ1, _P_LAM = _PI["q1_start"], _PI["dq1_start"], _PI["lambda_start"]
#: the head of the layout of :func:`plant_configure`: ``n, number of declarations``
LAYOUT_HEAD = 2
#: the arrays of ``ptrs`` of the configuration kernels (:func:`plant_configure`,
#: :func:`fmu_controller.law.controller_configure`), by slot: the parameter vector, its
#: layout, the kernels' ``cfg``, the start state, then the plant's ``info`` or the
#: controller's reference and ``lambda_d`` (the C layer fills them by these names: nnhfc_layout.h)
CONFIGURE_PTRS = ("PARAMS", "LAYOUT", "CFG", "STATE", "INFO", "REF", "LAMBDA_D")
C_PARAMS, C_LAYOUT, C_CFG, C_STATE, C_INFO, C_REF, C_LAMBDA_D = 0, 1, 2, 3, 4, 4, 5
#: the statuses of the configuration kernels by name (C words each one's message)
STARTS = {"START_OK": START_OK, "START_NORMAL": START_NORMAL, "START_OUT_OF_REACH": START_OUT_OF_REACH,
          "START_SINGULAR": START_SINGULAR, "START_CENTRE": START_CENTRE}


def _start_full_state(a, kind, sp, branch, q1, dq1, q, dq, info):
    """``q = [q1; Omega(q1)]`` and ``q' = L q1'`` into ``q``, ``dq`` (R2, R3), one constraint;
    a :data:`START_OK`-style status, with the closed form's ``c`` or ``q`` in ``info``."""
    n = a.size
    p = n - 1
    q2, c = closed_form_q2(a, kind, sp, branch, q1)
    if math.isnan(c):
        return START_CENTRE
    if math.isnan(q2):
        info[0] = c
        return START_OUT_OF_REACH
    for k in range(p):
        q[k] = q1[k]
    q[p] = q2
    th, cc, ss, Jt, J = np.empty(n), np.empty(n), np.empty(n), np.empty((2, n)), np.empty(n)
    chain_J(a, kind, sp, q, th, cc, ss, Jt, J)
    reach = 0.0
    for k in range(n):
        reach += a[k]
    if not regular_J2(J[p], reach):
        return START_SINGULAR
    L = np.empty((n, p))
    extended_jacobian(J, L)
    for i in range(n):
        acc = 0.0
        for k in range(p):
            acc += L[i, k] * dq1[k]
        dq[i] = acc
    return START_OK


def plant_configure(t, h, ptrs):
    """The plant FMU's configuration and start (``ptrs``: the parameter vector
    (:meth:`~plant_models.parameters.ParameterSet.vector`, then ``max_substep``), its layout
    ``[n, number of declarations, offsets (ParameterSet.layout), offset of max_substep]``,
    then the outputs ``cfg`` (:func:`~plant_models.contact.native_config`), ``x0`` and
    ``info`` (n + 1)): what :class:`ConstrainedArmPlant` and the FMU adapter compute from the
    same parameters, as the native FMU's one call at initialization. Returns
    :data:`START_OK`, or why the start is refused (the wall's normal, the surface out of
    reach with ``c`` in ``info[0]``, a singular ``J2`` at ``q`` in ``info[:n]``, the last
    joint at the circle's centre); the parameters are checked before it is called."""
    head = carray(ptrs[C_LAYOUT], LAYOUT_HEAD)
    n, nd = int(head[0]), int(head[1])
    lay = carray(ptrs[C_LAYOUT], LAYOUT_HEAD + nd + 1)
    P = carray(ptrs[C_PARAMS], int(lay[LAYOUT_HEAD + nd]) + 1)
    off = lay[LAYOUT_HEAD:]
    p = n - 1
    info = carray(ptrs[C_INFO], n + 1)
    compliant = P[int(off[_P_CONTACT])] == 1.0
    nx = 2 * n + 1 if compliant else 2 * p + 1
    cfg = carray(ptrs[C_CFG], config_size(n))
    x0 = carray(ptrs[C_STATE], nx)
    cfg[CFG_COMPLIANT], cfg[CFG_N], cfg[CFG_NX] = 1.0 if compliant else 0.0, n, nx
    cfg[CFG_MAX_SUBSTEP] = P[int(lay[LAYOUT_HEAD + nd])]
    cfg[CFG_K_ENV], cfg[CFG_D_ENV], cfg[CFG_T_S] = P[int(off[_P_KENV])], P[int(off[_P_DENV])], P[int(off[_P_TS])]
    k, srf, arm = config_parts(cfg)
    if not surface_into(P[int(off[_P_SURFACE])], P[int(off[_P_WX])], P[int(off[_P_WY])], P[int(off[_P_WNX])],
                        P[int(off[_P_WNY])], P[int(off[_P_CX])], P[int(off[_P_CY])], P[int(off[_P_CR])],
                        P[int(off[_P_BRANCH])], srf):
        return START_NORMAL
    a, m = P[int(off[_P_A]):int(off[_P_A]) + n], P[int(off[_P_M]):int(off[_P_M]) + n]
    g, Fv, Fc, eps = P[int(off[_P_G])], P[int(off[_P_FV])], P[int(off[_P_FC])], P[int(off[_P_EPS])]
    arm_constants_into(a, m, g, Fv, Fc, eps, arm)
    k[:] = 0.0
    if not compliant and n == 2:
        two_joint_constants(a, m, g, Fv, Fc, eps, srf, k)
    q1 = P[int(off[_P_Q1]):int(off[_P_Q1]) + p]
    dq1 = P[int(off[_P_DQ1]):int(off[_P_DQ1]) + p]
    lam = P[int(off[_P_LAM])]
    q, dq = np.empty(n), np.empty(n)
    status = _start_full_state(a, int(srf[0]), srf[1:6], srf[6], q1, dq1, q, dq, info)
    if status == START_SINGULAR:
        info[:n] = q
    if status != START_OK:
        return status
    if compliant:
        x0[:n] = q
        x0[n:2 * n] = dq
        x0[2 * n] = lam
        return START_OK
    x0[:p] = q1
    x0[p:2 * p] = dq1
    x0[2 * p] = lam
    st = _rigid_at_state(arm, srf, x0, np.zeros(n), np.empty(rigid_state_work(n)))[0]
    if st == SINGULAR:
        info[:n] = q
        return START_SINGULAR
    return START_OK if st == OK else START_OUT_OF_REACH


def plant_layout(params, n_max_substep_offset=None):
    """The layout :func:`plant_configure` reads ``params.vector()`` (then ``max_substep``) with."""
    lay = params.layout()
    return np.concatenate([[params.sizes["n"], lay.size], lay, [params.vector().size]])


compile_kernels(globals(), ["_start_full_state"])
plant_configure = native(plant_configure)
