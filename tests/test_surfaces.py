"""plant_models.surfaces: phi, J, J', Omega, L, L' for the wall and the circle."""

import math

import numpy as np
import pytest

from plant_models.arm import PlanarKinematics
from plant_models.surfaces import Circle, ConstrainedKinematics, SingularContactError, UnreachableError, Wall

CASES = {
    # benchmark wall x = 1.2, its three-link variant, a tilted wall, the circle
    "wall2": (PlanarKinematics([1.0, 1.0]), Wall((1.2, 0.0), (-1.0, 0.0)), [[0.6], [1.0], [1.3]]),
    "wall3": (PlanarKinematics([0.8, 0.8, 0.8]), Wall((1.6, 0.0), (-1.0, 0.0)),
              [[0.9, -0.9], [0.6, -0.5], [0.8, -1.1]]),
    "tilted": (PlanarKinematics([1.0, 0.9]), Wall((1.1, 0.3), (-1.0, -0.4)), [[0.5], [0.8], [1.0]]),
    "circle": (PlanarKinematics([1.0, 1.0]), Circle((1.0, 0.2), 0.4), [[0.9], [1.25], [1.6]]),
}


@pytest.fixture(params=sorted(CASES))
def case(request):
    kin, surface, points = CASES[request.param]
    return ConstrainedKinematics(kin, surface, branch=-1), [np.array(p) for p in points]


def test_benchmark_closed_forms():
    ck = ConstrainedKinematics(PlanarKinematics([1.0, 1.0]), Wall((1.2, 0), (-1, 0)))
    for q1 in (0.6, 1.1, 1.3):
        assert ck.Omega(np.array([q1]))[0] == pytest.approx(
            -math.acos((1.2 - math.cos(q1)) / 1.0) - q1, abs=1e-14)
    circ = ConstrainedKinematics(PlanarKinematics([1.0, 1.0]), Circle((1.0, 0.2), 0.4))
    q1 = 1.45
    d = np.array([1.0, 0.2]) - np.array([math.cos(q1), math.sin(q1)])
    D = np.hypot(*d)
    expected = math.atan2(d[1], d[0]) - math.acos((1 + D**2 - 0.16) / (2 * D)) - q1
    assert circ.Omega(np.array([q1]))[0] == pytest.approx(expected, abs=1e-14)
    assert expected == pytest.approx(-2.51140, abs=1e-5)
    three = ConstrainedKinematics(PlanarKinematics([0.8] * 3), Wall((1.6, 0), (-1, 0)))
    assert three.Omega(np.array([0.9, -0.9]))[0] == pytest.approx(-1.18274, abs=1e-5)


def test_constraint_holds_and_JL_vanishes(case):
    ck, points = case
    for q1 in points:
        q2 = ck.Omega(q1)
        q = np.concatenate([q1, q2])
        assert np.max(np.abs(ck.phi(q))) < 1e-12
        t = ck.terms(q)
        assert np.max(np.abs(t.J @ t.L)) < 1e-12
        # Newton from a nearby guess lands on the same branch
        np.testing.assert_allclose(ck.Omega(q1, guess=q2 + 0.05), q2, atol=1e-12)


def test_L_is_dOmega_dq1_and_derivatives_match_finite_differences(case):
    ck, points = case
    rng = np.random.default_rng(7)
    eps = 1e-6
    for q1 in points:
        dq1 = rng.uniform(-1, 1, ck.p)
        q = np.concatenate([q1, ck.Omega(q1)])
        t = ck.terms(q, dq1=dq1)
        # L = [I; dOmega/dq1]
        cols = [(ck.Omega(q1 + eps * e) - ck.Omega(q1 - eps * e)) / (2 * eps) for e in np.eye(ck.p)]
        np.testing.assert_allclose(t.L[ck.p:], np.column_stack(cols), atol=1e-8)
        # L' and J' along the motion q1(s) = q1 + s dq1 on the surface
        def at(s):
            q1s = q1 + s * dq1
            qs = np.concatenate([q1s, ck.Omega(q1s)])
            return ck.terms(qs)
        tp, tm = at(eps), at(-eps)
        np.testing.assert_allclose(t.L_dot, (tp.L - tm.L) / (2 * eps), atol=1e-7)
        np.testing.assert_allclose(t.J_dot, (tp.J - tm.J) / (2 * eps), atol=1e-7)
        np.testing.assert_allclose(t.dq, t.L @ dq1, atol=1e-15)


