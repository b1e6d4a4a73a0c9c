"""plant_models.contact and plant_models.plant: rigid reduced model, compliant wall, sensor."""

import numpy as np
import pytest

from plant_models.contact import ForceSensor
from plant_models.parameters import ParameterError
from plant_models.plant import ConstrainedArmPlant, PlantParameters

RNG = np.random.default_rng(11)


@pytest.fixture(params=[("wall", 2), ("wall", 3), ("circle", 2)])
def rigid_plant(request):
    surface, n = request.param
    if n == 3:
        P = PlantParameters(3, a=0.8, wall_x=1.6, q1_start=[0.9, -0.9], Fc=0.3)
    elif surface == "circle":
        P = PlantParameters(2, surface="circle", q1_start=1.45)
    else:
        P = PlantParameters(2)
    return ConstrainedArmPlant(P)


def test_rigid_lambda_is_affine_in_tau_and_satisfies_full_equation(rigid_plant):
    plant = rigid_plant
    x = plant.initial_state()
    x[plant.p:2 * plant.p] = RNG.uniform(-0.5, 0.5, plant.p)     # some tangential velocity
    t = plant.terms(x, tau_d=RNG.uniform(-0.1, 0.1, plant.n))
    lam0, B = t.lambda_affine()
    arm = plant.arm
    for _ in range(5):
        tau = RNG.uniform(-20, 20, plant.n)
        lam = t.lambda_true(tau)
        np.testing.assert_allclose(lam, lam0 + B @ tau, rtol=1e-12, atol=1e-10)
        # the full n-equation holds with q'' = L q1'' + L' q1' (equations.md)
        dq1 = x[plant.p:2 * plant.p]
        ddq = t.L @ t.ddq1(tau) + t.L_dot @ dq1
        tau_d = t.h - (t.M @ t.L_dot + t.V_m @ t.L) @ dq1 - arm.friction(t.dq) - arm.G(t.q)
        res = (arm.M(t.q) @ ddq + arm.V_m(t.q, t.dq) @ t.dq + arm.friction(t.dq) + arm.G(t.q)
               + tau_d - tau - t.J.T @ lam)
        assert np.max(np.abs(res)) < 1e-10
        # and the acceleration is tangent: J q'' + J' q' = 0
        assert abs((t.J @ ddq + t.J_dot @ t.dq)[0]) < 1e-10
    # a force command -J^T f appears one-for-one: B J^T = -I
    np.testing.assert_allclose(B @ t.J.T, -np.eye(plant.m), atol=1e-12)


def test_compliant_force_law():
    plant = ConstrainedArmPlant(PlantParameters(2, contact="compliant", k_env=1e4, d_env=100.0))
    c = plant.contact
    assert c.contact_force(np.array([0.001]), np.array([-1.0]))[0] == 0.0        # free space
    assert c.contact_force(np.array([-0.001]), np.array([0.0]))[0] == pytest.approx(10.0)
    assert c.contact_force(np.array([-0.001]), np.array([-0.01]))[0] == pytest.approx(11.0)
    assert c.contact_force(np.array([-0.001]), np.array([0.5]))[0] == 0.0        # pulling away


def test_sensor_first_order_lag():
    s = ForceSensor(0.02)
    assert s.derivative(np.array([2.0]), np.array([10.0]))[0] == pytest.approx(400.0)
    assert ForceSensor(0.0).ideal
    with pytest.raises(ValueError, match="sensor_tau"):
        ForceSensor(-1.0)


def test_plant_parameters_validate_with_named_values():
    with pytest.raises(ParameterError, match=r"plant\.m\[2\] = -1\.0: must be > 0"):
        ConstrainedArmPlant(PlantParameters(2, m=[1.0, -1.0]))
    with pytest.raises(ParameterError, match=r"plant\.contact = 'soft': must be one of rigid, compliant"):
        ConstrainedArmPlant(PlantParameters(2, contact="soft"))


