"""Tests of alsl_cli.model.selection: value-distribution JS, fairness and task selection (Eq. 17-20)."""

import itertools

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.integrate import quad

from alsl_cli.model import divergence
from alsl_cli.model.selection import (
    SelectionWeights,
    fairness,
    fairness_normaliser,
    js_gaussian_1d,
    js_gaussian_table,
    select_tasks,
    update_counts,
    value_gap,
    value_js,
)

pytestmark = pytest.mark.kernel_free   # never runs the numba kernel: need not wait for it

LN2 = np.log(2.0)


def _logpdf(y, m, s):
    return -0.5 * ((y - m) / s) ** 2 - np.log(s) - 0.5 * np.log(2.0 * np.pi)


def _js_quad(m1, s1, m2, s2):
    """JS from 1/2 KL(p||M) + 1/2 KL(q||M) integrated adaptively, piecewise around both Gaussians."""

    def integrand(y):
        lp, lq = _logpdf(y, m1, s1), _logpdf(y, m2, s2)
        lm = np.logaddexp(lp, lq) - LN2
        return 0.5 * np.exp(lp) * (lp - lm) + 0.5 * np.exp(lq) * (lq - lm)

    cuts = sorted(
        {m + k * s for m, s in ((m1, s1), (m2, s2)) for k in (-40, -10, -5, -3, -1, 0, 1, 3, 5, 10, 40)}
    )
    return sum(
        quad(integrand, a, b, epsabs=1e-14, epsrel=1e-12, limit=200)[0] for a, b in itertools.pairwise(cuts)
    )


# Unit first Gaussian against means 0..30 away and widths 1e-2..1e2 (ratios up to 1e4 either way).
GRID = [(0.0, 1.0, m2, s2) for m2 in (0.0, 0.5, 2.0, 5.0, 8.0, 30.0) for s2 in (0.01, 0.3, 1.0, 3.0, 100.0)]
GRID += [(-1.5, 0.05, 1.0, 20.0), (2.0, 4.0, 2.1, 0.001)]
REFERENCE = {case: _js_quad(*case) for case in GRID}


@pytest.mark.parametrize(("nodes", "tol"), [(32, 1e-5), (48, 1e-6), (64, 2e-7)])
def test_js_matches_adaptive_quadrature(nodes, tol):
    # 48 nodes is the smallest count meeting 1e-6 on this grid (the worst case is equal widths,
    # means 5 apart); the default 32 stays within 6e-6.
    computed = np.array([js_gaussian_1d(*case, nodes=nodes) for case in GRID])
    reference = np.array([REFERENCE[case] for case in GRID])
    np.testing.assert_allclose(computed, reference, rtol=0.0, atol=tol)


def test_js_broadcasts_like_its_arguments():
    m2 = np.array([[0.0], [2.0], [5.0]])
    s2 = np.array([0.3, 1.0, 3.0])
    out = js_gaussian_1d(0.0, 1.0, m2, s2, nodes=64)
    assert out.shape == (3, 3)
    for a, b in itertools.product(range(3), range(3)):
        assert out[a, b] == pytest.approx(REFERENCE[(0.0, 1.0, float(m2[a, 0]), float(s2[b]))], abs=2e-7)


def test_js_of_identical_gaussians_is_zero():
    np.testing.assert_allclose(
        js_gaussian_1d([0.0, 3.0, -7.0], [1.0, 1e-6, 50.0], [0.0, 3.0, -7.0], [1.0, 1e-6, 50.0]),
        0.0,
        atol=1e-14,
    )


def test_js_is_symmetric():
    rng = np.random.default_rng(0)
    m1, m2 = rng.normal(scale=5.0, size=(2, 200))
    s1, s2 = np.exp(rng.uniform(-5, 5, size=(2, 200)))
    np.testing.assert_allclose(
        js_gaussian_1d(m1, s1, m2, s2), js_gaussian_1d(m2, s2, m1, s1), rtol=0, atol=1e-14
    )


def test_js_approaches_ln2_for_far_apart_narrow_gaussians():
    far = js_gaussian_1d(0.0, [1.0, 0.1, 1e-3, 1e-12], 100.0, [1.0, 0.1, 1e-3, 1e-12])
    assert np.all(far <= LN2)
    np.testing.assert_allclose(far, LN2, rtol=0, atol=1e-14)
    increasing = js_gaussian_1d(0.0, 1.0, [0.5, 1.0, 2.0, 4.0, 8.0], 1.0)
    assert np.all(np.diff(increasing) > 0) and increasing[-1] < LN2


