"""Tests of alsl_cli.model.reference: the natural cubic spline reference and its derivative."""

import numpy as np
import pytest

from alsl_cli.model.reference import Reference

pytestmark = pytest.mark.kernel_free   # never runs the numba kernel: need not wait for it

WAYPOINTS = np.array([[0.0, 6.5, 3.0], [4.0, 8.0, 5.916], [8.0, 10.6, 7.6], [11.0, 11.5, 9.5],
                      [13.5, 9.4, 12.9], [16.0, 6.8, 15.73], [20.0, 4.6, 18.5]])
REF = Reference(WAYPOINTS)


def test_passes_through_waypoints():
    assert REF.n == 2 and REF.t_end == 20.0
    np.testing.assert_allclose(REF.position(WAYPOINTS[:, 0]), WAYPOINTS[:, 1:], rtol=0, atol=1e-12)
    np.testing.assert_allclose(REF.position(4.0), [8.0, 5.916], atol=1e-12)


def test_velocity_is_derivative():
    h = 1e-6
    t = np.linspace(0.1, 19.9, 67)
    fd = (REF.position(t + h) - REF.position(t - h)) / (2 * h)
    np.testing.assert_allclose(REF.velocity(t), fd, rtol=0, atol=1e-6)
    assert np.abs(REF.velocity(t)).max() > 0.1


def test_held_outside_waypoint_times():
    t = np.array([-5.0, -0.1, 20.1, 40.0])
    np.testing.assert_array_equal(REF.velocity(t), np.zeros((4, 2)))
    np.testing.assert_allclose(REF.position(t), [WAYPOINTS[0, 1:]] * 2 + [WAYPOINTS[-1, 1:]] * 2, atol=1e-12)


def test_natural_boundary_conditions():
    h = 1e-4
    for t0 in (0.0, 20.0):
        s = -1.0 if t0 > 0 else 1.0
        # one-sided second difference inside the spline interval
        t = t0 + s * np.array([0.0, h, 2 * h])
        p = REF.position(t)
        second = (p[0] - 2 * p[1] + p[2]) / h**2
        np.testing.assert_allclose(second, 0.0, atol=1e-2)
    # interior second derivatives are not zero (the check above is not trivially satisfied)
    t = np.array([4.0 - 1e-3, 4.0, 4.0 + 1e-3])
    p = REF.position(t)
    assert np.abs((p[0] - 2 * p[1] + p[2]) / 1e-6).max() > 0.05


def test_none_waypoints_give_zeros():
    ref = Reference(None, 3)
    assert ref.t_end == float("inf")
    np.testing.assert_array_equal(ref.position(np.arange(4.0)), np.zeros((4, 3)))
    np.testing.assert_array_equal(ref.velocity(np.arange(4.0)), np.zeros((4, 3)))
    assert ref.position(1.0).shape == (3,)