def test_J_dot_off_the_surface_matches_finite_differences(case):
    ck, _ = case
    rng = np.random.default_rng(3)
    q, dq = rng.uniform(-1, 1, ck.n), rng.uniform(-1, 1, ck.n)
    eps = 1e-6
    J, Jd = ck.J_and_J_dot(q, dq)
    np.testing.assert_allclose(Jd, (ck.J(q + eps * dq) - ck.J(q - eps * dq)) / (2 * eps), atol=1e-8)
    Jfd = np.column_stack([(ck.phi(q + eps * e) - ck.phi(q - eps * e)) / (2 * eps) for e in np.eye(ck.n)])
    np.testing.assert_allclose(J, Jfd, atol=1e-9)


def test_unreachable_point_raises_clear_error():
    ck = ConstrainedKinematics(PlanarKinematics([1.0, 1.0]), Wall((1.2, 0), (-1, 0)))
    with pytest.raises(UnreachableError, match=r"q1 = \[1\.5\].*out of reach"):
        ck.Omega(np.array([1.5]))
    circ = ConstrainedKinematics(PlanarKinematics([1.0, 1.0]), Circle((1.0, 0.2), 0.4))
    with pytest.raises(UnreachableError, match="out of reach"):
        circ.Omega(np.array([0.5]))


def test_singular_J2_raises_clear_error():
    # at q1 = arccos(0.2) the last link is horizontal and just touches x = 1.2: J2 = 0
    ck = ConstrainedKinematics(PlanarKinematics([1.0, 1.0]), Wall((1.2, 0), (-1, 0)))
    q1 = np.array([math.acos(0.2)])
    q = np.concatenate([q1, ck.Omega(q1)])
    with pytest.raises(SingularContactError, match="J2 = dphi/dq2 is singular at q ="):
        ck.terms(q)


def test_branches_are_mirror_images():
    kin = PlanarKinematics([1.0, 1.0])
    up = ConstrainedKinematics(kin, Wall((1.2, 0), (-1, 0)), branch=+1)
    down = ConstrainedKinematics(kin, Wall((1.2, 0), (-1, 0)), branch=-1)
    q1 = np.array([1.1])
    th_up = q1[0] + up.Omega(q1)[0]
    th_down = q1[0] + down.Omega(q1)[0]
    assert th_up == pytest.approx(-th_down, abs=1e-14)   # mirrored about the wall's normal
    for ck in (up, down):
        assert abs(ck.phi(np.concatenate([q1, ck.Omega(q1)]))[0]) < 1e-14


def test_bad_surface_parameters():
    with pytest.raises(ValueError, match="normal"):
        Wall((1, 0), (0, 0))
    with pytest.raises(ValueError, match="radius"):
        Circle((1, 0), -0.1)


# -- the kernels (S1, S2, R1-R3), each against the geometry it stands for -------------------
from types import SimpleNamespace  # noqa: E402

from plant_models import surfaces as S  # noqa: E402

RNG = np.random.default_rng(11)


def _points(k=20):
    return RNG.uniform(-2, 2, (k, 2))