@pytest.mark.parametrize("bad", [0.0, -1.0, np.inf])
def test_js_rejects_non_positive_width(bad):
    with pytest.raises(ValueError, match="standard deviations"):
        js_gaussian_1d(0.0, 1.0, 0.0, bad)


_means = st.floats(-100.0, 100.0, allow_nan=False)
_widths = st.floats(1e-4, 1e4, allow_nan=False)


@settings(max_examples=300, deadline=None)
@given(_means, _widths, _means, _widths)
def test_js_property_symmetric_and_bounded(m1, s1, m2, s2):
    forward = float(js_gaussian_1d(m1, s1, m2, s2))
    assert 0.0 <= forward <= LN2
    assert forward == pytest.approx(float(js_gaussian_1d(m2, s2, m1, s1)), abs=1e-13)


def _small_tasks():
    rng = np.random.default_rng(1)
    k, d, j = 3, 2, 2
    phi_i = rng.normal(size=(k, d))
    phi_j = rng.normal(size=(j, k, d))
    mu_i, mu_j = rng.normal(size=d), rng.normal(size=(j, d))
    roots = rng.normal(size=(j + 1, d, d))
    covs = roots @ np.swapaxes(roots, -1, -2)
    return mu_i, covs[0], mu_j, covs[1:], phi_i, phi_j


@pytest.mark.parametrize(("js", "pair_js"), [("quadrature", js_gaussian_1d), ("table", js_gaussian_table)])
@pytest.mark.parametrize("cov_floor", [0.0, 0.5])
def test_value_js_equals_state_by_state_js(cov_floor, js, pair_js):
    mu_i, cov_i, mu_j, cov_j, phi_i, phi_j = _small_tasks()
    expected = []
    for j in range(2):
        per_state = []
        for k in range(3):
            a, b = phi_i[k], phi_j[j, k]
            var_a = a @ (cov_i + cov_floor * np.eye(2)) @ a
            var_b = b @ (cov_j[j] + cov_floor * np.eye(2)) @ b
            per_state.append(pair_js(mu_i @ a, np.sqrt(var_a), mu_j[j] @ b, np.sqrt(var_b)))
        expected.append(np.mean(per_state))
    got = value_js(mu_i, cov_i, mu_j, cov_j, phi_i, phi_j, cov_floor=cov_floor, js=js)
    assert got.shape == (2,)
    np.testing.assert_allclose(got, expected, rtol=1e-12, atol=1e-15)


def test_cov_floor_raises_variances_and_lowers_js():
    phi = np.array([[1.0, 0.0], [0.0, 2.0]])
    mu_i, mu_j = np.zeros(2), np.array([[1.0, 1.0]])
    zero_i, zero_j = np.zeros((2, 2)), np.zeros((1, 2, 2))
    # Deterministic weights with different means: JS pins at ln 2 without a floor.
    assert value_js(mu_i, zero_i, mu_j, zero_j, phi, phi)[0] == pytest.approx(LN2, abs=1e-12)
    floored = [value_js(mu_i, zero_i, mu_j, zero_j, phi, phi, cov_floor=f)[0] for f in (0.01, 0.1, 1.0)]
    assert np.all(np.diff(floored) < 0) and floored[0] < LN2
    # Variance at state k is cov_floor * |phi_k|^2: 1 and 4 for cov_floor = 1.
    expected = np.mean([js_gaussian_1d(0.0, 1.0, 1.0, 1.0), js_gaussian_1d(0.0, 2.0, 2.0, 2.0)])
    assert value_js(mu_i, zero_i, mu_j, zero_j, phi, phi, cov_floor=1.0, js="quadrature")[0] == pytest.approx(
        expected, abs=1e-15
    )
    assert floored[-1] == pytest.approx(expected, abs=1e-7)


def test_shared_candidate_features_broadcast():
    mu_i, cov_i, mu_j, cov_j, phi_i, _ = _small_tasks()
    shared = value_js(mu_i, cov_i, mu_j, cov_j, phi_i, phi_i)
    explicit = value_js(mu_i, cov_i, mu_j, cov_j, phi_i, np.stack([phi_i, phi_i]))
    np.testing.assert_array_equal(shared, explicit)
    np.testing.assert_array_equal(
        value_gap(mu_i, mu_j, phi_i, phi_i), value_gap(mu_i, mu_j, phi_i, np.stack([phi_i, phi_i]))
    )


