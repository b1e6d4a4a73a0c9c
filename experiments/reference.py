"""The monolithic reference: plant, controller and weights as one ODE.

``docs/theory.md``, section "Monolithic reference". The state is
``[x_plant, x_ctrl]``; the controller is continuous in time, and in rigid
contact with ideal sensing (``sensor_tau = 0``) the tau <-> lambda loop is
solved exactly at each evaluation: with ``lambda = lambda0 + B tau`` (plant,
R7) and ``tau = tau0 + T lambda`` (law, K3),

    (I - B T) lambda = lambda0 + B tau0        (loop, eq. L1).

The same core functions (``ConstrainedArmPlant``, ``NNHybridLaw``) serve the
FMUs; nothing here re-implements a formula.

Two integrators (:func:`simulate_reference`'s ``method``):

``compiled`` (the default where it applies)
    Two joints on one rigid surface, the NN or learning-off law: the closed
    loop's kernels (:mod:`fmu_controller.closed_loop`, the FMUs' own
    ``rigid_two_joint``, ``two_joint_rates``, ``law_outputs``, ``law_rates``)
    integrated by scipy's DOP853 compiled with them (:mod:`plant_models.ode`):
    no Python between two evaluations, nor in the sampling.
scipy's ``solve_ivp`` methods
    Any configuration, through :meth:`MonolithicSystem.rhs` (Python objects
    around the same kernels): three joints, a compliant surface and the
    computed-torque law have no closed-loop kernel and take this path
    (``auto``: LSODA in rigid contact, DOP853 compliant).
"""

from __future__ import annotations

import math

import numpy as np

from cosim.results import MAX_TABLE_BYTES, Results, size_text
from fmu_controller import closed_loop
from fmu_controller.law import NNHybridLaw
from plant_models.accel import jit_enabled
from plant_models.ode import NOT_FINITE, STIFF, SUCCESS
from plant_models.plant import ConstrainedArmPlant

from . import native_reference
from .scenarios import Scenario

__all__ = ["MonolithicSystem", "simulate_reference", "reference_size", "solve_loop", "METHODS", "COMPILED"]


def solve_loop(lam0, B, tau0, T):
    """Exact solution of the affine tau <-> lambda loop (L1): ``lambda`` with
    ``lambda = lam0 + B (tau0 + T lambda)`` (:func:`fmu_controller.closed_loop.loop_force`,
    which the compiled reference calls too)."""
    return closed_loop.loop_force(np.ascontiguousarray(lam0, dtype=float), np.ascontiguousarray(B, dtype=float),
                                  np.ascontiguousarray(tau0, dtype=float), np.ascontiguousarray(T, dtype=float))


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
                # L1 with lambda0 = R7's lambda at tau = 0 (as fmu_controller.closed_loop)
                lam_true = solve_loop(pt.lambda_true(np.zeros(plant.n)), pt.B, lt.tau0, lt.T)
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

    def kernel_args(self):
        """The ``args`` of :mod:`fmu_controller.closed_loop`'s kernels for this system,
        or None where they do not apply: only two joints on one rigid surface with
        the NN (or learning-off) law have a closed-loop kernel.

        The law's reference is the built-in one (``c[11] = 0``), as :meth:`evaluate`'s.
        """
        plant, law = self.plant, self.law
        if not (plant.rigid and plant.contact.two_joint and law.n == 2 and law.m == 1
                and not law.computed_torque):
            return None
        c = law.constants()
        c[11] = 0.0
        srf = law.kin.surface
        f64 = np.ascontiguousarray
        return (f64(plant.contact.k, dtype=float), float(plant.sensor.T_s), f64(law.kin.a, dtype=float),
                int(srf.kind), f64(srf.sp, dtype=float), f64(law.reference.coefficients, dtype=float),
                f64(law.reference.lam_d, dtype=float), c)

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


#: the compiled integrator's ``method`` (:mod:`plant_models.ode`)
COMPILED = "compiled"
#: the ``method`` values of :func:`simulate_reference`: ``auto``, solve_ivp's, and the compiled DOP853
METHODS = ("auto", "LSODA", "DOP853", "RK45", "RK23", "Radau", "BDF", COMPILED)
#: ``meta["solver"]`` of the compiled integrator
COMPILED_SOLVER = "DOP853 compiled"


