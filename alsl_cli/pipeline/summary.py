"""The summaries alsl writes beside its artifacts, as typed models: a run's and a bank's ``summary.json``.

:class:`RunSummary` is what ``online-run`` writes (:func:`write_summary`) and what every report and the console
read (:func:`read_run_summary`); :class:`BankRecord` is the ``summary.json`` of ``build-task-bank`` (its
frozen-weight test). The field names are the JSON keys, in the order they are written: nothing else in alsl
spells a summary key. Every field a later alsl added is optional, so the summary of an older run still reads
(:meth:`Part.recorded` tells a key the file lacks from one it holds as null); a summary whose content is not of
these types is refused with one line naming the file and the field.
"""

from __future__ import annotations

import json
import math
from pathlib import Path
from typing import Any

import numpy as np
from pydantic import BaseModel, ConfigDict, ValidationError

from alsl_cli.model.metrics import trajectory_metrics, window_metrics
from alsl_cli.pipeline.artifacts import (
    RUN_REQUIRED,
    Artifact,
    parse_json,
    partial_name,
    read_artifact,
    reading,
    sha256_file,
    write_text_atomic,
)
from alsl_cli.pipeline.errors import ArtifactError
from alsl_cli.pipeline.fs_errors import Unreadable, read_regular
from alsl_cli.pipeline.names import RUN_FILE, RUN_SCHEMA, STATUS, SUMMARY_FILE, Run

__all__ = ["ABSENT", "Part", "Approach", "TaskSummary", "ForgettingTask", "Forgetting", "Timing", "Divergence",
           "RunSummary", "FrozenTask", "FrozenTest", "BankRecord", "Keys", "KEYS", "TASK_KEYS", "TIMING_KEYS",
           "FORGETTING_KEYS", "FORGETTING_TASK_KEYS", "APPROACH_KEYS", "value_at", "read_model", "read_run_summary",
           "summary_record", "write_summary"]


class _Absent:
    """The value of a key a summary does not hold (null is held, and empty)."""

    def __repr__(self) -> str:
        return "ABSENT"


ABSENT = _Absent()


class Part(BaseModel):
    """Base of the summary models: frozen, and a key this alsl does not know (a later one's) is ignored."""

    model_config = ConfigDict(frozen=True, extra="ignore")

    def recorded(self, field: str) -> bool:
        """Whether the file held the key `field` (null included); every field of a summary built in memory."""
        return field in self.model_fields_set

    def held(self, field: str) -> Any:
        """The value of `field`, or :data:`ABSENT` when the file did not hold the key."""
        return getattr(self, field) if self.recorded(field) else ABSENT

    @classmethod
    def exactly(cls, data: dict) -> Part:
        """The model of `data`, which must hold no key the model lacks.

        A writer's check: what it writes is what the model holds, so no metric is dropped unseen.

        Raises
        ------
        ValueError
            Naming the dotted keys the model has no field for.
        """
        out = cls.model_validate(data)
        unknown = _unknown(out, data, "")
        if unknown:
            raise ValueError(f"{cls.__name__} has no field for {', '.join(unknown)}: add it to alsl_cli.pipeline.summary")
        return out


def _unknown(held: Any, data: Any, where: str) -> list[str]:
    """The dotted keys of `data` that the validated `held` has no field for."""
    if isinstance(held, Part) and isinstance(data, dict):
        fields = type(held).model_fields
        return [k for key in data for k in ([f"{where}{key}"] if key not in fields else
                                            _unknown(getattr(held, key), data[key], f"{where}{key}."))]
    if isinstance(held, dict) and isinstance(data, dict):
        return [k for key in data for k in _unknown(held[key], data[key], f"{where}{key}.")]
    if isinstance(held, tuple) and isinstance(data, list | tuple):
        return [k for i, (h, d) in enumerate(zip(held, data, strict=True)) for k in _unknown(h, d, f"{where}{i}.")]
    return []


class Approach(Part):
    """The closest approach to one obstacle (``avoidance``).

    Time [s], lateral offset [m] (> 0: left of the reference direction) and the side it was passed on
    (``left`` or ``right``).
    """

    t: float
    lateral: float
    side: str