def test_value_gap_known_answer():
    phi_i = np.array([[1.0, 0.0], [0.0, 1.0]])
    phi_j = np.array([[[1.0, 0.0], [0.0, 1.0]], [[2.0, 0.0], [0.0, 0.0]]])
    mu_i, mu_j = np.array([1.0, 2.0]), np.array([[1.0, -1.0], [1.0, 1.0]])
    # Values of i: (1, 2). Candidate 0: (1, -1) -> gaps (0, 3). Candidate 1: (2, 0) -> gaps (1, 2).
    np.testing.assert_allclose(value_gap(mu_i, mu_j, phi_i, phi_j), [1.5, 1.5])


def test_value_js_rejects_inconsistent_shapes():
    mu_i, cov_i, mu_j, cov_j, phi_i, phi_j = _small_tasks()
    with pytest.raises(ValueError, match="phi_j"):
        value_js(mu_i, cov_i, mu_j, cov_j, phi_i, phi_j[:, :2])
    with pytest.raises(ValueError, match="cov_j"):
        value_js(mu_i, cov_i, mu_j, cov_j[:1], phi_i, phi_j)
    with pytest.raises(ValueError, match="cov_floor"):
        value_js(mu_i, cov_i, mu_j, cov_j, phi_i, phi_j, cov_floor=-1.0)


def _simulated_normaliser(i, m_sel):
    return sum(min(k - 1, m_sel) for k in range(1, i))


@pytest.mark.parametrize("m_sel", [1, 2, 3, 4, 5])
def test_fairness_normaliser_counts_all_previous_selections(m_sel):
    for i in range(1, 41):
        assert fairness_normaliser(i, m_sel) == _simulated_normaliser(i, m_sel)


def test_fairness_normaliser_for_two_selections_is_2i_minus_5():
    assert all(fairness_normaliser(i, 2) == 2 * i - 5 for i in range(3, 60))


def test_literal_second_line_of_eq20_is_a_slip():
    def eq20_second_line_m2(i):
        # The paper's simplified second line of Eq. 20, evaluated at m_sel = 2.
        return 2 * i - 10

    for i in range(4, 40):
        assert eq20_second_line_m2(i) != _simulated_normaliser(i, 2)
        assert fairness_normaliser(i, 2) == _simulated_normaliser(i, 2)


def test_eq19_as_printed_is_i_times_i_minus_1_over_2():
    """selection.fairness=eq19: Eq. 19's i(i-1)/2 as printed (one more task than selections were made by)."""
    assert [fairness_normaliser(i, 3, literal=True) for i in range(1, 5)] == [0, 1, 3, 6]
    assert [fairness_normaliser(i, 3) for i in range(1, 5)] == [0, 0, 1, 3]
    assert fairness_normaliser(9, 3, literal=True) == fairness_normaliser(9, 3)   # beyond m_sel + 1: Eq. 20


def test_fairness_normaliser_rejects_bad_arguments():
    with pytest.raises(ValueError):
        fairness_normaliser(0, 2)
    with pytest.raises(ValueError):
        fairness_normaliser(3, -1)


def test_fairness_values_and_degenerate_cases():
    np.testing.assert_allclose(fairness(np.array([0, 1, 3]), 4), [0.0, 1 / 16, 9 / 16])
    np.testing.assert_array_equal(fairness(np.array([0, 1, 3]), 0), np.zeros(3))
    np.testing.assert_array_equal(fairness(np.zeros(3), 5), np.zeros(3))
    with pytest.raises(ValueError):
        fairness(np.array([-1, 2]), 3)


def _bank(n=4, d=3, k=6, seed=2):
    rng = np.random.default_rng(seed)
    phi = rng.normal(size=(k, d))
    mu_j = rng.normal(size=(n, d))
    roots = 0.3 * rng.normal(size=(n, d, d))
    return phi, mu_j, roots @ np.swapaxes(roots, -1, -2)


def test_identical_candidate_is_selected_first():
    phi, mu_j, cov_j = _bank()
    result = select_tasks(mu_j[2], cov_j[2], mu_j, cov_j, phi, phi, np.zeros(4), task_index=5, m_sel=2)
    assert result.selected[0] == 2
    assert result.value_gap[2] == pytest.approx(0.0, abs=1e-14)
    assert result.js[2] == pytest.approx(0.0, abs=1e-14)
    assert np.all(result.cost[np.arange(4) != 2] > result.cost[2])
    assert result.selected.shape == (2,) and result.selected.dtype.kind == "i"


