"""The four pipeline stages on validated configs: offline-train, build-task-bank, online-run, report.

Each stage reads its inputs through `artifacts.read_artifact`, does the math through the math modules and
writes one versioned artifact atomically. The CLI (alsl_cli.cli.commands) is a thin shell around these functions.

One subject, a little over 600 lines: orchestrating the stages and refusing inputs they cannot use (another
config, plant, cost or basis; an unfinished task; a copied artifact). The math is the model layer's, the names
of what they write :mod:`alsl_cli.pipeline.names`', a run's summary :mod:`alsl_cli.pipeline.summary`'.
"""

from __future__ import annotations

import hashlib
import json
import re
import shlex
import time
from collections.abc import Callable
from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np

from alsl_cli.engine.numpy_engine import checked_plant
from alsl_cli.engine.online import BankTask, run_online
from alsl_cli.engine.state import S_TRAIN, OnlineSettings
from alsl_cli.engine.step import desired_states, fit_initial_actor, lifted_x0, sample_contexts
from alsl_cli.engine.train import _terms, episode_costs, train_batch, train_episodes
from alsl_cli.model.basis import STATE_COLUMNS, Context, encounter_frame
from alsl_cli.model.consolidation import task_memory
from alsl_cli.model.metrics import forgetting, selection_outcome, summarise
from alsl_cli.model.obstacles import perturbed
from alsl_cli.model.plants import PLANTS
from alsl_cli.model.reference import Reference
from alsl_cli.model.selection import SelectionWeights
from alsl_cli.model.shapes import shape_from_attrs
from alsl_cli.pipeline import build
from alsl_cli.pipeline.artifacts import (
    BANK_REQUIRED,
    TASK_REQUIRED,
    UNFINISHED,
    artifact_bytes,
    collect_provenance,
    folder_lock,
    parse_json,
    partial_name,
    read_artifact,
    reading,
    write_artifact,
    write_sealed,
)
from alsl_cli.pipeline.config import (
    CODE_KEY,
    OfflineConfig,
    OnlineConfig,
    config_hash,
    episodes_memory,
    validate,
)
from alsl_cli.pipeline.configdiff import config_changes, describe_changes
from alsl_cli.pipeline.errors import ArtifactError, ConfigError
from alsl_cli.pipeline.names import (
    ALLOW_NONFINITE,
    BANK_FILE,
    BANK_SCHEMA,
    BANKS,
    NO_SHAPE,
    OFFLINE,
    ONLINE,
    RUN_FILE,
    RUN_SCHEMA,
    SHAPE,
    STATUS,
    SUMMARY_FILE,
    TASK_FILE,
    TASK_SCHEMA,
    Bank,
    Cost,
    Frozen,
    Run,
    Task,
)
from alsl_cli.pipeline.summary import (
    KEYS,
    BankRecord,
    FrozenTest,
    RunSummary,
    Timing,
    summary_record,
    write_summary,
)
from alsl_cli.pipeline.validation import Invalid
from alsl_cli.pipeline.yaml_guard import load_text

__all__ = ["task_path", "bank_path", "Trained", "Written", "task_status", "finished_task", "offline_train",
           "build_task_bank", "online_setup", "OnlineSetup", "online_run", "seeded_scenario", "plant_signature"]

Progress = Callable[[float], None] | None


def task_path(root: str | Path, task: str) -> Path:
    """Where offline-train writes task `task`: ``<root>/offline/<task>/task.h5``."""
    return Path(root) / OFFLINE / task / TASK_FILE


def bank_path(root: str | Path, bank: str) -> Path:
    """Where build-task-bank writes bank `bank`: ``<root>/bank/<bank>/bank.h5``."""
    return Path(root) / BANKS / bank / BANK_FILE


def _destination(target: Path, schema: str, status: str) -> tuple[Path, Path | None]:
    """Where an artifact of `status` is written, and the complete artifact it must not replace (or None).

    A complete artifact is never replaced by an unfinished one: an interrupted or diverged result goes beside
    it (artifacts.partial_name, e.g. run.interrupted.h5). Anything else (no file, an unfinished or unreadable
    one) is replaced.
    """
    if status == "complete" or not target.exists():
        return target, None
    try:
        art = read_artifact(target, schema)
    except ArtifactError:
        return target, None
    if art.attrs.get(STATUS, "complete") != "complete":
        return target, None
    return partial_name(target, status), target


def plant_signature(plant_cfg) -> dict:
    """What learned weights depend on in the plant: its validated config (name, wind, A, B, target).

    A user plant's also holds every parameter's value and the digest of its code (`config.CODE_KEY`).
    """
    return plant_cfg.model_dump(mode="json")


def _describe_plant(sig: dict) -> str:
    # the parameters the named plant reads (a double integrator's signature also holds the typed wind default)
    cls = PLANTS.get(sig.get("name"))
    reads = set(cls.parameters()) if cls is not None else {"target"} if sig.get("name") == "custom" else None
    extra = ", ".join(f"{k}={v}" for k, v in sig.items()
                      if k != "name" and v is not None and (reads is None or k in reads))
    return f"plant={sig.get('name')}" + (f" ({extra})" if extra else "")


_ABSENT = object()


def _plant_difference(theirs: dict, ours: dict, their_side: str, our_side: str) -> str:
    """What differs between two plant signatures, naming each parameter (or the code) and its two values."""
    def show(sig, key):
        return "(none)" if key not in sig else f"{str(sig[key])[:12]}..." if key == CODE_KEY else json.dumps(sig[key])
    parts = []
    for key in sorted(set(theirs) | set(ours), key=lambda k: (k == CODE_KEY, k)):
        if theirs.get(key, _ABSENT) == ours.get(key, _ABSENT):
            continue
        what = (f"the code of {ours.get('target') or theirs.get('target')} (sha256 of it and of what it reads)"
                if key == CODE_KEY else f"plant.{key}")
        parts.append(f"{what}: {show(theirs, key)} {their_side}, {show(ours, key)} {our_side}")
    return "; ".join(parts) or "(no difference)"


