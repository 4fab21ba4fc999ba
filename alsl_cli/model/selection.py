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

Task selection evaluates JS at M x K (candidate, state) pairs, so by default it reads JS from a table
(:func:`js_gaussian_table`) instead of running the quadrature at every pair. By translation and scale
invariance JS between N(m1, s1^2) and N(m2, s2^2) depends only on

    x = |m1 - m2| / sqrt(s1^2 + s2^2)   and   L = |ln(s1 / s2)|,

and it is even in the signed ln(s1 / s2), so F(x, L) is smooth on the quarter plane with zero slope on
both edges. The table holds F at the nodes of a uniform grid in u = x / (3 + x) and v = L / (3 + L),
both in [0, 1] (u = 1 or v = 1 being the limit F = ln 2, so every input is covered), computed with
this module's quadrature at 128 nodes (itself within about 4e-9 of the exact value), and
interpolates it with the tensor-product cubic spline whose slope vanishes on all four edges; the
interpolation error is below 2.5e-8 everywhere (see :func:`js_gaussian_table`). The 128 x 96 table
is built once per process, on first use, in 0.1-0.3 s.
"""

from __future__ import annotations

import functools
from dataclasses import dataclass

import numpy as np
from numpy.polynomial.hermite import hermgauss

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

_LN2 = float(np.log(2.0))
# Absolute variance floor: keeps the value standard deviation positive for states with phi = 0.
_VAR_EPS = 1e-12
# How select_tasks / value_js evaluate JS.
_JS_METHODS = ("table", "quadrature")

# JS table (see the module docstring): F(x, L) on a uniform grid in u = x / (CX + x), v = L / (CL + L).
_TABLE_NU = 128  # grid nodes in u, including u = 0 and u = 1
_TABLE_NV = 96  # grid nodes in v, including v = 0 and v = 1
_TABLE_CX = 3.0
_TABLE_CL = 3.0
_TABLE_NODES = 128  # Gauss-Hermite nodes for the tabulated values
_TABLE_LMAX = 40.0  # beyond this ln(s_w / s_n), F equals ln 2 to double precision
# x above this maps to u = 1 (and keeps x / (CX + x) away from inf / inf).
_TABLE_XBIG = 1e300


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


def _clamped_spline(y: np.ndarray) -> np.ndarray:
    """Cubic-spline coefficients along axis 0 of y, on a uniform grid, with zero end slopes.

    Returns shape (4, n - 1, *y.shape[1:]): for t in [0, 1] across interval i the spline is
    c[0, i] t^3 + c[1, i] t^2 + c[2, i] t + c[3, i], with c[3] = y[:-1] exactly.
    """
    n = y.shape[0]
    # Slopes per unit t: s_{i-1} + 4 s_i + s_{i+1} = 3 (y_{i+1} - y_{i-1}) inside, s_0 = s_{n-1} = 0.
    # Thomas algorithm on the (1, 4, 1) system, vectorised over the trailing axes (no LAPACK call).
    slopes = np.zeros_like(y)
    rhs = 3.0 * (y[2:] - y[:-2])
    diag = np.empty(n - 2)
    diag[0] = 4.0
    for i in range(1, n - 2):
        diag[i] = 4.0 - 1.0 / diag[i - 1]
        rhs[i] -= rhs[i - 1] / diag[i - 1]
    slopes[n - 2] = rhs[n - 3] / diag[n - 3]
    for i in range(n - 4, -1, -1):
        slopes[i + 1] = (rhs[i] - slopes[i + 2]) / diag[i]
    y0, y1, s0, s1 = y[:-1], y[1:], slopes[:-1], slopes[1:]
    return np.stack([2.0 * (y0 - y1) + s0 + s1, 3.0 * (y1 - y0) - 2.0 * s0 - s1, s0, y0])


@functools.lru_cache(maxsize=1)
def _js_table() -> np.ndarray:
    """Bicubic coefficients of the JS table, shape (NU - 1, NV - 1, 16), built once.

    Row [i, j] holds the cell's polynomial sum_{q,p} c[4 q + p] tv^(3 - q) tu^(3 - p) in the local
    coordinates tu, tv in [0, 1] of the cell [u_i, u_i+1] x [v_j, v_j+1].
    """
    u = np.linspace(0.0, 1.0, _TABLE_NU)
    v = np.linspace(0.0, 1.0, _TABLE_NV)
    x = _TABLE_CX * u[:-1] / (1.0 - u[:-1])
    ell = np.minimum(_TABLE_CL * v[:-1] / (1.0 - v[:-1]), _TABLE_LMAX)
    wide = np.exp(ell)
    values = np.full((_TABLE_NU, _TABLE_NV), _LN2)
    values[:-1, :-1] = js_gaussian_1d(0.0, 1.0, x[:, None] * np.hypot(1.0, wide), wide, nodes=_TABLE_NODES)
    values[0, 0] = 0.0  # identical Gaussians
    # Tensor-product spline: interpolate along u, then the u-coefficients along v (both linear).
    # Zero end slopes are exact: F is even in x and in the signed L, and flat at ln 2.
    cu = _clamped_spline(values)  # (4 p, NU-1 i, NV j)
    c = _clamped_spline(np.moveaxis(cu, 2, 0))  # (4 q, NV-1 j, 4 p, NU-1 i)
    coef = np.ascontiguousarray(c.transpose(3, 1, 0, 2).reshape(_TABLE_NU - 1, _TABLE_NV - 1, 16))
    coef.flags.writeable = False
    return coef


def _table_lookup_loop(x, ell, coef, out):  # pragma: no cover - compiled by numba
    """Scalar-loop table lookup, compiled with numba by :func:`_table_lookup`; see :func:`_table_lookup_numpy`."""
    nu1 = coef.shape[0]
    nv1 = coef.shape[1]
    for n in range(x.shape[0]):
        xn = x[n]
        ln = ell[n]
        if xn != xn or ln != ln:
            out[n] = np.nan
            continue
        fu = nu1 * (xn / (_TABLE_CX + xn) if xn < _TABLE_XBIG else 1.0)
        fv = nv1 * (ln / (_TABLE_CL + ln) if ln < _TABLE_XBIG else 1.0)
        i = min(int(fu), nu1 - 1)
        j = min(int(fv), nv1 - 1)
        tu = fu - i
        tv = fv - j
        c = coef[i, j]
        acc = 0.0
        for q in range(4):
            r = ((c[4 * q] * tu + c[4 * q + 1]) * tu + c[4 * q + 2]) * tu + c[4 * q + 3]
            acc = acc * tv + r
        out[n] = min(max(acc, 0.0), _LN2)


def _table_lookup_numpy(x: np.ndarray, ell: np.ndarray, coef: np.ndarray) -> np.ndarray:
    """Vectorised table lookup at flat x >= 0, L >= 0: the same arithmetic as the compiled loop."""
    nu1, nv1 = coef.shape[:2]
    with np.errstate(invalid="ignore"):
        fu = nu1 * np.where(x < _TABLE_XBIG, x / (_TABLE_CX + np.minimum(x, _TABLE_XBIG)), 1.0)
        fv = nv1 * np.where(ell < _TABLE_XBIG, ell / (_TABLE_CL + np.minimum(ell, _TABLE_XBIG)), 1.0)
    bad = np.isnan(x) | np.isnan(ell)  # fu, fv are 1 there (NaN < XBIG is false); masked below
    i = np.minimum(fu.astype(np.intp), nu1 - 1)
    j = np.minimum(fv.astype(np.intp), nv1 - 1)
    tu, tv = fu - i, fv - j
    c = np.take(coef.reshape(-1, 16), i * nv1 + j, axis=0)
    acc = np.zeros_like(tu)
    for q in range(4):
        r = ((c[:, 4 * q] * tu + c[:, 4 * q + 1]) * tu + c[:, 4 * q + 2]) * tu + c[:, 4 * q + 3]
        acc = acc * tv + r
    out = np.minimum(np.maximum(acc, 0.0), _LN2)
    out[bad] = np.nan
    return out


@functools.lru_cache(maxsize=1)
def _compiled_lookup():
    """The numba-compiled lookup loop (cached on disk by numba), or None without numba."""
    try:
        from numba import njit
    except ImportError:  # pragma: no cover - numba is optional
        return None
    return njit(cache=True, nogil=True)(_table_lookup_loop)


def _table_lookup(x: np.ndarray, ell: np.ndarray) -> np.ndarray:
    """F(x, L) from the table at x = |dm| / sqrt(s1^2 + s2^2) >= 0, L = |ln(s1 / s2)| (any equal shapes)."""
    coef = _js_table()
    shape = np.shape(x)
    xf = np.ascontiguousarray(x, dtype=float).reshape(-1)
    lf = np.ascontiguousarray(ell, dtype=float).reshape(-1)
    loop = _compiled_lookup()
    if loop is None:  # pragma: no cover - numba is optional
        return _table_lookup_numpy(xf, lf, coef).reshape(shape)
    out = np.empty_like(xf)
    loop(xf, lf, coef, out)
    return out.reshape(shape)


def js_gaussian_table(m1, s1, m2, s2) -> np.ndarray:
    """Jensen-Shannon divergence (natural log) between N(m1, s1^2) and N(m2, s2^2) read from a precomputed table (Eq. 17).

    The same quantity as :func:`js_gaussian_1d`, interpolated in the two invariants
    x = |m1 - m2| / sqrt(s1^2 + s2^2) and L = |ln(s1 / s2)| (see the module docstring). Against
    ``js_gaussian_1d(..., nodes=128)`` the measured maximum absolute error is 2.45e-8 (worst near
    |m1 - m2| = 11 s_n, s_w / s_n = 3.6) over 2.3e5 random and grid pairs with means 0..50 narrow or
    wide deviations apart and width ratios 1e-6..1e6; against 256 nodes (within 4e-9 of 128) it is
    also 2.45e-8, and the default 32-node quadrature is off by up to 5.5e-6 on the same set.
    Identical Gaussians give exactly 0, far-apart ones ln 2; the result is exactly symmetric in the
    two Gaussians and lies in [0, ln 2]. The table is built on the first call (0.1-0.3 s); with numba
    available the lookup is a compiled loop (compiled, or loaded from numba's on-disk cache, on the
    first call too), else a vectorised numpy lookup with the same arithmetic.

    Parameters
    ----------
    m1, s1, m2, s2 : array_like
        Means and standard deviations; broadcast together. s1, s2 must be > 0.

    Returns
    -------
    ndarray
        JS in [0, ln 2], of the broadcast shape (NaN where a mean is NaN).

    Raises
    ------
    ValueError
        If a standard deviation is not strictly positive or finite.
    """
    m1, s1, m2, s2 = np.broadcast_arrays(*(np.asarray(v, dtype=float) for v in (m1, s1, m2, s2)))
    if not (np.all(s1 > 0.0) and np.all(s2 > 0.0) and np.all(np.isfinite(s1)) and np.all(np.isfinite(s2))):
        raise ValueError("standard deviations must be finite and > 0 (floor them before calling)")
    with np.errstate(invalid="ignore", over="ignore"):
        x = np.abs(m1 - m2) / np.hypot(s1, s2)
    return _table_lookup(x, np.abs(np.log(s1) - np.log(s2)))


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
    return _table_lookup(x, ell).mean(axis=-1)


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
    js: str = "table",
    normalise: bool = False,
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
        it is), so the weights w weigh comparable spreads rather than raw units (SPEC §5 (iv)).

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
    fair = fairness(s, fairness_normaliser(task_index, m_sel))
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