def test_cost_combines_the_three_terms():
    phi, mu_j, cov_j = _bank()
    weights = SelectionWeights(w_ac=0.2, w_d=1.5, w_c=4.0)
    counts = np.array([2, 0, 1, 2])
    result = select_tasks(mu_j[0] + 0.1, cov_j[0], mu_j, cov_j, phi, phi, counts, 5, 2, weights=weights)
    np.testing.assert_allclose(result.fairness, (counts / fairness_normaliser(5, 2)) ** 2)
    np.testing.assert_allclose(result.cost, 0.2 * result.value_gap + 1.5 * result.js + 4.0 * result.fairness)


def test_large_fairness_weight_steers_away_from_frequent_candidate():
    phi = np.eye(2)
    cov = np.tile(0.1 * np.eye(2), (2, 1, 1))
    mu_i = np.zeros(2)
    mu_j = np.array([[0.1, 0.0], [0.3, 0.0]])  # candidate 0 is the closer one
    counts = np.array([5, 0])  # ... but it took all N_7 = 5 earlier selections
    mild = select_tasks(
        mu_i, cov[0], mu_j, cov, phi, phi, counts, task_index=7, m_sel=1, weights=SelectionWeights(w_c=0.0)
    )
    strong = select_tasks(
        mu_i, cov[0], mu_j, cov, phi, phi, counts, task_index=7, m_sel=1, weights=SelectionWeights(w_c=5.0)
    )
    assert mild.selected.tolist() == [0]
    assert strong.selected.tolist() == [1]


def test_ties_are_broken_by_lower_index():
    phi, mu_j, cov_j = _bank()
    dup_mu = np.stack([mu_j[1], mu_j[0], mu_j[1], mu_j[0]])
    dup_cov = np.stack([cov_j[1], cov_j[0], cov_j[1], cov_j[0]])
    result = select_tasks(mu_j[0], cov_j[0], dup_mu, dup_cov, phi, phi, np.zeros(4), 5, 4)
    assert result.cost[1] == result.cost[3] and result.cost[0] == result.cost[2]
    assert result.selected.tolist() == [1, 3, 0, 2]


def test_m_sel_is_clipped_and_empty_bank_selects_nothing():
    phi, mu_j, cov_j = _bank(n=2)
    result = select_tasks(mu_j[0], cov_j[0], mu_j, cov_j, phi, phi, np.zeros(2), 3, m_sel=5)
    assert sorted(result.selected.tolist()) == [0, 1]
    empty = select_tasks(
        mu_j[0], cov_j[0], np.zeros((0, 3)), np.zeros((0, 3, 3)), phi, phi, np.zeros(0), 1, m_sel=2
    )
    assert empty.selected.shape == (0,) and empty.cost.shape == (0,)


def test_select_tasks_rejects_mismatched_counts():
    phi, mu_j, cov_j = _bank()
    with pytest.raises(ValueError, match="counts"):
        select_tasks(mu_j[0], cov_j[0], mu_j, cov_j, phi, phi, np.zeros(3), 5, 2)


def test_update_counts_returns_new_array():
    counts = np.array([0, 2, 1])
    new = update_counts(counts, np.array([2, 0]))
    np.testing.assert_array_equal(new, [1, 2, 2])
    np.testing.assert_array_equal(counts, [0, 2, 1])
    with pytest.raises(ValueError):
        update_counts(counts, np.array([3]))


def test_selection_weights_reject_negative():
    with pytest.raises(ValueError, match="w_c"):
        SelectionWeights(w_c=-0.1)


# ---- the JS table (js_gaussian_table) and the table path of value_js / select_tasks ----------------


