"""The CBF-QP safety filter: exact small QP against known answers, KKT conditions and a brute-force search."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from alsl_cli.model.obstacles import Box, Disk
from alsl_cli.model.shield import cbf_constraints, qp_filter

pytestmark = pytest.mark.kernel_free   # never runs the numba kernel: need not wait for it


def test_feasible_nominal_is_kept():
    A = np.array([[1.0, 0.0]])
    u, ok = qp_filter(np.array([2.0, 1.0]), A, np.array([1.0]))
    assert ok and np.array_equal(u, [2.0, 1.0])


def test_single_halfspace_is_the_euclidean_projection():
    # u_nom = 0, constraint a.u >= 1 with a = (3, 4): the projection is a / |a|^2
    a = np.array([3.0, 4.0])
    u, ok = qp_filter(np.zeros(2), a[None], np.array([1.0]))
    assert ok and np.allclose(u, a / 25.0)


def test_two_active_constraints_meet_at_the_corner():
    A = np.array([[1.0, 0.0], [0.0, 1.0]])
    u, ok = qp_filter(np.array([-1.0, -2.0]), A, np.array([0.5, 0.25]))
    assert ok and np.allclose(u, [0.5, 0.25])


def test_infeasible_constraints_are_flagged():
    A = np.array([[1.0, 0.0], [-1.0, 0.0]])
    _, ok = qp_filter(np.zeros(2), A, np.array([1.0, 1.0]))  # u1 >= 1 and u1 <= -1
    assert not ok


@settings(max_examples=60, deadline=None)
@given(st.integers(0, 10_000))
def test_random_qps_satisfy_kkt_and_beat_a_grid(seed):
    rng = np.random.default_rng(seed)
    q = rng.integers(1, 5)
    A = rng.normal(size=(q, 2))
    u_nom = rng.normal(size=2) * 3
    x0 = rng.normal(size=2)  # a point that is feasible by construction
    c = A @ x0 - rng.uniform(0, 1, q)
    u, ok = qp_filter(u_nom, A, c)
    assert ok and np.all(A @ u >= c - 1e-8)
    # no feasible grid point is closer to u_nom
    g = np.stack(np.meshgrid(np.linspace(-10, 10, 401), np.linspace(-10, 10, 401)), -1).reshape(-1, 2)
    feas = np.all(g @ A.T >= c - 1e-9, axis=1)
    assert np.sum((u - u_nom) ** 2) <= np.min(np.sum((g[feas] - u_nom) ** 2, axis=1)) + 1e-9
    # KKT: u - u_nom = A_active^T lambda with lambda >= 0
    active = np.abs(A @ u - c) < 1e-7
    if active.any():
        lam, *_ = np.linalg.lstsq(A[active].T, u - u_nom, rcond=None)
        assert np.all(lam >= -1e-7) and np.allclose(A[active].T @ lam, u - u_nom, atol=1e-7)
    else:
        assert np.allclose(u, u_nom)


def test_cbf_constraint_rows_are_the_barrier_derivative():
    # planar UAV (g = I, no wind) heading straight at a static disk: the filter must slow the approach so that
    # b' >= -gamma b, i.e. grad b . u >= -gamma b
    p, z = np.array([0.0, 0.0]), np.array([3.0, 0.0])
    A, c = cbf_constraints(p, z[None], np.zeros((1, 2)), [Disk(0.5)], 0.5, 8.0, np.zeros(2), np.eye(2), 2.0)
    b = 9.0 - 1.0
    assert np.allclose(A, [[-6.0, 0.0]]) and np.allclose(c, [-2.0 * b])
    u, ok = qp_filter(np.array([10.0, 0.0]), A, c)
    assert ok and np.isclose(A[0] @ u, c[0])          # the constraint binds
    assert np.isclose(u[0], 2.0 * b / 6.0)            # speed toward the disk capped at gamma b / |grad b|
    # a moving obstacle shifts the bound by grad b . z'
    _, c2 = cbf_constraints(p, z[None], np.array([[-1.0, 0.0]]), [Box(1.0, 1.0)], 0.5, 8.0, np.zeros(2),
                            np.eye(2), 2.0)
    _, c3 = cbf_constraints(p, z[None], np.zeros((1, 2)), [Box(1.0, 1.0)], 0.5, 8.0, np.zeros(2), np.eye(2), 2.0)
    assert c2[0] > c3[0]   # an approaching obstacle tightens the constraint
