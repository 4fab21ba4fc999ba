"""Bad input refused before a stage starts (issue 11): time grids, vectors and matrices against the plant's n
states and m inputs, task schedules, user plants (plant.target) and the key named in every message.

In-process: every case is composed with Hydra's compose API and validated with `config.validate`, the function
the stage (commands.run_stage), the CLI preflight and `check-config` all call; a property test draws
combinations of keys and checks that validation refuses with a ConfigError or the stage runs on them.
A few subprocess cases run the real CLI: exit 2 and one line, and `check-config` refusing what the stage refuses.
"""

from __future__ import annotations

import functools
import math

import numpy as np
import pytest
from conftest import CONF, error_line, run_batch
from hydra import compose, initialize_config_dir
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from omegaconf import OmegaConf

from alsl_cli.model.plants import Plant
from alsl_cli.pipeline import stages
from alsl_cli.pipeline.config import (
    BankConfig,
    OfflineConfig,
    OnlineConfig,
    ReportConfig,
    config_hash,
    validate,
)
from alsl_cli.pipeline.errors import ConfigError

MODELS = {"offline_train": OfflineConfig, "online_run": OnlineConfig, "report": ReportConfig,
          "build_task_bank": BankConfig}
CUSTOM = "plant=custom"


# ------------------------------------------------------------------ user plants for plant.target (this module)
class Broken(Plant):
    """A plant whose constructor fails."""

    def __init__(self):
        raise RuntimeError("no licence for this plant")


class WrongG(Plant):
    """g(x) of shape (n, n) for a one-input plant."""

    n, m = 2, 1

    def f(self, x):
        return np.zeros(np.shape(x))

    def g(self, x):
        return np.ones(np.shape(x)[:-1] + (2, 2))


class NotBatched(Plant):
    """f(x) right for one state, wrong for a batch (it indexes components, not the last axis)."""

    n, m = 2, 2

    def f(self, x):
        return np.array([x[0], x[1]]) * 0.0

    def g(self, x):
        return np.broadcast_to(np.eye(2), np.shape(x)[:-1] + (2, 2))


class Triple(Plant):
    """A valid user plant: three states (planar position and altitude), two inputs on the position."""

    n, m = 3, 2
    position = (0, 1)

    def f(self, x):
        return -0.1 * np.asarray(x, dtype=float)

    def g(self, x):
        return np.broadcast_to(np.array([[1.0, 0.0], [0.0, 1.0], [0.0, 0.0]]), np.shape(x)[:-1] + (3, 2))

    def lift(self, p_d, pd_dot, pd_ddot):
        """The altitude held at 0 (THEORY.md §12: the plant lifts a planar position reference to its state)."""
        zero = np.zeros(np.shape(p_d)[:-1] + (1,))
        return np.concatenate([p_d, zero], axis=-1), np.concatenate([pd_dot, zero], axis=-1)


class ExitsInF(Triple):
    """f(x) calls sys.exit(0) (before: the CLI exited 0 with nothing written)."""

    def f(self, x):
        raise SystemExit(0)


class InterruptsInG(Triple):
    """g(x) raises KeyboardInterrupt (before: exit 130 with no message)."""

    def g(self, x):
        raise KeyboardInterrupt


class Wide(Plant):
    """A plant of `n` decoupled integrators, one input each (n = 60: a degree-2 basis of 1830 features)."""

    n = m = 60

    def f(self, x):
        return -0.1 * np.asarray(x, dtype=float)

    def g(self, x):
        return np.broadcast_to(np.eye(self.n), np.shape(x)[:-1] + (self.n, self.n))


class Huge(Wide):
    """2000 states (before: check-config took 171 s solving its Riccati equation)."""

    n = m = 2000


def target(name: str) -> list[str]:
    return [CUSTOM, f"plant.target=test_inputs:{name}"]


@pytest.fixture(scope="module")
def hydra_ctx():
    with initialize_config_dir(config_dir=str(CONF), version_base="1.3"):
        yield


def composed(name: str, overrides) -> dict:
    data = OmegaConf.to_container(compose(config_name=name, overrides=list(overrides)), resolve=True)
    data.pop("hydra", None)
    return data


def refusal(name: str, overrides) -> str:
    """The one-line ConfigError message of a composition that validation must refuse."""
    with pytest.raises(ConfigError) as info:
        validate(composed(name, overrides), MODELS[name])
    msg = str(info.value)
    assert "\n" not in msg and msg.startswith("invalid config: ")
    return msg


