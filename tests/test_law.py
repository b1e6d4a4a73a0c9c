"""fmu_controller.network and fmu_controller.law against a direct reading of equations.md."""

import math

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


# -- the compiled law (the controller FMU's path) against equations.md in matrix form -----------
from fmu_controller import kernels as K  # noqa: E402


def _law_case(n, p, m, N_h, external=False, learning=True, seed=5):
    rng = np.random.default_rng(seed)
    W, V, z = rng.normal(0, 0.3, (N_h + 1, n)), rng.normal(0, 0.5, (5 * p + 1, N_h)), rng.normal(0, 0.2, m)
    meas = dict(q1=rng.uniform(-1, 1, p), dq1=rng.uniform(-1, 1, p), L=rng.uniform(-1, 1, (n, p)),
                J=rng.uniform(-1, 1, (m, n)), lam_m=rng.uniform(5, 15, m), lam_d=rng.uniform(5, 15, m))
    ref = np.vstack([rng.uniform(-1, 1, p), rng.uniform(0.2, 1.0, p), rng.uniform(0.5, 3.0, p)])
    # Lambda, F, G, kappa, Kv, Kf, KI, Kz, ZB, N_h, learning, external (kernels.CONSTANTS)
    c = np.array([4.0, 9.0, 7.0, 0.03, 11.0, 2.5, 1.7, 0.4, 3.0, N_h, float(learning), float(external)])
    return W, V, z, meas, ref, c


def _direct(t, W, V, z, meas, ref, c):
    """tau and the weight rates read off equations.md with dense matrices (numpy, no loops)."""
    Lam, F, G, kappa, Kv, Kf, KI, Kz, ZB = c[:9]
    if c[11]:
        q1d, dq1d, ddq1d = ref
    else:
        off, A, w = ref
        q1d, dq1d, ddq1d = off + A * np.sin(w * t), A * w * np.cos(w * t), -A * w ** 2 * np.sin(w * t)
    e, de = q1d - meas["q1"], dq1d - meas["dq1"]
    r = de + Lam * e
    Lr = meas["L"] @ r
    x = np.concatenate([[1.0], e, de, q1d, dq1d, ddq1d])
    s = 1.0 / (1.0 + np.exp(-(V.T @ x)))
    sh = np.append(s, 1.0)
    shp = sigma_hat_prime_matrix(s)
    nLr = np.linalg.norm(Lr)
    Zn = math.sqrt(np.sum(W ** 2) + np.sum(V ** 2))
    J, lam_m, lam_d = meas["J"], meas["lam_m"], meas["lam_d"]
    tau = (W.T @ sh + Kv * Lr - J.T @ (lam_d + Kf * (lam_d - lam_m)) + Kz * (Zn + ZB) * Lr
           - J.T @ (KI * z))
    if c[10]:
        Wd = F * np.outer(sh, Lr) - F * np.outer(shp @ (V.T @ x), Lr) - kappa * F * nLr * W
        Vd = G * np.outer(x, shp.T @ W @ Lr) - kappa * G * nLr * V
    else:
        Wd, Vd = np.zeros_like(W), np.zeros_like(V)
    return tau, e, r, np.concatenate([Wd.ravel(), Vd.ravel(), lam_d - lam_m])


@pytest.mark.parametrize("n, p, m, external, learning", [(2, 1, 1, False, True), (3, 2, 1, False, True),
                                                         (3, 1, 2, False, True), (3, 2, 1, True, True),
                                                         (2, 1, 1, False, False)])
def test_law_rates_and_outputs_against_the_equations(n, p, m, external, learning):
    """K0-K7, N1-N2 through law_rates and law_outputs against _direct: the loops sum in
    another order than BLAS, so to 1e-12 relative. m = 2 puts two forces on each joint."""
    W, V, z, meas, ref, c = _law_case(n, p, m, 4, external, learning)
    t = 0.37
    xc = np.concatenate([W.ravel(), V.ravel(), z])
    tau, e, r, rates = _direct(t, W, V, z, meas, ref, c)
    got = K.law_rates(t, xc, meas["q1"], meas["dq1"], meas["L"], meas["lam_m"], meas["lam_d"], ref, c)
    np.testing.assert_allclose(got, rates, rtol=1e-12, atol=1e-13)
    out = np.empty(n + 2 * p + m + 2)
    K.law_outputs(t, xc, meas["q1"], meas["dq1"], meas["J"], meas["L"], meas["lam_m"], meas["lam_d"], ref, c, out)
    expected = np.concatenate([tau, e, r, meas["lam_d"] - meas["lam_m"],
                               [np.linalg.norm(W), np.linalg.norm(V)]])
    np.testing.assert_allclose(out, expected, rtol=1e-12, atol=1e-13)


