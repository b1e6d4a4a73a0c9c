"""The monolithic reference: plant, controller and weights as one ODE.

``docs/theory.md``, section "Monolithic reference". The state is
``[x_plant, x_ctrl]``; the controller is continuous in time, and in rigid
contact with ideal sensing (``sensor_tau = 0``) the tau <-> lambda loop is
solved exactly at each evaluation: with ``lambda = lambda0 + B tau`` (plant,
R7) and ``tau = tau0 + T lambda`` (law, K3),

    (I - B T) lambda = lambda0 + B tau0        (loop, eq. L1).

The same core functions (``ConstrainedArmPlant``, ``NNHybridLaw``) serve the
FMUs; nothing here re-implements a formula.
"""

from __future__ import annotations

import math

import numpy as np
from scipy.integrate import solve_ivp

from fmu_controller.law import NNHybridLaw
from plant_models.plant import ConstrainedArmPlant

from .results import Results
from .scenarios import Scenario

__all__ = ["MonolithicSystem", "simulate_reference", "solve_loop"]


def solve_loop(lam0, B, tau0, T):
    """Exact solution of the affine tau <-> lambda loop (L1).

    Returns ``lambda`` with ``lambda = lam0 + B (tau0 + T lambda)``.
    """
    m = lam0.size
    return np.linalg.solve(np.eye(m) - B @ T, lam0 + B @ tau0)


class MonolithicSystem:
    """Closed loop of :class:`ConstrainedArmPlant` and :class:`NNHybridLaw`."""

    def __init__(self, scenario: Scenario):
        scenario.validate()
        self.scenario = scenario
        self.plant = ConstrainedArmPlant(scenario.plant)
        self.law = NNHybridLaw(scenario.ctrl)
        if (self.plant.n, self.plant.m) != (self.law.n, self.law.m):
            raise ValueError("plant and controller sizes differ")
        self.np = self.plant.nx

    def initial_state(self):
        return np.concatenate([self.plant.initial_state(), self.law.initial_state()])

    def evaluate(self, t, x, derivative=True):
        """All signals at ``(t, x)``: returns ``(dx, signals)`` (``dx`` is None
        without ``derivative``: sampling needs only the signals)."""
        plant, law = self.plant, self.law
        xp, xc = x[:self.np], x[self.np:]
        pt = plant.terms(xp)
        q, dq = pt.q, pt.dq
        ref = law.reference(t)
        lt = law.terms(ref, q, dq, xc)
        if plant.sensor.ideal:
            if plant.rigid:
                lam0, B = pt.lambda_affine()
                lam_true = solve_loop(lam0, B, lt.tau0, lt.T)
            else:
                lam_true = pt.lam
            lam_m = lam_true
            tau = lt.tau(lam_m)
        else:
            lam_m = plant.split(xp)[2]
            tau = lt.tau(lam_m)
            lam_true = pt.lambda_true(tau)
        dx = None
        if derivative:
            dx = np.concatenate([plant.derivative(xp, pt, tau, lam_true), law.derivative(lt, lam_m)])
        return dx, (q, dq, lam_m, lam_true, tau, lt, ref, pt)

    def error_weights(self, atol):
        """Absolute tolerances per state: states that feed nothing back are left out.

        With ``K_I = 0`` the force integral ``z`` enters no equation, and with
        ideal sensing the sensor state is unused; letting them steer the step
        size would make, e.g., the position error depend on ``K_f`` through
        the integrator alone.
        """
        tol = np.full(self.np + self.law.nx, float(atol))
        if self.law.KI == 0.0:
            tol[-self.law.m:] = 1e300
        if self.plant.sensor.ideal:
            tol[self.np - self.plant.m:self.np] = 1e300
        return tol

    def rhs(self, t, x):
        return self.evaluate(t, x)[0]

    def signal_names(self):
        n, m, p = self.plant.n, self.plant.m, self.plant.p
        names = ["time"]
        for base, k in (("q", n), ("dq", n), ("lambda", m), ("lambda_true", m), ("tau", n),
                        ("e", p), ("r", p), ("lambda_err", m), ("lambda_d", m), ("q1d", p)):
            names += [f"{base}[{i}]" for i in range(1, k + 1)]
        return names + ["W_norm", "V_norm", "phi", "x_tip", "y_tip"]

    def signals(self, t, x):
        _, (q, dq, lam_m, lam_true, tau, lt, ref, pt) = self.evaluate(t, x, derivative=False)
        x_tip, y_tip, phi = pt.tip_and_phi()
        return np.concatenate([[t], q, dq, lam_m, lam_true, tau, lt.e, lt.r, ref[3] - lam_m,
                               ref[3], ref[0], [lt.W_norm, lt.V_norm, phi, x_tip, y_tip]])


#: the ``method`` values of :func:`simulate_reference`: ``auto`` and solve_ivp's
METHODS = ("auto", "LSODA", "DOP853", "RK45", "RK23", "Radau", "BDF")


def simulate_reference(scenario: Scenario, output_interval: float | None = None,
                       rtol: float = 1e-9, atol: float = 1e-9, method: str = "auto") -> Results:
    """Integrate the closed loop with scipy and sample it on ``t_k = k h``.

    Parameters
    ----------
    scenario : Scenario
    output_interval : float, optional
        Sampling interval of the results (default: the scenario's step).
    rtol, atol : float
        Tolerances of ``solve_ivp`` (the issue asks ``rtol <= 1e-9``).
    method : str
        A ``solve_ivp`` method, or ``"auto"``: LSODA in rigid contact (half
        the evaluations of DOP853 there), DOP853 with a compliant surface
        (LSODA stalled on its non-smooth contact law: more than 60 s for
        0.5 s of simulated time, against 0.5 s for DOP853, measured here).

    Raises
    ------
    ValueError
        For a tolerance that is not finite and > 0, or an unknown method.
    RuntimeError
        When the integrator fails (the message names the time).
    """
    for name, tol in (("rtol", rtol), ("atol", atol)):
        if not (tol > 0 and math.isfinite(tol)):
            raise ValueError(f"{name} = {tol!r}: must be > 0")
    if method not in METHODS:
        raise ValueError(f"method = {method!r}: must be one of {', '.join(METHODS)}")
    sys = MonolithicSystem(scenario)
    h = output_interval or scenario.step
    T = scenario.stop_time
    k = int(round(T / h))
    grid = np.arange(k + 1) * h
    grid[-1] = min(grid[-1], T)
    if method == "auto":
        method = "LSODA" if sys.plant.rigid else "DOP853"
    x0 = sys.initial_state()
    sol = solve_ivp(sys.rhs, (0.0, grid[-1]), x0, method=method, t_eval=grid,
                    rtol=rtol, atol=sys.error_weights(atol))
    if sol.status != 0:
        raise RuntimeError(f"reference integration failed at t = {sol.t[-1]:.6g} s: {sol.message}")
    data = np.array([sys.signals(t, sol.y[:, i]) for i, t in enumerate(sol.t)])
    meta = {"solver": method, "rtol": rtol, "atol": atol, "nfev": int(sol.nfev),
            "scenario": scenario.name}
    return Results(sys.signal_names(), data, meta)