# ------------------------------------------------------------------ refusals: key, value, what was expected
LINEAR3 = ["plant=linear", "plant.A=[[0,1,0],[0,0,1],[0,0,0]]", "plant.B=[[0],[0],[1]]"]
REFUSED = {
    # found by the hostile pass after the first fixes
    "a seed of 2^64 (no HDF5 integer holds it)": ("online_run", ["seed=18446744073709551616"],
                                                  ["seed=18446744073709551616: a magnitude over 1e+15"]),
    "waypoints of 1e308 (their squares overflow)": ("online_run", ["scenario.reference.waypoints=[[0,1e308,0],"
                                                                   "[20,-1e308,0]]"],
                                                    ["scenario.reference.waypoints[0][1]=1e+308"]),
    "state ranges of 1e308": ("offline_train", ["task=lqr", "task.state_low=[-1e308,-1]", "task.state_high=[1e308,1]"],
                              ["task.state_low[0]=-1e+308", "task.state_high[0]=1e+308"]),
    "a reversed randomize range (online)": ("online_run", ["scenario.randomize.speed_scale=[2,1]"],
                                            ["scenario.randomize.speed_scale=[2, 1]", "low <= high"]),
    "a reversed randomize range (offline)": ("offline_train", ["task.randomize.phase=[1,-1]"],
                                             ["task.randomize.phase=[1, -1]", "low <= high"]),
    "a negative speed scale": ("online_run", ["scenario.randomize.speed_scale=[-1,-0.5]"],
                               ["scenario.randomize.speed_scale=[-1, -0.5]", "positive factors"]),
    "a newline in a name": ("online_run", ["run.name='x\ny'"], ["run.name='x\\ny'", "no newline"]),
    "an empty store.root (it would write into the working folder)": ("online_run", ["store.root=''"],
                                                                     ["store.root=''", "at least 1 character"]),
    "a user plant whose f calls sys.exit": ("online_run", target("ExitsInF"),
                                            ["plant.target='test_inputs:ExitsInF'", "f(x) failed: SystemExit"]),
    "a user plant whose g raises KeyboardInterrupt": ("online_run", target("InterruptsInG"),
                                                      ["g(x) failed: KeyboardInterrupt"]),
    # sizes and magnitudes past what the machine holds or finishes (issue 24; before: check-config ok, then exit
    # 70 MemoryError, a hang, or exit 70 "Residuals are not finite")
    "box_p 1e14 (the compiled loop never ended)": ("online_run", ["barrier.box_p=1e14"],
                                                    ["barrier.box_p=100000000000000.0", "less than or equal to 64"]),
    "box_p 1000 (non-finite residuals)": ("online_run", ["barrier.box_p=1000"],
                                          ["barrier.box_p=1000", "less than or equal to 64"]),
    "max_steps 1e12 and a 2e9-step grid": ("online_run", ["max_steps=1000000000000", "scenario.dt=1e-8"],
                                           ["max_steps=1000000000000", "less than or equal to 100000000"]),
    "a 2e7-step grid within max_steps (17 GiB of records)": ("online_run", ["scenario.dt=1e-6"],
                                                             ["scenario.horizon=20.0, scenario.dt=1e-06",
                                                              "20000001 steps", "more than the 4 GiB"]),
    "a 2e7-step offline episode batch": ("offline_train", ["task.dt=1e-6"],
                                         ["task.horizon=6.0, task.dt=1e-06", "offline.samples=16",
                                          "16 x 6000001 steps", "more than the 4 GiB"]),
    "extrapolation count 1e6": ("online_run", ["critic.extrapolation.count=1000000"],
                                ["critic.extrapolation.count=1000000", "less than or equal to 256"]),
    "extrapolation count 1e9": ("offline_train", ["critic.extrapolation.count=1000000000"],
                                ["critic.extrapolation.count=1000000000", "less than or equal to 256"]),
    "extrapolation within its bound, on a long grid": ("online_run", ["critic.extrapolation.count=256",
                                                                      "scenario.dt=5e-5"],
                                                       ["critic.extrapolation.count=256", "400001 steps",
                                                        "256 extrapolation states"]),
    "selection states 1e9": ("online_run", ["selection.states=1000000000"],
                             ["selection.states=1000000000", "less than or equal to 100000"]),
    "offline samples 1e9": ("offline_train", ["offline.samples=1000000000"],
                            ["offline.samples=1000000000", "less than or equal to 1000"]),
    "offline states 1e9": ("offline_train", ["task=lqr", "offline.states=1000000000"],
                           ["offline.states=1000000000", "less than or equal to 100000"]),
    "bank frozen episodes 1e9": ("build_task_bank", ["bank.frozen_episodes=1000000000"],
                                 ["bank.frozen_episodes=1000000000", "less than or equal to 1000"]),
    "norm_power 1e14 (the compiled loop never ended)": ("online_run", ["critic.norm_power=1e14"],
                                                        ["critic.norm_power=100000000000000.0",
                                                         "less than or equal to 10"]),
    "norm_power 1e8 (41 s)": ("offline_train", ["critic.norm_power=1e8"],
                              ["critic.norm_power=100000000.0", "less than or equal to 10"]),
    "a 60-state user plant (10 GiB of HJB terms)": ("offline_train", ["task=lqr", *target("Wide")],
                                                    ["offline.states=400", "d=1830 critic features",
                                                     "more than the 4 GiB"]),
    "a 2000-state user plant (check-config took 171 s)": ("offline_train", ["task=lqr", *target("Huge")],
                                                          ["plant.target='test_inputs:Huge'", "n=2000 states",
                                                           "at most 64"]),
    "a basis of more features than the bound": ("offline_train", ["task=lqr", *target("Wide"), "basis.max_degree=3"],
                                                ["basis.max_degree=3", "d=39650 critic features", "at most 2000"]),
    # text is taken as given (before: ' eigen' was accepted, read as eigen on the command line)
    "padded text (a choice)": ("online_run", ["critic.floor_form=' eigen'"],
                               ["critic.floor_form=' eigen'", "leading or trailing blanks"]),
    "padded text (free text)": ("online_run", ["scenario.name='uav3 '"],
                                ["scenario.name='uav3 '", "leading or trailing blanks"]),
    "padded text (in a list)": ("build_task_bank", ["bank.tasks=[task01,' task02']"],
                                ["bank.tasks=['task01', ' task02']", "leading or trailing blanks"]),
    # obstacle names follow the run-name rule (before: `.`, `..` and '' exit 3 "invalid object path", control
    # characters and lone surrogates exit 70)
    "an obstacle named .": ("online_run", ["scenario.obstacles.0.name=.", "tasks.switch=proximity"],
                            ["scenario.obstacles[0].name='.'", "no leading '.'"]),
    "an obstacle named ..": ("online_run", ["scenario.obstacles.1.name=.."], ["scenario.obstacles[1].name='..'"]),
    "an obstacle without a name": ("online_run", ["scenario.obstacles.0.name=''"],
                                   ["scenario.obstacles[0].name=''", "non-empty"]),
    "an obstacle named with a control character": ("online_run", ["scenario.obstacles.0.name='a\x07b'"],
                                                   ["scenario.obstacles[0].name='a\\x07b'", "control character"]),
    "an obstacle named with a lone surrogate": ("online_run", ["scenario.obstacles.0.name='a\udce9'"],
                                                ["scenario.obstacles[0].name='a\\udce9'", "lone surrogate"]),
    "an obstacle named with a separator": ("online_run", ["scenario.obstacles.0.name=a/b"],
                                           ["scenario.obstacles[0].name='a/b'", "no '/'"]),
    "a task's obstacle named ..": ("offline_train", ["task.obstacle.name=.."], ["task.obstacle.name='..'"]),
    "two obstacles of one name": ("online_run", ["scenario.obstacles.2.name=uav1"],
                                  ["obstacle names must be unique", "['uav1', 'building', 'uav1']"]),
    # time grid
    "dt does not divide the horizon (online)": ("online_run", ["scenario.horizon=15", "scenario.dt=0.4"],
                                                ["scenario.dt=0.4, scenario.horizon=15:", "37.5 is not a whole",
                                                 "e.g. 0.394737"]),
    "dt does not divide the horizon (offline)": ("offline_train", ["task.dt=0.0007"],
                                                 ["task.dt=0.0007, task.horizon=6.0", "not a whole number"]),
    "fewer than 10 steps (a run of 26 s of 20)": ("online_run", ["scenario.dt=6.5"],
                                                  ["scenario.dt=6.5, scenario.horizon=20.0", "at least 10"]),
    "fewer than 10 steps (offline, one step)": ("offline_train", ["task.dt=5"],
                                                ["task.dt=5, task.horizon=6.0", "horizon / dt = 1.2 steps", "at least 10"]),
    "more steps than max_steps": ("online_run", ["scenario.dt=1e-9"],
                                  ["scenario.dt=1e-09", "2e+10 time steps", "max_steps=100000000"]),
    "a lowered max_steps": ("online_run", ["max_steps=1000"], ["scenario.dt=0.001", "max_steps=1000"]),
    "a boolean for a number": ("online_run", ["seed=true"], ["seed=True: expected a number, got a boolean"]),
    "a boolean for a number (union-typed key)": ("online_run", ["scenario.obstacles.0.shape.radius=false"],
                                                 ["scenario.obstacles[0].shape.radius=False: expected a number"]),
    "an empty cost.Q": ("offline_train", ["cost.Q=[]"], ["cost.Q=[]: Q must not be empty"]),
    "NaN for a number": ("online_run", ["scenario.dt=nan"], ["scenario.dt=nan", "finite number"]),
    # vectors and matrices against the plant's n and m
    "3-D reference": ("online_run", ["scenario.reference.waypoints=[[0,0,0,0],[20,1,1,1]]",
                                     "scenario.agent.x0=[0,0,0]"],
                      ["scenario.reference.waypoints=[[0, 0, 0, 0], [20, 1, 1, 1]]",
                       "have 3 entries; expected 2, [t, x, y]: the reference is a planar position",
                       "scenario.agent.x0=[0, 0, 0]: has 3 entries; expected 2 (a planar position) (plant planar_uav"]),
    "3-state linear plant, 2-D scenario": ("online_run", LINEAR3,
                                           ["plant.name='linear'", "defines no lift from a planar position reference"]),
    "x0 of neither a position nor a state": ("online_run", ["plant=double_integrator", "scenario.agent.x0=[1,2,3]"],
                                             ["scenario.agent.x0=[1, 2, 3]: has 3 entries; expected 2 (a planar "
                                              "position) or 4 (a full state)"]),
    "state range of one entry (no broadcast)": ("offline_train", ["task=lqr", "task.state_low=[-1]",
                                                                  "task.state_high=[1]"],
                                                ["task.state_low=[-1]: has 1 entry; expected 2",
                                                 "task.state_high=[1]"]),
    "state range of four entries": ("offline_train", [*LINEAR3, "task=lqr", "task.state_low=[-1,-1,-1,-1]",
                                                      "task.state_high=[1,1,1,1]"],
                                    ["task.state_low=[-1, -1, -1, -1]: has 4 entries; expected 3"]),
    "state_low without state_high": ("offline_train", ["task=lqr", "task.state_low=[-1,-1]"],
                                     ["task.state_low=[-1, -1], task.state_high=None", "both or neither"]),
    "offline x0 of the wrong length": ("offline_train", ["task.agent.x0=[1,2,3]"],
                                       ["task.agent.x0=[1, 2, 3]: has 3 entries; expected 2"]),
    "plant.A with ragged rows": ("offline_train", ["task=lqr", "plant.A=[[0,1],[0]]"],
                                 ["plant.A=[[0, 1], [0]], plant.B=[[0.0], [1.0]]: rows of one length"]),
    "cost.Q of the wrong size": ("offline_train", ["cost.Q=[1,2,3]"],
                                 ["cost.Q=[1, 2, 3]", "diagonal list of 2 or a 2x2 matrix", "shape (3,)"]),
    "cost.R of the wrong size": ("offline_train", ["task=vl2010", "cost.R=[[1,0],[0,1]]"],
                                 ["cost.R=[[1, 0], [0, 1]]", "plant vl2010 has m=1 inputs"]),
    "critic.init_weights of the wrong length": ("online_run", ["critic.init=given", "critic.init_weights=[1,2,3]"],
                                                ["critic.init_weights=[1, 2, 3]: has 3 entries",
                                                 "d=4 features"]),
    "no stabilising Riccati solution": ("offline_train", ["task=lqr", "plant.A=[[1,0],[0,1]]", "plant.B=[[1],[0]]"],
                                        ["critic.init='lqr'", "no stabilising Riccati solution",
                                         "critic.init=zeros or given"]),
    "a nominal controller on an under-actuated plant": ("online_run", ["method=nominal", "plant=linear",
                                                                        "plant.B=[[0],[1]]"],
                                                        ["method.controller='nominal'", "one input per state",
                                                         "n=2 states and m=1 inputs"]),
    "episodes on a validation task": ("offline_train", ["task=lqr", "offline.method=episodes"],
                                      ["offline.method='episodes', task.kind='validation'", "gauss_newton"]),
    # task schedule
    "schedule: unknown obstacle": ("online_run", ["tasks.switch=schedule", "tasks.schedule=[[0,uav1],[5,uav9]]"],
                                   ["tasks.schedule[1]=[5, 'uav9']", "'uav9' is not an obstacle of scenario uav3",
                                    "uav1, building, uav2"]),
    "schedule: a time that is not a number": ("online_run", ["tasks.switch=schedule", "tasks.schedule=[[soon,uav1]]"],
                                              ["tasks.schedule[0]=['soon', 'uav1']", "'soon' is not a finite number"]),
    # before: "rebuild the bank with the same critic settings" (exit 3), though the bank was not at fault
    "no obstacles and consolidation": ("online_run", ["scenario.obstacles=[]"],
                                       ["scenario.obstacles=[], method.consolidation='selected'", "method=no_memory"]),
    # user plants
    "plant.target a function (sys:exit)": ("online_run", [CUSTOM, "plant.target=sys:exit"],
                                           ["plant.target='sys:exit'", "not a class"]),
    "plant.target a function (os:abort)": ("online_run", [CUSTOM, "plant.target=os:abort"],
                                           ["plant.target='os:abort'", "not a class"]),
    "plant.target module missing": ("offline_train", [CUSTOM, "plant.target=no_such_module:P"],
                                    ["plant.target='no_such_module:P'", "no module 'no_such_module'"]),
    "plant.target attribute missing": ("offline_train", [CUSTOM, "plant.target=alsl_cli.model.plants:Nope"],
                                       ["plant.target='alsl_cli.model.plants:Nope'", "has no attribute 'Nope'"]),
    "plant.target not module:Class": ("offline_train", [CUSTOM, "plant.target=alsl_cli.model.plants"],
                                      ["plant.target='alsl_cli.model.plants'", "expected 'module:Class'"]),
    "plant.target a class without the interface": ("offline_train", [CUSTOM, "plant.target=collections:OrderedDict"],
                                                   ["not a subclass of alsl_cli.model.plants.Plant", "lacks f, g"]),
    "plant.target without n and m": ("offline_train", [CUSTOM, "plant.target=alsl_cli.model.plants:Plant"],
                                     ["plant.target='alsl_cli.model.plants:Plant'", "n=0, m=0"]),
    "plant.target constructor fails": ("offline_train", target("Broken"),
                                       ["plant.target='test_inputs:Broken'", "Broken() failed",
                                        "RuntimeError: no licence for this plant"]),
    "plant.target wrong g shape": ("offline_train", target("WrongG"),
                                   ["plant.target='test_inputs:WrongG'", "WrongG.g(x) has shape (2, 2); expected (2, 1)"]),
    "plant.target not vectorised": ("offline_train", target("NotBatched"),
                                    ["NotBatched.f(a batch of 3 states) has shape (2, 2); expected (3, 2)"]),
    "a plant key the plant does not read": ("offline_train", ["plant=linear", "+plant.wind=[1,0]"],
                                            ["plant.wind=[1, 0]: read only by plant=planar_uav; plant=linear "
                                             "ignores it"]),
    "plant=custom without target": ("online_run", [CUSTOM], ["plant=custom needs plant.target"]),
    # the real key and the value given
    "a disk radius (union-typed key)": ("online_run", ["scenario.obstacles.0.shape.radius=-1"],
                                        ["scenario.obstacles[0].shape.radius=-1: Input should be greater than 0"]),
    "a box height (union-typed key)": ("online_run", ["scenario.obstacles.1.shape.height=abc"],
                                       ["scenario.obstacles[1].shape.height='abc'"]),
    "a box height removed": ("online_run", ["~scenario.obstacles.1.shape.height"],
                             ["scenario.obstacles[1].shape.height: missing"]),
    "a motion of another type": ("online_run", ["scenario.obstacles.1.motion.type=orbit"],
                                 ["scenario.obstacles[1].motion={'type': 'orbit'", "'static', 'drift_sine'"]),
    "report without a folder": ("report", [], ["report needs run=<online run"]),
}


