"""Reading one online run for a report: its ``run.h5`` and ``summary.json`` as a :class:`RunData`.

:func:`load_run` reads the run's time series, obstacles and task windows from ``run.h5`` (schema ``alsl.run``,
through :func:`alsl_cli.pipeline.artifacts.read_artifact`, the shapes of
:data:`alsl_cli.pipeline.artifacts.RUN_REQUIRED`) and its typed summary
(:func:`alsl_cli.pipeline.summary.read_run_summary`), checking that the two agree;
:func:`locate_bank_summary` finds the ``summary.json`` of the bank a run used. The run, compare and sweep
reports draw and tabulate from these objects only.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from pydantic import BaseModel, ValidationError

from alsl_cli.model.shapes import Shape, shape_from_attrs
from alsl_cli.pipeline.artifacts import (
    RUN_REQUIRED,
    Artifact,
    Provenance,
    partial_name,
    read_artifact,
    reading,
)
from alsl_cli.pipeline.errors import ArtifactError
from alsl_cli.pipeline.names import BANK_FILE, BANKS, RUN_FILE, RUN_SCHEMA, STATUS, SUMMARY_FILE, Run
from alsl_cli.pipeline.summary import RunSummary, read_run_summary
from alsl_cli.pipeline.yaml_guard import load_text

__all__ = ["ObstacleTrack", "TaskSegment", "RunData", "load_run", "read_inputs", "BankSummary",
           "locate_bank_summary"]


@dataclass(frozen=True, eq=False)
class ObstacleTrack:
    """One obstacle's geometry and trajectory.

    Attributes
    ----------
    name : str
        Obstacle name, as in the run's ``obstacle_names``.
    kind : str
        ``"dynamic"`` or ``"static"``.
    shape : Shape
        Its body around the origin (:mod:`alsl_cli.model.shapes`), centred on ``position``.
    position : numpy.ndarray
        Centre over time, shape ``(T, 2)``.
    """

    name: str
    kind: str
    shape: Shape
    position: np.ndarray


@dataclass(frozen=True)
class TaskSegment:
    """One task window of the run and the bank tasks selected for it.

    Attributes
    ----------
    index : str
        Group name in ``tasks/``, e.g. ``"01"``.
    obstacle : str
        Obstacle that defines the task.
    kind : str
        Obstacle kind, ``"dynamic"`` or ``"static"``.
    start, end : float
        Window in seconds.
    selected : tuple of str
        Bank tasks selected for the window (empty when learned from scratch).
    selection_cost : tuple of float
        Selection cost J of each selected task, same length as ``selected``.
    """

    index: str
    obstacle: str
    kind: str
    start: float
    end: float
    selected: tuple[str, ...]
    selection_cost: tuple[float, ...]


@dataclass(frozen=True, eq=False)
class RunData:
    """Everything the report needs from one run directory.

    Arrays share the time axis ``t`` of length T except the critic weights,
    which are decimated onto ``critic_t``.

    Attributes
    ----------
    name : str
        Run name (the run directory's name).
    path : Path
        The run directory, as given to :func:`load_run`.
    t : numpy.ndarray
        Time in seconds, ``(T,)``.
    x, x_d, e, u : numpy.ndarray
        Agent state, desired state, error ``x - x_d``, each ``(T, n)`` with the planar position first, and
        control ``(T, m)``; `p`, `p_d` and `e_p` are their position columns.
    e_hjb : numpy.ndarray
        HJB residual, ``(T,)``.
    barrier, clearance : numpy.ndarray
        Safe-set value and edge-to-edge distance in metres per obstacle, ``(T, Q)``.
    critic_t : numpy.ndarray
        Time of the critic weight samples, ``(Tw,)``.
    critic_weights : numpy.ndarray
        Critic weights, ``(Tw, d)``.
    obstacles : tuple of ObstacleTrack
        In the column order of ``barrier`` and ``clearance``.
    tasks : tuple of TaskSegment
        Task windows in index order.
    attrs : dict
        Root attributes of ``run.h5``.
    provenance : Provenance
        What wrote ``run.h5``: its overrides, git commit and state, alsl version, time, inputs.
    summary : RunSummary
        Its ``summary.json``.
    config_yaml : str
        The run's resolved configuration (``provenance/config`` of ``run.h5``); empty if not given.
    """

    name: str
    path: Path
    t: np.ndarray
    x: np.ndarray
    x_d: np.ndarray
    e: np.ndarray
    u: np.ndarray
    e_hjb: np.ndarray
    barrier: np.ndarray
    clearance: np.ndarray
    critic_t: np.ndarray
    critic_weights: np.ndarray
    obstacles: tuple[ObstacleTrack, ...]
    tasks: tuple[TaskSegment, ...]
    attrs: dict
    provenance: Provenance
    summary: RunSummary
    config_yaml: str = ""

    @property
    def horizon(self) -> float | None:
        """The scenario horizon in seconds from the run's stored config, or None if it does not say."""
        try:
            stored = _StoredConfig.model_validate(load_text(self.config_yaml, "the run's stored config") or {})
        except (ArtifactError, ValidationError):
            return None
        return stored.scenario.horizon if stored.scenario else None

    @property
    def position(self) -> tuple[int, ...]:
        """The state components that are the planar position: the first two (run.h5 does not record the plant's
        ``position``; every built-in vehicle puts it first)."""
        return (0, 1)

    @property
    def p(self) -> np.ndarray:
        """The agent's planar position, ``(T, 2)`` (the state's first two components)."""
        return self.x[:, :2]

    @property
    def p_d(self) -> np.ndarray:
        """The reference position, ``(T, 2)``."""
        return self.x_d[:, :2]

    @property
    def e_p(self) -> np.ndarray:
        """The position error ``p - p_d`` in metres, ``(T, 2)``."""
        return self.e[:, :2]


class _StoredScenario(BaseModel):
    horizon: float | None = None


class _StoredConfig(BaseModel):
    """The part of a run's stored config a report reads (other keys are ignored)."""

    scenario: _StoredScenario | None = None


# --------------------------------------------------------------------------- loading


def _str_tuple(value: Any) -> tuple[str, ...]:
    """A string-list attribute as a tuple; artifacts decode text, a lone string is one name."""
    return (value,) if isinstance(value, str) else tuple(str(v) for v in value)


def _float_tuple(value: Any) -> tuple[float, ...]:
    return tuple(float(v) for v in np.atleast_1d(np.asarray(value, dtype=float)).tolist())


def _need(attrs: Mapping[str, Any], key: str, where: str, path: Path) -> Any:
    if key not in attrs:
        raise ArtifactError(f"{path}: attribute {key!r} missing on {where}")
    return attrs[key]



def read_inputs(run_dir: Path) -> Mapping[str, str]:
    """The input files (path to sha256) that ``run.h5``'s provenance lists; empty if it cannot be read."""
    try:
        return read_artifact(Path(run_dir) / RUN_FILE, RUN_SCHEMA).provenance.inputs
    except ArtifactError:
        return {}


def _read_obstacles(
    art: Artifact, names: tuple[str, ...], n_steps: int, path: Path
) -> tuple[ObstacleTrack, ...]:
    tracks = []
    for name in names:
        group = Run.obstacle(name)
        ga = art.group_attrs.get(group)
        if ga is None:
            raise ArtifactError(f"{path}: group {group!r} missing (listed in {Run.OBSTACLE_NAMES})")
        position = np.asarray(art[f"{group}/{Run.POSITION}"], dtype=float)
        if position.shape != (n_steps, 2):
            raise ArtifactError(
                f"{path}: {group}/{Run.POSITION} has shape {position.shape}, expected ({n_steps}, 2)"
            )
        shape = shape_from_attrs(ga)
        if shape is None:
            raise ArtifactError(f"{path}: {group} has no shape")
        tracks.append(ObstacleTrack(name, str(_need(ga, Run.KIND, group, path)), shape, position))
    return tuple(tracks)


def _read_tasks(art: Artifact, path: Path) -> tuple[TaskSegment, ...]:
    tasks = []
    # A run without any task window has no tasks/ group at all.
    for index in art.group(Run.TASKS) if Run.TASKS in art.group_attrs else ():
        group = Run.task(index)
        ga = art.group_attrs.get(group, {})
        selected = _str_tuple(ga.get(Run.SELECTED, ()))
        cost = _float_tuple(ga.get(Run.SELECTION_COST, ()))
        if len(selected) != len(cost):
            raise ArtifactError(
                f"{path}: {group} has {len(selected)} selected tasks but {len(cost)} selection costs"
            )
        tasks.append(
            TaskSegment(
                index=index,
                obstacle=str(_need(ga, Run.OBSTACLE, group, path)),
                kind=str(_need(ga, Run.KIND, group, path)),
                start=float(_need(ga, Run.START, group, path)),
                end=float(_need(ga, Run.END, group, path)),
                selected=selected,
                selection_cost=cost,
            )
        )
    return tuple(tasks)


def load_run(run_dir: Path, status: str | None = None) -> RunData:
    """Load ``run.h5`` and ``summary.json`` of one run directory.

    Parameters
    ----------
    run_dir : Path
        Directory holding ``run.h5`` and ``summary.json``.
    status : str, optional
        Load the unfinished run saved beside a complete one instead (``run.<status>.h5`` and
        ``summary.<status>.json``, see :func:`alsl_cli.pipeline.artifacts.partial_name`).

    Returns
    -------
    RunData
        The run's time series, obstacles, task windows, root attributes and summary.

    Raises
    ------
    alsl_cli.pipeline.errors.ArtifactError
        If either file is missing or unreadable, ``run.h5`` is not an
        ``alsl.run`` artifact, or its arrays disagree in shape.
    """
    run_dir = Path(run_dir)
    path = run_dir / RUN_FILE if status is None else partial_name(run_dir / RUN_FILE, status)
    art = read_artifact(path, RUN_SCHEMA, required=RUN_REQUIRED)
    with reading(path):
        return _run_data(run_dir, path, art, status)


def _run_data(run_dir: Path, path: Path, art: Artifact, status: str | None) -> RunData:
    # the datasets are RunData's fields of the same names
    data = {key: np.asarray(art[key], dtype=float) for key in RUN_REQUIRED}

    # read_artifact checks each shape alone; the shared axes are checked here.
    n_steps = data[Run.T].shape[0]
    for key in (Run.X, Run.X_D, Run.E, Run.U, Run.E_HJB, Run.BARRIER, Run.CLEARANCE):
        if data[key].shape[0] != n_steps:
            raise ArtifactError(f"{path}: {key} has {data[key].shape[0]} samples, {Run.T} has {n_steps}")
    if n_steps == 0:
        raise ArtifactError(f"{path}: the run holds no samples")
    n = data[Run.X].shape[1]
    if n < 2:
        raise ArtifactError(f"{path}: {Run.X} has {n} column(s), expected the state with its planar position first "
                            "(at least 2)")
    for key in (Run.X_D, Run.E):
        if data[key].shape[1] != n:
            raise ArtifactError(f"{path}: {key} has {data[key].shape[1]} columns, {Run.X} has {n}")
    weights, at = data[Run.CRITIC_WEIGHTS].shape[0], data[Run.CRITIC_T].shape[0]
    if weights != at:
        raise ArtifactError(f"{path}: {Run.CRITIC_WEIGHTS} has {weights} rows, {Run.CRITIC_T} has {at}")

    attrs = dict(art.attrs)
    for key in (Run.SCENARIO, Run.METHOD, Run.SEED, STATUS, Run.DT, Run.AGENT_RADIUS, Run.OBSTACLE_NAMES):
        _need(attrs, key, "the root", path)
    names = _str_tuple(attrs[Run.OBSTACLE_NAMES])
    for key in (Run.BARRIER, Run.CLEARANCE):
        if data[key].shape[1] != len(names):
            raise ArtifactError(f"{path}: {key} has {data[key].shape[1]} columns for {len(names)} obstacles")

    summary = read_run_summary(run_dir, status, art)   # once run.h5 is found whole: the summary is checked on it
    return RunData(
        name=run_dir.resolve().name + ("" if status is None else f".{status}"),
        path=run_dir,
        **data,
        obstacles=_read_obstacles(art, names, n_steps, path),
        tasks=_read_tasks(art, path),
        attrs=attrs,
        provenance=art.provenance,
        summary=summary,
        config_yaml=art.config_yaml,
    )



# --------------------------------------------------------------------------- memory diagnostics

@dataclass(frozen=True)
class BankSummary:
    """Where the ``summary.json`` of a run's task bank is, or was looked for.

    Attributes
    ----------
    name : str
        Bank name.
    path : Path or None
        The bank's ``summary.json``; None if none of ``looked`` exists.
    looked : tuple of Path
        Candidates in the order they were tried.
    """

    name: str
    path: Path | None
    looked: tuple[Path, ...]


def locate_bank_summary(run_dir: Path, summary: RunSummary, inputs: Mapping[str, Any]) -> BankSummary | None:
    """Find the ``summary.json`` beside the ``bank.h5`` a run used.

    The bank's name is the run summary's ``bank`` (or, for a summary without
    the key, the folder of a ``bank.h5`` among ``inputs``). It is looked for
    beside each such ``bank.h5`` of the provenance first, then at
    ``<store.root>/bank/<name>/summary.json`` with the store root two levels
    above the run folder (``<store.root>/online/<run>``), which still works
    when the store was moved.

    Parameters
    ----------
    run_dir : Path
        The run folder.
    summary : RunSummary
        Its ``summary.json``.
    inputs : mapping of str to str
        The input files of its ``run.h5`` provenance (see :func:`read_inputs`).

    Returns
    -------
    BankSummary or None
        None when the run used no bank (``bank`` is null) or names none.
    """
    banks = [Path(p) for p in inputs if Path(p).name == BANK_FILE]
    if summary.bank is not None:
        name = summary.bank
    elif not summary.bank_recorded and banks:
        name = banks[0].parent.name  # a summary of before the key: trust the provenance
    else:
        return None
    candidates = [b.parent / SUMMARY_FILE for b in banks if b.parent.name == name]
    candidates.append(Path(run_dir).resolve().parent.parent / BANKS / name / SUMMARY_FILE)
    looked = tuple(dict.fromkeys(candidates))
    return BankSummary(name, next((c for c in looked if c.is_file()), None), looked)

