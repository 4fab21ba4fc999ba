"""Tests of alsl_cli.model.consolidation: Gaussian fits, Fisher diagonals and the EWC step (Eq. 21-22)."""

import numpy as np
import pytest

from alsl_cli.model.consolidation import (
    ConsolidationTerms,
    consolidated_step,
    consolidation_terms,
    ewc_penalty,
    fisher_diagonal,
    fit_gaussian,
    ledoit_wolf_shrinkage,
    no_consolidation,
    task_memory,
)
from alsl_cli.model.critic import HJBTerms

pytestmark = pytest.mark.kernel_free   # never runs the numba kernel: need not wait for it


def _textbook_lw(samples):
    """Ledoit-Wolf (2004) intensity from its definition, written independently of the module."""
    x = samples - samples.mean(axis=0)
    n, d = x.shape
    s = x.T @ x / n
    target = np.trace(s) / d * np.eye(d)
    d2 = np.sum((s - target) ** 2)
    b2 = sum(np.sum((np.outer(xk, xk) - s) ** 2) for xk in x) / n**2
    return 0.0 if d2 == 0 else min(b2, d2) / d2


def _bank(rng, s=3, d=5):
    return rng.uniform(0.1, 2.0, size=(s, d)), rng.normal(size=(s, d))


def test_fit_gaussian_without_shrinkage_is_numpy_mean_and_biased_cov():
    rng = np.random.default_rng(0)
    samples = rng.normal(size=(500, 4)) @ rng.normal(size=(4, 4))
    mean, cov = fit_gaussian(samples, shrinkage=0.0)
    np.testing.assert_allclose(mean, samples.mean(axis=0), rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(cov, np.cov(samples, rowvar=False, ddof=0), rtol=1e-12, atol=1e-12)


def test_fit_gaussian_recovers_distribution_from_many_samples():
    rng = np.random.default_rng(1)
    true_mean = np.array([1.0, -2.0, 0.5])
    root = np.array([[1.0, 0.0, 0.0], [0.5, 2.0, 0.0], [-0.3, 0.2, 0.7]])
    samples = true_mean + rng.normal(size=(200_000, 3)) @ root.T
    mean, cov = fit_gaussian(samples)
    np.testing.assert_allclose(mean, true_mean, atol=0.02)
    np.testing.assert_allclose(cov, root @ root.T, atol=0.03)


def test_lw_intensity_hand_derived_case():
    # Centred samples (1,0), (0,1), (-1,-1): S = [[2,1],[1,2]]/3, target (2/3) I, d^2 = 2/9,
    # b^2 = (7/9 + 7/9 + 10/9) / 9 = 8/27 > d^2, so the intensity clips to 1 and Sigma = (2/3) I.
    samples = np.array([[1.0, 0.0], [0.0, 1.0], [-1.0, -1.0]])
    assert ledoit_wolf_shrinkage(samples) == pytest.approx(1.0)
    _, cov = fit_gaussian(samples)
    np.testing.assert_allclose(cov, (2.0 / 3.0) * np.eye(2), atol=1e-15)


@pytest.mark.parametrize(("n", "d"), [(3, 6), (8, 4), (40, 5), (200, 3)])
def test_lw_intensity_matches_textbook_definition(n, d):
    rng = np.random.default_rng(n * d)
    samples = rng.normal(size=(n, d)) * np.linspace(0.5, 3.0, d)
    intensity = _textbook_lw(samples)
    assert ledoit_wolf_shrinkage(samples) == pytest.approx(intensity, rel=1e-10, abs=1e-14)
    s = np.cov(samples, rowvar=False, ddof=0)
    expected = (1 - intensity) * s + intensity * np.trace(s) / d * np.eye(d)
    np.testing.assert_allclose(fit_gaussian(samples)[1], expected, rtol=1e-10, atol=1e-14)


def test_lw_intensity_is_strictly_inside_unit_interval_and_vanishes_with_many_samples():
    rng = np.random.default_rng(2)
    scales = np.array([1.0, 2.0, 3.0, 4.0])  # anisotropic, so the target is not the truth
    intensities = [ledoit_wolf_shrinkage(rng.normal(size=(n, 4)) * scales) for n in (10, 100, 1000, 100_000)]
    assert all(0.0 <= s <= 1.0 for s in intensities)
    assert intensities[-1] < 1e-3
    assert intensities[-1] < intensities[0]


def test_fit_gaussian_is_positive_definite_with_fewer_samples_than_weights():
    rng = np.random.default_rng(3)
    samples = rng.normal(size=(4, 10))
    _, raw = fit_gaussian(samples, shrinkage=0.0)
    _, cov = fit_gaussian(samples)
    assert np.linalg.matrix_rank(raw) < 10  # the plain estimate is singular here
    np.testing.assert_array_equal(cov, cov.T)
    assert np.linalg.eigvalsh(cov).min() > 0.0


def test_single_sample_gives_zero_covariance():
    sample = np.array([[1.0, 2.0, 3.0]])
    for shrinkage in (None, 0.5):
        mean, cov = fit_gaussian(sample, shrinkage=shrinkage)
        np.testing.assert_array_equal(mean, sample[0])
        np.testing.assert_array_equal(cov, np.zeros((3, 3)))


def test_fit_gaussian_batches_are_independent():
    rng = np.random.default_rng(4)
    samples = rng.normal(size=(3, 7, 4)) * np.array([1.0, 5.0, 0.2])[:, None, None]
    mean, cov = fit_gaussian(samples)
    for b in range(3):
        m_b, c_b = fit_gaussian(samples[b])
        np.testing.assert_allclose(mean[b], m_b, rtol=1e-13)
        np.testing.assert_allclose(cov[b], c_b, rtol=1e-12, atol=1e-15)


@pytest.mark.parametrize("bad", [np.zeros(3), np.zeros((0, 3)), np.array([[np.nan, 1.0]])])
def test_fit_gaussian_rejects_bad_samples(bad):
    with pytest.raises(ValueError):
        fit_gaussian(bad)


def test_fit_gaussian_rejects_shrinkage_outside_unit_interval():
    with pytest.raises(ValueError, match="shrinkage"):
        fit_gaussian(np.eye(3), shrinkage=1.5)


def test_fisher_diagonal_known_answer_and_batch():
    sigma = np.array([[1.0, 2.0], [3.0, -4.0]])
    np.testing.assert_array_equal(fisher_diagonal(sigma), [5.0, 10.0])
    np.testing.assert_array_equal(fisher_diagonal(np.stack([sigma, 2 * sigma])), [[5.0, 10.0], [20.0, 40.0]])
    with pytest.raises(ValueError):
        fisher_diagonal(np.array([1.0, 2.0]))


def test_task_memory_is_the_gaussian_and_the_fisher_diagonal_at_its_mean():
    """Eq. 19/21 written out by hand: F_p = mean_k (s0_kp - 1/2 (M_k mu)_p)^2 at the samples' mean mu."""
    rng = np.random.default_rng(3)
    samples = rng.normal(size=(6, 4))
    K, d = 5, 4
    A = rng.normal(size=(K, d, d))
    terms = HJBTerms(r0=rng.normal(size=K), s0=rng.normal(size=(K, d)), gphi=rng.normal(size=(K, d, 2)),
                     M=A @ np.swapaxes(A, 1, 2), phi=rng.normal(size=(K, d)))
    mean, cov, fisher = task_memory(samples, terms, shrinkage=0.0)
    np.testing.assert_allclose(mean, samples.mean(axis=0))
    np.testing.assert_allclose(cov, np.cov(samples.T, ddof=0))
    by_hand = np.mean([(terms.s0[k] - 0.5 * terms.M[k] @ mean) ** 2 for k in range(K)], axis=0)
    np.testing.assert_allclose(fisher, by_hand)


def test_consolidation_terms_equal_sum_of_per_task_gradients():
    rng = np.random.default_rng(5)
    fishers, anchors = _bank(rng)
    lam = 3.7
    terms = consolidation_terms(fishers, anchors, lam)
    w = rng.normal(size=5)
    explicit = lam * sum(f * (w - wj) for f, wj in zip(fishers, anchors, strict=True))
    np.testing.assert_allclose(terms.A * w - terms.c, explicit, rtol=1e-12, atol=1e-12)


def test_consolidation_pull_is_gradient_of_ewc_penalty():
    rng = np.random.default_rng(6)
    fishers, anchors = _bank(rng)
    lam = 2.5
    terms = consolidation_terms(fishers, anchors, lam)
    w = rng.normal(size=5)
    eps = 1e-6
    fd = np.array(
        [
            (
                ewc_penalty(w + eps * e, fishers, anchors, lam)
                - ewc_penalty(w - eps * e, fishers, anchors, lam)
            )
            / (2 * eps)
            for e in np.eye(5)
        ]
    )
    np.testing.assert_allclose(terms.A * w - terms.c, fd, rtol=1e-7, atol=1e-8)


def test_ewc_penalty_known_value_and_batch():
    fishers = np.array([[1.0, 2.0], [3.0, 0.0]])
    anchors = np.array([[0.0, 1.0], [2.0, 5.0]])
    w = np.array([1.0, 1.0])
    # 1/2 * 2 * (1*1 + 2*0 + 3*1 + 0*16) = 4
    assert ewc_penalty(w, fishers, anchors, 2.0) == pytest.approx(4.0)
    batch = ewc_penalty(np.stack([w, anchors[0]]), fishers, anchors, 2.0)
    np.testing.assert_allclose(batch, [4.0, ewc_penalty(anchors[0], fishers, anchors, 2.0)])


def test_empty_selection_gives_zero_terms():
    terms = consolidation_terms(np.zeros((0, 4)), np.zeros((0, 4)), 10.0)
    np.testing.assert_array_equal(terms.A, np.zeros(4))
    np.testing.assert_array_equal(terms.c, np.zeros(4))
    zero = no_consolidation(4)
    np.testing.assert_array_equal(zero.A, terms.A)
    np.testing.assert_array_equal(zero.c, terms.c)


def test_terms_validate_and_are_read_only():
    with pytest.raises(ValueError):
        consolidation_terms(np.ones((2, 3)), np.ones((2, 4)), 1.0)
    with pytest.raises(ValueError, match="non-negative"):
        consolidation_terms(-np.ones((1, 3)), np.ones((1, 3)), 1.0)
    with pytest.raises(ValueError, match="lam"):
        consolidation_terms(np.ones((1, 3)), np.ones((1, 3)), -1.0)
    terms = ConsolidationTerms(A=np.ones(3), c=np.zeros(3))
    with pytest.raises(ValueError):
        terms.A[0] = 5.0


def test_semi_implicit_step_converges_to_fisher_weighted_mean_for_stiff_lambda():
    rng = np.random.default_rng(7)
    fishers, anchors = _bank(rng)
    terms = consolidation_terms(fishers, anchors, lam=1e4)
    target = np.sum(fishers * anchors, axis=0) / fishers.sum(axis=0)
    bound = max(np.abs(anchors).max(), 10.0)
    w_semi = w_expl = np.full(5, 10.0)
    for _ in range(50):
        w_semi = consolidated_step(w_semi, np.zeros(5), terms, alpha=1.0, dt=1.0)
        w_expl = consolidated_step(w_expl, np.zeros(5), terms, alpha=1.0, dt=1.0, semi_implicit=False)
        # Each semi-implicit step is a convex combination of W and the target, so it stays bounded.
        assert np.abs(w_semi).max() <= bound + 1e-12
    np.testing.assert_allclose(w_semi, target, rtol=1e-10, atol=1e-12)
    assert not np.all(np.isfinite(w_expl)) or np.abs(w_expl).max() > 1e50


def test_semi_implicit_agrees_with_explicit_to_second_order():
    rng = np.random.default_rng(8)
    fishers, anchors = _bank(rng)
    terms = consolidation_terms(fishers, anchors, lam=1.0)
    w, grad = rng.normal(size=5), rng.normal(size=5)
    gaps = []
    for dt in (1e-2, 5e-3, 2.5e-3):
        semi = consolidated_step(w, grad, terms, alpha=0.7, dt=dt)
        expl = consolidated_step(w, grad, terms, alpha=0.7, dt=dt, semi_implicit=False)
        gaps.append(np.abs(semi - expl).max())
        h = 0.7 * dt
        # Exactly semi - expl = h^2 A (grad + A W - c) / (1 + h A), so |semi - expl| <= h^2 A |residual|.
        assert np.all(np.abs(semi - expl) <= h**2 * terms.A * np.abs(grad + terms.A * w - terms.c) + 1e-15)
    ratios = np.array(gaps[:-1]) / np.array(gaps[1:])
    np.testing.assert_allclose(ratios, 4.0, rtol=0.05)


def test_step_batch_axis_matches_rows():
    rng = np.random.default_rng(9)
    fishers, anchors = _bank(rng)
    terms = consolidation_terms(fishers, anchors, lam=5.0)
    w, grad = rng.normal(size=(4, 5)), rng.normal(size=(4, 5))
    for semi in (True, False):
        batch = consolidated_step(w, grad, terms, alpha=0.3, dt=0.1, semi_implicit=semi)
        rows = [
            consolidated_step(w[b], grad[b], terms, alpha=0.3, dt=0.1, semi_implicit=semi) for b in range(4)
        ]
        np.testing.assert_allclose(batch, np.stack(rows), rtol=1e-14)
    shared = consolidated_step(w, grad[0], terms, alpha=0.3, dt=0.1)
    np.testing.assert_allclose(
        shared[2], consolidated_step(w[2], grad[0], terms, alpha=0.3, dt=0.1), rtol=1e-14
    )


def test_no_consolidation_step_is_plain_gradient_step():
    w, grad = np.array([1.0, -2.0]), np.array([0.5, 0.25])
    for semi in (True, False):
        np.testing.assert_allclose(
            consolidated_step(w, grad, no_consolidation(2), alpha=2.0, dt=0.1, semi_implicit=semi),
            w - 0.2 * grad,
        )


def test_step_rejects_mismatched_dimension_and_bad_step():
    terms = no_consolidation(3)
    with pytest.raises(ValueError, match="shape"):
        consolidated_step(np.zeros(4), np.zeros(4), terms, alpha=1.0, dt=0.1)
    with pytest.raises(ValueError, match="broadcast"):
        consolidated_step(np.zeros(3), np.zeros((2, 3)), terms, alpha=1.0, dt=0.1)
    with pytest.raises(ValueError, match="dt"):
        consolidated_step(np.zeros(3), np.zeros(3), terms, alpha=1.0, dt=0.0)


def test_the_normalised_fisher_diagonal_bounds_each_state_s_share():
    """bank.fisher=normalised: each state's sigma over (1 + |sigma|^2)^(1/2): a handful of states with huge
    gradients (inside the barrier's band) give F ~ their sigma^2 / K raw, at most their count / K normalised."""
    rng = np.random.default_rng(3)
    sigma = rng.normal(size=(256, 4)) * 0.01
    sigma[:5, 3] = 400.0                       # five states in the band: the barrier weight's gradient is huge
    raw, norm = fisher_diagonal(sigma), fisher_diagonal(sigma, normalised=True)
    assert raw[3] > 3000 and raw[3] / raw[:3].max() > 1e7   # the pin of the audit (task08: F_h = 857)
    assert norm.sum() <= 1.0 and 0.99 * 5 / 256 < norm[3] < 5 / 256 + 1e-3   # (+ the small states' share)
    # small gradients are barely touched: the normalisation is the identity to first order
    np.testing.assert_allclose(fisher_diagonal(sigma[5:], normalised=True), fisher_diagonal(sigma[5:]), rtol=1e-3)
    # known answer for one state: sigma / sqrt(1 + |sigma|^2)
    s = np.array([[3.0, 4.0]])
    np.testing.assert_allclose(fisher_diagonal(s, normalised=True), [9 / 26, 16 / 26])
