"""Jensen-Shannon divergence between 1-D Gaussians, the selection's distribution term (Eq. 17).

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

import numpy as np
from numpy.polynomial.hermite import hermgauss

__all__ = ["js_gaussian_1d", "js_gaussian_table", "js_from_invariants"]

_LN2 = float(np.log(2.0))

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
    """Scalar-loop table lookup, compiled with numba by :func:`js_from_invariants`.

    numpy twin: :func:`_table_lookup_numpy` (tests/test_selection.py compares them).
    """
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


# from this many pairs on, the compiled lookup (7x faster than numpy's at 2e5 pairs, 0.5 s to compile); below, the
# numpy lookup (0.2 ms at 4096 pairs, no compile: a bank of tens of tasks never compiles it)
_COMPILED_FROM = 4096


def js_from_invariants(x: np.ndarray, ell: np.ndarray) -> np.ndarray:
    """F(x, L) from the table at x = |dm| / sqrt(s1^2 + s2^2) >= 0, L = |ln(s1 / s2)| (any equal shapes).

    The numpy lookup below _COMPILED_FROM pairs, the compiled loop from there on: the same arithmetic, the same
    numbers (tests/test_selection.py).
    """
    coef = _js_table()
    shape = np.shape(x)
    xf = np.ascontiguousarray(x, dtype=float).reshape(-1)
    lf = np.ascontiguousarray(ell, dtype=float).reshape(-1)
    loop = _compiled_lookup() if xf.size >= _COMPILED_FROM else None
    if loop is None:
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
    two Gaussians and lies in [0, ln 2]. The table is built on the first call (0.1-0.3 s); the lookup is
    a vectorised numpy lookup, and from 4096 pairs on (with numba available) a compiled loop with the same
    arithmetic (compiled, or loaded from numba's on-disk cache, on the first such call).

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
    return js_from_invariants(x, np.abs(np.log(s1) - np.log(s2)))
