"""The two-layer sigmoid network of the controller (``docs/theory.md`` N1-N3).

``y = W^T sigma_hat(V^T x)`` with ``x = [1, e, e', q1d, q1d', q1d'']``
(bias first, ``5p + 1`` entries) and ``sigma_hat = [sigma(V^T x); 1]`` (the
hidden layer with a trailing bias), so ``W`` is ``(N_h + 1) x n`` and ``V`` is
``(5p + 1) x N_h``.

The functions are kernels (:mod:`plant_models.accel`): plain numpy, compiled
by numba where it is installed.
"""

from __future__ import annotations

import numpy as np

from plant_models.accel import compile_kernels

__all__ = ["sigmoid", "nn_input", "nn_input_into", "hidden", "hidden_into", "sigma_prime"]


def sigmoid(z):
    """Logistic sigmoid ``1 / (1 + exp(-z))`` (of a number or, elementwise, an array)."""
    return 1.0 / (1.0 + np.exp(-z))


def nn_input_into(e, de, q1d, dq1d, ddq1d, x):
    """NN input ``x = [1, e, e', q1d, q1d', q1d'']`` (N1) into ``x``: ``5p + 1`` entries, no
    acceleration measurement."""
    p = e.size
    x[0] = 1.0
    for i in range(p):
        x[1 + i] = e[i]
        x[1 + p + i] = de[i]
        x[1 + 2 * p + i] = q1d[i]
        x[1 + 3 * p + i] = dq1d[i]
        x[1 + 4 * p + i] = ddq1d[i]


def nn_input(e, de, q1d, dq1d, ddq1d):
    """:func:`nn_input_into` as a new array (N1)."""
    x = np.empty(5 * e.size + 1)
    nn_input_into(e, de, q1d, dq1d, ddq1d, x)
    return x


def hidden_into(V, x, z, sh):
    """Hidden layer (N2) into ``z = V^T x`` (``N_h``) and ``sigma_hat = [sigma(z); 1]``
    (``N_h + 1``); ``s = sigma_hat[:N_h]``.

    Loops: compiled, they beat a BLAS call on these small sizes, and allocate nothing."""
    rows, cols = V.shape
    for j in range(cols):
        z[j] = 0.0
    for i in range(rows):
        xi = x[i]
        for j in range(cols):
            z[j] += V[i, j] * xi
    for j in range(cols):
        sh[j] = sigmoid(z[j])
    sh[cols] = 1.0


def hidden(V, x):
    """:func:`hidden_into` as new arrays: ``(z, s, sigma_hat)`` (N2)."""
    cols = V.shape[1]
    z, sh = np.empty(cols), np.empty(cols + 1)
    hidden_into(V, x, z, sh)
    return z, sh[:cols], sh


def sigma_prime(s):
    """Jacobian ``sigma_hat' = d sigma_hat / d z``: ``(N_h+1) x N_h``, ``diag(s(1-s))`` over a zero bias row (N3)."""
    return np.vstack([np.diag(s * (1.0 - s)), np.zeros((1, s.size))])


compile_kernels(globals(), ["sigmoid", "nn_input_into", "nn_input", "hidden_into", "hidden"])
