"""Second-order vehicles (THEORY.md §12, issue 14): the plant's lift, the double integrator, position-based metrics.

The lift maps a planar position reference (p_d, p_d', p_d'') to a dynamically consistent desired state; the
feedforward u_ff = g(x_d)^+ (x_d' - f(x_d)) at it then makes x_d a solution of the plant, which is what these
tests check by integrating the plant open loop.
"""

from __future__ import annotations

import json
import shutil

import numpy as np
import pytest
from conftest import CONF, online_config

from alsl_cli.engine.state import make_grids
from alsl_cli.engine.step import desired_states, lifted_x0, reference_feedforward
from alsl_cli.model.metrics import rmse, summarise
from alsl_cli.model.plants import (
    PLANTS,
    DoubleIntegrator,
    Linear,
    PlanarUAV,
    PlantError,
    check_plant,
    feedforward,
    integrate,
    linearise,
    make_plant,
)
from alsl_cli.model.reference import Reference
from alsl_cli.pipeline.config import PlantConfig
from alsl_cli.pipeline.errors import ArtifactError
from alsl_cli.pipeline.stages import online_setup

# the uav3 reference: curved, speeds up to 1.45 m/s, accelerations up to about 0.85 m/s^2
UAV3_WAYPOINTS = np.array([[0.0, 6.5, 3.0], [4.0, 8.0, 5.916], [8.0, 10.6, 7.6], [11.0, 11.5, 9.5],
                           [13.5, 9.4, 12.9], [16.0, 6.8, 15.73], [20.0, 4.6, 18.5]])
REF = Reference(UAV3_WAYPOINTS)


# ------------------------------------------------------------------ the double integrator's f, g, registry
def test_double_integrator_f_and_g_by_hand():
    plant = DoubleIntegrator(drag=0.5)
    assert (plant.n, plant.m, plant.position, plant.integrator) == (4, 2, (0, 1), "rk4")
    x = np.array([1.0, -2.0, 3.0, 4.0])   # |v| = 5
    # f = [v; -c |v| v] = [3, 4, -0.5 * 5 * 3, -0.5 * 5 * 4]
    np.testing.assert_allclose(plant.f(x), [3.0, 4.0, -7.5, -10.0], rtol=0, atol=1e-15)
    np.testing.assert_array_equal(plant.g(x), [[0.0, 0.0], [0.0, 0.0], [1.0, 0.0], [0.0, 1.0]])
    np.testing.assert_allclose(plant.dynamics(x, np.array([7.5, 10.0])), [3.0, 4.0, 0.0, 0.0], atol=1e-15)
    # no drag at rest, and a batch row by row
    np.testing.assert_array_equal(plant.f(np.array([5.0, 6.0, 0.0, 0.0])), np.zeros(4))
    xs = np.random.default_rng(0).normal(size=(6, 4))
    assert plant.f(xs).shape == (6, 4) and plant.g(xs).shape == (6, 4, 2)
    for k in range(6):
        np.testing.assert_allclose(plant.f(xs)[k], plant.f(xs[k]), rtol=1e-15)
    np.testing.assert_allclose(DoubleIntegrator(drag=0.0).f(x), [3.0, 4.0, 0.0, 0.0], atol=0)


@pytest.mark.parametrize("v", [(1.0, 0.0), (0.3, -1.2), (-2.0, 0.7), (1e-2, 3e-2)])
def test_drag_jacobian_matches_finite_differences(v):
    """d(-c |v| v)/dv = -c (|v| I + v v^T / |v|) (THEORY.md §12): the linearisation the LQR start uses."""
    c = 0.3
    plant = DoubleIntegrator(drag=c)
    v = np.asarray(v)
    A, B = linearise(plant, np.array([0.4, -0.1, *v]), eps=1e-7)
    speed = np.linalg.norm(v)
    want = -c * (speed * np.eye(2) + np.outer(v, v) / speed)
    np.testing.assert_allclose(A[2:, 2:], want, rtol=1e-6, atol=1e-9)
    np.testing.assert_allclose(A[:2, 2:], np.eye(2), atol=1e-9)       # p' = v
    np.testing.assert_allclose(A[:, :2], np.zeros((4, 2)), atol=1e-9)  # nothing depends on p
    np.testing.assert_array_equal(B, [[0, 0], [0, 0], [1, 0], [0, 1]])


