"""Tests of alsl_cli.model.obstacles: Eq. 30-31 closed forms, analytic velocities, clearance of disk and box."""

from types import SimpleNamespace

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from alsl_cli.model.obstacles import (
    Box,
    Disk,
    DriftSine,
    Obstacle,
    Static,
    Waypoints,
    clearance,
    make_obstacle,
    perturbed,
)

pytestmark = pytest.mark.kernel_free   # never runs the numba kernel: need not wait for it

UAV1 = DriftSine(np.array([10.0, 3.0]), np.array([-0.5, 0.03]), np.array([0.0, 3.0]), np.array([0.0, 0.3]),
                 np.zeros(2))
UAV2 = DriftSine(np.array([16.0, 13.5]), np.array([-0.6, 0.15]), np.array([0.0, -1.5]), np.array([0.0, 0.4]),
                 np.zeros(2))
WAYPOINTS = Waypoints(np.array([[1.0, 0.0, 0.0], [3.0, 2.0, 1.0], [4.0, 2.5, 3.0], [7.0, 0.0, 4.0]]))
H = 1e-6


def _fd(motion, t):
    return (motion.position_at(t + H) - motion.position_at(t - H)) / (2 * H)


def test_drift_sine_matches_eq30_31():
    t = np.linspace(0.0, 20.0, 81)
    z1 = np.stack([10 - 0.5 * t, 3 + 3 * np.sin(0.3 * t) + 0.03 * t], axis=-1)
    z2 = np.stack([16 - 0.6 * t, 13.5 - 1.5 * np.sin(0.4 * t) + 0.15 * t], axis=-1)
    np.testing.assert_allclose(UAV1.position_at(t), z1, rtol=0, atol=1e-12)
    np.testing.assert_allclose(UAV2.position_at(t), z2, rtol=0, atol=1e-12)
    np.testing.assert_allclose(UAV1.position_at(7.5), z1[30], rtol=0, atol=1e-12)
    np.testing.assert_allclose(UAV1.velocity_at(t),
                               np.stack([np.full_like(t, -0.5), 0.9 * np.cos(0.3 * t) + 0.03], -1), atol=1e-12)


@pytest.mark.parametrize("motion", [Static(np.array([1.0, -2.0])), UAV1, UAV2,
                                    DriftSine(np.array([0.0, 1.0]), np.array([0.2, -0.1]), np.array([1.5, 0.7]),
                                              np.array([2.0, 0.5]), np.array([0.3, -1.0])), WAYPOINTS],
                         ids=["static", "uav1", "uav2", "drift_phase", "waypoints"])
def test_velocity_is_derivative_of_position(motion):
    # interior times only for the waypoints (the held ends are a kink)
    t = np.linspace(1.05, 6.95, 37)
    v = motion.velocity_at(t)
    assert v.shape == (37, 2)
    np.testing.assert_allclose(v, _fd(motion, t), rtol=0, atol=1e-6)
    for tk in (1.3, 5.0):
        np.testing.assert_allclose(motion.velocity_at(tk), _fd(motion, tk), rtol=0, atol=1e-6)
        assert motion.position_at(tk).shape == (2,)


def test_waypoints_held_outside_times():
    t = np.array([-3.0, 0.5, 7.5, 30.0])
    p = WAYPOINTS.position_at(t)
    np.testing.assert_allclose(p[:2], [[0.0, 0.0]] * 2, atol=1e-12)
    np.testing.assert_allclose(p[2:], [[0.0, 4.0]] * 2, atol=1e-12)
    np.testing.assert_array_equal(WAYPOINTS.velocity_at(t), np.zeros((4, 2)))
    np.testing.assert_allclose(WAYPOINTS.position_at(WAYPOINTS.points[:, 0]), WAYPOINTS.points[:, 1:], atol=1e-12)


