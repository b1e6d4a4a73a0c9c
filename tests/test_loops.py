"""cosim.loops against independent computations: SCCs against the reachability relation,
solve_small against numpy's LAPACK, Newton's calls and test against their definitions.

Written to kill the mutants mutmut left alive in cosim/loops.py (docs/mutation.md)."""

import itertools
import math

import numpy as np
import pytest

from cosim.loops import (
    FD_REL,
    AlgebraicLoopError,
    converged,
    newton,
    no_convergence,
    singular_jacobian,
    solve_small,
    strongly_connected_components,
)


# -- strongly connected components ------------------------------------------------------
def _reach(nodes, succ):
    """The reflexive-transitive closure by repeated squaring of the adjacency (independent
    of Tarjan)."""
    idx = {v: i for i, v in enumerate(nodes)}
    n = len(nodes)
    r = np.eye(n, dtype=bool)
    for v, ws in succ.items():
        for w in ws:
            r[idx[v], idx[w]] = True
    for _ in range(max(1, math.ceil(math.log2(max(n, 2))))):
        r = r | (r.astype(int) @ r.astype(int) > 0)
    return idx, r


@pytest.mark.parametrize("seed", range(12))
def test_components_are_the_mutually_reachable_sets_in_topological_order(seed):
    rng = np.random.default_rng(seed)
    n = int(rng.integers(1, 14))
    nodes = [f"v{i}" for i in range(n)]
    p = rng.uniform(0.05, 0.4)
    succ = {v: [w for w in nodes if rng.random() < p] for v in nodes}
    comps = strongly_connected_components(nodes, succ)
    idx, r = _reach(nodes, succ)
    # a partition of the nodes
    assert sorted(itertools.chain(*comps)) == sorted(nodes)
    # each component is exactly the set of nodes mutually reachable with any of its members
    for comp in comps:
        v = comp[0]
        expected = {w for w in nodes if r[idx[v], idx[w]] and r[idx[w], idx[v]]}
        assert set(comp) == expected
    # topological: an edge between components goes from an earlier one to a later one
    where = {v: k for k, comp in enumerate(comps) for v in comp}
    for v, ws in succ.items():
        for w in ws:
            assert where[v] <= where[w]


def test_components_of_a_chain_a_cycle_and_missing_successor_lists():
    succ = {"a": ["b"], "b": ["c"], "c": ["b", "d"]}          # d has no entry
    comps = strongly_connected_components(["a", "b", "c", "d"], succ)
    assert [sorted(c) for c in comps] == [["a"], ["b", "c"], ["d"]]
    assert strongly_connected_components([], {}) == []
    assert strongly_connected_components(["x"], {"x": ["x"]}) == [["x"]]


# -- solve_small -----------------------------------------------------------------------------
@pytest.mark.parametrize("n", [1, 2, 3, 4, 6])
def test_solve_small_is_lapacks_solution_to_the_conditioning(n):
    """Against numpy.linalg.solve: the difference within 1e-13 cond(A) relative (two backward
    stable solvers agree to about eps cond(A))."""
    rng = np.random.default_rng(n)
    for _ in range(20):
        A = rng.normal(size=(n, n))
        b = rng.normal(size=n)
        x = solve_small(A, b)
        ref = np.linalg.solve(A, b)
        assert np.max(np.abs(x - ref)) <= 1e-13 * np.linalg.cond(A) * max(1.0, np.max(np.abs(ref)))


def test_solve_small_pivots_on_the_largest_entry():
    """A tiny leading pivot: without row exchanges the elimination loses every digit
    (x1 = 0 instead of 1); with partial pivoting both unknowns come out to round-off. A
    zero leading entry needs an exchange too, and a later, smaller pivot is not taken
    over a larger one."""
    x = solve_small([[1e-20, 1.0], [1.0, 1.0]], [1.0, 2.0])
    np.testing.assert_allclose(x, [1.0, 1.0], rtol=1e-15)
    assert solve_small([[0.0, 2.0], [3.0, 0.0]], [4.0, 9.0]).tolist() == [3.0, 2.0]
    # column 0 holds 1, -5, 4: the pivot is -5 (the largest magnitude, not the largest value)
    A = [[1.0, 2.0, 0.5], [-5.0, 1.0, 2.0], [4.0, -3.0, 1.0]]
    b = [1.0, 2.0, 3.0]
    np.testing.assert_allclose(solve_small(A, b), np.linalg.solve(A, b), rtol=1e-14)
    assert solve_small([[4.0]], [2.0]).tolist() == [0.5]          # x = b / a for one unknown
    assert solve_small([[3.0]], [1.0])[0] == 1.0 / 3.0


