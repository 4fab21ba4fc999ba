"""Every config composition through Hydra's compose API, validated by the pydantic models of alsl_cli.pipeline.config."""

from __future__ import annotations

import copy
import itertools

import pytest
from conftest import CONF, TASKS
from hydra import compose, initialize_config_dir
from omegaconf import OmegaConf

from alsl_cli.model.plants import PLANTS as REGISTERED_PLANTS
from alsl_cli.pipeline import config as schema
from alsl_cli.pipeline.config import BankConfig, OfflineConfig, OnlineConfig, ReportConfig, validate
from alsl_cli.pipeline.errors import ConfigError

pytestmark = pytest.mark.kernel_free   # never runs the numba kernel: need not wait for it


def options(group: str) -> list[str]:
    return sorted(p.stem for p in (CONF / group).glob("*.yaml") if not p.stem.startswith("_"))  # _base: a block


PLANTS = options("plant")
COSTS = options("cost")
TASK_FILES = options("task")
SCENARIOS = options("scenario")
METHODS = options("method")
BANKS = options("bank")
# plants with a 2-D position an online run can steer: the registry's vehicles, and custom (the UAV by its path)
PLANAR = (*(name for name, cls in REGISTERED_PLANTS.items() if cls.vehicle), "custom")


def plant_choice(plant: str) -> list[str]:
    """The overrides that choose a plant (plant=custom needs its class: here the planar UAV through its path)."""
    return [f"plant={plant}", *(["plant.target=alsl_cli.model.plants:PlanarUAV"] if plant == "custom" else [])]


@pytest.fixture(scope="module")
def hydra_ctx():
    with initialize_config_dir(config_dir=str(CONF), version_base="1.3"):
        yield


def composed(name: str, overrides=()) -> dict:
    """The resolved container of a primary config, without the hydra node."""
    cfg = compose(config_name=name, overrides=list(overrides))
    data = OmegaConf.to_container(cfg, resolve=True)
    assert "hydra" not in data or isinstance(data["hydra"], dict)
    data.pop("hydra", None)
    return data


# ------------------------------------------------------------------ the option lists themselves
def test_the_global_methods_are_found():
    assert GLOBAL_METHODS == ["reset"]   # the only method file that sets keys outside `method` (critic.reset_per_task)


def test_config_groups_hold_the_expected_options():
    assert set(TASKS) | {"vl2010", "lqr"} <= set(TASK_FILES)
    assert {"eq29", "planar_uav", "linear", "vl2010"} <= set(PLANTS)
    assert "uav3" in SCENARIOS
    assert {"alsl", "no_memory"} <= set(METHODS)
    assert "default" in BANKS
    assert "paper" in COSTS
    for primary in ("offline_train", "build_task_bank", "online_run", "report", "common"):
        assert (CONF / f"{primary}.yaml").is_file()


# ------------------------------------------------------------------ every composition validates
@pytest.mark.parametrize("plant,task", list(itertools.product(PLANTS, TASK_FILES)))
def test_offline_train_composes_and_validates(hydra_ctx, plant, task):
    data = composed("offline_train", [*plant_choice(plant), f"task={task}"])
    cfg = validate(data, OfflineConfig)
    assert isinstance(cfg, OfflineConfig)
    assert cfg.plant.name == plant  # a command-line group choice wins over the task's own default
    assert cfg.task.name == task


@pytest.mark.parametrize("cost", COSTS)
def test_offline_train_cost_options(hydra_ctx, cost):
    cfg = validate(composed("offline_train", [f"cost={cost}"]), OfflineConfig)
    assert cfg.cost.name == cost


@pytest.mark.parametrize("task,plant", [("vl2010", "vl2010"), ("lqr", "linear")])
def test_validation_tasks_pick_their_plant_and_cost(hydra_ctx, task, plant):
    cfg = validate(composed("offline_train", [f"task={task}"]), OfflineConfig)
    assert cfg.plant.name == plant
    assert cfg.task.kind == "validation"
    assert (cfg.cost.Q, cfg.cost.R) == (1.0, 1.0)
    assert cfg.offline.method == "gauss_newton"
    assert cfg.critic.basis == "error"