def test_wall_phi_grad_and_closing_angle_against_geometry():
    w = Wall((1.1, 0.3), (-3.0, -4.0))                       # normal (-0.6, -0.8) once normalized
    np.testing.assert_allclose(w.normal, [-0.6, -0.8], rtol=1e-15)
    assert w.point.dtype == float and w.sp[4] == math.atan2(0.8, 0.6)   # psi: towards the wall
    for x, y in _points():
        assert S.surface_phi(S.WALL, w.sp, x, y) == pytest.approx(-0.6 * (x - 1.1) - 0.8 * (y - 0.3), abs=1e-15)
        assert w.phi_xy(x, y) == S.surface_phi(S.WALL, w.sp, x, y) == w.phi_x(np.array([x, y]))[0]
        assert S.surface_grad(S.WALL, w.sp, x, y) == (w.normal[0], w.normal[1])
        assert S.surface_grad_dot(S.WALL, w.sp, x, y, 0.3, -0.7) == (0.0, 0.0)
    np.testing.assert_array_equal(w.grad_x(None), [w.normal])
    np.testing.assert_array_equal(w.grad_dot_x(None, None), np.zeros((1, 2)))
    _closing_angles_put_the_tip_on(w, a_n=0.9)


def test_circle_phi_grad_and_closing_angle_against_geometry():
    c = Circle((1.0, 0.2), 0.4)
    assert c.centre.dtype == float and list(c.sp) == [1.0, 0.2, 0.4, 0.0, 0.0]
    eps = 1e-6
    for x, y in _points():
        rho = math.hypot(x - 1.0, y - 0.2)
        assert c.phi_xy(x, y) == pytest.approx(rho - 0.4, abs=1e-15)
        assert c.phi_x(np.array([x, y]))[0] == c.phi_xy(x, y)
        u = np.array([x - 1.0, y - 0.2]) / rho
        np.testing.assert_allclose(c.grad_x(np.array([x, y])), [u], rtol=1e-14)
        xd = RNG.uniform(-1, 1, 2)          # d/dt grad phi, by central differences along x'
        fd = (c.grad_x(np.array([x, y]) + eps * xd) - c.grad_x(np.array([x, y]) - eps * xd)) / (2 * eps)
        np.testing.assert_allclose(c.grad_dot_x(np.array([x, y]), xd), fd, atol=1e-8)
    _closing_angles_put_the_tip_on(c, a_n=0.9)
    # P at the centre: no direction (c NaN, psi 0); at distance exactly 1 a number
    assert S.surface_closing_angle(S.CIRCLE, c.sp, 1.0, 0.2, 0.9)[0] == 0.0
    assert math.isnan(S.surface_closing_angle(S.CIRCLE, c.sp, 1.0, 0.2, 0.9)[1])
    psi, cc = S.surface_closing_angle(S.CIRCLE, c.sp, 0.0, 0.2, 0.9)                  # D = 1
    assert psi == 0.0 and cc == pytest.approx((0.81 + 1.0 - 0.16) / 1.8, rel=1e-15)


def _closing_angles_put_the_tip_on(surface, a_n):
    """(psi, c): a link of length a_n from P at theta = psi +- arccos(c) ends on the surface,
    and |c| > 1 where no such link reaches it (its distance to P then is over a_n)."""
    reached = 0
    for Px, Py in _points(40):
        psi, c = S.surface_closing_angle(surface.kind, surface.sp, Px, Py, a_n)
        if abs(c) <= 1:
            reached += 1
            for th in (psi + math.acos(c), psi - math.acos(c)):
                assert abs(surface.phi_xy(Px + a_n * math.cos(th), Py + a_n * math.sin(th))) < 1e-12
        else:      # every direction misses: the closest tip is still off the surface
            tips = [(Px + a_n * math.cos(t), Py + a_n * math.sin(t)) for t in np.linspace(-np.pi, np.pi, 721)]
            assert min(abs(surface.phi_xy(*tp)) for tp in tips) > 0
    assert 5 <= reached < 40


def test_wrap_angle_into_minus_pi_pi():
    for a in (-100.0, -7.0, -3.5, -0.2, 0.0, 0.1, 3.3, 4 * math.pi + 0.5, 10.0):
        w = S.wrap_angle(a)
        assert -math.pi <= w <= math.pi
        k = (a - w) / (2 * math.pi)
        assert k == pytest.approx(round(k), abs=1e-12)
    assert S.wrap_angle(0.1) == 0.1 and S.wrap_angle(2 * math.pi + 0.5) == pytest.approx(0.5, abs=1e-15)