def _unseen_difference(theirs: dict, ours: dict, their_side: str, our_side: str) -> str:
    """" (what differs)" when the two plants' descriptions read the same (a user plant's code or defaults), else ""."""
    if _describe_plant(theirs) != _describe_plant(ours):
        return ""
    return f" ({_plant_difference(theirs, ours, their_side, our_side)})"


def _shape_attrs(shape) -> dict:
    """The artifact attributes of an obstacle shape (Shape.attrs), or of none (a validation task)."""
    return shape.attrs() if shape is not None else {SHAPE: NO_SHAPE}


class TaskModel:
    """The plant, reference, obstacle, basis and learning settings of one offline task config."""

    def __init__(self, cfg: OfflineConfig):
        self.cfg = cfg
        # built and checked once, when the config was validated; a user plant's calls checked as they are made
        self.plant = checked_plant(cfg.plant.instance)
        task = cfg.task
        self.encounter = task.kind != "validation"
        n = self.plant.n
        if self.encounter:
            self.reference = build.make_reference(task.reference, n)
            self.obstacle = build.make_obstacles([task.obstacle])[0]
            self.agent_radius = task.agent.radius
        else:
            self.reference = Reference(None, n)
            self.obstacle = None
            self.agent_radius = 0.5
        shape = self.obstacle.shape if self.obstacle else None
        self.basis = build.make_task_basis(cfg, self.plant, shape, self.agent_radius)
        if cfg.critic.frame == "encounter" and self.encounter:
            # the task's encounter frame: its approach direction at the start (every episode shares it)
            self.basis = self.basis.with_frame(encounter_frame(self.reference.velocity(0.0),
                                                               self.obstacle.motion.velocity_at(0.0), n,
                                                               self.plant.position,
                                                               self.plant.velocity))
        self.params = build.learning_params(cfg, self.plant, self.basis, cfg.offline.critic_rate,
                                            cfg.offline.actor_rate)

    def terms(self, ctx: Context):
        return _terms(self.basis, self.plant, self.params, ctx, self.obstacle, self.agent_radius)


# --------------------------------------------------------------------------- offline-train
@dataclass(frozen=True)
class Trained:
    """What offline-train wrote.

    The artifact, its status (complete | interrupted | diverged) and, for a stopped one, where and why
    (" at t = ..." or " (episode ...)") and the complete task.h5 it did not replace.
    """

    path: Path
    status: str
    detail: str = ""
    kept: Path | None = None   # the complete artifact of the same name this unfinished one was saved beside




def task_status(art) -> str:
    """A task artifact's status: complete, interrupted or diverged (complete for files written before it existed)."""
    status = art.attrs.get(STATUS, "complete")
    if not isinstance(status, str) or status not in ("complete", *UNFINISHED):
        raise ArtifactError(f"{art.path} has status {status!r}, expected 'complete', 'interrupted' or 'diverged'")
    return status


def finished_task(cfg: OfflineConfig) -> tuple[Path | None, str]:
    """offline.resume: whether the task's artifact can be kept, and why.

    (the task's artifact, why) if it is complete and was trained with this config (same config hash), else
    (None, why it is trained again).
    """
    path = task_path(cfg.store.root, cfg.task.name)
    if not path.exists():
        return None, "no task.h5 yet"
    try:
        art = read_artifact(path, TASK_SCHEMA)
        status = task_status(art)
    except ArtifactError as err:
        return None, f"the existing one is unusable ({err})"
    digest, ours = art.attrs.get(Task.CONFIG_HASH), config_hash(cfg)
    if status != "complete":
        return None, f"the existing one is {status}"
    if digest != ours:
        try:   # the plant's part of the difference, when the task recorded its plant
            trained, sig = _json_attr(path, art, Task.PLANT_SIGNATURE), plant_signature(cfg.plant)
            plant = "" if trained == sig else f"; its plant differs: {_plant_difference(trained, sig, 'then', 'now')}"
        except (KeyError, TypeError, ValueError, AttributeError):
            plant = ""
        return None, f"the existing one was trained with another config (hash {digest}, this one {ours}{plant})"
    return path, f"complete, same config (hash {ours})"


def offline_train(cfg: OfflineConfig, overrides: list[str], config_yaml: str, progress: Progress = None) -> Trained:
    """Train one task and write <store.root>/offline/<task>/task.h5 (THEORY.md §8).

    Status interrupted or diverged if it was stopped early: the weights of the last finished checkpoint are
    kept, and the bank refuses it; beside a complete task.h5 as task.<status>.h5. The task folder is locked
    for the whole training (one writer); a complete task of another config there is not replaced unless
    offline.overwrite (:func:`refuse_other_config`).
    """
    with folder_lock(task_path(cfg.store.root, cfg.task.name).parent):
        refuse_other_config(task_path(cfg.store.root, cfg.task.name), TASK_SCHEMA, config_yaml,
                            cfg.offline.overwrite or cfg.offline.resume, "task.name", "offline.overwrite")
        return _offline_train(cfg, overrides, config_yaml, progress)