def test_reduced_inertia_derivative_minus_2_LT_V1_is_skew():
    """d/dt(L^T M L) - 2 L^T V1 is skew (the property the Lyapunov proof uses)."""
    plant = ConstrainedArmPlant(PlantParameters(3, a=0.8, wall_x=1.6, q1_start=[0.9, -0.9]))
    kin, arm = plant.kin, plant.arm
    q1, dq1, eps = np.array([0.9, -0.9]), np.array([0.3, -0.7]), 1e-6

    def reduced_inertia(s):
        q1s = q1 + s * dq1
        q = np.concatenate([q1s, kin.Omega(q1s)])
        L = kin.terms(q).L
        return L.T @ arm.M(q) @ L

    A_dot = (reduced_inertia(eps) - reduced_inertia(-eps)) / (2 * eps)
    q = np.concatenate([q1, kin.Omega(q1)])
    t = kin.terms(q, dq1=dq1)
    M, Vm = arm.M_and_V_m(q, t.dq)
    N = A_dot - 2 * t.L.T @ (M @ t.L_dot + Vm @ t.L)
    assert np.max(np.abs(N + N.T)) < 1e-8
    assert np.max(np.abs(N)) > 0.1      # not trivially zero


@pytest.mark.parametrize("surface", ["wall", "circle"])
def test_two_joint_float_path_equals_the_general_matrices(surface):
    """RigidContact.terms_two_joint (floats, the FMU's hot path) against
    terms_general (the n-joint matrix formulas) at random states: equal to
    round-off, 1e-13 relative, in every term and in q1'' and lambda."""
    P = PlantParameters(2, surface="circle", q1_start=1.45) if surface == "circle" else PlantParameters(2)
    plant = ConstrainedArmPlant(P)
    rc = plant.contact
    q10 = float(P.q1_start[0])
    for _ in range(50):
        q1 = np.array([q10 + RNG.uniform(-0.05, 0.05)])
        dq1 = RNG.uniform(-1.0, 1.0, 1)
        tau_d = RNG.uniform(-1.0, 1.0, 2)
        a, b = rc.terms_two_joint(q1, dq1, tau_d), rc.terms_general(q1, dq1, tau_d)
        for name in ("q", "dq", "J", "J_dot", "L", "L_dot", "M", "V_m", "h", "B"):
            want = getattr(b, name)
            np.testing.assert_allclose(getattr(a, name), want, rtol=1e-13,
                                       atol=1e-13 * max(1.0, np.max(np.abs(want))), err_msg=name)
        tau = RNG.uniform(-20.0, 20.0, 2)
        np.testing.assert_allclose(a.ddq1(tau), b.ddq1(tau), rtol=1e-12, atol=1e-12)
        np.testing.assert_allclose(a.lambda_true(tau), b.lambda_true(tau), rtol=1e-12, atol=1e-11)
        np.testing.assert_allclose(a.tip_and_phi(), b.tip_and_phi(), atol=1e-15)
    # and the constraint-only terms the controller uses
    kin = plant.kin
    q = a.q
    fast = kin.terms(q)
    kin._two = False
    slow = kin.terms(q)
    kin._two = True
    for name in ("x", "J", "phi", "L"):
        np.testing.assert_allclose(getattr(fast, name), getattr(slow, name), rtol=1e-14, atol=1e-15)


def test_two_joint_float_path_reports_the_same_errors():
    plant = ConstrainedArmPlant(PlantParameters(2))
    from plant_models.surfaces import SingularContactError, UnreachableError
    with pytest.raises(UnreachableError, match="out of reach of the last link"):
        plant.contact.terms_two_joint(np.array([1.5]), np.array([0.0]))
    with pytest.raises(SingularContactError, match="J2 = dphi/dq2 is singular"):
        plant.contact.terms_two_joint(np.array([np.arccos(0.2)]), np.array([0.0]))


def test_two_joint_plant_derivative_equals_the_general_one():
    plant = ConstrainedArmPlant(PlantParameters(2))
    x = plant.initial_state() + np.array([0.01, 0.3, 4.0])
    tau = np.array([30.0, 5.0])
    fast = plant.derivative(x, plant.contact.terms_two_joint(x[:1], x[1:2]), tau)
    general = plant.derivative(x, plant.contact.terms_general(x[:1], x[1:2]), tau)
    np.testing.assert_allclose(fast, general, rtol=1e-12, atol=1e-12)


# -- the two-joint kernels (the plant FMU's native path) against the general matrix path -------
from conftest import UNEQUAL_ARM  # noqa: E402
from scipy.integrate import solve_ivp  # noqa: E402

