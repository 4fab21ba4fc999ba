"""Tests of alsl_cli.engine.train: Gauss-Newton on the HJB residual (Eq. 15) against known optima, the Eq. 16 batch law,
and the seeded randomisation of training obstacles."""

from types import SimpleNamespace

import numpy as np
import pytest
from scipy.linalg import solve_continuous_are

from alsl_cli.engine.train import _terms, randomised_obstacles, train_batch
from alsl_cli.model.barrier import BarrierParams, barrier
from alsl_cli.model.basis import Context, make_basis
from alsl_cli.model.critic import critic_gradient, hjb_terms
from alsl_cli.model.obstacles import Box, Disk, DriftSine, Obstacle, Static, Waypoints
from alsl_cli.model.params import LearningParams
from alsl_cli.model.plants import VL2010, Linear
from alsl_cli.model.reference import Reference

W_STAR = np.array([0.5, 0.0, 1.0])   # Vamvoudakis-Lewis: V* = x1^2/2 + x2^2
BASIS = make_basis("error", 2, 2, 2)


def _params(Q, R, norm_power=1.0):
    R = np.atleast_2d(R)
    return LearningParams(np.asarray(Q, float), R, np.linalg.inv(R), 1.0, 1.0, norm_power, np.array([], int),
                          np.array([]), True, 5.0, True, 0, 0.0, 0.0, BarrierParams())


def _gn(plant, W0, Q, R, restarts=20, states=400, B=4, seed=0):
    return train_batch("gauss_newton", BASIS, plant, Reference(None, plant.n), None, 0.5, np.asarray(W0, float),
                       _params(Q, R), np.inf, states, B, [-1.0, -1.0], [1.0, 1.0], 1.0, 1e-8, 200, 64,
                       np.random.default_rng(seed), restarts=restarts)


def test_gauss_newton_vl2010_from_ones():
    res = _gn(VL2010(), np.ones(3), np.eye(2), 1.0)
    np.testing.assert_allclose(res.W, W_STAR, rtol=0, atol=1e-6)
    assert res.stop == "threshold"
    assert res.residual[-1] < 1e-8 < res.residual[0]
    assert res.samples.shape == (4, 3)
    np.testing.assert_allclose(res.samples, np.tile(W_STAR, (4, 1)), atol=1e-6)   # every bootstrap resample
    assert res.Wu.shape == (2, 1) and res.probe.x.shape == (64, 2)


def test_gauss_newton_vl2010_from_zero_spurious_minimum_and_restarts():
    # From W = 0 without restarts Gauss-Newton stops in a spurious local minimum of E, not a zero of e_HJB:
    # with these 400 samples (seed 0, e in [-1, 1]^2) W ~ [0.415, -0.723, -0.045] (a feasibility study before
    # alsl saw [0.398, -0.738, -0.040] on its own samples); V = W^T phi is indefinite there (W_3 < 0).
    res = _gn(VL2010(), np.zeros(3), np.eye(2), 1.0, restarts=0)
    assert res.stop != "threshold"
    assert np.linalg.norm(res.W - W_STAR) > 0.5
    np.testing.assert_allclose(res.W, [0.415, -0.723, -0.045], atol=0.02)
    assert res.residual[-1] > 1e-4
    assert res.diagnostics["restarts"] == 0
    # restarts (accepted only when V > 0 at every sample) reach the optimum
    res = _gn(VL2010(), np.zeros(3), np.eye(2), 1.0, restarts=20)
    np.testing.assert_allclose(res.W, W_STAR, rtol=0, atol=1e-6)
    assert res.stop == "threshold"
    assert 1 <= res.diagnostics["restarts"] <= 20


@pytest.mark.parametrize("A,B,Q,R", [
    (np.array([[0.0, 1.0], [-1.0, -2.0]]), np.array([[0.0], [1.0]]), np.diag([2.0, 1.0]), np.array([[0.5]])),
    (np.array([[0.5, 1.0], [0.0, 0.3]]), np.array([[0.0], [1.0]]), np.diag([2.0, 1.0]), np.array([[0.7]])),
    (np.array([[0.0, 1.0], [2.0, -1.0]]), np.array([[1.0, 0.0], [0.5, 1.0]]), np.diag([1.0, 3.0]),
     np.array([[0.7, 0.1], [0.1, 1.2]])),
], ids=["stable", "unstable", "two_inputs"])
def test_gauss_newton_linear_matches_riccati(A, B, Q, R):
    P = solve_continuous_are(A, B, Q, R)
    res = _gn(Linear(A, B), np.zeros(3), Q, R)
    # the cross monomial e1 e2 carries 2 P_12
    np.testing.assert_allclose(res.W, [P[0, 0], 2 * P[0, 1], P[1, 1]], rtol=1e-6)
    assert res.stop == "threshold"


