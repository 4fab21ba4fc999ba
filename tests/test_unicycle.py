"""The unicycle (THEORY.md §12, issue 14 item 2): x = [px, py, theta], u = [s, omega], f = 0, g = [[c, 0], [s, 0], [0, 1]].

Its lift (known answers: a circle, a line, unwrapping, held ends), the exactness of the feedforward on it, the
control point q = p + l [cos theta, sin theta] (its Jacobian, the shield's rows on it, the nominal law that tracks
it), the LQR start in the control point, and the two engines on uav3.
"""

from __future__ import annotations

import numpy as np
import pytest
from conftest import CONF, online_config
from test_kernel import _assert_agree, _both

from alsl_cli.engine.step import desired_states, lifted_x0
from alsl_cli.model.barrier import BarrierPoint, safe_set
from alsl_cli.model.plants import (
    PLANTS,
    PlantError,
    Unicycle,
    _care,
    check_plant,
    feedforward,
    linearise,
    make_plant,
    riccati,
)
from alsl_cli.model.reference import Reference
from alsl_cli.model.shapes import Box, Disk
from alsl_cli.model.shield import cbf_constraints

UAV3_WAYPOINTS = np.array([[0.0, 6.5, 3.0], [4.0, 8.0, 5.916], [8.0, 10.6, 7.6], [11.0, 11.5, 9.5],
                           [13.5, 9.4, 12.9], [16.0, 6.8, 15.73], [20.0, 4.6, 18.5]])
REF = Reference(UAV3_WAYPOINTS)


def _circle(t, radius=2.0, speed=1.5, centre=(1.0, -0.5)):
    """A counter-clockwise circle at constant speed: p, p', p''."""
    w = speed / radius
    c, s = np.cos(w * t), np.sin(w * t)
    p = np.stack([centre[0] + radius * c, centre[1] + radius * s], axis=-1)
    v = np.stack([-radius * w * s, radius * w * c], axis=-1)
    a = np.stack([-radius * w * w * c, -radius * w * w * s], axis=-1)
    return p, v, a


# ------------------------------------------------------------------ the plant and its registration
@pytest.mark.kernel_free
def test_unicycle_f_g_and_registration():
    plant = Unicycle()
    assert PLANTS["unicycle"] is Unicycle and Unicycle.compiled_code() == 5 and Unicycle.vehicle
    assert (plant.n, plant.m, plant.position, plant.velocity, plant.integrator) == (3, 2, (0, 1), (), "rk4")
    assert Unicycle.parameters() == ("lookahead",) and plant.lookahead == 0.3 and plant.relative_degree == 1
    assert plant.has_nominal()
    check_plant(plant)
    x = np.array([1.0, 2.0, np.pi / 3])
    np.testing.assert_array_equal(plant.f(x), np.zeros(3))
    np.testing.assert_allclose(plant.g(x), [[0.5, 0.0], [np.sqrt(3) / 2, 0.0], [0.0, 1.0]], atol=1e-15)
    np.testing.assert_allclose(plant.dynamics(x, np.array([2.0, -0.4])), [1.0, np.sqrt(3), -0.4], atol=1e-15)
    xs = np.random.default_rng(0).normal(size=(5, 3))
    assert plant.g(xs).shape == (5, 3, 2)
    for k in range(5):
        np.testing.assert_array_equal(plant.g(xs)[k], plant.g(xs[k]))
    assert make_plant("unicycle", {"lookahead": 1}).lookahead == 1.0
    for bad in (0.0, -0.2, float("nan"), float("inf"), "far", True):
        with pytest.raises(PlantError, match="plant.lookahead"):
            make_plant("unicycle", {"lookahead": bad})
    text = (CONF / "plant" / "unicycle.yaml").read_text()
    assert "name: unicycle" in text and text.count("lookahead: 0.3") == 1


# ------------------------------------------------------------------ the lift
@pytest.mark.kernel_free
def test_the_lift_of_a_circle_turns_at_v_over_r_and_unwraps():
    t = np.linspace(0.0, 20.0, 2001)   # 2.4 turns: theta_d crosses +-pi twice
    radius, speed = 2.0, 1.5
    x_d, xd_dot = Unicycle().lift(*_circle(t, radius, speed))
    p, v, _ = _circle(t, radius, speed)
    np.testing.assert_array_equal(x_d[:, :2], p)
    np.testing.assert_array_equal(xd_dot[:, :2], v)
    np.testing.assert_allclose(xd_dot[:, 2], speed / radius, rtol=1e-12)          # omega_d = v / R
    np.testing.assert_allclose(x_d[:, 2], np.pi / 2 + speed / radius * t, atol=1e-12)   # continuous, unwrapped
    assert x_d[-1, 2] > 4 * np.pi
    # a clockwise circle turns at -v / R, its heading unwrapped downwards
    cw, cw_dot = Unicycle().lift(*_circle(t, radius, -speed))
    np.testing.assert_allclose(cw_dot[:, 2], -speed / radius, rtol=1e-12)
    np.testing.assert_allclose(cw[:, 2], -np.pi / 2 - speed / radius * t, atol=1e-12)


