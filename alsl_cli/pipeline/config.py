"""The validated configuration: pydantic models of every config group, checked first thing in every command.

Hydra composes `conf/`; `validate(container, Model)` (pipeline/validation.py, with the field types and the
strict base model) turns the resolved container into a frozen pydantic model, or raises one `ConfigError`
naming every bad dotted key, its value and the constraint. One subject, the schema, and its cross-field checks
against the plant's sizes; about 700 lines because each config group is a model here.
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import Annotated, Any, Literal, Union

import numpy as np
from pydantic import (
    ConfigDict,
    Field,
    PrivateAttr,
    create_model,
    field_validator,
    model_serializer,
    model_validator,
)

from alsl_cli.engine.numpy_engine import checked_plant
from alsl_cli.engine.online import CONSOLIDATION_RULES
from alsl_cli.engine.step import desired_states, lifted_x0
from alsl_cli.model.basis import BASIS_KINDS
from alsl_cli.model.identity import code_digest
from alsl_cli.model.plants import PLANTS, PlantError, make_plant, riccati, user_plant_class
from alsl_cli.model.reference import Reference
from alsl_cli.model.shapes import SHAPES
from alsl_cli.pipeline.artifacts import LOCK_FILE, RUN_FILE, UNFINISHED, partial_name
from alsl_cli.pipeline.validation import (
    Invalid,
    Name,
    NonNeg,
    Pos,
    Range,
    ScaleRange,
    Strict,
    Vec2,
    config_hash,
    has_bool,
    validate,
)

__all__ = ["OfflineConfig", "BankConfig", "OnlineConfig", "ReportConfig", "validate", "as_matrix", "config_hash",
           "episodes_memory"]

# The fewest time steps a run or training episode may have (horizon / dt): fewer is a typo, not an experiment.
MIN_STEPS = 10
# horizon / dt counts as whole when it is within this relative distance of an integer
GRID_RTOL = 1e-9

# Bounds of the size, count and exponent keys, so that a stage fits this machine class (2 cores, 24 GiB, a few
# sweep jobs side by side) in memory and time; each is checked at validation, so check-config reports it.
# The arrays a stage may hold at once: 4 GiB, so that three sweep jobs fit beside the system.
MEMORY_BUDGET = 4 * 2**30
# 1e8 steps (the max_steps default) is 0.8 GB per float recorded per step; the memory check of the grid
# (episodes_memory) refuses a long grid of a large plant sooner.
MAX_STEPS = 100_000_000
# A plant's states and inputs: the checks build n x n matrices and solve a Riccati equation of that size (n = 2000
# took check-config 171 s), and a degree-2 basis has n (n + 1) / 2 features; the built-in plants have n <= 4.
MAX_STATES = 64
# Critic features d: every step and sampled state holds d x d matrices (M of Eq. 14, the bank's covariances);
# d = 2000 is 32 MB per matrix and about 4e6 multiplications per state and step.
MAX_FEATURES = 2000
# Extrapolation states per step: each costs an HJB term (d x d) per step (8 is the tracking cost's).
MAX_EXTRAPOLATION = 256
# Episodes of one batch (offline.samples, bank.frozen_episodes): each is a whole run's buffers, and gauss_newton
# fits one bootstrap sample per offline.samples (each up to offline.max_iterations Jacobians).
MAX_EPISODES = 1000
# Sampled states of one batch (offline.states, offline.probe_states, selection.states): each holds d x d terms.
MAX_STATES_SAMPLED = 100_000
# Fits of one training (offline.max_iterations, offline.restarts): each is a pass over the sampled states.
MAX_ITERATIONS = 100_000
MAX_RESTARTS = 1000
# Tasks consolidated toward at once (method.m_sel): more than a bank holds is no experiment.
MAX_SELECTED = 1000
# Steps between records or engine calls (run.record_every, run.chunk): a chunk runs to its end before Ctrl-C is
# seen, and 100000 steps at a few microseconds each is under a second.
MAX_CHUNK = 100_000
# The exponent k of sigma / (1 + sigma^T sigma)^k (Eq. 16: 1, alsl's default 2): the kernel takes an integer power
# by k multiplications per state and step (k = 1e8 took 41 s, 1e14 never ends), and past ~10 the normalisation
# underflows the update to nothing (10^(308 / k) bounds sigma^T sigma).
MAX_NORM_POWER = 10.0
# The superellipse exponent p of a box's barrier: |u / half|^p overflows float64 past |u / half| = 10^(308 / p)
# (p >= 1000: the run diverges or its metrics fail, "Residuals are not finite"; uav3 runs up to p = 600 and
# diverges at 800). At 64 that is 66000 half sizes, far past any run's diverge_error; 64 is a box to 1 %.
MAX_BOX_P = 64.0


def _time_grid(bad: list, what: str, horizon: float, dt: float, max_steps: int) -> None:
    """`what`.horizon must be a whole number of `what`.dt steps, between MIN_STEPS and max_steps of them."""
    keys = {f"{what}.dt": dt, f"{what}.horizon": horizon}
    ratio = horizon / dt
    if not math.isfinite(ratio) or ratio > max_steps * (1 + GRID_RTOL):
        bad.append(({f"{what}.dt": dt}, f"makes {ratio:.4g} time steps over {what}.horizon={horizon!r}, more than "
                                        f"max_steps={max_steps} (use a larger {what}.dt, or raise max_steps if the "
                                        "machine has the memory)"))
    elif ratio < MIN_STEPS * (1 - GRID_RTOL):
        bad.append((keys, f"horizon / dt = {ratio:.4g} steps; at least {MIN_STEPS} are needed ({what}.dt <= "
                          f"{what}.horizon / {MIN_STEPS} = {horizon / MIN_STEPS:g})"))
    elif abs(ratio - round(ratio)) > GRID_RTOL * ratio:
        below = horizon / math.ceil(ratio)
        bad.append((keys, f"{what}.horizon / {what}.dt = {ratio:.6g} is not a whole number of steps, so the time "
                          f"grid would not end at the horizon; use a {what}.dt that divides it (e.g. {below:.6g})"))


def _matrix_size(bad: list, key: str, value, size: int, what: str) -> None:
    """cost.Q / cost.R: a scalar, a diagonal list of `size` entries or a `size` x `size` matrix."""
    shape = np.shape(value)
    if shape not in ((), (size,), (size, size)):
        bad.append(({key: value}, f"expected a number, a diagonal list of {size} or a {size}x{size} matrix "
                                  f"({what}), got shape {shape}"))


def _vector_size(bad: list, key: str, value, size: int, what: str) -> None:
    if value is not None and len(value) != size:
        k = len(value)
        bad.append(({key: value}, f"has {k} {'entry' if k == 1 else 'entries'}; expected {size} ({what})"))


def _critic_features(critic, basis, n: int, barrier: bool) -> int:
    """d, the number of critic features, as alsl_cli.model.basis builds them.

    The basis.{min,max}_degree monomials (of e, or of [e; p - z] for a relpos kind) plus the barrier feature (a
    barrier kind with an obstacle).
    """
    kind = BASIS_KINDS[critic.basis]
    dim = n + 2 if kind.relpos else n
    d = sum(math.comb(dim + k - 1, k) for k in range(basis.min_degree, basis.max_degree + 1))
    return d + int(kind.barrier and barrier)



def _step_floats(n: int, m: int, obstacles: int, d: int, extrapolation: int) -> int:
    """float64 values an engine holds per time step of one run or episode.

    The records (state, control, HJB residual, b_q and clearance of each obstacle, critic weights:
    engine/state.Buffers) and the grids (desired state and its rate, feedforward, each obstacle's position,
    velocity and acceleration, the extrapolation draws: engine/state.make_grids).
    """
    return (n + m + 1 + 2 * obstacles + d) + (2 * n + m + 6 * obstacles + extrapolation * (2 * n + 1))


def _state_floats(d: int, m: int) -> int:
    """float64 values of the HJB terms of one sampled state: M (d x d), Jx g (d x m), s0, phi and r0 (Eq. 14)."""
    return d * d + d * m + 2 * d + 1


def _memory(bad: list, keys: dict, floats: float, what: str) -> None:
    """Refuse `keys` (as `bad` items) when the arrays they size pass MEMORY_BUDGET.

    `floats` float64 values of `what`.
    """
    need = 8.0 * floats
    if need > MEMORY_BUDGET:
        bad.append((keys, f"{what} would take about {need / 2**30:.3g} GiB, more than the "
                          f"{MEMORY_BUDGET / 2**30:g} GiB a stage may hold: lower them"))


def episodes_memory(bad: list, keys: dict, horizon: float, dt: float, episodes: int, n: int, m: int, obstacles: int,
                   d: int, extrapolation: int, copies: int = 1) -> None:
    """`_memory` of `episodes` runs of horizon / dt steps side by side (`copies`: a run's records saved too)."""
    steps = round(horizon / dt) + 1
    _memory(bad, keys, copies * steps * episodes * _step_floats(n, m, obstacles, d, extrapolation),
            f"the records of {episodes} x {steps} steps (d={d} critic weights, n={n} states, {extrapolation} "
            "extrapolation states per step)")


def _plant_checks(bad: list, cfg, n: int, m: int, plant: str, barrier: bool, x_lin) -> int | None:
    """The checks both stages make against the plant's n states and m inputs; d, the critic features.

    cost.Q and cost.R sizes, the basis size against MAX_FEATURES (None instead of d when there are more),
    critic.init_weights against it, a stabilising Riccati solution for critic.init=lqr.
    """
    _matrix_size(bad, "cost.Q", cfg.cost.Q, n, f"plant {plant} has n={n} states")
    _matrix_size(bad, "cost.R", cfg.cost.R, m, f"plant {plant} has m={m} inputs")
    c = cfg.critic
    d = _critic_features(c, cfg.basis, n, barrier)
    if d > MAX_FEATURES:
        bad.append(({"critic.basis": c.basis, "basis.min_degree": cfg.basis.min_degree,
                     "basis.max_degree": cfg.basis.max_degree},
                    f"make d={d} critic features over n={n} states (plant {plant}); at most {MAX_FEATURES} (each "
                    "step and sampled state holds d x d matrices): lower basis.max_degree"))
        return None
    if c.init == "given" and c.init_weights is not None and len(c.init_weights) != d:
        bad.append(({"critic.init_weights": c.init_weights},
                    f"has {len(c.init_weights)} entries; the critic basis {c.basis} of degree "
                    f"{cfg.basis.min_degree}..{cfg.basis.max_degree} over n={n} states has d={d} features"))
    if c.init == "lqr" and not bad and x_lin is not None:
        try:
            riccati(cfg.plant.checked, np.asarray(x_lin, float), as_matrix(cfg.cost.Q, n), as_matrix(cfg.cost.R, m),
                    cfg.control.feedforward)
        except PlantError as err:
            bad.append(({"critic.init": "lqr"}, f"{err}; use critic.init=zeros or given"))
    return d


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
        if has_bool(value):   # true/false would read as 1/0
            raise TypeError
        a = np.asarray(value, dtype=float)
    except (TypeError, ValueError):   # a mapping, text, or ragged rows (raised as ValueError: pydantic reports it)
        raise ValueError(f"{name} must be a number, a diagonal list or a square matrix of numbers") from None
    if a.size == 0:
        raise ValueError(f"{name} must not be empty")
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
# a user plant's config dump: the sha256 of its code and of what the code reads (`alsl_cli.model.identity`)
CODE_KEY = "target_sha256"


def _plain(value):
    """A plant parameter's value as JSON data (arrays and tuples as lists, numpy scalars as numbers)."""
    if isinstance(value, np.ndarray | np.generic):
        return value.tolist()
    if isinstance(value, tuple | list):
        return [_plain(v) for v in value]
    if value is None or isinstance(value, bool | int | float | str):
        return value
    return repr(value)


class PlantConfig(Strict):
    """The plant: a registered class and its parameters, or a user class.

    A registered class is one of alsl_cli.model.plants.PLANTS (one per conf/plant/*.yaml); a user class is
    name=custom with plant.target. wind, A and B are the built-in plants' parameters, typed here so their configs
    (and the config hashes artifacts record) stay as they were; a plant added later takes its parameters as
    further plant.<key> entries, checked by its class.
    """

    model_config = ConfigDict(extra="allow", frozen=True, allow_inf_nan=False)
    name: str
    wind: Vec2 = [0.0, 0.0]
    A: list[list[float]] | None = None
    B: list[list[float]] | None = None
    target: str | None = Field(None, description="import path module:Class of a user plant (name=custom)")
    _plant = PrivateAttr(None)
    _code = PrivateAttr(None)   # a user plant's code_digest, taken when it was imported

    @model_validator(mode="after")
    def _build(self):
        """Build the plant and check that its class reads every plant key given.

        A key it does not read would be silently ignored. The plant is built here (a user class imported and
        checked), so check-config refuses what the stage would.
        """
        if self.name != "custom" and self.name not in PLANTS:
            raise ValueError(f"unknown plant {self.name!r}; expected one of {', '.join(sorted(PLANTS))} or custom")
        if self.name == "custom" and not self.target:
            raise ValueError("plant=custom needs plant.target = 'module:Class'")
        try:   # a user class is imported (not called) to learn its parameters
            cls = PLANTS.get(self.name) or user_plant_class(self.target)
        except PlantError as err:
            raise Invalid([({"target": self.target}, str(err))]) from None
        reads = set(getattr(cls, "parameters", tuple)()) | ({"target"} if self.name == "custom" else set())
        given = {k: v for k, v in self._params().items() if k in reads}
        unread = {k: v for k, v in {**self._params(), "target": self.target}.items()
                  if k not in reads and v not in (None, [0.0, 0.0])}
        if unread:
            readers = {k: [n for n, c in sorted(PLANTS.items()) if k in c.parameters()] or
                       (["custom"] if k == "target" else []) for k in unread}
            raise Invalid([(unread, "; ".join(
                (f"read only by plant={', plant='.join(r)}; plant={self.name} ignores it" if r else
                 f"plant={self.name} has no parameter {k!r} (it reads {', '.join(sorted(reads)) or 'none'})")
                for k, r in readers.items()))])
        try:
            self._plant = make_plant(self.name, given, self.target)
        except PlantError as err:
            raise Invalid([({"target": self.target, **given} if self.name == "custom" else given, str(err))]) from None
        n, m = self.dims
        if max(n, m) > MAX_STATES:   # before anything of that size (a Riccati equation, a basis) is built
            keys = {"target": self.target} if self.name == "custom" else {"name": self.name}
            raise Invalid([(keys, f"the plant has n={n} states and m={m} inputs; alsl takes at most {MAX_STATES} "
                                  "of each")])
        if self.name == "custom":   # the code as imported now (its source file may change later)
            self._code = code_digest(cls)
        return self

    def _params(self) -> dict:
        """Every plant.<key> given besides name and target: the typed built-in ones and any further ones."""
        return {"wind": self.wind, "A": self.A, "B": self.B, **(self.model_extra or {})}

    @model_serializer(mode="wrap")
    def _dump(self, handler):
        """A user plant's dump holds its identity: the value of every parameter (defaults too) and `CODE_KEY`.

        So an explicit default is the default, and an edit of the plant's code (its class, what it calls, the
        constants and modules it reads: `code_digest`) changes the config hash (`offline.resume`) and the plant
        signature banks and runs compare. A built-in plant's dump is its config as given (stores made before
        this keep their hashes).
        """
        data = handler(self)
        if self._code is not None:
            data.update({k: _plain(getattr(self._plant, k)) for k in type(self._plant).parameters()})
            data[CODE_KEY] = self._code
        return data

    @property
    def instance(self):
        """The plant object this config names (built once, at validation)."""
        return self._plant

    @property
    def checked(self):
        """The plant behind `numpy_engine.checked_plant`, for the calls validation makes.

        A user plant's call that raises (sys.exit included) or breaks the contract is a PlantFault naming
        plant.target and the call, never an exit 0 or a bare error.
        """
        return checked_plant(self._plant)

    @property
    def dims(self) -> tuple[int, int]:
        """(n, m): the plant's states and inputs."""
        return int(self._plant.n), int(self._plant.m)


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
    # 6: the degree-6 monomials of 6 inputs (poly_relpos of a 4-state plant) are 462 features
    min_degree: Annotated[int, Field(ge=1, le=6)] = 2
    max_degree: Annotated[int, Field(ge=1, le=6)] = 2

    @model_validator(mode="after")
    def _order(self):
        if self.max_degree < self.min_degree:
            raise ValueError(f"max_degree ({self.max_degree}) must be >= min_degree ({self.min_degree})")
        return self


class Extrapolation(Strict):
    count: Annotated[int, Field(ge=0, le=MAX_EXTRAPOLATION)] = 0
    spread_error: NonNeg = 0.5
    spread_position: NonNeg = 1.0
    ahead: NonNeg = 0.0   # s: states on the reference up to `ahead` later (the coming encounter); 0 = around now


class CriticConfig(Strict):
    basis: Literal[tuple(BASIS_KINDS)] = "error_barrier"  # the registered kinds (model/basis.py)
    init: Literal["lqr", "zeros", "given"] = "lqr"
    init_weights: list[float] | None = None
    init_barrier: float = 1.0
    norm_power: Annotated[float, Field(ge=0, le=MAX_NORM_POWER)] = 2.0
    floor_error: float | None = 0.5
    floor_barrier: float | None = 1.0
    # diagonal: floor_error on each diagonal error weight (THEORY.md §5); eigen: on the smallest eigenvalue of the
    # quadratic error weights' matrix P (keeps P positive definite; the diagonal floors alone do not)
    floor_form: Literal["diagonal", "eigen"] = "diagonal"
    reset_per_task: bool = False
    extrapolation: Extrapolation = Extrapolation()
    # encounter: the error monomials are of the error rotated into the task's approach direction (x_d' - z' at the
    # task's start), so weights can transfer between encounters met at different headings
    frame: Literal["world", "encounter"] = "world"

    @model_validator(mode="after")
    def _given(self):
        if self.init == "given" and not self.init_weights:
            raise ValueError("critic.init=given needs critic.init_weights")
        if self.frame == "encounter" and BASIS_KINDS[self.basis].relpos:
            raise ValueError("critic.frame=encounter rotates the error monomials; use critic.basis=error_barrier "
                             f"or error ({self.basis} has no encounter frame)")
        return self


class BarrierConfig(Strict):
    gain: Pos = 1.0
    eps: Pos = 0.05
    sense_on: NonNeg = 1.5
    sense_off: Pos = 3.0
    box_p: Annotated[float, Field(ge=2, le=MAX_BOX_P)] = 8.0
    # below b = eps: clamp (h = k / eps, no gradient: the finite reciprocal barrier as read from Eq. 5) or linear
    # (h's tangent at eps continued, a gradient -k / eps^2 down to contact and inside, THEORY.md §2 / issue 15)
    continuation: Literal["clamp", "linear"] = "clamp"

    @model_validator(mode="after")
    def _band(self):
        if self.sense_off <= self.sense_on:
            raise ValueError(f"sense_off ({self.sense_off}) must be > sense_on ({self.sense_on})")
        return self


class ControlConfig(Strict):
    max: Pos = 5.0
    feedforward: bool = True


class StoreConfig(Strict):
    root: Annotated[str, Field(min_length=1)] = "runs"   # '' would write into the working folder


class Common(Strict):
    """Keys of conf/common.yaml, shared by every stage."""

    store: StoreConfig = StoreConfig()
    seed: Annotated[int, Field(ge=0)] = 0
    # the most time steps (horizon / dt) a run or training episode may have: each step costs memory
    max_steps: Annotated[int, Field(ge=MIN_STEPS, le=MAX_STEPS)] = MAX_STEPS
    progress: bool = True
    allow_failed_jobs: bool = False   # a -m sweep with failed or unfinished jobs exits 0 (else 1, one line)
    basis: BasisConfig = BasisConfig()
    critic: CriticConfig = CriticConfig()
    barrier: BarrierConfig = BarrierConfig()
    control: ControlConfig = ControlConfig()


# ---------------------------------------------------------------- geometry: obstacles, reference, agent
def _shape_config(cls) -> type[Strict]:
    """The config model of a registered shape (alsl_cli.model.shapes.SHAPES): its type tag, its sizes in metres."""
    sizes = {name: (Pos, ...) for name in cls.sizes()}
    return create_model(f"{cls.__name__}Shape", __base__=Strict, type=(Literal[cls.type], ...), **sizes)


# one config model per registered shape, told apart by `type`: a shape added to model/shapes.py is configurable
ShapeConfig = Annotated[Union[tuple(_shape_config(cls) for cls in SHAPES.values())],  # noqa: UP007
                        Field(discriminator="type")]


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
    name: Name   # the group obstacles/<name> of run.h5: the rule of run names (validation._name)
    kind: Literal["dynamic", "static"]
    family: Name | None = None   # encounters of one family are occurrences of one task (default: the name)
    shape: ShapeConfig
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
    # dt against the horizon (whole steps, MIN_STEPS..max_steps of them): _time_grid, in the stage's model
    if reference is not None and horizon > reference.waypoints[-1][0] + 1e-12:
        raise ValueError(f"{what}.horizon ({horizon}) is past the last reference waypoint time "
                         f"({reference.waypoints[-1][0]})")


class ScenarioRandomize(Strict):
    """What a seed >= 1 perturbs (seed 0 runs the scenario as written): the initial state and obstacle phases."""

    enabled: bool = True
    x0: NonNeg = 0.2                     # std of the initial-state offset (each component)
    time_shift: Range = [-0.5, 0.5]      # seconds an obstacle's clock is shifted (its encounter comes earlier/later)
    phase: Range = [-0.2, 0.2]           # radians added to a drift_sine's phase
    speed_scale: ScaleRange = [0.9, 1.1]  # factor on a drift_sine's velocity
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
    speed_scale: ScaleRange = [0.8, 1.2]
    phase: Range = [0.0, 6.283185307179586]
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
    # the error box of gauss_newton / gradient training; null: [-1] * n .. [1] * n of the plant
    state_low: list[float] | None = None
    state_high: list[float] | None = None

    @model_validator(mode="after")
    def _encounter(self):
        if self.kind != "validation":
            missing = [k for k in ("agent", "reference", "obstacle") if getattr(self, k) is None]
            if missing:
                raise ValueError(f"an encounter task needs {missing}")
            if self.obstacle.kind != self.kind:
                raise ValueError(f"task.kind={self.kind} but its obstacle is {self.obstacle.kind}")
            _check_horizon(self.horizon, self.dt, self.reference, "task")
        lo, hi = self.state_low, self.state_high
        if (lo is None) != (hi is None):
            raise Invalid([({"state_low": lo, "state_high": hi}, "give both or neither (null: [-1, 1] per state "
                                                                 "of the plant)")])
        if lo is not None and (len(lo) != len(hi) or any(h <= v for v, h in zip(lo, hi, strict=False))):
            raise Invalid([({"state_low": lo, "state_high": hi}, "state_low must be below state_high, "
                                                                 "elementwise, with one entry per state")])
        return self


class OfflineMethod(Strict):
    method: Literal["gauss_newton", "gradient", "episodes"] = "episodes"
    samples: Annotated[int, Field(ge=1, le=MAX_EPISODES)] = 16
    states: Annotated[int, Field(ge=1, le=MAX_STATES_SAMPLED)] = 400
    critic_rate: NonNeg = 1.0
    actor_rate: NonNeg = 10.0
    threshold: Pos = 1e-8
    early_stop: Literal["sensed", "any"] = "sensed"
    actor_threshold: Pos = 1e-7
    max_iterations: Annotated[int, Field(ge=1, le=MAX_ITERATIONS)] = 200
    probe_states: Annotated[int, Field(ge=1, le=MAX_STATES_SAMPLED)] = 256
    restarts: Annotated[int, Field(ge=0, le=MAX_RESTARTS)] = 20
    engine: Literal["numba", "numpy"] = "numba"
    resume: bool = False   # skip a task whose task.h5 is complete and was trained with this config (its hash)
    overwrite: bool = False   # replace a complete task.h5 trained with another config (else refused, exit 2)


class OfflineConfig(Common):
    """The config of `alsl offline-train`: one task on a plant, its cost and the offline method."""

    plant: PlantConfig
    cost: CostConfig
    offline: OfflineMethod = OfflineMethod()
    task: TaskConfig

    @model_validator(mode="after")
    def _against_plant(self):
        """Check the task against the plant and the method.

        The task's vectors against the plant's n states and m inputs, its time grid, the method against the task
        kind; a task without state ranges gets the plant's [-1, 1]^n.
        """
        n, m = self.plant.dims
        task, bad, plant = self.task, [], self.plant.name
        what = f"plant {plant} has n={n} states"
        encounter = task.kind != "validation"
        if encounter:
            _encounter_grid(bad, "task", task, self.plant.checked, plant, what, self.max_steps)
            if len(self.plant.instance.position) != 2:
                bad.append(({"plant.name": plant}, f"an encounter task (task.kind={task.kind}) needs a plant with a "
                                                   f"2-D position; this one has position "
                                                   f"{tuple(self.plant.instance.position)}"))
        elif self.offline.method == "episodes":
            bad.append(({"offline.method": "episodes", "task.kind": "validation"},
                        f"episodes need an encounter task; task={task.name} is a validation task (use "
                        "offline.method=gauss_newton or gradient)"))
        _vector_size(bad, "task.state_low", task.state_low, n, what)
        _vector_size(bad, "task.state_high", task.state_high, n, what)
        x_lin = (desired_states(self.plant.checked, Reference(np.asarray(task.reference.waypoints, float)), 0.0)[0]
                 if encounter and not bad else np.zeros(n))
        d = _plant_checks(bad, self, n, m, plant, encounter, x_lin)
        if not bad:
            off = self.offline
            if off.method == "episodes":
                episodes_memory(bad, {"task.horizon": task.horizon, "task.dt": task.dt,
                                      "offline.samples": off.samples,
                                      "critic.extrapolation.count": self.critic.extrapolation.count},
                                task.horizon, task.dt, off.samples, n, m, 1, d, self.critic.extrapolation.count)
            else:   # the sampled states' terms and their bootstrap copy
                _memory(bad, {"offline.states": off.states}, 2 * off.states * _state_floats(d, m),
                        f"the HJB terms of {off.states} sampled states of d={d} critic features")
            # build-task-bank takes the terms of the probe states
            _memory(bad, {"offline.probe_states": off.probe_states}, off.probe_states * _state_floats(d, m),
                    f"the HJB terms of {off.probe_states} probe states of d={d} critic features")
        if bad:
            raise Invalid(bad)
        if task.state_low is None:
            filled = task.model_copy(update={"state_low": [-1.0] * n, "state_high": [1.0] * n})
            return self.model_copy(update={"task": filled})
        return self


# ---------------------------------------------------------------- bank
class BankSpec(Strict):
    name: Name
    tasks: Annotated[list[Name], Field(min_length=1)]
    shrinkage: Annotated[float, Field(ge=0, le=1)] | None = None
    fisher: Literal["raw", "normalised"] = "raw"   # Eq. 21 as written, or each state's gradient normalised
    frozen_test: bool = True            # the frozen-weight test of every encounter task (cost of mean vs init)
    frozen_episodes: Annotated[int, Field(ge=1, le=MAX_EPISODES)] = 8
    overwrite: bool = False   # build-task-bank: replace a complete bank.h5 built with another config

    @field_validator("tasks")
    @classmethod
    def _distinct(cls, tasks):
        """A task listed twice would count twice in the bank (two candidates with one set of weights)."""
        twice = sorted({t for t in tasks if tasks.count(t) > 1})
        if twice:
            raise ValueError(f"lists {', '.join(twice)} more than once; each task once")
        return tasks


class BankConfig(Common):
    """The config of `alsl build-task-bank`.

    The bank's plant is its tasks': a built-in one is built by its name from their stored configs. A user plant
    (plant=custom) is a module alsl would import, so it is built only as this command names it
    (``+plant=custom plant.target=module:Class``), never as an artifact does.
    """

    bank: BankSpec
    plant: PlantConfig | None = None


# ---------------------------------------------------------------- online run
class MethodConfig(Strict):
    name: str
    critic_rate: NonNeg = 1.0
    actor_rate: NonNeg = 10.0
    lam: NonNeg = 0.1
    m_sel: Annotated[int, Field(ge=1, le=MAX_SELECTED)] = 2
    # which bank tasks to consolidate toward: the Eq. 17 selection, every task (EWC), random ones, the earlier
    # occurrences of the same task (exact), random tasks of the other kind (other), or none
    consolidation: Literal[tuple(CONSOLIDATION_RULES)] = "selected"   # engine/online.py's rules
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
    # N_i of the fairness term: eq20 (the count of Eq. 19-20 over the bank's and this run's tasks), eq19 (Eq. 19's
    # i(i-1)/2 as printed), run (the selections S_j counts, this run's: one population)
    fairness: Literal["eq20", "eq19", "run"] = "eq20"
    cov_floor: NonNeg = 0.0
    probe: Pos = 0.5
    window: Pos = 2.0
    nodes: Annotated[int, Field(ge=4, le=200)] = 32
    js: Literal["table", "quadrature"] = "table"
    states: Annotated[int, Field(ge=1, le=MAX_STATES_SAMPLED)] = 50


class TasksConfig(Strict):
    switch: Literal["proximity", "schedule"] = "proximity"
    hysteresis: NonNeg = 0.3
    schedule: list[Annotated[list[Any], Field(min_length=2, max_length=2)]] = []


class RunConfig(Strict):
    name: Name
    diverge_error: Pos = 1000.0   # metres of tracking error past which a run stops as diverged (NaN/Inf always do)
    diverge_weight: Pos = 1.0e6   # largest |W_i| of the critic before a run stops as diverged
    record_every: Annotated[int, Field(ge=1, le=MAX_CHUNK)] = 10
    engine: Literal["numba", "numpy"] = "numba"
    chunk: Annotated[int, Field(ge=1, le=MAX_CHUNK)] = 1000
    overwrite: bool = False       # replace a complete run of another config in the run's folder
    fail_on_collision: bool = False   # a complete run that touched an obstacle exits 1 (a sweep counts it)


class OnlineConfig(Common):
    """The config of `alsl online-run`: a scenario on a plant, the method, the selection and the bank."""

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
        """The scenario's vectors against the plant's n states and m inputs, its time grid, the task schedule."""
        plant, sc = self.plant.name, self.scenario
        if not type(self.plant.instance).vehicle or len(self.plant.instance.position) != 2:
            raise ValueError(f"scenario runs need a planar vehicle; plant={plant} has no 2-D position "
                             "that can follow the reference (docs/MODEL.md)")
        n, m = self.plant.dims
        what = f"plant {plant} has n={n} states"
        bad = []
        _encounter_grid(bad, "scenario", sc, self.plant.checked, plant, what, self.max_steps)
        if self.method.controller == "nominal" and not self.plant.instance.has_nominal():
            bad.append(({"method.controller": "nominal"}, f"the nominal law (u = u_ff - K e, or PD on a second-order "
                                                          f"vehicle) needs one input per state or a declared velocity; "
                                                          f"plant {plant} has n={n} states and m={m} inputs"))
        if self.tasks.switch == "schedule":
            _schedule(bad, self.tasks.schedule, [o.name for o in sc.obstacles], sc.name)
        if not sc.obstacles and self.method.consolidation != "none":
            bad.append(({"scenario.obstacles": [], "method.consolidation": self.method.consolidation},
                        f"without obstacles the critic has no barrier feature, so it cannot consolidate toward "
                        f"bank {self.bank.name} (its tasks have one): use method=no_memory"))
        # where online_setup linearises for critic.init=lqr: the scenario's x0, lifted
        x_lin = None if bad else lifted_x0(self.plant.checked, Reference(np.asarray(sc.reference.waypoints, float)),
                                           sc.agent.x0)
        d = _plant_checks(bad, self, n, m, plant, bool(sc.obstacles), x_lin)
        if not bad:   # the run's records, and their copy in the artifact's bytes
            episodes_memory(bad, {"scenario.horizon": sc.horizon, "scenario.dt": sc.dt,
                                  "critic.extrapolation.count": self.critic.extrapolation.count},
                            sc.horizon, sc.dt, 1, n, m, len(sc.obstacles), d, self.critic.extrapolation.count,
                            copies=2)
            _memory(bad, {"selection.states": self.selection.states}, self.selection.states * _state_floats(d, m),
                    f"the HJB terms of {self.selection.states} selection states of d={d} critic features")
        if bad:
            raise Invalid(bad)
        return self


def _encounter_grid(bad: list, key: str, enc, plant, name: str, what: str, max_steps: int) -> None:
    """A task's or scenario's (`key`) time grid, its reference rows and agent.x0, and the plant's lift (THEORY.md §12).

    The reference is a planar position, rows [t, x, y]; agent.x0 a planar position (lifted at t = 0) or a full
    state of the plant's n entries; the plant must lift a position reference to its state (`Plant.lift`).
    """
    _time_grid(bad, key, enc.horizon, enc.dt, max_steps)
    n = plant.n
    width = len(enc.reference.waypoints[0]) - 1
    if width != 2:
        bad.append(({f"{key}.reference.waypoints": enc.reference.waypoints},
                    f"rows [t, x1..x{width}] have {width} entries; expected 2, [t, x, y]: the reference is a planar "
                    f"position, which the plant lifts to its state ({what})"))
    x0 = enc.agent.x0
    if x0 is not None and len(x0) not in (2, n):
        full = f" or {n} (a full state)" if n != 2 else ""
        bad.append(({f"{key}.agent.x0": x0}, f"has {len(x0)} entries; expected 2 (a planar position){full} ({what})"))
    try:
        x_d, xd_dot = plant.lift(*np.zeros((3, 1, 2)))
        if np.shape(x_d) != (1, n) or np.shape(xd_dot) != (1, n):
            raise PlantError(f"{type(plant).__name__}.lift returned shapes {np.shape(x_d)} and {np.shape(xd_dot)} "
                             f"for one sample; expected (1, {n}) each")
    except PlantError as err:
        bad.append(({"plant.name": name}, f"{err}; a scenario or encounter task needs it"))


def _schedule(bad: list, schedule: list, names: list[str], scenario: str) -> None:
    """tasks.schedule rows [t, obstacle]: t a finite number of seconds, the obstacle one of the scenario's."""
    known = ", ".join(names) if names else "none: the scenario has no obstacles"
    for i, row in enumerate(schedule):
        t, name = row
        if isinstance(t, bool) or not isinstance(t, int | float) or not math.isfinite(t):
            bad.append(({f"tasks.schedule[{i}]": row}, f"expected [time in s, obstacle name]; {t!r} is not a "
                                                       "finite number of seconds"))
        if name not in names:
            bad.append(({f"tasks.schedule[{i}]": row}, f"expected [time in s, obstacle name]; {name!r} is not an "
                                                       f"obstacle of scenario {scenario} (obstacles: {known})"))


class ReportConfig(Common):
    """The config of `alsl report`: one of run= (an online run or offline task folder), compare= or sweep=."""

    run: str | None = None
    compare: str | None = None
    # a multirun folder: sweep.csv, sweep.md and strip plots per metric (typed `sweep=<dir>`: the CLI renames it,
    # since Hydra reads `sweep=` as a choice of the conf/sweep group)
    sweep_dir: str | None = None
    baseline: str | None = None   # compare: the method the paired-by-seed table subtracts (default: alsl)
    out: str | None = None

    @model_validator(mode="after")
    def _one_source(self):
        """One of run=, compare= or sweep= (what the report stage refuses, refused here too, so check-config does)."""
        choices = "run=<online run or offline task folder>, compare=<folder of runs> or sweep=<multirun folder>"
        given = {k: v for k, v in (("run", self.run), ("compare", self.compare), ("sweep", self.sweep_dir)) if v}
        if len(given) > 1:
            got = " and ".join(f"{k}={v}" for k, v in given.items())
            raise ValueError(f"report takes one of {choices}, not {'both' if len(given) == 2 else 'all three'} "
                             f"(got {got})")
        if not given:
            raise ValueError(f"report needs {choices}, e.g. run=runs/online/uav3-alsl-s0, "
                             "compare=runs/multirun/online/<date> or sweep=runs/multirun/online/<date>")
        if self.baseline and not self.compare:
            raise ValueError(f"baseline={self.baseline} pairs the runs of compare=<folder of runs>; a single-run or "
                             "sweep report has nothing to pair")
        run_source(self.run)
        if self.out:
            _outside_artifacts(Path(self.out))
        return self


def _outside_artifacts(out: Path) -> None:
    """report out= must not lie in a run, task or bank folder (nothing but its stage writes there)."""
    for folder in (out, *out.resolve().parents):
        held = [f for f in (LOCK_FILE, RUN_FILE, "task.h5", "bank.h5") if (folder / f).exists()]
        if held:
            raise ValueError(f"out={out} is in {folder}, the folder of an artifact (it holds {', '.join(held)}); "
                             "only its stage writes there: give a folder outside it")


def run_source(run: str | None) -> tuple[Path | None, str | None]:
    """The run folder and unfinished status named by report run=.

    (the run folder, None), or (its folder, status) for the unfinished run saved beside a complete one
    (`run=<run>/run.interrupted.h5`, artifacts.partial_name); ValueError for any other file.
    """
    if run is None:
        return None, None
    path = Path(run)
    if not path.is_file():
        return path, None
    status = next((s for s in UNFINISHED if path.name == partial_name(RUN_FILE, s).name), None)
    if status is None:   # e.g. run=<run>/run.h5: the folder is what a report reads
        raise ValueError(f"run= takes a run folder (or an offline task's folder), or an unfinished run saved beside "
                         f"a complete one ({', '.join(partial_name(RUN_FILE, s).name for s in UNFINISHED)}), not "
                         f"another file: got run={run}; give its folder, run={path.parent}")
    return path.parent, status


