"""Bootstrap confidence intervals of a mean, for comparing runs over seeds.

Both functions are pure and deterministic: the resampling draws come from
``numpy.random.default_rng(seed)``, so the same inputs give the same interval.
"""

from __future__ import annotations

from collections.abc import Iterable

import numpy as np

__all__ = ["bootstrap_ci", "paired_bootstrap_ci"]


def _floats(values: Iterable[float]) -> np.ndarray:
    # list() first so generators work too; arrays pass through without a copy.
    return np.asarray(values if isinstance(values, np.ndarray) else list(values), dtype=float).ravel()


def _check(level: float, n_boot: int) -> None:
    if not 0.0 < level < 1.0:
        raise ValueError(f"level must lie in (0, 1), got {level}")
    if n_boot < 1:
        raise ValueError(f"n_boot must be at least 1, got {n_boot}")


def bootstrap_ci(
    values: Iterable[float], level: float = 0.95, n_boot: int = 10000, seed: int = 0
) -> tuple[float, float, float]:
    """Mean of ``values`` and its percentile-bootstrap confidence interval.

    Parameters
    ----------
    values : iterable of float
        Sample; NaNs are dropped first.
    level : float
        Coverage of the interval, in (0, 1).
    n_boot : int
        Number of bootstrap resamples (memory grows as ``n_boot * len(values)``).
    seed : int
        Seed of the resampling generator.

    Returns
    -------
    mean, lo, hi : float
        Sample mean and the ``(1 - level) / 2`` and ``(1 + level) / 2``
        quantiles of the resampled means. One value ``v`` gives
        ``(v, v, v)``; no value gives three NaNs.

    Raises
    ------
    ValueError
        If ``level`` is outside (0, 1) or ``n_boot < 1``.
    """
    _check(level, n_boot)
    x = _floats(values)
    x = x[~np.isnan(x)]
    if x.size == 0:
        return (float("nan"),) * 3
    if x.size == 1:
        v = float(x[0])
        return v, v, v
    rng = np.random.default_rng(seed)
    means = x[rng.integers(0, x.size, size=(n_boot, x.size))].mean(axis=1)
    lo, hi = np.quantile(means, [(1.0 - level) / 2.0, (1.0 + level) / 2.0])
    return float(x.mean()), float(lo), float(hi)


def paired_bootstrap_ci(
    a: Iterable[float], b: Iterable[float], level: float = 0.95, n_boot: int = 10000, seed: int = 0
) -> tuple[float, float, float]:
    """Mean of the paired differences ``a - b`` and its percentile-bootstrap interval.

    Pairs are resampled together, so what ``a`` and ``b`` share (e.g. the
    seed of a run) cancels out of the interval.

    Parameters
    ----------
    a, b : iterable of float
        Paired samples of the same length; a pair with a NaN on either side
        is dropped.
    level, n_boot, seed
        As in :func:`bootstrap_ci`.

    Returns
    -------
    mean, lo, hi : float
        As :func:`bootstrap_ci` of ``a - b``.

    Raises
    ------
    ValueError
        If ``a`` and ``b`` differ in length, or as :func:`bootstrap_ci`.
    """
    xa, xb = _floats(a), _floats(b)
    if xa.shape != xb.shape:
        raise ValueError(f"paired samples differ in length: {xa.size} and {xb.size}")
    return bootstrap_ci(xa - xb, level, n_boot, seed)