def _wide_js_cases(n=20_000, seed=7):
    """Random and grid Gaussian pairs: widths 1e-6..1e6 apart, means up to 50 narrow or wide deviations apart."""
    rng = np.random.default_rng(seed)
    s1 = np.exp(rng.uniform(-8.0, 8.0, n))
    s2 = s1 * np.exp(rng.uniform(np.log(1e-6), np.log(1e6), n))
    scale = np.where(np.arange(n) % 2 == 0, np.minimum(s1, s2), np.maximum(s1, s2))
    m1 = rng.normal(scale=10.0, size=n)
    m2 = m1 + rng.choice([-1.0, 1.0], n) * rng.uniform(0.0, 50.0, n) * scale
    gap = np.concatenate([np.linspace(0.0, 50.0, 101), np.geomspace(1e-6, 50.0, 30)])
    ratio = np.geomspace(1e-6, 1e6, 97)
    g, r = (a.ravel() for a in np.meshgrid(gap, ratio, indexing="ij"))
    grid = [
        (np.zeros_like(g), np.ones_like(g), g * np.minimum(1.0, r), r),  # gap in narrow deviations
        (np.zeros_like(g), np.ones_like(g), g * np.maximum(1.0, r), r),  # gap in wide deviations
    ]
    cases = [(m1, s1, m2, s2), *grid]
    return tuple(np.concatenate(parts) for parts in zip(*cases, strict=True))


def test_js_table_matches_quadrature_over_a_wide_domain():
    m1, s1, m2, s2 = _wide_js_cases()
    err = np.abs(js_gaussian_table(m1, s1, m2, s2) - js_gaussian_1d(m1, s1, m2, s2, nodes=128))
    # The contract is 1e-6; the table reaches about 2.5e-8 (the docstring's figure).
    assert err.max() <= 1e-7


def test_js_table_matches_adaptive_quadrature():
    computed = np.array([js_gaussian_table(*case) for case in GRID])
    reference = np.array([REFERENCE[case] for case in GRID])
    np.testing.assert_allclose(computed, reference, rtol=0.0, atol=1e-7)


def test_js_table_of_identical_gaussians_is_zero():
    m = np.array([0.0, 3.0, -7.0, 1e6, -2.5])
    s = np.array([1.0, 1e-6, 50.0, 1e5, 3e-3])
    np.testing.assert_allclose(js_gaussian_table(m, s, m, s), 0.0, rtol=0.0, atol=1e-12)


def test_js_table_approaches_ln2_for_far_apart_or_very_unequal_gaussians():
    widths = [1.0, 0.1, 1e-3, 1e-12]
    far = js_gaussian_table(0.0, widths, 100.0, widths)
    assert np.all(far <= LN2)
    np.testing.assert_allclose(far, LN2, rtol=0.0, atol=1e-12)
    np.testing.assert_allclose(
        js_gaussian_table([np.inf, -1e308, 1e308], 1.0, 0.0, 1.0), LN2, rtol=0, atol=1e-12
    )
    # Width ratio 1e12 at equal means: ln 2 - JS is about L e^-L = 3e-11.
    assert js_gaussian_table(0.0, 1.0, 0.0, 1e12) == pytest.approx(LN2, abs=1e-9)
    increasing = js_gaussian_table(0.0, 1.0, [0.5, 1.0, 2.0, 4.0, 8.0], 1.0)
    assert np.all(np.diff(increasing) > 0) and increasing[-1] < LN2


def test_js_table_is_exactly_symmetric_and_bounded():
    m1, s1, m2, s2 = _wide_js_cases(n=5_000, seed=8)
    forward = js_gaussian_table(m1, s1, m2, s2)
    np.testing.assert_array_equal(forward, js_gaussian_table(m2, s2, m1, s1))
    assert np.all((forward >= 0.0) & (forward <= LN2))


@settings(max_examples=200, deadline=None)
@given(_means, _widths, _means, _widths)
def test_js_table_property_close_to_quadrature(m1, s1, m2, s2):
    table = float(js_gaussian_table(m1, s1, m2, s2))
    assert 0.0 <= table <= LN2
    assert table == float(js_gaussian_table(m2, s2, m1, s1))
    assert table == pytest.approx(float(js_gaussian_1d(m1, s1, m2, s2, nodes=128)), abs=1e-7)


def test_js_table_broadcasts_like_quadrature():
    m2 = np.array([[0.0], [2.0], [5.0]])
    s2 = np.array([0.3, 1.0, 3.0])
    out = js_gaussian_table(0.0, 1.0, m2, s2)
    assert out.shape == (3, 3)
    np.testing.assert_allclose(out, js_gaussian_1d(0.0, 1.0, m2, s2, nodes=128), rtol=0, atol=1e-7)
    assert js_gaussian_table(0.0, 1.0, 1.0, 2.0).shape == ()


