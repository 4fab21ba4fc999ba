"""The compiled online loop (alsl_cli.engine.kernel) against its numpy reference (THEORY.md §7 step, same events).

Both engines run the same precomputed grids; they must agree to 1e-9 on every recorded array and make the same
task switches and selections, over the scenario files, bases, plants and switches the kernel supports.
"""

from __future__ import annotations

import numpy as np
import pytest
from conftest import CONF, EXAMPLES, online_config
from hydra import compose, initialize_config_dir
from omegaconf import OmegaConf

from alsl_cli.pipeline.config import OnlineConfig, validate
from alsl_cli.pipeline.stages import online_setup

ARRAYS = ("x", "u", "e_hjb", "barrier", "clearance", "critic_weights", "obstacle_positions")


def _both(cfg: OnlineConfig):
    setup = online_setup(cfg)
    return setup.run(cfg, engine="numba"), setup.run(cfg, engine="numpy")


def _assert_agree(fast, ref, tol=1e-9):
    assert fast.engine == "numba" and ref.engine == "numpy"
    assert fast.status == ref.status
    for key in ARRAYS:
        a, b = getattr(fast, key), getattr(ref, key)
        assert a.shape == b.shape, key
        scale = max(1.0, float(np.nanmax(np.abs(b))))
        assert np.nanmax(np.abs(a - b)) <= tol * scale, key
        assert np.array_equal(np.isnan(a), np.isnan(b)), key
    assert np.array_equal(fast.infeasible, ref.infeasible)
    assert [(r.obstacle, r.start, r.end, r.selected, r.recalled_same) for r in fast.tasks] == [
        (r.obstacle, r.start, r.end, r.selected, r.recalled_same) for r in ref.tasks]
    for nf, nr in zip(fast.new_bank, ref.new_bank, strict=True):
        np.testing.assert_allclose(nf.fisher, nr.fisher, rtol=1e-8, atol=1e-12)


@pytest.mark.parametrize("overrides", [
    # the paper's scenario with the default bank: detection, selection and consolidation all happen
    ("scenario=uav3", "scenario.horizon=9.0", "scenario.dt=0.008"),
    ("scenario=crossing4", "scenario.horizon=10.0", "scenario.dt=0.008", "method=no_memory"),
    ("scenario.horizon=9.0", "scenario.dt=0.008", "method=ewc_random", "selection=paper"),
    # a perturbed seed; the controls on the repeated-task scenario (online tasks recalled)
    ("scenario.horizon=9.0", "scenario.dt=0.008", "seed=2", "method=alsl_bank"),
    ("scenario=repeat_ab", "scenario.horizon=16.0", "scenario.dt=0.008", "method=ewc_exact"),
    # the CBF-QP filter on the nominal controller and on alsl's learned control
    ("scenario.horizon=9.0", "scenario.dt=0.008", "method=cbf_qp"),
    ("scenario=crossing4", "scenario.horizon=10.0", "scenario.dt=0.008", "method=alsl_shielded",
     "method.cbf_margin=0.4", "method.cbf_gamma=1.0"),
    # extrapolation draws, the paper-literal basis and normalisation, an explicit consolidation step
    ("scenario.horizon=4.0", "scenario.dt=0.008", "critic.extrapolation.count=3", "critic.norm_power=1.0",
     "method.semi_implicit=false"),
    # the critic in each task's encounter frame, with extrapolation (the frame turns at every switch)
    ("scenario.horizon=9.0", "scenario.dt=0.008", "critic.frame=encounter", "critic.extrapolation.count=2"),
    # extrapolation over the coming encounter (states on the reference up to 1.5 s later)
    ("scenario.horizon=6.0", "scenario.dt=0.008", "critic.extrapolation.count=4", "critic.extrapolation.ahead=1.5"),
    ("scenario.horizon=3.0", "scenario.dt=0.002", "critic.basis=poly_relpos", "basis.min_degree=1",
     "critic.floor_barrier=null", "method=no_memory"),
    # scheduled switching, a critic reset at each task, wind on the plant, a box-only exponent
    ("scenario.horizon=8.0", "scenario.dt=0.008", "tasks.switch=schedule",
     "tasks.schedule=[[0.0,building],[3.0,uav2]]", "critic.reset_per_task=true", "plant.wind=[0.2,-0.1]",
     "barrier.box_p=5.5", "method=no_memory"),
])
def test_numba_matches_numpy_reference(trained, overrides):
    cfg = online_config(*overrides, f"store.root={trained.root}", "progress=false")
    fast, ref = _both(cfg)
    assert fast.status == "complete" and len(fast.tasks) >= 1
    _assert_agree(fast, ref)