def test_double_integrator_is_registered_with_its_drag():
    assert PLANTS["double_integrator"] is DoubleIntegrator
    assert DoubleIntegrator.parameters() == ("drag", "lookahead") and DoubleIntegrator.vehicle
    assert DoubleIntegrator.compiled_code() == 4
    assert DoubleIntegrator().relative_degree == 2 and DoubleIntegrator().barrier_point().ahead
    check_plant(DoubleIntegrator())
    assert make_plant("double_integrator").drag == 0.3
    assert make_plant("double_integrator", {"drag": 1}).drag == 1.0
    for bad in (-0.1, float("nan"), float("inf")):
        with pytest.raises(PlantError, match="plant.drag"):
            make_plant("double_integrator", {"drag": bad})
    assert (CONF / "plant" / "double_integrator.yaml").read_text().count("drag: 0.3") == 1


def test_a_negative_drag_is_a_config_error_naming_it():
    with pytest.raises(Exception, match=r"plant\.drag.*-1"):
        PlantConfig(name="double_integrator", drag=-1)


# ------------------------------------------------------------------ the reference's acceleration
def test_reference_acceleration_is_the_derivative_of_its_velocity():
    h = 1e-6
    t = np.linspace(0.05, 19.95, 83)
    fd = (REF.velocity(t + h) - REF.velocity(t - h)) / (2 * h)
    np.testing.assert_allclose(REF.acceleration(t), fd, rtol=0, atol=1e-6)
    assert np.abs(REF.acceleration(t)).max() > 0.3   # a curved reference: the test has something to see
    # C^2 (natural cubic spline): continuous across the interior waypoints, zero at the natural ends
    knots = UAV3_WAYPOINTS[1:-1, 0]
    np.testing.assert_allclose(REF.acceleration(knots - 1e-9), REF.acceleration(knots + 1e-9), atol=1e-7)
    np.testing.assert_allclose(REF.acceleration(np.array([0.0, 20.0])), np.zeros((2, 2)), atol=1e-12)
    # held outside the waypoint times; none without waypoints
    np.testing.assert_array_equal(REF.acceleration(np.array([-3.0, 25.0])), np.zeros((2, 2)))
    assert REF.acceleration(4.0).shape == (2,)
    np.testing.assert_array_equal(Reference(None, 4).acceleration(np.zeros(3)), np.zeros((3, 4)))


# ------------------------------------------------------------------ the lift and the feedforward
def test_the_default_lift_is_the_position_itself_and_other_plants_must_define_one():
    p, v, a = REF.position(np.r_[0.0, 3.0]), REF.velocity(np.r_[0.0, 3.0]), REF.acceleration(np.r_[0.0, 3.0])
    x_d, xd_dot = PlanarUAV().lift(p, v, a)
    np.testing.assert_array_equal(x_d, p)
    np.testing.assert_array_equal(xd_dot, v)
    with pytest.raises(PlantError, match="defines no lift"):
        Linear(np.zeros((3, 3)), np.eye(3)).lift(p, v, a)


def test_double_integrator_lift_and_feedforward_by_hand():
    c = 0.3
    plant = DoubleIntegrator(drag=c)
    t = np.linspace(0.0, 20.0, 41)
    p, v, a = REF.position(t), REF.velocity(t), REF.acceleration(t)
    x_d, xd_dot = desired_states(plant, REF, t)
    np.testing.assert_array_equal(x_d, np.concatenate([p, v], axis=-1))
    np.testing.assert_array_equal(xd_dot, np.concatenate([v, a], axis=-1))
    # u_ff = p_d'' + c |p_d'| p_d'
    want = a + c * np.linalg.norm(v, axis=-1, keepdims=True) * v
    np.testing.assert_allclose(feedforward(plant, x_d, xd_dot), want, rtol=0, atol=1e-12)
    # a validation task (no waypoints) holds x_d = 0 in all four states
    zero, zero_dot = desired_states(plant, Reference(None, 4), t)
    assert zero.shape == zero_dot.shape == (41, 4) and not zero.any() and not zero_dot.any()


