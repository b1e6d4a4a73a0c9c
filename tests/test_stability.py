"""experiments.stability: the sampled-data force loop against closed forms."""

import math

import numpy as np
import pytest

from experiments.scenarios import make_scenario
from experiments.stability import ForceLoop, force_loop_for, spectral_radius, stability_limit


@pytest.mark.parametrize("Kf", [1.5, 2.0, 5.0, 10.0, 50.0])
def test_rigid_sensor_limit_is_the_zoh_closed_form(Kf):
    """lambda_{k+1} = a lambda_k - K_f (1 - a) lambda_k + c with a = exp(-h/T_s):
    stable while h < T_s ln((K_f + 1)/(K_f - 1)); for small h/T_s that is the
    spec's T_s > h (1 + K_f)/2."""
    Ts = 0.02
    h_star = Ts * math.log((Kf + 1) / (Kf - 1))
    assert stability_limit(ForceLoop(Kf=Kf, sensor_tau=Ts)) == pytest.approx(h_star, rel=1e-3)
    a = math.exp(-0.5 * h_star / Ts)
    assert spectral_radius(ForceLoop(Kf=Kf, sensor_tau=Ts), 0.5 * h_star) == pytest.approx(abs(a - Kf * (1 - a)), rel=1e-9)


def test_rigid_sensor_stable_at_every_step_for_Kf_below_one():
    assert stability_limit(ForceLoop(Kf=0.9, sensor_tau=0.02)) == math.inf


@pytest.mark.parametrize("Kf", [0.5, 1.5, 2.0, 10.0])
def test_delay_coupled_ideal_sensing_has_spectral_radius_Kf(Kf):
    loop = ForceLoop(Kf=Kf, sensor_tau=0.0, delay=True)
    for h in (1e-4, 1e-3, 1e-2):
        assert spectral_radius(loop, h) == pytest.approx(Kf)
    assert stability_limit(loop) == (0.0 if Kf > 1 else math.inf)
    # solved at each point, the algebraic loop leaves nothing to destabilize
    assert stability_limit(ForceLoop(Kf=Kf, sensor_tau=0.0)) == math.inf


def test_compliant_wall_limit_shrinks_with_stiffness():
    limits = []
    for ke, de in ((1e3, 30.0), (1e4, 100.0), (1e5, 200.0)):
        sc = make_scenario("default", {"plant.contact": "compliant", "plant.k_env": ke, "plant.d_env": de,
                                       "plant.sensor_tau": 0})
        loop = force_loop_for(sc, ideal=True)
        assert 0.3 < loop.m_n < 3.0
        limits.append(stability_limit(loop))
    assert limits[0] > limits[1] > limits[2] > 0


def _van_loan(A, B, h):
    """``(Phi, Gamma)`` of the zero-order-hold discretization, from one matrix
    exponential of ``[[A, B], [0, 0]] h`` (independent of python-control's c2d)."""
    from scipy.linalg import expm
    n, m = A.shape[0], B.shape[1]
    M = np.zeros((n + m, n + m))
    M[:n, :n], M[:n, n:] = A, B
    E = expm(M * h)
    return E[:n, :n], E[:n, n:]