def test_closed_form_q2_puts_the_tip_on_the_surface_for_three_links():
    """Omega's kernel on surfaces where the tip's height counts (the tilted wall, the circle):
    phi at [q1, q2] vanishes on both branches; c is the kernel's own test of reach."""
    kin = PlanarKinematics([0.7, 0.6, 0.9])
    for surface in (Wall((1.1, 0.3), (-1.0, -0.4)), Circle((0.9, 0.6), 0.5)):
        for branch in (-1.0, 1.0):
            ck = ConstrainedKinematics(kin, surface, branch)
            hits = 0
            for q1 in RNG.uniform(-1.5, 1.5, (30, 2)):
                q2, c = S.closed_form_q2(ck.a, surface.kind, surface.sp, branch, q1)
                if abs(c) <= 1:
                    hits += 1
                    assert abs(ck.phi(np.concatenate([q1, [q2]]))[0]) < 1e-12
                    assert -math.pi <= q2 <= math.pi
                else:
                    assert math.isnan(q2)
            assert hits >= 3


def test_closed_form_q2_at_the_limit_of_reach():
    """cos = -1 exactly (the wall a_n beyond P, in the direction pointing away): one solution,
    the link pointing straight away; cos = -1.5: none."""
    a = np.array([2.0, 1.0])
    w = Wall((1.0, 0.0), (-1.0, 0.0))        # phi(P) = -(2 - 1) = -1 = -a_n at q1 = 0
    q2, c = S.closed_form_q2(a, S.WALL, w.sp, -1.0, np.array([0.0]))
    assert c == -1.0 and abs(q2) == pytest.approx(math.pi, abs=1e-15)
    q2, c = S.closed_form_q2(a, S.WALL, Wall((0.5, 0.0), (-1.0, 0.0)).sp, -1.0, np.array([0.0]))
    assert c == -1.5 and math.isnan(q2)


def test_two_joint_position_and_J_L_against_the_general_path():
    for surface in (Wall((1.1, 0.3), (-1.0, -0.4)), Circle((1.0, 0.2), 0.4)):
        ck = ConstrainedKinematics(PlanarKinematics([1.0, 0.9]), surface)
        for q in RNG.uniform(-2, 2, (10, 2)):
            r = S.two_joint_position(1.0, 0.9, surface.kind, surface.sp, q[0], q[1])
            x = ck.kin.forward_kinematics(q)
            np.testing.assert_allclose(r[4:6], x, atol=1e-15)
            np.testing.assert_allclose(r[6:8], surface.grad_x(x)[0], atol=1e-15)
            np.testing.assert_allclose(r[8:10], ck.J(q)[0], atol=1e-14)
            J, L = np.empty((1, 2)), np.empty((2, 1))
            assert S.two_joint_J_L(ck.a, surface.kind, surface.sp, q, J, L)
            np.testing.assert_allclose(J, ck.J(q), atol=1e-14)
            np.testing.assert_allclose(L, ck.L(ck.J(q), q), rtol=1e-12)
            t = ck.terms(q)
            np.testing.assert_array_equal(t.x, r[4:6])
            assert t.phi[0] == surface.phi_xy(*r[4:6]) and t.dq is None
            np.testing.assert_array_equal(t.L, [[1.0], [r[10]]])


def test_J2_of_exactly_zero_and_one():
    """The wall x = 1.2: J2 = a2 sin(theta2), exactly 0 at theta2 = 0 (L2 infinite, J2 singular)
    and exactly a2 = 1 at theta2 = pi/2 (L2 = -J1)."""
    w = Wall((1.2, 0.0), (-1.0, 0.0))
    r = S.two_joint_position(1.0, 1.0, S.WALL, w.sp, 0.4, -0.4)
    assert r[9] == 0.0 and r[10] == math.inf
    J, L = np.empty((1, 2)), np.empty((2, 1))
    assert not S.two_joint_J_L(np.array([1.0, 1.0]), S.WALL, w.sp, np.array([0.4, -0.4]), J, L)
    r = S.two_joint_position(1.0, 1.0, S.WALL, w.sp, 0.4, math.pi / 2 - 0.4)
    assert r[9] == math.sin(0.4 + (math.pi / 2 - 0.4)) and r[10] == -r[8] / r[9]