def test_solve_small_refuses_a_zero_pivot_and_leaves_its_inputs_alone():
    with pytest.raises(ZeroDivisionError, match="zero pivot"):
        solve_small([[1.0, 2.0], [2.0, 4.0]], [1.0, 1.0])
    with pytest.raises(ZeroDivisionError):
        solve_small([[0.0]], [1.0])
    A, b = [[2.0, 1.0], [1.0, 3.0]], [1.0, 2.0]
    solve_small(A, b)
    assert A == [[2.0, 1.0], [1.0, 3.0]] and b == [1.0, 2.0]


def test_solve_small_back_substitutes_every_row():
    """An upper-triangular system (no elimination): the back substitution alone, against
    the hand-computed solution."""
    A = [[2.0, 1.0, -1.0], [0.0, 4.0, 2.0], [0.0, 0.0, 5.0]]
    b = [1.0, 10.0, 10.0]        # z = 2, y = (10 - 4) / 4 = 1.5, x = (1 - 1.5 + 2) / 2 = 0.75
    assert solve_small(A, b).tolist() == [0.75, 1.5, 2.0]


# -- converged and Newton ---------------------------------------------------------------------
def test_converged_is_its_formula_at_the_boundary():
    tol = 1e-10
    assert converged(np.array([2e-10]), np.array([1.0]), tol)          # 2e-10 <= 1e-10 (1 + 1)
    assert not converged(np.array([2.0000001e-10]), np.array([1.0]), tol)
    assert converged(np.array([-2e-10]), np.array([-1.0]), tol)        # magnitudes
    assert not converged(np.array([-2e-10]), np.array([0.5]), tol)
    assert converged(np.array([1e-10, -1e-10]), np.array([0.0, 0.0]), tol)
    assert not converged(np.array([0.0, 1.5e-10]), np.array([0.0, 0.0]), tol)   # the max, not the first
    assert converged(np.array([3e-10]), np.array([0.0, -2.0]), tol)    # 1 + max|u| over all of u
    assert not converged(np.array([np.nan]), np.array([0.0]), tol)
    assert not converged(np.array([0.0, np.inf]), np.array([0.0, 0.0]), tol)
    assert converged(np.array([]), np.array([]), tol)                  # nothing to solve
    assert converged(np.array([0.5]), np.array([0.0]), 0.5) is True


def test_newton_calls_residual_at_its_forward_differences():
    """Each iteration evaluates r at u, then at u + FD_REL max(1, |u_j|) e_j per unknown:
    the recorded calls are those points; an affine residual is solved in one step and the
    last call is at the returned u."""
    calls = []
    A = np.array([[3.0, 1.0], [1.0, 2.0]])
    b = np.array([1.0, -4.0])

    def r(u):
        calls.append(u.copy())
        return A @ u - b

    u0 = np.array([0.5, -3.0])
    u, it = newton(r, u0)
    assert it == 1
    np.testing.assert_allclose(u, np.linalg.solve(A, b), rtol=1e-9)
    assert FD_REL == 1e-6
    np.testing.assert_array_equal(calls[0], u0)
    np.testing.assert_array_equal(calls[1], u0 + [FD_REL * 1.0, 0.0])       # max(1, 0.5) = 1
    np.testing.assert_array_equal(calls[2], u0 + [0.0, FD_REL * 3.0])       # max(1, 3) = 3
    np.testing.assert_array_equal(calls[-1], u)
    assert len(calls) == 4


