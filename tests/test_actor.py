"""Tests of alsl_cli.model.actor: Eq. 25-28 actor law, least-squares fit and saturation."""

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from alsl_cli.model.actor import actor_control, actor_residual, actor_step, fit_actor, saturate

pytestmark = pytest.mark.kernel_free   # never runs the numba kernel: need not wait for it


def test_actor_control_and_residual():
    Wu = np.array([[1.0, 0.0], [2.0, -1.0], [0.5, 3.0]])       # (p=3, m=2)
    phi = np.array([1.0, -1.0, 2.0])
    np.testing.assert_allclose(actor_control(Wu, phi), [1 - 2 + 1, 0 + 1 + 6])
    np.testing.assert_allclose(actor_residual(Wu, phi, np.array([0.5, 2.0])), [-0.5, 5.0])
    batch = actor_control(np.broadcast_to(Wu, (4, 3, 2)), np.tile(phi, (4, 1)))
    np.testing.assert_allclose(batch, np.tile([0.0, 7.0], (4, 1)))


def test_actor_step_contracts_residual_to_greedy_control():
    rng = np.random.default_rng(0)
    phi = rng.normal(size=4)
    u_greedy = np.array([0.8, -1.7])
    Wu = rng.normal(size=(4, 2))
    rate, dt = 10.0, 0.01
    factor = 1.0 - dt * rate * (phi @ phi) / (1.0 + phi @ phi)     # e_u shrinks by exactly this per step
    prev = np.linalg.norm(actor_residual(Wu, phi, u_greedy))
    first = True
    for _ in range(2000):
        Wu = actor_step(Wu, phi, u_greedy, rate, dt)
        cur = np.linalg.norm(actor_residual(Wu, phi, u_greedy))
        if first:
            assert cur == pytest.approx(factor * prev, rel=1e-10)
            first = False
        assert cur < prev or cur < 1e-12
        prev = cur
    np.testing.assert_allclose(actor_control(Wu, phi), u_greedy, atol=1e-10)


def test_actor_step_batched():
    rng = np.random.default_rng(1)
    Wu, phi, ug = rng.normal(size=(3, 4, 2)), rng.normal(size=(3, 4)), rng.normal(size=(3, 2))
    out = actor_step(Wu, phi, ug, 2.0, 0.1)
    for k in range(3):
        np.testing.assert_allclose(out[k], actor_step(Wu[k], phi[k], ug[k], 2.0, 0.1), rtol=1e-14)


def test_fit_actor_recovers_known_weights():
    rng = np.random.default_rng(2)
    phi = rng.normal(size=(200, 5))
    W_true = rng.normal(size=(5, 2))
    W = fit_actor(phi, phi @ W_true)
    np.testing.assert_allclose(W, W_true, rtol=0, atol=1e-7)
    np.testing.assert_allclose(actor_control(W, phi), phi @ W_true, atol=1e-7)


@settings(max_examples=80, deadline=None)
@given(st.lists(st.floats(-50, 50), min_size=2, max_size=3), st.floats(0.1, 10))
def test_saturate_keeps_direction_and_caps_norm(u, u_max):
    u = np.array(u)
    out = saturate(u, u_max)
    n, no = np.linalg.norm(u), np.linalg.norm(out)
    assert no <= u_max * (1 + 1e-12)
    if n <= u_max:
        np.testing.assert_array_equal(out, u)
    else:
        assert no == pytest.approx(u_max, rel=1e-12)
        np.testing.assert_allclose(out * n / u_max, u, rtol=1e-10, atol=1e-12)


def test_saturate_batch_and_zero():
    out = saturate(np.array([[3.0, 4.0], [0.3, 0.4], [0.0, 0.0]]), 1.0)
    np.testing.assert_allclose(out, [[0.6, 0.8], [0.3, 0.4], [0.0, 0.0]])


def test_fit_actor_takes_exactly_collinear_features_of_any_size():
    """A look-ahead barrier's actor features dh/dx = dh/dq [I, tau I] repeat dh/dq in the velocity columns; with a
    large barrier gain the normal equations are singular to working precision: the fit is the minimum-norm one."""
    rng = np.random.default_rng(3)
    dh = rng.normal(0.0, 1e6, (200, 2))                       # dh/dq of a gain-10 barrier near an obstacle
    phi = np.concatenate([rng.normal(size=(200, 3)), dh, 0.5 * dh], axis=1)
    u = rng.normal(size=(200, 2))
    W = fit_actor(phi, u)
    assert np.all(np.isfinite(W))
    np.testing.assert_allclose(phi @ W, phi @ np.linalg.lstsq(phi, u, rcond=None)[0], rtol=1e-8, atol=1e-8)
    np.testing.assert_allclose(W[3:5], 2.0 * W[5:7], atol=1e-3 * np.abs(W[3:]).max())   # minimum norm: split as the columns