class TaskSummary(Part):
    """One task window of a run (an entry of ``tasks``): where it was, how well the critic did, what it recalled."""

    obstacle: str | None = None
    kind: str | None = None
    start: float | None = None
    end: float | None = None
    global_index: int | None = None
    rmse: float | None = None
    hjb_median: float | None = None
    hjb_last_second_mean: float | None = None
    hjb_last_second_median: float | None = None
    hjb_converge_time: float | None = None
    hjb_start_median: float | None = None
    hjb_start_last_second_median: float | None = None
    hjb_improvement: float | None = None
    family: str | None = None
    selected: tuple[str, ...] = ()
    selected_kinds: tuple[str, ...] = ()
    selection_cost: tuple[float, ...] = ()
    recalled_same: bool | None = None
    selection_time_s: float | None = None
    selection_outcome: float | None = None


class ForgettingTask(Part):
    """One bank task's forgetting (THEORY.md §13, `metrics.forgetting`).

    The probe residual of its stored weights (``own``), of its residual minimiser (``best``) and of the run's
    final weights (``final``); ``excess = final - best`` and ``ratio = final / best`` (summaries written before
    ``best`` existed hold ``final / own`` there); whether the task was learned in this run, and whether it is the
    run's last (its stored weights are the final ones: left out of the medians).
    """

    own: float | None = None
    best: float | None = None
    final: float | None = None
    excess: float | None = None
    ratio: float | None = None
    online: bool | None = None
    last: bool | None = None


class Forgetting(Part):
    """``forgetting``: a row per bank task and the median ratio over the offline and over the online tasks."""

    tasks: dict[str, ForgettingTask] = {}
    median_ratio_offline: float | None = None
    median_ratio_online: float | None = None
    median_excess_offline: float | None = None
    median_excess_online: float | None = None

    def medians(self) -> list[tuple[str, str, float | None]]:
        """(key, ``offline`` or ``online``, value) of each median ratio the file holds, in the order written."""
        which = {"median_ratio_offline": "offline", "median_ratio_online": "online"}
        return [(key, learned, getattr(self, key)) for key, learned in which.items() if self.recorded(key)]


class Timing(Part):
    """``timing``: the engine, the wall, loop and compile times [s], the step time [µs], the real-time factor."""

    engine: str | None = None
    wall_s: float | None = None
    loop_s: float | None = None
    compile_s: float | None = None
    step_us_median: float | None = None
    step_us_p99: float | None = None
    realtime_factor: float | None = None
    selection_s: float | None = None


class Divergence(Part):
    """``diverged``: when (time [s], step) and why a run stopped as diverged."""

    t: float
    step: int
    cause: str


class RunSummary(Part):
    """A run's ``summary.json``: what ran, how it ended, its metrics per run and per task window, and its timing.

    The fields are the file's keys, in the order they are written. ``config`` is the run's resolved config,
    ``input_sha256`` the digests of the artifacts it read, ``run_sha256`` the digest of the ``run.h5`` it goes
    with. ``rmse`` and ``max_error`` are the position error in metres; ``rmse_state`` is the full-state error
    over all n state components, unweighted (mixed units: m and m/s for a state [p; v]; the position RMSE for a
    plant whose state is its position), absent from summaries written before it. ``control_effort`` is the
    total integral of u^T u dt, ``feedback_effort`` the paper's integral of û^T R û dt without the feedforward.
    ``selection_relevance`` is the kind match of the recalled tasks, ``selection_outcome`` whether their weights
    fit the encounter better than the other candidates' (1/2: chance), ``hjb_improvement`` the median over task
    windows of the last second's HJB median over the initial critic's at the same states (1: no change).
    ``metrics_missing`` says why ``forgetting`` and the selection outcome (the run's and each task's) are null
    although the run was saved: the metrics after its loop were interrupted or failed (null: they were computed).
    """

    status: str | None = None
    scenario: str | None = None
    method: str | None = None
    seed: int | None = None
    run: str | None = None
    bank: str | None = None
    x0: tuple[float, ...] | None = None
    t_end: float | None = None
    diverged: Divergence | None = None
    collisions: int | None = None
    collisions_per_obstacle: dict[str, int] = {}
    min_clearance: dict[str, float | None] = {}
    min_safe_set: dict[str, float | None] = {}
    rmse: float | None = None
    max_error: float | None = None
    rmse_state: float | None = None
    control_effort: float | None = None
    feedback_effort: float | None = None
    filter_infeasible_steps: int | None = None
    avoidance: dict[str, Approach] = {}
    selection_relevance: float | None = None
    selection_outcome: float | None = None
    hjb_improvement: float | None = None
    tasks: tuple[TaskSummary, ...] = ()
    overrides: tuple[str, ...] = ()
    config: dict[str, Any] | None = None
    forgetting: Forgetting | None = None
    metrics_missing: str | None = None
    timing: Timing = Timing()
    input_sha256: tuple[str, ...] | None = None
    run_sha256: str | None = None

    @property
    def bank_recorded(self) -> bool:
        """Whether the file names its bank (null: the method loads none); summaries before the key do not."""
        return self.recorded("bank")