def _offline_train(cfg: OfflineConfig, overrides: list[str], config_yaml: str, progress: Progress) -> Trained:
    m = TaskModel(cfg)
    off = cfg.offline
    rng = np.random.default_rng(cfg.seed)
    x_lin = desired_states(m.plant, m.reference, 0.0)[0]   # the lifted desired state at t = 0 (0: a validation task)
    W0 = build.initial_critic(cfg, m.plant, m.basis, m.params, x_lin)
    if off.method == "episodes":   # an encounter task: OfflineConfig refuses episodes on a validation task
        res = train_episodes(m.basis, m.plant, m.reference, m.obstacle, m.agent_radius, W0, m.params,
                             cfg.task.horizon, cfg.task.dt, off.samples, cfg.task.randomize, off.threshold,
                             off.probe_states, rng, progress, off.engine, off.early_stop == "sensed")
    else:
        res = train_batch(off.method, m.basis, m.plant, m.reference, m.obstacle, m.agent_radius, W0, m.params,
                          cfg.task.horizon if m.encounter else np.inf, off.states, off.samples,
                          cfg.task.state_low, cfg.task.state_high, off.critic_rate, off.threshold,
                          off.max_iterations, off.probe_states, rng, off.restarts)
        if progress:
            progress(1.0)
    datasets = {
        Task.CRITIC_WEIGHTS: res.W, Task.CRITIC_INIT: W0, Task.CRITIC_SAMPLES: res.samples,
        Task.CRITIC_EXPONENTS: m.basis.exponent_table, Task.CRITIC_FEATURE_NAMES: m.basis.feature_names,
        Task.CRITIC_FRAME: m.basis.T,
        Task.ACTOR_WEIGHTS: res.Wu, Task.RESIDUAL: res.residual, Task.PROBE_STATES: res.probe.stack(),
    }
    for key, val in res.diagnostics.items():
        datasets[Task.train(key)] = np.asarray(val)
    status = res.stop if res.stop in UNFINISHED else "complete"
    detail = ""
    if res.stop == "diverged":
        detail = (f" ({res.diverged}: the state or critic weights are not finite, or a weight passed "
                  f"|W_i| = {S_TRAIN.diverge_weight:g})")
    elif status == "interrupted" and res.t_end is not None:
        detail = f" at t = {res.t_end:.3f} s of {cfg.task.horizon:g} s"
    root = {Task.NAME: cfg.task.name, Task.KIND: cfg.task.kind, Task.METHOD: off.method, Task.STOP_REASON: res.stop,
            STATUS: status, Task.CONFIG_HASH: config_hash(cfg), Task.PLANT_SIGNATURE: json.dumps(plant_signature(cfg.plant)),
            Task.BASIS: m.basis.kind, Task.PLANT: cfg.plant.name, Task.N: m.plant.n, Task.M: m.plant.m,
            Task.AGENT_RADIUS: m.agent_radius, **_shape_attrs(m.obstacle.shape if m.obstacle else None)}
    if res.t_end is not None:
        root[Task.T_END] = res.t_end
    if status != "complete":
        root[ALLOW_NONFINITE] = True   # e.g. the clearance of episodes stopped before their first checkpoint
    attrs = {"/": root, Task.PROBE_STATES: {Task.COLUMNS: STATE_COLUMNS}}
    path, kept = _destination(task_path(cfg.store.root, cfg.task.name), TASK_SCHEMA, status)
    write_artifact(path, TASK_SCHEMA, datasets, attrs, collect_provenance(overrides, config_yaml))
    return Trained(path, status, detail, kept)


# --------------------------------------------------------------------------- build-task-bank
def cost_signature(cost_name: str, P) -> dict:
    """What a bank's weights depend on beyond the basis: the cost (Q, R) and the barrier gain they were learned for."""
    return {Cost.NAME: cost_name, Cost.Q: np.asarray(P.Q).tolist(), Cost.R_INV: np.asarray(P.R_inv).tolist(),
            Cost.BARRIER_GAIN: float(P.barrier.gain)}


def _same_cost(a: dict, b: dict) -> bool:
    # configs give costs exactly; only R^-1's round-off is tolerated
    def close(x, y):
        return np.shape(x) == np.shape(y) and np.allclose(x, y, rtol=1e-12, atol=0.0)
    return all(close(a[key], b[key]) for key in (Cost.Q, Cost.R_INV, Cost.BARRIER_GAIN))


def _describe_cost(c: dict) -> str:
    def diag(key):
        return [float(f"{v:.6g}") for v in np.diag(np.atleast_2d(c[key]))]
    return (f"cost={c[Cost.NAME]} (Q diag {diag(Cost.Q)}, R^-1 diag {diag(Cost.R_INV)}, barrier gain "
            f"{c[Cost.BARRIER_GAIN]:.6g})")


def stored_config(art) -> dict:
    """The resolved config an artifact was written with (provenance/config), without Hydra's node."""
    data = load_text(art.config_yaml, f"{art.path}: its stored config (provenance/config)")
    if not isinstance(data, dict):
        raise ArtifactError(f"{art.path}: its stored config (provenance/config) is not a mapping")
    return {k: v for k, v in data.items() if k != "hydra"}


def _task_config(path: Path, art, own_plant: dict | None) -> dict:
    """A bank task's stored config, with the plant it may be built with.

    Reading an artifact imports nothing it names: a stored user plant (plant=custom, its plant.target a module)
    is compared as text with the plant the command names (`own_plant`, its resolved plant section) and built from
    the command's; a built-in plant is built by name (alsl's own classes) unless the command names a plant, which
    every task must then match.

    Raises
    ------
    ArtifactError
        A stored user plant the command does not name, or a stored plant other than the command's.
    """
    stored = stored_config(art)
    plant = stored.get("plant")
    if not isinstance(plant, dict) or (own_plant is None and plant.get("name") != "custom"):
        return stored   # a built-in plant by name (or no plant: validation names what is missing)
    if own_plant is None:
        target = str(plant.get("target"))[:200]
        # the suggestion repeats the target only if it reads as an import path (the artifact's text is anything)
        shown = target if re.fullmatch(r"[\w.]+:[\w.]+", target) else "module:Class"
        raise ArtifactError(f"{path}: trained on the user plant plant.target={target!r}; alsl imports no module an "
                            "artifact names: if you trust that module, name the plant in the command "
                            f"(`alsl build-task-bank +plant=custom plant.target={shown}` and the task's other "
                            "plant.<key> values)")
    changes = config_changes({"plant": plant}, {"plant": own_plant}, ignore=())
    if changes:
        raise ArtifactError(f"{path}: trained on another plant than the command names ({describe_changes(changes)}; "
                            "stored -> command)")
    return {**stored, "plant": own_plant}


def _read_task(root, name: str):
    path = task_path(root, name)
    if not path.exists():
        raise ArtifactError(f"{path} does not exist: make it with `alsl offline-train task={name} store.root={root}`")
    art = read_artifact(path, TASK_SCHEMA, required=TASK_REQUIRED)
    status = task_status(art)
    if status != "complete":
        raise ArtifactError(f"{path} is {status} (its training stopped early); train it again with "
                            f"`alsl offline-train task={name} offline.resume=true`")
    held = art.attrs.get(Task.NAME)
    if not isinstance(held, str) or held != name:
        raise ArtifactError(f"{path} holds task {held!r}, not {name!r} (a task.h5 copied into "
                            f"another task's folder?); train it with `alsl offline-train task={name}`")
    return path, art