# the double integrator (THEORY.md §12): the look-ahead barrier in the critic, the PD nominal law and the higher-order CBF
# filter, on scenarios with static, drifting and (gauntlet) waypoint-moving obstacles; no bank of this plant here
DI = ("plant=double_integrator", "scenario.dt=0.008", "progress=false")


@pytest.mark.parametrize("overrides", [
    ("scenario=uav3", "scenario.horizon=8.0", "method=no_memory", "critic.extrapolation.count=2"),
    pytest.param(("scenario=crossing4", "scenario.horizon=8.0", "method=cbf_qp"), marks=pytest.mark.slow),
    pytest.param(("scenario=gauntlet", "scenario.horizon=8.0", "method=alsl_shielded", "method.consolidation=none",
                  "critic.extrapolation.count=2", "critic.extrapolation.ahead=1.0"), marks=pytest.mark.slow),
    ("scenario=uav3", "scenario.horizon=8.0", "method=nominal", "plant.drag=0.8", "plant.lookahead=0.2"),
])
def test_numba_matches_numpy_on_the_double_integrator(overrides):
    cfg = online_config(*DI, *overrides)
    fast, ref = _both(cfg)
    assert fast.x.shape[1] == 4 and len(fast.tasks) >= 1
    _assert_agree(fast, ref)


def test_selection_and_consolidation_happen_in_the_compared_run(trained):
    cfg = online_config("scenario.horizon=9.0", "scenario.dt=0.004", f"store.root={trained.root}")
    fast, _ = _both(cfg)
    assert len(fast.tasks) == 2 and all(r.selected for r in fast.tasks)
    assert fast.new_bank[0].name == "online01"


def test_linear_plant_runs_in_the_kernel():
    # a stable 2-state linear plant whose whole state is the position: RK4 path of the kernel
    cfg = online_config("plant=linear", "plant.A=[[-0.1,0.0],[0.0,-0.2]]", "plant.B=[[1.0,0.0],[0.0,1.0]]",
                  "scenario.horizon=2.0", "scenario.dt=0.002", "method=no_memory")
    fast, ref = _both(cfg)
    _assert_agree(fast, ref)


def test_divergence_is_the_same_event_in_both_engines():
    cfg = online_config("scenario.horizon=3.0", "scenario.dt=0.01", "method=no_memory", "method.critic_rate=1e6",
                  "critic.floor_error=null", "critic.floor_barrier=null", "control.max=1e9")
    fast, ref = _both(cfg)
    assert fast.status == ref.status == "diverged"
    assert len(fast.t) == len(ref.t) < 301


def test_numba_runs_are_bitwise_repeatable():
    cfg = online_config("scenario.horizon=2.0", "scenario.dt=0.002", "method=no_memory", "critic.extrapolation.count=2")
    setup = online_setup(cfg)
    a, b = setup.run(cfg), setup.run(cfg)
    for key in ARRAYS:
        assert np.array_equal(getattr(a, key), getattr(b, key), equal_nan=True), key


def _offline(*overrides):
    from alsl_cli.pipeline.config import OfflineConfig

    with initialize_config_dir(config_dir=str(CONF), version_base="1.3"):
        cfg = compose("offline_train", overrides=list(overrides))
    data = OmegaConf.to_container(cfg, resolve=True)
    data.pop("hydra", None)
    return validate(data, OfflineConfig)


@pytest.mark.parametrize("task", ["task02", "task09"])
@pytest.mark.parametrize("extra", [(), ("critic.extrapolation.count=2",),
                                   ("critic.extrapolation.count=2", "critic.extrapolation.ahead=1.0",
                                    "critic.frame=encounter"),
                                   ("plant=double_integrator", "critic.extrapolation.count=2")])
def test_training_episodes_kernel_matches_batched_numpy(tmp_path, task, extra):
    from alsl_cli.pipeline.artifacts import read_artifact
    from alsl_cli.pipeline.stages import offline_train

    arts = {}
    for engine in ("numba", "numpy"):
        cfg = _offline(f"task={task}", "task.horizon=2.0", "task.dt=0.004", "offline.samples=5",
                       f"offline.engine={engine}", f"store.root={tmp_path / engine}", *extra)
        arts[engine] = read_artifact(offline_train(cfg, [], "x: 1").path, "alsl.task")
    for key in ("critic/samples", "critic/weights", "actor/weights", "train/residual", "probe/states",
                "train/min_clearance", "train/collisions"):
        np.testing.assert_allclose(arts["numba"][key], arts["numpy"][key], rtol=1e-9, atol=1e-12, err_msg=key)
    assert arts["numba"].attrs["stop_reason"] == arts["numpy"].attrs["stop_reason"]