from plant_models import contact as C  # noqa: E402
from plant_models.surfaces import SingularContactError, UnreachableError  # noqa: E402

#: unequal masses and links, friction and a tilted wall or a circle: every constant of
#: RigidContact.k counts (with the benchmark's ones, a1 a2 m2 = a2^2 m2 and the like)
TWO_JOINT = {
    "tilted": dict(UNEQUAL_ARM, q1_start=0.8),
    "circle": dict(m=[0.9, 1.4], a=[1.0, 0.8], surface="circle", circle_x=1.0, circle_y=0.3,
                   circle_R=0.45, Fv=0.2, Fc=0.6, q1_start=1.3),
}


@pytest.fixture(params=sorted(TWO_JOINT))
def two_joint(request):
    plant = ConstrainedArmPlant(PlantParameters(2, **TWO_JOINT[request.param]))
    assert plant.contact.two_joint
    return plant, float(PlantParameters(2, **TWO_JOINT[request.param]).q1_start[0])


def test_two_joint_floats_equal_the_general_path(two_joint):
    """RigidContact.terms for n = 2 (the float kernel rigid_two_joint) against terms_general
    (matrices, solves): the same equations evaluated apart, equal to round-off."""
    plant, q1s = two_joint
    rc = plant.contact
    for _ in range(5):
        q1, dq1 = np.array([q1s + RNG.uniform(-0.05, 0.05)]), RNG.uniform(-1, 1, 1)
        td = RNG.uniform(-0.5, 0.5, 2)
        a, b = rc.terms(q1, dq1, td), rc.terms_general(q1, dq1, td)
        assert isinstance(a, C.RigidTerms2)
        for name in ("q", "dq", "J", "J_dot", "L", "L_dot", "M", "V_m", "h", "B"):
            np.testing.assert_allclose(getattr(a, name), getattr(b, name), rtol=1e-11, atol=1e-12, err_msg=name)
        tau = RNG.uniform(-20, 20, 2)
        np.testing.assert_allclose(a.ddq1(tau), b.ddq1(tau), rtol=1e-11, atol=1e-12)
        np.testing.assert_allclose(a.lambda_true(tau), b.lambda_true(tau), rtol=1e-11, atol=1e-11)
        np.testing.assert_allclose(a.tip_and_phi(), b.tip_and_phi(), atol=1e-14)
        for ta, tb in zip(a.lambda_affine(), b.lambda_affine()):
            np.testing.assert_allclose(ta, tb, rtol=1e-11, atol=1e-11)
        # the disturbance reaches h, and a scalar one means both joints
        assert rc.terms(q1, dq1).h.tolist() == rc.terms(q1, dq1, 0.0).h.tolist()
        np.testing.assert_allclose(rc.terms(q1, dq1, 0.3).h, rc.terms_general(q1, dq1, 0.3).h, rtol=1e-12)


def test_a_guess_takes_the_general_path_on_its_own_branch(two_joint):
    """With q2_guess, terms follows Newton from the guess: the mirror branch's solution stays
    the mirror branch (the closed form would give the default one)."""
    plant, q1s = two_joint
    rc, kin = plant.contact, plant.kin
    q1 = np.array([q1s])
    down = kin.Omega(q1)
    from plant_models.surfaces import ConstrainedKinematics
    up = ConstrainedKinematics(kin.kin, kin.surface, branch=+1).Omega(q1)
    assert abs(up[0] - down[0]) > 0.1
    t = rc.terms(q1, np.zeros(1), q2_guess=up)
    np.testing.assert_allclose(t.q[1:], up, atol=1e-12)
    assert isinstance(t, C.RigidTerms)


def test_two_joint_failures_are_named():
    plant = ConstrainedArmPlant(PlantParameters(2))
    rc = plant.contact
    with pytest.raises(UnreachableError, match=r"^q1 = \[1\.5\]: the surface is out of reach"):
        rc.terms(np.array([1.5]), np.zeros(1))
    th1 = np.arccos(0.2)                       # the last link tangent to x = 1.2: J2 = 0
    q2 = plant.kin.Omega(np.array([th1]))[0]
    with pytest.raises(SingularContactError) as info:
        rc.terms(np.array([th1]), np.zeros(1))
    assert f"at q = {np.array2string(np.array([th1, q2]), precision=6)} " in str(info.value)
    f = np.empty(C.N_FIELDS)
    assert C.rigid_two_joint(rc.k, np.array([1.5]), 0.0, 0.0, 0.0, f) == C.OUT_OF_REACH
    assert C.rigid_two_joint(rc.k, np.array([th1]), 0.0, 0.0, 0.0, f) == C.SINGULAR