# every method once, and every scenario with alsl and with each _global_ method (reset: a method file that
# sets keys outside `method` must compose with any scenario); every plant and bank once. A method in its own
# package cannot interact with the scenario group, so the full product adds compositions that test nothing new.
GLOBAL_METHODS = [m for m in METHODS if "@package _global_" in (CONF / "method" / f"{m}.yaml").read_text()]
ONLINE_COMBOS = sorted({*(("planar_uav", "uav3", m, "default") for m in METHODS),
                        *(("planar_uav", sc, m, "default") for sc, m in itertools.product(SCENARIOS,
                                                                                          ["alsl", *GLOBAL_METHODS])),
                        *((p, "uav3", "alsl", "default") for p in PLANTS),
                        *(("planar_uav", "uav3", "alsl", b) for b in BANKS)})


@pytest.mark.parametrize("plant,scenario,method,bank", ONLINE_COMBOS)
def test_online_run_composes_and_validates(hydra_ctx, plant, scenario, method, bank):
    data = composed("online_run", [*plant_choice(plant), f"scenario={scenario}", f"method={method}", f"bank={bank}"])
    if plant not in PLANAR:  # one-input / non-positional plants cannot fly a 2-D reference
        with pytest.raises(ConfigError, match="planar vehicle"):
            validate(data, OnlineConfig)
        return
    cfg = validate(data, OnlineConfig)
    assert (cfg.plant.name, cfg.scenario.name, cfg.method.name, cfg.bank.name) == (plant, scenario, method, bank)
    assert cfg.run.name == f"{scenario}-{method}-s0"
    assert cfg.scenario.horizon <= cfg.scenario.reference.waypoints[-1][0]


@pytest.mark.parametrize("cost", COSTS)
def test_online_run_cost_options(hydra_ctx, cost):
    assert validate(composed("online_run", [f"cost={cost}"]), OnlineConfig).cost.name == cost


@pytest.mark.parametrize("bank", BANKS)
def test_build_task_bank_composes_and_validates(hydra_ctx, bank):
    cfg = validate(composed("build_task_bank", [f"bank={bank}"]), BankConfig)
    assert cfg.bank.name == bank
    for task in cfg.bank.tasks:  # every bank task is a task file
        assert task in TASK_FILES


def test_report_composes_and_validates(hydra_ctx):
    with pytest.raises(ConfigError, match="report needs run="):   # as the report stage refuses it
        validate(composed("report"), ReportConfig)
    cfg = validate(composed("report", ["run=somewhere/online/uav3-alsl-s0"]), ReportConfig)
    assert cfg.run == "somewhere/online/uav3-alsl-s0"


# ------------------------------------------------------------------ required keys and defaults
def test_common_keys_and_defaults(hydra_ctx):
    for name, model in (("offline_train", OfflineConfig), ("build_task_bank", BankConfig),
                        ("online_run", OnlineConfig), ("report", ReportConfig)):
        data = composed(name, ["run=somewhere"] if name == "report" else [])
        assert data["store"]["root"] == "runs"
        assert data["seed"] == 0
        assert data["progress"] is True
        assert data["basis"]["min_degree"] == 2 and data["basis"]["max_degree"] == 2
        assert data["critic"]["init"] == "lqr"
        assert "init_weights" in data["critic"]
        cfg = validate(data, model)
        assert cfg.store.root == "runs" and cfg.seed == 0 and cfg.critic.init == "lqr"


