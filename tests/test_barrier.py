"""Tests of alsl_cli.model.barrier: safe-set functions (disk, superellipse box) and the reciprocal barrier with cut-off."""

import numpy as np
import pytest
from hypothesis import assume, given, settings
from hypothesis import strategies as st

from alsl_cli.model.barrier import BarrierParams, barrier, safe_set
from alsl_cli.model.obstacles import Box, Disk, clearance

pytestmark = pytest.mark.kernel_free   # never runs the numba kernel: need not wait for it

BOXES = [(1.5, 2.5), (2.0, 1.5), (1.2, 1.2), (0.3, 3.0)]
RADII = [0.5, 0.2]
H = 1e-6
PARAMS = BarrierParams(gain=1.3, eps=0.05, sense_on=1.5, sense_off=3.0, box_p=8.0)
coord = st.floats(-6.0, 6.0, allow_nan=False)


def _fd(fun, r):
    out = np.zeros(2)
    for i in range(2):
        d = np.zeros(2)
        d[i] = H
        out[i] = (fun(r + d) - fun(r - d)) / (2 * H)
    return out


def test_disk_formula():
    b, grad, scale = safe_set(np.array([3.0, 4.0]), Disk(0.5), 0.5)
    assert b == pytest.approx(25.0 - 1.0)
    np.testing.assert_allclose(grad, [6.0, 8.0])
    assert scale == pytest.approx(1.0)
    b = safe_set(np.array([[0.6, 0.8], [0.0, 0.0]]), Disk(0.7), 0.3)[0]
    np.testing.assert_allclose(b, [0.0, -1.0], atol=1e-15)


@settings(max_examples=100, deadline=None)
@given(coord, coord, st.sampled_from([Disk(0.5), Disk(1.0)] + [Box(w, h) for w, h in BOXES]),
       st.sampled_from(RADII), st.sampled_from([2.0, 4.0, 8.0]))
def test_safe_set_gradient_finite_differences(rx, ry, shape, ra, p):
    r = np.array([rx, ry])
    b, grad, _ = safe_set(r, shape, ra, p)
    # outside the safe set's zero level (which contains the collision region, so this is outside it too)
    assume(b > 0.01)
    assert clearance(r, np.zeros(2), shape, ra) > 0
    fd = _fd(lambda q: safe_set(q, shape, ra, p)[0], r)
    np.testing.assert_allclose(grad, fd, rtol=1e-5, atol=1e-6)


def _inflated_box_boundary(w, h, ra, n=400):
    """The boundary of the Minkowski sum of the box and the agent disk: straight edges plus quarter circles."""
    hx, hy = w / 2, h / 2
    s = np.linspace(-1, 1, n)
    edges = [np.stack([np.full(n, hx + ra), hy * s], -1), np.stack([hx * s, np.full(n, hy + ra)], -1)]
    th = np.linspace(0, np.pi / 2, n)
    arc = np.stack([hx + ra * np.cos(th), hy + ra * np.sin(th)], -1)
    quarter = np.concatenate(edges + [arc])
    return np.concatenate([quarter * [sx, sy] for sx in (1, -1) for sy in (1, -1)])


@pytest.mark.parametrize("ra", RADII)
@pytest.mark.parametrize("w,h", BOXES)
def test_box_superellipse_contains_collision_region(w, h, ra):
    box = Box(w, h)
    edge = _inflated_box_boundary(w, h, ra)
    # they really are on the collision boundary
    np.testing.assert_allclose(clearance(edge, np.zeros(2), box, ra), 0.0, atol=1e-12)
    b = safe_set(edge, box, ra, 8.0)[0]
    assert np.all(b <= 1e-12), f"max b on the collision boundary {b.max()}"
    # strictly inside the collision region: negative
    rng = np.random.default_rng(0)
    pts = rng.uniform(-1, 1, (2000, 2)) * [w / 2 + ra, h / 2 + ra]
    inside = pts[clearance(pts, np.zeros(2), box, ra) < 0]
    assert np.all(safe_set(inside, box, ra, 8.0)[0] < 0)
    # a little (0.3 m) outside the inflated extent along the axes: positive
    a, bb = w / 2 + ra + 0.3, h / 2 + ra + 0.3
    out = np.array([[a, 0], [-a, 0], [0, bb], [0, -bb]])
    assert np.all(safe_set(out, box, ra, 8.0)[0] > 0)


def test_box_p2_zero_size_is_disk():
    r = np.array([[0.3, 1.7], [2.0, -0.1]])
    np.testing.assert_allclose(safe_set(r, Box(0.0, 0.0), 0.8, 2.0)[0], safe_set(r, Disk(0.0), 0.8)[0], rtol=1e-9)


@settings(max_examples=100, deadline=None)
@given(coord, coord, st.sampled_from([Disk(0.5), Box(1.5, 2.5), Box(2.0, 1.5)]), st.sampled_from(RADII))
def test_barrier_gradient_finite_differences(rx, ry, shape, ra):
    r = np.array([rx, ry])
    b = safe_set(r, shape, ra, PARAMS.box_p)[0]
    assume(b > PARAMS.eps + 0.01)
    h, grad, b2 = barrier(r, shape, ra, PARAMS)
    assert b2 == b
    fd = _fd(lambda q: barrier(q, shape, ra, PARAMS)[0], r)
    np.testing.assert_allclose(grad, fd, rtol=1e-4, atol=1e-7)