def test_regular_J2_at_its_threshold():
    reach = 2.0
    assert S.regular_J2(S.J2_SINGULAR * reach, reach)
    assert not S.regular_J2(np.nextafter(S.J2_SINGULAR * reach, 0), reach)
    assert not S.regular_J2(-1e-9, reach) and S.regular_J2(-2.1e-9, reach)
    assert not S.regular_J2(math.nan, reach)


def test_singular_messages_name_the_configuration():
    ck = ConstrainedKinematics(PlanarKinematics([1.0, 1.0]), Wall((1.2, 0), (-1, 0)))
    with pytest.raises(SingularContactError) as info:
        ck.two_joint_position(0.4, -0.4)
    assert str(info.value) == ("J2 = dphi/dq2 is singular at q = [ 0.4 -0.4]"
                               " (the last link is tangent to the surface)")
    assert ck.two_joint_position(0.4, -0.4, with_L=False)[10] is None
    with pytest.raises(SingularContactError, match=r"singular at q = \[ 0\.4 -0\.4\] "):
        ck.terms(np.array([0.4, -0.4]), dq=np.zeros(2))
    with pytest.raises(SingularContactError, match=r"singular at q = \[\] "):
        ck.L(np.array([[0.3, 0.0]]))
    with pytest.raises(SingularContactError, match=r"singular at q = \[ 0\.4 -0\.4\] "):
        ck.check_J2_two_joint(0.0, 0.4, -0.4)
    ck.check_J2_two_joint(1e-3, 0.4, -0.4)                        # regular: nothing raised
    with pytest.raises(SingularContactError, match=r"singular at q = \[ 0\.123457 -0\.123457\] "):
        ck.check_J2_two_joint(0.0, 0.12345678, -0.12345678)        # six decimals


def test_unreachable_messages():
    ck = ConstrainedKinematics(PlanarKinematics([1.0, 1.0]), Wall((1.2, 0), (-1, 0)))
    with pytest.raises(UnreachableError) as info:
        ck.Omega([1.5])
    c = (1.2 - math.cos(1.5)) / 1.0
    assert str(info.value) == (f"q1 = [1.5]: the surface is out of reach of the last link"
                               f" (cos = {c:.6g} outside [-1, 1])")
    circ = ConstrainedKinematics(PlanarKinematics([1.0, 1.0]), Circle((1.0, 0.0), 0.5))
    with pytest.raises(UnreachableError, match=r"^the last joint sits at the circle's centre$"):
        circ.Omega(np.array([0.0]))
    with pytest.raises(ValueError, match=r"^q1 has shape \(2,\), expected \(1,\)$"):
        ck.Omega(np.array([0.5, 0.5]))
    with pytest.raises(UnreachableError) as info:     # the wall at x = 5, out of the arm's reach of 2
        ConstrainedKinematics(PlanarKinematics([1.0, 1.0]), Wall((5.0, 0), (-1, 0))).Omega([0.5], guess=[0.1])
    m = __import__("re").fullmatch(r"q1 = \[0\.5\]: Newton found no point on the surface"
                                   r" \(\|phi\| = (\S+) after 30 iterations\)", str(info.value))
    assert m and float(m.group(1)) >= 3.0 - 1e-3                  # the tip stays 3 m short at least


def test_newton_stops_at_its_tolerance():
    """Newton returns the guess itself when |phi| <= newton_tol * reach (2 here: the product is
    exact), and steps when |phi| is above it."""
    ck = ConstrainedKinematics(PlanarKinematics([1.0, 1.0]), Wall((1.2, 0), (-1, 0)))
    q1 = np.array([0.9])
    guess = ck.Omega(q1) + 1e-4
    err = abs(ck.phi(np.concatenate([q1, guess]))[0])
    ck.newton_tol = err / 2.0
    np.testing.assert_array_equal(ck.Omega(q1, guess=guess), guess)
    ck.newton_tol = np.nextafter(err, 0) / 2.0
    assert ck.Omega(q1, guess=guess)[0] != guess[0]
    ck.newton_tol = err * 0.75                 # above err / reach, below err: stops only with the reach
    np.testing.assert_array_equal(ck.Omega(q1, guess=guess), guess)


