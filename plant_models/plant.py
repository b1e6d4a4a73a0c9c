"""The constrained arm as one plant: arm + surface + contact + force sensor.

This is the numerical core behind the ``ConstrainedArm`` FMU and the plant
half of the monolithic reference. State layout (``docs/theory.md``, section
"Plant state")::

    rigid:      x = [q1 (p), q1' (p), lambda_m (m)]
    compliant:  x = [q  (n), q'  (n), lambda_m (m)]

``lambda_m`` is the force sensor's state (unused when ``sensor_tau = 0``).
"""

from __future__ import annotations

import numpy as np

from .arm import PlanarArm, PlanarKinematics
from .contact import CompliantContact, ForceSensor, RigidContact, RigidTerms2
from .parameters import Param, ParameterSet, branch_check, sizes_for
from .surfaces import ConstrainedKinematics, make_surface

__all__ = ["GEOMETRY", "ARM_DYNAMICS", "PlantParameters", "ConstrainedArmPlant",
           "make_kinematics"]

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

