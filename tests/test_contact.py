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
