"""fmu_controller.network and fmu_controller.law against a direct reading of equations.md."""

import numpy as np
import pytest

from fmu_controller import network
from fmu_controller.law import ControllerParameters, NNHybridLaw
from plant_models.plant import ConstrainedArmPlant, PlantParameters

RNG = np.random.default_rng(5)


def sigma_hat_prime_matrix(s):
    """(N_h+1) x N_h Jacobian written out element by element."""
    Nh = s.size
    D = np.zeros((Nh + 1, Nh))
    for i in range(Nh):
        D[i, i] = s[i] * (1 - s[i])
    return D


@pytest.mark.parametrize("p", [1, 2, 3])
def test_nn_input_has_5p_plus_1_entries_bias_first(p):
    parts = [RNG.standard_normal(p) for _ in range(5)]
    x = network.nn_input(*parts)
    assert x.shape == (5 * p + 1,)
    assert x[0] == 1.0
    np.testing.assert_array_equal(x[1:], np.concatenate(parts))


def test_hidden_layer_against_numpy():
    """(N2) read directly: z = V^T x, s = 1/(1 + e^-z), sigma_hat = [s; 1] of N_h + 1 entries;
    the compiled loops sum in another order than BLAS, so to a few ulps."""
    V = RNG.uniform(-1, 1, (11, 10))
    x = RNG.standard_normal(11)
    z, s, sh = network.hidden(V, x)
    assert (z.shape, s.shape, sh.shape) == ((10,), (10,), (11,))
    np.testing.assert_allclose(z, V.T @ x, rtol=1e-14, atol=1e-14)
    np.testing.assert_allclose(s, 1.0 / (1.0 + np.exp(-(V.T @ x))), rtol=1e-14)
    np.testing.assert_array_equal(sh[:10], s)
    assert sh[10] == 1.0


def test_sigma_prime_matches_finite_differences():
    V = RNG.uniform(-1, 1, (6, 10))
    x = RNG.standard_normal(6)
    z, s, sh = network.hidden(V, x)
    D = network.sigma_prime(s)
    assert D.shape == (11, 10)
    eps = 1e-6
    fd = np.column_stack([(np.append(network.sigmoid(z + eps * e), 1) - np.append(network.sigmoid(z - eps * e), 1))
                          / (2 * eps) for e in np.eye(10)])
    np.testing.assert_allclose(D, fd, atol=1e-10)
    np.testing.assert_array_equal(D[-1], 0.0)
    np.testing.assert_allclose(D, sigma_hat_prime_matrix(s), atol=1e-16)


def _state(law):
    W = RNG.uniform(-1, 1, law.shape_W)
    V = RNG.uniform(-1, 1, law.shape_V)
    z = RNG.uniform(-1, 1, law.m)
    return law.pack(W, V, z), W, V, z


@pytest.mark.parametrize("n", [2, 3])
def test_tau_and_weight_laws_equal_direct_evaluation(n):
    geometry = dict(a=0.8, wall_x=1.6) if n == 3 else {}
    P = ControllerParameters(n, KI=0.7, Kz=0.05, **geometry)
    law = NNHybridLaw(P)
    plant = ConstrainedArmPlant(PlantParameters(n, q1_start=[0.9, -0.9] if n == 3 else 1.1, **geometry))
    p = law.p
    x0 = plant.initial_state()
    t = plant.terms(x0)
    q, dq = t.q + RNG.uniform(-0.01, 0.01, n), RNG.uniform(-0.5, 0.5, n)
    xc, W, V, z = _state(law)
    ref = law.reference(0.37)
    q1d, dq1d, ddq1d, lam_d = ref
    lam_m = np.array([7.5])
    terms = law.terms(ref, q, dq, xc)
    tau = terms.tau(lam_m)
    dxc = law.derivative(terms, lam_m)

    # direct evaluation of equations.md
    J = law.kin.J(q)
    L = np.vstack([np.eye(p), -np.linalg.solve(J[:, p:], J[:, :p])])
    e = q1d - q[:p]
    de = dq1d - dq[:p]
    r = de + P.Lambda * e
    x = np.concatenate([[1.0], e, de, q1d, dq1d, ddq1d])
    s = 1 / (1 + np.exp(-(V.T @ x)))
    sh = np.append(s, 1.0)
    Dp = sigma_hat_prime_matrix(s)
    Lr = L @ r
    Z = np.sqrt(np.sum(W**2) + np.sum(V**2))
    lam_err = lam_d - lam_m
    v = -P.Kz * (Z + P.ZB) * Lr
    tau_direct = W.T @ sh + P.Kv * Lr - J.T @ (lam_d + P.Kf * lam_err) - J.T @ (P.KI * z) - v
    dW = (P.F_gain * np.outer(sh, Lr) - P.F_gain * np.outer(Dp @ V.T @ x, Lr)
          - P.kappa * P.F_gain * np.linalg.norm(Lr) * W)
    dV = P.G_gain * np.outer(x, Dp.T @ W @ Lr) - P.kappa * P.G_gain * np.linalg.norm(Lr) * V
    np.testing.assert_allclose(tau, tau_direct, rtol=1e-12, atol=1e-12)
    dW_c, dV_c, dz_c = law.unpack(dxc)
    np.testing.assert_allclose(dW_c, dW, rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(dV_c, dV, rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(dz_c, lam_err, rtol=1e-15)
    # tau is affine in the measured force with slope K_f J^T
    np.testing.assert_allclose(terms.T, P.Kf * J.T, rtol=1e-15)
    np.testing.assert_allclose(terms.tau(lam_m + 1.0) - tau, P.Kf * J.T[:, 0], rtol=1e-12)
    assert terms.W_norm == pytest.approx(np.linalg.norm(W))


def test_learning_off_freezes_weights_and_drops_the_network():
    law = NNHybridLaw(ControllerParameters(2, learning=False))
    xc = law.initial_state()
    W, V, _ = law.unpack(xc)
    np.testing.assert_array_equal(W, 0.0)
    # V(0) from the seed, as numpy.random.default_rng(seed).uniform(-1, 1, (5p+1, N_h))
    np.testing.assert_array_equal(V, np.random.default_rng(0).uniform(-1, 1, (6, 10)))
    q, dq = np.array([1.1, -1.8]), np.array([0.2, -0.3])
    t = law.terms(law.reference(1.0), q, dq, xc)
    d = law.derivative(t, np.array([9.0]))
    np.testing.assert_array_equal(d[:law.size_W + law.size_V], 0.0)


def test_computed_torque_f_equals_inverse_dynamics_on_the_desired_motion():
    """With e = e' = 0, f(x) = M q'' + V_m q' + F + G along q1d (q'' = L q1d'' + L' q1d')."""
    law = NNHybridLaw(ControllerParameters(2, mode="computed_torque"))
    kin, arm = law.kin, law.arm
    q1d, dq1d, ddq1d, _ = law.reference(0.8)
    q = np.concatenate([q1d, kin.Omega(q1d)])
    ct = kin.terms(q, dq1=dq1d)
    f = law.f_exact(q, ct.dq, ct, np.zeros(1), np.zeros(1), dq1d, ddq1d)
    ddq = ct.L @ ddq1d + ct.L_dot @ dq1d
    inv = arm.M(q) @ ddq + arm.V_m(q, ct.dq) @ ct.dq + arm.friction(ct.dq) + arm.G(q)
    np.testing.assert_allclose(f, inv, rtol=1e-12, atol=1e-12)
