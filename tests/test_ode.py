"""plant_models.ode: the compiled DOP853 against scipy's and against exact solutions.

Tolerances: the compiled integrator does scipy's arithmetic in scipy's order but for
the sums of its dot products (BLAS may sum, and fuse, in an order of its own), so
the two differ by round-off: far below the tolerance the step control works at, where
an error of the method would show (a wrong coefficient costs the order, a wrong
step control changes the number of evaluations): within a tenth of the error
weights ``atol + rtol |y|``, where another method or step control would differ by
about one. The order is held to within 0.5
of 8, the usual margin of an order measured from two step sizes.
"""

import math

import numpy as np
import pytest
from scipy.integrate import DOP853, solve_ivp

from plant_models.accel import jit_enabled
from plant_models.ode import NOT_FINITE, ORDER, STAGES, STIFF, SUCCESS, TOO_SMALL_STEP, dop853, dop853_of

VAN_DER_POL, ROTATION, FAILING, BLOWUP, STIFF_DECAY = 0, 1, 2, 3, 4


def problem(t, y, kind, p):
    """The test problems, one kernel (one compilation):

    * :data:`VAN_DER_POL`: ``y0'' = p (1 - y0^2) y0' - y0`` as a first-order system;
    * :data:`ROTATION`: ``y' = p [[0, 1], [-1, 0]] y``, so ``y(t) = [cos p t, -sin p t]`` from ``[1, 0]``;
    * :data:`FAILING`: ``y' = -y`` until ``t = p``, NaN from there on;
    * :data:`BLOWUP`: ``y' = p y^2``, so ``y = 1 / (1 - p t)`` from 1: infinite at ``t = 1/p``;
    * :data:`STIFF_DECAY`: ``y' = -p (y - cos t)``, stiff for large ``p``.
    """
    out = np.empty(y.size)
    if kind == VAN_DER_POL:
        out[0] = y[1]
        out[1] = p * (1.0 - y[0] * y[0]) * y[1] - y[0]
    elif kind == ROTATION:
        out[0] = p * y[1]
        out[1] = -p * y[0]
    elif kind == BLOWUP:
        out[0] = p * y[0] * y[0]
    elif kind == STIFF_DECAY:
        out[0] = -p * (y[0] - math.cos(t))
    elif t < p:
        out[:] = -y
    else:
        out[:] = math.nan
    return out


def _compiled(f):
    if not jit_enabled():
        return f
    import numba
    return numba.njit(f)


#: compiled without a disk cache: this file is not part of the core, whose digest keys the cache
integrate = dop853_of(_compiled(problem), name="dop853_test_problem", cache=False)


def van_der_pol(t, y, mu):
    return problem(t, y, VAN_DER_POL, mu)


def test_dop853_is_scipys_step_for_step():
    """Van der Pol (mu = 5) over 20 s at rtol 1e-9, sampled at 2001 points: the same
    number of evaluations as solve_ivp's DOP853 (its 243 steps, 42 rejected ones and
    three more evaluations of each step that holds a sample), and the same samples
    to a tenth of the error weights atol + rtol |y| (measured: 2e-4 of them)."""
    y0, te, tol = np.array([2.0, 0.0]), np.linspace(0.0, 20.0, 2001), 1e-9
    ref = solve_ivp(lambda t, y: van_der_pol(t, y, 5.0), (0.0, 20.0), y0, method="DOP853",
                    t_eval=te, rtol=tol, atol=tol)
    solver = DOP853(lambda t, y: van_der_pol(t, y, 5.0), 0.0, y0, 20.0, rtol=tol, atol=tol)
    steps = 0
    while solver.status == "running":
        solver.step()
        steps += 1
    assert (solver.nfev - 2 - STAGES * steps) // STAGES > 0        # rejections were exercised
    Y, nfev, status, t, y = integrate(0.0, 20.0, y0, te, tol, np.full(2, tol), math.inf, (VAN_DER_POL, 5.0))
    assert status == SUCCESS and t == 20.0
    assert nfev == ref.nfev
    weights = tol + tol * np.abs(ref.y.T)
    assert np.max(np.abs(Y - ref.y.T) / weights) < 0.1


