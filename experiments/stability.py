"""Predicting the co-simulation's stability limit from the linearized force loop.

``docs/theory.md``, section "Stability of the coupled force loop". The fast
loop of the coupled system is the normal direction: the controller's force
feedback ``+K_f J^T lambda_m`` is held over each communication step (zero-order
hold; with the project's Gauss-Seidel order the plant steps with the torque
computed from the measurement at ``t_k``), and acts on the normal dynamics:

rigid contact, sensor T_s
    ``lambda_true = c - u`` (since ``B J^T = -I``), ``T_s lambda_m' = lambda_true - lambda_m``
compliant wall k_e, d_e, normal mass m_n = 1 / (J M^-1 J^T)
    ``m_n delta'' = -(k_e delta + d_e delta') - u``, ``lambda = k_e delta + d_e delta'``,
    with the sensor as above or ideal (``y = lambda``)
rigid contact, ideal sensing
    algebraic: solved at each point there is no loop left; broken by a
    one-step delay it is ``lambda_{k+1} = c - K_f lambda_k``: spectral radius ``K_f``.

with ``u_k = K_f y_k`` (``y`` the measured force). The continuous part is
discretized exactly (ZOH, :func:`zoh`: python-control's ``c2d`` to the bit), the loop closed with
the sampled feedback, and the limit is the step where the spectral radius of
the closed-loop transition matrix crosses 1.

The tangential loop (PD on ``L r``, the weights) is much slower and is left
out; so is the normal mass's variation along the path (the worst case over the
reference's range is taken).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

__all__ = ["ForceLoop", "zoh", "spectral_radius", "stability_limit", "normal_mass", "force_loop_for"]


@dataclass
class ForceLoop:
    """The linearized normal-direction loop of one configuration."""

    Kf: float
    contact: str = "rigid"          # rigid or compliant
    sensor_tau: float = 0.02        # 0: ideal sensing
    k_env: float = 1e4
    d_env: float = 100.0
    m_n: float = 1.0
    delay: bool = False             # loop broken by a one-step delay (naive master)

    def continuous(self):
        """``(A, B, C)`` of the plant side, input ``u``, output the measured force."""
        Ts = self.sensor_tau
        if self.contact == "rigid":
            if Ts <= 0:
                return None          # algebraic
            return np.array([[-1.0 / Ts]]), np.array([[-1.0 / Ts]]), np.array([[1.0]])
        k, d, m = self.k_env, self.d_env, self.m_n
        A = np.array([[0.0, 1.0], [-k / m, -d / m]])
        B = np.array([[0.0], [-1.0 / m]])
        C = np.array([[k, d]])
        if Ts <= 0:
            return A, B, C
        A3 = np.zeros((3, 3))
        A3[:2, :2] = A
        A3[2, :2] = C[0] / Ts
        A3[2, 2] = -1.0 / Ts
        return A3, np.vstack([B, [[0.0]]]), np.array([[0.0, 0.0, 1.0]])


def zoh(A, B, h):
    """``(Phi, Gam)``: the exact zero-order-hold discretization of ``x' = A x + B u`` at
    step ``h``, ``expm(h [[A, B], [0, 0]])``'s upper rows, the computation of
    ``scipy.signal.cont2discrete(..., method="zoh")`` (which python-control's ``c2d``
    calls), to the bit, without building two python-control systems around it: those
    took most of a study run's prediction, 45 % of a Dask worker's time."""
    from scipy.linalg import expm

    n, m = A.shape[0], B.shape[1]
    em = np.vstack((np.hstack((A, B)), np.hstack((np.zeros((m, n)), np.zeros((m, m))))))
    ms = expm(h * em)[:n, :]
    return ms[:, :n], ms[:, n:]


def spectral_radius(loop: ForceLoop, h: float) -> float:
    """Spectral radius of the sampled closed loop at communication step ``h``."""
    cont = loop.continuous()
    if cont is None:                 # rigid contact, ideal sensing: algebraic loop
        return abs(loop.Kf) if loop.delay else 0.0
    A, B, C = cont
    Phi, Gam = zoh(A, B, h)
    if loop.delay:                   # u_k = K_f y_{k-1}: one more state
        n = Phi.shape[0]
        M = np.zeros((n + 1, n + 1))
        M[:n, :n] = Phi
        M[:n, n:] = Gam * loop.Kf
        M[n, :n] = C[0]
        return float(max(abs(np.linalg.eigvals(M))))
    return float(max(abs(np.linalg.eigvals(Phi + Gam @ (loop.Kf * C)))))


def stability_limit(loop: ForceLoop, h_min=1e-6, h_max=1.0, rtol=1e-4) -> float:
    """Largest stable step: ``inf`` if stable up to ``h_max``, 0 if unstable at ``h_min``."""
    if spectral_radius(loop, h_max) < 1.0:
        return math.inf
    if spectral_radius(loop, h_min) >= 1.0:
        return 0.0
    lo, hi = h_min, h_max
    while hi / lo > 1.0 + rtol:
        mid = math.sqrt(lo * hi)
        if spectral_radius(loop, mid) < 1.0:
            lo = mid
        else:
            hi = mid
    return lo


def normal_mass(plant_params, q1_values) -> float:
    """Smallest ``m_n = 1 / (J M^-1 J^T)`` over the given free coordinates (worst case)."""
    from plant_models.plant import ConstrainedArmPlant
    plant = ConstrainedArmPlant(plant_params.copy().update({"contact": "rigid"}))
    out = math.inf
    for q1 in np.atleast_2d(q1_values):
        q, _ = plant.kin.full_state(q1, np.zeros(plant.p))
        J = plant.kin.J(q)
        Minv_JT = np.linalg.solve(plant.arm.M(q), J.T)
        out = min(out, 1.0 / float((J @ Minv_JT)[0, 0]))
    return out


def force_loop_for(scenario, ideal: bool, delay: bool = False) -> ForceLoop:
    """The :class:`ForceLoop` of a scenario (``experiments.scenarios.Scenario``)."""
    P, C = scenario.plant, scenario.ctrl
    t = np.linspace(0.0, 2 * math.pi / np.min(C.q1_omega), 25)
    q1d = C.q1_offset[None, :] + C.q1_amplitude[None, :] * np.sin(C.q1_omega[None, :] * t[:, None])
    m_n = normal_mass(P, q1d) if P.contact == "compliant" else 1.0
    return ForceLoop(Kf=C.Kf, contact=P.contact, sensor_tau=0.0 if ideal else P.sensor_tau,
                     k_env=P.k_env, d_env=P.d_env, m_n=m_n, delay=delay)