class FrozenTask(Part):
    """One task of the frozen-weight test.

    The mean episode cost of its initial critic frozen, its bank-mean critic frozen and learning from the
    initial one, and bank mean / init - 1.
    """

    init: float | None = None
    bank_mean: float | None = None
    learning: float | None = None
    mean_vs_init: float | None = None


class FrozenTest(Part):
    """``frozen_test`` of a bank's summary: a row per task and the median of ``mean_vs_init``."""

    tasks: dict[str, FrozenTask] = {}
    median_mean_vs_init: float | None = None

    @classmethod
    def of(cls, costs: dict[str, dict[str, float]]) -> FrozenTest:
        """The test from each task's mean episode costs (``init``, ``bank_mean``, ``learning``).

        Parameters
        ----------
        costs : dict of str to dict of str to float
            Task name to its three mean costs.

        Returns
        -------
        FrozenTest
            With ``mean_vs_init = bank_mean / init - 1`` per task (None when init is not positive; positive:
            remembering the task's weights costs more than not) and its median over the tasks.
        """
        rows = {name: FrozenTask(**c, mean_vs_init=c["bank_mean"] / c["init"] - 1.0 if c["init"] > 0 else None)
                for name, c in costs.items()}
        vals = [r.mean_vs_init for r in rows.values() if r.mean_vs_init is not None]
        return cls(tasks=rows, median_mean_vs_init=float(np.median(vals)) if vals else None)


class BankRecord(Part):
    """A bank's ``summary.json``: its name, the cost its tasks were learned with, the frozen-weight test."""

    bank: str | None = None
    cost: dict[str, Any] | None = None
    frozen_test: FrozenTest | None = None


class Keys:
    """The field names of a summary model as attributes (``KEYS.rmse == "rmse"``), iterable in order.

    The comparison's dotted metric keys and the sweep's plots are built from them, so a misspelt key fails when
    its module is imported instead of reading as absent.
    """

    __slots__ = ("_names",)

    def __init__(self, model: type[Part]):
        object.__setattr__(self, "_names", tuple(model.model_fields))

    def __getattr__(self, name: str) -> str:
        if name in self._names:
            return name
        raise AttributeError(f"a summary has no key {name!r}")

    def __setattr__(self, name: str, value: Any) -> None:
        raise AttributeError("summary keys are read-only")

    def __iter__(self):
        return iter(self._names)


KEYS = Keys(RunSummary)
TASK_KEYS = Keys(TaskSummary)
TIMING_KEYS = Keys(Timing)
FORGETTING_KEYS = Keys(Forgetting)
FORGETTING_TASK_KEYS = Keys(ForgettingTask)
APPROACH_KEYS = Keys(Approach)


def value_at(summary: Part, dotted: str) -> Any:
    """The value at a dotted key of a summary (``timing.wall_s``, ``min_clearance.uav1``).

    :data:`ABSENT` when the file does not hold it.
    """
    value: Any = summary
    for part in dotted.split("."):
        if isinstance(value, Part):
            value = value.held(part) if part in type(value).model_fields else ABSENT
        elif isinstance(value, dict):
            value = value.get(part, ABSENT)
        else:
            return ABSENT
        if value is ABSENT:
            return ABSENT
    return value


# A summary alsl writes is tens of kB (per-task figures of a bank of at most a few hundred tasks); a file past this
# bound is not one, and reading it whole could fill the memory
SUMMARY_MAX_BYTES = 64 << 20