@pytest.mark.parametrize("case", list(REFUSED))
def test_a_bad_input_is_refused_naming_its_keys(hydra_ctx, case):
    name, overrides, needles = REFUSED[case]
    msg = refusal(name, overrides)
    for needle in needles:
        assert needle in msg, f"{needle!r} not in {msg!r}"
    assert "<root>" not in msg and ".disk." not in msg and ".box." not in msg


ACCEPTED = {
    "uav3 as written": ("online_run", []),
    "the smoke run": ("online_run", ["scenario.horizon=3.0", "scenario.dt=0.01"]),
    "the tests' 10-step run": ("online_run", ["scenario.horizon=0.1", "scenario.dt=0.01"]),
    "horizon / dt within rounding of a whole number": ("online_run", ["scenario.horizon=0.7", "scenario.dt=0.07"]),
    "the smoke task": ("offline_train", ["task.horizon=1.0", "task.dt=0.01"]),
    "a raised max_steps": ("online_run", ["scenario.dt=1e-5", "max_steps=2000000"]),
    "a user plant": ("online_run", [CUSTOM, "plant.target=alsl_cli.model.plants:PlanarUAV"]),
}


@pytest.mark.parametrize("case", list(ACCEPTED))
def test_good_inputs_pass(hydra_ctx, case):
    name, overrides = ACCEPTED[case]
    validate(composed(name, overrides), MODELS[name])


