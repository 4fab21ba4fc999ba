"""Weight distributions, Fisher diagonals and the EWC-style consolidation step (Eq. 21-22).

A bank task j is summarised by a Gaussian over its critic weights, rho_j = N(mu_j, Sigma_j), fitted
from weight samples, and by the diagonal Fisher information F_j of its value residual at mu_j.
During an online task the critic W is pulled toward the selected tasks' weights W_j with the
penalty 1/2 lam sum_j sum_p F_jp (W_p - W_jp)^2, whose gradient lam sum_j F_j (W - W_j) equals
A W - c with A and c precomputed once per selection, so each integration step costs O(d).

Covariances use the biased (ddof=0) sample estimator throughout: it is the estimator the
Ledoit-Wolf intensity is derived for, and it makes a single sample give a zero covariance.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from alsl_cli.model.critic import HJBTerms, sigma

__all__ = [
    "ConsolidationTerms",
    "consolidated_step",
    "consolidation_terms",
    "ewc_penalty",
    "fisher_diagonal",
    "fit_gaussian",
    "ledoit_wolf_shrinkage",
    "no_consolidation",
    "task_memory",
]


def _samples_array(samples: np.ndarray) -> np.ndarray:
    x = np.asarray(samples, dtype=float)
    if x.ndim < 2:
        raise ValueError(f"samples must have shape (..., B, d), got shape {x.shape}")
    if x.shape[-2] < 1 or x.shape[-1] < 1:
        raise ValueError(f"samples need at least one sample of at least one weight, got shape {x.shape}")
    if not np.all(np.isfinite(x)):
        raise ValueError("samples contain non-finite values")
    return x


def _centred_scatter(x: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Mean, centred samples and biased sample covariance of samples (..., B, d)."""
    mean = x.mean(axis=-2)
    xc = x - mean[..., None, :]
    cov = np.swapaxes(xc, -1, -2) @ xc / x.shape[-2]
    return mean, xc, cov


def _lw_intensity(xc: np.ndarray, cov: np.ndarray) -> np.ndarray:
    """Analytic Ledoit-Wolf intensity min(b^2, d^2) / d^2 from centred samples and their covariance."""
    n_samples, dim = xc.shape[-2:]
    target_scale = np.trace(cov, axis1=-2, axis2=-1) / dim
    # d^2 = ||S - mu I||_F^2, formed from the difference directly to avoid cancellation.
    dispersion = cov - target_scale[..., None, None] * np.eye(dim)
    d2 = np.sum(dispersion**2, axis=(-2, -1))
    # b^2 = (1/B^2) sum_k ||x_k x_k^T - S||_F^2 = (1/B^2) sum_k ||x_k||^4 - ||S||_F^2 / B.
    fourth = np.sum(np.sum(xc**2, axis=-1) ** 2, axis=-1)
    b2 = fourth / n_samples**2 - np.sum(cov**2, axis=(-2, -1)) / n_samples
    b2 = np.clip(b2, 0.0, None)  # round-off can make the exact-zero case slightly negative
    # d^2 == 0 means S already equals the target, so every intensity gives the same estimate.
    safe_d2 = np.where(d2 > 0.0, d2, 1.0)
    return np.where(d2 > 0.0, np.minimum(b2, d2) / safe_d2, 0.0)


def ledoit_wolf_shrinkage(samples: np.ndarray) -> np.ndarray:
    """Analytic Ledoit-Wolf intensity for shrinking the sample covariance toward (tr S / d) I.

    Parameters
    ----------
    samples : ndarray, shape (..., B, d)
        Weight samples; leading axes are independent batches.

    Returns
    -------
    ndarray, shape (...)
        Intensity in [0, 1]; 0 when the sample covariance already equals the target
        (including B == 1).
    """
    x = _samples_array(samples)
    _, xc, cov = _centred_scatter(x)
    return _lw_intensity(xc, cov)


