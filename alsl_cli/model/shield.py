"""CBF quadratic-program safety filter (THEORY.md §11; `cbf_qp` and `alsl_shielded`).

The control closest to a nominal one that keeps every obstacle's safe set b_q >= 0 forward invariant:

min_u ||u - u_nom||^2  subject to one row A_q u >= c_q per obstacle q,

- relative degree 1 (the input acts on the barrier point q(x), q' = J_q (f + g u)): b_q' >= -gamma b_q, i.e.
  grad b_q . (J_q f + J_q g u - z_q') >= -gamma b_q with b_q = b(q - z_q); q is the position itself (J_q the
  position selector: grad b_q . (f_p + g_p u - z_q')) unless the plant's barrier point turns with its heading
  (the unicycle's control point, J_q g = M(theta));
- relative degree 2 (a second-order vehicle, p' = v, v' = f_v + g_v u): the higher-order CBF of Xiao & Belta
  (TAC 2021) with psi_1 = b' + alpha_1 b and psi_1' + alpha_2 psi_1 >= 0, alpha_1 = alpha_2 = gamma:
  grad b . g_v u >= -(v - z')^T H_b (v - z') - grad b . (f_v - z'') - 2 gamma b' - gamma^2 b, b' = grad b . (v - z').

A tiny QP (m inputs, one constraint per obstacle) solved exactly by enumerating active sets of at most m
constraints: the KKT point with non-negative multipliers that satisfies every constraint is the optimum.
"""

from __future__ import annotations

from itertools import combinations

import numpy as np

from alsl_cli.model.barrier import safe_set, safe_set_hessian

__all__ = ["cbf_constraints", "qp_filter", "shield_radius"]


def shield_radius(plant, agent_radius: float, margin: float) -> float:
    """The radius the filter inflates every obstacle by: the agent's, the margin, and the barrier point's offset.

    A first-order filter on a control point q = p + l [cos theta, sin theta] (the unicycle) keeps q out of the
    inflated obstacle; adding l keeps the vehicle itself out by the margin (|p - z| >= |q - z| - l).
    """
    look = plant.barrier_point()
    return agent_radius + margin + (look.offset if look.turns else 0.0)


def cbf_constraints(plant, x: np.ndarray, zs: np.ndarray, z_dots: np.ndarray, z_ddots: np.ndarray, shapes,
                    agent_radius: float, box_p: float, gamma: float) -> tuple[np.ndarray, np.ndarray]:
    """Rows A (Q, m) and bounds c (Q,) of the CBF constraints A u >= c at the state x (n,).

    Parameters
    ----------
    plant : Plant
        Its `relative_degree` picks the first- or the second-order (HOCBF) rows; first-order rows are on its
        `barrier_point` when that turns with a heading (`BarrierPoint.turns`), else on the position.
    x : ndarray, shape (n,)
        The state.
    zs, z_dots, z_ddots : ndarray, shape (Q, 2)
        The obstacles' positions, velocities and accelerations.
    shapes : list of Shape
        The obstacles' shapes.
    agent_radius, box_p : float
        The agent's radius (with the filter's margin) and the box safe sets' p-norm.
    gamma : float
        The class-K gain (both gains of the higher-order CBF).

    Returns
    -------
    A : ndarray, shape (Q, m)
    c : ndarray, shape (Q,)
    """
    pos = list(plant.position)
    f, g = np.asarray(plant.f(x), dtype=float), np.asarray(plant.g(x), dtype=float)
    p = x[pos]
    look = plant.barrier_point() if hasattr(plant, "barrier_point") else None
    if plant.relative_degree == 1 and look is not None and look.turns:
        # rows on the barrier point q: q' = J_q (f + g u)
        J = look.jacobian(x)
        p, g_p, f_p = look.point(x), J @ g, J @ f
    elif plant.relative_degree == 1:
        g_p, f_p = g[pos], f[pos]
    A, c = [], []
    for z, zd, zdd, shape in zip(zs, z_dots, z_ddots, shapes, strict=True):
        b, db, _ = safe_set(p - z, shape, agent_radius, box_p)
        if plant.relative_degree == 1:
            A.append(db @ g_p)
            c.append(-gamma * b - db @ (f_p - zd))
            continue
        vel = list(plant.velocity)
        w = x[vel] - zd
        H = safe_set_hessian(p - z, shape, agent_radius, box_p)
        b_dot = db @ w
        A.append(db @ g[vel])
        c.append(-(w @ H @ w) - db @ (f[vel] - zdd) - 2.0 * gamma * b_dot - gamma**2 * b)
    return np.asarray(A, dtype=float).reshape(len(c), plant.m), np.asarray(c, dtype=float)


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
