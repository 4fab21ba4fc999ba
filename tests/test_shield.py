"""The CBF-QP safety filter: exact small QP against known answers, KKT conditions and a brute-force search."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from alsl_cli.model.obstacles import Box, Disk
from alsl_cli.model.plants import DoubleIntegrator, PlanarUAV, integrate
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


UAV = PlanarUAV()


def test_cbf_constraint_rows_are_the_barrier_derivative():
    # planar UAV (g = I, no wind) heading straight at a static disk: the filter must slow the approach so that
    # b' >= -gamma b, i.e. grad b . u >= -gamma b
    p, z = np.array([0.0, 0.0]), np.array([3.0, 0.0])
    A, c = cbf_constraints(UAV, p, z[None], np.zeros((1, 2)), np.zeros((1, 2)), [Disk(0.5)], 0.5, 8.0, 2.0)
    b = 9.0 - 1.0
    assert np.allclose(A, [[-6.0, 0.0]]) and np.allclose(c, [-2.0 * b])
    u, ok = qp_filter(np.array([10.0, 0.0]), A, c)
    assert ok and np.isclose(A[0] @ u, c[0])          # the constraint binds
    assert np.isclose(u[0], 2.0 * b / 6.0)            # speed toward the disk capped at gamma b / |grad b|
    # a moving obstacle shifts the bound by grad b . z'
    _, c2 = cbf_constraints(UAV, p, z[None], np.array([[-1.0, 0.0]]), np.zeros((1, 2)), [Box(1.0, 1.0)], 0.5, 8.0,
                            2.0)
    _, c3 = cbf_constraints(UAV, p, z[None], np.zeros((1, 2)), np.zeros((1, 2)), [Box(1.0, 1.0)], 0.5, 8.0, 2.0)
    assert c2[0] > c3[0]   # an approaching obstacle tightens the constraint


def test_second_order_rows_are_the_hocbf_of_the_spec():
    # THEORY.md §11, a disk: 2 (p - z)^T u >= -2 |v - z'|^2 + 2 (p - z)^T (c |v| v + z'') - (a1 + a2) b' - a1 a2 b
    plant = DoubleIntegrator(drag=0.3)
    x = np.array([0.0, 0.5, 1.5, -0.2])
    z, zd, zdd = np.array([3.0, 0.0]), np.array([-0.4, 0.1]), np.array([0.05, -0.2])
    A, c = cbf_constraints(plant, x, z[None], zd[None], zdd[None], [Disk(0.5)], 0.5, 8.0, 2.0)
    r, w, v = x[:2] - z, x[2:] - zd, x[2:]
    b, b_dot = r @ r - 1.0, 2.0 * r @ w
    want = -2.0 * w @ w + 2.0 * r @ (0.3 * np.linalg.norm(v) * v + zdd) - 4.0 * b_dot - 4.0 * b
    np.testing.assert_allclose(A, [2.0 * r], rtol=1e-12)
    np.testing.assert_allclose(c, [want], rtol=1e-12)


@pytest.mark.parametrize("shape", [Disk(0.6), Box(1.5, 2.5)], ids=repr)
def test_the_hocbf_keeps_a_double_integrator_out_of_an_obstacle_its_pd_law_would_hit(shape):
    """Forward invariance: PD toward a target behind the obstacle hits it; filtered, b stays >= 0 throughout."""
    plant, dt, ra = DoubleIntegrator(drag=0.3), 0.002, 0.5
    z, goal = np.array([3.0, 0.05]), np.array([6.0, 0.0])
    runs = {}
    for shielded in (False, True):
        x, low = np.array([0.0, 0.0, 1.0, 0.0]), np.inf
        for _ in range(int(8.0 / dt)):
            u = plant.nominal(x, np.r_[goal, 0.0, 0.0], np.zeros(2), 1.0)
            if shielded:
                A, c = cbf_constraints(plant, x, z[None], np.zeros((1, 2)), np.zeros((1, 2)), [shape], ra, 8.0, 2.0)
                u, ok = qp_filter(u, A, c)
                assert ok
            x = integrate(plant, x, u, dt)
            low = min(low, float(shape.safe_set(x[:2] - z, ra)[0]))
        runs[shielded] = (low, x)
    assert runs[False][0] < 0                           # the PD law alone goes through the obstacle
    assert runs[True][0] >= -1e-6                       # filtered: never inside the safe set's boundary
    if isinstance(shape, Disk):   # round it (against the box's flat face the QP can deadlock: it only stops)
        assert runs[True][1][0] > z[0] + 1.5


def test_the_filter_keeps_the_vehicle_out_when_its_rows_are_on_a_control_point():
    """The unicycle's rows keep q = p + l [cos, sin] out; the filter's radius grows by l, so p stays out by the margin."""
    from alsl_cli.model.plants import Unicycle
    from alsl_cli.model.shield import shield_radius

    assert shield_radius(UAV, 0.5, 0.1) == 0.6 and shield_radius(DoubleIntegrator(), 0.5, 0.1) == 0.6
    plant = Unicycle(lookahead=0.3)
    assert shield_radius(plant, 0.5, 0.1) == pytest.approx(0.9)
    # drive the unicycle straight at a disk through the filter: the vehicle's own clearance stays >= the margin
    z, ra, x, dt = np.array([3.0, 0.02]), 0.5, np.array([0.0, 0.0, 0.0]), 0.002
    low = np.inf
    for _ in range(int(6.0 / dt)):
        A, c = cbf_constraints(plant, x, z[None], np.zeros((1, 2)), np.zeros((1, 2)), [Disk(0.5)],
                               shield_radius(plant, ra, 0.1), 8.0, 2.0)
        u, _ = qp_filter(np.array([1.5, 0.0]), A, c)
        x = integrate(plant, x, u, dt)
        low = min(low, float(np.linalg.norm(x[:2] - z)) - 0.5 - ra)
    assert low >= 0.1 - 1e-3