@pytest.mark.parametrize("shape", [Disk(0.5), Box(1.5, 2.5)])
@pytest.mark.parametrize("angle", [0.3, 1.2, 2.5, 4.0])
def test_barrier_gradient_inside_cutoff_band(shape, angle):
    # for the disk delta = |r| - 1 exactly; 2.2 is inside [sense_on, sense_off] = [1.5, 3]
    direction = np.array([np.cos(angle), np.sin(angle)])
    for dist in (1.6, 2.2, 2.9, 3.5):
        r = direction * (1.0 + dist) if shape.type == "disk" else direction * (2.0 + dist)
        h, grad, b = barrier(r, shape, 0.5, PARAMS)
        fd = _fd(lambda q: barrier(q, shape, 0.5, PARAMS)[0], r)
        np.testing.assert_allclose(grad, fd, rtol=1e-4, atol=1e-8)
    r = direction * 3.2
    h, grad, b = barrier(r, Disk(0.5), 0.5, PARAMS)
    assert 0 < h < PARAMS.gain / b                     # partly cut off in the band
    assert np.linalg.norm(grad) > 0


def test_barrier_values():
    k = PARAMS.gain
    # close (delta = 0.5 <= sense_on): h = k / b
    r = np.array([1.5, 0.0])
    h, grad, b = barrier(r, Disk(0.5), 0.5, PARAMS)
    assert b == pytest.approx(1.25)
    assert h == pytest.approx(k / 1.25)
    np.testing.assert_allclose(grad, [-k / 1.25**2 * 3.0, 0.0])
    hb, _, bb = barrier(np.array([0.0, 2.5]), Box(1.5, 2.5), 0.5, PARAMS)
    assert 0 < bb and hb == pytest.approx(k / bb)
    # beyond sense_off: 0 with zero gradient
    for shape, r in ((Disk(0.5), [4.5, 0.0]), (Box(1.5, 2.5), [0.0, 6.0])):
        h, grad, b = barrier(np.array(r), shape, 0.5, PARAMS)
        assert h == 0.0 and b > 0
        np.testing.assert_array_equal(grad, 0.0)
    # b <= eps (touching or inside): finite, k / eps, no gradient
    for shape, r in ((Disk(0.5), [0.2, 0.1]), (Disk(0.5), [1.0, 0.0]), (Box(1.5, 2.5), [0.5, 0.3]),
                     (Box(1.5, 2.5), [0.0, 0.0])):
        h, grad, b = barrier(np.array(r), shape, 0.5, PARAMS)
        assert b <= PARAMS.eps
        assert h == pytest.approx(k / PARAMS.eps)
        assert np.all(np.isfinite(grad)) and np.all(grad == 0)


def test_barrier_batched():
    r = np.random.default_rng(2).uniform(-4, 4, (6, 3, 2))
    h, grad, b = barrier(r, Box(1.5, 2.5), 0.5, PARAMS)
    assert h.shape == (6, 3) and grad.shape == (6, 3, 2) and b.shape == (6, 3)
    np.testing.assert_allclose(h[4, 1], barrier(r[4, 1], Box(1.5, 2.5), 0.5, PARAMS)[0])


LINEAR = BarrierParams(gain=1.3, eps=0.05, sense_on=1.5, sense_off=3.0, box_p=8.0, continuation="linear")


@pytest.mark.parametrize("shape", [Disk(0.5), Box(1.5, 2.5)], ids=repr)
def test_linear_continuation_is_c1_across_eps_and_keeps_a_gradient_inside(shape):
    """barrier.continuation=linear: h and dh/dr continuous across b = eps (finite differences on both sides and
    across), and a gradient pointing out of the obstacle down to contact and inside, where clamp has none."""
    # a ray from inside the obstacle to beyond the sensing band, crossing b = eps
    direction = np.array([0.8, 0.6])
    s = np.linspace(0.05, 2.5, 4001)
    rays = s[:, None] * direction
    h, grad, b = barrier(rays, shape, 0.5, LINEAR)
    k_eps = int(np.argmin(np.abs(b - LINEAR.eps)))
    assert b[0] < 0 < LINEAR.eps < b[-1]                      # the ray starts inside and leaves the band
    # dh/ds along the ray (finite differences) equals grad . direction everywhere, across eps included
    fd = np.gradient(h, s)
    along = grad @ direction
    inner = slice(2, -2)
    # (1 % where a difference straddles eps: h'' jumps there; a kink in h itself would be off by half)
    np.testing.assert_allclose(fd[inner], along[inner], rtol=1e-2, atol=2e-3 * np.abs(along).max())
    # continuous at eps: h and its gradient the same just below and just above b = eps (bisection for the crossing)
    lo, hi = s[k_eps - 5], s[k_eps + 5]
    for _ in range(200):
        mid = 0.5 * (lo + hi)
        lo, hi = (mid, hi) if barrier(mid * direction, shape, 0.5, LINEAR)[2] < LINEAR.eps else (lo, mid)
    below, above_ = (barrier(v * direction, shape, 0.5, LINEAR) for v in (lo - 1e-12, hi + 1e-12))
    assert below[2] < LINEAR.eps < above_[2]
    np.testing.assert_allclose(below[0], above_[0], rtol=1e-8)
    np.testing.assert_allclose(below[1], above_[1], rtol=1e-6)
    # inside and at contact the barrier still pushes out (h falls along the outward ray); clamp does not
    assert np.all(along[b < LINEAR.eps] < 0)
    _, grad_clamp, _ = barrier(rays, shape, 0.5, PARAMS)
    assert np.all(grad_clamp[b < PARAMS.eps] == 0)
    # above eps the two continuations are the same barrier
    above = b > LINEAR.eps
    np.testing.assert_array_equal(h[above], barrier(rays, shape, 0.5, PARAMS)[0][above])