def test_batched_parameters():
    rng = np.random.default_rng(3)
    B = 5
    batch = DriftSine(rng.normal(size=(B, 2)), rng.normal(size=(B, 2)), rng.normal(size=(B, 2)),
                      rng.uniform(0.1, 1.0, (B, 2)), rng.uniform(0, 6, (B, 2)))
    statics = Static(rng.normal(size=(B, 2)))
    for motion in (batch, statics):
        # one scalar time for every row, and one time per row
        for t in (2.3, rng.uniform(0, 10, B)):
            v = motion.velocity_at(t)
            assert v.shape == (B, 2)
            np.testing.assert_allclose(v, _fd(motion, t), rtol=0, atol=1e-6)
    # row k of the batch is the k-th single obstacle
    t = rng.uniform(0, 10, B)
    for k in range(B):
        single = DriftSine(batch.start[k], batch.velocity[k], batch.amplitude[k], batch.frequency[k], batch.phase[k])
        np.testing.assert_allclose(batch.position_at(t)[k], single.position_at(t[k]), rtol=1e-14)
        np.testing.assert_allclose(batch.velocity_at(t)[k], single.velocity_at(t[k]), rtol=1e-14)
    assert statics.velocity_at(t).shape == (B, 2) and not statics.velocity_at(t).any()


def test_clearance_known_values():
    z = np.array([1.0, 1.0])
    disk = Disk(0.5)
    assert clearance(z + [3.0, 0.0], z, disk, 0.5) == pytest.approx(2.0)
    assert clearance(z + [0.3, 0.4], z, disk, 0.5) == pytest.approx(-0.5)
    box = Box(2.0, 1.0)                                                   # half sizes (1, 0.5)
    assert clearance(z + [3.0, 0.0], z, box, 0.5) == pytest.approx(1.5)   # along x
    assert clearance(z + [0.0, -2.5], z, box, 0.5) == pytest.approx(1.5)  # along y
    assert clearance(z + [1.0 + 3.0, 0.5 + 4.0], z, box, 0.5) == pytest.approx(4.5)  # off the corner: 3-4-5
    assert clearance(z + [0.2, 0.1], z, box, 0.5) == pytest.approx(-0.4 - 0.5)    # inside: depth 0.4
    assert clearance(z + [1.3, 0.8], z, box, 0.5) == pytest.approx(np.hypot(0.3, 0.3) - 0.5)  # corner contact
    batch = clearance(np.array([[4.0, 1.0], [1.0, 1.0]]), z, box, 0.5)
    np.testing.assert_allclose(batch, [1.5, -1.0])


@settings(max_examples=100, deadline=None)
@given(st.floats(-4, 4), st.floats(-4, 4), st.floats(0.1, 3), st.floats(0.1, 3), st.floats(0.05, 1.0))
def test_contact_iff_negative_clearance(rx, ry, w, h, ra):
    r = np.array([rx, ry])
    box = Box(w, h)
    nearest = np.clip(r, -box.half_extent(), box.half_extent())
    dist = np.linalg.norm(r - nearest)                      # 0 inside the box
    c = clearance(r, np.zeros(2), box, ra)
    if dist > 0:
        assert c == pytest.approx(dist - ra, abs=1e-12)
    if abs(dist - ra) > 1e-9:
        assert (c < 0) == (dist < ra)
    cd = clearance(r, np.zeros(2), Disk(w), ra)
    assert (cd < 0) == (np.linalg.norm(r) < w + ra) or abs(np.linalg.norm(r) - w - ra) < 1e-9


def test_make_obstacle_from_spec():
    spec = SimpleNamespace(name="uav1", kind="dynamic", shape=SimpleNamespace(type="disk", radius=0.5),
                           motion=SimpleNamespace(type="drift_sine", start=[10.0, 3.0], velocity=[-0.5, 0.03],
                                                  amplitude=[0.0, 3.0], frequency=[0.0, 0.3], phase=[0.0, 0.0]))
    ob = make_obstacle(spec)
    assert ob.shape == Disk(0.5) and ob.kind == "dynamic"
    np.testing.assert_allclose(ob.motion.position_at(4.0), UAV1.position_at(4.0))
    box = make_obstacle(SimpleNamespace(name="b", kind="static", shape=SimpleNamespace(type="box", width=1.5, height=2.5),
                                        motion=SimpleNamespace(type="static", position=[11.5, 9.5])))
    assert box.shape == Box(1.5, 2.5)
    np.testing.assert_array_equal(box.motion.position_at(3.0), [11.5, 9.5])


def _uav():
    return make_obstacle(SimpleNamespace(
        name="u", kind="dynamic", family=None, shape=SimpleNamespace(type="disk", radius=0.5),
        motion=SimpleNamespace(type="drift_sine", start=[10.0, 3.0], velocity=[-0.5, 0.03], amplitude=[0.0, 3.0],
                               frequency=[0.0, 0.3], phase=[0.0, 0.1])))