def test_gradient_law_matches_manual_eq16_iterations():
    plant, P = VL2010(), _params(np.eye(2), 1.0, norm_power=2.0)
    W0, rate, iters, states = np.ones(3), 0.5, 5, 50
    res = train_batch("gradient", BASIS, plant, Reference(None, 2), None, 0.5, W0, P, np.inf, states, 2,
                      [-1.0, -1.0], [1.0, 1.0], rate, 1e-12, iters, 10, np.random.default_rng(3))
    # replay: the same draws, then W <- W - rate mean_k sigma_k e_k / (1 + |sigma_k|^2)^k
    rng = np.random.default_rng(3)
    rng.uniform(0.0, 1.0, states)
    err = rng.uniform([-1.0, -1.0], [1.0, 1.0], (states, 2))
    z = np.full((states, 2), 1e3)
    ctx = Context(err, np.zeros_like(err), np.zeros_like(err), z, np.zeros_like(z))
    terms = hjb_terms(BASIS, plant, ctx, np.eye(2), np.eye(1), np.zeros((states, 1)), 0.0)
    W = W0.copy()
    for _ in range(iters):
        W = W - rate * critic_gradient(W, terms, 2.0)[0].mean(axis=0)
    np.testing.assert_allclose(res.W, W, rtol=1e-12)
    assert res.stop == "cap" and len(res.residual) == iters
    # at the optimum the residual is below the threshold at once
    res = train_batch("gradient", BASIS, plant, Reference(None, 2), None, 0.5, W_STAR, P, np.inf, states, 2,
                      [-1.0, -1.0], [1.0, 1.0], rate, 1e-12, iters, 10, np.random.default_rng(3))
    assert res.stop == "threshold" and len(res.residual) == 1
    np.testing.assert_array_equal(res.W, W_STAR)


def test_terms_barrier_uses_position_components():
    """The running cost's barrier sees the plant's position components, also when n > 2."""
    plant = Linear(-np.eye(3), np.eye(3))
    basis = make_basis("error_barrier", 3, 2, 2, Disk(0.5), 0.5, BarrierParams())
    ob = Obstacle("o", "static", Disk(0.5), Static(np.array([1.0, 0.5])))
    rng = np.random.default_rng(0)
    x = rng.uniform(-1, 1, (6, 3))
    z = np.tile([1.0, 0.5], (6, 1))
    ctx = Context(x, np.zeros_like(x), np.zeros_like(x), z, np.zeros_like(z))
    P = _params(np.eye(3), np.eye(3))
    terms = _terms(basis, plant, P, ctx, ob, 0.5)
    h = barrier(x[:, :2] - z, Disk(0.5), 0.5, P.barrier)[0]
    np.testing.assert_allclose(terms.r0, np.sum(x * x, axis=1) + h, rtol=1e-14)
    assert np.all(h > 0)


RND = SimpleNamespace(speed_scale=(0.8, 1.2), phase=(0.0, 2 * np.pi), position_jitter=0.3)
OBSTACLES = [
    Obstacle("uav", "dynamic", Disk(0.5), DriftSine(np.array([10.0, 3.0]), np.array([-0.5, 0.03]),
                                                   np.array([0.0, 3.0]), np.array([0.0, 0.3]), np.zeros(2))),
    Obstacle("box", "static", Box(1.5, 2.5), Static(np.array([11.5, 9.5]))),
    Obstacle("wp", "dynamic", Disk(0.5), Waypoints(np.array([[0.0, 1.0, 2.0], [5.0, 3.0, 1.0], [9.0, 4.0, 4.0]]))),
]


def _signature(obs):
    """Every randomised parameter of the obstacles' motions, flattened."""
    fields = {DriftSine: ("start", "velocity", "phase"), Static: ("position",), Waypoints: ("points",)}
    return np.concatenate([np.ravel(getattr(o.motion, f)) for o in obs for f in fields[type(o.motion)]])