def test_reference_kernel_is_the_sine_and_its_derivatives():
    off, A, w = np.array([0.3, -0.2]), np.array([0.7, 1.3]), np.array([1.9, 0.6])
    for t in (0.0, 0.41, 2.3):
        q, dq, ddq = K.reference(t, off, A, w)
        np.testing.assert_allclose(q, off + A * np.sin(w * t), rtol=1e-15, atol=1e-16)
        np.testing.assert_allclose(dq, A * w * np.cos(w * t), rtol=1e-15)
        np.testing.assert_allclose(ddq, -A * w * w * np.sin(w * t), rtol=1e-15, atol=1e-16)
        got = K.reference_at(t, np.vstack([off, A, w]), False)
        np.testing.assert_array_equal(np.array(got), np.array([q, dq, ddq]))
    rows = np.arange(6.0).reshape(3, 2)
    np.testing.assert_array_equal(np.array(K.reference_at(5.0, rows, True)), rows)


def test_advance_weights_is_rk4_of_the_rates_with_the_measurements_held():
    """One communication step of 10 ms in substeps of 1 ms against DOP853 of the directly
    written rates (rtol 1e-12): RK4's error at (rate * substep)^5 is below 1e-9 here."""
    from scipy.integrate import solve_ivp
    W, V, z, meas, ref, c = _law_case(2, 1, 1, 4)
    xc = np.concatenate([W.ravel(), V.ravel(), z])
    nW = W.size

    def rhs(t, y):
        Wt, Vt = y[:nW].reshape(W.shape), y[nW:nW + V.size].reshape(V.shape)
        return _direct(t, Wt, Vt, y[nW + V.size:], meas, ref, c)[3]

    exact = solve_ivp(rhs, (0.2, 0.21), xc, method="DOP853", rtol=1e-12, atol=1e-14).y[:, -1]
    got = K.advance_weights(0.2, xc, 0.01, 1e-3, meas["q1"], meas["dq1"], meas["L"], meas["lam_m"],
                            meas["lam_d"], ref, c)
    np.testing.assert_allclose(got, exact, rtol=1e-9, atol=1e-11)
    np.testing.assert_allclose(got[-1], z[0] + 0.01 * (meas["lam_d"] - meas["lam_m"])[0], rtol=1e-12)


# -- NNHybridLaw (the monolithic reference's and computed torque's path) ------------------------
from conftest import UNEQUAL_ARM as ARM  # noqa: E402


def test_nn_law_equals_the_equations():
    """NNHybridLaw.terms(...).tau and .derivative against _direct (equations.md with matrices),
    at a measured q off the surface (the law takes J and L where it is measured)."""
    params = ControllerParameters(2, Lambda=4.0, Kv=11.0, Kf=2.5, KI=1.7, F_gain=9.0, G_gain=7.0, kappa=0.03,
                                  Kz=0.4, ZB=3.0, N_h=4, q1_offset=0.7, q1_amplitude=0.4, q1_omega=1.9,
                                  lambda_d=12.0, **ARM)
    law = NNHybridLaw(params)
    c = law.constants()
    assert dict(zip(K.CONSTANTS, c)) == {"Lambda": 4.0, "F": 9.0, "G": 7.0, "kappa": 0.03, "Kv": 11.0, "Kf": 2.5,
                                         "KI": 1.7, "Kz": 0.4, "ZB": 3.0, "N_h": 4, "learning": 1.0, "external": 0.0}
    rng = np.random.default_rng(9)
    W, V = rng.normal(0, 0.3, law.shape_W), rng.normal(0, 0.5, law.shape_V)
    xc = law.pack(W, V, np.array([0.25]))
    q, dq, lam_m = np.array([0.8, -1.9]), np.array([0.3, -0.4]), np.array([9.0])
    ct = law.kin.terms(q)
    meas = dict(q1=q[:1], dq1=dq[:1], L=ct.L, J=ct.J, lam_m=lam_m, lam_d=np.array([12.0]))
    t = 0.37
    ref = np.vstack(law.reference.coefficients)
    tau, e, r, rates = _direct(t, W, V, np.array([0.25]), meas, ref, c)
    terms = law.terms(law.reference(t), q, dq, xc)
    np.testing.assert_allclose(terms.tau(lam_m), tau, rtol=1e-12)
    np.testing.assert_allclose(terms.e, e, rtol=1e-14)
    np.testing.assert_allclose(terms.r, r, rtol=1e-14)
    np.testing.assert_allclose(law.derivative(terms, lam_m), rates, rtol=1e-12, atol=1e-14)
    assert not hasattr(law.terms(law.reference(t), q, dq, xc, torque=False), "tau0")
    # the arm and the wall it was given
    assert (law.arm.g, law.arm.Fv, law.arm.Fc, law.arm.eps) == (9.7, 0.4, 0.3, 0.07)
    np.testing.assert_array_equal(law.arm.m, [1.3, 0.7])
    np.testing.assert_allclose(law.kin.surface.sp, plant_models_wall().sp)
    assert NNHybridLaw(ControllerParameters(2, branch=1, **ARM)).kin.branch == 1.0
    assert law.kin.branch == -1.0


