"""Tests of alsl_cli.model.basis: monomial ordering, analytic Jacobians and time derivatives of every basis kind."""

from math import comb

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from alsl_cli.model.barrier import BarrierParams, barrier
from alsl_cli.model.basis import (
    Basis,
    Context,
    encounter_frame,
    make_basis,
    monomial_exponents,
    monomials,
    monomials_jacobian,
)
from alsl_cli.model.obstacles import Box, Disk, DriftSine
from alsl_cli.model.plants import PLANTS
from alsl_cli.model.reference import Reference

pytestmark = pytest.mark.kernel_free   # never runs the numba kernel: need not wait for it

WAYPOINTS = np.array([[0.0, 6.5, 3.0], [4.0, 8.0, 5.916], [8.0, 10.6, 7.6], [11.0, 11.5, 9.5],
                      [13.5, 9.4, 12.9], [16.0, 6.8, 15.73], [20.0, 4.6, 18.5]])
REF = Reference(WAYPOINTS)
UAV1 = DriftSine(np.array([10.0, 3.0]), np.array([-0.5, 0.03]), np.array([0.0, 3.0]), np.array([0.0, 0.3]),
                 np.zeros(2))
H = 1e-6


def test_monomial_exponents_order_and_counts():
    np.testing.assert_array_equal(monomial_exponents(2, 2, 2), [[2, 0], [1, 1], [0, 2]])
    np.testing.assert_array_equal(monomial_exponents(2, 1, 2), [[1, 0], [0, 1], [2, 0], [1, 1], [0, 2]])
    np.testing.assert_array_equal(monomial_exponents(3, 0, 1), [[0, 0, 0], [1, 0, 0], [0, 1, 0], [0, 0, 1]])
    for n in range(1, 5):
        for lo in range(0, 3):
            for hi in range(lo, 5):
                ex = monomial_exponents(n, lo, hi)
                assert len(ex) == sum(comb(n + k - 1, k) for k in range(lo, hi + 1))
                assert ex.shape[1] == n
                assert len({tuple(r) for r in ex}) == len(ex)            # no duplicates
                assert np.all(np.diff(ex.sum(axis=1)) >= 0)              # graded
                assert ex.sum(axis=1).min() == lo and ex.sum(axis=1).max() == hi


def test_monomials_values():
    z = np.array([2.0, 3.0])
    np.testing.assert_allclose(monomials(z, monomial_exponents(2, 2, 2)), [4.0, 6.0, 9.0])
    np.testing.assert_allclose(monomials(np.array([[1.0, -1.0], [0.5, 2.0]]), np.array([[1, 2], [0, 0]])),
                               [[1.0, 1.0], [2.0, 1.0]])


@settings(max_examples=80, deadline=None)
@given(st.integers(1, 4), st.integers(0, 2), st.integers(0, 2), st.data())
def test_monomials_jacobian_finite_differences(n, lo, extra, data):
    ex = monomial_exponents(n, lo, lo + extra)
    z = np.array(data.draw(st.lists(st.floats(-2, 2), min_size=n, max_size=n)))
    jac = monomials_jacobian(z, ex)
    assert jac.shape == (len(ex), n)
    fd = np.zeros_like(jac)
    for i in range(n):
        d = np.zeros(n)
        d[i] = H
        fd[:, i] = (monomials(z + d, ex) - monomials(z - d, ex)) / (2 * H)
    np.testing.assert_allclose(jac, fd, rtol=1e-6, atol=1e-7)


def _ctx(x, t):
    return Context(np.asarray(x, float), REF.position(t), REF.velocity(t), UAV1.position_at(t), UAV1.velocity_at(t))


BASES = {
    "error": make_basis("error", 2, 2, 2),
    "error_deg1_3": make_basis("error", 2, 1, 3),
    "error_barrier_disk": make_basis("error_barrier", 2, 2, 2, Disk(0.5), 0.5, BarrierParams(gain=1.0)),
    "error_barrier_box": make_basis("error_barrier", 2, 2, 2, Box(1.5, 2.5), 0.5, BarrierParams(gain=1.0)),
    "poly_relpos": make_basis("poly_relpos", 2, 1, 3),
    # in an encounter frame (a fixed rotation within a task): the chain rule through T e
    "error_barrier_encounter": make_basis("error_barrier", 2, 2, 2, Disk(0.5), 0.5, BarrierParams(gain=1.0)).with_frame(
        encounter_frame(REF.velocity(0.0), UAV1.velocity_at(0.0), 2)),
    "error_deg1_3_encounter": make_basis("error", 2, 1, 3).with_frame(encounter_frame(np.array([0.3, -1.0]),
                                                                                        np.zeros(2), 2)),
}
# times along the reference and offsets from the moving obstacle (close, in the cut-off band, far)
CASES = [(t, off) for t in (1.0, 6.5, 9.3) for off in ([1.4, 0.6], [-2.2, 1.9], [0.5, -3.0], [4.0, 3.0])]