def test_feedforward_on_the_lift_is_exact_open_loop():
    """x(0) = x_d(0), u = u_ff(t) (evaluated at each RK4 stage's time): the plant stays on x_d to round-off.

    Integrated over the first 10 s of the curved uav3 reference with drag 0.3 at dt = 1 ms. RK4's truncation error is
    O(dt^4) times the derivatives of a piecewise cubic (about 1e-12 here), so 1e-9 m leaves room only for
    round-off: a feedforward or lift that is wrong by any real amount (e.g. without the drag term: below) misses.
    """
    plant, dt = DoubleIntegrator(drag=0.3), 1e-3
    t = np.arange(10001) * dt   # the first 10 s: two bends of the reference
    x_d = desired_states(plant, REF, t)[0]
    half = t[:-1] + 0.5 * dt

    def u_ff(s):
        return feedforward(plant, *desired_states(plant, REF, s))

    # the input at every RK4 stage's time, evaluated once on the grid and the half steps (vectorised)
    for u, bound in ((u_ff, 1e-9), (REF.acceleration, None)):   # the second ignores the drag: a control
        U, U_half = u(t), u(half)
        x, worst = x_d[0].copy(), 0.0
        for k in range(len(t) - 1):
            k1 = plant.dynamics(x, U[k])
            k2 = plant.dynamics(x + 0.5 * dt * k1, U_half[k])
            k3 = plant.dynamics(x + 0.5 * dt * k2, U_half[k])
            k4 = plant.dynamics(x + dt * k3, U[k + 1])
            x = x + dt / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
            worst = max(worst, float(np.linalg.norm(x[:2] - x_d[k + 1, :2])))
        if bound is not None:
            assert worst < bound, worst
        else:
            assert worst > 0.5, worst   # the drag matters on this reference: metres off without it


@pytest.mark.parametrize("dt", [2e-3, 1e-3])
def test_the_loop_grids_track_open_loop_to_the_hold_error(dt):
    """The loop's own grids (make_grids: lifted X_d, U_ff) and x0 (lifted), the input held over each step.

    The loop holds u = U_ff[k] over step k (zero-order hold), as both engines do, which delays the input by
    dt/2 on average: the position lags by about (dt/2) |p_d'| — about 0.73 mm at dt = 1 ms on uav3 (|p_d'| up to
    1.45 m/s). So the bound is 0.6 dt * max |p_d'|, and halving dt halves the error (first order: the hold, not the
    model); rk4's own error is 1e-13 (previous test).
    """
    cfg = online_config("plant=double_integrator", "scenario=uav3", "method=no_memory", "progress=false")
    s = online_setup(cfg)
    np.testing.assert_allclose(s.x0, desired_states(s.plant, s.reference, 0.0)[0], atol=1e-12)  # x0 = p_d(0)
    g = make_grids(s.plant, s.reference, s.obstacles, s.params, s.settings, 20.0, dt, np.random.default_rng(0))
    assert g.X_d.shape == g.Xd_dot.shape == (len(g.t), 4) and g.U_ff.shape == (len(g.t), 2)
    np.testing.assert_array_equal(g.U_ff, reference_feedforward(s.plant, s.reference, g.t, s.params))
    x, worst = s.x0.copy(), 0.0
    for k in range(len(g.t) - 1):
        x = integrate(s.plant, x, g.U_ff[k], dt)
        worst = max(worst, float(np.linalg.norm(x[:2] - g.X_d[k + 1, :2])))
    vmax = float(np.linalg.norm(g.X_d[:, 2:], axis=-1).max())
    assert 0.4 * dt * vmax < worst < 0.6 * dt * vmax, (worst, dt * vmax)