@pytest.mark.parametrize("bad", [0.0, -1.0, np.inf, np.nan])
def test_js_table_rejects_non_positive_width(bad):
    with pytest.raises(ValueError, match="standard deviations"):
        js_gaussian_table(0.0, 1.0, 0.0, bad)
    with pytest.raises(ValueError, match="standard deviations"):
        js_gaussian_table(0.0, bad, 0.0, 1.0)


def test_js_table_propagates_nan_means():
    out = js_gaussian_table([np.nan, 0.0], 1.0, 0.0, 1.0)
    assert np.isnan(out[0]) and out[1] == 0.0


def test_numpy_table_lookup_equals_the_compiled_loop():
    # The numpy lookup is the fallback without numba; it must match the compiled loop exactly.
    rng = np.random.default_rng(9)
    x = np.concatenate([rng.exponential(3.0, 5000), [0.0, 1e-300, 50.0, 1e300, 1e308, np.inf, np.nan, 1.0]])
    ell = np.concatenate([rng.exponential(3.0, 5000), [0.0, 0.0, 1e-300, 40.0, 1e300, np.inf, 1.0, np.nan]])
    fallback = divergence._table_lookup_numpy(x, ell, divergence._js_table())
    compiled = np.empty_like(x)
    divergence._compiled_lookup()(x, ell, divergence._js_table(), compiled)
    np.testing.assert_allclose(fallback, compiled, rtol=0.0, atol=1e-15)
    assert np.isnan(fallback[-2:]).all() and np.all(fallback[-8:-2] >= 0.0)
    # js_from_invariants takes the compiled loop from _COMPILED_FROM pairs on, numpy's below: the same numbers
    assert x.size >= divergence._COMPILED_FROM
    np.testing.assert_array_equal(divergence.js_from_invariants(x, ell), compiled)
    small = divergence.js_from_invariants(x[:100], ell[:100])
    np.testing.assert_array_equal(small, compiled[:100])


def test_a_small_lookup_does_not_compile(monkeypatch):
    # a bank of tens of tasks reads the table with numpy: nothing to compile in the online run's warm-up
    def no_compile():
        raise AssertionError("compiled the lookup for a small input")

    monkeypatch.setattr(divergence, "_compiled_lookup", no_compile)
    n = divergence._COMPILED_FROM - 1
    out = divergence.js_from_invariants(np.linspace(0.0, 9.0, n), np.linspace(0.0, 2.0, n))
    assert out.shape == (n,) and np.all((out >= 0.0) & (out <= np.log(2.0)))


def _random_bank(n, k, d=4, seed=0, shared=False):
    rng = np.random.default_rng(seed)
    phi_i = rng.normal(size=(k, d))
    phi_j = phi_i if shared else phi_i + 0.3 * rng.normal(size=(n, k, d))
    mu_i = rng.normal(size=d)
    mu_j = mu_i + rng.normal(scale=0.7, size=(n, d))
    roots = rng.normal(scale=0.3, size=(n + 1, d, d)) * np.exp(rng.uniform(-2, 1, size=(n + 1, 1, 1)))
    covs = roots @ np.swapaxes(roots, -1, -2)
    counts = rng.integers(0, 4, size=n)
    return mu_i, covs[0], mu_j, covs[1:], phi_i, phi_j, counts


@pytest.mark.parametrize("shared", [False, True])
@pytest.mark.parametrize(("seed", "k"), [(0, 8), (1, 20), (2, 50)])
def test_select_tasks_table_and_quadrature_agree(seed, k, shared):
    bank = _random_bank(300, k, seed=seed, shared=shared)
    weights = SelectionWeights(w_ac=0.4, w_d=1.0, w_c=0.3)
    table = select_tasks(*bank, task_index=40, m_sel=300, weights=weights, cov_floor=0.01)
    fine = select_tasks(
        *bank, task_index=40, m_sel=300, weights=weights, cov_floor=0.01, js="quadrature", nodes=128
    )
    np.testing.assert_allclose(table.js, fine.js, rtol=0.0, atol=1e-7)
    np.testing.assert_array_equal(table.value_gap, fine.value_gap)
    np.testing.assert_array_equal(table.fairness, fine.fairness)
    assert table.selected.tolist() == fine.selected.tolist()  # the whole ranking
    # With the default 32 nodes (error up to 6e-6) the chosen few still coincide.
    coarse = select_tasks(*bank, task_index=40, m_sel=5, weights=weights, cov_floor=0.01, js="quadrature")
    assert coarse.selected.tolist() == table.selected[:5].tolist()