def test_full_state_is_on_the_surface_with_the_velocity_L_dq1():
    ck = ConstrainedKinematics(PlanarKinematics([0.8, 0.8, 0.8]), Wall((1.6, 0), (-1, 0)))
    q1, dq1 = np.array([0.9, -0.9]), np.array([0.3, -0.2])
    q, dq = ck.full_state(q1, dq1)
    np.testing.assert_array_equal(q[:2], q1)
    assert abs(ck.phi(q)[0]) < 1e-13
    eps = 1e-6                                  # q' = d/ds [q1 + s q1', Omega(q1 + s q1')]
    qp, _ = ck.full_state(q1 + eps * dq1, dq1)
    qm, _ = ck.full_state(q1 - eps * dq1, dq1)
    np.testing.assert_allclose(dq, (qp - qm) / (2 * eps), atol=1e-8)
    q_g, _ = ck.full_state([0.9, -0.9], [0.3, -0.2], guess=q[2:] + 0.01)   # Newton, lists
    np.testing.assert_allclose(q_g, q, atol=1e-12)


def test_J_and_J_dot_on_the_two_joint_arm_at_a_singular_L():
    """J' needs no L: at the tangent point (J2 = 0, L undefined) J_and_J_dot still answers."""
    ck = ConstrainedKinematics(PlanarKinematics([1.0, 1.0]), Wall((1.2, 0), (-1, 0)))
    q, dq = np.array([0.4, -0.4]), np.array([0.2, 0.1])
    J, Jd = ck.J_and_J_dot(q, dq)
    eps = 1e-6
    np.testing.assert_allclose(Jd, (ck.J(q + eps * dq) - ck.J(q - eps * dq)) / (2 * eps), atol=1e-8)
    t = ck.terms(q, dq=dq, with_L=False)
    assert t.phi[0] == ck.phi(q)[0]


def test_branch_and_sizes():
    kin = PlanarKinematics([1.0, 1.0])
    assert [ConstrainedKinematics(kin, Wall(), b).branch for b in (-1, -0.5, 0, 0.5, 1)] == [-1, -1, 1, 1, 1]
    ck = ConstrainedKinematics(PlanarKinematics([1.0, 1.0, 1.0]), Wall())
    assert (ck.n, ck.m, ck.p) == (3, 1, 2)


def test_defaults_are_the_benchmark_surfaces():
    """benchmark.md: the wall x = 1.2 (free space towards the base), the circle of radius 0.4
    about (1.0, 0.2)."""
    w, c = Wall(), Circle()
    np.testing.assert_array_equal(w.point, [1.2, 0.0])
    np.testing.assert_array_equal(w.normal, [-1.0, 0.0])
    np.testing.assert_array_equal(c.centre, [1.0, 0.2])
    assert c.radius == 0.4


def test_make_surface_from_parameters():
    p = SimpleNamespace(surface="wall", wall_x=1.1, wall_y=0.3, wall_nx=-1.0, wall_ny=-0.4,
                        circle_x=0.9, circle_y=0.6, circle_R=0.5)
    np.testing.assert_array_equal(S.make_surface(p).sp, Wall((1.1, 0.3), (-1.0, -0.4)).sp)
    p.surface = "circle"
    np.testing.assert_array_equal(S.make_surface(p).sp, Circle((0.9, 0.6), 0.5).sp)
    p.surface = "plane"
    with pytest.raises(ValueError, match=r"^surface = 'plane': must be 'wall' or 'circle'$"):
        S.make_surface(p)


@pytest.mark.parametrize("make, text", [
    (lambda: Wall((1, 0), (0, 0)), "wall normal = (0, 0): must be a non-zero vector"),
    (lambda: Wall((1, 0), (math.inf, 0)), "wall normal = (inf, 0): must be a non-zero vector"),
    (lambda: Circle((1, 0), 0.0), "circle radius = 0.0: must be > 0"),
    (lambda: Circle((1, 0), math.nan), "circle radius = nan: must be > 0")])