def test_two_joint_rates_and_outputs(two_joint):
    plant, q1s = two_joint
    rc = plant.contact
    x = np.array([q1s, 0.4, 6.0])
    tau, td = np.array([3.0, -2.0]), np.array([0.1, -0.2])
    g = rc.terms_general(x[:1], x[1:2], td)
    lam = g.lambda_true(tau)[0]
    r = C.two_joint_rates(0.0, x, tau, td, rc.k, 0.02)
    np.testing.assert_allclose(r, [0.4, g.ddq1(tau)[0], (lam - 6.0) / 0.02], rtol=1e-11)
    out = np.empty(9)
    assert C.two_joint_outputs(x, tau, td, rc.k, out, np.empty(C.N_FIELDS)) == C.OK
    np.testing.assert_allclose(out, [*g.q, *g.dq, 6.0, lam, g.tip_and_phi()[2], *g.tip_and_phi()[:2]],
                               rtol=1e-11, atol=1e-12)
    # q1 = 1.5 on the benchmark's wall x = 1.2: out of reach; the rates are NaN, no output
    k0, far = ConstrainedArmPlant(PlantParameters(2)).contact.k, np.array([1.5, 0.0, 0.0])
    assert np.isnan(C.two_joint_rates(0.0, far, tau, td, k0, 0.02)).all()
    out[:] = -1.0
    assert C.two_joint_outputs(far, tau, td, k0, out, np.empty(C.N_FIELDS)) == C.OUT_OF_REACH


def test_advance_two_joint_is_fourth_order_in_its_substep(two_joint):
    """advance_two_joint over 10 ms against DOP853 at rtol 1e-13: RK4's global error falls by
    2^4 = 16 per halving of the substep (the sensor state, the fastest mode at 1/T_s = 50/s,
    carries it); within 15 % of 16 once (substep / T_s) <= 1/8."""
    plant, q1s = two_joint
    k = plant.contact.k
    x = np.array([q1s, 0.3, 5.0])
    tau, td = np.array([3.0, -2.0]), np.array([0.1, -0.2])
    exact = solve_ivp(lambda t, y: C.two_joint_rates(t, y, tau, td, k, 0.02), (0.0, 1e-2), x,
                      method="DOP853", rtol=1e-13, atol=1e-13).y[:, -1]
    err = [abs(C.advance_two_joint(0.0, x, 1e-2, s, tau, td, k, 0.02) - exact)[2] for s in (2.5e-3, 1.25e-3)]
    assert 16 * 0.85 < err[0] / err[1] < 16 * 1.15
    # one step of the whole 10 ms when max_substep allows it: a larger error than four substeps
    one = abs(C.advance_two_joint(0.0, x, 1e-2, 1e-2, tau, td, k, 0.02) - exact)[2]
    assert one > 100 * err[0]


def test_compliant_terms_solve_the_equation_of_motion():
    """C1 with P1: q'' = M^-1 (tau + J^T lambda - V_m q' - F - G - tau_d), lambda the wall's
    spring-damper force at the penetration; the defaults are benchmark.md's wall."""
    plant = ConstrainedArmPlant(PlantParameters(2, contact="compliant", m=[1.3, 0.7], a=[1.1, 0.9]))
    cc, arm, kin = plant.contact, plant.arm, plant.kin
    assert (C.CompliantContact(arm, kin).k_env, C.CompliantContact(arm, kin).d_env) == (1e4, 100.0)
    q1 = np.array([0.8])
    q = np.concatenate([q1, kin.Omega(q1)]) + np.array([0.0, 0.002])    # pushed into the wall
    dq, tau, td = np.array([0.2, -0.3]), np.array([3.0, -2.0]), np.array([0.1, -0.2])
    t = cc.terms(q, dq, td)
    phi = kin.phi(q)[0]
    J = kin.J(q)
    assert phi < 0
    lam = max(0.0, 1e4 * -phi - 100.0 * (J @ dq)[0])
    np.testing.assert_allclose(t.lambda_true(), [lam], rtol=1e-12)
    np.testing.assert_allclose(t.lambda_true(tau), [lam], rtol=1e-12)
    ddq = t.ddq(tau)
    res = arm.M(q) @ ddq + arm.V_m(q, dq) @ dq + arm.friction(dq) + arm.G(q) + td - tau - J[0] * lam
    np.testing.assert_allclose(res, 0.0, atol=1e-10)
    np.testing.assert_allclose(t.tip_and_phi(), [*arm.forward_kinematics(q), phi], atol=1e-15)
    # on the surface exactly (delta = 0): no force, whatever the velocity
    assert cc.contact_force(np.array([0.0]), np.array([-5.0]))[0] == 0.0


