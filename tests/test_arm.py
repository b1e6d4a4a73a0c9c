"""plant_models.arm: mass matrix, Christoffel Coriolis matrix, gravity, energy."""

import numpy as np
import pytest
from scipy.integrate import solve_ivp

from plant_models.arm import PlanarArm

RNG = np.random.default_rng(1234)


def random_arm(n):
    return PlanarArm(RNG.uniform(0.5, 2.0, n), RNG.uniform(0.5, 1.5, n), g=9.8, Fv=0.3, Fc=0.2)


def benchmark_closed_form(q, dq, m1=1.0, m2=1.0, a1=1.0, a2=1.0, g=9.8):
    """Lewis's two-link arm exactly as written in benchmark.md."""
    c2 = np.cos(q[1])
    M = np.array([[(m1 + m2) * a1**2 + m2 * a2**2 + 2 * m2 * a1 * a2 * c2, m2 * a2**2 + m2 * a1 * a2 * c2],
                  [m2 * a2**2 + m2 * a1 * a2 * c2, m2 * a2**2]])
    V = m2 * a1 * a2 * np.sin(q[1]) * np.array([[-dq[1], -(dq[0] + dq[1])], [dq[0], 0.0]])
    G = np.array([(m1 + m2) * g * a1 * np.cos(q[0]) + m2 * g * a2 * np.cos(q[0] + q[1]),
                  m2 * g * a2 * np.cos(q[0] + q[1])])
    return M, V, G


@pytest.mark.parametrize("n", [2, 3, 5])
def test_mass_matrix_symmetric_positive_definite(n):
    arm = random_arm(n)
    for _ in range(20):
        M = arm.M(RNG.uniform(-np.pi, np.pi, n))
        np.testing.assert_allclose(M, M.T, atol=1e-14)
        assert np.linalg.eigvalsh(M).min() > 0


@pytest.mark.parametrize("n", [2, 3])
def test_M_dot_minus_2Vm_is_skew(n):
    arm = random_arm(n)
    for _ in range(20):
        q, dq = RNG.uniform(-np.pi, np.pi, n), RNG.uniform(-3, 3, n)
        # M' checked against a central difference along dq, then skewness
        eps = 1e-6
        Md_fd = (arm.M(q + eps * dq) - arm.M(q - eps * dq)) / (2 * eps)
        np.testing.assert_allclose(arm.M_dot(q, dq), Md_fd, atol=1e-8)
        N = arm.M_dot(q, dq) - 2 * arm.V_m(q, dq)
        np.testing.assert_allclose(N + N.T, 0.0, atol=1e-12)


def test_two_link_equals_benchmark_closed_form():
    arm = PlanarArm([1.0, 1.0], [1.0, 1.0], g=9.8)
    for _ in range(50):
        q, dq = RNG.uniform(-np.pi, np.pi, 2), RNG.uniform(-5, 5, 2)
        M, V, G = benchmark_closed_form(q, dq)
        np.testing.assert_allclose(arm.M(q), M, rtol=0, atol=1e-12)
        np.testing.assert_allclose(arm.V_m(q, dq), V, rtol=0, atol=1e-12)
        np.testing.assert_allclose(arm.G(q), G, rtol=0, atol=1e-12)
        Mb, Vb = arm.M_and_V_m(q, dq)
        np.testing.assert_array_equal(Mb, arm.M(q))
        np.testing.assert_array_equal(Vb, arm.V_m(q, dq))


def test_friction_law():
    arm = PlanarArm([1, 1], [1, 1], Fv=0.5, Fc=0.5, eps=0.05)
    dq = np.array([0.02, -1.0])
    np.testing.assert_allclose(arm.friction(dq), 0.5 * dq + 0.5 * np.tanh(dq / 0.05), rtol=1e-15)