def build_task_bank(cfg, overrides: list[str], config_yaml: str, progress: Progress = None) -> Path:
    """Fit N(mu, Sigma) and the Fisher diagonal of every task of the bank; write <store.root>/bank/<name>/bank.h5."""
    with folder_lock(bank_path(cfg.store.root, cfg.bank.name).parent):
        refuse_other_config(bank_path(cfg.store.root, cfg.bank.name), BANK_SCHEMA, config_yaml, cfg.bank.overwrite,
                            "bank.name", "bank.overwrite")
        return _build_task_bank(cfg, overrides, config_yaml, progress)


def _build_task_bank(cfg, overrides: list[str], config_yaml: str, progress: Progress) -> Path:
    datasets, attrs, inputs = {}, {}, []
    exps, cost, plant, frozen = None, None, None, {}
    own_plant = ((load_text(config_yaml, "the composed config", ConfigError, None) or {}).get("plant")
                 if cfg.plant is not None else None)
    for i, name in enumerate(cfg.bank.tasks):
        path, art = _read_task(cfg.store.root, name)
        inputs.append(art)
        with reading(path):  # a stored config, attribute or shape this alsl cannot use is the artifact's fault
            tcfg = validate(_task_config(path, art, own_plant), OfflineConfig)
            sig = plant_signature(tcfg.plant)
            trained = _json_attr(path, art, Task.PLANT_SIGNATURE) if Task.PLANT_SIGNATURE in art.attrs else None
            if trained is None and CODE_KEY in sig:   # a user plant's code cannot be checked against what it was
                raise ArtifactError(f"{path}: trained before alsl recorded a user plant's code, so this plant "
                                    f"({tcfg.plant.target}) cannot be checked against the one it was trained on; "
                                    f"train it again with `alsl offline-train task={name}`")
            if trained is not None and trained != sig:
                raise ArtifactError(f"{path}: its plant has changed since it was trained ("
                                    f"{_plant_difference(trained, sig, 'then', 'now')}); train it "
                                    f"again with `alsl offline-train task={name}`")
            if plant is None:
                plant = sig
            elif sig != plant:
                raise ArtifactError(f"{path}: trained on {_describe_plant(sig)}, the bank's first task "
                                    f"({cfg.bank.tasks[0]}) on {_describe_plant(plant)}"
                                    f"{_unseen_difference(sig, plant, 'here', 'there')}; every bank task needs "
                                    "one plant")
            m = TaskModel(tcfg)
            sig = cost_signature(tcfg.cost.name, m.params)
            if cost is None:
                cost = sig
            elif not _same_cost(cost, sig):
                raise ArtifactError(f"{path}: trained with {_describe_cost(sig)}, the bank's first task "
                                    f"({cfg.bank.tasks[0]}) with {_describe_cost(cost)}; every bank task needs one cost")
            if exps is None:
                exps = art[Task.CRITIC_EXPONENTS]
            elif not np.array_equal(exps, art[Task.CRITIC_EXPONENTS]):
                raise ArtifactError(f"{path}: its critic basis differs from the bank's first task "
                                    f"({cfg.bank.tasks[0]}); every bank task needs the same basis")
            ctx = Context.unstack(art[Task.PROBE_STATES], m.plant.n)
            samples = art[Task.CRITIC_SAMPLES]
            if len(samples) < 2 or not np.ptp(samples, axis=0).any():
                # a point, not a distribution: Eq. 19's divergence and Eq. 21's Gaussian need a spread
                at = f" at t = {float(art.attrs[Task.T_END]):g} s" if Task.T_END in art.attrs else ""
                raise ArtifactError(f"{path}: its {len(samples)} critic weight samples have no spread (training "
                                    f"stopped as {art.attrs[Task.STOP_REASON]!r}{at}): retrain it, e.g. with "
                                    "offline.early_stop=sensed and offline.samples >= 2")
            mean, cov, fisher = task_memory(samples, m.terms(ctx), cfg.bank.shrinkage, cfg.bank.fisher == "normalised")
            g = Bank.task(name)
            datasets.update({f"{g}/{Bank.MEAN}": mean, f"{g}/{Bank.COV}": cov, f"{g}/{Bank.FISHER}": fisher,
                             f"{g}/{Bank.PROBE_STATES}": art[Task.PROBE_STATES],
                             f"{g}/{Bank.WEIGHTS}": art[Task.CRITIC_WEIGHTS],
                             f"{g}/{Bank.FRAME}": art.datasets.get(Task.CRITIC_FRAME, np.eye(m.plant.n))})
        if cfg.bank.frozen_test and m.encounter:   # outside `reading`: too many episodes is this config's fault
            _frozen_test_fits(cfg.bank.frozen_episodes, name, tcfg, m.plant, len(exps))
        with reading(path):
            if cfg.bank.frozen_test and m.encounter:
                init = art[Task.CRITIC_INIT]
                costs = episode_costs(m.basis, m.plant, m.reference, m.obstacle, m.agent_radius,
                                      {Frozen.INIT: init, Frozen.BANK_MEAN: mean}, init, m.params,
                                      tcfg.task.horizon, tcfg.task.dt, cfg.bank.frozen_episodes, tcfg.task.randomize,
                                      tcfg.seed, tcfg.offline.engine)
                datasets.update({f"{g}/{Bank.FROZEN}/{k}": v for k, v in costs.items()})
                frozen[name] = {k: float(np.mean(v)) for k, v in costs.items()}
            attrs[g] = {Bank.KIND: art.attrs[Task.KIND], Bank.INDEX: i + 1,
                        Bank.STOP_REASON: art.attrs[Task.STOP_REASON], **_shape_attrs(shape_from_attrs(art.attrs))}
        if progress:
            progress((i + 1) / len(cfg.bank.tasks))
    datasets[Bank.EXPONENTS] = exps
    attrs["/"] = {Bank.NAME: cfg.bank.name, Bank.TASK_NAMES: list(cfg.bank.tasks), Bank.COST: json.dumps(cost),
                  Bank.PLANT: json.dumps(plant), Bank.FISHER_FORM: cfg.bank.fisher}
    path = write_artifact(bank_path(cfg.store.root, cfg.bank.name), BANK_SCHEMA, datasets, attrs,
                          collect_provenance(overrides, config_yaml, inputs))
    write_summary(path.parent / SUMMARY_FILE, BankRecord(bank=cfg.bank.name, cost=cost, frozen_test=FrozenTest.of(frozen)))
    return path