def plant_models_wall():
    from plant_models.surfaces import Wall
    return Wall((1.3, 0.2), (-1.0, -0.3))


def test_computed_torque_gives_the_plant_the_acceleration_it_aims_at():
    """mode = computed_torque, tau = f(x) + K_v L r - J^T(...) + K_f J^T lambda_m with the exact
    f of (K2). At q1 = q1d - e, q1' = q1d' + Lambda e (so e' = -Lambda e and r = 0) the plant
    (the rigid reduced model, tested on its own) answers q1'' = q1d'' + Lambda e' =
    q1d'' - Lambda^2 e: the force terms act along J^T, which L^T removes."""
    ctrl = NNHybridLaw(ControllerParameters(2, mode="computed_torque", Lambda=4.0, Kf=2.5, KI=1.7, **ARM))
    plant = ConstrainedArmPlant(PlantParameters(2, **ARM))
    assert ctrl.computed_torque and not ctrl.learning
    xc = ctrl.initial_state()
    xc[-1] = 0.3                                            # a force integral
    for t, e in ((0.4, 0.02), (1.3, -0.05), (2.2, 0.0)):
        q1d, dq1d, ddq1d, lam_d = ctrl.reference(t)
        q1, dq1 = q1d - e, dq1d + 4.0 * e
        q, dq = plant.kin.full_state(q1, dq1)
        tau = ctrl.terms((q1d, dq1d, ddq1d, lam_d), q, dq, xc).tau(np.array([7.0]))
        got = plant.contact.terms(q1, dq1).ddq1(tau)
        np.testing.assert_allclose(got, ddq1d - 16.0 * e, rtol=1e-10, atol=1e-10)
    # a second velocity at the same q: the cached constraint terms follow q' too
    tau1 = ctrl.terms((q1d, dq1d, ddq1d, lam_d), q, dq, xc).tau(np.array([7.0]))
    tau2 = ctrl.terms((q1d, dq1d, ddq1d, lam_d), q, 2 * dq, xc).tau(np.array([7.0]))
    fresh = NNHybridLaw(ctrl.params).terms((q1d, dq1d, ddq1d, lam_d), q, 2 * dq, xc).tau(np.array([7.0]))
    np.testing.assert_array_equal(tau2, fresh)
    assert np.max(np.abs(tau2 - tau1)) > 1e-3


def test_reference_trajectory_and_initial_state():
    params = ControllerParameters(2, q1_offset=0.7, q1_amplitude=0.4, q1_omega=1.9, lambda_d=12.0)
    ref = NNHybridLaw(params).reference
    for t in (0.0, 0.37, 0.37, 1.1):                       # the same t twice: the remembered value
        q, dq, ddq, lam_d = ref(t)
        np.testing.assert_allclose(q, 0.7 + 0.4 * np.sin(1.9 * t), rtol=1e-15)
        np.testing.assert_allclose(dq, 0.4 * 1.9 * np.cos(1.9 * t), rtol=1e-15)
        np.testing.assert_allclose(ddq, -0.4 * 1.9 ** 2 * np.sin(1.9 * t), rtol=1e-15, atol=1e-17)
        np.testing.assert_array_equal(lam_d, [12.0])
    from fmu_controller.law import reference_trajectory
    np.testing.assert_array_equal(reference_trajectory(params, 0.37)[0], ref(0.37)[0])
    law = NNHybridLaw(ControllerParameters(2, N_h=3))
    W, V = np.full(law.shape_W, 0.5), np.full(law.shape_V, -0.25)
    W0, V0 = law.initial_weights()
    np.testing.assert_array_equal(law.unpack(law.initial_state(W, V))[0], W)
    np.testing.assert_array_equal(law.unpack(law.initial_state(W, V))[1], V)
    np.testing.assert_array_equal(law.unpack(law.initial_state(W=W))[1], V0)
    np.testing.assert_array_equal(law.unpack(law.initial_state(V=V))[0], W0)
    assert ControllerParameters().sizes["n"] == 2 and len(ControllerParameters().m) == 2


