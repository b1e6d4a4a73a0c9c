"""Small dense solves without LAPACK (sizes 1 and 2 in closed form, else Gaussian elimination).

:func:`solve_into` is a kernel (:mod:`plant_models.accel`): the FMUs' native code
has no LAPACK, and these sizes (the arm's joints) are too small for it to pay.
:func:`solve` is the same for Python callers, with numpy's error on an exactly
singular matrix.
"""

from __future__ import annotations

import numpy as np

from .accel import compile_kernels

__all__ = ["solve", "solve_into"]


def solve_into(A, B, X, U):
    """``X = A^-1 B`` for a square ``A`` (k x k) and ``B``, ``X`` (k x r); returns False
    (``X`` unusable) where ``A`` is exactly singular. 1 x 1 and 2 x 2 in closed form
    (the inverse times ``B``), larger ones by Gaussian elimination with partial
    pivoting on a copy ``U`` (k x k, work; ``A`` and ``B`` are not changed)."""
    k, r = B.shape
    if k == 1:
        a = A[0, 0]
        if a == 0.0:
            return False
        for j in range(r):
            X[0, j] = B[0, j] / a
        return True
    if k == 2:
        a, c, d, e = A[0, 0], A[0, 1], A[1, 0], A[1, 1]
        det = a * e - c * d
        if det == 0.0:
            return False
        i00, i01, i10, i11 = e / det, -c / det, -d / det, a / det
        for j in range(r):
            b0, b1 = B[0, j], B[1, j]
            X[0, j] = i00 * b0 + i01 * b1
            X[1, j] = i10 * b0 + i11 * b1
        return True
    for i in range(k):
        for j in range(k):
            U[i, j] = A[i, j]
    for i in range(k):
        for j in range(r):
            X[i, j] = B[i, j]
    for col in range(k):
        piv = col
        for i in range(col + 1, k):
            if abs(U[i, col]) > abs(U[piv, col]):
                piv = i
        if U[piv, col] == 0.0:
            return False
        if piv != col:
            for j in range(k):
                U[col, j], U[piv, j] = U[piv, j], U[col, j]
            for j in range(r):
                X[col, j], X[piv, j] = X[piv, j], X[col, j]
        for i in range(col + 1, k):
            f = U[i, col] / U[col, col]
            if f != 0.0:
                for j in range(col, k):
                    U[i, j] -= f * U[col, j]
                for j in range(r):
                    X[i, j] -= f * X[col, j]
    for i in range(k - 1, -1, -1):
        for j in range(r):
            acc = X[i, j]
            for l in range(i + 1, k):
                acc -= U[i, l] * X[l, j]
            X[i, j] = acc / U[i, i]
    return True


def solve(A, b):
    """``A^-1 b`` for a square ``A`` and a vector or matrix ``b`` (:func:`solve_into`).

    Raises ``numpy.linalg.LinAlgError`` for an exactly singular matrix, as
    ``numpy.linalg.solve`` does.
    """
    A = np.ascontiguousarray(A, dtype=float)
    b = np.asarray(b, dtype=float)
    B = np.ascontiguousarray(b.reshape(b.shape[0], -1))
    X = np.empty_like(B)
    if not solve_into(A, B, X, np.empty_like(A)):
        raise np.linalg.LinAlgError("Singular matrix")
    return X.reshape(b.shape)


compile_kernels(globals(), ["solve_into"])