def _frozen_test_fits(episodes: int, task: str, tcfg: OfflineConfig, plant, d: int) -> None:
    """Refuse (ConfigError, exit 2) a frozen-weight test whose episodes pass the memory budget.

    The check offline.samples had at training, on the task's own grid, with bank.frozen_episodes.
    """
    bad, t = [], tcfg.task
    episodes_memory(bad, {"bank.frozen_episodes": episodes}, t.horizon, t.dt, episodes, plant.n, plant.m, 1, d,
                    tcfg.critic.extrapolation.count)
    if bad:
        raise ConfigError(f"invalid config: {Invalid(bad)} (the frozen-weight test of task {task}, on its grid of "
                          f"task.horizon={t.horizon:g} s / task.dt={t.dt:g} s)")


def bank_recipe(cfg: OnlineConfig) -> str:
    """The commands that build, in a store of its own, a bank this run can consolidate toward.

    Every key the bank is checked against, as the run has it: the plant and its parameters, the cost (Q, R) and
    barrier gain, the critic basis, the bank's name, tasks and settings; the store is named by a digest of
    them, so another cost never meets this one's tasks there. Following it, the run passes the bank's checks.
    """
    def value(v) -> str:   # as Hydra's grammar reads it back: a module:Class as is, numbers and lists as JSON
        return v if isinstance(v, str) else json.dumps(v, separators=(",", ":"))

    cls = PLANTS.get(cfg.plant.name)
    reads = cls.parameters() if cls is not None else {"target", *(cfg.plant.model_extra or {})}
    plant = [f"++plant.{k}={value(v)}" for k, v in plant_signature(cfg.plant).items() if k in reads and v is not None]
    keys = [f"plant={cfg.plant.name}", *plant, f"cost={cfg.cost.name}",
            *(f"cost.{k}={value(getattr(cfg.cost, k))}" for k in ("Q", "R")),
            f"barrier.gain={cfg.barrier.gain!r}", f"critic.basis={cfg.critic.basis}",
            f"basis.min_degree={cfg.basis.min_degree}", f"basis.max_degree={cfg.basis.max_degree}"]
    b = cfg.bank
    store = f"{cfg.store.root}/{cfg.cost.name}-{hashlib.sha256(' '.join(keys).encode()).hexdigest()[:8]}"
    bank = [f"bank.name={b.name}", f"bank.tasks=[{','.join(b.tasks)}]", f"bank.fisher={b.fisher}",
            f"bank.shrinkage={json.dumps(b.shrinkage)}"]

    def command(*args: str) -> str:
        return "`alsl " + " ".join(shlex.quote(a) for a in args) + "`"

    tasks = "task=" + ",".join(b.tasks)
    # a user plant is built by a bank only as its command names it (alsl imports no module a task.h5 names)
    named = [] if cls is not None else [f"+plant={cfg.plant.name}", *plant]
    return (f"build one with this run's plant, cost and basis in a store of its own: "
            f"{command('offline-train', '-m', tasks, *keys, 'store.root=' + store)}, then "
            f"{command('build-task-bank', *named, *bank, 'store.root=' + store)}, then run this again with "
            f"store.root={store}")


def load_bank(path: Path, exponents: np.ndarray, cost: dict | None = None, plant: dict | None = None,
              recipe: str = ""):
    """The bank's tasks and the artifact they were read from (its sha256 is of the bytes used).

    The tasks are checked against the online basis and (if given) the online cost and plant signatures; a
    refusal ends with `recipe` (:func:`bank_recipe`), how to build one that passes.
    """
    if not path.exists():
        raise ArtifactError(f"{path} does not exist: make it with `alsl build-task-bank bank.name={path.parent.name} "
                            f"store.root={path.parent.parent.parent}`")
    art = read_artifact(path, BANK_SCHEMA, required=BANK_REQUIRED)
    with reading(path):
        if art.attrs.get(Bank.NAME) != path.parent.name:
            raise ArtifactError(f"{path} holds bank {art.attrs.get(Bank.NAME)!r}, not {path.parent.name!r} (a bank.h5 "
                                f"copied into another bank's folder?); build it with `alsl build-task-bank "
                                f"bank.name={path.parent.name}`")
        banked = _json_attr(path, art, Bank.PLANT) if plant is not None and Bank.PLANT in art.attrs else plant
        if banked != plant:
            raise ArtifactError(f"{path}: its tasks were learned on {_describe_plant(banked)}, this run uses "
                                f"{_describe_plant(plant)}{_unseen_difference(banked, plant, 'in the bank', 'here')}"
                                f"; {recipe or 'build a bank for this plant in its own store.root'}")
        if art.attrs.get(Bank.FISHER_FORM, "raw") not in ("raw", "normalised"):
            raise ArtifactError(f"{path}: attribute {Bank.FISHER_FORM}={art.attrs[Bank.FISHER_FORM]!r}, expected "
                                "'raw' or 'normalised'")
        return _bank_tasks(path, art, exponents, cost, recipe), art


def _json_attr(path: Path, art, name: str) -> dict:
    """An artifact's JSON attribute (a plant or cost signature): a mapping, nested no deeper than any alsl writes."""
    value = parse_json(art.attrs[name], f"{path}: cannot read its {name!r} attribute")
    if not isinstance(value, dict):
        raise ArtifactError(f"{path}: its {name!r} attribute holds a {type(value).__name__}, expected a mapping")
    return value