def test_newton_iterations_and_defaults():
    """x^2 = 2 from 1: quadratic convergence; stopped by the test max|r| <= tol (1 + |u|),
    so |u - sqrt 2| <= tol (1 + u) / (2 u) (r = u^2 - 2 ~ 2 u du); with maxiter = 2 it stops
    and says so; the defaults are tol 1e-10 and maxiter 20."""
    u, it = newton(lambda x: x ** 2 - 2.0, [1.0])
    x = u[0]
    assert abs(x - math.sqrt(2.0)) <= 1e-10 * (1 + x) / (2 * x)
    assert it == 4
    with pytest.raises(AlgebraicLoopError) as exc:
        newton(lambda x: x ** 2 - 2.0, [1.0], maxiter=2, describe="sqrt")
    assert str(exc.value).startswith("sqrt: no convergence after 2 Newton iterations (residual ")
    assert str(exc.value).endswith(", tol 1e-10)")
    # the default maxiter is 20: a residual whose Newton step overshoots forever (x^(1/3))
    with pytest.raises(AlgebraicLoopError, match="after 20 Newton iterations"):
        newton(lambda x: np.cbrt(x), [1.0])
    # a looser tolerance stops sooner
    _, it_loose = newton(lambda x: x ** 2 - 2.0, [1.0], tol=1e-3)
    assert it_loose < 4


def test_newton_stops_on_a_non_finite_residual_and_a_singular_jacobian():
    n = []

    def r(x):
        n.append(1)
        return np.array([np.nan])

    with pytest.raises(AlgebraicLoopError, match=r"loop: no convergence after 0 Newton iterations \(residual nan"):
        newton(r, [0.0])
    assert len(n) == 1                        # no Jacobian of a non-finite residual
    with pytest.raises(AlgebraicLoopError, match="^flat: singular Jacobian$"):
        newton(lambda x: np.array([1.0]), [0.0], describe="flat")
    assert singular_jacobian("L") == "L: singular Jacobian"
    assert no_convergence("L", 3, 0.00123456, 1e-8) == \
        "L: no convergence after 3 Newton iterations (residual 0.00123, tol 1e-08)"


def test_newton_does_not_change_its_start():
    u0 = np.array([1.0])
    newton(lambda x: x ** 2 - 2.0, u0)
    assert u0.tolist() == [1.0]


def test_solve_small_keeps_the_first_of_equal_pivots():
    """|-2.325| = |2.325| in column 0: the first row stays the pivot (``>``, as ``nnhfc_solve``
    in cosim_step.c: the two loops must solve to the same doubles). Taking the later row
    solves the same system to other last bits: x = [..., 0.3719625078065443, -0.6304784849272685]."""
    A = [[-2.325, -0.219, -1.246], [2.325, -0.544, -0.316], [0.412, 1.043, -0.129]]
    b = [1.366, -0.665, 0.352]
    assert solve_small(A, b).tolist() == [-0.28468111698505666, 0.3719625078065442, -0.6304784849272684]
    with pytest.raises(ZeroDivisionError, match="^zero pivot$"):
        solve_small([[0.0, 0.0], [0.0, 1.0]], [1.0, 1.0])


def test_components_of_roots_without_successor_lists():
    """Nodes with no entry in ``successors`` at all (not even an empty list)."""
    comps = strongly_connected_components(["x", "y", "z"], {"z": ["x"]})
    assert sorted(map(sorted, comps)) == [["x"], ["y"], ["z"]]
    where = {c[0]: k for k, c in enumerate(comps)}
    assert where["z"] < where["x"]


def test_newton_from_an_integer_start_and_an_infinite_residual():
    """An integer start is made float (an int array would round the difference steps to
    zero: a singular Jacobian); an infinite residual is reported as nan, as a NaN one."""
    u, _ = newton(lambda x: x ** 2 - 2.0, [1])
    assert abs(u[0] - math.sqrt(2.0)) < 1e-9
    with pytest.raises(AlgebraicLoopError, match=r"after 0 Newton iterations \(residual nan, tol"):
        newton(lambda x: np.array([np.inf]), [0.0])
