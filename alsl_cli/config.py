"""The validated configuration: pydantic models of every config group, checked first thing in every command.

Hydra composes `conf/`; `validate(container, Model)` turns the resolved container into a frozen pydantic
model, or raises one `ConfigError` naming every bad dotted key, its value and the constraint.
"""

from __future__ import annotations

import hashlib
import json
from typing import Annotated, Any, Literal

import numpy as np
from pydantic import AfterValidator, BaseModel, ConfigDict, Field, ValidationError, field_validator, model_validator

from .errors import ConfigError

__all__ = ["OfflineConfig", "BankConfig", "OnlineConfig", "ReportConfig", "validate", "as_matrix", "config_hash"]

Pos = Annotated[float, Field(gt=0)]
NonNeg = Annotated[float, Field(ge=0)]
Vec2 = Annotated[list[float], Field(min_length=2, max_length=2)]

# A run, bank or task name becomes one folder under store.root: one path component of at most this many bytes.
NAME_BYTES = 200


def _name(value: str) -> str:
    """A name that is one path component: no separator, not `.` or `..`, not empty, at most NAME_BYTES bytes."""
    if not value or value.strip() != value:
        raise ValueError("a name must be non-empty text without leading or trailing blanks")
    if "/" in value or "\\" in value or "\0" in value or value.startswith("."):
        raise ValueError("a name is one folder name: no '/', '\\' or NUL, and no leading '.' ('.', '..' and "
                         "hidden names are not run, bank or task names)")
    if len(value.encode("utf-8")) > NAME_BYTES:
        raise ValueError(f"a name is at most {NAME_BYTES} bytes, got {len(value.encode('utf-8'))}")
    return value


Name = Annotated[str, AfterValidator(_name)]


class Strict(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True)


def as_matrix(value, size: int) -> np.ndarray:
    """A scalar (times I), a diagonal list, or a full nested list, as a (size, size) matrix."""
    a = np.asarray(value, dtype=float)
    if a.ndim == 0:
        return float(a) * np.eye(size)
    if a.ndim == 1:
        return np.diag(a)
    return a


def _check_pd(value, name: str):
    try:
        a = np.asarray(value, dtype=float)
    except (TypeError, ValueError):   # a mapping, text, or ragged rows (raised as ValueError: pydantic reports it)
        raise ValueError(f"{name} must be a number, a diagonal list or a square matrix of numbers") from None
    if a.ndim == 2:
        if a.shape[0] != a.shape[1]:
            raise ValueError(f"{name} must be square, got shape {a.shape}")
        if not np.allclose(a, a.T):
            raise ValueError(f"{name} must be symmetric")
        ev = np.linalg.eigvalsh(a)
    elif a.ndim <= 1:
        ev = np.atleast_1d(a)
    else:
        raise ValueError(f"{name} must be a scalar, a diagonal list or a matrix")
    if not np.all(np.isfinite(ev)) or ev.min() <= 0:
        raise ValueError(f"{name} must be positive definite (smallest eigenvalue {ev.min():.3g})")
    return value


# ---------------------------------------------------------------- plants and cost
class PlantConfig(Strict):
    name: Literal["eq29", "planar_uav", "linear", "vl2010", "custom"]
    wind: Vec2 = [0.0, 0.0]
    A: list[list[float]] | None = None
    B: list[list[float]] | None = None
    target: str | None = Field(None, description="import path module:Class of a user plant (name=custom)")

    @model_validator(mode="after")
    def _linear(self):
        if self.name == "linear":
            if self.A is None or self.B is None:
                raise ValueError("plant=linear needs plant.A (n x n) and plant.B (n x m)")
            A, B = np.asarray(self.A, float), np.asarray(self.B, float)
            if A.ndim != 2 or A.shape[0] != A.shape[1] or B.ndim != 2 or B.shape[0] != A.shape[0]:
                raise ValueError(f"plant.A must be n x n and plant.B n x m, got {A.shape} and {B.shape}")
        if self.name == "custom" and not self.target:
            raise ValueError("plant=custom needs plant.target = 'module:Class'")
        return self