def fit_gaussian(samples: np.ndarray, shrinkage: float | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Mean and shrinkage covariance of weight samples (the paper's rho_j(W_j) = N(mu_j, Sigma_j)).

    The covariance is (1 - s) S + s (tr S / d) I with S the biased (ddof=0) sample covariance.

    Parameters
    ----------
    samples : ndarray, shape (..., B, d)
        Weight samples; leading axes are independent batches.
    shrinkage : float in [0, 1], optional
        Shrinkage intensity s. None uses the analytic Ledoit-Wolf intensity per batch.

    Returns
    -------
    mean : ndarray, shape (..., d)
    cov : ndarray, shape (..., d, d)
        Symmetric positive semi-definite; zeros when B == 1 (callers floor it).

    Raises
    ------
    ValueError
        If samples are not at least 2-D, empty or non-finite, or shrinkage is outside [0, 1].
    """
    x = _samples_array(samples)
    mean, xc, cov = _centred_scatter(x)
    if shrinkage is None:
        intensity = _lw_intensity(xc, cov)
    else:
        if not 0.0 <= shrinkage <= 1.0:
            raise ValueError(f"shrinkage must lie in [0, 1], got {shrinkage}")
        intensity = np.full(cov.shape[:-2], float(shrinkage))
    dim = x.shape[-1]
    target_scale = np.trace(cov, axis1=-2, axis2=-1) / dim
    target = (intensity * target_scale)[..., None, None] * np.eye(dim)
    shrunk = (1.0 - intensity)[..., None, None] * cov + target
    # The matmul product is symmetric only up to round-off; downstream Cholesky-style use wants exact.
    return mean, 0.5 * (shrunk + np.swapaxes(shrunk, -1, -2))


def fisher_diagonal(sigma: np.ndarray, normalised: bool = False) -> np.ndarray:
    """Fisher diagonal F_p = mean_k sigma_p(xi_k; mu)^2 (Eq. 21) from the residual gradients sigma.

    Normalised (`bank.fisher=normalised`), each state's gradient is first divided by (1 + |sigma_k|^2)^(1/2), the
    normalisation of the critic's own update (Eq. 16 with k = 1/2): a state adds at most 1/K to the trace, so
    the few states where sigma is huge (inside the barrier's band) cannot pin a weight by themselves; F <= 1.

    Parameters
    ----------
    sigma : ndarray, shape (..., K, d)
        Gradient of the Bellman residual with respect to W at K states, evaluated at mu.
    normalised : bool
        Scale each state's gradient as above (False: Eq. 21 as written).

    Returns
    -------
    ndarray, shape (..., d)
        Non-negative Fisher diagonal.

    Raises
    ------
    ValueError
        If sigma is not at least 2-D or holds no states.
    """
    s = np.asarray(sigma, dtype=float)
    if s.ndim < 2 or s.shape[-2] < 1:
        raise ValueError(f"sigma must have shape (..., K, d) with K >= 1, got shape {s.shape}")
    if normalised:
        s = s / np.sqrt(1.0 + np.sum(s * s, axis=-1, keepdims=True))
    return np.mean(s**2, axis=-2)


def task_memory(samples: np.ndarray, terms: HJBTerms, shrinkage: float | None = None,
                normalised: bool = False) -> tuple[np.ndarray, ...]:
    """A bank task's memory: rho_j = N(mu_j, Sigma_j) of its weight samples and its Fisher diagonal at mu_j.

    THEORY.md §8 (rho_j of Eq. 17, F_j of Eq. 21): what build-task-bank stores for an offline task, the Gaussian its selection
    compares against (:func:`fit_gaussian`) and the Fisher diagonal F_j of its residual at the mean weights on
    its probe states (:func:`fisher_diagonal` of sigma(mu_j)).

    Parameters
    ----------
    samples : ndarray, shape (B, d)
        The task's critic weight samples.
    terms : HJBTerms
        The HJB terms of the task's basis at its K probe states.
    shrinkage : float in [0, 1], optional
        Covariance shrinkage (see :func:`fit_gaussian`); None: Ledoit-Wolf.
    normalised : bool
        The normalised Fisher diagonal (see :func:`fisher_diagonal`).

    Returns
    -------
    mean : ndarray, shape (d,)
    cov : ndarray, shape (d, d)
    fisher : ndarray, shape (d,)
    """
    mean, cov = fit_gaussian(samples, shrinkage)
    return mean, cov, fisher_diagonal(sigma(mean, terms), normalised)


@dataclass(frozen=True, eq=False)
class ConsolidationTerms:
    """Precomputed consolidation pull A W - c of Eq. 22 for the currently selected tasks.

    Attributes
    ----------
    A : ndarray, shape (d,)
        lam * sum_j F_j (non-negative, which keeps the semi-implicit step contractive).
    c : ndarray, shape (d,)
        lam * sum_j F_j * W_j.
    """

    A: np.ndarray
    c: np.ndarray

    def __post_init__(self) -> None:
        a = np.array(self.A, dtype=float)
        c = np.array(self.c, dtype=float)
        if a.ndim != 1 or a.shape != c.shape:
            raise ValueError(f"A and c must be 1-D of equal length, got shapes {a.shape} and {c.shape}")
        if np.any(a < 0.0) or not np.all(np.isfinite(a)) or not np.all(np.isfinite(c)):
            raise ValueError("A must be finite and non-negative and c finite")
        # Read-only copies so the frozen instance cannot be changed through its arrays.
        a.flags.writeable = False
        c.flags.writeable = False
        object.__setattr__(self, "A", a)
        object.__setattr__(self, "c", c)

    @property
    def dim(self) -> int:
        """Number of critic weights d."""
        return int(self.A.shape[0])


def _check_bank(fishers: np.ndarray, weights: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    f = np.asarray(fishers, dtype=float)
    w = np.asarray(weights, dtype=float)
    if f.ndim != 2 or f.shape != w.shape:
        raise ValueError(f"fishers and weights must both have shape (S, d), got {f.shape} and {w.shape}")
    if np.any(f < 0.0):
        raise ValueError("Fisher diagonals must be non-negative")
    return f, w


def _check_lam(lam: float) -> float:
    if not (np.isfinite(lam) and lam >= 0.0):
        raise ValueError(f"lam must be finite and non-negative, got {lam}")
    return float(lam)


def consolidation_terms(fishers: np.ndarray, weights: np.ndarray, lam: float) -> ConsolidationTerms:
    """Precompute A = lam sum_j F_j and c = lam sum_j F_j * W_j over the selected tasks (Eq. 21-22).

    With these, the penalty gradient lam sum_j F_j (W - W_j) is A * W - c, so a step costs O(d)
    regardless of how many tasks were selected.

    Parameters
    ----------
    fishers : ndarray, shape (S, d)
        Fisher diagonals of the S selected tasks; shape (0, d) gives zero terms.
    weights : ndarray, shape (S, d)
        Consolidation anchors W_j (the tasks' mean weights).
    lam : float
        Consolidation strength, >= 0.

    Returns
    -------
    ConsolidationTerms

    Raises
    ------
    ValueError
        On mismatched shapes, negative Fisher entries or an invalid lam.
    """
    f, w = _check_bank(fishers, weights)
    lam = _check_lam(lam)
    return ConsolidationTerms(A=lam * f.sum(axis=0), c=lam * np.sum(f * w, axis=0))


def no_consolidation(d: int) -> ConsolidationTerms:
    """Zero consolidation terms for d weights (no selected tasks, Eq. 22 with an empty sum).

    Parameters
    ----------
    d : int
        Number of critic weights, >= 1.

    Returns
    -------
    ConsolidationTerms
    """
    if d < 1:
        raise ValueError(f"d must be a positive integer, got {d}")
    return ConsolidationTerms(A=np.zeros(d), c=np.zeros(d))


def consolidated_step(
    W: np.ndarray,
    grad: np.ndarray,
    terms: ConsolidationTerms,
    alpha: float,
    dt: float,
    semi_implicit: bool = True,
) -> np.ndarray:
    """One step of W' = -alpha grad - alpha (A * W - c) (Eq. 22, the gradient of the EWC penalty).

    The semi-implicit step treats the stiff consolidation pull implicitly,
    W_new = (W - h grad + h c) / (1 + h A) with h = dt alpha, which is contractive for any lam;
    the explicit Euler step W_new = W - h (grad + A W - c) diverges once h A > 2.

    Parameters
    ----------
    W : ndarray, shape (..., d)
        Current critic weights; leading axes are independent batches.
    grad : ndarray, broadcastable to W
        Gradient of the task's own critic loss at W.
    terms : ConsolidationTerms
        From :func:`consolidation_terms` or :func:`no_consolidation`.
    alpha : float
        Learning rate, >= 0.
    dt : float
        Integration step, > 0.
    semi_implicit : bool, default True
        Use the semi-implicit rather than the explicit Euler update.

    Returns
    -------
    ndarray, shape of W
        Updated weights (a new array).

    Raises
    ------
    ValueError
        If the weight dimension disagrees with terms, grad does not broadcast to W, or
        alpha or dt is invalid.
    """
    w = np.asarray(W, dtype=float)
    g = np.asarray(grad, dtype=float)
    if w.ndim < 1 or w.shape[-1] != terms.dim:
        raise ValueError(f"W must have shape (..., {terms.dim}), got {w.shape}")
    if np.broadcast_shapes(w.shape, g.shape) != w.shape:
        raise ValueError(f"grad of shape {g.shape} does not broadcast to W of shape {w.shape}")
    if not (np.isfinite(alpha) and alpha >= 0.0):
        raise ValueError(f"alpha must be finite and non-negative, got {alpha}")
    if not (np.isfinite(dt) and dt > 0.0):
        raise ValueError(f"dt must be finite and positive, got {dt}")
    h = dt * alpha
    if semi_implicit:
        return (w - h * g + h * terms.c) / (1.0 + h * terms.A)
    return w - h * (g + terms.A * w - terms.c)


def ewc_penalty(W: np.ndarray, fishers: np.ndarray, weights: np.ndarray, lam: float) -> float | np.ndarray:
    """EWC penalty 1/2 lam sum_j sum_p F_jp (W_p - W_jp)^2 whose gradient drives Eq. 22 (Eq. 21).

    Parameters
    ----------
    W : ndarray, shape (..., d)
        Critic weights; leading axes are independent batches.
    fishers, weights : ndarray, shape (S, d)
        Fisher diagonals and anchors of the selected tasks.
    lam : float
        Consolidation strength, >= 0.

    Returns
    -------
    float or ndarray, shape (...)
        A float for W of shape (d,), else one penalty per batch element.
    """
    f, anchors = _check_bank(fishers, weights)
    lam = _check_lam(lam)
    w = np.asarray(W, dtype=float)
    if w.ndim < 1 or w.shape[-1] != f.shape[1]:
        raise ValueError(f"W must have shape (..., {f.shape[1]}), got {w.shape}")
    diff = w[..., None, :] - anchors
    penalty = 0.5 * lam * np.sum(f * diff**2, axis=(-2, -1))
    return float(penalty) if w.ndim == 1 else penalty