def _bank_tasks(path: Path, art, exponents: np.ndarray, cost: dict | None, recipe: str) -> list[BankTask]:
    if not np.array_equal(art[Bank.EXPONENTS], exponents):
        raise ArtifactError(f"{path}: the bank's critic basis ({art[Bank.EXPONENTS].shape[0]} features) differs from "
                            f"this run's ({exponents.shape[0]}); "
                            f"{recipe or 'rebuild the bank with the same critic settings'}")
    if cost is not None and Bank.COST in art.attrs:
        bank_cost = _json_attr(path, art, Bank.COST)
        if not _same_cost(bank_cost, cost):
            raise ArtifactError(
                f"{path}: its tasks were learned with {_describe_cost(bank_cost)}, this run uses "
                f"{_describe_cost(cost)}; consolidating toward weights of another cost is meaningless: "
                f"{recipe or 'build a bank with this cost in its own store.root'}")
    d = exponents.shape[0]
    out = []
    for name in art.attrs[Bank.TASK_NAMES]:
        g = Bank.task(name)
        for key, shp in ((Bank.MEAN, (d,)), (Bank.COV, (d, d)), (Bank.FISHER, (d,))):
            if f"{g}/{key}" not in art.datasets or art[f"{g}/{key}"].shape != shp:
                raise ArtifactError(f"{path}: dataset {g}/{key} is missing or not of shape {shp}")
        mean, cov, fisher = (art[f"{g}/{key}"] for key in (Bank.MEAN, Bank.COV, Bank.FISHER))
        probe = np.asarray(art[f"{g}/{Bank.PROBE_STATES}"])
        # what selection and consolidation rely on: a covariance (symmetric, PSD), a Fisher diagonal >= 0,
        # probe contexts as rows of one width
        if not np.allclose(cov, cov.T) or np.linalg.eigvalsh(cov).min() < -1e-9 * max(1.0, np.abs(cov).max()):
            raise ArtifactError(f"{path}: dataset {g}/cov is not a covariance (symmetric positive semi-definite)")
        if np.any(fisher < 0):
            raise ArtifactError(f"{path}: dataset {g}/fisher has negative entries (a Fisher diagonal is >= 0)")
        width = out[0].probe.shape[1] if out else probe.shape[-1] if probe.ndim == 2 else None
        if probe.ndim != 2 or len(probe) == 0 or probe.shape[1] != width:
            raise ArtifactError(f"{path}: dataset {g}/{Bank.PROBE_STATES} has shape {probe.shape}, expected "
                                f"(rows >= 1, {width or 'columns'}) like the bank's other tasks")
        ga = art.group_attrs.get(g, {})
        frame = art.datasets.get(f"{g}/{Bank.FRAME}")
        if frame is not None and np.shape(frame) != (np.shape(frame)[0],) * 2:
            raise ArtifactError(f"{path}: dataset {g}/{Bank.FRAME} has shape {np.shape(frame)}, expected a square "
                                "matrix")
        out.append(BankTask(name, ga.get(Bank.KIND, "dynamic"), shape_from_attrs(ga), mean, cov, fisher,
                            art[f"{g}/{Bank.PROBE_STATES}"], family=name, frame=frame))
    return out


# --------------------------------------------------------------------------- online-run
@dataclass(frozen=True)
class OnlineSetup:
    """The math objects of an online run, built from its validated config (and its bank)."""

    template: object
    plant: object
    reference: Reference
    obstacles: list
    agent_radius: float
    x0: np.ndarray
    W0: np.ndarray
    Wu0: np.ndarray
    params: object
    bank: list
    settings: OnlineSettings
    inputs: list

    def run(self, cfg: OnlineConfig, progress: Progress = None, **changes):
        """run_online on this setup; `changes` replace OnlineSettings fields (e.g. engine="numpy")."""
        S = replace(self.settings, **changes)
        return run_online(self.template, self.plant, self.reference, self.obstacles, self.agent_radius, self.x0,
                          self.W0, self.Wu0, self.params, self.bank, S, cfg.scenario.horizon, cfg.scenario.dt,
                          np.random.default_rng(cfg.seed + 1), progress)


def seeded_scenario(x0: np.ndarray, obstacles: list, rnd, seed: int):
    """The initial state and obstacles of this seed.

    As written for seed 0 (the paper's scenario) or with randomize off; otherwise x0 offset and every
    obstacle's clock, phase and speed perturbed from its own stream.
    """
    if seed == 0 or not rnd.enabled:
        return x0, obstacles
    rng = np.random.default_rng([seed, 0x5CE])   # independent of the learning streams, which seed 0 also uses
    x0 = x0 + rng.normal(0.0, rnd.x0, x0.shape)
    return x0, [perturbed(ob, rng, rnd.position_jitter, rnd.speed_scale, rnd.phase, rnd.time_shift)
                for ob in obstacles]


def online_setup(cfg: OnlineConfig) -> OnlineSetup:
    """Plant, reference, obstacles, basis, learning settings, initial critic and actor, and the bank.

    A user plant's calls are checked as they are made (`numpy_engine.checked_plant`): one that fails raises
    PlantFault naming plant.target and the call.
    """
    plant = checked_plant(cfg.plant.instance)
    sc = cfg.scenario
    ref = build.make_reference(sc.reference, plant.n)
    obstacles = build.make_obstacles(sc.obstacles)
    x0 = np.asarray(sc.agent.x0, dtype=float)
    x0, obstacles = seeded_scenario(x0, obstacles, sc.randomize, cfg.seed)
    x0 = lifted_x0(plant, ref, x0)
    ra = sc.agent.radius
    template = build.make_task_basis(cfg, plant, obstacles[0].shape if obstacles else None, ra)
    P = build.learning_params(cfg, plant, template, cfg.method.critic_rate, cfg.method.actor_rate,
                              cfg.method.semi_implicit)
    # the LQR start is linearised at the scenario's (unperturbed) initial state, lifted
    W0 = build.initial_critic(cfg, plant, template, P, lifted_x0(plant, ref, np.asarray(sc.agent.x0, dtype=float)))
    rng = np.random.default_rng(cfg.seed)
    times = np.linspace(0.0, sc.horizon, 200)
    ctx = sample_contexts(ref, obstacles[0] if obstacles else None, times, rng.uniform(-1.5, 1.5, (200, plant.n)),
                          plant=plant)
    Wu0 = fit_initial_actor(template, plant, W0, ctx, P)
    consolidate = cfg.method.consolidation != "none"
    bank, inputs, fisher_normalised = [], [], False
    if consolidate:
        bank, art = load_bank(bank_path(cfg.store.root, cfg.bank.name), template.exponent_table,
                              cost_signature(cfg.cost.name, P), plant_signature(cfg.plant), bank_recipe(cfg))
        inputs.append(art)
        # the run's own tasks join the bank with its Fisher form, so the pulls toward both are on one scale
        fisher_normalised = art.attrs.get(Bank.FISHER_FORM, "raw") == "normalised"
    sel = cfg.selection
    S = OnlineSettings(consolidate=consolidate, rule=cfg.method.consolidation, pool=cfg.method.pool,
                       recall=cfg.method.recall,
                       variant=sel.variant, ahead=sel.ahead, spread=sel.spread, normalise=sel.normalise,
                       max_cost=np.inf if sel.max_cost is None else sel.max_cost, frame=cfg.critic.frame,
                       lam=cfg.method.lam, m_sel=cfg.method.m_sel,
                       reset_per_task=cfg.critic.reset_per_task, switch=cfg.tasks.switch,
                       hysteresis=cfg.tasks.hysteresis, schedule=tuple(tuple(s) for s in cfg.tasks.schedule),
                       probe=sel.probe, window=sel.window, weights=SelectionWeights(sel.w_ac, sel.w_d, sel.w_c),
                       fairness=sel.fairness, cov_floor=sel.cov_floor, fisher_normalised=fisher_normalised, nodes=sel.nodes, js=sel.js, states=sel.states,
                       record_every=cfg.run.record_every, engine=cfg.run.engine, chunk=cfg.run.chunk,
                       diverge_error=cfg.run.diverge_error, diverge_weight=cfg.run.diverge_weight,
                       controller=cfg.method.controller, nominal_gain=cfg.method.nominal_gain,
                       shield=cfg.method.shield, cbf_gamma=cfg.method.cbf_gamma, cbf_margin=cfg.method.cbf_margin)
    return OnlineSetup(template, plant, ref, obstacles, ra, x0, W0, Wu0, P, bank, S, inputs)