@pytest.mark.kernel_free
def test_the_lift_of_a_line_holds_its_heading_and_one_sample_is_not_unwrapped():
    t = np.linspace(0.0, 3.0, 31)
    d = np.array([-1.0, -1e-3])   # almost due west: atan2 near -pi
    x_d, xd_dot = Unicycle().lift(t[:, None] * d, np.broadcast_to(d, (31, 2)), np.zeros((31, 2)))
    np.testing.assert_allclose(x_d[:, 2], np.arctan2(d[1], d[0]), rtol=0, atol=0)
    np.testing.assert_array_equal(xd_dot[:, 2], np.zeros(31))
    one = Unicycle().lift(np.array([1.0, 2.0]), np.array([0.0, -3.0]), np.array([0.5, 0.0]))
    np.testing.assert_allclose(one[0], [1.0, 2.0, -np.pi / 2], atol=1e-15)
    np.testing.assert_allclose(one[1], [0.0, -3.0, (0.0 * 0.0 - (-3.0) * 0.5) / 9.0], atol=1e-15)
    # standing still: theta_d = 0, omega_d = 0 (the config check lifts one zero sample)
    x0, x0_dot = Unicycle().lift(*np.zeros((3, 1, 2)))
    np.testing.assert_array_equal(x0, np.zeros((1, 3)))
    np.testing.assert_array_equal(x0_dot, np.zeros((1, 3)))


@pytest.mark.kernel_free
def test_the_lift_unwraps_across_pi():
    """A heading that sweeps across +-pi (west, turning left then right) stays continuous, not a 2 pi jump."""
    ang = np.linspace(0.8 * np.pi, 1.2 * np.pi, 41)
    v = np.stack([np.cos(ang), np.sin(ang)], axis=-1)
    x_d, _ = Unicycle().lift(np.zeros((41, 2)), v, np.zeros((41, 2)))
    np.testing.assert_allclose(x_d[:, 2], ang, atol=1e-12)
    assert np.all(np.abs(np.diff(x_d[:, 2])) < 0.1)
    # and a batch axis after time is unwrapped along time, column by column
    both = Unicycle().lift(np.zeros((41, 2, 2)), np.stack([v, v[:, ::-1]], axis=1), np.zeros((41, 2, 2)))[0]
    np.testing.assert_allclose(both[:, 0, 2], ang, atol=1e-12)
    assert np.all(np.abs(np.diff(both[:, 1, 2])) < 0.1)


@pytest.mark.kernel_free
def test_held_ends_keep_the_nearest_moving_heading():
    """The reference is held before its first and after its last waypoint (zero velocity): the heading stays."""
    t = np.linspace(-2.0, 23.0, 251)
    x_d, xd_dot = desired_states(Unicycle(), REF, t)
    before, after, inside = t < 0, t > 20, (t >= 0) & (t <= 20)
    moving = desired_states(Unicycle(), REF, np.array([0.0, 20.0]))[0][:, 2]
    np.testing.assert_allclose(x_d[before, 2], moving[0], atol=1e-12)
    np.testing.assert_allclose(x_d[after, 2], moving[1], atol=1e-12)
    np.testing.assert_array_equal(xd_dot[before | after], 0.0)
    v = REF.velocity(t[inside])
    np.testing.assert_allclose(np.cos(x_d[inside, 2]) * np.linalg.norm(v, axis=-1), v[:, 0], atol=1e-12)
    np.testing.assert_allclose(np.sin(x_d[inside, 2]) * np.linalg.norm(v, axis=-1), v[:, 1], atol=1e-12)
    # a reference standing still at its start holds the first moving heading backwards
    vel = np.zeros((6, 2))
    vel[3:] = [0.0, 1.0]
    lifted = Unicycle().lift(np.zeros((6, 2)), vel, np.zeros((6, 2)))
    np.testing.assert_allclose(lifted[0][:, 2], np.pi / 2, atol=1e-15)
    np.testing.assert_array_equal(lifted[1][:3], 0.0)