@pytest.mark.parametrize("name,group", [("offline_train", "task"), ("online_run", "scenario")])
def test_every_conf_task_and_scenario_passes(hydra_ctx, name, group):
    """Every task and scenario file keeps a whole number of steps between 10 and max_steps."""
    for path in sorted((CONF / group).glob("*.yaml")):
        validate(composed(name, [f"{group}={path.stem}"]), MODELS[name])


def test_state_ranges_come_from_the_plant(hydra_ctx):
    """A task without state ranges samples [-1, 1] per state of its plant (the 3-state chain: three entries), and
    the config hash of a 2-state task is what it was when [-1, -1]..[1, 1] was the default."""
    cfg = validate(composed("offline_train", [*LINEAR3, "task=lqr"]), OfflineConfig)
    assert cfg.task.state_low == [-1.0] * 3 and cfg.task.state_high == [1.0] * 3
    model = stages.TaskModel(cfg)
    assert model.plant.n == 3 and model.basis.d == 6
    two = validate(composed("offline_train", ["task=lqr"]), OfflineConfig)
    given = validate(composed("offline_train", ["task=lqr", "task.state_low=[-1,-1]", "task.state_high=[1,1]"]),
                     OfflineConfig)
    assert config_hash(two) == config_hash(given)


def test_a_valid_user_plant_runs_its_own_dimensions(hydra_ctx):
    """A 3-state user plant with its own lift flies a planar reference from a full initial state: the setup and a
    10-step online loop run on it."""
    cfg = validate(composed("online_run", [*target("Triple"), "method=no_memory", "scenario.horizon=0.1",
                                           "scenario.dt=0.01", "scenario.reference.waypoints=[[0,6.5,3],[4,8,6]]",
                                           "scenario.agent.x0=[6.5,3,0]"]), OnlineConfig)
    setup = stages.online_setup(cfg)
    assert setup.plant.n == 3 and setup.x0.shape == (3,)
    res = setup.run(cfg)
    assert res.x.shape == (11, 3) and res.status == "complete"