@pytest.mark.parametrize("tau", [-0.5, 0.0, 0.37])
def test_time_shift_is_a_shift_of_the_clock(tau):
    """perturbed(..., time_shift=(tau, tau)) moves the obstacle along its own path: z'(t) = z(t + tau)."""
    ob = _uav()
    out = perturbed(ob, np.random.default_rng(0), time_shift=(tau, tau))
    t = np.linspace(0.0, 20.0, 41)
    np.testing.assert_allclose(out.motion.position_at(t), ob.motion.position_at(t + tau), atol=1e-12)
    np.testing.assert_allclose(out.motion.velocity_at(t), ob.motion.velocity_at(t + tau), atol=1e-12)
    wp = Obstacle("w", "dynamic", Disk(0.5), Waypoints(np.array([[0.0, 0.0, 0.0], [5.0, 5.0, 1.0], [9.0, 3.0, 4.0]])))
    wq = perturbed(wp, np.random.default_rng(0), time_shift=(tau, tau))
    s = np.linspace(1.0, 8.0, 8)
    np.testing.assert_allclose(wq.motion.position_at(s), wp.motion.position_at(s + tau), atol=1e-9)


def test_perturbed_without_a_time_shift_leaves_the_training_stream_as_it_was():
    """Offline training draws jitter, speed and phase per episode; the clock shift draws only when asked for."""
    a, b = np.random.default_rng(5), np.random.default_rng(5)
    out = perturbed(_uav(), a, 0.3, (0.8, 1.2), (0.0, 6.0))
    dz, scale, ph = b.normal(0.0, 0.3, 2), b.uniform(0.8, 1.2), b.uniform(0.0, 6.0)
    np.testing.assert_allclose(out.motion.start, _uav().motion.start + dz)
    np.testing.assert_allclose(out.motion.velocity, _uav().motion.velocity * scale)
    np.testing.assert_allclose(out.motion.phase, _uav().motion.phase + ph)
    assert a.random() == b.random()


def test_family_defaults_to_the_name():
    assert _uav().family == "u"


@pytest.mark.parametrize("shape", [Disk(0.7), Box(1.2, 0.4)])
def test_a_shape_is_found_by_its_type_and_round_trips_through_its_attributes(shape):
    from alsl_cli.model.shapes import SHAPES, shape_from_attrs

    assert SHAPES[shape.type] is type(shape)
    attrs = shape.attrs()
    assert attrs["shape"] == shape.type and shape_from_attrs(attrs) == shape
    assert shape_from_attrs({"shape": "none"}) is None and shape_from_attrs({}) is None
    # the outline is the physical boundary: clearance of a zero-radius agent on it is zero
    ring = shape.outline(33)
    assert np.allclose(ring[0], ring[-1]) and np.allclose(clearance(ring, np.zeros(2), shape, 0.0), 0.0, atol=1e-12)


def test_the_kernel_codes_of_shapes_and_bases_are_distinct_and_cover_the_registries():
    from alsl_cli.model.basis import BASIS_KINDS
    from alsl_cli.model.shapes import SHAPES

    for registry in (SHAPES, BASIS_KINDS):
        codes = sorted(k.kernel_code for k in registry.values())
        assert codes == list(range(len(registry)))


def test_a_new_shape_is_one_class():
    """A subclass with a type registers itself; make_obstacle and the artifacts' attributes then know it."""
    from dataclasses import dataclass
    from typing import ClassVar

    from alsl_cli.model.shapes import SHAPES, Shape, shape_from_attrs

    @dataclass(frozen=True)
    class Square(Shape):
        side: float
        type: ClassVar[str] = "square_test"
        kernel_code: ClassVar[int] = -1

    try:
        spec = SimpleNamespace(name="s", kind="static", shape=SimpleNamespace(type="square_test", side=2.0),
                               motion=SimpleNamespace(type="static", position=[1.0, 2.0]))
        ob = make_obstacle(spec)
        assert ob.shape == Square(2.0) and shape_from_attrs(ob.shape.attrs()) == Square(2.0)
    finally:
        del SHAPES["square_test"]
