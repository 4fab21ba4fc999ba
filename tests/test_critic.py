"""Tests of alsl_cli.model.critic: HJB residual (Eq. 14), sigma, Eq. 16 normalisation, greedy control, floors, LQR weights."""

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.linalg import solve_continuous_are

from alsl_cli.model.barrier import BarrierParams, barrier
from alsl_cli.model.basis import Context, make_basis, monomial_exponents, monomials
from alsl_cli.model.critic import (
    critic_gradient,
    e_hjb,
    eig_floor_projection,
    greedy_control,
    hjb_terms,
    lqr_weights,
    project_floors,
    quadratic_block,
    sigma,
)
from alsl_cli.model.obstacles import Box, Disk
from alsl_cli.model.plants import VL2010, Linear, PlanarUAV, feedforward

pytestmark = pytest.mark.kernel_free   # never runs the numba kernel: need not wait for it

PLANT = PlanarUAV(wind=(0.3, -0.2))
Q = np.diag([1.5, 0.7])
R = np.array([[1.5, 0.2], [0.2, 0.8]])
R_INV = np.linalg.inv(R)
BP = BarrierParams(gain=1.0)
BASES = {
    "error_barrier_disk": make_basis("error_barrier", 2, 2, 2, Disk(0.5), 0.5, BP),
    "error_barrier_box": make_basis("error_barrier", 2, 1, 2, Box(1.5, 2.5), 0.5, BP),
    "poly_relpos": make_basis("poly_relpos", 2, 1, 2),
}
small = st.floats(-2.0, 2.0, allow_nan=False)


def _ctx(vals):
    v = np.asarray(vals, float)
    x_d = v[0:2] * 3
    e = v[2:4]
    z = x_d + e + np.array([2.0, 0.0]) + v[4:6]      # obstacle 1-4 m away from the agent
    return Context(x_d + e, x_d, v[6:8], z, v[8:10])


def _terms(basis, ctx):
    u_ff = feedforward(PLANT, ctx.x_d, ctx.xd_dot)
    h = barrier(ctx.x - ctx.z, Disk(0.5), 0.5, BP)[0]
    return hjb_terms(basis, PLANT, ctx, Q, R_INV, u_ff, h)


@settings(max_examples=60, deadline=None)
@given(st.sampled_from(list(BASES)), st.lists(small, min_size=10, max_size=10), st.data())
def test_sigma_is_gradient_of_e_hjb(name, vals, data):
    basis = BASES[name]
    terms = _terms(basis, _ctx(vals))
    W = np.array(data.draw(st.lists(small, min_size=basis.d, max_size=basis.d)))
    s = sigma(W, terms)
    fd = np.zeros(basis.d)
    h = 1e-6
    for k in range(basis.d):
        d = np.zeros(basis.d)
        d[k] = h
        fd[k] = (e_hjb(W + d, terms) - e_hjb(W - d, terms)) / (2 * h)
    np.testing.assert_allclose(s, fd, rtol=1e-6, atol=1e-6 * (1 + np.abs(fd).max()))


@pytest.mark.parametrize("name", list(BASES))
def test_e_hjb_explicit_formula(name):
    basis = BASES[name]
    rng = np.random.default_rng(4)
    for _ in range(5):
        ctx = _ctx(rng.uniform(-2, 2, 10))
        W = rng.normal(size=basis.d)
        phi, jx, phi_t = basis.features(ctx)
        e = ctx.x - ctx.x_d
        u_ff = feedforward(PLANT, ctx.x_d, ctx.xd_dot)
        g = PLANT.g(ctx.x)
        F = PLANT.f(ctx.x) + g @ u_ff
        h = barrier(ctx.x - ctx.z, Disk(0.5), 0.5, BP)[0]
        grad_v = jx.T @ W                                        # dV/dx
        expected = e @ Q @ e + h + grad_v @ F + W @ phi_t - 0.25 * grad_v @ g @ R_INV @ g.T @ grad_v
        terms = _terms(basis, ctx)
        assert e_hjb(W, terms) == pytest.approx(expected, rel=1e-12, abs=1e-12)
        np.testing.assert_allclose(terms.phi, phi)
        # and the greedy control -1/2 R^-1 g^T dV/dx^T
        np.testing.assert_allclose(greedy_control(W, terms, R_INV), -0.5 * R_INV @ g.T @ grad_v, rtol=1e-12)


def test_batched_terms_match_single():
    basis = BASES["error_barrier_box"]
    rng = np.random.default_rng(5)
    rows = [_ctx(rng.uniform(-2, 2, 10)) for _ in range(4)]
    batch = Context(*(np.stack([getattr(c, a) for c in rows]) for a in ("x", "x_d", "xd_dot", "z", "z_dot")))
    W = rng.normal(size=basis.d)
    eb = e_hjb(W, _terms(basis, batch))
    sb = sigma(W, _terms(basis, batch))
    assert eb.shape == (4,) and sb.shape == (4, basis.d)
    for k, c in enumerate(rows):
        assert eb[k] == pytest.approx(e_hjb(W, _terms(basis, c)), rel=1e-12)
        np.testing.assert_allclose(sb[k], sigma(W, _terms(basis, c)), rtol=1e-12)


def _regulation_ctx(x):
    z = np.full(x.shape, 1e3)
    return Context(x, np.zeros_like(x), np.zeros_like(x), z, np.zeros_like(z))