# ------------------------------------------------------------------ property: refused with a ConfigError, or it builds
def _vec(k: int, value: float) -> str:
    return "[" + ",".join([repr(value)] * k) + "]"


# plant -> (overrides, n, m); online runs need the first six (a 2-D position); the last two are always refused
# (unstabilisable with critic.init=lqr, a class that fails to build)
PLANTS = {
    "planar_uav": ([], 2, 2),
    "linear2": (["plant=linear"], 2, 1),
    "linear3": (LINEAR3, 3, 1),
    "linear3x2": (["plant=linear", "plant.A=[[0,1,0],[0,0,1],[0,0,0]]", "plant.B=[[1,0],[0,0],[0,1]]"], 3, 2),
    "custom": ([CUSTOM, "plant.target=alsl_cli.model.plants:PlanarUAV"], 2, 2),
    "triple": (target("Triple"), 3, 2),
    "eq29": (["plant=eq29"], 2, 1),
    "vl2010": (["plant=vl2010"], 2, 1),
    "linear1": (["plant=linear", "plant.A=[[-1]]", "plant.B=[[1]]"], 1, 1),
    "unstabilisable": (["plant=linear", "plant.A=[[1,0],[0,1]]", "plant.B=[[1],[0]]"], 2, 1),
    "broken": (target("Broken"), 2, 2),
}
PLANAR = list(PLANTS)[:6]   # the plants an online run can steer
GOOD_GRIDS = [(1.0, 0.01), (0.5, 0.05), (0.1, 0.01), (0.7, 0.07), (1.0, 0.02)]
BAD_GRIDS = [(1.0, 0.03), (6.0, 1e-9), (1.0, 0.15), (0.05, 0.01)]


