"""plant_models.integrators: sub-steps, the checks of a step, RK4 against its closed forms."""

import math

import numpy as np
import pytest

from plant_models import integrators as I


@pytest.mark.parametrize("h, max_substep, k", [
    (1e-3, 2.5e-4, 4), (1e-3, 1e-3, 1), (1e-3, 5e-3, 1), (1e-3, 3e-4, 4),
    (0.1 * 3, 0.1, 3),                  # 0.30000000000000004 / 0.1 is 3 within the 1e-9 slack
    (0.1 * (1 + 2e-9), 0.1, 2)])        # beyond the slack: one more
def test_substeps_are_the_fewest_no_longer_than_the_bound(h, max_substep, k):
    got_k, dt = I.substeps(h, max_substep)
    assert got_k == k and dt == h / k
    assert dt <= max_substep * (1 + 1e-9)


def test_step_problem_names_the_first_check_that_fails():
    ok = (0.5, 1e-3, 0.5, 1e-4)
    assert I.step_problem(*ok) == 0
    for h in (0.0, -1e-3, math.nan, math.inf):
        assert I.step_problem(0.5, h, 0.5, 1e-4) == I.STEP_SIZE
    assert I.step_problem(0.7, math.nan, 0.5, 1e-12) == I.STEP_SIZE          # size before time
    # the time tolerance is TIME_TOL relative to max(1, |time|)
    assert I.step_problem(0.5 + 5e-10, 1e-3, 0.5, 1e-4) == 0
    assert I.step_problem(1e-9, 1e-3, 0.0, 1e-4) == 0                          # exactly TIME_TOL: allowed
    assert I.step_problem(np.nextafter(1e-9, 1), 1e-3, 0.0, 1e-4) == I.STEP_TIME
    assert I.step_problem(0.5 + 2e-9, 1e-3, 0.5, 1e-4) == I.STEP_TIME
    assert I.step_problem(0.5 - 2e-9, 1e-3, 0.5, 1e-4) == I.STEP_TIME
    assert I.step_problem(1000.0 + 5e-7, 1e-3, 1000.0, 1e-4) == 0
    assert I.step_problem(1000.0 + 2e-6, 1e-3, 1000.0, 1e-4) == I.STEP_TIME
    assert I.step_problem(-1000.0 + 5e-7, 1e-3, -1000.0, 1e-4) == 0
    assert I.step_problem(math.nan, 1e-3, 0.5, 1e-4) == I.STEP_TIME
    assert I.step_problem(0.6, 1.0, 0.5, 1e-12) == I.STEP_TIME                 # time before work
    # at most MAX_SUBSTEPS sub-steps: exactly 1e6 is allowed, one more is not
    assert I.MAX_SUBSTEPS == 1_000_000
    assert I.step_problem(0.0, 1.0, 0.0, 1e-6) == 0
    assert I.step_problem(0.0, 1.0, 0.0, 0.999e-6) == I.STEP_WORK
    assert (I.STEP_SIZE, I.STEP_TIME, I.STEP_WORK) == (1, 2, 3)


def test_accept_step_writes_only_a_finite_state():
    state, time = np.array([1.0, 2.0]), np.array([0.5])
    assert I.accept_step(np.array([3.0, math.nan]), state, time, 0.6) == 1
    assert state.tolist() == [1.0, 2.0] and time[0] == 0.5
    assert I.accept_step(np.array([3.0, -math.inf]), state, time, 0.6) == 1
    assert I.accept_step(np.array([3.0, 4.0]), state, time, 0.6) == 0
    assert state.tolist() == [3.0, 4.0] and time[0] == 0.6
    assert I.all_finite(np.array([1.0, -2.0])) is True
    assert I.all_finite(np.array([1.0, math.nan])) is False


def _series(Z):
    """The RK4 amplification of x' = A x over one step: I + Z + Z^2/2 + Z^3/6 + Z^4/24, Z = A dt."""
    P = np.eye(len(Z))
    out = np.eye(len(Z))
    for j in range(1, 5):
        P = P @ Z / j
        out = out + P
    return out


@pytest.mark.parametrize("h, max_substep", [(0.1, 0.1), (0.1, 0.025), (0.1, 0.03)])
def test_rk4_of_a_linear_system_is_the_truncated_exponential(h, max_substep):
    """For x' = A x (time-invariant) each sub-step multiplies by the degree-4 Taylor polynomial
    of exp(A dt), k times over."""
    A = np.array([[0.0, 1.0], [-4.0, -0.3]])
    x0 = np.array([1.0, -0.5])
    k, dt = I.substeps(h, max_substep)
    expected = np.linalg.matrix_power(_series(A * dt), k) @ x0
    np.testing.assert_allclose(I.rk4(lambda t, x: A @ x, 0.0, x0, h, max_substep), expected, rtol=1e-14)


def test_rk4_stage_times_make_it_simpson_on_a_quadrature():
    """For x' = f(t) RK4 is Simpson's rule on each sub-step, [f(t) + 4 f(t + dt/2) + f(t + dt)] dt/6,
    exact for cubics; over sub-steps starting at t0 + i dt."""
    t0, h = 0.3, 0.2
    cubic = I.rk4(lambda t, x: np.array([4 * t ** 3 - t + 2.0]), t0, np.array([1.5]), h, h)
    exact = 1.5 + ((t0 + h) ** 4 - t0 ** 4) - ((t0 + h) ** 2 - t0 ** 2) / 2 + 2.0 * h
    assert cubic[0] == pytest.approx(exact, rel=1e-14)
    k, dt = I.substeps(h, 0.05)
    simpson = sum((math.cos(a) + 4 * math.cos(a + dt / 2) + math.cos(a + dt)) * dt / 6
                  for a in (t0 + i * dt for i in range(k)))
    got = I.rk4(lambda t, x: np.array([math.cos(t)]), t0, np.array([0.0]), h, 0.05)
    assert got[0] == pytest.approx(simpson, rel=1e-14)


def test_rk4_passes_its_arguments_and_leaves_the_start_alone():
    x0 = np.array([1.0, 2.0])
    got = I.rk4(lambda t, x, a, b: a * x + b, 0.0, x0, 0.1, 0.1, (np.array([-1.0, 2.0]), 0.5))
    z = np.array([-0.1, 0.2])
    amp = 1 + z + z ** 2 / 2 + z ** 3 / 6 + z ** 4 / 24       # x' = a x + b: x+ = amp x + (amp - 1)/a b
    np.testing.assert_allclose(got, amp * x0 + (amp - 1) / np.array([-1.0, 2.0]) * 0.5, rtol=1e-14)
    assert x0.tolist() == [1.0, 2.0]


def test_rk4_of_names_its_function_after_the_right_hand_side():
    def decay(t, x, out, w):
        out[:] = -x
    step = I.rk4_of(decay, compile=False)
    assert step.__name__ == step.__qualname__ == "rk4_decay"
    assert I.rk4_of(decay, name="mine", compile=False).__name__ == "mine"
    assert step.__doc__ == I._rk4.__doc__
    x, out = np.array([1.0]), np.full(1, np.nan)
    step(0.0, x, 0.1, 0.1, out, np.full(I.rk4_work(1, 0), np.nan), ())
    assert out[0] == pytest.approx(_series(np.array([[-0.1]]))[0, 0], rel=1e-15)
    assert x[0] == 1.0                                   # the state at t + h goes into out only
