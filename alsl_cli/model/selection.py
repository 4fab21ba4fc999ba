"""Relevance of past tasks to the current one and the selection of the M_sel most relevant (Eq. 17-20).

For the current task i with weight distribution rho_i = N(mu_i, Sigma_i) and a bank task j with
rho_j = N(mu_j, Sigma_j), the selection cost of Eq. 17 is

    J(j) = w_ac * mean_k |mu_i^T phi_i(xi_k) - mu_j^T phi_j(xi_k)|
         + w_d  * mean_k JS(N(mu_i^T phi_i,k, phi_i,k^T Sigma_i phi_i,k), N(mu_j^T phi_j,k, phi_j,k^T Sigma_j phi_j,k))
         + w_c  * F_c(j),

where F_c(j) = (S_j / N_i)^2 penalises tasks that have already been selected often; S_j counts the
past selections of task j and N_i the total selections made before task i (Eq. 19-20).

The Jensen-Shannon divergences are computed in model/divergence.py.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from alsl_cli.model.divergence import js_from_invariants, js_gaussian_1d, js_gaussian_table

__all__ = [
    "SelectionResult",
    "SelectionWeights",
    "fairness",
    "fairness_normaliser",
    "js_gaussian_1d",
    "js_gaussian_table",
    "select_tasks",
    "update_counts",
    "value_gap",
    "value_js",
]

# Absolute variance floor: keeps the value standard deviation positive for states with phi = 0.
_VAR_EPS = 1e-12
# How select_tasks / value_js evaluate JS.
_JS_METHODS = ("table", "quadrature")

def _value_means(mu: np.ndarray, phi: np.ndarray) -> np.ndarray:
    """Mean values mu^T phi_k: mu (d,) with phi (K, d), or mu (J, d) with phi (J, K, d)."""
    return (phi @ mu[..., None])[..., 0]


def _value_moments(
    mu: np.ndarray, cov: np.ndarray, phi: np.ndarray, cov_floor: float
) -> tuple[np.ndarray, np.ndarray]:
    """Mean and variance (floored at 1e-12) of V_k = W^T phi_k for W ~ N(mu, cov + cov_floor I).

    One task (mu (d,), cov (d, d), phi (K, d)) or a bank (mu (J, d), cov (J, d, d), phi (J, K, d)),
    with batched matrix products: a three-operand einsum is several times slower for J = 1000.
    """
    var = np.einsum("...kd,...kd->...k", phi @ cov, phi)
    if cov_floor > 0.0:
        var = var + cov_floor * np.einsum("...kd,...kd->...k", phi, phi)
    # Clip round-off negatives of a PSD quadratic form to the absolute floor.
    return _value_means(mu, phi), np.maximum(var, _VAR_EPS)


def _js_from_moments(
    mean_i: np.ndarray, var_i: np.ndarray, mean_j: np.ndarray, var_j: np.ndarray, js: str, nodes: int
) -> np.ndarray:
    """Mean over the last (state) axis of JS(N(mean_i, var_i), N(mean_j, var_j))."""
    if js == "quadrature":
        return js_gaussian_1d(mean_i, np.sqrt(var_i), mean_j, np.sqrt(var_j), nodes=nodes).mean(axis=-1)
    if not (np.all(np.isfinite(var_i)) and np.all(np.isfinite(var_j))):
        raise ValueError("standard deviations must be finite and > 0 (floor them before calling)")
    with np.errstate(invalid="ignore", over="ignore"):
        x = np.abs(mean_j - mean_i) / np.sqrt(var_i + var_j)
    ell = 0.5 * np.abs(np.log(var_j) - np.log(var_i))
    return js_from_invariants(x, ell).mean(axis=-1)


def _check_js(js: str) -> None:
    if js not in _JS_METHODS:
        raise ValueError(f"js must be one of {_JS_METHODS}, got {js!r}")


def _candidate_features(
    phi_i: np.ndarray, phi_j: np.ndarray, n_candidates: int
) -> tuple[np.ndarray, np.ndarray]:
    pi = np.asarray(phi_i, dtype=float)
    pj = np.asarray(phi_j, dtype=float)
    if pi.ndim != 2 or pi.shape[0] < 1:
        raise ValueError(f"phi_i must have shape (K, d) with K >= 1, got {pi.shape}")
    if pj.ndim == 2:
        # A real copy, not a broadcast view: shared and per-candidate features then take the very same
        # arithmetic (bit-identical results), and the copy costs little next to the products.
        pj = np.ascontiguousarray(np.broadcast_to(pj, (n_candidates, *pj.shape)))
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


def _bank_moments(mu_i, cov_i, mu_j, cov_j, phi_i, phi_j, cov_floor: float):
    """Validated value moments (mean_i, var_i) of shape (K,) and (mean_j, var_j) of shape (J, K)."""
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
    return (*_value_moments(mi, ci, pi, cov_floor), *_value_moments(mj, cj, pj, cov_floor))


def value_js(
    mu_i, cov_i, mu_j, cov_j, phi_i, phi_j, cov_floor: float = 0.0, nodes: int = 32, js: str = "table"
) -> np.ndarray:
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
        Gauss-Hermite nodes for :func:`js_gaussian_1d`; used only with js="quadrature".
    js : {"table", "quadrature"}, default "table"
        "table" reads JS from :func:`js_gaussian_table` (error below 3e-8, no per-node work);
        "quadrature" evaluates :func:`js_gaussian_1d` with `nodes` at every (candidate, state).

    Returns
    -------
    ndarray, shape (J,)

    Raises
    ------
    ValueError
        On inconsistent shapes, a negative cov_floor or an unknown js.
    """
    _check_js(js)
    mean_i, var_i, mean_j, var_j = _bank_moments(mu_i, cov_i, mu_j, cov_j, phi_i, phi_j, cov_floor)
    return _js_from_moments(mean_i, var_i, mean_j, var_j, js, nodes)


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
    return np.mean(np.abs(_value_means(mi, pi) - _value_means(mj, pj)), axis=-1)