def rarely(draw) -> bool:
    """True about one time in four: a key drawn off its consistent value."""
    return draw(st.integers(0, 3)) == 3


def size(draw, right: int) -> int:
    """Mostly the plant's size, sometimes another one."""
    return draw(st.integers(1, 4)) if rarely(draw) else right


def matrix(draw, right: int) -> str:
    """cost.Q / cost.R: a scalar, a diagonal list or a full matrix, of the right size or (rarely) not."""
    k = size(draw, right)
    kind = draw(st.sampled_from(["scalar", "diagonal", "full", "rows"]))
    if kind == "scalar":
        return "2.0"
    if kind == "diagonal":
        return _vec(k, 1.5)
    rows = [[2.0 if i == j else 0.0 for j in range(k)] for i in range(k)]
    return str(rows if kind == "full" or not rarely(draw) else rows[:1])


def features(n: int, max_degree: int, basis: str, barrier: bool) -> int:
    """d of the critic basis (the test's own count: degree-2..max monomials, plus the barrier feature)."""
    dim = n + 2 if basis == "poly_relpos" else n
    return sum(math.comb(dim + k - 1, k) for k in range(2, max_degree + 1)) + int(basis == "error_barrier" and barrier)


def grid(draw) -> tuple[float, float]:
    return draw(st.sampled_from(BAD_GRIDS if rarely(draw) else GOOD_GRIDS))


def critic(draw, n: int, basis: str, barrier: bool) -> list[str]:
    degree = draw(st.integers(2, 3))
    ov = [f"basis.max_degree={degree}", f"critic.basis={basis}",
          f"critic.frame={draw(st.sampled_from(['world', 'encounter']))}",
          f"critic.extrapolation.count={draw(st.integers(0, 2))}",
          f"critic.extrapolation.ahead={draw(st.sampled_from([0.0, 0.5]))}"]
    init = draw(st.sampled_from(["lqr", "lqr", "zeros", "given"]))
    ov.append(f"critic.init={init}")
    if init == "given":
        d = features(n, degree, basis, barrier)
        ov.append(f"critic.init_weights={_vec(draw(st.integers(1, 8)) if rarely(draw) else d, 0.5)}")
    return ov


