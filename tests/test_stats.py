"""Tests of alsl_cli.model.stats: percentile-bootstrap intervals of a mean, plain and paired."""

from __future__ import annotations

import math

import numpy as np
import pytest

from alsl_cli.model.stats import bootstrap_ci, paired_bootstrap_ci

pytestmark = pytest.mark.kernel_free   # never runs the numba kernel: need not wait for it


def test_interval_holds_the_sample_mean():
    x = np.random.default_rng(1).normal(3.0, 2.0, 25)
    mean, lo, hi = bootstrap_ci(x)
    assert mean == pytest.approx(x.mean(), abs=1e-12)
    assert lo < mean < hi


def test_width_matches_the_standard_error():
    # For a mean the percentile interval is close to mean +- 1.96 s / sqrt(n).
    x = np.random.default_rng(2).normal(0.0, 1.0, 200)
    _, lo, hi = bootstrap_ci(x)
    expected = 2 * 1.959964 * x.std() / math.sqrt(x.size)
    assert (hi - lo) == pytest.approx(expected, rel=0.1)


def test_interval_shrinks_like_one_over_sqrt_n():
    rng = np.random.default_rng(3)
    small, large = rng.normal(0.0, 1.0, 100), rng.normal(0.0, 1.0, 400)
    w_small = np.subtract(*bootstrap_ci(small)[2:0:-1])
    w_large = np.subtract(*bootstrap_ci(large)[2:0:-1])
    assert 1.6 < w_small / w_large < 2.5  # sqrt(400 / 100) = 2


def test_coverage_of_a_known_normal_mean():
    rng = np.random.default_rng(4)
    mu, trials, n = 1.5, 600, 30
    hits = 0
    for k in range(trials):
        _, lo, hi = bootstrap_ci(rng.normal(mu, 1.0, n), n_boot=1000, seed=k)
        hits += lo <= mu <= hi
    # The percentile bootstrap under-covers a little at n = 30 (about 0.94); the binomial sd is ~0.01.
    assert 0.91 <= hits / trials <= 0.975


def test_lower_level_gives_a_nested_interval():
    x = np.random.default_rng(5).exponential(1.0, 40)
    _, lo95, hi95 = bootstrap_ci(x, level=0.95)
    _, lo50, hi50 = bootstrap_ci(x, level=0.5)
    assert lo95 < lo50 < hi50 < hi95


def test_nans_are_dropped():
    x = [1.0, float("nan"), 2.0, 4.0, float("nan")]
    assert bootstrap_ci(x) == bootstrap_ci([1.0, 2.0, 4.0])
    assert bootstrap_ci(x)[0] == pytest.approx(7.0 / 3.0)


def test_one_value_and_no_value():
    assert bootstrap_ci([2.5]) == (2.5, 2.5, 2.5)
    assert bootstrap_ci([float("nan"), 0.1]) == (0.1, 0.1, 0.1)
    assert all(math.isnan(v) for v in bootstrap_ci([]))
    assert all(math.isnan(v) for v in bootstrap_ci([float("nan")]))


def test_constant_sample_has_a_zero_width_interval():
    assert bootstrap_ci([0.25] * 7) == pytest.approx((0.25, 0.25, 0.25), abs=1e-15)


def test_generators_are_accepted():
    assert bootstrap_ci(float(v) for v in range(5)) == bootstrap_ci(np.arange(5.0))


def test_seed_determinism():
    x = np.random.default_rng(6).normal(size=12)
    assert bootstrap_ci(x, seed=3) == bootstrap_ci(x, seed=3)
    assert bootstrap_ci(x, seed=3) != bootstrap_ci(x, seed=4)


@pytest.mark.parametrize("kwargs", [{"level": 0.0}, {"level": 1.0}, {"level": 95}, {"n_boot": 0}])
def test_bad_arguments(kwargs):
    with pytest.raises(ValueError):
        bootstrap_ci([1.0, 2.0], **kwargs)


def test_paired_identical_arrays_give_zero():
    x = np.random.default_rng(7).normal(size=15)
    assert paired_bootstrap_ci(x, x) == (0.0, 0.0, 0.0)


def test_pairing_cancels_the_shared_part():
    rng = np.random.default_rng(8)
    shared = rng.normal(0.0, 10.0, 20)  # e.g. the seed's effect, common to both methods
    a = shared + 1.0 + rng.normal(0.0, 0.1, 20)
    b = shared + rng.normal(0.0, 0.1, 20)
    mean, lo, hi = paired_bootstrap_ci(a, b)
    assert mean == pytest.approx(np.mean(a - b))
    assert lo < 1.0 < hi and hi - lo < 0.2
    _, lo_a, hi_a = bootstrap_ci(a)
    assert hi_a - lo_a > 10 * (hi - lo)  # unpaired, the shared spread dominates


def test_paired_is_antisymmetric_and_drops_nan_pairs():
    a = np.array([1.0, 2.0, np.nan, 5.0, 3.0])
    b = np.array([0.5, np.nan, 1.0, 4.0, 1.0])
    mean, lo, hi = paired_bootstrap_ci(a, b)
    assert mean == pytest.approx(np.mean([0.5, 1.0, 2.0]))
    assert paired_bootstrap_ci(b, a) == pytest.approx((-mean, -hi, -lo))


def test_paired_needs_equal_lengths():
    with pytest.raises(ValueError, match="length"):
        paired_bootstrap_ci([1.0, 2.0], [1.0])
