"""Actor: u_hat = W_u^T phi_u (Eq. 25), its residual against the critic's greedy control (Eq. 26) and Eq. 28."""

from __future__ import annotations

import numpy as np

__all__ = ["actor_control", "actor_residual", "actor_step", "fit_actor", "saturate"]


def actor_control(Wu: np.ndarray, phi_u: np.ndarray) -> np.ndarray:
    """u_hat = W_u^T phi_u (Eq. 25); Wu (..., p, m), phi_u (..., p) -> (..., m)."""
    return np.einsum("...pm,...p->...m", Wu, phi_u)


def actor_residual(Wu: np.ndarray, phi_u: np.ndarray, u_greedy: np.ndarray) -> np.ndarray:
    """e_u = W_u^T phi_u + 1/2 R^-1 g^T Jx^T W = actor output minus the critic's greedy control (Eq. 26)."""
    return actor_control(Wu, phi_u) - u_greedy


def actor_step(Wu: np.ndarray, phi_u: np.ndarray, u_greedy: np.ndarray, rate: float, dt: float) -> np.ndarray:
    """One Euler step of W_u' = -alpha_u phi_u / (1 + phi_u^T phi_u) e_u^T (Eq. 28)."""
    eu = actor_residual(Wu, phi_u, u_greedy)
    norm = 1.0 + np.sum(phi_u * phi_u, axis=-1)
    return Wu - dt * rate * (phi_u / norm[..., None])[..., :, None] * eu[..., None, :]


def fit_actor(phi_u: np.ndarray, u_greedy: np.ndarray, ridge: float = 1e-9) -> np.ndarray:
    """Least-squares W_u with W_u^T phi_u ~= u_greedy over samples (K, p), (K, m) -> (p, m).

    The normal equations with a small ridge where they are well conditioned; otherwise the minimum-norm
    least-squares solution. Features can be exactly collinear: a look-ahead barrier's dh/dx = dh/dq [I, tau I]
    repeats dh/dq in the velocity columns, and a large barrier gain makes the ridge negligible.
    """
    A = phi_u.T @ phi_u + ridge * np.eye(phi_u.shape[1])
    if np.linalg.cond(A) < 1e10:
        return np.linalg.solve(A, phi_u.T @ u_greedy)
    return np.linalg.lstsq(phi_u, u_greedy, rcond=None)[0]


def saturate(u: np.ndarray, u_max: float) -> np.ndarray:
    """Scale u back to norm u_max where it is larger (keeps the direction)."""
    nrm = np.linalg.norm(u, axis=-1, keepdims=True)
    return u * np.minimum(1.0, u_max / np.maximum(nrm, 1e-300))