@pytest.mark.kernel_free
def test_a_scenario_position_lifts_with_the_reference_heading():
    x0 = lifted_x0(Unicycle(), REF, np.array([6.0, 2.5]))
    v = REF.velocity(0.0)
    np.testing.assert_allclose(x0, [6.0, 2.5, np.arctan2(v[1], v[0])], atol=0)
    np.testing.assert_array_equal(lifted_x0(Unicycle(), REF, np.array([1.0, 2.0, 3.0])), [1.0, 2.0, 3.0])


# ------------------------------------------------------------------ the feedforward
@pytest.mark.kernel_free
def test_feedforward_is_speed_and_turn_rate_and_exact_open_loop():
    """u_ff = g(x_d)^+ x_d' = [|p_d'|, omega_d] exactly; RK4 from x_d(0) with it follows p_d to 1e-9 m."""
    plant = Unicycle()
    t = np.linspace(0.0, 20.0, 401)
    x_d, xd_dot = desired_states(plant, REF, t)
    u = feedforward(plant, x_d, xd_dot)
    np.testing.assert_allclose(u[:, 0], np.linalg.norm(REF.velocity(t), axis=-1), rtol=0, atol=1e-12)
    np.testing.assert_allclose(u[:, 1], xd_dot[:, 2], rtol=0, atol=1e-12)
    # residual x_d' - g u_ff is zero: the lift is dynamically consistent
    np.testing.assert_allclose(np.einsum("tij,tj->ti", plant.g(x_d), u), xd_dot, atol=1e-12)

    def u_ff(s):
        return feedforward(plant, *desired_states(plant, REF, s))

    dt, steps = 2e-3, 5000   # 10 s of the curved reference
    grid = np.arange(steps + 1) * dt
    U, U_half, ref = u_ff(grid), u_ff(grid[:-1] + 0.5 * dt), desired_states(plant, REF, grid)[0]   # vectorised
    x, worst = x_d[0].copy(), 0.0
    for k in range(steps):
        k1 = plant.dynamics(x, U[k])
        k2 = plant.dynamics(x + 0.5 * dt * k1, U_half[k])
        k3 = plant.dynamics(x + 0.5 * dt * k2, U_half[k])
        k4 = plant.dynamics(x + dt * k3, U[k + 1])
        x = x + dt / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
        if (k + 1) % 50 == 0:
            worst = max(worst, float(np.linalg.norm(x[:2] - ref[k + 1, :2])), abs(x[2] - ref[k + 1, 2]))
    assert worst < 1e-9, worst


# ------------------------------------------------------------------ the control point
@pytest.mark.kernel_free
@pytest.mark.parametrize("look", [Unicycle(lookahead=0.45).barrier_point(), BarrierPoint((0, 1)),
                                  BarrierPoint((0, 1), (2, 3), 0.6), BarrierPoint((1, 3), (0, 2), 0.3, 4, 0.7)],
                         ids=["unicycle", "position", "lookahead", "both"])
def test_the_barrier_point_jacobian_is_its_derivative(look):
    rng = np.random.default_rng(3)
    n, eps = 5, 1e-6
    xs = rng.normal(0.0, 2.0, (7, n))
    J = look.jacobian(xs)
    assert J.shape == (7, 2, n)
    for x, Jx in zip(xs, J, strict=True):
        fd = np.stack([(look.point(x + eps * e) - look.point(x - eps * e)) / (2 * eps) for e in np.eye(n)], axis=-1)
        np.testing.assert_allclose(Jx, fd, rtol=1e-8, atol=1e-8)
        np.testing.assert_array_equal(look.jacobian(x), Jx)
    # q' = J_q g u = M(theta) u with det M = l on the unicycle
    if look.turns and look.velocity == ():
        plant = Unicycle(lookahead=0.45)
        x = np.array([0.3, -1.0, 2.2])
        M = look.jacobian(x) @ plant.g(x)
        c, s = np.cos(2.2), np.sin(2.2)
        np.testing.assert_allclose(M, [[c, -0.45 * s], [s, 0.45 * c]], atol=1e-15)
        assert np.isclose(np.linalg.det(M), 0.45)


