"""Relevance of past tasks to the current one and the selection of the M_sel most relevant (Eq. 17-20).

For the current task i with weight distribution rho_i = N(mu_i, Sigma_i) and a bank task j with
rho_j = N(mu_j, Sigma_j), the selection cost of Eq. 17 is

    J(j) = w_ac * mean_k |mu_i^T phi_i(xi_k) - mu_j^T phi_j(xi_k)|
         + w_d  * mean_k JS(N(mu_i^T phi_i,k, phi_i,k^T Sigma_i phi_i,k), N(mu_j^T phi_j,k, phi_j,k^T Sigma_j phi_j,k))
         + w_c  * F_c(j),

where F_c(j) = (S_j / N_i)^2 penalises tasks that have already been selected often; S_j counts the
past selections of task j and N_i the total selections made before task i (Eq. 19-20).

The Jensen-Shannon divergence between two 1-D Gaussians is computed by Gauss-Hermite quadrature on
the narrower of the two, through the identity JS = ln 2 - E_M[H(r)] with M = (p + q) / 2,
r = p / (p + q) and H the binary entropy; E_M[H(r)] = E_p[H(r) / (2 r)]. The integrand
H(r) / (2 r) lives on the narrower Gaussian's scale, so this converges for widths of any ratio,
whereas quadrature of KL(p||M) and KL(q||M) on their own Gaussians fails when the widths differ
(the wide Gaussian's nodes straddle the narrow one). With 32 nodes the absolute error is below
about 6e-6 over means up to 30 and width ratios up to 1e4; 48 nodes reach 1e-6 and 64 nodes 1e-7.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.polynomial.hermite import hermgauss

__all__ = [
    "SelectionResult",
    "SelectionWeights",
    "fairness",
    "fairness_normaliser",
    "js_gaussian_1d",
    "select_tasks",
    "update_counts",
    "value_gap",
    "value_js",
]

_LN2 = float(np.log(2.0))
# Absolute variance floor: keeps the value standard deviation positive for states with phi = 0.
_VAR_EPS = 1e-12


def _h_over_r(t: np.ndarray) -> np.ndarray:
    """H(r) / r for r = sigmoid(t), evaluated without overflow for any t.

    H(r) / r = softplus(-t) + e^{-t} softplus(t); the second term is log1p(u) / u with u = e^t
    for t <= 0 (which tends to 1 as u underflows) and is formed directly for t > 0.
    """
    u = np.exp(np.minimum(t, 0.0))
    tail = np.divide(np.log1p(u), u, out=np.ones_like(u), where=u > 0.0)
    head = np.exp(-np.maximum(t, 0.0)) * np.logaddexp(0.0, np.maximum(t, 0.0))
    return np.logaddexp(0.0, -t) + np.where(t > 0.0, head, tail)


def js_gaussian_1d(m1, s1, m2, s2, nodes: int = 32) -> np.ndarray:
    """Jensen-Shannon divergence (natural log) between N(m1, s1^2) and N(m2, s2^2) by Gauss-Hermite quadrature (Eq. 17).

    JS = 1/2 KL(p||M) + 1/2 KL(q||M) with M = (p + q) / 2 is evaluated as
    ln 2 - E_n[H(r) / (2 r)], where n is the narrower of p and q, r = n / (p + q) and H is the
    binary entropy, with E_n[g] = 1/sqrt(pi) sum_i w_i g(m_n + sqrt(2) s_n x_i). Only log-density
    differences enter, through softplus, so far tails neither underflow nor overflow.

    Parameters
    ----------
    m1, s1, m2, s2 : array_like
        Means and standard deviations; broadcast together. s1, s2 must be > 0.
    nodes : int, default 32
        Gauss-Hermite nodes; see the module docstring for the accuracy per node count.

    Returns
    -------
    ndarray
        JS in [0, ln 2], of the broadcast shape.

    Raises
    ------
    ValueError
        If a standard deviation is not strictly positive or finite, or nodes < 1.
    """
    if nodes < 1:
        raise ValueError(f"nodes must be a positive integer, got {nodes}")
    m1, s1, m2, s2 = np.broadcast_arrays(*(np.asarray(v, dtype=float) for v in (m1, s1, m2, s2)))
    if not (np.all(s1 > 0.0) and np.all(s2 > 0.0) and np.all(np.isfinite(s1)) and np.all(np.isfinite(s2))):
        raise ValueError("standard deviations must be finite and > 0 (floor them before calling)")
    x, w = hermgauss(nodes)
    w = w / w.sum()  # exact normalisation makes JS(p, p) vanish to round-off
    # Integrate on the narrower Gaussian n; o is the other one.
    first_narrow = s1 <= s2
    mn, sn = np.where(first_narrow, m1, m2), np.where(first_narrow, s1, s2)
    mo, so = np.where(first_narrow, m2, m1), np.where(first_narrow, s2, s1)
    y = mn[..., None] + np.sqrt(2.0) * sn[..., None] * x
    # t = log n(y) - log o(y); at the nodes (y - mn) / sn = sqrt(2) x.
    z = (y - mo[..., None]) / so[..., None]
    t = 0.5 * z**2 - x**2 + np.log(so / sn)[..., None]
    expected = 0.5 * (_h_over_r(t) @ w)
    # Quadrature round-off can step a hair outside the exact bounds.
    return np.clip(_LN2 - expected, 0.0, _LN2)


def _value_moments(
    mu: np.ndarray, cov: np.ndarray, phi: np.ndarray, cov_floor: float
) -> tuple[np.ndarray, np.ndarray]:
    """Mean and standard deviation of V_k = W^T phi_k for W ~ N(mu, cov + cov_floor I)."""
    mean = np.einsum("...kd,...d->...k", phi, mu)
    var = np.einsum("...kd,...de,...ke->...k", phi, cov, phi) + cov_floor * np.sum(phi**2, axis=-1)
    # Clip round-off negatives of a PSD quadratic form before the absolute floor.
    return mean, np.sqrt(np.maximum(var, _VAR_EPS))


def _candidate_features(
    phi_i: np.ndarray, phi_j: np.ndarray, n_candidates: int
) -> tuple[np.ndarray, np.ndarray]:
    pi = np.asarray(phi_i, dtype=float)
    pj = np.asarray(phi_j, dtype=float)
    if pi.ndim != 2 or pi.shape[0] < 1:
        raise ValueError(f"phi_i must have shape (K, d) with K >= 1, got {pi.shape}")
    if pj.ndim == 2:
        pj = np.broadcast_to(pj, (n_candidates, *pj.shape))
    if pj.shape != (n_candidates, *pi.shape):
        raise ValueError(f"phi_j must have shape {(n_candidates, *pi.shape)} or {pi.shape}, got {pj.shape}")
    return pi, pj


def _check_mean(mu_i: np.ndarray, mu_j: np.ndarray, dim: int) -> tuple[np.ndarray, np.ndarray]:
    mi = np.asarray(mu_i, dtype=float)
    mj = np.asarray(mu_j, dtype=float)
    if mi.shape != (dim,):
        raise ValueError(f"mu_i must have shape ({dim},), got {mi.shape}")
    if mj.ndim != 2 or mj.shape[1] != dim:
        raise ValueError(f"mu_j must have shape (J, {dim}), got {mj.shape}")
    return mi, mj


def value_js(mu_i, cov_i, mu_j, cov_j, phi_i, phi_j, cov_floor: float = 0.0, nodes: int = 32) -> np.ndarray:
    """Mean over states of JS between the value distributions N(mu^T phi_k, phi_k^T Sigma phi_k) of tasks i and j (Eq. 17, second term).

    Parameters
    ----------
    mu_i : ndarray, shape (d,)
        Mean weights of the current task.
    cov_i : ndarray, shape (d, d)
        Weight covariance of the current task.
    mu_j : ndarray, shape (J, d)
        Mean weights of the candidates.
    cov_j : ndarray, shape (J, d, d)
        Weight covariances of the candidates.
    phi_i : ndarray, shape (K, d)
        Current task's features at the K states.
    phi_j : ndarray, shape (J, K, d) or (K, d)
        Candidates' features at the same states; (K, d) is shared by all candidates.
    cov_floor : float, default 0.0
        Added as cov_floor * I to every covariance so near-deterministic weights do not pin JS
        at ln 2; a further absolute variance floor of 1e-12 keeps the deviations positive.
    nodes : int, default 32
        Gauss-Hermite nodes for :func:`js_gaussian_1d`.

    Returns
    -------
    ndarray, shape (J,)

    Raises
    ------
    ValueError
        On inconsistent shapes or a negative cov_floor.
    """
    if not (np.isfinite(cov_floor) and cov_floor >= 0.0):
        raise ValueError(f"cov_floor must be finite and non-negative, got {cov_floor}")
    mj = np.asarray(mu_j, dtype=float)
    if mj.ndim != 2:
        raise ValueError(f"mu_j must have shape (J, d), got {mj.shape}")
    pi, pj = _candidate_features(phi_i, phi_j, mj.shape[0])
    dim = pi.shape[1]
    mi, mj = _check_mean(mu_i, mj, dim)
    ci = np.asarray(cov_i, dtype=float)
    cj = np.asarray(cov_j, dtype=float)
    if ci.shape != (dim, dim) or cj.shape != (mj.shape[0], dim, dim):
        raise ValueError(
            f"cov_i must have shape {(dim, dim)} and cov_j {(mj.shape[0], dim, dim)}, got {ci.shape} and {cj.shape}"
        )
    mean_i, std_i = _value_moments(mi, ci, pi, cov_floor)
    mean_j, std_j = _value_moments(mj, cj, pj, cov_floor)
    return js_gaussian_1d(mean_i, std_i, mean_j, std_j, nodes=nodes).mean(axis=-1)


def value_gap(mu_i, mu_j, phi_i, phi_j) -> np.ndarray:
    """Mean absolute gap between the mean value functions of tasks i and j, mean_k |mu_i^T phi_i,k - mu_j^T phi_j,k| (Eq. 17, first term).

    Parameters
    ----------
    mu_i : ndarray, shape (d,)
    mu_j : ndarray, shape (J, d)
    phi_i : ndarray, shape (K, d)
    phi_j : ndarray, shape (J, K, d) or (K, d)

    Returns
    -------
    ndarray, shape (J,)
    """
    mj = np.asarray(mu_j, dtype=float)
    if mj.ndim != 2:
        raise ValueError(f"mu_j must have shape (J, d), got {mj.shape}")
    pi, pj = _candidate_features(phi_i, phi_j, mj.shape[0])
    mi, mj = _check_mean(mu_i, mj, pi.shape[1])
    return np.mean(np.abs(pi @ mi - np.einsum("jkd,jd->jk", pj, mj)), axis=-1)


def fairness_normaliser(i: int, m_sel: int) -> int:
    """Total selections made before task i when each task k selects min(k-1, m_sel) earlier tasks (Eq. 19-20).

    For i <= m_sel + 1 this is (i-1)(i-2)/2 (Eq. 19); beyond, it is the first line of Eq. 20,
    m_sel^2 - (1 + ... + m_sel) + (i - 1 - m_sel) m_sel. (The paper's second, "simplified" line
    of Eq. 20 is an arithmetic slip: for m_sel = 2 it gives 2i - 10 where the count is 2i - 5.)

    Parameters
    ----------
    i : int
        1-based index of the current task, >= 1.
    m_sel : int
        Tasks selected per task, >= 0.

    Returns
    -------
    int
    """
    if i < 1 or m_sel < 0:
        raise ValueError(f"need i >= 1 and m_sel >= 0, got i={i}, m_sel={m_sel}")
    if i <= m_sel + 1:
        return (i - 1) * (i - 2) // 2
    return m_sel**2 - m_sel * (m_sel + 1) // 2 + (i - 1 - m_sel) * m_sel


def fairness(counts: np.ndarray, normaliser: int) -> np.ndarray:
    """Fairness penalty F_c(j) = (S_j / N_i)^2, the third term of Eq. 17 with N_i from Eq. 19-20.

    Parameters
    ----------
    counts : ndarray, shape (J,)
        Times each candidate has been selected so far, >= 0.
    normaliser : int
        N_i from :func:`fairness_normaliser`.

    Returns
    -------
    ndarray, shape (J,)
        Zeros when normaliser <= 0 or no candidate has been selected yet.
    """
    s = np.asarray(counts, dtype=float)
    if s.ndim != 1 or np.any(s < 0.0):
        raise ValueError(f"counts must be a 1-D array of non-negative counts, got shape {s.shape}")
    if normaliser <= 0 or not np.any(s > 0.0):
        return np.zeros_like(s)
    return (s / normaliser) ** 2


@dataclass(frozen=True)
class SelectionWeights:
    """Weights of the three terms of the selection cost (Eq. 17).

    Attributes
    ----------
    w_ac : float
        Weight of the mean value gap.
    w_d : float
        Weight of the value-distribution JS divergence.
    w_c : float
        Weight of the fairness penalty.
    """

    w_ac: float = 0.4
    w_d: float = 0.3
    w_c: float = 0.3

    def __post_init__(self) -> None:
        for name in ("w_ac", "w_d", "w_c"):
            value = getattr(self, name)
            if not (np.isfinite(value) and value >= 0.0):
                raise ValueError(f"selection weight {name} must be finite and non-negative, got {value}")


@dataclass(frozen=True, eq=False)
class SelectionResult:
    """Per-candidate terms of Eq. 17 and the chosen candidates.

    Attributes
    ----------
    cost : ndarray, shape (J,)
        Total cost J(j).
    value_gap : ndarray, shape (J,)
    js : ndarray, shape (J,)
    fairness : ndarray, shape (J,)
    selected : ndarray of int, shape (m,)
        Indices of the m = min(m_sel, J) least-cost candidates, ascending cost, ties to the lower index.
    """

    cost: np.ndarray
    value_gap: np.ndarray
    js: np.ndarray
    fairness: np.ndarray
    selected: np.ndarray


def select_tasks(
    mu_i,
    cov_i,
    mu_j,
    cov_j,
    phi_i,
    phi_j,
    counts,
    task_index: int,
    m_sel: int,
    weights: SelectionWeights = SelectionWeights(),
    cov_floor: float = 0.0,
    nodes: int = 32,
) -> SelectionResult:
    """Evaluate Eq. 17 for every bank task and pick the m_sel least-cost ones (Eq. 17-20).

    Parameters
    ----------
    mu_i, cov_i, mu_j, cov_j, phi_i, phi_j
        As in :func:`value_js`; J = mu_j.shape[0] candidates, possibly none.
    counts : ndarray, shape (J,)
        S_j before this selection; update it afterwards with :func:`update_counts`.
    task_index : int
        1-based index i of the current task, for the normaliser N_i.
    m_sel : int
        Tasks to select, >= 0; clipped to J (the normaliser uses the unclipped value).
    weights : SelectionWeights, optional
    cov_floor : float, default 0.0
    nodes : int, default 32

    Returns
    -------
    SelectionResult

    Raises
    ------
    ValueError
        On inconsistent shapes, m_sel < 0 or task_index < 1.
    """
    if m_sel < 0:
        raise ValueError(f"m_sel must be non-negative, got {m_sel}")
    if np.ndim(mu_j) != 2:
        raise ValueError(f"mu_j must have shape (J, d), got {np.shape(mu_j)}")
    n_candidates = np.shape(mu_j)[0]
    s = np.asarray(counts)
    if s.shape != (n_candidates,):
        raise ValueError(f"counts must have shape ({n_candidates},) to match mu_j, got {s.shape}")
    gap = value_gap(mu_i, mu_j, phi_i, phi_j)
    js = value_js(mu_i, cov_i, mu_j, cov_j, phi_i, phi_j, cov_floor=cov_floor, nodes=nodes)
    fair = fairness(s, fairness_normaliser(task_index, m_sel))
    cost = weights.w_ac * gap + weights.w_d * js + weights.w_c * fair
    if not np.all(np.isfinite(cost)):
        raise ValueError("selection cost is not finite; check the task means, covariances and features")
    # A stable sort keeps equal-cost candidates in index order.
    selected = np.argsort(cost, kind="stable")[: min(m_sel, n_candidates)]
    return SelectionResult(cost=cost, value_gap=gap, js=js, fairness=fair, selected=selected.astype(int))


def update_counts(counts: np.ndarray, selected: np.ndarray) -> np.ndarray:
    """Selection counts S_j after a selection, counts + 1 at the selected indices (the S_j of Eq. 17).

    Parameters
    ----------
    counts : ndarray, shape (J,)
    selected : ndarray of int
        Indices chosen by :func:`select_tasks`.

    Returns
    -------
    ndarray, shape (J,)
        A new array; the input is left unchanged.
    """
    new = np.array(counts, copy=True)
    idx = np.asarray(selected, dtype=int)
    if new.ndim != 1 or np.any(idx < 0) or np.any(idx >= new.shape[0]):
        raise ValueError(f"selected indices {idx.tolist()} out of range for {new.shape} counts")
    np.add.at(new, idx, 1)
    return new