def fairness_normaliser(i: int, m_sel: int, literal: bool = False) -> int:
    """Total selections made before task i when each task k selects min(k-1, m_sel) earlier tasks (Eq. 19-20).

    For i <= m_sel + 1 this is (i-1)(i-2)/2 (Eq. 19 as a count); beyond, it is the first line of Eq. 20,
    m_sel^2 - (1 + ... + m_sel) + (i - 1 - m_sel) m_sel. (The paper's second, "simplified" line
    of Eq. 20 is an arithmetic slip: for m_sel = 2 it gives 2i - 10 where the count is 2i - 5.)

    Parameters
    ----------
    i : int
        1-based index of the current task, >= 1.
    m_sel : int
        Tasks selected per task, >= 0.
    literal : bool
        Eq. 19 as printed, i(i-1)/2, for i <= m_sel + 1 (`selection.fairness=eq19`).

    Returns
    -------
    int
    """
    if i < 1 or m_sel < 0:
        raise ValueError(f"need i >= 1 and m_sel >= 0, got i={i}, m_sel={m_sel}")
    if i <= m_sel + 1:
        return i * (i - 1) // 2 if literal else (i - 1) * (i - 2) // 2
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
    js: str = "table",
    normalise: bool = False,
    normaliser: int | None = None,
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
        Gauss-Hermite nodes, used only with js="quadrature".
    js : {"table", "quadrature"}, default "table"
        How the JS term is evaluated; see :func:`value_js`.
    normalise : bool, default False
        Divide each term by its standard deviation over the candidates (a term that does not vary is left as
        it is), so the weights w weigh comparable spreads rather than raw units (THEORY.md §9, calibrated item 4).
    normaliser : int, optional
        N_i of the fairness term given directly (e.g. the selections counted in `counts`, one population);
        None: :func:`fairness_normaliser` of task_index and m_sel (Eq. 19-20).

    Returns
    -------
    SelectionResult
        The terms are reported as computed, before any normalisation; `cost` is the value ranked.

    Raises
    ------
    ValueError
        On inconsistent shapes, m_sel < 0, task_index < 1 or an unknown js.

    Notes
    -----
    The value moments are computed once, with batched products, and shared by the gap and JS terms;
    every step is vectorised over the candidates, so the cost is linear in J (about 1-3 ms for
    J = 1000 and K = 8-50 with the table).
    """
    if m_sel < 0:
        raise ValueError(f"m_sel must be non-negative, got {m_sel}")
    _check_js(js)
    if np.ndim(mu_j) != 2:
        raise ValueError(f"mu_j must have shape (J, d), got {np.shape(mu_j)}")
    n_candidates = np.shape(mu_j)[0]
    s = np.asarray(counts)
    if s.shape != (n_candidates,):
        raise ValueError(f"counts must have shape ({n_candidates},) to match mu_j, got {s.shape}")
    fair = fairness(s, fairness_normaliser(task_index, m_sel) if normaliser is None else normaliser)
    mean_i, var_i, mean_j, var_j = _bank_moments(mu_i, cov_i, mu_j, cov_j, phi_i, phi_j, cov_floor)
    gap = np.mean(np.abs(mean_i - mean_j), axis=-1)
    js_term = _js_from_moments(mean_i, var_i, mean_j, var_j, js, nodes)
    scaled = [_by_spread(v) if normalise else v for v in (gap, js_term, fair)]
    cost = weights.w_ac * scaled[0] + weights.w_d * scaled[1] + weights.w_c * scaled[2]
    if not np.all(np.isfinite(cost)):
        raise ValueError("selection cost is not finite; check the task means, covariances and features")
    # A stable sort keeps equal-cost candidates in index order.
    selected = np.argsort(cost, kind="stable")[: min(m_sel, n_candidates)]
    return SelectionResult(cost=cost, value_gap=gap, js=js_term, fairness=fair, selected=selected.astype(int))


def _by_spread(v: np.ndarray) -> np.ndarray:
    """v over its standard deviation across candidates (v itself when that is zero or there is one candidate)."""
    sd = float(np.std(v)) if np.size(v) > 1 else 0.0
    return v / sd if sd > 1e-300 else v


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