@pytest.mark.kernel_free
def test_shield_rows_are_on_the_control_point():
    """b = |q - z|^2 - r^2: A = 2 (q - z)^T M(theta), c = -gamma b + 2 (q - z) . z' (f = 0), by hand."""
    plant = Unicycle(lookahead=0.5)
    x = np.array([1.0, 0.0, np.pi / 2])          # q = (1, 0.5)
    z, zd = np.array([[3.0, 0.5]]), np.array([[0.2, -0.1]])
    A, c = cbf_constraints(plant, x, z, zd, np.zeros((1, 2)), [Disk(0.5)], 0.5, 8.0, 2.0)
    r = np.array([-2.0, 0.0])                      # q - z
    b = 4.0 - 1.0                                  # |r|^2 - (0.5 + 0.5)^2
    M = np.array([[0.0, -0.5], [1.0, 0.0]])        # [[c, -l s], [s, l c]] at theta = pi/2
    np.testing.assert_allclose(A, [2 * r @ M], atol=1e-15)
    np.testing.assert_allclose(A, [[0.0, 2.0]], atol=1e-15)   # heading north, obstacle east: turning left moves q away
    np.testing.assert_allclose(c, [-2.0 * b + 2 * r @ zd[0]], atol=1e-15)
    # a box's rows are its safe set's gradient at q, through the same M
    A2, c2 = cbf_constraints(plant, x, z, zd, np.zeros((1, 2)), [Box(1.0, 2.0)], 0.5, 8.0, 2.0)
    b2, db2, _ = safe_set(np.array([1.0, 0.5]) - z[0], Box(1.0, 2.0), 0.5, 8.0)
    np.testing.assert_allclose(A2, [db2 @ M], atol=1e-14)
    np.testing.assert_allclose(c2, [-2.0 * b2 + db2 @ zd[0]], atol=1e-14)


def _closed_loop(plant, x0, t_end, dt, gain, path):
    """RK4 with the nominal law re-evaluated at each stage (continuous feedback): the states at every step."""
    def u_at(x, s):
        x_d, xd_dot = plant.lift(*(a[None] for a in path(np.array([s]))))
        x_d = x_d[0]
        return plant.nominal(x, x_d, feedforward(plant, x_d, xd_dot[0]), gain)

    xs, x = [x0], x0.copy()
    for k in range(int(round(t_end / dt))):
        s = k * dt
        k1 = plant.dynamics(x, u_at(x, s))
        k2 = plant.dynamics(x + 0.5 * dt * k1, u_at(x + 0.5 * dt * k1, s + 0.5 * dt))
        k3 = plant.dynamics(x + 0.5 * dt * k2, u_at(x + 0.5 * dt * k2, s + 0.5 * dt))
        k4 = plant.dynamics(x + dt * k3, u_at(x + dt * k3, s + dt))
        x = x + dt / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
        xs.append(x)
    return np.array(xs)


@pytest.mark.kernel_free
def test_the_nominal_law_tracks_a_circle_its_control_point_exponentially():
    """q - q_d decays as exp(-K t) exactly (u = M^-1 (q_d' - K (q - q_d))); p and theta follow (forward motion)."""
    plant, gain, dt, t_end = Unicycle(lookahead=0.3), 1.5, 0.005, 8.0

    def circle_at(s):
        return _circle(np.asarray(s).reshape(-1))

    x0 = np.array([3.6, 0.3, np.pi / 2 + 0.4])   # off the circle (centre (1, -0.5), radius 2), heading off
    xs = _closed_loop(plant, x0, t_end, dt, gain, lambda s: tuple(a[0] for a in circle_at(s)))
    t = np.arange(len(xs)) * dt
    x_d = plant.lift(*_circle(t))[0]
    look = plant.barrier_point()
    eq = np.linalg.norm(look.point(xs) - look.point(x_d), axis=-1)
    np.testing.assert_allclose(eq, eq[0] * np.exp(-gain * t), rtol=1e-5, atol=1e-12)   # RK4 on x, not on e_q
    assert eq[0] > 0.5
    assert np.linalg.norm(xs[-1, :2] - x_d[-1, :2]) < 1e-3 and abs(xs[-1, 2] - x_d[-1, 2]) < 1e-3
    # u_ff alone with x = x_d: the law returns the feedforward
    x_d0, xd0 = plant.lift(*(a[:1] for a in _circle(np.zeros(1))))
    u_ff = feedforward(plant, x_d0[0], xd0[0])
    np.testing.assert_allclose(plant.nominal(x_d0[0], x_d0[0], u_ff, gain), u_ff, atol=1e-14)
    # q_d' = M(theta_d) u_ff is p_d' + l omega_d [-sin, cos]
    th, w = x_d0[0, 2], xd0[0, 2]
    want = xd0[0, :2] + 0.3 * w * np.array([-np.sin(th), np.cos(th)])
    np.testing.assert_allclose(look.jacobian(x_d0[0]) @ plant.g(x_d0[0]) @ u_ff, want, atol=1e-14)