@st.composite
def offline_case(draw):
    """An offline-train composition: a task, a plant, a time grid, state ranges, x0, reference, Q, R, critic."""
    task = draw(st.sampled_from(["task01", "task08", "lqr", "vl2010"]))
    encounter = task.startswith("task")
    plant = draw(st.sampled_from(list(PLANTS) if rarely(draw) else PLANAR))
    plant_ov, n, m = PLANTS[plant]
    ov = [f"task={task}", *plant_ov]
    horizon, dt = grid(draw)
    ov += [f"++task.horizon={horizon}", f"++task.dt={dt}"]
    if draw(st.booleans()):
        k = size(draw, n)
        ov += [f"++task.state_low={_vec(k, -1.0)}", f"++task.state_high={_vec(size(draw, k), 1.0)}"]
    if encounter:
        ov.append(f"task.agent.x0={_vec(size(draw, n), 0.0)}")
        k = size(draw, n)
        ov.append(f"task.reference.waypoints=[[0{',0' * k}],[3{',1' * k}],[6{',2' * k}]]")
    ov += [f"cost.Q={matrix(draw, n)}", f"cost.R={matrix(draw, m)}"]
    basis = draw(st.sampled_from(["error_barrier", "error", "poly_relpos"])) if encounter else "error"
    ov += critic(draw, n, basis, encounter)
    method = draw(st.sampled_from(["episodes", "gauss_newton", "gradient"])) if encounter or rarely(draw) else \
        "gauss_newton"
    ov += [f"offline.method={method}", f"offline.engine={draw(st.sampled_from(['numba', 'numpy']))}"]
    return ov


OBSTACLES = {"none": "[]",
             "box": "[{name: b, kind: static, shape: {type: box, width: 1.0, height: 2.0}, "
                    "motion: {type: static, position: [7.0, 4.0]}}]",
             "disk": "[{name: d, kind: dynamic, shape: {type: disk, radius: 0.4}, "
                     "motion: {type: drift_sine, start: [8.0, 3.0], velocity: [-0.5, 0.1]}}]"}
UAV3 = ["uav1", "building", "uav2"]


@st.composite
def online_case(draw):
    """An online-run composition (a method without consolidation: no bank): a plant, a time grid, reference, x0, obstacles,
    a task schedule, Q, R, critic."""
    plant = draw(st.sampled_from(list(PLANTS) if rarely(draw) else PLANAR))
    plant_ov, n, m = PLANTS[plant]
    method = draw(st.sampled_from(["no_memory", "nominal", "cbf_qp", "alsl_shielded", "reset"]))
    ov = [f"method={method}", "method.consolidation=none", *plant_ov,   # no bank needed
          f"run.engine={draw(st.sampled_from(['numba', 'numpy']))}"]
    horizon, dt = grid(draw)
    ov += [f"scenario.horizon={horizon}", f"scenario.dt={dt}"]
    if n != 2 or rarely(draw):
        k = size(draw, n)
        ov.append(f"scenario.reference.waypoints=[[0{',6' * k}],[4{',8' * k}],[8{',9' * k}]]")
        ov.append(f"scenario.agent.x0={_vec(size(draw, n), 6.0)}")
    names = UAV3
    if draw(st.booleans()):
        kind = draw(st.sampled_from(sorted(OBSTACLES)))
        ov.append(f"scenario.obstacles={OBSTACLES[kind]}")
        names = {"none": [], "box": ["b"], "disk": ["d"]}[kind]
    if draw(st.booleans()):
        known = names or ["nope"]
        rows = draw(st.lists(st.tuples(st.sampled_from(["0", "0.05", "2.5", "soon", "null"]) if rarely(draw)
                                       else st.sampled_from(["0", "0.05", "2.5"]),
                                       st.sampled_from(known + ["nope"]) if rarely(draw) else st.sampled_from(known)),
                             min_size=1, max_size=3))
        ov += ["tasks.switch=schedule", "tasks.schedule=[" + ",".join(f"[{t},{o}]" for t, o in rows) + "]"]
    ov += [f"cost.Q={matrix(draw, n)}", f"cost.R={matrix(draw, m)}"]
    ov += critic(draw, n, draw(st.sampled_from(["error_barrier", "error", "poly_relpos"])), bool(names))
    return ov


@functools.lru_cache(maxsize=64)
def _base(name: str, groups: tuple[str, ...]):
    return OmegaConf.create(OmegaConf.to_container(compose(config_name=name, overrides=list(groups))))


def quick(name: str, overrides: list[str]) -> dict:
    """The composition of `overrides`, fast: the group choices through Hydra's compose API (cached), the keys
    set on it as Hydra sets them (`++key=value`, the value read as YAML)."""
    groups = tuple(o for o in overrides if "." not in o.partition("=")[0])
    keys = [o.lstrip("+") for o in overrides if "." in o.partition("=")[0]]
    data = OmegaConf.to_container(OmegaConf.merge(_base(name, groups), OmegaConf.from_dotlist(keys)), resolve=True)
    data.pop("hydra", None)
    return data


# examples per property: 60 in make test; HYPOTHESIS_PROFILE=explore (tests/conftest.py) draws 300 new ones
_EXAMPLES = 60 if settings().derandomize else settings().max_examples


def _builds(name: str, overrides: list[str]) -> None:
    """Validation refuses with a ConfigError, or the stage runs: offline-train trains and writes its task, online
    the setup is built and the loop runs (nothing written)."""
    try:
        cfg = validate(quick(name, overrides), MODELS[name])
    except ConfigError as err:
        assert str(err).startswith("invalid config: ") and "\n" not in str(err)
        return
    if name == "offline_train":   # the stage itself, trained short (a few episodes or iterations)
        stages.offline_train(cfg, [], "{}")
    else:
        setup = stages.online_setup(cfg)
        setup.run(cfg)


