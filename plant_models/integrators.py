"""Fixed-step integration over a communication step (used inside the FMUs).

The step ``h`` is split into ``k = ceil(h / max_substep)`` equal sub-steps, so
the last one lands exactly on ``t + h`` (``docs/theory.md``, "FMU stepping").
"""

from __future__ import annotations

import math

__all__ = ["substeps", "rk4"]


def substeps(h: float, max_substep: float) -> tuple[int, float]:
    """``(k, h/k)`` with the fewest sub-steps no longer than ``max_substep``."""
    k = max(1, math.ceil(h / max_substep - 1e-9))
    return k, h / k


def rk4(f, t: float, x, h: float, max_substep: float, f0=None):
    """Classical Runge-Kutta from ``t`` to ``t + h`` in equal sub-steps.

    ``f(t, x)`` returns ``x'``; ``f0``, if given, is ``f(t, x)`` already
    evaluated (the FMUs have it from computing their outputs). Returns the
    state at ``t + h``.
    """
    k, dt = substeps(h, max_substep)
    for i in range(k):
        ti = t + i * dt
        k1 = f0 if (i == 0 and f0 is not None) else f(ti, x)
        k2 = f(ti + 0.5 * dt, x + (0.5 * dt) * k1)
        k3 = f(ti + 0.5 * dt, x + (0.5 * dt) * k2)
        k4 = f(ti + dt, x + dt * k3)
        x = x + (dt / 6.0) * (k1 + 2.0 * (k2 + k3) + k4)
    return x
