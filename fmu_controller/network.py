"""The two-layer sigmoid network of the controller (``docs/theory.md`` N1-N3).

``y = W^T sigma_hat(V^T x)`` with ``x = [1, e, e', q1d, q1d', q1d'']``
(bias first, ``5p + 1`` entries) and ``sigma_hat = [sigma(V^T x); 1]`` (the
hidden layer with a trailing bias), so ``W`` is ``(N_h + 1) x n`` and ``V`` is
``(5p + 1) x N_h``.
"""

from __future__ import annotations

import numpy as np

__all__ = ["sigmoid", "nn_input", "hidden", "sigma_prime", "forward"]


def sigmoid(z, out=None):
    """Logistic sigmoid ``1 / (1 + exp(-z))`` (into ``out`` when given)."""
    out = np.negative(z, out=out)
    np.exp(out, out=out)
    out += 1.0
    return np.reciprocal(out, out=out)


def nn_input(e, de, q1d, dq1d, ddq1d):
    """NN input ``x = [1, e, e', q1d, q1d', q1d'']`` (N1): ``5p + 1`` entries, no acceleration measurement."""
    return np.concatenate(([1.0], e, de, q1d, dq1d, ddq1d))


def hidden(V, x):
    """Hidden layer: ``z = V^T x``, ``s = sigma(z)``, ``sigma_hat = [s; 1]`` (N2)."""
    z = V.T @ x
    sh = np.empty(z.size + 1)
    s = sigmoid(z, out=sh[:-1])          # written straight into sigma_hat
    sh[-1] = 1.0
    return z, s, sh


def sigma_prime(s):
    """Jacobian ``sigma_hat' = d sigma_hat / d z``: ``(N_h+1) x N_h``, ``diag(s(1-s))`` over a zero bias row (N3)."""
    return np.vstack([np.diag(s * (1.0 - s)), np.zeros((1, s.size))])


def forward(W, V, x):
    """Network output ``W^T sigma_hat(V^T x)`` (N2)."""
    return W.T @ hidden(V, x)[2]
