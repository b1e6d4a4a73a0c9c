"""The two-layer sigmoid network of the controller (``docs/theory.md`` N1-N3).

``y = W^T sigma_hat(V^T x)`` with ``x = [1, e, e', q1d, q1d', q1d'']``
(bias first, ``5p + 1`` entries) and ``sigma_hat = [sigma(V^T x); 1]`` (the
hidden layer with a trailing bias), so ``W`` is ``(N_h + 1) x n`` and ``V`` is
``(5p + 1) x N_h``.

The functions are kernels (:mod:`fmu_runtime.accel`): plain numpy, compiled
by numba where it is installed.
"""

from __future__ import annotations

import numpy as np

from fmu_runtime.accel import compile_kernels

__all__ = ["sigmoid", "nn_input", "hidden", "sigma_prime"]


def sigmoid(z):
    """Logistic sigmoid ``1 / (1 + exp(-z))`` (of a number or, elementwise, an array)."""
    return 1.0 / (1.0 + np.exp(-z))


def nn_input(e, de, q1d, dq1d, ddq1d):
    """NN input ``x = [1, e, e', q1d, q1d', q1d'']`` (N1): ``5p + 1`` entries, no acceleration measurement."""
    p = e.size
    x = np.empty(5 * p + 1)
    x[0] = 1.0
    x[1:1 + p] = e
    x[1 + p:1 + 2 * p] = de
    x[1 + 2 * p:1 + 3 * p] = q1d
    x[1 + 3 * p:1 + 4 * p] = dq1d
    x[1 + 4 * p:] = ddq1d
    return x


def hidden(V, x):
    """Hidden layer: ``z = V^T x``, ``s = sigma(z)``, ``sigma_hat = [s; 1]`` (N2).

    Loops: compiled, they beat a BLAS call on these small sizes."""
    rows, cols = V.shape
    z = np.zeros(cols)
    for i in range(rows):
        xi = x[i]
        for j in range(cols):
            z[j] += V[i, j] * xi
    sh = np.empty(cols + 1)
    for j in range(cols):
        sh[j] = sigmoid(z[j])
    sh[cols] = 1.0
    return z, sh[:cols], sh


def sigma_prime(s):
    """Jacobian ``sigma_hat' = d sigma_hat / d z``: ``(N_h+1) x N_h``, ``diag(s(1-s))`` over a zero bias row (N3)."""
    return np.vstack([np.diag(s * (1.0 - s)), np.zeros((1, s.size))])


compile_kernels(globals(), ["sigmoid", "nn_input", "hidden"])