def test_value_js_table_and_quadrature_agree():
    mu_i, cov_i, mu_j, cov_j, phi_i, phi_j, _ = _random_bank(200, 12, seed=3)
    np.testing.assert_allclose(
        value_js(mu_i, cov_i, mu_j, cov_j, phi_i, phi_j),
        value_js(mu_i, cov_i, mu_j, cov_j, phi_i, phi_j, js="quadrature", nodes=128),
        rtol=0.0,
        atol=1e-7,
    )


def test_unknown_js_method_is_rejected():
    mu_i, cov_i, mu_j, cov_j, phi_i, phi_j, counts = _random_bank(3, 2)
    with pytest.raises(ValueError, match="js must be one of"):
        value_js(mu_i, cov_i, mu_j, cov_j, phi_i, phi_j, js="exact")
    with pytest.raises(ValueError, match="js must be one of"):
        select_tasks(mu_i, cov_i, mu_j, cov_j, phi_i, phi_j, counts, 4, 1, js="exact")


def test_table_path_rejects_non_finite_covariances():
    mu_i, cov_i, mu_j, cov_j, phi_i, phi_j, counts = _random_bank(3, 2)
    cov_j = cov_j.copy()
    cov_j[1, 0, 0] = np.inf
    for js in ("table", "quadrature"):
        with pytest.raises(ValueError, match="standard deviations"):
            value_js(mu_i, cov_i, mu_j, cov_j, phi_i, phi_j, js=js)


@pytest.mark.parametrize("shared", [False, True])
def test_select_tasks_over_a_bank_is_the_union_of_its_halves(shared):
    # Per-candidate terms do not depend on the rest of the bank: M = 1000 is two banks of 500.
    mu_i, cov_i, mu_j, cov_j, phi_i, phi_j, counts = _random_bank(1000, 16, seed=4, shared=shared)
    whole = select_tasks(mu_i, cov_i, mu_j, cov_j, phi_i, phi_j, counts, task_index=60, m_sel=7)
    halves = []
    for part in (slice(0, 500), slice(500, 1000)):
        pj = phi_j if shared else phi_j[part]
        halves.append(
            select_tasks(mu_i, cov_i, mu_j[part], cov_j[part], phi_i, pj, counts[part], 60, m_sel=7)
        )
    for term in ("value_gap", "js", "fairness", "cost"):
        joined = np.concatenate([getattr(h, term) for h in halves])
        np.testing.assert_allclose(getattr(whole, term), joined, rtol=1e-13, atol=1e-15)
    # The 7 best of the bank are the 7 best of the two halves' 14 finalists.
    finalists = np.concatenate([halves[0].selected, halves[1].selected + 500])
    costs = np.concatenate([h.cost for h in halves])
    best = finalists[np.lexsort((finalists, costs[finalists]))][:7]
    assert whole.selected.tolist() == best.tolist()


def test_normalised_terms_make_the_cost_invariant_to_the_value_scale():
    """Scaling every weight mean by c and covariance by c^2 scales the value gap by c and leaves JS (an f-divergence,
    invariant under a common affine map) unchanged; with normalise=True the ranked cost is then unchanged."""
    rng = np.random.default_rng(3)
    d, J, K = 4, 6, 9
    mu_i, mu_j = rng.normal(size=d), rng.normal(size=(J, d))
    A = rng.normal(size=(J + 1, d, d))
    covs = A @ np.swapaxes(A, 1, 2) * 0.1 + 1e-3 * np.eye(d)
    phi = rng.normal(size=(K, d))
    counts = np.arange(J) % 3

    def cost(c, normalise):
        return select_tasks(c * mu_i, c * c * covs[0], c * mu_j, c * c * covs[1:], phi, phi, counts, task_index=12,
                            m_sel=2, normalise=normalise, js="quadrature", nodes=64).cost

    np.testing.assert_allclose(cost(7.0, True), cost(1.0, True), rtol=1e-6)
    assert not np.allclose(cost(7.0, False), cost(1.0, False), rtol=1e-3)
    raw = select_tasks(mu_i, covs[0], mu_j, covs[1:], phi, phi, counts, task_index=12, m_sel=2, normalise=True)
    np.testing.assert_allclose(raw.value_gap, select_tasks(mu_i, covs[0], mu_j, covs[1:], phi, phi, counts,
                                                           task_index=12, m_sel=2).value_gap)