# ------------------------------------------------------------------ the LQR start
@pytest.mark.kernel_free
def test_the_lqr_start_is_the_control_points_lqr():
    """At rest A = 0 and rank g = 2: no stabilising Riccati solution in x; the control point's is used instead."""
    from scipy.linalg import solve_continuous_are

    plant = Unicycle(lookahead=0.3)
    x_lin = lifted_x0(plant, REF, UAV3_WAYPOINTS[0, 1:])
    A, B = linearise(plant, x_lin)
    assert np.array_equal(A, np.zeros((3, 3))) and np.linalg.matrix_rank(B) == 2
    Q, R = np.diag([1.0, 2.0, 0.5]), 1.5 * np.eye(2)
    # the generic path refuses it (scipy returns a finite P ~ 1e8 here whose closed loop keeps a pole at 0)
    with pytest.raises(PlantError, match="no stabilising Riccati solution"):
        _care(plant, x_lin, Q, R, True)
    with pytest.raises(PlantError, match="no stabilising Riccati solution"):
        _care(plant, x_lin, np.eye(3), R, True)
    P = riccati(plant, x_lin, Q, R, True)
    J = plant.barrier_point().jacobian(x_lin)
    M = J @ B
    P_q = solve_continuous_are(np.zeros((2, 2)), M, Q[:2, :2], R)
    np.testing.assert_allclose(P, J.T @ P_q @ J, atol=1e-14)
    assert np.all(np.linalg.eigvalsh(P) > -1e-12) and np.linalg.matrix_rank(P, tol=1e-9) == 2
    # its greedy control is the LQR law of q, and the closed loop of q is stable
    e = np.array([0.2, -0.1, 0.05])
    np.testing.assert_allclose(-np.linalg.solve(R, B.T @ P @ e), -np.linalg.solve(R, M.T @ P_q @ (J @ e)), atol=1e-14)
    assert np.all(np.linalg.eigvals(-M @ np.linalg.solve(R, M.T) @ P_q).real < 0)


# ------------------------------------------------------------------ the engines
@pytest.mark.parametrize("overrides", [
    ("method=no_memory",),
    ("method=cbf_qp",),
    ("method=alsl_shielded", "method.consolidation=none", "method.cbf_margin=0.3"),
    ("method=no_memory", "critic.basis=poly_relpos", "basis.min_degree=1", "critic.floor_barrier=null",
     "critic.extrapolation.count=2"),
    ("method=nominal", "plant.lookahead=0.6"),
], ids=["no_memory", "cbf_qp", "alsl_shielded", "poly_relpos-extrapolation", "nominal"])
def test_numba_matches_numpy_on_the_unicycle(tmp_path, overrides):
    cfg = online_config("plant=unicycle", "scenario=uav3", "scenario.horizon=4.0", "scenario.dt=0.008",
                        f"store.root={tmp_path}", "progress=false", *overrides)
    fast, ref = _both(cfg)
    assert fast.status == "complete" and len(fast.tasks) >= 1
    _assert_agree(fast, ref)


def test_a_short_unicycle_run_tracks_and_its_x0_is_lifted(tmp_path):
    cfg = online_config("plant=unicycle", "scenario=uav3", "scenario.horizon=2.0", "scenario.dt=0.002",
                        "method=no_memory", f"store.root={tmp_path}", "progress=false")
    from alsl_cli.pipeline.stages import online_setup

    s = online_setup(cfg)
    v = REF.velocity(0.0)
    np.testing.assert_allclose(s.x0, [6.5, 3.0, np.arctan2(v[1], v[0])], atol=0)
    res = s.run(cfg)
    assert res.status == "complete" and res.x.shape == (1001, 3) and np.all(np.isfinite(res.x))
    e = res.x - res.x_d
    assert np.sqrt(np.mean(np.sum(e[:, :2] ** 2, axis=-1))) < 0.05


def test_check_config_takes_the_unicycle_and_names_a_bad_lookahead(ws):
    proc = ws.run("check-config", "online-run", "plant=unicycle", "scenario=uav3")
    assert proc.returncode == 0, proc.stderr
    assert "lookahead: 0.3" in proc.stdout
    bad = ws.run("check-config", "online-run", "plant=unicycle", "scenario=uav3", "plant.lookahead=0")
    assert bad.returncode == 2 and "plant.lookahead" in bad.stderr and "> 0" in bad.stderr, bad.stderr