def test_sensor_default_and_ideal_derivative():
    """benchmark.md: T_s = 20 ms; an ideal sensor's state does not move (zeros of its shape)."""
    assert ForceSensor().T_s == 0.02
    d = ForceSensor(0.0).derivative(np.array([2.0, 3.0]), np.array([10.0, 1.0]))
    assert d.tolist() == [0.0, 0.0]


def test_rigid_two_joint_writes_every_field():
    """Into a buffer of NaN: all 23 fields written, phi the surface's at the tip."""
    plant = ConstrainedArmPlant(PlantParameters(2, **TWO_JOINT["tilted"]))
    f = np.full(C.N_FIELDS, np.nan)
    assert C.rigid_two_joint(plant.contact.k, np.array([0.8]), 0.3, 0.1, -0.2, f) == C.OK
    assert np.isfinite(f).all()
    assert f[4] == plant.kin.surface.phi_xy(f[2], f[3])


def test_compliant_terms_need_no_L_and_default_to_no_disturbance():
    """The compliant wall holds at the tangent point (J2 = 0, where the rigid model's L is
    singular): it uses J only. No tau_d given is tau_d = 0."""
    plant = ConstrainedArmPlant(PlantParameters(2, contact="compliant"))
    q = np.array([0.4, -0.4])                        # theta2 = 0 on the wall x = 1.2: J2 = 0
    dq = np.array([0.1, 0.2])
    t = plant.contact.terms(q, dq)
    assert t.J[0, 1] == 0.0
    np.testing.assert_array_equal(t.ddq(np.zeros(2)), plant.contact.terms(q, dq, 0.0).ddq(np.zeros(2)))
    assert not np.array_equal(t.ddq(np.zeros(2)), plant.contact.terms(q, dq, 1.0).ddq(np.zeros(2)))


# -- ConstrainedArmPlant: what it builds from its parameters ------------------------------------
def test_the_plant_builds_the_arm_surface_and_contact_it_is_given():
    from plant_models.plant import make_kinematics
    P = PlantParameters(2, branch=1, k_env=2e4, d_env=150.0, contact="compliant", **TWO_JOINT["tilted"])
    plant = ConstrainedArmPlant(P)
    assert (plant.arm.g, plant.arm.Fv, plant.arm.Fc, plant.arm.eps) == (9.7, 0.4, 0.3, 0.07)
    assert plant.kin.branch == 1.0 and (plant.contact.k_env, plant.contact.d_env) == (2e4, 150.0)
    kin = make_kinematics(P)                         # the controller FMU's copy of the geometry
    np.testing.assert_array_equal(kin.surface.sp, plant.kin.surface.sp)
    np.testing.assert_array_equal(kin.a, plant.kin.a)
    assert kin.branch == 1.0
    assert PlantParameters().sizes["n"] == 2
    sizes = [(ConstrainedArmPlant(PlantParameters(2)).nx, 3),
             (ConstrainedArmPlant(PlantParameters(2, contact="compliant")).nx, 5),
             (ConstrainedArmPlant(PlantParameters(3, a=0.8, wall_x=1.6, q1_start=[0.9, -0.9])).nx, 5)]
    assert [a for a, _ in sizes] == [b for _, b in sizes]         # 2 n_c + m, n_c = p or n