class CostConfig(Strict):
    name: str = "paper"
    Q: Any = 1.0
    R: Any = 1.5

    @field_validator("Q")
    @classmethod
    def _q(cls, v):
        return _check_pd(v, "Q")

    @field_validator("R")
    @classmethod
    def _r(cls, v):
        return _check_pd(v, "R")


# ---------------------------------------------------------------- shared learning settings
class BasisConfig(Strict):
    min_degree: Annotated[int, Field(ge=1)] = 2
    max_degree: Annotated[int, Field(ge=1, le=6)] = 2

    @model_validator(mode="after")
    def _order(self):
        if self.max_degree < self.min_degree:
            raise ValueError(f"max_degree ({self.max_degree}) must be >= min_degree ({self.min_degree})")
        return self


class Extrapolation(Strict):
    count: Annotated[int, Field(ge=0)] = 0
    spread_error: NonNeg = 0.5
    spread_position: NonNeg = 1.0
    ahead: NonNeg = 0.0   # s: states on the reference up to `ahead` later (the coming encounter); 0 = around now


class CriticConfig(Strict):
    basis: Literal["error_barrier", "poly_relpos", "error"] = "error_barrier"
    init: Literal["lqr", "zeros", "given"] = "lqr"
    init_weights: list[float] | None = None
    init_barrier: float = 1.0
    norm_power: NonNeg = 2.0
    floor_error: float | None = 0.5
    floor_barrier: float | None = 1.0
    reset_per_task: bool = False
    extrapolation: Extrapolation = Extrapolation()
    # encounter: the error monomials are of the error rotated into the task's approach direction (x_d' - z' at the
    # task's start), so weights can transfer between encounters met at different headings
    frame: Literal["world", "encounter"] = "world"

    @model_validator(mode="after")
    def _given(self):
        if self.init == "given" and not self.init_weights:
            raise ValueError("critic.init=given needs critic.init_weights")
        if self.frame == "encounter" and self.basis == "poly_relpos":
            raise ValueError("critic.frame=encounter rotates the error monomials; use critic.basis=error_barrier "
                             "or error (poly_relpos has no encounter frame)")
        return self


class BarrierConfig(Strict):
    gain: Pos = 1.0
    eps: Pos = 0.05
    sense_on: NonNeg = 1.5
    sense_off: Pos = 3.0
    box_p: Annotated[float, Field(ge=2)] = 8.0

    @model_validator(mode="after")
    def _band(self):
        if self.sense_off <= self.sense_on:
            raise ValueError(f"sense_off ({self.sense_off}) must be > sense_on ({self.sense_on})")
        return self


class ControlConfig(Strict):
    max: Pos = 5.0
    feedforward: bool = True


class StoreConfig(Strict):
    root: str = "runs"


class Common(Strict):
    """Keys of conf/common.yaml, shared by every stage."""

    store: StoreConfig = StoreConfig()
    seed: Annotated[int, Field(ge=0)] = 0
    progress: bool = True
    basis: BasisConfig = BasisConfig()
    critic: CriticConfig = CriticConfig()
    barrier: BarrierConfig = BarrierConfig()
    control: ControlConfig = ControlConfig()


# ---------------------------------------------------------------- geometry: obstacles, reference, agent
class DiskShape(Strict):
    type: Literal["disk"]
    radius: Pos


class BoxShape(Strict):
    type: Literal["box"]
    width: Pos
    height: Pos


def _increasing_times(rows):
    t = [p[0] for p in rows]
    if any(b <= a for a, b in zip(t, t[1:], strict=False)):
        raise ValueError(f"waypoint times must be strictly increasing, got {t}")
    return rows


class StaticMotion(Strict):
    type: Literal["static"]
    position: Vec2