def test_vl2010_known_optimum_zeroes_hjb_and_gives_u_star():
    basis = make_basis("error", 2, 2, 2)
    x = np.random.default_rng(6).uniform(-2, 2, (50, 2))
    terms = hjb_terms(basis, VL2010(), _regulation_ctx(x), np.eye(2), np.eye(1), np.zeros((50, 1)), 0.0)
    W_star = np.array([0.5, 0.0, 1.0])
    np.testing.assert_allclose(e_hjb(W_star, terms), 0.0, atol=1e-12)
    np.testing.assert_allclose(greedy_control(W_star, terms, np.eye(1))[:, 0], -(np.cos(2 * x[:, 0]) + 2) * x[:, 1],
                               atol=1e-12)
    assert np.abs(e_hjb(np.array([0.5, 0.1, 1.0]), terms)).max() > 1e-2


def test_riccati_weights_zero_hjb_on_linear_plant():
    A = np.array([[0.0, 1.0], [2.0, -1.0]])
    B = np.array([[0.0], [1.0]])
    Qd, Rd = np.diag([2.0, 1.0]), np.array([[0.5]])
    P = solve_continuous_are(A, B, Qd, Rd)
    basis = make_basis("error", 2, 2, 2)
    x = np.random.default_rng(7).normal(size=(30, 2))
    terms = hjb_terms(basis, Linear(A, B), _regulation_ctx(x), Qd, np.linalg.inv(Rd), np.zeros((30, 1)), 0.0)
    W = lqr_weights(P, basis.exponents)
    np.testing.assert_allclose(e_hjb(W, terms), 0.0, atol=1e-10)
    # the greedy control is the LQR gain -R^-1 B^T P x
    np.testing.assert_allclose(greedy_control(W, terms, np.linalg.inv(Rd)), -(x @ P @ B) / 0.5, atol=1e-12)


@pytest.mark.parametrize("k", [1.0, 2.0])
def test_critic_gradient_norm_power(k):
    basis = BASES["error_barrier_disk"]
    rng = np.random.default_rng(8)
    ctx = _ctx(rng.uniform(-2, 2, 10))
    terms = _terms(basis, ctx)
    W = rng.normal(size=basis.d)
    s, e = sigma(W, terms), e_hjb(W, terms)
    g, e2 = critic_gradient(W, terms, k)
    assert e2 == e
    np.testing.assert_allclose(g, s * e / (1.0 + s @ s) ** k, rtol=1e-13)
    g1, _ = critic_gradient(W, terms, 1.0)
    g2, _ = critic_gradient(W, terms, 2.0)
    np.testing.assert_allclose(g2, g1 / (1.0 + s @ s), rtol=1e-13)


def test_project_floors():
    W = np.array([0.1, -2.0, 0.7, -0.5])
    out = project_floors(W, np.array([0, 3]), np.array([0.5, 1.0]))
    np.testing.assert_array_equal(out, [0.5, -2.0, 0.7, 1.0])
    np.testing.assert_array_equal(W, [0.1, -2.0, 0.7, -0.5])     # input untouched
    np.testing.assert_array_equal(project_floors(np.array([2.0, 3.0]), np.array([0, 1]), np.array([0.5, 1.0])),
                                  [2.0, 3.0])
    np.testing.assert_array_equal(project_floors(W, np.array([], dtype=int), np.array([])), W)
    batch = project_floors(np.array([[0.1, 0.0], [0.9, 0.0]]), np.array([0]), np.array([0.5]))
    np.testing.assert_array_equal(batch, [[0.5, 0.0], [0.9, 0.0]])


def test_eig_floor_projection_keeps_the_quadratic_weights_positive_definite():
    """critic.floor_form=eigen: W = [0.5, 1.2, 0.5] passes the diagonal floors 0.5 with P = [[0.5, 0.6],
    [0.6, 0.5]] (eigenvalues -0.1, 1.1); projected, P = [[0.8, 0.3], [0.3, 0.8]] (0.5, 1.1), the nearest such
    matrix; a P already above the floor is returned bit for bit; rows of a batch independently."""
    quad = np.array([[0, 0, 0], [1, 0, 1], [2, 1, 1]])
    W = np.array([0.5, 1.2, 0.5, 0.7])
    np.testing.assert_array_equal(project_floors(W, np.array([0, 2]), np.array([0.5, 0.5])), W)  # diagonal: passes
    out = project_floors(W, np.array([3]), np.array([1.0]), quad, 0.5)
    np.testing.assert_allclose(out, [0.8, 0.6, 0.8, 1.0], atol=1e-15)
    np.testing.assert_allclose(np.linalg.eigvalsh(quadratic_block(out, quad)), [0.5, 1.1], atol=1e-15)
    fine = np.array([2.0, 0.4, 1.0, 3.0])
    np.testing.assert_array_equal(eig_floor_projection(fine, quad, 0.5), fine)
    batch = eig_floor_projection(np.stack([W, fine]), quad, 0.5)
    np.testing.assert_array_equal(batch[1], fine)
    np.testing.assert_allclose(batch[0, :3], [0.8, 0.6, 0.8], atol=1e-15)


def test_lqr_weights_cross_term_convention():
    a, b, c = 1.7, -0.4, 2.3
    ex = monomial_exponents(2, 2, 2)
    np.testing.assert_allclose(lqr_weights(np.array([[a, b], [b, c]]), ex), [a, 2 * b, c])
    rng = np.random.default_rng(9)
    for n in (2, 3):
        M = rng.normal(size=(n, n))
        P = M @ M.T
        ex = monomial_exponents(n, 1, 3)
        W = lqr_weights(P, ex)
        assert np.all(W[ex.sum(axis=1) != 2] == 0)
        e = rng.normal(size=(20, n))
        np.testing.assert_allclose(monomials(e, ex) @ W, np.einsum("ki,ij,kj->k", e, P, e), rtol=1e-12)
    # non-polynomial (-1) rows get no weight
    table = np.vstack([monomial_exponents(2, 2, 2), [[-1, -1]]])
    np.testing.assert_allclose(lqr_weights(np.array([[a, b], [b, c]]), table), [a, 2 * b, c, 0.0])