def test_computed_torque_closed_loop_is_the_error_dynamics_of_equations_md():
    """Anywhere (r != 0): L^T M L r' = -(L^T V1 + K_v L^T L) r (equations.md's error dynamics
    with f exact, the force terms removed by L^T), so the plant answers
    q1'' = q1d'' + Lambda e' + (L^T M L)^-1 (L^T V1 + K_v L^T L) r; and its contact force moves
    by B (tau - f - K_v L r) = (1 + K_f) lambda_d + K_I z - K_f lambda_m (B J^T = -I)."""
    ctrl = NNHybridLaw(ControllerParameters(2, mode="computed_torque", Lambda=4.0, Kv=11.0, Kf=2.5, KI=1.7, **ARM))
    plant = ConstrainedArmPlant(PlantParameters(2, **ARM))
    xc = ctrl.initial_state()
    xc[-1] = 0.3
    lam_m = np.array([7.0])
    for t, e, dq1 in ((0.4, 0.02, 0.5), (1.3, -0.05, -0.3)):
        q1d, dq1d, ddq1d, lam_d = ctrl.reference(t)
        q1, dq1 = q1d - e, np.array([dq1])
        de, r = dq1d - dq1, dq1d - dq1 + 4.0 * (q1d - q1)
        g = plant.contact.terms_general(q1, dq1)
        L, M, V1 = g.L, g.M, g.M @ g.L_dot + g.V_m @ g.L
        tau = ctrl.terms((q1d, dq1d, ddq1d, lam_d), g.q, g.dq, xc).tau(lam_m)
        expected = ddq1d + 4.0 * de + np.linalg.solve(L.T @ M @ L, (L.T @ V1 + 11.0 * L.T @ L) @ r)
        np.testing.assert_allclose(plant.contact.terms(q1, dq1).ddq1(tau), expected, rtol=1e-9, atol=1e-9)
        f = ctrl.f_exact(g.q, g.dq, ctrl._constraint_terms(g.q, g.dq), q1d - q1, de, dq1d, ddq1d)
        lam = g.lambda_true(tau) - g.lambda_true(f + 11.0 * (L @ r))
        np.testing.assert_allclose(lam, 3.5 * lam_d + 1.7 * 0.3 - 2.5 * lam_m, rtol=1e-9)


def test_learning_off_still_integrates_the_force_error_and_the_constants_say_external():
    law = NNHybridLaw(ControllerParameters(2, learning=False, KI=1.7, lambda_d=12.0))
    assert not law.learning
    q, dq = np.array([0.8, -1.9]), np.array([0.3, -0.4])
    terms = law.terms(law.reference(0.2), q, dq, law.initial_state())
    d = law.derivative(terms, np.array([9.0]))
    np.testing.assert_array_equal(d[:-1], 0.0)
    assert d[-1] == 3.0                                    # z' = lambda_d - lambda_m
    assert law.constants()[11] == 0.0 and law.constants()[10] == 0.0
    ext = NNHybridLaw(ControllerParameters(2, use_external_reference=True))
    assert ext.constants()[11] == 1.0


def test_the_law_reuses_its_constraint_terms_and_reference_within_a_step():
    """Inside a communication step the inputs are held: every Runge-Kutta stage sees the same
    measured q, so J and L are computed once per q (and per q' with computed torque, whose L'
    needs it); the reference is computed once per time (two stages share each midpoint)."""
    for mode, calls in (("nn", 1), ("computed_torque", 2)):
        law = NNHybridLaw(ControllerParameters(2, mode=mode))
        count = []
        terms = law.kin.terms
        law.kin.terms = lambda *a, **k: count.append(1) or terms(*a, **k)
        q, xc = np.array([0.8, -1.9]), law.initial_state()
        for dq in (np.array([0.3, -0.4]), np.array([0.3, -0.4]), np.array([0.1, 0.2])):
            law.terms(law.reference(0.2), q, dq, xc)
        assert len(count) == calls, mode
        law.terms(law.reference(0.2), q + 1e-3, dq, xc)
        assert len(count) == calls + 1
    ref = NNHybridLaw(ControllerParameters(2)).reference
    assert ref(0.25) is ref(0.25) and ref(0.5) is not ref(0.25)
