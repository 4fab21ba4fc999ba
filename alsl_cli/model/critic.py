"""Critic: HJB residual (Eq. 14), its gradient sigma, the normalised update law (Eq. 16) and weight floors."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from alsl_cli.model.basis import Basis, Context
from alsl_cli.model.plants import Plant

__all__ = ["HJBTerms", "hjb_terms", "e_hjb", "sigma", "critic_gradient", "greedy_control", "project_floors",
           "floored", "quadratic_block", "eig_floor_projection", "lqr_weights"]


@dataclass(frozen=True)
class HJBTerms:
    """The pieces of e_HJB that do not depend on W at one (batch of) context(s).

    e_HJB(W) = r0 + W.s0 - 1/4 W^T M W with s0 = Jx (f + g u_ff) + phi_t, M = Gphi R^-1 Gphi^T, Gphi = Jx g.
    """

    r0: np.ndarray      # (...,)      e^T Q e + h
    s0: np.ndarray      # (..., d)
    gphi: np.ndarray    # (..., d, m) Jx g
    M: np.ndarray       # (..., d, d)
    phi: np.ndarray     # (..., d)


def hjb_terms(basis: Basis, plant: Plant, ctx: Context, Q: np.ndarray, R_inv: np.ndarray, u_ff: np.ndarray,
              h_total: np.ndarray, hb=None) -> HJBTerms:
    """Assemble r0, s0, Jx g and M of Eq. 14 for the basis at ctx.

    h_total is the sum over obstacles of h_q; hb the task barrier (h, dh/dp) when the caller has it.
    """
    phi, jx, phi_t = basis.features(ctx, hb)
    x = ctx.x
    g = plant.g(x)
    drift = plant.f(x) + np.einsum("...ij,...j->...i", g, u_ff)
    s0 = np.einsum("...dn,...n->...d", jx, drift) + phi_t
    gphi = jx @ g
    M = gphi @ R_inv @ np.swapaxes(gphi, -1, -2)
    e = ctx.e
    r0 = np.einsum("...i,ij,...j->...", e, Q, e) + h_total
    return HJBTerms(r0, s0, gphi, M, phi)


def e_hjb(W: np.ndarray, terms: HJBTerms) -> np.ndarray:
    """HJB residual e_HJB = e^T Q e + h + W^T (Jx F) - 1/4 W^T Jx D Jx^T W (Eq. 14)."""
    MW = np.einsum("...ij,...j->...i", terms.M, W)
    return terms.r0 + np.sum(W * terms.s0, axis=-1) - 0.25 * np.sum(W * MW, axis=-1)


def sigma(W: np.ndarray, terms: HJBTerms) -> np.ndarray:
    """sigma = d e_HJB / dW = Jx F - 1/2 Jx D Jx^T W (the paper's sigma after Eq. 16)."""
    return terms.s0 - 0.5 * np.einsum("...ij,...j->...i", terms.M, W)


def critic_gradient(W: np.ndarray, terms: HJBTerms, norm_power: float) -> tuple[np.ndarray, np.ndarray]:
    """Normalised gradient sigma / (1 + sigma^T sigma)^k e_HJB of Eq. 16 and e_HJB itself."""
    s = sigma(W, terms)
    e = e_hjb(W, terms)
    norm = (1.0 + np.sum(s * s, axis=-1)) ** norm_power
    return s * (e / norm)[..., None], e


def greedy_control(W: np.ndarray, terms: HJBTerms, R_inv: np.ndarray) -> np.ndarray:
    """u_hat = -1/2 R^-1 g^T Jx^T W (Eq. 8 with V = W^T phi)."""
    return -0.5 * np.einsum("ij,...dj,...d->...i", R_inv, terms.gphi, W)


def project_floors(W: np.ndarray, floor_idx: np.ndarray, floors: np.ndarray, quad: np.ndarray | None = None,
                   eig_floor: float = 0.0) -> np.ndarray:
    """Clip the listed weights from below (the projection that keeps V positive and repulsive, THEORY.md §5).

    With `quad` (critic.floor_form=eigen) the quadratic error weights' matrix P (:func:`quadratic_block`) is then
    projected onto eigenvalues >= eig_floor (:func:`eig_floor_projection`): diagonal floors alone let
    W = [0.5, 1.2, 0.5] through as P = [[0.5, 0.6], [0.6, 0.5]], indefinite.
    """
    if len(floor_idx) == 0 and (quad is None or not len(quad)):
        return W
    W = np.array(W, dtype=float, copy=True)
    if len(floor_idx):
        W[..., floor_idx] = np.maximum(W[..., floor_idx], floors)
    if quad is not None and len(quad):
        W = eig_floor_projection(W, quad, eig_floor)
    return W


def floored(W: np.ndarray, P) -> np.ndarray:
    """`project_floors` with the learning settings' floors: what every critic update is projected by.

    P is a `LearningParams` (its `floor_idx`, `floors` and, with critic.floor_form=eigen, `quad` and `eig_floor`).
    """
    return project_floors(W, P.floor_idx, P.floors, P.quad, P.eig_floor)


def quadratic_block(W: np.ndarray, quad: np.ndarray) -> np.ndarray:
    """The symmetric matrix P of the weights' quadratic error monomials: W^T phi = e^T P e + ... (Eq. 10).

    Parameters
    ----------
    W : ndarray, shape (..., d)
    quad : ndarray of int, shape (q, 3)
        Rows (k, i, j): weight k multiplies e_i e_j (i <= j).

    Returns
    -------
    ndarray, shape (..., r, r)
        r = 1 + the largest index; P_ii = W_k, P_ij = P_ji = W_k / 2.
    """
    W = np.asarray(W, dtype=float)
    r = int(quad[:, 1:].max()) + 1
    P = np.zeros(W.shape[:-1] + (r, r))
    for k, i, j in quad:
        v = W[..., k] if i == j else 0.5 * W[..., k]
        P[..., i, j] = v
        P[..., j, i] = v
    return P


def eig_floor_projection(W: np.ndarray, quad: np.ndarray, eig_floor: float) -> np.ndarray:
    """The nearest weights (Frobenius, in P) whose quadratic block has every eigenvalue >= eig_floor.

    P = V diag(lam) V^T -> V diag(max(lam, eig_floor)) V^T, written back into the quadratic weights; rows whose
    P already satisfies it are returned unchanged, bit for bit. The numpy twin of `kernel._eig_floor_into`.

    Parameters
    ----------
    W : ndarray, shape (..., d)
    quad : ndarray of int, shape (q, 3)
        See :func:`quadratic_block`.
    eig_floor : float
        The smallest eigenvalue kept.

    Returns
    -------
    ndarray, shape (..., d)
    """
    W = np.array(W, dtype=float, copy=True)
    P = quadratic_block(W, quad)
    lam, V = np.linalg.eigh(P)
    low = lam.min(axis=-1) < eig_floor
    if not np.any(low):
        return W
    Pn = np.einsum("...ik,...k,...jk->...ij", V, np.maximum(lam, eig_floor), V)
    for k, i, j in quad:
        W[..., k] = np.where(low, Pn[..., i, j] * (1.0 if i == j else 2.0), W[..., k])
    return W


def lqr_weights(P: np.ndarray, exponents: np.ndarray) -> np.ndarray:
    """Weights of the quadratic monomials that represent e^T P e (cross terms doubled); zeros elsewhere."""
    W = np.zeros(len(exponents))
    for k, row in enumerate(exponents):
        if row.min() < 0 or row.sum() != 2:
            continue
        idx = np.flatnonzero(row)
        W[k] = P[idx[0], idx[0]] if len(idx) == 1 else 2.0 * P[idx[0], idx[1]]
    return W