@pytest.mark.parametrize("sensor_tau", [0.0, 0.02])
@pytest.mark.parametrize("h", [1e-4, 1e-3, 1e-2, 3e-2])
def test_compliant_loop_against_its_physics_discretized_independently(sensor_tau, h):
    """The normal dynamics at a spring-damper wall, written here from the physics: the
    tip's penetration delta with m_n delta'' = -(k delta + d delta') - u, the force
    lambda = k delta + d delta', the sensor lambda_m' = (lambda - lambda_m) / T_s, the
    feedback u = K_f lambda_m (or lambda without a sensor). Its sampled closed loop
    (zero-order hold by Van Loan's matrix exponential) has the spectral radius that
    experiments.stability computes, to 1e-9, at every step; and the limit it finds is where
    this radius crosses 1."""
    from experiments.stability import ForceLoop, spectral_radius, stability_limit
    k, d, m, Kf = 1e4, 100.0, 0.8, 2.0
    loop = ForceLoop(Kf=Kf, contact="compliant", sensor_tau=sensor_tau, k_env=k, d_env=d, m_n=m)
    if sensor_tau > 0:
        A = np.array([[0.0, 1.0, 0.0], [-k / m, -d / m, 0.0], [k / sensor_tau, d / sensor_tau, -1.0 / sensor_tau]])
        B = np.array([[0.0], [-1.0 / m], [0.0]])
        C = np.array([[0.0, 0.0, 1.0]])
    else:
        A = np.array([[0.0, 1.0], [-k / m, -d / m]])
        B = np.array([[0.0], [-1.0 / m]])
        C = np.array([[k, d]])
    Phi, Gam = _van_loan(A, B, h)
    rho = max(abs(np.linalg.eigvals(Phi + Gam @ (Kf * C))))
    assert spectral_radius(loop, h) == pytest.approx(rho, rel=1e-9, abs=1e-12)
    if h == 1e-4:
        h_star = stability_limit(loop)
        def radius(s):
            return max(abs(np.linalg.eigvals(_phi_gam(A, B, C, Kf, s))))
        assert radius(h_star * (1 - 1e-3)) < 1.0 < radius(h_star * (1 + 1e-3))


def _phi_gam(A, B, C, Kf, h):
    Phi, Gam = _van_loan(A, B, h)
    return Phi + Gam @ (Kf * C)


@pytest.mark.parametrize("contact, sensor_tau", [("rigid", 0.02), ("compliant", 0.0), ("compliant", 0.02)])
@pytest.mark.parametrize("h", [1e-3, 1e-2])
def test_the_delay_broken_loop_against_its_own_discretization(contact, sensor_tau, h):
    """u_k = K_f y_(k-1) (a master breaking the loop by a one-step delay): one more state
    holding the last output; its radius as above, from the physics and Van Loan."""
    from experiments.stability import ForceLoop, spectral_radius
    k, d, m, Kf, Ts = 1e4, 100.0, 0.8, 2.0, sensor_tau
    loop = ForceLoop(Kf=Kf, contact=contact, sensor_tau=Ts, k_env=k, d_env=d, m_n=m, delay=True)
    if contact == "rigid":                    # the reduced model: lambda = lambda_0 - u at once; sensor as above
        A, B, C = np.array([[-1.0 / Ts]]), np.array([[-1.0 / Ts]]), np.array([[1.0]])
    elif Ts > 0:
        A = np.array([[0.0, 1.0, 0.0], [-k / m, -d / m, 0.0], [k / Ts, d / Ts, -1.0 / Ts]])
        B, C = np.array([[0.0], [-1.0 / m], [0.0]]), np.array([[0.0, 0.0, 1.0]])
    else:
        A, B, C = np.array([[0.0, 1.0], [-k / m, -d / m]]), np.array([[0.0], [-1.0 / m]]), np.array([[k, d]])
    Phi, Gam = _van_loan(A, B, h)
    n = A.shape[0]
    M = np.zeros((n + 1, n + 1))
    M[:n, :n], M[:n, n:], M[n, :n] = Phi, Gam * Kf, C[0]
    assert spectral_radius(loop, h) == pytest.approx(max(abs(np.linalg.eigvals(M))), rel=1e-9)