class DriftSineMotion(Strict):
    type: Literal["drift_sine"]
    start: Vec2
    velocity: Vec2 = [0.0, 0.0]
    amplitude: Vec2 = [0.0, 0.0]
    frequency: Vec2 = [0.0, 0.0]
    phase: Vec2 = [0.0, 0.0]


class WaypointMotion(Strict):
    type: Literal["waypoints"]
    points: Annotated[list[Annotated[list[float], Field(min_length=3, max_length=3)]], Field(min_length=2)]

    @field_validator("points")
    @classmethod
    def _increasing(cls, v):
        return _increasing_times(v)


class ObstacleConfig(Strict):
    name: str
    kind: Literal["dynamic", "static"]
    family: str | None = None   # encounters of one family are occurrences of one task (default: the name)
    shape: Annotated[DiskShape | BoxShape, Field(discriminator="type")]
    motion: Annotated[StaticMotion | DriftSineMotion | WaypointMotion, Field(discriminator="type")]


class ReferenceConfig(Strict):
    waypoints: Annotated[list[Annotated[list[float], Field(min_length=2)]], Field(min_length=2)]

    @field_validator("waypoints")
    @classmethod
    def _increasing(cls, v):
        _increasing_times(v)
        if len({len(p) for p in v}) != 1:
            raise ValueError("every waypoint needs the same length [t, x1, ..., xn]")
        return v


class AgentConfig(Strict):
    x0: list[float]
    radius: Pos = 0.5


def _check_horizon(horizon: float, dt: float, reference: ReferenceConfig | None, what: str):
    if dt >= horizon:
        raise ValueError(f"{what}.dt ({dt}) must be smaller than {what}.horizon ({horizon})")
    if reference is not None and horizon > reference.waypoints[-1][0] + 1e-12:
        raise ValueError(f"{what}.horizon ({horizon}) is past the last reference waypoint time "
                         f"({reference.waypoints[-1][0]})")


class ScenarioRandomize(Strict):
    """What a seed >= 1 perturbs (seed 0 runs the scenario as written): the initial state and obstacle phases."""

    enabled: bool = True
    x0: NonNeg = 0.2                     # std of the initial-state offset (each component)
    time_shift: Vec2 = [-0.5, 0.5]       # seconds an obstacle's clock is shifted (its encounter comes earlier/later)
    phase: Vec2 = [-0.2, 0.2]            # radians added to a drift_sine's phase
    speed_scale: Vec2 = [0.9, 1.1]       # factor on a drift_sine's velocity
    position_jitter: NonNeg = 0.0        # std of an obstacle's position offset (static ones too)


class ScenarioConfig(Strict):
    name: str
    horizon: Pos
    dt: Pos
    agent: AgentConfig
    reference: ReferenceConfig
    obstacles: list[ObstacleConfig]
    randomize: ScenarioRandomize = ScenarioRandomize()

    @model_validator(mode="after")
    def _times(self):
        _check_horizon(self.horizon, self.dt, self.reference, "scenario")
        names = [o.name for o in self.obstacles]
        if len(set(names)) != len(names):
            raise ValueError(f"obstacle names must be unique, got {names}")
        return self


# ---------------------------------------------------------------- offline training
class Randomize(Strict):
    speed_scale: Vec2 = [0.8, 1.2]
    phase: Vec2 = [0.0, 6.283185307179586]
    position_jitter: NonNeg = 0.3
    initial_error: NonNeg = 0.2


class TaskConfig(Strict):
    name: Name
    kind: Literal["dynamic", "static", "validation"]
    horizon: Pos = 6.0
    dt: Pos = 0.002
    agent: AgentConfig | None = None
    reference: ReferenceConfig | None = None
    obstacle: ObstacleConfig | None = None
    randomize: Randomize = Randomize()
    state_low: list[float] = [-1.0, -1.0]
    state_high: list[float] = [1.0, 1.0]

    @model_validator(mode="after")
    def _encounter(self):
        if self.kind != "validation":
            missing = [k for k in ("agent", "reference", "obstacle") if getattr(self, k) is None]
            if missing:
                raise ValueError(f"an encounter task needs {missing}")
            if self.obstacle.kind != self.kind:
                raise ValueError(f"task.kind={self.kind} but its obstacle is {self.obstacle.kind}")
            _check_horizon(self.horizon, self.dt, self.reference, "task")
        if len(self.state_low) != len(self.state_high) or any(
                h <= lo for lo, h in zip(self.state_low, self.state_high, strict=False)):
            raise ValueError("task.state_low must be below task.state_high, elementwise, same length")
        return self