def _read_json(path: Path) -> Any:
    try:
        text = read_regular(path, SUMMARY_MAX_BYTES).decode("utf-8")
    except Unreadable as err:
        raise ArtifactError(f"{path}: {path.name} is {err}, so no summary alsl wrote") from None
    except FileNotFoundError:
        raise ArtifactError(f"{path}: {path.name} not found in run directory {path.parent}") from None
    except (OSError, UnicodeDecodeError) as exc:
        raise ArtifactError(f"{path}: cannot read {path.name}: {exc}") from exc
    return parse_json(text, f"{path}: cannot read {path.name}")


def read_model(path: Path, model: type[Part]) -> Any:
    """The summary file at `path` as `model`.

    Parameters
    ----------
    path : Path
        A ``summary.json``.
    model : type of Part
        :class:`RunSummary` or :class:`BankRecord`.

    Returns
    -------
    Part
        The validated summary.

    Raises
    ------
    ArtifactError
        One line naming the file: it is missing, unreadable, not JSON, not an object, or a key holds a value of
        another type (naming the key).
    """
    return _validated(path, _read_json(path), model)


def _validated(path: Path, data: Any, model: type[Part]) -> Any:
    """`data`, read from `path`, as `model` (ArtifactError naming the file and the first key that is not)."""
    if not isinstance(data, dict):
        raise ArtifactError(f"{path}: {path.name} must hold a JSON object, got {type(data).__name__}")
    try:
        return model.model_validate(data)
    except ValidationError as exc:
        first = exc.errors()[0]
        where = ".".join(str(p) for p in first["loc"])
        raise ArtifactError(f"{path}: {path.name} is malformed: {where}: {first['msg']} (got "
                            f"{str(first.get('input'))[:60]!r})") from None


def read_run_summary(run_dir: Path, status: str | None = None, run: Artifact | None = None) -> RunSummary:
    """The ``summary.json`` of a run folder, checked against the ``run.h5`` it goes with.

    A summary is shown only as its run vouches for it: its ``run_sha256`` (required) must be the digest of the
    ``run.h5`` beside it, and its values must be the run's. A run written with the summary's record
    (``provenance/summary``) is compared with it key by key; an older run has what its time series determine
    recomputed (:func:`alsl_cli.model.metrics.trajectory_metrics`, each task window's RMSE and HJB median, the
    status, scenario, method, seed and duration).

    Parameters
    ----------
    run_dir : Path
        The run folder.
    status : str, optional
        Read ``summary.<status>.json``, the summary of an unfinished run saved beside a complete one.
    run : Artifact, optional
        Its ``run.h5``, if read already (else it is read here).

    Returns
    -------
    RunSummary
        The run's summary.

    Raises
    ------
    ArtifactError
        As :func:`read_model`; when it names no ``run_sha256``, its ``run.h5`` is missing or unreadable or of
        another digest (another run's: a writer was stopped between writing the two), or a value differs from
        the run's (an edited summary), naming the file and the key.
    """
    path = run_dir / SUMMARY_FILE if status is None else partial_name(run_dir / SUMMARY_FILE, status)
    data = _read_json(path)
    summary = _validated(path, data, RunSummary)
    file = run_dir / RUN_FILE if status is None else partial_name(run_dir / RUN_FILE, status)
    if summary.run_sha256 is None:
        raise ArtifactError(f"{path} names no run_sha256, the digest of the {file.name} it goes with (edited, or "
                            "not written by online-run); alsl shows no summary it cannot check: run it again")
    if run is None and not file.is_file():
        raise ArtifactError(f"{path}: the {file.name} it goes with is missing, so nothing in it can be checked; "
                            "run it again")
    if run is None:
        _paired(path, file, sha256_file(file), summary)   # a file that is not the run's is refused as such
        run = read_artifact(file, RUN_SCHEMA, required=RUN_REQUIRED)
    _paired(path, file, run.sha256, summary)   # the bytes read, which may be of a file replaced since
    with reading(file):
        expected = (_flat(parse_json(run.summary, f"{file}: cannot read its provenance/summary"))
                    if run.summary is not None else _recomputed(run))
    held = _flat(data)
    for key, value in expected.items():   # a key an older summary lacks is not recomputed: it shows as absent
        if (run.summary is not None or key in held) and not _same(held.get(key, ABSENT), value):
            got = "absent" if key not in held else repr(held[key])[:60]
            raise ArtifactError(f"{path}: {_key_text(key)} is {got} in {path.name}, {repr(value)[:60]} in the {file.name} it "
                                "goes with (an edited summary); alsl shows no value its run does not hold: run it "
                                "again")
    extra = sorted(set(held) - set(expected) - {KEYS.run_sha256}) if run.summary is not None else []
    if extra:
        raise ArtifactError(f"{path}: {_key_text(extra[0])} is in {path.name}, not in the {file.name} it goes with (an edited "
                            "summary); run it again")
    return summary