@pytest.mark.parametrize("name", list(BASES))
def test_features_jacobian_and_time_derivative(name):
    basis = BASES[name]
    for t, off in CASES:
        x = UAV1.position_at(t) + np.asarray(off)
        phi, jx, phi_t = basis.features(_ctx(x, t))
        assert phi.shape == (basis.d,) and jx.shape == (basis.d, 2) and phi_t.shape == (basis.d,)
        fd_x = np.stack([(basis.features(_ctx(x + d, t))[0] - basis.features(_ctx(x - d, t))[0]) / (2 * H)
                         for d in np.eye(2) * H], axis=-1)
        np.testing.assert_allclose(jx, fd_x, rtol=1e-5, atol=1e-5)
        # x fixed, reference and obstacle moving
        fd_t = (basis.features(_ctx(x, t + H))[0] - basis.features(_ctx(x, t - H))[0]) / (2 * H)
        np.testing.assert_allclose(phi_t, fd_t, rtol=1e-5, atol=1e-5)
    if basis.has_barrier:  # the barrier feature is really active in some cases (the test is not vacuous)
        assert any(abs(basis.features(_ctx(UAV1.position_at(t) + off, t))[1][-1]).max() > 0.05 for t, off in CASES)


def test_features_batched_match_single():
    basis = BASES["error_barrier_box"]
    t = np.array([1.0, 6.5, 9.3])
    x = UAV1.position_at(t) + np.array([[1.4, 0.6], [-2.2, 1.9], [0.5, -3.0]])
    phi, jx, phi_t = basis.features(_ctx(x, t))
    assert phi.shape == (3, basis.d) and jx.shape == (3, basis.d, 2)
    for k in range(3):
        p1, j1, t1 = basis.features(_ctx(x[k], t[k]))
        np.testing.assert_allclose(phi[k], p1, rtol=1e-14)
        np.testing.assert_allclose(jx[k], j1, rtol=1e-14)
        np.testing.assert_allclose(phi_t[k], t1, rtol=1e-14)


def test_feature_values():
    basis = BASES["error_barrier_disk"]
    t = 2.0
    x = UAV1.position_at(t) + np.array([1.4, 0.6])
    ctx = _ctx(x, t)
    e = x - REF.position(t)
    h = barrier(x - UAV1.position_at(t), Disk(0.5), 0.5, BarrierParams(gain=1.0))[0]
    np.testing.assert_allclose(basis.features(ctx)[0], [e[0] ** 2, e[0] * e[1], e[1] ** 2, h], rtol=1e-14)
    xi = np.concatenate([e, x - UAV1.position_at(t)])
    np.testing.assert_allclose(BASES["poly_relpos"].features(ctx)[0][:4], xi, rtol=1e-14)


def test_exponent_table_and_names():
    eb = BASES["error_barrier_box"]
    assert eb.d == 4 and eb.has_barrier
    np.testing.assert_array_equal(eb.exponent_table, [[2, 0], [1, 1], [0, 2], [-1, -1]])
    assert eb.feature_names == ["e1^2", "e1*e2", "e2^2", "h"]
    er = BASES["error"]
    np.testing.assert_array_equal(er.exponent_table, er.exponents)
    assert er.feature_names == ["e1^2", "e1*e2", "e2^2"]
    pr = make_basis("poly_relpos", 2, 1, 2)
    assert pr.xi_dim == 4 and pr.d == 4 + 10
    assert pr.feature_names[:5] == ["xi1", "xi2", "xi3", "xi4", "xi1^2"]
    assert make_basis("error", 2, 0, 1).feature_names == ["1", "e1", "e2"]
    # error_barrier without an obstacle degrades to error
    assert make_basis("error_barrier", 2, 2, 2).kind == "error"
    assert Basis("error_barrier", 2, 2, 2).d == 3


def test_actor_features_barrier_part_is_dh_dx():
    basis = BASES["error_barrier_disk"]
    t = 2.0
    x = UAV1.position_at(t) + np.array([1.4, 0.6])
    phi_u = basis.actor_features(_ctx(x, t))
    e = x - REF.position(t)
    jh = basis.features(_ctx(x, t))[1][-1]
    np.testing.assert_allclose(phi_u, np.concatenate([e, jh]), rtol=1e-14)