def test_numpy_reference_runs_are_bitwise_repeatable():
    cfg = online_config("scenario.horizon=0.5", "scenario.dt=0.005", "method=no_memory", "critic.extrapolation.count=2")
    setup = online_setup(cfg)
    a, b = setup.run(cfg, engine="numpy"), setup.run(cfg, engine="numpy")
    for key in ARRAYS:
        assert np.array_equal(getattr(a, key), getattr(b, key), equal_nan=True), key


@pytest.mark.parametrize("scenario", sorted(p.stem for p in (CONF / "scenario").glob("*.yaml")))
def test_every_registered_scenario_runs_deterministically(scenario):
    """Every scenario file composes, validates and runs; twice gives identical numbers (both engines agree)."""
    cfg = online_config(f"scenario={scenario}", "scenario.horizon=2.0", "scenario.dt=0.005", "method=no_memory")
    setup = online_setup(cfg)
    a, b = setup.run(cfg), setup.run(cfg)
    assert a.status == "complete"
    for key in ARRAYS:
        assert np.array_equal(getattr(a, key), getattr(b, key), equal_nan=True), key
    _assert_agree(a, setup.run(cfg, engine="numpy"))


@pytest.mark.parametrize("engine", ["numpy", "numba"])
def test_a_batch_of_episodes_is_each_episode_alone(engine):
    """The batch axis keeps episodes apart: each of B batched episodes is that episode run on its own (no
    extrapolation, whose draws depend on B; threshold 0, so the batch residual never stops them)."""
    from alsl_cli.engine.episodes import run_episodes
    from alsl_cli.engine.step import fit_initial_actor, sample_contexts
    from alsl_cli.engine.train import randomised_obstacles
    from alsl_cli.pipeline import build
    from alsl_cli.pipeline.stages import TaskModel

    cfg = _offline("task=task02", "task.horizon=1.0", "task.dt=0.01")
    m = TaskModel(cfg)
    rng = np.random.default_rng(5)
    obstacles = randomised_obstacles(m.obstacle, 3, cfg.task.randomize, rng)
    x0 = m.reference.position(0.0) + rng.normal(0.0, 0.3, (3, m.plant.n))
    W0 = build.initial_critic(cfg, m.plant, m.basis, m.params, m.reference.position(0.0))
    ctx = sample_contexts(m.reference, m.obstacle, np.linspace(0, 1.0, 50), rng.uniform(-1, 1, (50, m.plant.n)))
    Wu0 = fit_initial_actor(m.basis, m.plant, W0, ctx, m.params)
    run = lambda obs, x: run_episodes(m.basis, m.plant, m.reference, obs, m.agent_radius, x, W0, Wu0,  # noqa: E731
                                      m.params, 1.0, 0.01, 0.0, 8, np.random.default_rng(0), engine=engine)
    batch = run(obstacles, x0)
    assert batch.stop == "cap"
    for b in range(3):
        alone = run(obstacles[b:b + 1], x0[b:b + 1])
        for key in ("W", "Wu", "min_clearance", "collisions", "cost"):
            np.testing.assert_allclose(getattr(batch, key)[b], getattr(alone, key)[0], rtol=1e-12, atol=1e-12,
                                       err_msg=key)


def test_a_batch_runs_one_scheduled_task_only():
    from dataclasses import replace

    from alsl_cli.engine.numba_engine import make_engine
    from alsl_cli.engine.state import S_TRAIN, Grids

    cfg = online_config("scenario.horizon=1.0", "scenario.dt=0.01", "method=no_memory")
    s = online_setup(cfg)
    T, B, n = 5, 2, s.plant.n
    g = Grids(np.arange(T) * 0.01, np.zeros((T, n)), np.zeros((T, n)), np.zeros((T, s.plant.m)),
              np.zeros((T, 1, B, 2)), np.zeros((T, 1, B, 2)), np.zeros((T, 1, B, 2)), np.zeros((T, 0, B, n)),
              np.zeros((T, 0, B, n)),
              np.zeros((T, 0), dtype=np.int64), np.zeros(T, dtype=np.int64))
    assert g.batch == (B,)
    # proximity switching; a schedule, but selecting; a schedule, but filtering the control
    for S, consolidate in ((s.settings, False), (S_TRAIN, True), (replace(S_TRAIN, shield=True), False)):
        for engine in ("numpy", "numba"):
            with pytest.raises(ValueError, match="one scheduled task"):
                make_engine(engine, s.template, s.plant, s.obstacles[:1], s.agent_radius, s.params, S, g, 0.01,
                            consolidate, 0)