def test_the_plant_starts_where_its_parameters_say():
    """x0 = [q1, q1', lambda_m] (rigid) or [q, L q1', lambda_m] with q on the surface (compliant)."""
    kw = dict(q1_start=0.8, dq1_start=0.3, lambda_start=4.0, **{k: v for k, v in TWO_JOINT["tilted"].items()
                                                                   if k != "q1_start"})
    rigid = ConstrainedArmPlant(PlantParameters(2, **kw))
    np.testing.assert_array_equal(rigid.initial_state(), [0.8, 0.3, 4.0])
    comp = ConstrainedArmPlant(PlantParameters(2, contact="compliant", **kw))
    x0 = comp.initial_state()
    q, dq = comp.kin.full_state(np.array([0.8]), np.array([0.3]))
    np.testing.assert_array_equal(x0, np.concatenate([q, dq, [4.0]]))
    assert abs(comp.kin.phi(x0[:2])[0]) < 1e-13 and dq[0] == 0.3


def test_plant_terms_take_the_closed_form_branch_and_no_disturbance_by_default():
    plant = ConstrainedArmPlant(PlantParameters(2, **TWO_JOINT["tilted"]))
    x = plant.initial_state()
    t0 = plant.terms(x)
    from plant_models.surfaces import ConstrainedKinematics
    mirror = ConstrainedKinematics(plant.kin.kin, plant.kin.surface, branch=+1).Omega(x[:1])
    plant._q2 = mirror                      # a remembered solution of the other branch: not followed
    np.testing.assert_array_equal(plant.terms(x).q, t0.q)
    np.testing.assert_array_equal(plant.terms(x).h, plant.terms(x, 0.0).h)
    assert not np.array_equal(plant.terms(x).h, plant.terms(x, 1.0).h)


def test_measured_force_is_the_sensor_state_or_the_true_force():
    x = np.array([0.8, 0.3, 4.0])
    assert ConstrainedArmPlant(PlantParameters(2)).measured_force(x, np.array([9.0])).tolist() == [4.0]
    ideal = ConstrainedArmPlant(PlantParameters(2, sensor_tau=0.0))
    assert ideal.measured_force(x, np.array([9.0])).tolist() == [9.0]


def test_plant_derivative_in_each_model():
    """x' = [q1', q1'', lambda_m'] (rigid) or [q', q'', lambda_m'] (compliant), lambda_m' =
    (lambda - lambda_m) / T_s, 0 for an ideal sensor; the rigid two-joint float path equals the
    terms' own q1'' and lambda; a disturbance reaches the compliant terms too."""
    tau = np.array([3.0, -2.0])
    for sensor_tau in (0.02, 0.0):
        plant = ConstrainedArmPlant(PlantParameters(2, sensor_tau=sensor_tau, **TWO_JOINT["tilted"]))
        x = plant.initial_state()
        x[1:] = [0.3, 4.0]
        t = plant.terms(x)
        acc, lam = t.ddq1(tau)[0], t.lambda_true(tau)[0]
        rate = (lam - 4.0) / 0.02 if sensor_tau else 0.0
        np.testing.assert_allclose(plant.derivative(x, t, tau), [0.3, acc, rate], rtol=1e-14)
        np.testing.assert_allclose(plant.derivative(x, t, tau, lam_true=np.array([lam])), [0.3, acc, rate], rtol=1e-14)
        given = plant.derivative(x, t, tau, lam_true=np.array([lam + 1.0]))     # a given force is the one used
        assert given[2] == pytest.approx((lam + 1.0 - 4.0) / 0.02 if sensor_tau else 0.0, rel=1e-14)
    plant = ConstrainedArmPlant(PlantParameters(2, contact="compliant", **TWO_JOINT["tilted"]))
    x = plant.initial_state()
    x[1] += 0.002                                     # into the wall
    x[2:4] = [0.2, -0.1]
    t = plant.terms(x)
    d = plant.derivative(x, t, tau)
    np.testing.assert_array_equal(d[:2], [0.2, -0.1])
    np.testing.assert_array_equal(d[2:4], t.ddq(tau))
    assert d[4] == (t.lambda_true()[0] - x[4]) / 0.02
    assert not np.array_equal(plant.terms(x, 0.5).ddq(tau), t.ddq(tau))