def _key_text(key: str) -> str:
    """A dotted key of a summary as an error line shows it: as is, or quoted if it holds what a line cannot."""
    return key[:80] if key.isprintable() else repr(key[:80])


def _paired(path: Path, file: Path, digest: str, summary: RunSummary) -> None:
    """Refuse the summary at `path` unless `digest` (of `file`'s bytes) is the one it names."""
    if digest != summary.run_sha256:
        raise ArtifactError(f"{path} is not the summary of the {file.name} beside it (another run's: a writer "
                            f"was stopped between writing the two); run it again")


def _flat(value: Any, where: str = "") -> dict[str, Any]:
    """Every leaf of parsed JSON by dotted key (``tasks.0.rmse``); an empty mapping or list is a leaf."""
    items = (value.items() if isinstance(value, dict) else enumerate(value) if isinstance(value, list) else None)
    if not items or not value:
        return {where.removesuffix("."): value}
    return {k: v for key, item in items for k, v in _flat(item, f"{where}{key}.").items()}


def _same(a: Any, b: Any) -> bool:
    """Whether two summary values are equal: NaN equals NaN, numbers to 1e-9 relative, a bool only a bool.

    The tolerance is for values recomputed from a run.h5 without a record (an edit that small changes nothing
    a report shows).
    """
    numbers = all(isinstance(v, int | float) and not isinstance(v, bool) for v in (a, b))
    if not numbers:
        return type(a) is type(b) and a == b
    return (math.isnan(a) and math.isnan(b)) if (math.isnan(a) or math.isnan(b)) else \
        math.isclose(a, b, rel_tol=1e-9, abs_tol=1e-12)


def _recomputed(run: Artifact) -> dict[str, Any]:
    """The summary values a run.h5 without a summary record determines, by dotted key."""
    a = run.attrs
    names = [str(n) for n in ([a[Run.OBSTACLE_NAMES]] if isinstance(a[Run.OBSTACLE_NAMES], str)
                              else a[Run.OBSTACLE_NAMES])]
    t, x, x_d = (np.asarray(run[k], dtype=float) for k in (Run.T, Run.X, Run.X_D))
    values = {KEYS.status: a[STATUS], KEYS.scenario: a[Run.SCENARIO], KEYS.method: a[Run.METHOD],
              KEYS.seed: a[Run.SEED], KEYS.t_end: float(t[-1]) if len(t) else 0.0,
              **trajectory_metrics(x, x_d, np.asarray(run[Run.U], dtype=float), np.asarray(run[Run.CLEARANCE]),
                                   np.asarray(run[Run.BARRIER]), float(a[Run.DT]), names)}
    e, e_hjb = (x - x_d)[:, :2], np.asarray(run[Run.E_HJB], dtype=float)
    windows = sorted(run.group(Run.TASKS)) if Run.TASKS in run.group_attrs else []
    for i, index in enumerate(windows):
        ga = run.group_attrs[Run.task(index)]
        values |= {f"{KEYS.tasks}.{i}.{k}": ga[k] for k in (Run.OBSTACLE, Run.KIND, Run.START, Run.END)}
        values |= {f"{KEYS.tasks}.{i}.{k}": v
                   for k, v in window_metrics(t, e, e_hjb, float(ga[Run.START]), float(ga[Run.END])).items()}
    return _flat(json.loads(json.dumps(values, allow_nan=True)))


def summary_record(summary: RunSummary) -> str:
    """The JSON text run.h5 stores of the summary written beside it (``provenance/summary``).

    All of it but its ``run_sha256``, which is the digest of the run.h5 that holds the record.
    """
    return json.dumps({k: v for k, v in summary.model_dump().items() if k != KEYS.run_sha256}, allow_nan=True)


def write_summary(path: Path, summary: Part) -> Path:
    """Write a summary atomically as indented JSON, its fields in order (NaN as ``NaN``, as ``json`` does)."""
    return write_text_atomic(path, json.dumps(summary.model_dump(), indent=2, allow_nan=True) + "\n")