def test_the_kernel_takes_only_the_shapes_it_has_branches_for():
    """A shape added without a kernel branch runs on the numpy engine (its code would otherwise read as a box)."""
    from dataclasses import dataclass
    from types import SimpleNamespace
    from typing import ClassVar

    from alsl_cli.engine.numba_engine import NumbaEngine
    from alsl_cli.model.plants import PlanarUAV
    from alsl_cli.model.shapes import SHAPES, Box, Disk, Shape

    plant = PlanarUAV()
    assert NumbaEngine.supports(plant, [SimpleNamespace(shape=Disk(1.0)), SimpleNamespace(shape=Box(1.0, 2.0))])

    @dataclass(frozen=True)
    class Triangle(Shape):
        side: float
        type: ClassVar[str] = "triangle_test"
        kernel_code: ClassVar[int] = 7

    try:
        assert not NumbaEngine.supports(plant, [SimpleNamespace(shape=Disk(1.0)), SimpleNamespace(shape=Triangle(1))])
    finally:
        del SHAPES["triangle_test"]


class _Typed(Exception):
    """Raised by a stand-in kernel with the numba types of the arguments it was called with."""


@pytest.mark.parametrize("method", ["no_memory", "cbf_qp"])
def test_every_plant_calls_the_kernel_with_one_signature(monkeypatch, method):
    """One compiled kernel serves every plant: a plant whose arrays differ only in a flag (the planar UAV's input
    matrix was read-only) is another signature, and numba compiles the whole kernel again for it (10-18 s)."""
    import numba

    from alsl_cli.engine import kernel

    def typed(*args):
        raise _Typed(tuple(numba.typeof(a) for a in args))

    monkeypatch.setattr(kernel, "advance", typed)
    monkeypatch.syspath_prepend(str(EXAMPLES))
    plants = {"planar_uav": (), "double_integrator": ("plant=double_integrator",), "unicycle": ("plant=unicycle",),
              "linear": ("plant=linear", "plant.A=[[-0.1,0.0],[0.0,-0.2]]", "plant.B=[[1.0,0.0],[0.5,1.0]]"),
              "user": ("plant=custom", "plant.target=lagged_vehicle:LaggedVehicle")}
    seen = {}
    for name, overrides in plants.items():
        cfg = online_config(*overrides, f"method={method}", "scenario.horizon=0.1", "scenario.dt=0.01")
        with pytest.raises(_Typed) as got:
            online_setup(cfg).run(cfg, engine="numba")
        seen[name] = got.value.args[0]
    first = seen["planar_uav"]
    for name, types in seen.items():
        assert types == first, f"{name}: " + "; ".join(f"argument {i}: {a} != {b}" for i, (a, b) in
                                                        enumerate(zip(types, first, strict=True)) if a != b)


@pytest.mark.parametrize("plant", ["planar_uav", "double_integrator", "unicycle"])
def test_the_eigenvalue_floor_is_the_same_in_both_engines_and_keeps_p_positive_definite(plant):
    """critic.floor_form=eigen: the quadratic error weights' matrix P stays at eigenvalues >= floor_error (0.5)
    from the first update on (recorded weights are before each step's update: row 0 is the start), in both
    engines alike; with the diagonal floors it does not (the double integrator's and the unicycle's P turn
    indefinite, the planar UAV's falls below 0.5)."""
    from alsl_cli.model.critic import quadratic_block

    common = (f"plant={plant}", "scenario=uav3", "scenario.horizon=8.0", "scenario.dt=0.008", "method=no_memory",
              "run.record_every=1", "progress=false")
    cfg = online_config(*common, "critic.floor_form=eigen")
    setup = online_setup(cfg)
    quad = setup.params.quad
    n = setup.plant.n
    assert len(quad) == n * (n + 1) // 2 and not set(quad[:, 0]) & set(setup.params.floor_idx)
    fast, ref = _both(cfg)
    _assert_agree(fast, ref)
    low = np.linalg.eigvalsh(quadratic_block(fast.critic_weights[1:], quad)).min(axis=-1)
    assert low.min() >= 0.5 - 1e-9
    diagonal = online_config(*common, "critic.floor_form=diagonal")   # the unicycle's plant file sets eigen
    plain = online_setup(diagonal).run(diagonal)
    assert np.linalg.eigvalsh(quadratic_block(plain.critic_weights[1:], quad)).min() < 0.5 - 1e-3