def _bank_if_any(cfg: OnlineConfig, template, P) -> tuple[list[BankTask], list]:
    """The configured bank's tasks and artifact, or none (the bank is only measured on).

    None unless it exists and matches this run's basis, cost and plant.
    """
    try:
        bank, art = load_bank(bank_path(cfg.store.root, cfg.bank.name), template.exponent_table,
                              cost_signature(cfg.cost.name, P), plant_signature(cfg.plant))
    except ArtifactError:
        return [], []
    return bank, [art]


@dataclass(frozen=True)
class Written:
    """What online-run wrote.

    The run folder, its run.h5 and summary.json (beside a complete run of the same name as run.<status>.h5 and
    summary.<status>.json when this one did not finish), the summary, the complete run.h5 it did not
    replace (or None), and the KeyboardInterrupt or error that stopped the metrics after the loop (None: they
    were computed; the summary's metrics_missing says why not).
    """

    run_dir: Path
    run_file: Path
    summary_file: Path
    summary: RunSummary
    kept: Path | None = None
    metrics_error: BaseException | None = None   # what stopped the metrics after the loop (the run is saved)


def run_folder(cfg: OnlineConfig) -> Path:
    """Where a single online run writes: <store.root>/online/<run.name> (a -m sweep job writes its job folder)."""
    return Path(cfg.store.root) / ONLINE / cfg.run.name


def refuse_other_config(path: Path, schema: str, config_yaml: str, overwrite: bool, key: str,
                        allow: str) -> None:
    """Refuse (ConfigError, exit 2) to replace a complete artifact of another config, unless `overwrite`.

    Another config: configdiff.config_changes, any key but where it is stored and how it is shown. A re-run of
    the same config (the same numbers) replaces it. `key` names the artifact at `path` (run.name, task.name),
    `allow` the key that permits it (run.overwrite, offline.overwrite).
    """
    if overwrite or not path.exists():
        return
    try:
        art = read_artifact(path, schema)
    except ArtifactError:   # unreadable or foreign: the writer's own checks say so, or replace it
        return
    if art.attrs.get(STATUS, "complete") != "complete":
        return
    changes = config_changes(stored_config(art), load_text(config_yaml, "the composed config", ConfigError, None) or {})
    if changes:
        what = schema.split(".")[1]   # run, task, bank
        raise ConfigError(f"{path} holds a complete {what} of another config ({describe_changes(changes)}): "
                          f"give this one another {key} (e.g. {key}=<name>), or {allow}=true to replace it")


def online_run(cfg: OnlineConfig, overrides: list[str], config_yaml: str, progress: Progress = None,
               run_dir: Path | None = None) -> Written:
    """Run the scenario and write {run.h5, summary.json} into `run_dir` (default :func:`run_folder`).

    The folder's lock is held from the start (one writer per folder). A complete run of another config there
    is not replaced unless run.overwrite (:func:`refuse_other_config`). The run is written as soon as its loop
    ends, then the metrics after it (forgetting, the selection outcome) are computed and its summary rewritten
    with them; when they are interrupted or fail, the summary says so (metrics_missing) and keeps them null, and
    `Written.metrics_error` holds what stopped them (a complete run's failure is raised, after the save).
    """
    with folder_lock(run_dir or run_folder(cfg)) as folder:
        refuse_other_config(folder / RUN_FILE, RUN_SCHEMA, config_yaml, cfg.run.overwrite, "run.name", "run.overwrite")
        return _online_run(cfg, overrides, config_yaml, progress, folder)


def _after_loop(setup: OnlineSetup, memory: list[BankTask], res) -> tuple[dict | None, dict]:
    """The metrics computed after the loop: forgetting and the selection outcome.

    Forgetting over `memory` (the bank and the run's own tasks) is None without one, or with final weights that
    are not finite.
    """
    template, plant, P, ra = setup.template, setup.plant, setup.params, setup.agent_radius
    forgot = (forgetting(template, plant, P, memory, res.W_final, ra)
              if memory and np.all(np.isfinite(res.W_final)) else None)
    return forgot, selection_outcome(template, plant, P, memory, res.tasks, ra)


# summary.json's metrics_missing while the metrics after the loop are computed (what a process killed then leaves)
_PENDING = "not computed: the process ended while computing them"


