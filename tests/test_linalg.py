"""plant_models.linalg.solve against LAPACK, and its singular cases."""

import numpy as np
import pytest

from plant_models.linalg import solve

RNG = np.random.default_rng(21)


@pytest.mark.parametrize("n", [1, 2, 3, 5])
def test_solve_equals_lapack(n):
    """The closed forms of sizes 1 and 2 (Cramer's rule) and LAPACK beyond, for a vector and a
    matrix right-hand side: to a few ulps of the condition number."""
    for _ in range(20):
        A = RNG.uniform(-1, 1, (n, n)) + 2 * np.eye(n)
        for b in (RNG.uniform(-1, 1, n), RNG.uniform(-1, 1, (n, 3))):
            np.testing.assert_allclose(solve(A, b), np.linalg.solve(A, b), rtol=1e-12, atol=1e-14)
    A = np.array([[0.0, 2.0], [3.0, 1.0]])        # a zero pivot: Cramer's rule needs no pivoting
    np.testing.assert_allclose(solve(A, np.array([4.0, 5.0])), [1.0, 2.0], rtol=1e-15)


@pytest.mark.parametrize("A", [np.zeros((1, 1)), np.array([[1.0, 2.0], [2.0, 4.0]]), np.zeros((2, 2)),
                               np.ones((3, 3))])
def test_an_exactly_singular_matrix_raises_as_numpy_does(A):
    with pytest.raises(np.linalg.LinAlgError, match="^Singular matrix$"):
        solve(A, np.ones(len(A)))