def test_the_normal_mass_is_the_arms_by_its_closed_form():
    """m_n = 1 / (J M^-1 J^T) of the default two-link arm on the wall x = 1.2 m, the
    worst (smallest) over the reference's period, computed here from the benchmark's
    closed forms: point masses m1, m2 at the elbow and the tip, so M11 = (m1 + m2) a1^2
    + m2 a2^2 + 2 m2 a1 a2 cos q2, M12 = m2 a2^2 + m2 a1 a2 cos q2, M22 = m2 a2^2; the
    wall's J = dx_tip/dq; q2 from x_tip = 1.2 on the elbow branch of the start point."""
    from experiments.stability import force_loop_for
    sc = make_scenario("default", {"plant.contact": "compliant"})
    a1, a2 = sc.plant.a
    m1, m2 = sc.plant.m
    C = sc.ctrl
    t = np.linspace(0.0, 2 * math.pi / C.q1_omega[0], 25)
    q1 = C.q1_offset[0] + C.q1_amplitude[0] * np.sin(C.q1_omega[0] * t)
    s12 = -np.arccos((sc.plant.wall_x - a1 * np.cos(q1)) / a2)      # q1 + q2 (the start point's branch)
    q2 = s12 - q1
    worst = math.inf
    for x, y, z in zip(q1, q2, s12):
        M = np.array([[(m1 + m2) * a1**2 + m2 * a2**2 + 2 * m2 * a1 * a2 * math.cos(y),
                       m2 * a2**2 + m2 * a1 * a2 * math.cos(y)],
                      [m2 * a2**2 + m2 * a1 * a2 * math.cos(y), m2 * a2**2]])
        J = np.array([-a1 * math.sin(x) - a2 * math.sin(z), -a2 * math.sin(z)])
        worst = min(worst, 1.0 / float(J @ np.linalg.solve(M, J)))
    assert force_loop_for(sc, ideal=True).m_n == pytest.approx(worst, rel=1e-9)


def test_force_loop_for_carries_the_contact_the_delay_and_the_wall():
    """The loop of a scenario: its contact (rigid or compliant), the delay asked for, the
    wall's stiffness and damping, the sensor (none with ideal sensing), K_f. These killed
    the three mutants docs/mutation.md listed open (contact=None, delay=None, d_env dropped)."""
    sc = make_scenario("default")
    loop = force_loop_for(sc, ideal=False)
    assert (loop.contact, loop.delay, loop.Kf, loop.sensor_tau) == ("rigid", False, sc.ctrl.Kf, 0.02)
    assert force_loop_for(sc, ideal=True, delay=True).delay is True
    assert force_loop_for(sc, ideal=True).sensor_tau == 0.0
    sc = make_scenario("default", {"plant.contact": "compliant", "plant.k_env": "2e4", "plant.d_env": "123"})
    loop = force_loop_for(sc, ideal=False)
    assert (loop.contact, loop.k_env, loop.d_env) == ("compliant", 2e4, 123.0)
    # and they matter: the damping moves the predicted limit
    other = make_scenario("default", {"plant.contact": "compliant", "plant.k_env": "2e4", "plant.d_env": "10"})
    assert stability_limit(force_loop_for(other, False)) != stability_limit(loop)


def test_zoh_is_scipys_cont2discrete_to_the_bit():
    """:func:`experiments.stability.zoh` is ``scipy.signal.cont2discrete(..., "zoh")``, the
    discretization python-control's ``c2d`` calls, bit for bit, on the loops' own shapes
    (1, 2 and 3 states, one input) at steps from 1 us to 1 s; and it is the discretization:
    Phi = e^(-h/T_s), Gam = e^(-h/T_s) - 1 for the rigid sensor loop (A = B = -1/T_s)."""
    from scipy.signal import cont2discrete

    from experiments.stability import zoh

    rng = np.random.default_rng(3)
    for n in (1, 2, 3):
        for _ in range(20):
            A, B = rng.normal(size=(n, n)) * 10 ** rng.uniform(0, 2), rng.normal(size=(n, 1))
            for h in (1e-6, 1e-4, 1e-3, 0.02, 1.0):
                Phi, Gam = zoh(A, B, h)
                Ad, Bd, *_ = cont2discrete((A, B, np.eye(n), np.zeros((n, 1))), h, method="zoh")
                assert np.array_equal(Phi, Ad) and np.array_equal(Gam, Bd), (n, h)
    Ts, h = 0.02, 1e-3
    Phi, Gam = zoh(np.array([[-1 / Ts]]), np.array([[-1 / Ts]]), h)
    assert Phi[0, 0] == pytest.approx(math.exp(-h / Ts), rel=1e-14)
    assert Gam[0, 0] == pytest.approx(math.exp(-h / Ts) - 1.0, rel=1e-12)