class OfflineMethod(Strict):
    method: Literal["gauss_newton", "gradient", "episodes"] = "episodes"
    samples: Annotated[int, Field(ge=1)] = 16
    states: Annotated[int, Field(ge=1)] = 400
    critic_rate: NonNeg = 1.0
    actor_rate: NonNeg = 10.0
    threshold: Pos = 1e-8
    actor_threshold: Pos = 1e-7
    max_iterations: Annotated[int, Field(ge=1)] = 200
    probe_states: Annotated[int, Field(ge=1)] = 256
    restarts: Annotated[int, Field(ge=0)] = 20
    engine: Literal["numba", "numpy"] = "numba"
    resume: bool = False   # skip a task whose task.h5 is complete and was trained with this config (its hash)


class OfflineConfig(Common):
    plant: PlantConfig
    cost: CostConfig
    offline: OfflineMethod = OfflineMethod()
    task: TaskConfig


# ---------------------------------------------------------------- bank
class BankSpec(Strict):
    name: Name
    tasks: Annotated[list[Name], Field(min_length=1)]
    shrinkage: Annotated[float, Field(ge=0, le=1)] | None = None
    frozen_test: bool = True            # the frozen-weight test of every encounter task (cost of mean vs init)
    frozen_episodes: Annotated[int, Field(ge=1)] = 8


class BankConfig(Common):
    bank: BankSpec


# ---------------------------------------------------------------- online run
class MethodConfig(Strict):
    name: str
    critic_rate: NonNeg = 1.0
    actor_rate: NonNeg = 10.0
    lam: NonNeg = 0.1
    m_sel: Annotated[int, Field(ge=1)] = 2
    # which bank tasks to consolidate toward: the Eq. 17 selection, every task (EWC), random ones, the earlier
    # occurrences of the same task (exact), random tasks of the other kind (other), or none
    consolidation: Literal["selected", "all", "random", "exact", "other", "none"] = "selected"
    # the memory pool: offline = the offline bank only (bank-only memory), online = the run's finished tasks only
    pool: Literal["all", "offline", "online"] = "all"
    # how a recalled task acts: pull (Eq. 22, the EWC term), start (the critic restarts at the recalled weights,
    # no pull), both
    recall: Literal["pull", "start", "both"] = "pull"
    semi_implicit: bool = True
    hjb_threshold: Pos = 0.1
    controller: Literal["learned", "nominal"] = "learned"
    nominal_gain: Pos = 2.0
    shield: bool = False
    cbf_gamma: Pos = 2.0
    cbf_margin: NonNeg = 0.1


class SelectionConfig(Strict):
    name: str = "paper"
    variant: Literal["paper", "calibrated"] = "paper"
    ahead: Pos = 2.0              # calibrated: seconds of reference ahead the encounter states cover
    spread: NonNeg = 0.0          # calibrated: metres off the reference the encounter states also sit (+-, per axis)
    max_cost: Pos | None = None   # consolidate a selected task only if its J is at most this (null: always)
    normalise: bool = False       # calibrated: divide each Eq. 17 term by its spread over the candidates
    w_ac: NonNeg = 0.4
    w_d: NonNeg = 0.3
    w_c: NonNeg = 0.3
    cov_floor: NonNeg = 0.0
    probe: Pos = 0.5
    window: Pos = 2.0
    nodes: Annotated[int, Field(ge=4, le=200)] = 32
    js: Literal["table", "quadrature"] = "table"
    states: Annotated[int, Field(ge=1)] = 50