def test_energy_conserved_unforced_frictionless():
    arm = PlanarArm([1.0, 0.7, 1.3], [1.0, 0.8, 0.6], g=9.8, Fv=0.0, Fc=0.0)
    x0 = np.array([0.3, -0.5, 1.0, 0.5, -1.0, 2.0])

    def rhs(t, x):
        return np.concatenate([x[3:], arm.forward_dynamics(x[:3], x[3:], np.zeros(3))])

    def energy(x):
        return arm.kinetic_energy(x[:3], x[3:]) + arm.potential_energy(x[:3])

    sol = solve_ivp(rhs, (0, 5), x0, method="DOP853", rtol=1e-12, atol=1e-12, dense_output=True)
    E0 = energy(x0)
    drift = max(abs(energy(sol.sol(t)) - E0) for t in np.linspace(0, 5, 101))
    # the motion exchanges T and U of order 10-30 J: relative to the energy swing
    scale = max(abs(E0), arm.kinetic_energy(x0[:3], x0[3:]))
    assert drift / scale < 1e-8


def test_three_link_matches_symbolic_lagrangian():
    sp = pytest.importorskip("sympy")
    n = 3
    q = sp.symbols("q1:4")
    dq = sp.symbols("dq1:4")
    m = [1.0, 0.7, 1.3]
    a = [1.0, 0.8, 0.6]
    g = 9.8
    # independent derivation: positions of the masses, T and U, Lagrange
    th = [sum(q[:k + 1]) for k in range(n)]
    x = [sum(a[k] * sp.cos(th[k]) for k in range(i + 1)) for i in range(n)]
    y = [sum(a[k] * sp.sin(th[k]) for k in range(i + 1)) for i in range(n)]
    xd = [sum(sp.diff(x[i], q[j]) * dq[j] for j in range(n)) for i in range(n)]
    yd = [sum(sp.diff(y[i], q[j]) * dq[j] for j in range(n)) for i in range(n)]
    T = sum(sp.Rational(1, 2) * m[i] * (xd[i] ** 2 + yd[i] ** 2) for i in range(n))
    U = sum(m[i] * g * y[i] for i in range(n))
    M = sp.hessian(T, dq)
    V = sp.zeros(n, n)
    for k in range(n):
        for j in range(n):
            V[k, j] = sum(sp.Rational(1, 2) * (sp.diff(M[k, j], q[i]) + sp.diff(M[k, i], q[j])
                                                 - sp.diff(M[i, j], q[k])) * dq[i] for i in range(n))
    Gs = sp.Matrix([sp.diff(U, qi) for qi in q])
    fM = sp.lambdify([q, dq], M, "numpy")
    fV = sp.lambdify([q, dq], V, "numpy")
    fG = sp.lambdify([q, dq], Gs, "numpy")
    arm = PlanarArm(m, a, g=g)
    for _ in range(10):
        qv, dqv = RNG.uniform(-np.pi, np.pi, n), RNG.uniform(-3, 3, n)
        np.testing.assert_allclose(arm.M(qv), np.array(fM(qv, dqv), float), atol=1e-12)
        np.testing.assert_allclose(arm.V_m(qv, dqv), np.array(fV(qv, dqv), float), atol=1e-12)
        np.testing.assert_allclose(arm.G(qv), np.array(fG(qv, dqv), float).ravel(), atol=1e-12)


def test_tip_jacobian_and_its_derivative_by_finite_differences():
    arm = random_arm(4)
    q, dq = RNG.uniform(-2, 2, 4), RNG.uniform(-2, 2, 4)
    eps = 1e-6
    Jfd = np.column_stack([(arm.forward_kinematics(q + eps * e) - arm.forward_kinematics(q - eps * e))
                           / (2 * eps) for e in np.eye(4)])
    np.testing.assert_allclose(arm.tip_jacobian(q), Jfd, atol=1e-9)
    x, xd, Jt, Jtd = arm.tip_kinematics(q, dq)
    Jtd_fd = (arm.tip_jacobian(q + eps * dq) - arm.tip_jacobian(q - eps * dq)) / (2 * eps)
    np.testing.assert_allclose(Jtd, Jtd_fd, atol=1e-8)
    np.testing.assert_allclose(xd, Jt @ dq, atol=1e-15)
    np.testing.assert_allclose(arm.joint_positions(q)[-1], x, atol=1e-15)


