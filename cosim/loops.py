"""Dependency graphs, strongly connected components, and Newton on algebraic loops.

The master builds a graph over variables ``(component, name)``: a connection
is an edge from an output to an input, and an output depends on the inputs
its FMU declares in ModelStructure (all inputs when it declares nothing).
Algebraic loops are the strongly connected components with more than one node.
"""

from __future__ import annotations

import numpy as np

__all__ = ["strongly_connected_components", "AlgebraicLoopError", "newton", "solve_small"]


class AlgebraicLoopError(RuntimeError):
    """Newton's method did not solve an algebraic loop."""


def strongly_connected_components(nodes, successors):
    """Tarjan's algorithm (iterative); components in topological order.

    Parameters
    ----------
    nodes : iterable of hashable
    successors : dict
        ``node -> list of nodes`` it has an edge to.
    """
    index, low, on_stack, stack, out = {}, {}, set(), [], []
    counter = 0
    for root in nodes:
        if root in index:
            continue
        work = [(root, iter(successors.get(root, ())))]
        index[root] = low[root] = counter
        counter += 1
        stack.append(root)
        on_stack.add(root)
        while work:
            v, it = work[-1]
            advanced = False
            for w in it:
                if w not in index:
                    index[w] = low[w] = counter
                    counter += 1
                    stack.append(w)
                    on_stack.add(w)
                    work.append((w, iter(successors.get(w, ()))))
                    advanced = True
                    break
                if w in on_stack:
                    low[v] = min(low[v], index[w])
            if advanced:
                continue
            work.pop()
            if work:
                low[work[-1][0]] = min(low[work[-1][0]], low[v])
            if low[v] == index[v]:
                comp = []
                while True:
                    w = stack.pop()
                    on_stack.discard(w)
                    comp.append(w)
                    if w == v:
                        break
                out.append(comp)
    out.reverse()
    return out


def solve_small(A, b):
    """``x`` with ``A x = b``: Gaussian elimination with partial pivoting, in the
    order of operations of ``nnhfc_solve`` in ``cosim/cosim_step.c``, so
    the master's two loops solve a tear to the same doubles (``x = b / a`` for
    one unknown).

    Raises
    ------
    ZeroDivisionError
        On a zero pivot (a singular ``A``).
    """
    n = len(b)
    a = [[float(v) for v in row] for row in A]
    x = [float(v) for v in b]
    for k in range(n):
        p, best = k, abs(a[k][k])
        for i in range(k + 1, n):
            if abs(a[i][k]) > best:
                p, best = i, abs(a[i][k])
        if a[p][k] == 0.0:
            raise ZeroDivisionError("zero pivot")
        if p != k:
            a[k], a[p] = a[p], a[k]
            x[k], x[p] = x[p], x[k]
        for i in range(k + 1, n):
            f = a[i][k] / a[k][k]
            for j in range(k + 1, n):
                a[i][j] = a[i][j] - f * a[k][j]
            x[i] = x[i] - f * x[k]
    for i in range(n - 1, -1, -1):
        s = x[i]
        for j in range(i + 1, n):
            s = s - a[i][j] * x[j]
        x[i] = s / a[i][i]
    return np.array(x)


def converged(r, u, tol):
    """Newton's test: ``max|r| <= tol (1 + max|u|)``, False for a non-finite ``r``."""
    return bool(np.all(np.isfinite(r))) and \
        bool(np.max(np.abs(r), initial=0.0) <= tol * (1.0 + np.max(np.abs(u), initial=0.0)))


#: relative step of the forward-difference Jacobian (of a variable's magnitude, at least 1)
FD_REL = 1e-6


def newton(residual, u0, tol=1e-10, maxiter=20, fd_rel=FD_REL, describe="loop"):
    """Solve ``residual(u) = 0`` by Newton's method with a forward-difference Jacobian.

    Converged when ``max|r| <= tol * (1 + max|u|)``. An affine residual is
    solved exactly by one step (to round-off). The step solves with
    :func:`solve_small`; ``newton_loop`` in ``cosim/cosim_step.c`` is the
    same algorithm, operation for operation. Returns ``(u, iterations)``; the last
    call of ``residual`` was at that ``u`` (a loop map then leaves its FMUs at the
    solution).

    Raises
    ------
    AlgebraicLoopError
        After ``maxiter`` iterations, or on a singular Jacobian, naming ``describe``.
    """
    u = np.array(u0, dtype=float)
    r = residual(u)
    for it in range(maxiter + 1):
        if converged(r, u, tol):
            return u, it
        if it == maxiter or not np.all(np.isfinite(r)):
            break
        J = np.empty((u.size, u.size))
        for j in range(u.size):
            du = fd_rel * max(1.0, abs(u[j]))
            up = u.copy()
            up[j] += du
            J[:, j] = (residual(up) - r) / du
        try:
            u = u - solve_small(J, r)
        except ZeroDivisionError:
            raise AlgebraicLoopError(singular_jacobian(describe)) from None
        r = residual(u)
    res = np.max(np.abs(r)) if np.all(np.isfinite(r)) else float("nan")
    raise AlgebraicLoopError(no_convergence(describe, it, res, tol))


def singular_jacobian(describe):
    """The message of a Newton solve stopped by a singular Jacobian."""
    return f"{describe}: singular Jacobian"


def no_convergence(describe, it, residual, tol):
    """The message of a Newton solve that stopped after ``it`` iterations at
    ``residual`` = max|r| (NaN where r is not finite)."""
    return f"{describe}: no convergence after {it} Newton iterations (residual {residual:.3g}, tol {tol:g})"