def test_surface_parameters_refused_with_their_value(make, text):
    with pytest.raises(ValueError) as info:
        make()
    assert str(info.value) == text


# -- two constraints: the tip held at the corner of two walls (m = 2) --------------------------
class Corner:
    """Two walls at once, phi = [phi_1, phi_2]: a test surface of m = 2 for the general path."""

    m = 2
    kind = None

    def __init__(self, w1, w2):
        self.walls = (w1, w2)

    def phi_x(self, x):
        return np.array([w.phi_x(x)[0] for w in self.walls])

    def grad_x(self, x):
        return np.array([w.normal for w in self.walls])

    def grad_dot_x(self, x, xdot):
        return np.zeros((2, 2))


def test_two_constraints_by_newton():
    kin = PlanarKinematics([0.8, 0.8, 0.8])
    ck = ConstrainedKinematics(kin, Corner(Wall((1.3, 0.0), (-1.0, 0.0)), Wall((0.0, 0.9), (0.0, -1.0))))
    assert (ck.n, ck.m, ck.p) == (3, 2, 1)
    with pytest.raises(S.ConstraintError, match=r"^Omega needs a guess for more than one constraint$"):
        ck.Omega([0.3])
    q1 = np.array([0.3])
    q2 = ck.Omega(q1, guess=[0.6, 0.4])
    q = np.concatenate([q1, q2])
    np.testing.assert_allclose(kin.forward_kinematics(q), [1.3, 0.9], atol=1e-12)
    eps = 1e-6
    t = ck.terms(q, dq1=np.array([1.0]))
    fd = (ck.Omega(q1 + eps, guess=q2) - ck.Omega(q1 - eps, guess=q2)) / (2 * eps)
    np.testing.assert_allclose(t.L[1:, 0], fd, atol=1e-7)
    np.testing.assert_allclose(t.J @ t.L, 0.0, atol=1e-12)
    # parallel walls: J2's rows parallel, cond(J2) > 1e12: singular
    par = ConstrainedKinematics(kin, Corner(Wall((1.3, 0.0), (-1.0, 0.0)), Wall((1.0, 0.0), (-1.0, 0.0))))
    with pytest.raises(SingularContactError, match=r"singular at q = \[0\.3 0\.6 0\.4\] \(cond\(J2\) = "
                                                   r"\S+ > 1e12: the constraints do not fix the last 2 joints\)$"):
        par.L(par.J(np.array([0.3, 0.6, 0.4])), np.array([0.3, 0.6, 0.4]))
    with pytest.raises(ValueError, match=r"^n = 2 joints leave no free coordinate for m = 2$"):
        ConstrainedKinematics(PlanarKinematics([1.0, 1.0]), ck.surface)


def test_J_L_kernel_writes_both_entries_and_takes_the_reach_of_both_links():
    """two_joint_J_L into arrays full of NaN: both entries of J written. The reach is
    a1 + a2 = 1.5: J2 = a2 sin(theta2) = 1.2e-9 is singular (below 1.5e-9), and would not be
    with a reach of 1.0."""
    w = Wall((1.2, 0.0), (-1.0, 0.0))
    a = np.array([1.0, 0.5])
    J, L = np.full((1, 2), np.nan), np.full((2, 1), np.nan)
    assert S.two_joint_J_L(a, S.WALL, w.sp, np.array([0.4, 0.3]), J, L)
    assert np.isfinite(J).all() and np.isfinite(L).all()
    q = np.array([0.4, -0.4 + 2.4e-9])
    assert not S.two_joint_J_L(a, S.WALL, w.sp, q, J, L)
    assert J[0, 1] == pytest.approx(1.2e-9, rel=1e-6)
    assert S.regular_J2(J[0, 1], 1.0)