def test_offline_keys(hydra_ctx):
    data = composed("offline_train", ["plant=linear"])
    assert data["plant"]["A"] == [[0.0, 1.0], [-1.0, -2.0]]
    assert data["plant"]["B"] == [[0.0], [1.0]]
    assert "Q" in data["cost"] and "R" in data["cost"]
    assert data["offline"]["method"] == "episodes"
    for method in ("gauss_newton", "gradient", "episodes"):
        cfg = validate(composed("offline_train", [f"offline.method={method}"]), OfflineConfig)
        assert cfg.offline.method == method
    for init in ("zeros", "lqr"):
        assert validate(composed("offline_train", [f"critic.init={init}"]), OfflineConfig).critic.init == init
    cfg = validate(composed("offline_train", ["critic.init=given", "critic.init_weights=[1,2,3,4]"]),
                   OfflineConfig)
    assert cfg.critic.init_weights == [1.0, 2.0, 3.0, 4.0]
    with pytest.raises(ConfigError, match="critic.init=given needs critic.init_weights"):
        validate(composed("offline_train", ["critic.init=given"]), OfflineConfig)
    with pytest.raises(ConfigError, match=r"critic\.init='bogus'.*'lqr', 'zeros' or 'given'"):
        validate(composed("offline_train", ["critic.init=bogus"]), OfflineConfig)
    with pytest.raises(ConfigError, match=r"offline\.method='newton'"):
        validate(composed("offline_train", ["offline.method=newton"]), OfflineConfig)


def test_online_keys(hydra_ctx):
    data = composed("online_run")
    sc = data["scenario"]
    assert sc["dt"] > 0 and sc["horizon"] == 20.0
    assert sc["reference"]["waypoints"][0] == [0.0, 6.5, 3.0]
    for key in ("critic_rate", "actor_rate", "lam", "m_sel"):
        assert key in data["method"]
    assert data["bank"]["name"] == "default"
    assert data["run"]["name"] == "uav3-alsl-s0"
    cfg = validate(composed("online_run", ["method=no_memory", "seed=3"]), OnlineConfig)
    assert cfg.run.name == "uav3-no_memory-s3"
    assert cfg.method.consolidation == "none" and cfg.method.lam == 0.0
    assert validate(composed("online_run", ["run.name=mine"]), OnlineConfig).run.name == "mine"


def test_seven_dynamic_and_three_static_tasks(hydra_ctx):
    kinds = {}
    for task in TASKS:
        cfg = validate(composed("offline_train", [f"task={task}"]), OfflineConfig)
        assert cfg.task.kind == cfg.task.obstacle.kind
        assert cfg.task.horizon <= cfg.task.reference.waypoints[-1][0]
        kinds[task] = cfg.task.kind
    assert sum(k == "dynamic" for k in kinds.values()) == 7
    assert sum(k == "static" for k in kinds.values()) == 3
    default_bank = validate(composed("build_task_bank"), BankConfig).bank.tasks
    assert sorted(default_bank) == list(TASKS)


def test_tilde_removal_falls_back_to_the_model_default(hydra_ctx):
    data = composed("online_run", ["~selection.window", "selection.probe=0.7"])
    assert "window" not in data["selection"]
    cfg = validate(data, OnlineConfig)
    assert cfg.selection.window == schema.SelectionConfig.model_fields["window"].default
    assert cfg.selection.probe == 0.7


# ------------------------------------------------------------------ validation errors
@pytest.fixture(scope="module")
def online_data(hydra_ctx):
    return composed("online_run")


@pytest.fixture(scope="module")
def offline_data(hydra_ctx):
    return composed("offline_train", ["plant=linear"])


def _bad(data: dict, **changes) -> dict:
    """A copy with dotted keys (written with __ for dots) set."""
    out = copy.deepcopy(data)
    for dotted, value in changes.items():
        keys = dotted.split("__")
        node = out
        for k in keys[:-1]:
            node = node[k]
        node[keys[-1]] = value
    return out


def _message(data, model) -> str:
    with pytest.raises(ConfigError) as info:
        validate(data, model)
    assert isinstance(info.value, ValueError)
    msg = str(info.value)
    assert "\n" not in msg
    return msg


def test_defaults_validate(online_data, offline_data):
    validate(online_data, OnlineConfig)
    validate(offline_data, OfflineConfig)