def test_a_scenario_position_x0_lifts_at_t0():
    plant = DoubleIntegrator()
    x0 = lifted_x0(plant, REF, np.array([6.0, 2.5]))
    np.testing.assert_allclose(x0, [6.0, 2.5, *REF.velocity(0.0)], rtol=0, atol=0)
    np.testing.assert_array_equal(lifted_x0(plant, REF, np.array([1.0, 2.0, 3.0, 4.0])), [1.0, 2.0, 3.0, 4.0])
    np.testing.assert_array_equal(lifted_x0(PlanarUAV(), REF, np.array([6.0, 2.5])), [6.0, 2.5])


# ------------------------------------------------------------------ runs and their metrics
def test_a_short_online_run_on_the_double_integrator(tmp_path):
    """uav3 for 2 s on the numpy engine without a bank (method=no_memory): complete, tracks, position metrics."""
    cfg = online_config("plant=double_integrator", "scenario=uav3", "scenario.horizon=2", "run.engine=numpy",
                         "method=no_memory", f"store.root={tmp_path}", "progress=false")
    s = online_setup(cfg)
    assert s.x0.shape == (4,) and s.W0.shape == (s.template.d,) and s.Wu0.shape[-1] == 2
    res = s.run(cfg)
    assert res.status == "complete" and res.engine == "numpy"
    assert res.x.shape == (2001, 4) and res.u.shape == (2001, 2) and np.all(np.isfinite(res.x))
    summary = summarise(res, [o.name for o in s.obstacles], cfg.method.hjb_threshold, cfg.scenario.dt,
                        s.plant.position)
    e = res.x - res.x_d
    # rmse and max_error are the position error (m), not the full state's
    assert summary["rmse"] == rmse(e[:, :2]) and summary["rmse"] != rmse(e)
    assert summary["max_error"] == float(np.max(np.linalg.norm(e[:, :2], axis=-1)))
    # the LQR start tracks; the look-ahead barrier already turns it a little from uav1 (1.6 cm RMSE when written)
    assert summary["rmse"] < 0.05 and summary["collisions"] == 0


def test_an_online_run_refuses_a_bank_of_the_planar_uav(trained):
    cfg = online_config("plant=double_integrator", "scenario=uav3", "scenario.horizon=2", "run.engine=numpy",
                         f"store.root={trained.root}", "progress=false")
    # exit 3 on the command line; the message names each plant by the parameters it reads
    with pytest.raises(ArtifactError, match=r"learned on plant=planar_uav \(wind=\[0.0, 0.0\]\), this run uses "
                                            r"plant=double_integrator \(drag=0.3, lookahead=0.5\);"):
        online_setup(cfg)


def test_check_config_takes_the_double_integrator_on_uav3(ws):
    """The scenario file stays position-based: its waypoints and x0 (metres) lift to the 4-state plant."""
    proc = ws.run("check-config", "online-run", "plant=double_integrator", "scenario=uav3")
    assert proc.returncode == 0, proc.stderr
    assert "drag: 0.3" in proc.stdout
    bad = ws.run("check-config", "online-run", "plant=double_integrator", "scenario=uav3", "plant.drag=-1")
    assert bad.returncode == 2 and "plant.drag=-1" in bad.stderr and ">= 0" in bad.stderr, bad.stderr


@pytest.mark.slow
def test_online_run_on_the_double_integrator_from_the_command_line(ws, trained):
    """On the planar UAV's bank: refused in one line, exit 3; without a bank (method=no_memory): a complete run."""
    args = ("online-run", "plant=double_integrator", "scenario=uav3", "scenario.horizon=2", "run.engine=numpy",
            "progress=false")
    shutil.copytree(trained.root / "bank", ws.root / "bank")   # the shared store is read-only
    refused = ws.run(*args, "method=alsl")
    assert refused.returncode == 3, refused.stderr
    assert "learned on plant=planar_uav" in refused.stderr and "plant=double_integrator (drag=0.3, lookahead=0.5)" in refused.stderr
    done = ws.run(*args, "method=no_memory", "run.name=di")
    assert done.returncode == 0, done.stderr
    summary = json.loads((ws.root / "online" / "di" / "summary.json").read_text())
    assert summary["status"] == "complete" and summary["rmse"] < 0.05 and summary["x0"] == [6.5, 3.0,
                                                                                           *REF.velocity(0.0)]