def _online_run(cfg: OnlineConfig, overrides: list[str], config_yaml: str, progress: Progress,
                run_dir: Path) -> Written:
    wall0 = time.perf_counter()
    setup = online_setup(cfg)
    res = setup.run(cfg, progress)
    sc, template, obstacles, ra = cfg.scenario, setup.template, setup.obstacles, setup.agent_radius
    inputs = list(setup.inputs)
    consolidate = setup.settings.consolidate
    names = [o.name for o in obstacles]
    # forgetting is measured on the offline bank whenever one exists, so methods that do not use it compare too
    offline = setup.bank
    if not offline:
        offline, measured_on = _bank_if_any(cfg, template, setup.params)
        inputs += measured_on
    memory = [*offline, *res.new_bank]
    steps_us = res.step_s * 1e6
    datasets = {Run.T: res.t, Run.X: res.x, Run.X_D: res.x_d, Run.E: res.x - res.x_d, Run.U: res.u,
                Run.E_HJB: res.e_hjb, Run.BARRIER: res.barrier, Run.CLEARANCE: res.clearance,
                Run.CRITIC_T: res.critic_t, Run.CRITIC_WEIGHTS: res.critic_weights}
    attrs = {"/": {Run.SCENARIO: sc.name, Run.METHOD: cfg.method.name, Run.SEED: cfg.seed, STATUS: res.status,
                   Run.DT: sc.dt, Run.AGENT_RADIUS: ra, Run.OBSTACLE_NAMES: names,
                   Run.FEATURE_NAMES: template.feature_names}}
    for q, ob in enumerate(obstacles):
        datasets[f"{Run.obstacle(ob.name)}/{Run.POSITION}"] = res.obstacle_positions[:, q]
        attrs[Run.obstacle(ob.name)] = {Run.KIND: ob.kind, **_shape_attrs(ob.shape)}
    for k, rec in enumerate(res.tasks):
        g = Run.task(k + 1)
        datasets[f"{g}/{Run.CANDIDATES}"] = list(rec.candidates)
        datasets[f"{g}/{Run.COST}"] = np.asarray(rec.cost, dtype=float)
        for term, vals in rec.terms.items():
            datasets[f"{g}/{term}"] = np.asarray(vals, dtype=float)
        attrs[g] = {Run.OBSTACLE: rec.obstacle, Run.KIND: rec.kind, Run.START: rec.start, Run.END: rec.end,
                    Run.GLOBAL_INDEX: rec.global_index, Run.SELECTED: list(rec.selected),
                    Run.SELECTION_COST: [float(c) for c in rec.selection_cost]}
    for bt in res.new_bank:
        g = Run.online_task(bt.name)
        datasets.update({f"{g}/{Bank.MEAN}": bt.mean, f"{g}/{Bank.COV}": bt.cov, f"{g}/{Bank.FISHER}": bt.fisher,
                         f"{g}/{Bank.PROBE_STATES}": bt.probe, f"{g}/{Bank.FRAME}": bt.frame})
        attrs[g] = {Bank.KIND: bt.kind, **_shape_attrs(bt.shape)}
    if res.status != "complete":
        attrs["/"][ALLOW_NONFINITE] = True
    run_file, kept = _destination(run_dir / RUN_FILE, RUN_SCHEMA, res.status)
    summary_file = run_dir / SUMMARY_FILE if kept is None else partial_name(run_dir / SUMMARY_FILE, res.status)
    provenance = collect_provenance(overrides, config_yaml, inputs)
    def summary_of(forgot: dict | None, outcome: dict | None, missing: str | None) -> RunSummary:
        timing = Timing(engine=res.engine, wall_s=float(time.perf_counter() - wall0), loop_s=float(res.loop_s),
                        compile_s=float(res.compile_s), step_us_median=float(np.median(steps_us)),
                        step_us_p99=float(np.percentile(steps_us, 99)),
                        realtime_factor=float(res.t[-1] / res.loop_s) if res.loop_s > 0 else None,
                        selection_s=float(sum(r.selection_time_s for r in res.tasks)))
        return RunSummary.exactly(dict(
            status=res.status, scenario=sc.name, method=cfg.method.name, seed=cfg.seed, run=cfg.run.name,
            bank=cfg.bank.name if consolidate else None, x0=setup.x0.tolist(),
            t_end=float(res.t[-1]) if len(res.t) else 0.0, diverged=res.diverged,
            **summarise(res, names, cfg.method.hjb_threshold, sc.dt, setup.plant.position, setup.params.R, outcome),
            # what the run was: reports group runs by the keys that differ (compare.config_groups)
            overrides=list(overrides), config=load_text(config_yaml, "the composed config", ConfigError, None),
            forgetting=forgot, metrics_missing=missing, timing=timing.model_dump(),
            # the bytes it read (the bank): runs of one config on different banks are different experiments
            input_sha256=sorted(provenance.inputs.values())))

    def save(summary: RunSummary) -> RunSummary:
        # the pair is two files: run.h5 holds the summary's record (readers refuse an edited summary) and the
        # summary names the run.h5 it goes with (readers tell a pair that a writer killed between the two renames
        # left mixed)
        data = artifact_bytes(RUN_SCHEMA, datasets, attrs, provenance, summary_record(summary))
        write_sealed(run_file, data)
        summary = summary.model_copy(update={KEYS.run_sha256: hashlib.sha256(data).hexdigest()})
        write_summary(summary_file, summary)
        return summary

    # the loop's record is saved before the metrics after it: an interrupt or a failure there loses none of it;
    # the pair is saved again, whole, once they are known
    save(summary_of(None, None, _PENDING))
    forgot, outcome, missing, stopped = None, None, None, None
    try:
        forgot, outcome = _after_loop(setup, memory, res)
    except KeyboardInterrupt as err:   # Ctrl-C or SIGTERM (commands.interruptible): later ones are ignored
        missing, stopped = "interrupted (SIGINT or SIGTERM) while computing them", err
    except Exception as err:
        missing, stopped = f"they failed: {type(err).__name__}: {' '.join(str(err).split())}", err
    summary = save(summary_of(forgot, outcome, missing))
    if isinstance(stopped, Exception) and res.status == "complete":   # a complete run's metrics must not fail
        raise stopped
    return Written(run_dir, run_file, summary_file, summary, kept, stopped)