def test_context_stack_roundtrip():
    t = np.array([1.0, 2.0])
    ctx = _ctx(REF.position(t) + 0.3, t)
    back = Context.unstack(ctx.stack(), 2)
    for a, b in zip((ctx.x, ctx.x_d, ctx.xd_dot, ctx.z, ctx.z_dot), (back.x, back.x_d, back.xd_dot, back.z, back.z_dot),
                    strict=True):
        np.testing.assert_array_equal(a, b)
    np.testing.assert_array_equal(ctx.take(1).x, ctx.x[1])


def test_encounter_frame_rotates_the_approach_direction_onto_the_first_axis():
    """T (x_d' - z') points along +e1 with the same length; T is a rotation; a quadratic value rotates with it:
    weights of e1^2 + e2^2 are frame-free, and a frame only relabels e1 e2 / e1^2 / e2^2 weights."""
    xd_dot, z_dot = np.array([1.0, 0.4]), np.array([-0.5, 1.2])
    T = encounter_frame(xd_dot, z_dot, 2)
    v = xd_dot - z_dot
    np.testing.assert_allclose(T @ v, [np.linalg.norm(v), 0.0], atol=1e-15)
    np.testing.assert_allclose(T @ T.T, np.eye(2), atol=1e-15)
    assert np.linalg.det(T) == pytest.approx(1.0)
    b, bt = make_basis("error", 2, 2, 2), make_basis("error", 2, 2, 2).with_frame(T)
    ctx = _ctx(np.array([7.1, 3.4]), 0.5)
    iso = np.array([1.0, 0.0, 1.0])       # e1^2 + e2^2 in the order e1^2, e1 e2, e2^2
    assert b.features(ctx)[0] @ iso == pytest.approx(bt.features(ctx)[0] @ iso)
    np.testing.assert_array_equal(make_basis("error", 2, 2, 2).T, np.eye(2))
    # a 4-state plant with positions (0, 1) and no velocity: only that block rotates
    T4 = encounter_frame(np.array([0.0, 2.0, 5.0, 5.0]), np.zeros(2), 4)
    np.testing.assert_allclose(T4[:2, :2], [[0.0, 1.0], [-1.0, 0.0]], atol=1e-15)
    np.testing.assert_array_equal(T4[2:, 2:], np.eye(2))


def test_encounter_frame_turns_a_second_order_plants_velocity_with_its_position():
    """The double integrator's position and velocity blocks rotate together, so its LQR start, a quadratic value
    the same in every direction (P = [[a I, b I], [b I, c I]], cross weights e1 e3 and e2 e4), has one value in
    every frame; rotating the position alone (the frame before) pairs the rotated position error with the world
    velocity error and changes it."""
    plant = PLANTS["double_integrator"]()
    xd_dot, z_dot = np.array([1.0, 0.4, 0.0, 0.0]), np.array([-0.5, 1.2])
    T = encounter_frame(xd_dot, z_dot, 4, plant.position, plant.velocity)
    np.testing.assert_allclose(T @ T.T, np.eye(4), atol=1e-15)
    np.testing.assert_array_equal(T[:2, :2], T[2:, 2:])
    np.testing.assert_array_equal(T[:2, 2:], 0.0)
    a, b, c = 1.9, 2.4, 1.7
    P = np.block([[a * np.eye(2), 0.5 * b * np.eye(2)], [0.5 * b * np.eye(2), c * np.eye(2)]])
    e = np.random.default_rng(3).normal(size=(16, 4))
    world = np.einsum("ti,ij,tj->t", e, P, e)
    np.testing.assert_allclose(np.einsum("ti,ij,tj->t", e @ T.T, P, e @ T.T), world, rtol=1e-13)
    T_pos = encounter_frame(xd_dot, z_dot, 4, plant.position)
    assert np.max(np.abs(np.einsum("ti,ij,tj->t", e @ T_pos.T, P, e @ T_pos.T) - world)) > 0.1


@pytest.mark.parametrize("name", list(BASES))
def test_values_are_the_features_phi(name):
    basis = BASES[name]
    ctx = Context(np.array([[7.0, 4.0], [10.3, 3.9]]), REF.position(np.array([1.0, 6.5])),
                  REF.velocity(np.array([1.0, 6.5])), UAV1.position_at(np.array([1.0, 6.5])),
                  UAV1.velocity_at(np.array([1.0, 6.5])))
    np.testing.assert_array_equal(basis.values(ctx), basis.features(ctx)[0])