@pytest.mark.parametrize("ob", OBSTACLES, ids=[o.name for o in OBSTACLES])
def test_randomised_obstacles_seeded(ob):
    before = _signature([ob])
    a = randomised_obstacles(ob, 5, RND, np.random.default_rng(11))
    b = randomised_obstacles(ob, 5, RND, np.random.default_rng(11))
    c = randomised_obstacles(ob, 5, RND, np.random.default_rng(12))
    assert len(a) == 5
    np.testing.assert_array_equal(_signature(a), _signature(b))
    assert not np.allclose(_signature(a), _signature(c))
    np.testing.assert_array_equal(_signature([ob]), before)        # the task obstacle is not mutated
    assert len({tuple(_signature([o])) for o in a}) == 5           # the copies differ from each other
    for o in a:
        assert o.name == ob.name and o.kind == ob.kind and o.shape == ob.shape and type(o.motion) is type(ob.motion)
        if isinstance(o.motion, DriftSine):
            scale = o.motion.velocity / ob.motion.velocity
            assert scale[0] == pytest.approx(scale[1]) and 0.8 <= scale[0] <= 1.2
            np.testing.assert_array_equal(o.motion.amplitude, ob.motion.amplitude)
            shift = o.motion.phase - ob.motion.phase
            assert shift[0] == shift[1] and 0.0 <= shift[0] <= 2 * np.pi
    if isinstance(ob.motion, DriftSine):   # each of speed, phase and position is really randomised
        for f in ("start", "velocity", "phase"):
            assert len({tuple(np.ravel(getattr(o.motion, f))) for o in a}) == 5, f


def test_randomised_obstacles_zero_spread_is_identity():
    rnd = SimpleNamespace(speed_scale=(1.0, 1.0), phase=(0.0, 0.0), position_jitter=0.0)
    for ob in OBSTACLES:
        out = randomised_obstacles(ob, 3, rnd, np.random.default_rng(0))
        t = np.linspace(0, 9, 7)
        for o in out:
            np.testing.assert_allclose(o.motion.position_at(t), ob.motion.position_at(t))


def _task_model():
    from conftest import CONF
    from hydra import compose, initialize_config_dir
    from omegaconf import OmegaConf

    from alsl_cli.pipeline.config import OfflineConfig, validate
    from alsl_cli.pipeline.stages import TaskModel

    with initialize_config_dir(config_dir=str(CONF), version_base="1.3"):
        cfg = compose("offline_train", overrides=["task=task01", "task.horizon=2.0", "task.dt=0.01"])
    data = OmegaConf.to_container(cfg, resolve=True)
    data.pop("hydra", None)
    return TaskModel(validate(data, OfflineConfig))


@pytest.mark.parametrize("engine", ["numba", "numpy"])
def test_frozen_weight_test_costs(engine):
    """Paired episodes: a frozen critic equal to the learning run's start with a zero critic rate is the same
    run (equal costs); the same seed gives the same episodes; costs are positive and finite; engines agree."""
    from dataclasses import replace

    from alsl_cli.engine.train import episode_costs

    m = _task_model()
    W0 = np.array([0.6, 0.0, 0.6, 1.0])
    rnd = m.cfg.task.randomize
    args = (m.basis, m.plant, m.reference, m.obstacle, m.agent_radius)
    frozen = replace(m.params, critic_rate=0.0)
    a = episode_costs(*args, {"init": W0, "other": W0 * 1.5}, W0, frozen, 2.0, 0.01, 3, rnd, 4, engine)
    np.testing.assert_array_equal(a["init"], a["learning"])
    assert a["init"].shape == (3,) and np.all(np.isfinite(a["init"])) and np.all(a["init"] > 0)
    assert not np.allclose(a["other"], a["init"])
    b = episode_costs(*args, {"init": W0}, W0, m.params, 2.0, 0.01, 3, rnd, 4, engine)
    np.testing.assert_array_equal(b["init"], a["init"])            # seeded: the same episodes
    assert not np.allclose(b["learning"], b["init"])               # ... and the critic did learn
    other = episode_costs(*args, {"init": W0}, W0, m.params, 2.0, 0.01, 3, rnd, 4,
                          "numpy" if engine == "numba" else "numba")
    np.testing.assert_allclose(other["learning"], b["learning"], rtol=1e-9)


def test_extrapolation_leads_are_drawn_only_when_asked_for():
    """ahead = 0 draws no time offsets (the error and position draws are what they were); ahead > 0 draws step
    offsets uniform over [0, ahead / dt]."""
    from dataclasses import replace

    from alsl_cli.engine.step import extrapolation_draws

    P = replace(_params(np.eye(2), np.eye(2)), spread_error=0.5, spread_position=1.0)
    a, b = np.random.default_rng(1), np.random.default_rng(1)
    de, dp, lead = extrapolation_draws(a, P, (50, 3, 2), 0.01)
    assert not lead.any() and lead.shape == (50, 3)
    np.testing.assert_array_equal(de, b.normal(0.0, 0.5, (50, 3, 2)))
    np.testing.assert_array_equal(dp, b.normal(0.0, 1.0, (50, 3, 2)))
    assert a.random() == b.random()
    _, _, lead = extrapolation_draws(np.random.default_rng(1), replace(P, ahead=0.5), (4000, 3, 2), 0.01)
    assert lead.min() == 0 and lead.max() == 50 and abs(lead.mean() - 25) < 1.0