@pytest.fixture(scope="module")
def short_training(tmp_path_factory):
    """Overrides that keep a training short, and a store for its artifacts."""
    return [f"store.root={tmp_path_factory.mktemp('property_store')}", "offline.samples=2", "offline.states=32",
            "offline.max_iterations=4", "offline.probe_states=8", "offline.restarts=1", "progress=false"]


@pytest.mark.slow
@settings(max_examples=_EXAMPLES, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(overrides=offline_case())
def test_any_offline_combination_is_refused_or_trains(hydra_ctx, short_training, overrides):
    _builds("offline_train", [*overrides, *short_training])


@pytest.mark.slow
@settings(max_examples=_EXAMPLES, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(overrides=online_case())
def test_any_online_combination_is_refused_or_runs(hydra_ctx, overrides):
    _builds("online_run", overrides)


# ------------------------------------------------------------------ the real CLI: exit 2, one line
CLI = {
    "dt not dividing": (["online-run", "scenario.horizon=15", "scenario.dt=0.4"],
                        ["scenario.dt=0.4, scenario.horizon=15:", "not a whole number"]),
    "one offline step": (["offline-train", "task.dt=5"], ["task.dt=5, task.horizon=6.0", "at least 10"]),
    "past max_steps": (["online-run", "scenario.dt=1e-9"], ["scenario.dt=1e-09", "max_steps=100000000"]),
    "Q size (check-config)": (["check-config", "offline-train", "cost.Q=[1,2,3]"], ["cost.Q=[1, 2, 3]", "2x2"]),
    "Q size (stage)": (["offline-train", "cost.Q=[1,2,3]"], ["cost.Q=[1, 2, 3]", "2x2"]),
    "schedule name": (["online-run", "tasks.switch=schedule", "tasks.schedule=[[0,nope]]"],
                      ["tasks.schedule[0]=[0, 'nope']", "uav1, building, uav2"]),
    "os:abort": (["online-run", "plant=custom", "plant.target=os:abort"], ["plant.target='os:abort'", "not a class"]),
    # the shell's `critic.floor_form=' eigen'`: before, Hydra stripped the blank and the run used eigen
    "padded value (check-config)": (["check-config", "online-run", "critic.floor_form= eigen"],
                                    ["critic.floor_form=' eigen'", "leading or trailing blanks"]),
    "padded value (stage)": (["online-run", "run.name=x ", "progress=false"], ["run.name='x '", "leading or trailing"]),
    # before: Hydra's "use +plant=custom"; the bank's plant is its tasks' (a user plant is named with +plant=custom:
    # tests/test_example_plant.py and test_plant_identity.py build banks of one)
    "a plant for the bank": (["build-task-bank", "plant=custom"], ["plant=custom: build-task-bank takes no plant",
                                                                  "the one its tasks were trained on",
                                                                  "give plant= to offline-train",
                                                                  "+plant=custom plant.target=module:Class"]),
    "a cost for the bank (check-config)": (["check-config", "build-task-bank", "cost=tracking"],
                                           ["takes no cost", "give cost= to offline-train"]),
}


def test_the_cli_refuses_with_exit_2_and_one_line(tmp_path):
    """Each case exits 2 with one line naming its keys and writes nothing; check-config refuses what the stage
    refuses, with the same line; and the 3-state chain (state ranges from the plant), which crashed before,
    trains to its Riccati solution. One test, so the subprocesses run side by side in one worker."""
    from alsl_cli.pipeline.artifacts import read_artifact

    cases = {k: v[0] for k, v in CLI.items()}
    cases["chain"] = ["offline-train", *LINEAR3, "task=lqr", "progress=false"]
    slugs = {k: "".join(c if c.isalnum() else "_" for c in k) for k in cases}
    done = run_batch(tmp_path, {slugs[k]: v for k, v in cases.items()})
    for case, (argv, needles) in CLI.items():
        space, proc = done[slugs[case]]
        error_line(proc, argv[0], "invalid config", *needles, code=2)
        assert not space.root.exists(), case   # refused before anything was written
    stage = error_line(done[slugs["Q size (stage)"]][1], "offline-train")
    check = error_line(done[slugs["Q size (check-config)"]][1], "check-config")
    assert stage.partition(": error: ")[2] == check.partition(": error: ")[2]
    space, proc = done[slugs["chain"]]
    assert proc.returncode == 0, proc.stderr
    art = read_artifact(space.root / "offline" / "lqr" / "task.h5", "alsl.task")
    assert art.attrs["status"] == "complete"
    np.testing.assert_allclose(art["critic/weights"], art["critic/init"], rtol=1e-6)   # init = the Riccati weights
    assert art["train/residual"][-1] < 1e-12