def test_dop853_is_of_order_8_against_the_exact_solution():
    """The rotation y' = w J y (w = 10) to t = 1 in steps h = 1/16 and 1/32 (``max_step``,
    with tolerances so loose that every step is accepted): the error against
    [cos w t, -sin w t] falls by 2^8 per halving, at the step ends and on the dense
    grid (four samples a step; DOP853's interpolant is of order 7 locally, 8 globally)."""
    errors_end, errors_grid = [], []
    for N in (16, 32):
        te = np.linspace(0.0, 1.0, 4 * N + 1)
        Y, nfev, status, t, y = integrate(0.0, 1.0, np.array([1.0, 0.0]), te, 1e6, np.full(2, 1e6), 1.0 / N,
                                          (ROTATION, 10.0))
        assert status == SUCCESS
        exact = np.stack([np.cos(10.0 * te), -np.sin(10.0 * te)], axis=1)
        errors_end.append(np.max(np.abs(y - exact[-1])))
        errors_grid.append(np.max(np.abs(Y - exact)))
    for e in (errors_end, errors_grid):
        assert math.log2(e[0] / e[1]) == pytest.approx(ORDER, abs=0.5), e
        assert e[1] > 1e3 * np.finfo(float).eps        # above round-off: the order is the method's


def test_a_right_hand_side_that_turns_nan_ends_the_integration_at_that_evaluation():
    """NaN ends it (NOT_FINITE) at the first evaluation at or after the time it starts,
    with that evaluation's time; the samples of the steps before are filled (and are
    exp(-t) to the tolerance), none after."""
    te = np.linspace(0.0, 1.0, 101)
    Y, nfev, status, t, y = integrate(0.0, 1.0, np.array([1.0]), te, 1e-9, np.full(1, 1e-9), math.inf,
                                      (FAILING, 0.45))
    assert status == NOT_FINITE
    assert 0.45 <= t < 1.0
    filled = np.isfinite(Y[:, 0])
    assert filled[0] and not filled[-1] and filled.sum() == np.argmin(filled)      # a prefix
    assert te[filled][-1] < 0.45
    np.testing.assert_allclose(Y[filled, 0], np.exp(-te[filled]), rtol=1e-8)


def test_a_solution_that_blows_up_ends_with_too_small_a_step_where_it_does():
    """y' = y^2 from 1: y = 1/(1 - t). The step shrinks with the distance to the pole until
    it is ten spacings of the floats at t, and the integration fails there as scipy's
    DOP853 does: at the pole to within the integration's error there (1e-9: the
    relative error rtol of y = 1/(1 - t) is an error rtol (1 - t) in the pole's time,
    accumulated over the steps), and where scipy's does."""
    Y, nfev, status, t, y = integrate(0.0, 2.0, np.array([1.0]), np.array([0.0, 2.0]), 1e-9, np.full(1, 1e-9),
                                      math.inf, (BLOWUP, 1.0))
    assert status == TOO_SMALL_STEP
    assert abs(t - 1.0) < 1e-9
    ref = solve_ivp(lambda t, y: problem(t, y, BLOWUP, 1.0), (0.0, 2.0), np.array([1.0]), method="DOP853",
                    rtol=1e-9, atol=1e-9)
    assert ref.status == -1 and abs(ref.t[-1] - t) < 1e-9


def test_a_stiff_problem_is_found_stiff():
    """y' = -1e6 (y - cos t): DOP853's stability limits its steps to |h| 1e6 < 6.1 while
    the solution is smooth; Hairer's test says so after 15 such steps (STIFF), long
    before 1 s (which would take 1.6e5 steps). A mild decay (1e2 over 1 s, steps set by
    accuracy) is not flagged."""
    te = np.array([0.0, 1.0])
    Y, nfev, status, t, y = integrate(0.0, 1.0, np.array([1.0]), te, 1e-9, np.full(1, 1e-9), math.inf,
                                      (STIFF_DECAY, 1e6))
    assert status == STIFF and t < 1e-3 and nfev < 1000
    assert y[0] == pytest.approx(math.cos(t), abs=1e-5)
    Y, nfev, status, t, y = integrate(0.0, 1.0, np.array([1.0]), te, 1e-9, np.full(1, 1e-9), math.inf,
                                      (STIFF_DECAY, 1e2))
    assert status == SUCCESS and t == 1.0


def test_the_python_integrator_gives_the_compiled_doubles():
    """:func:`dop853` runs the same function as Python: the same evaluations and samples,
    bit for bit (IEEE arithmetic in the same order)."""
    y0, te = np.array([2.0, 0.0]), np.linspace(0.0, 3.0, 31)
    Yc, nc, *_ = integrate(0.0, 3.0, y0, te, 1e-6, np.full(2, 1e-6), math.inf, (VAN_DER_POL, 5.0))
    Yp, npy, *_ = dop853(problem, (0.0, 3.0), y0, te, rtol=1e-6, atol=1e-6, args=(VAN_DER_POL, 5.0))
    assert nc == npy
    assert np.array_equal(Yc, Yp)