def test_messages_carry_six_decimals_and_the_configuration():
    ck = ConstrainedKinematics(PlanarKinematics([1.0, 1.0]), Wall((1.2, 0), (-1, 0)))
    with pytest.raises(UnreachableError, match=r"^q1 = \[1\.534568\]: the surface is out of reach"):
        ck.Omega([1.5345678])
    with pytest.raises(UnreachableError, match=r"^q1 = \[0\.123457\]: Newton found no point"):
        ConstrainedKinematics(PlanarKinematics([1.0, 1.0]), Wall((5.0, 0), (-1, 0))).Omega([0.1234567], guess=[0.1])
    # Newton meets the singular J2 of theta2 = 0 on its way (phi != 0 there): named with q
    with pytest.raises(SingularContactError, match=r"singular at q = \[ 0\.4 -0\.4\] "):
        ck.Omega([0.4], guess=[-0.4])
    # full_state at the tangent point: L is singular, named with the whole q
    q1 = np.array([math.acos(0.2)])
    q = np.concatenate([q1, ck.Omega(q1)])
    with pytest.raises(SingularContactError) as info:
        ck.full_state(q1, [0.1])
    assert f"at q = {np.array2string(q, precision=6)} " in str(info.value)
    # a position-only evaluation needs no L: no error at the tangent point
    t = ck.terms(q, with_L=False)
    assert abs(t.J[0, 1]) < 1e-9 and not hasattr(t, "L")


def test_full_state_follows_the_guess_onto_its_branch():
    kin = PlanarKinematics([1.0, 1.0])
    down = ConstrainedKinematics(kin, Wall((1.2, 0), (-1, 0)), branch=-1)
    up = ConstrainedKinematics(kin, Wall((1.2, 0), (-1, 0)), branch=+1)
    q1 = np.array([1.1])
    q_up, _ = up.full_state(q1, [0.2])
    q_g, dq_g = down.full_state(q1, [0.2], guess=q_up[1:] + 0.01)
    np.testing.assert_allclose(q_g, q_up, atol=1e-12)
    assert abs(q_g[1] - down.full_state(q1, [0.2])[0][1]) > 0.1
    np.testing.assert_allclose(dq_g, up.full_state(q1, [0.2])[1], atol=1e-12)


def test_surfaces_hold_their_points_as_floats():
    """Integer coordinates (a user's Wall((1, 0))) are kept as floats: the kernels' five-float
    array and the attributes agree."""
    w, c = Wall((1, 0), (-1, 0)), Circle((1, 0), 1)
    assert w.point.dtype == float and c.centre.dtype == float and w.normal.dtype == float
    assert w.sp.dtype == float and c.sp.dtype == float and isinstance(c.radius, float)


@pytest.mark.parametrize("kind", [2, -1])
def test_an_unknown_surface_kind_raises(kind):
    """A kind that is neither WALL nor CIRCLE is refused by name, compiled and as Python,
    where before every kernel took it for a circle."""
    from plant_models.contact import surface_constants
    sp = np.array([1.0, 0.2, 0.4, 0.0, 0.0])
    for f in (S.surface_phi, getattr(S.surface_phi, "py_func", S.surface_phi)):
        with pytest.raises(ValueError, match="unknown surface kind"):
            f(kind, sp, 1.0, 0.5)
    for f, args in ((S.surface_grad, (1.0, 0.5)), (S.surface_grad_dot, (1.0, 0.5, 0.1, 0.0)),
                    (S.surface_closing_angle, (0.3, 0.2, 0.8))):
        with pytest.raises(ValueError, match="unknown surface kind"):
            f(kind, sp, *args)
    with pytest.raises(ValueError, match="unknown surface kind"):
        S.surface_into(float(kind), 1.2, 0.0, -1.0, 0.0, 1.0, 0.2, 0.4, -1.0, np.empty(7))
    with pytest.raises(ValueError, match=f"surface kind {kind}: must be WALL"):
        surface_constants(kind, sp, -1.0)
    assert S.surface_phi(S.CIRCLE, sp, 1.0, 0.5) == pytest.approx(math.hypot(0.0, 0.3) - 0.4, abs=1e-15)