def test_many_bad_values_in_one_message(online_data):
    waypoints = copy.deepcopy(online_data["scenario"]["reference"]["waypoints"])
    waypoints[2][0] = 1.0  # t: 0, 4, 1, 11, ...
    data = _bad(online_data, scenario__dt=0.0, method__critic_rate=-1, method__actor_rate=-2.5,
                method__m_sel=0, cost__Q=[[1, 2], [2, 1]], cost__R=-1,
                scenario__reference__waypoints=waypoints, extra_note=1)
    data["method"]["typo_rate"] = 3
    msg = _message(data, OnlineConfig)
    for part in ("scenario.dt=0.0", "greater than 0",
                 "method.critic_rate=-1", "method.actor_rate=-2.5", "greater than or equal to 0",
                 "method.m_sel=0", "greater than or equal to 1",
                 "cost.Q=[[1, 2], [2, 1]]", "Q must be positive definite",
                 "cost.R=-1", "R must be positive definite",
                 "scenario.reference.waypoints=", "waypoint times must be strictly increasing",
                 "extra_note: unknown key", "method.typo_rate: unknown key"):
        assert part in msg, f"{part!r} missing from: {msg}"


def test_horizon_past_last_waypoint_with_other_errors(online_data):
    data = _bad(online_data, scenario__horizon=25.0, cost__Q=-1, method__m_sel=0)
    msg = _message(data, OnlineConfig)
    assert "scenario.horizon (25.0) is past the last reference waypoint time (20.0)" in msg
    assert "cost.Q=-1" in msg and "Q must be positive definite" in msg
    assert "method.m_sel=0" in msg
    # exactly at the last waypoint is fine
    validate(_bad(online_data, scenario__horizon=20.0), OnlineConfig)


def test_dt_not_below_horizon(online_data):
    msg = _message(_bad(online_data, scenario__horizon=0.5, scenario__dt=0.5), OnlineConfig)
    assert "scenario.dt=0.5, scenario.horizon=0.5: horizon / dt = 1 steps; at least 10" in msg


@pytest.mark.parametrize("Q", [[[1, 2], [2, 1]], -1, [1, -1], [[1, 0.5], [0.4, 1]], [[1, 0, 0], [0, 1, 0]]])
def test_cost_q_not_positive_definite(offline_data, Q):
    msg = _message(_bad(offline_data, cost__Q=Q), OfflineConfig)
    assert "cost.Q=" in msg and "Q must be" in msg


@pytest.mark.parametrize("R", [0, -1.5, [[1, 2], [2, 1]]])
def test_cost_r_not_positive_definite(offline_data, R):
    msg = _message(_bad(offline_data, cost__R=R), OfflineConfig)
    assert f"cost.R={R!r}" in msg and "R must be positive definite" in msg


@pytest.mark.parametrize("Q", [2.0, [1.0, 3.0], [[2, 0.5], [0.5, 1]]])
def test_cost_q_positive_definite_passes(offline_data, Q):
    assert validate(_bad(offline_data, cost__Q=Q), OfflineConfig).cost.Q == Q


def test_offline_task_errors_together(offline_data):
    data = _bad(offline_data, task__horizon=7.0, offline__samples=0, basis__max_degree=9, seed=-1)
    msg = _message(_bad(data, offline__method="newton"), OfflineConfig)
    for part in ("task.horizon (7.0) is past the last reference waypoint time (6.0)",
                 "offline.samples=0", "basis.max_degree=9", "seed=-1", "offline.method='newton'"):
        assert part in msg, f"{part!r} missing from: {msg}"


def test_linear_plant_shapes(offline_data):
    msg = _message(_bad(offline_data, plant__B=[[0.0, 1.0]]), OfflineConfig)
    assert "plant.A must be n x n and plant.B n x m" in msg


def test_unknown_nested_key(online_data):
    msg = _message(_bad(online_data, scenario__agent__speed=1.0), OnlineConfig)
    assert msg == "invalid config: scenario.agent.speed: unknown key"


def test_encounter_frame_needs_an_error_basis(online_data):
    msg = _message(_bad(online_data, critic__frame="encounter", critic__basis="poly_relpos"), OnlineConfig)
    assert "critic.frame=encounter" in msg and "poly_relpos" in msg
    validate(_bad(online_data, critic__frame="encounter"), OnlineConfig)