def simulate_reference(scenario: Scenario, output_interval: float | None = None,
                       rtol: float = 1e-9, atol: float = 1e-9, method: str = "auto") -> Results:
    """Integrate the closed loop and sample it on ``t_k = k h``.

    Parameters
    ----------
    scenario : Scenario
    output_interval : float, optional
        Sampling interval of the results (default: the scenario's step).
    rtol, atol : float
        Tolerances of the integrator (the issue asks ``rtol <= 1e-9``); ``atol``
        per state as :meth:`MonolithicSystem.error_weights`.
    method : str
        ``"compiled"``: scipy's DOP853 compiled with the closed loop's kernels
        (:mod:`plant_models.ode`, :mod:`fmu_controller.closed_loop`), for the
        systems :meth:`MonolithicSystem.kernel_args` covers; a ``solve_ivp``
        method; or ``"auto"``: ``compiled`` where it applies and numba is
        installed, else LSODA in rigid contact (half the evaluations of DOP853
        there), DOP853 with a compliant surface (LSODA stalled on its
        non-smooth contact law: more than 60 s for 0.5 s of simulated time,
        against 0.5 s for DOP853, measured here). Where the compiled DOP853
        finds the problem stiff (Hairer's test, :mod:`plant_models.ode`; e.g.
        a sensor time constant of microseconds), ``auto`` runs LSODA instead
        and says why in ``meta["fallback"]``. ``meta["solver"]`` names the
        integrator that ran.

    Raises
    ------
    ValueError
        For a tolerance that is not finite and > 0, an unknown method, or
        ``compiled`` for a system it does not cover.
    RuntimeError
        When the integrator fails (the message names the time), or the
        compiled one, asked for by name, finds the problem stiff.
    ConstraintError
        Where the closed loop leaves the model (out of reach, singular contact).
    """
    for name, tol in (("rtol", rtol), ("atol", atol)):
        if not (tol > 0 and math.isfinite(tol)):
            raise ValueError(f"{name} = {tol!r}: must be > 0")
    if method not in METHODS:
        raise ValueError(f"method = {method!r}: must be one of {', '.join(METHODS)}")
    sys = MonolithicSystem(scenario)
    h = output_interval or scenario.step
    T = scenario.stop_time
    rows, columns, need = _table_size(sys, T, h)
    if need > MAX_TABLE_BYTES:
        raise ValueError(f"stop = {T:g} s at output interval {h:g} s: the {rows} samples of "
                         f"{columns} values would take {size_text(need)} in memory (at most "
                         f"{size_text(MAX_TABLE_BYTES)}: a reference is kept whole); "
                         "a longer output interval or a shorter stop")
    grid = np.arange(rows) * h
    grid[-1] = min(grid[-1], T)
    args = sys.kernel_args()
    auto = method == "auto"
    if auto:
        compiled = args is not None and (native_reference.available() or jit_enabled())
        method = COMPILED if compiled else "LSODA" if sys.plant.rigid else "DOP853"
    x0 = sys.initial_state()
    meta = {}
    if method == COMPILED:
        if args is None:
            raise ValueError(f"method = {COMPILED!r}: only two joints on one rigid surface with the NN law "
                             "have a compiled closed loop; use a solve_ivp method")
        data, nfev, stiff_at = _integrate_compiled(sys, args, grid, x0, rtol, atol)
        solver = COMPILED_SOLVER
        if stiff_at is not None:
            why = f"the compiled DOP853 found the problem stiff at t = {stiff_at:.6g} s"
            if not auto:
                raise RuntimeError(f"reference integration stopped: {why}; use method LSODA")
            meta["fallback"] = why + ": LSODA took over from t = 0"
            method = "LSODA"
    if method != COMPILED:
        from scipy.integrate import solve_ivp
        sol = solve_ivp(sys.rhs, (0.0, grid[-1]), x0, method=method, t_eval=grid,
                        rtol=rtol, atol=sys.error_weights(atol))
        if sol.status != 0:
            raise RuntimeError(f"reference integration failed at t = {sol.t[-1]:.6g} s: {sol.message}")
        data = np.array([sys.signals(t, sol.y[:, i]) for i, t in enumerate(sol.t)])
        nfev, solver = int(sol.nfev), method
    meta = {"solver": solver, "rtol": rtol, "atol": atol, "nfev": nfev, "scenario": scenario.name, **meta}
    return Results(sys.signal_names(), data, meta)


def reference_size(scenario: Scenario, output_interval: float | None = None):
    """``(samples, values, bytes)``: what :func:`simulate_reference` of ``scenario`` would
    hold in memory (the samples on ``t_k = k h``, each the closed loop's states and its
    signals, as doubles), computed before anything is allocated. It refuses more than
    :data:`cosim.results.MAX_TABLE_BYTES`: the reference is kept whole (``nnhfc run``
    streams; a reference is sampled on the grid it is compared on)."""
    return _table_size(MonolithicSystem(scenario), scenario.stop_time, output_interval or scenario.step)


def _table_size(sys, T, h):
    rows = int(round(T / h)) + 1
    columns = len(sys.initial_state()) + len(sys.signal_names())
    return rows, columns, rows * columns * 8


def _integrate_compiled(sys, args, grid, x0, rtol, atol):
    """``(signals on grid, evaluations, None)`` by the compiled DOP853, or ``(None,
    evaluations, t)`` where it found the problem stiff at ``t``: the kernel library's
    (:mod:`experiments.native_reference`) where ``nnhfc build`` made it, else numba's.

    Where the closed loop is not finite (its kernels return NaN where the model is
    undefined), the Python path evaluates the same point and raises what it names
    there (out of reach, singular contact), as it does under scipy's methods.
    """
    settings = (0.0, float(grid[-1]), x0, grid, float(rtol), sys.error_weights(atol), math.inf, args)
    if native_reference.available():      # nnhfc build's library: the same kernels, no JIT
        Y, data, nfev, status, t_end, y_end, bad = native_reference.integrate_and_sample(*settings)
    else:
        Y, nfev, status, t_end, y_end = closed_loop.integrate(*settings)
        data = None
    if status == STIFF:
        return None, int(nfev), float(t_end)
    if status == NOT_FINITE:
        sys.rhs(t_end, y_end)
        raise RuntimeError(f"reference integration failed at t = {t_end:.6g} s: the closed loop is not finite")
    if status != SUCCESS:
        raise RuntimeError(f"reference integration failed at t = {t_end:.6g} s: required step size "
                           "is less than spacing between numbers")
    if data is None:
        data, bad = closed_loop.closed_loop_samples(grid, Y, *args)
    if bad >= 0:
        sys.signals(grid[bad], Y[bad])
        raise RuntimeError(f"reference signals undefined at t = {grid[bad]:.6g} s")
    return data, int(nfev), None
