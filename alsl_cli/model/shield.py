"""CBF quadratic-program safety filter (SPEC §6, `cbf_qp` and `alsl_shielded`).

The control closest to a nominal one that keeps every obstacle's safe-set value from falling faster than
-gamma b_q.

min_u ||u - u_nom||^2  subject to  b_q' = grad b_q . (f_p + g_p u - z_q') >= -gamma b_q  for every obstacle q,

a tiny QP (m inputs, one constraint per obstacle) solved exactly by enumerating active sets of at most m
constraints: the KKT point with non-negative multipliers that satisfies every constraint is the optimum.
"""

from __future__ import annotations

from itertools import combinations

import numpy as np

from alsl_cli.model.barrier import safe_set

__all__ = ["cbf_constraints", "qp_filter"]


def cbf_constraints(p: np.ndarray, zs: np.ndarray, z_dots: np.ndarray, shapes, agent_radius: float, box_p: float,
                    drift_p: np.ndarray, g_p: np.ndarray, gamma: float) -> tuple[np.ndarray, np.ndarray]:
    """Rows A (Q, m) and bounds c (Q,) of the CBF constraints A u >= c at position p.

    drift_p and g_p are the position rows of f (+ feedforward) and g: p' = drift_p + g_p u.
    """
    A, c = [], []
    for z, zd, shape in zip(zs, z_dots, shapes, strict=True):
        b, db, _ = safe_set(p - z, shape, agent_radius, box_p)
        A.append(db @ g_p)
        c.append(-gamma * b - db @ (drift_p - zd))
    return np.asarray(A, dtype=float).reshape(len(c), g_p.shape[1]), np.asarray(c, dtype=float)


def qp_filter(u_nom: np.ndarray, A: np.ndarray, c: np.ndarray, tol: float = 1e-10) -> tuple[np.ndarray, bool]:
    """argmin ||u - u_nom||^2 s.t. A u >= c, exactly; returns (u, feasible).

    When no point satisfies every constraint (obstacles on both sides), returns u_nom unchanged and
    feasible=False. Active sets of up to m constraints are tried, smallest first.
    """
    u_nom = np.asarray(u_nom, dtype=float)
    if A.size == 0 or np.all(A @ u_nom >= c - tol):
        return u_nom.copy(), True
    m = u_nom.shape[0]
    best, best_cost = None, np.inf
    for size in range(1, min(m, len(c)) + 1):
        for S in combinations(range(len(c)), size):
            As = A[list(S)]
            G = As @ As.T
            if abs(np.linalg.det(G)) < 1e-14:  # the kernel's threshold too
                continue
            lam = np.linalg.solve(G, c[list(S)] - As @ u_nom)
            if np.any(lam < -tol):
                continue
            u = u_nom + As.T @ lam
            if np.all(A @ u >= c - 1e-9 * (1 + np.abs(c))):
                cost = float(np.sum((u - u_nom) ** 2))
                if cost < best_cost:
                    best, best_cost = u, cost
    if best is not None:
        return best, True
    return u_nom.copy(), False