class TasksConfig(Strict):
    switch: Literal["proximity", "schedule"] = "proximity"
    hysteresis: NonNeg = 0.3
    schedule: list[Annotated[list[Any], Field(min_length=2, max_length=2)]] = []


class RunConfig(Strict):
    name: Name
    diverge_error: Pos = 1000.0   # metres of tracking error past which a run stops as diverged (NaN/Inf always do)
    diverge_weight: Pos = 1.0e6   # largest |W_i| of the critic before a run stops as diverged
    record_every: Annotated[int, Field(ge=1)] = 10
    engine: Literal["numba", "numpy"] = "numba"
    chunk: Annotated[int, Field(ge=1)] = 1000


class OnlineConfig(Common):
    plant: PlantConfig
    cost: CostConfig
    scenario: ScenarioConfig
    method: MethodConfig
    selection: SelectionConfig = SelectionConfig()
    tasks: TasksConfig = TasksConfig()
    bank: BankSpec
    run: RunConfig

    @model_validator(mode="after")
    def _dims(self):
        if self.plant.name not in ("planar_uav", "linear", "custom"):
            raise ValueError(f"scenario runs need a planar vehicle; plant={self.plant.name} has no 2-D position "
                             "that can follow the reference (docs/MODEL.md)")
        n = len(self.scenario.reference.waypoints[0]) - 1
        if len(self.scenario.agent.x0) != n:
            raise ValueError(f"scenario.agent.x0 has {len(self.scenario.agent.x0)} entries, the reference has {n}")
        return self


class ReportConfig(Common):
    run: str | None = None
    compare: str | None = None
    # a multirun folder: sweep.csv, sweep.md and strip plots per metric (typed `sweep=<dir>`: the CLI renames it,
    # since Hydra reads `sweep=` as a choice of the conf/sweep group)
    sweep_dir: str | None = None
    baseline: str | None = None   # compare: the method the paired-by-seed table subtracts (default: alsl)
    out: str | None = None


# Keys that do not change what a stage computes: where it is stored, how it shows progress, whether it resumes.
_NOT_HASHED = ("store", "progress", "offline.resume")


def config_hash(cfg: BaseModel) -> str:
    """SHA-256 (16 hex digits) of a validated config without the keys that do not change the numbers."""
    data = cfg.model_dump(mode="json")
    for key in _NOT_HASHED:
        *parents, last = key.split(".")
        node = data
        for p in parents:
            node = node.get(p, {})
        node.pop(last, None)
    return hashlib.sha256(json.dumps(data, sort_keys=True).encode()).hexdigest()[:16]


def _loc(loc: tuple) -> str:
    # pydantic puts union branch tags (e.g. "disk") into the location; keep only real keys and indices
    parts = []
    for p in loc:
        if isinstance(p, int):
            parts.append(f"[{p}]")
        elif "[" not in str(p) and not str(p).startswith("function-"):
            parts.append(("." if parts else "") + str(p))
    return "".join(parts)


def _lookup(data, loc):
    cur = data
    for p in loc:
        try:
            cur = cur[p]
        except (KeyError, IndexError, TypeError):
            return None
    return cur


def validate(data: dict, model: type[BaseModel]) -> BaseModel:
    """The model built from a resolved config container, or one ConfigError listing every bad key."""
    try:
        return model.model_validate(data)
    except ValidationError as err:
        items = []
        for e in err.errors():
            key = _loc(e["loc"]) or "<root>"
            msg = e["msg"].removeprefix("Value error, ")
            if e["type"] == "extra_forbidden":
                items.append(f"{key}: unknown key")
            elif e["type"] == "missing":
                items.append(f"{key}: missing")
            else:
                val = _lookup(data, [p for p in e["loc"] if _loc((p,))])
                shown = "" if isinstance(val, dict) else f"={val!r}"
                items.append(f"{key}{shown}: {msg}")
        raise ConfigError("invalid config: " + "; ".join(dict.fromkeys(items))) from err