def test_tip_kinematics_agrees_with_the_separate_functions_and_finite_differences():
    """x, x' = J q', J and J' of tip_kinematics, each against its own definition: J the
    function tip_jacobian (checked above by finite differences), x' the central difference
    of x along q' (error O(eps^2) ~ 1e-12 times the third derivative, below 1e-9)."""
    arm = random_arm(3)
    for _ in range(5):
        q, dq = RNG.uniform(-2, 2, 3), RNG.uniform(-2, 2, 3)
        x, xd, Jt, Jtd = arm.tip_kinematics(q, dq)
        np.testing.assert_array_equal(x, arm.forward_kinematics(q))
        np.testing.assert_allclose(Jt, arm.tip_jacobian(q), rtol=0, atol=1e-15)
        eps = 1e-6
        xd_fd = (arm.forward_kinematics(q + eps * dq) - arm.forward_kinematics(q - eps * dq)) / (2 * eps)
        np.testing.assert_allclose(xd, xd_fd, atol=1e-9)


def test_forward_dynamics_solves_the_equation_of_motion_with_every_term():
    """q'' of (P1) with friction, a disturbance and a contact force J^T lambda: the residual
    M q'' + V_m q' + F(q') + G + tau_d - tau - J^T lambda, with F written here from
    benchmark.md, vanishes to rounding (M, V_m and G are held to sympy's Lagrangian above)."""
    arm = PlanarArm([1.2, 0.8, 0.5], [1.0, 0.9, 0.7], g=9.8, Fv=0.4, Fc=0.3, eps=0.07)
    for _ in range(10):
        q, dq = RNG.uniform(-2, 2, 3), RNG.uniform(-2, 2, 3)
        tau, tau_d = RNG.uniform(-20, 20, 3), RNG.uniform(-5, 5, 3)
        J, lam = RNG.uniform(-1, 1, (1, 3)), RNG.uniform(-30, 30, 1)
        F = 0.4 * dq + 0.3 * np.tanh(dq / 0.07)
        for Jl in ((J, lam), (None, lam), (J, None)):
            ddq = arm.forward_dynamics(q, dq, tau, tau_d, *Jl)
            load = J.T @ lam if Jl[0] is not None and Jl[1] is not None else 0.0
            res = arm.M(q) @ ddq + arm.V_m(q, dq) @ dq + F + arm.G(q) + tau_d - tau - load
            np.testing.assert_allclose(res, 0.0, atol=1e-11)


def test_defaults_are_the_benchmark_arm():
    """benchmark.md: g = 9.8 m/s^2, F = 0.5 q' + 0.5 tanh(q'/0.05)."""
    arm = PlanarArm([1.0, 1.0], [1.0, 1.0])
    assert (arm.g, arm.Fv, arm.Fc, arm.eps) == (9.8, 0.5, 0.5, 0.05)
    dq = np.array([0.03, -2.0])
    np.testing.assert_allclose(arm.friction(dq), 0.5 * dq + 0.5 * np.tanh(dq / 0.05), rtol=1e-15)


@pytest.mark.parametrize("a, text", [([1.0], "a = array([1.]): need at least two link lengths"),
                                     ([[1.0, 1.0], [1.0, 1.0]], "need at least two link lengths"),
                                     (2.0, "a = array(2.): need at least two link lengths")])
def test_link_lengths_refused(a, text):
    with pytest.raises(ValueError) as info:
        PlanarArm([1.0, 1.0], a)
    assert text in str(info.value)


def test_masses_and_lengths_must_match():
    with pytest.raises(ValueError, match=r"^m has 3 entries, a has 2$"):
        PlanarArm([1.0, 1.0, 1.0], [1.0, 1.0])
