"""plant_models.surfaces: phi, J, J', Omega, L, L' for the wall and the circle."""

import math

import numpy as np
import pytest

from plant_models.arm import PlanarKinematics
from plant_models.surfaces import (Circle, ConstrainedKinematics, SingularContactError,
                                   UnreachableError, Wall)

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
