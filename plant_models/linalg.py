"""Small dense solves without LAPACK call overhead (sizes 1 and 2 in closed form)."""

from __future__ import annotations

import numpy as np

__all__ = ["solve"]


def solve(A, b):
    """``A^-1 b`` for a square ``A``; 1x1 and 2x2 in closed form, else LAPACK.

    Raises ``numpy.linalg.LinAlgError`` for an exactly singular matrix, as
    ``numpy.linalg.solve`` does.
    """
    k = A.shape[0]
    if k == 1:
        a = A[0, 0]
        if a == 0.0:
            raise np.linalg.LinAlgError("Singular matrix")
        return b / a
    if k == 2:
        a, c, d, e = A[0, 0], A[0, 1], A[1, 0], A[1, 1]
        det = a * e - c * d
        if det == 0.0:
            raise np.linalg.LinAlgError("Singular matrix")
        inv = np.array([[e, -c], [-d, a]]) / det
        return inv @ b
    return np.linalg.solve(A, b)