@pytest.mark.parametrize("selection", ["paper", "calibrated"])
def test_selection_group(hydra_ctx, selection):
    """selection=calibrated (the default) is selection=paper with the calibrated switches set."""
    cfg = validate(composed("online_run", [f"selection={selection}"]), OnlineConfig).selection
    assert cfg.variant == selection and cfg.name == selection
    assert cfg.cov_floor == (0.1 if selection == "calibrated" else 0.0)
    assert (cfg.w_ac, cfg.w_d, cfg.w_c) == (0.4, 0.3, 0.3)
    assert validate(composed("online_run"), OnlineConfig).selection.variant == "calibrated"


SWEEPS = options("sweep")


@pytest.mark.parametrize("preset", SWEEPS)
def test_sweep_presets_compose(hydra_ctx, preset):
    """Each conf/sweep preset composes, validates, and carries Hydra sweeper params; `methods` sweeps every
    registered method and `scenarios` every registered scenario, so a new one cannot be forgotten."""
    cfg = compose(config_name="online_run", overrides=[f"sweep={preset}"], return_hydra_config=True)
    params = dict(cfg.hydra.sweeper.params)
    assert "method" in params and ("seed" in params)
    data = OmegaConf.to_container(cfg, resolve=False)
    data.pop("hydra")
    validate(OmegaConf.to_container(OmegaConf.create(data), resolve=True), OnlineConfig)
    if preset == "methods":
        assert sorted(params["method"].split(",")) == METHODS
    if preset == "scenarios":
        assert sorted(params["scenario"].split(",")) == SCENARIOS


# ------------------------------------------------------------------ bounds (issue 24)
# Integer keys that size nothing: a seed is bounded by validation.MAX_MAGNITUDE like every number.
UNSIZED = {"Common.seed"}


def _models(model, seen=None):
    """`model` and every config model its fields hold (nested, in lists, in unions)."""
    import typing

    from pydantic import BaseModel

    seen = {} if seen is None else seen
    if model.__name__ in seen:
        return seen
    seen[model.__name__] = model

    def walk(annotation):
        if isinstance(annotation, type) and issubclass(annotation, BaseModel):
            _models(annotation, seen)
        for arg in typing.get_args(annotation):
            walk(arg)

    for field in model.model_fields.values():
        walk(field.annotation)
    return seen


def test_every_integer_key_has_an_upper_bound():
    """Each int key sets a size, a count or a number of steps: it has an upper bound (before: samples, states,
    frozen_episodes, extrapolation.count, max_steps, ... had none, and 1e9 of them died allocating)."""
    import annotated_types

    models = {}
    for top in (OfflineConfig, BankConfig, OnlineConfig, ReportConfig):
        _models(top, models)
    unbounded = []
    for name, model in models.items():
        for key, field in model.model_fields.items():
            owner = next(c.__name__ for c in model.__mro__ if key in getattr(c, "__annotations__", {}))
            if field.annotation is int and f"{owner}.{key}" not in UNSIZED:
                if not any(isinstance(m, annotated_types.Le | annotated_types.Lt) for m in field.metadata):
                    unbounded.append(f"{name}.{key}")
    assert not unbounded, f"integer keys without an upper bound: {sorted(set(unbounded))}"
    assert {"OfflineMethod", "BankSpec", "SelectionConfig", "RunConfig", "Extrapolation"} <= set(models)


@pytest.mark.parametrize("key,bound", [("barrier.box_p", schema.MAX_BOX_P), ("critic.norm_power", schema.MAX_NORM_POWER)])
def test_exponents_are_bounded_and_the_bound_validates(hydra_ctx, key, bound):
    """The exponents that hung the compiled loop or overflowed (box_p 1e14, norm_power 1e14) are refused past
    their bound, and the bound itself is accepted."""
    validate(composed("online_run", [f"{key}={bound}"]), OnlineConfig)
    with pytest.raises(ConfigError, match=f"{key}=.*less than or equal to {bound:g}"):
        validate(composed("online_run", [f"{key}={bound * 1.5}"]), OnlineConfig)
