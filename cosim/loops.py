"""Dependency graphs, strongly connected components, and Newton on algebraic loops.

The master builds a graph over variables ``(component, name)``: a connection
is an edge from an output to an input, and an output depends on the inputs
its FMU declares in ModelStructure (all inputs when it declares nothing).
Algebraic loops are the strongly connected components with more than one node.
"""

from __future__ import annotations

import numpy as np

__all__ = ["strongly_connected_components", "AlgebraicLoopError", "newton"]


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


def newton(residual, u0, tol=1e-10, maxiter=20, fd_rel=1e-6, describe="loop"):
    """Solve ``residual(u) = 0`` by Newton's method with a forward-difference Jacobian.

    Converged when ``max|r| <= tol * (1 + max|u|)``. An affine residual is
    solved exactly by one step (to round-off). Returns ``(u, iterations)``.

    Raises
    ------
    AlgebraicLoopError
        After ``maxiter`` iterations, or on a singular Jacobian, naming ``describe``.
    """
    u = np.array(u0, dtype=float)
    r = residual(u)
    for it in range(maxiter + 1):
        if np.all(np.isfinite(r)) and np.max(np.abs(r), initial=0.0) <= tol * (1.0 + np.max(np.abs(u), initial=0.0)):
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
            u = u - np.linalg.solve(J, r)
        except np.linalg.LinAlgError:
            raise AlgebraicLoopError(f"{describe}: singular Jacobian") from None
        r = residual(u)
    raise AlgebraicLoopError(
        f"{describe}: no convergence after {it} Newton iterations "
        f"(residual {np.max(np.abs(r)) if np.all(np.isfinite(r)) else float('nan'):.3g}, tol {tol:g})")
