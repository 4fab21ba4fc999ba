"""The comparison of many online runs: finding them, their table and figures, and comparison.*.

:func:`write_comparison` compares every run under a folder. A Hydra multirun
folder (``<store.root>/multirun/online/<date>/``) does not hold the runs: each
job subfolder has only ``.hydra/`` and a log, because ``online-run`` always
writes to ``<store.root>/online/<run.name>``. So runs are found two ways
(:func:`find_runs`): every ``summary.json`` under the folder, and every
online-run job's ``.hydra/config.yaml``, from which ``store.root`` (relative
to the job's ``hydra.runtime.cwd``) and the resolved ``run.name`` locate the
run. The second way also finds jobs that crashed before writing a summary,
so they are listed as not included instead of vanishing, and the same
folder works whether it is a multirun folder, ``<store.root>/online`` or the
store root itself. Summaries become a :class:`ComparisonTable` once (means
and bootstrap intervals over seeds, see :mod:`alsl_cli.model.stats`; per obstacle
the side passed, per task window its metrics; and each method minus a
baseline paired by seed, overall and per task window), rendered to
``comparison.csv``, ``comparison.md`` and ``report.html`` (see
:mod:`alsl_cli.reports.document`), with overlaid figures of the runs and the
frozen-weight test of each distinct task bank the runs used. Reading a run
and drawing its scene come from :mod:`alsl_cli.reports.report`. The sweep report
(:mod:`alsl_cli.reports.sweep`) reuses the finding, the table (split further by
group values, :attr:`RunEntry.group`) and its rendering.
"""

from __future__ import annotations

import json
import math
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

import matplotlib.pyplot as plt  # the Agg backend is set by alsl_cli.reports.report, before any figure exists
import numpy as np
import yaml
from matplotlib.figure import Figure
from omegaconf import DictConfig, OmegaConf
from omegaconf.errors import OmegaConfBaseException

from alsl_cli.model.stats import bootstrap_ci, paired_bootstrap_ci
from alsl_cli.pipeline.artifacts import write_text_atomic
from alsl_cli.pipeline.configdiff import experiment
from alsl_cli.pipeline.errors import ArtifactError
from alsl_cli.reports.document import (
    MISSING,
    Block,
    Bullets,
    Heading,
    Image,
    Note,
    Paragraph,
    Table,
    fmt,
    render_csv,
    report_folder,
    short,
    write_documents,
)
from alsl_cli.reports.report import (
    AVOIDANCE_NOTE,
    BANK_FILE,
    HJB_LAST_SECOND_LABEL,
    MEMORY_HEADING,
    REFERENCE_COLOUR,
    SUMMARY_FILE,
    BankSummary,
    RunData,
    as_list,
    as_mapping,
    frozen_test_blocks,
    leaves,
    load_run,
    locate_bank_summary,
    obstacle_colours,
    obstacle_patch,
    read_inputs,
    read_summary,
    save_figure,
    scene_limits,
)

__all__ = [
    "Issue",
    "RunEntry",
    "find_jobs",
    "find_runs",
    "load_entries",
    "config_groups",
    "drop_repeats",
    "Column",
    "Stat",
    "Row",
    "PairedRow",
    "ComparisonTable",
    "comparison_table",
    "comparison_csv",
    "metric_value",
    "metric_blocks",
    "COMPARE_FIGURES",
    "Curve",
    "plot_trajectories",
    "plot_error_norms",
    "plot_nearest_clearance",
    "bank_summaries",
    "write_comparison",
]


# --------------------------------------------------------------------------- comparison: finding runs


@dataclass(frozen=True)
class Issue:
    """A run or job folder the comparison could not include, or included only in part.

    Attributes
    ----------
    path : Path
        The run folder (or the Hydra job folder when the run cannot be located).
    included : str
        ``"no"``, ``"partial"`` (shown, marked) or ``"yes"`` (shown; a warning only).
    reason : str
        What is wrong, in one line.
    """

    path: Path
    included: str
    reason: str


@dataclass(frozen=True)
class RunEntry:
    """One run of a comparison: its folder, parsed ``summary.json`` and, in a sweep, the values of the
    swept keys that split its (scenario, method) further (see :func:`comparison_table`)."""

    path: Path
    summary: dict
    group: tuple[str, ...] = ()

    @property
    def scenario(self) -> str:
        return str(self.summary.get("scenario", MISSING))

    @property
    def method(self) -> str:
        return str(self.summary.get("method", MISSING))

    @property
    def status(self) -> str:
        return str(self.summary.get("status", "unknown"))

    @property
    def seed(self) -> Any:
        return self.summary.get("seed")


def _job_run_dir(job: Path) -> Path | None:
    """The run folder of the online-run job of a Hydra sweep job folder (the job folder itself: a sweep job writes
    its run.h5 and summary.json there, so no two jobs share one); None for a job of another stage.
    """
    path = job / ".hydra" / "config.yaml"
    try:
        cfg = OmegaConf.load(path)
    except (OSError, yaml.YAMLError, OmegaConfBaseException) as exc:
        raise ArtifactError(f"cannot read {path}: {exc}") from exc
    online = isinstance(cfg, DictConfig) and "scenario" in cfg and isinstance(cfg.get("run"), DictConfig)
    return job if online else None


def find_jobs(folder: Path) -> tuple[list[tuple[Path, Path]], list[Issue]]:
    """Every online-run job folder under ``folder`` (one holding ``.hydra/config.yaml``) and its run folder.

    Parameters
    ----------
    folder : Path
        Folder to search recursively, e.g. a Hydra multirun folder.

    Returns
    -------
    jobs : list of (Path, Path)
        (job folder, run folder it writes, see :func:`_job_run_dir`), sorted by job folder; jobs of
        other stages are left out.
    issues : list of Issue
        Job folders whose ``.hydra/config.yaml`` cannot be read (not included).
    """
    jobs, issues = [], []
    for config in sorted(Path(folder).rglob(".hydra/config.yaml")):
        job = config.parent.parent
        try:
            run_dir = _job_run_dir(job)
        except ArtifactError as exc:
            issues.append(Issue(job, "no", str(exc)))
            continue
        if run_dir is not None:
            jobs.append((job, run_dir))
    return jobs, issues


def find_runs(folder: Path) -> tuple[list[Path], list[Issue]]:
    """Every online run folder under ``folder``, and the job folders whose config cannot be read.

    A run folder is found by its ``summary.json`` or, in a Hydra multirun
    folder, as an online-run job folder (see :func:`_job_run_dir`); such a
    run may lack its ``summary.json`` (the job failed or crashed), and is
    still returned so the comparison lists it.

    Parameters
    ----------
    folder : Path
        Folder to search recursively.

    Returns
    -------
    runs : list of Path
        Run folders, sorted.
    issues : list of Issue
        Job folders whose ``.hydra/config.yaml`` cannot be read.

    Raises
    ------
    alsl_cli.pipeline.errors.ArtifactError
        If ``folder`` is not a folder.
    """
    folder = Path(folder)
    if not folder.is_dir():
        raise ArtifactError(f"{folder} does not exist or is not a folder")
    runs: dict[Path, Path] = {}  # resolved -> as found
    for summary in sorted(folder.rglob(SUMMARY_FILE)):
        if not (summary.parent / BANK_FILE).exists():   # a bank's summary.json (beside its bank.h5) is no run's
            runs.setdefault(summary.parent.resolve(), summary.parent)
    found, issues = find_jobs(folder)
    for _, run_dir in found:
        runs.setdefault(run_dir.resolve(), run_dir)
    return [runs[key] for key in sorted(runs)], issues


def load_entries(run_dirs: Iterable[Path]) -> tuple[list[RunEntry], list[Issue]]:
    """Read the ``summary.json`` of each run folder.

    Parameters
    ----------
    run_dirs : iterable of Path
        Run folders, e.g. from :func:`find_runs`.

    Returns
    -------
    entries : list of RunEntry
        Runs with a readable summary, whatever their status.
    issues : list of Issue
        A missing or unreadable summary (not included) and a status other
        than ``complete`` (included, marked partial).
    """
    entries, issues = [], []
    for run_dir in run_dirs:
        try:
            entry = RunEntry(Path(run_dir), read_summary(Path(run_dir)))
        except ArtifactError as exc:
            issues.append(Issue(Path(run_dir), "no", str(exc)))
            continue
        entries.append(entry)
        if entry.status != "complete":
            issues.append(
                Issue(
                    entry.path,
                    "partial",
                    f"status {entry.status}: shown in its own row; its metrics cover only the recorded part",
                )
            )
    return entries, issues


def _value_text(value: Any) -> str:
    return json.dumps(value) if isinstance(value, list | dict) else str(value)


INPUTS_KEY = "inputs"   # the group column of the bank (and other artifacts) a run read, by digest


def _experiment(summary: Mapping[str, Any]) -> dict | None:
    """The run's flattened config without what does not change its numbers, plus the digests of what it read."""
    config = summary.get("config")
    if not isinstance(config, Mapping):
        return None
    flat = experiment(config)
    digests = summary.get("input_sha256")
    if isinstance(digests, list):
        flat[INPUTS_KEY] = " ".join(str(d)[:8] for d in digests) or "none"
    return flat


def drop_repeats(entries: Sequence[RunEntry]) -> tuple[list[RunEntry], list[tuple[RunEntry, RunEntry]]]:
    """The entries with every repeat of a complete run left out, and (repeat, the run it repeats).

    A repeat is a complete run with the same scenario, method, group values (:func:`config_groups`: the same
    config) and seed as an earlier one (by folder): a copy, or a re-run of one config and seed, whose numbers
    are that run's again; counted as another seed it would narrow the interval for nothing.
    """
    first: dict[tuple, RunEntry] = {}
    kept, repeats = [], []
    for e in sorted(entries, key=lambda e: str(e.path)):
        key = (e.scenario, e.method, e.group, str(e.seed))
        if e.status == "complete" and key in first:
            repeats.append((e, first[key]))
            continue
        if e.status == "complete":
            first[key] = e
        kept.append(e)
    return kept, repeats


def config_groups(entries: Sequence[RunEntry]) -> tuple[tuple[str, ...], list[RunEntry]]:
    """The config keys that split runs of one (scenario, method) into configurations, and the entries with their
    values as :attr:`RunEntry.group`.

    A key is a group key when two runs of the same scenario and method hold different values of it in their
    resolved config (summary ``config``; the seed and keys that change nothing computed,
    :data:`alsl_cli.pipeline.configdiff.NOT_EXPERIMENT`, left out), so runs of different configs never pool as if they
    were seeds of one. A run whose summary holds no config (written before alsl recorded it) takes no part in
    finding the keys and shows ``—`` for each.

    Returns
    -------
    keys : tuple of str
        Dotted config keys, in the order the runs' configs name them.
    entries : list of RunEntry
        The entries, in order, with ``group`` set to the text of their values of ``keys``.
    """
    flat = [_experiment(e.summary) for e in entries]
    rows: dict[tuple[str, str], list[dict]] = {}
    for e, f in zip(entries, flat, strict=True):
        if f is not None:
            rows.setdefault((e.scenario, e.method), []).append(f)
    keys: dict[str, None] = {}
    for configs in rows.values():
        for k in dict.fromkeys(k for f in configs for k in f):
            if len({_value_text(f.get(k, MISSING)) for f in configs}) > 1:
                keys.setdefault(k)
    out = tuple(keys)
    grouped = [
        replace(e, group=tuple(MISSING if f is None else _value_text(f.get(k, MISSING)) for k in out))
        for e, f in zip(entries, flat, strict=True)
    ]
    return out, grouped


# --------------------------------------------------------------------------- comparison: table

OVERALL = "overall"
AVOIDANCE = "avoidance"
FORGETTING = "forgetting"
_ABSENT = object()  # a key missing from summary.json (null is present but empty)

# Section ranks (first element of Column.rank): overall, avoidance, then task window i at 1 + i, forgetting last.
_AVOIDANCE_RANK = 1
_FORGETTING_RANK = 10**6

# (dotted key in summary.json, label, place in the overall section); min clearance columns take place 1.
_OVERALL_FIELDS = (
    ("collisions", "collisions [steps]", 0),
    ("rmse", "RMSE [m]", 2),
    ("max_error", "max error [m]", 3),
    ("control_effort", "control effort", 4),
    ("selection_relevance", "selection relevance", 5),
    ("filter_infeasible_steps", "filter infeasible steps", 6),
    ("timing.wall_s", "wall time [s]", 7),
)
# (key of a task in summary.json's tasks, label, kind)
_TASK_FIELDS = (
    ("rmse", "RMSE [m]", "number"),
    ("hjb_median", "HJB median", "number"),
    ("hjb_last_second_median", HJB_LAST_SECOND_LABEL, "number"),
    ("hjb_converge_time", "HJB converge time [s]", "converge"),
    ("recalled_same", "recalled same", "flag"),
)
# Metrics the "paired by seed" tables difference: overall keys, and task fields per task window.
_PAIRED_KEYS = ("collisions", "rmse", "max_error", "control_effort", "selection_relevance")
_PAIRED_TASK_FIELDS = ("rmse", "hjb_median")


@dataclass(frozen=True)
class Column:
    """One metric column of the comparison.

    Attributes
    ----------
    key : str
        CSV name, e.g. ``rmse``, ``min_clearance.uav1``, ``task1.uav1.hjb_median``.
    label : str
        Header in markdown and html.
    section : str
        Table the column is shown in: ``overall``, ``avoidance``, ``task <i>: <obstacle> (<kind>)`` or
        ``forgetting``.
    kind : str
        ``number``; ``converge`` (null means "not reached"); ``flag`` (a boolean, averaged as a fraction);
        ``side`` (passed left, a boolean like ``flag``).
    rank : tuple of int
        (section, place in section): fixes the column order whatever order the runs are read in.
    paired : bool
        Whether the "paired by seed" tables difference it (see ``_PAIRED_KEYS``, ``_PAIRED_TASK_FIELDS``).
    """

    key: str
    label: str
    section: str
    kind: str = "number"
    rank: tuple[int, int] = (0, 0)
    paired: bool = False


@dataclass(frozen=True)
class Stat:
    """A metric over the runs of one row.

    Attributes
    ----------
    mean, lo, hi : float
        Mean and bootstrap interval over the numeric values (NaN when there are none).
    n : int
        Number of numeric values (null, NaN and non-numbers are not counted).
    of : int
        Number of runs whose summary holds the key (null included).
    """

    mean: float
    lo: float
    hi: float
    n: int
    of: int


@dataclass(frozen=True)
class Row:
    """One row of the comparison: the complete runs of a (scenario, method) and, in a sweep, of one value
    per group key (:attr:`RunEntry.group`); or one partial run."""

    scenario: str
    method: str
    status: str
    runs: tuple[RunEntry, ...]
    cells: Mapping[str, Stat]
    group: tuple[str, ...] = ()

    @property
    def seeds(self) -> str:
        return ", ".join(fmt(r.seed) for r in self.runs)


@dataclass(frozen=True)
class PairedRow:
    """One method minus its scenario's baseline, over the seeds both ran.

    ``cells`` is keyed by the column key of every paired column (:attr:`Column.paired`) the pair's runs
    hold: the overall ones always, a task window's when its runs had that window.
    """

    scenario: str
    method: str
    baseline: str
    pairs: int
    cells: Mapping[str, Stat]


@dataclass(frozen=True)
class ComparisonTable:
    """The comparison's numbers, computed once and rendered to CSV, markdown and html.

    Attributes
    ----------
    columns : tuple of Column
        Metric columns in order.
    rows : tuple of Row
        Sorted by scenario, method, complete before partial.
    paired : tuple of PairedRow
        Per (scenario, method) with at least two seeds in common with the
        scenario's baseline: the named ``baseline``, else ``alsl`` if it ran,
        else the first method.
    baseline : str or None
        The baseline asked for (None: the default choice).
    unpaired : tuple of str
        Scenarios in which the named ``baseline`` has no complete run (nothing is paired there).
    group_keys : tuple of str
        Names of the values in :attr:`Row.group` (a sweep's swept keys), shown after the method.
    """

    columns: tuple[Column, ...]
    rows: tuple[Row, ...]
    paired: tuple[PairedRow, ...]
    baseline: str | None = None
    unpaired: tuple[str, ...] = ()
    group_keys: tuple[str, ...] = ()

    @property
    def paired_columns(self) -> tuple[Column, ...]:
        return tuple(c for c in self.columns if c.paired)


def _lookup(mapping: Mapping[str, Any], dotted: str) -> Any:
    value: Any = mapping
    for part in dotted.split("."):
        if not isinstance(value, Mapping) or part not in value:
            return _ABSENT
        value = value[part]
    return value


def _passed_left(side: Any) -> Any:
    """An avoidance side as a flag (left is True), so the runs passing left count like a boolean; an odd
    value is null (shown, not counted)."""
    if side is _ABSENT:
        return side
    return side == "left" if side in ("left", "right") else None


def _summary_metrics(summary: Mapping[str, Any]) -> list[tuple[Column, Any]]:
    """Every metric of one summary.json the comparison shows, with its raw value (or _ABSENT)."""
    out = [
        (Column(key, label, OVERALL, rank=(0, place), paired=key in _PAIRED_KEYS), _lookup(summary, key))
        for key, label, place in _OVERALL_FIELDS
    ]
    for name, value in as_mapping(summary.get("min_clearance")).items():
        out.append(
            (Column(f"min_clearance.{name}", f"min clearance {short(name)} [m]", OVERALL, rank=(0, 1)), value)
        )
    for name, approach in as_mapping(summary.get("avoidance")).items():
        # One rank for all: each obstacle's lateral offset and side stay together, in the runs' order.
        rank = (_AVOIDANCE_RANK, 0)
        approach = as_mapping(approach)
        lateral = Column(f"avoidance.{name}.lateral", f"{short(name)} lateral [m]", AVOIDANCE, rank=rank)
        side = Column(f"avoidance.{name}.left", f"{short(name)} side", AVOIDANCE, "side", rank)
        out += [
            (lateral, approach.get("lateral", _ABSENT)),
            (side, _passed_left(approach.get("side", _ABSENT))),
        ]
    for i, task in enumerate(as_list(summary.get("tasks")), start=1):
        task = as_mapping(task)
        obstacle = str(task.get("obstacle", MISSING))
        section = f"task {i}: {short(obstacle)}" + (f" ({short(task['kind'])})" if "kind" in task else "")
        for place, (field, label, kind) in enumerate(_TASK_FIELDS):
            column = Column(
                f"task{i}.{obstacle}.{field}",
                label,
                section,
                kind,
                rank=(_AVOIDANCE_RANK + i, place),
                paired=field in _PAIRED_TASK_FIELDS,
            )
            out.append((column, task.get(field, _ABSENT)))
    forgetting = summary.get("forgetting", _ABSENT)
    rank = (_FORGETTING_RANK, 0)
    if isinstance(forgetting, Mapping):
        # The median ratios, then each task's ratio (its residuals and flags stay in summary.json); one rank for
        # all, so the tasks keep the order the runs list them in.
        for key, value in leaves(forgetting):
            if key.startswith("median_ratio_"):
                label = short(key.removeprefix("median_ratio_")) + " tasks (median ratio)"
            elif key.startswith("tasks.") and key.endswith(".ratio"):
                label = short(key.removeprefix("tasks.").removesuffix(".ratio"))
            else:
                continue
            out.append((Column(f"forgetting.{key}", label, FORGETTING, rank=rank), value))
    elif forgetting is not _ABSENT:
        out.append((Column("forgetting", "forgetting", FORGETTING, rank=rank), forgetting))
    return out


def _merge_columns(per_run: Sequence[Sequence[tuple[Column, Any]]]) -> tuple[Column, ...]:
    """The union of the runs' columns, ordered by rank, then by the first run showing them."""
    first: dict[str, tuple[int, Column]] = {}
    section_first: dict[str, int] = {}
    for metrics in per_run:
        for column, _ in metrics:
            first.setdefault(column.key, (len(first), column))
            section_first.setdefault(column.section, len(section_first))
    if not any(c.section == FORGETTING for _, c in first.values()):
        # Always a forgetting column, so its absence reads as "—" rather than going unnoticed.
        first["forgetting"] = (
            len(first),
            Column("forgetting", "forgetting", FORGETTING, rank=(_FORGETTING_RANK, 0)),
        )
        section_first.setdefault(FORGETTING, len(section_first))
    order = sorted(
        first.values(), key=lambda ic: (ic[1].rank[0], section_first[ic[1].section], ic[1].rank[1], ic[0])
    )
    return tuple(column for _, column in order)


def _number(value: Any) -> float:
    """A summary value as a float; null and anything non-numeric are NaN (dropped from the statistics)."""
    if isinstance(value, bool | int | float | np.integer | np.floating):
        return float(value)
    return math.nan


def metric_value(summary: Mapping[str, Any], key: str) -> float:
    """The metric ``key`` (dotted, e.g. ``timing.wall_s``) of a summary.json as a float; NaN when it is
    absent, null or not a number (the same reading as the table's cells)."""
    return _number(_lookup(summary, key))


def _natural(values: Sequence[str]) -> tuple:
    """Sort key of group values: numbers by value (``0.5`` before ``10``), other text after them."""
    out = []
    for value in values:
        try:
            out.append((0, float(value), ""))
        except ValueError:
            out.append((1, 0.0, value))
    return tuple(out)


def _stat(values: Sequence[Any], level: float, n_boot: int, seed: int) -> Stat:
    present = [v for v in values if v is not _ABSENT]
    numbers = np.array([_number(v) for v in present], dtype=float)
    mean, lo, hi = bootstrap_ci(numbers, level, n_boot, seed)
    return Stat(mean, lo, hi, int(np.count_nonzero(~np.isnan(numbers))), len(present))


def _seed_order(entry: RunEntry) -> tuple:
    seed = entry.seed
    return (0, seed, str(entry.path)) if isinstance(seed, int) else (1, 0, str(entry.path))


def _baseline_row(complete: Sequence[Row], baseline: str | None) -> Row | None:
    """The scenario's baseline among its complete rows: the named method, else alsl, else the first.

    None when the named method has no complete row, or (default choice) there is nothing to pair it with.
    """
    by_method = {r.method: r for r in complete}
    if baseline is not None:
        return by_method.get(baseline)
    return by_method.get("alsl", complete[0]) if len(complete) > 1 else None


def _paired_rows(
    rows: Sequence[Row],
    columns: Sequence[Column],
    metrics: Mapping[Path, Mapping[str, Any]],
    baseline: str | None,
    level: float,
    n_boot: int,
    seed: int,
) -> tuple[tuple[PairedRow, ...], tuple[str, ...]]:
    """Each method minus the scenario's baseline (see :func:`_baseline_row`), paired by seed, and the
    scenarios where the named baseline has no complete run."""
    out, unpaired = [], []
    for scenario in dict.fromkeys(r.scenario for r in rows):
        complete = [r for r in rows if r.scenario == scenario and r.status == "complete"]
        base = _baseline_row(complete, baseline)
        if base is None:
            if baseline is not None:
                unpaired.append(scenario)
            continue
        base_by_seed = {e.seed: e for e in base.runs if e.seed is not None}
        for row in complete:
            if row is base:
                continue
            pairs = [(e, base_by_seed[e.seed]) for e in row.runs if e.seed in base_by_seed]
            if len(pairs) < 2:
                continue
            paired_runs = [r for pair in pairs for r in pair]
            cells = {}
            for column in columns:
                # A run with a task window holds every field's key of it (maybe _ABSENT-valued).
                if column.section != OVERALL and not any(column.key in metrics[r.path] for r in paired_runs):
                    continue  # a task window these runs do not have
                a = [_number(metrics[e.path].get(column.key)) for e, _ in pairs]
                b = [_number(metrics[f.path].get(column.key)) for _, f in pairs]
                mean, lo, hi = paired_bootstrap_ci(a, b, level, n_boot, seed)
                n = int(np.count_nonzero(~np.isnan(np.subtract(a, b))))
                cells[column.key] = Stat(mean, lo, hi, n, len(pairs))
            out.append(PairedRow(scenario, row.method, base.method, len(pairs), cells))
    return tuple(out), tuple(unpaired)


def comparison_table(
    entries: Sequence[RunEntry],
    level: float = 0.95,
    n_boot: int = 10000,
    seed: int = 0,
    *,
    baseline: str | None = None,
    group_keys: Sequence[str] = (),
) -> ComparisonTable:
    """Group runs and compute every metric's mean and bootstrap interval over seeds.

    Complete runs of the same (scenario, method) and group values
    (:attr:`RunEntry.group`) share a row; every other run (diverged,
    interrupted, ...) gets a row of its own, so a partial run never shifts
    the statistics of the complete ones but is still shown. A key a summary
    lacks (or holds as null, or as a non-number) adds nothing to a cell.

    Parameters
    ----------
    entries : sequence of RunEntry
        The runs, e.g. from :func:`load_entries`.
    level, n_boot, seed
        Passed to :func:`alsl_cli.model.stats.bootstrap_ci`.
    baseline : str or None
        Method every other one is paired against by seed, per scenario; None: ``alsl`` if it ran, else
        the first method. A scenario where the named method has no complete run pairs nothing.
    group_keys : sequence of str
        Names of the entries' group values. With any, nothing is paired: one method has a row per group
        value, so "the baseline" would be several rows.

    Returns
    -------
    ComparisonTable
        Columns, rows and paired differences.
    """
    per_run = [_summary_metrics(e.summary) for e in entries]
    columns = _merge_columns(per_run)
    metrics = {e.path: {c.key: v for c, v in m} for e, m in zip(entries, per_run, strict=True)}
    groups: dict[tuple, list[RunEntry]] = {}
    for e in entries:
        partial = e.status != "complete"
        key = (e.scenario, e.method, e.group, partial, str(e.path) if partial else "")
        groups.setdefault(key, []).append(e)
    rows = []
    order = sorted(groups.items(), key=lambda kv: (*kv[0][:2], _natural(kv[0][2]), *kv[0][3:]))
    for (scenario, method, group, _, _), runs in order:
        runs = sorted(runs, key=_seed_order)
        cells = {
            c.key: _stat([metrics[e.path].get(c.key, _ABSENT) for e in runs], level, n_boot, seed)
            for c in columns
        }
        rows.append(Row(scenario, method, runs[0].status, tuple(runs), cells, group))
    if group_keys:
        paired, unpaired = (), ()
    else:
        paired, unpaired = _paired_rows(
            rows, [c for c in columns if c.paired], metrics, baseline, level, n_boot, seed
        )
    return ComparisonTable(columns, tuple(rows), paired, baseline, unpaired, tuple(group_keys))


def _stat_text(stat: Stat, kind: str = "number") -> str:
    if stat.n == 0:
        return "not reached" if kind == "converge" and stat.of else MISSING
    if kind in ("flag", "side"):
        # A share of the runs with a value: it states its own count, and null (e.g. nothing earlier to
        # recall) is left out rather than noted.
        yes = round(stat.mean * stat.n)
        return f"{'left ' if kind == 'side' else ''}{yes} of {stat.n}"
    if stat.n == 1:
        text = fmt(stat.mean)
    else:
        text = f"{fmt(stat.mean)} [{fmt(stat.lo)}, {fmt(stat.hi)}]"
    # Some runs of the row hold the key without a value (e.g. the HJB residual never converged).
    return text if stat.n == stat.of else f"{text} ({stat.n} of {stat.of})"


def _sections(table: ComparisonTable) -> list[str]:
    return list(dict.fromkeys(c.section for c in table.columns))


def _section_table(table: ComparisonTable, section: str) -> Table:
    """One section of the comparison as a text table; rows without any value in it are left out,
    unless no row has one (then every row shows its "—")."""
    columns = [c for c in table.columns if c.section == section]
    several = len({r.scenario for r in table.rows}) > 1
    keys = (("scenario",) if several else ()) + ("method", *table.group_keys, "status", "n", "seeds")
    shown = [r for r in table.rows if any(r.cells[c.key].of for c in columns)] or list(table.rows)
    rows = tuple(
        ((short(r.scenario),) if several else ())
        + (short(r.method), *map(short, r.group), short(r.status), str(len(r.runs)), short(r.seeds, 200))
        + tuple(_stat_text(r.cells[c.key], c.kind) for c in columns)
        for r in shown
    )
    return Table(tuple(map(short, keys)) + tuple(c.label for c in columns), rows)


def _paired_tables(table: ComparisonTable) -> list[Table]:
    """The paired differences: one table of the overall metrics (a line per method) and one of the task
    windows' (a line per method and window), so neither grows a column per task window."""
    ident = ("scenario", "method", "baseline", "pairs")
    overall = [c for c in table.paired_columns if c.section == OVERALL]
    windows = [c for c in table.paired_columns if c.section != OVERALL]
    overall_rows, window_rows = [], []
    for r in table.paired:
        lead = (short(r.scenario), short(r.method), short(r.baseline), str(r.pairs))
        overall_rows.append((*lead, *(_stat_text(r.cells[c.key]) for c in overall)))
        for section in dict.fromkeys(c.section for c in windows if c.key in r.cells):
            # Every window has the same paired fields (_PAIRED_TASK_FIELDS), in the same order.
            cells = (_stat_text(r.cells[c.key]) for c in windows if c.section == section)
            window_rows.append((*lead, section, *cells))
    tables = [Table((*ident, *(f"Δ {c.label}" for c in overall)), tuple(overall_rows))]
    if window_rows:
        labels = dict((field, label) for field, label, _ in _TASK_FIELDS)
        header = (*ident, "task window", *(f"Δ {labels[f]}" for f in _PAIRED_TASK_FIELDS))
        tables.append(Table(header, tuple(window_rows)))
    return tables


def comparison_csv(table: ComparisonTable) -> str:
    """The comparison as CSV: one line per row, each metric as ``key``, ``key_lo``, ``key_hi``.

    A sweep's group keys (:attr:`ComparisonTable.group_keys`) are columns after ``method``.

    Numbers are written at full precision (a single run's value equals its
    summary.json); a missing value is an empty field.

    Parameters
    ----------
    table : ComparisonTable
        From :func:`comparison_table`.

    Returns
    -------
    str
        CSV text with a header line.
    """
    header = ["scenario", "method", *table.group_keys, "status", "n", "seeds", "runs"]
    for c in table.columns:
        header += [c.key, f"{c.key}_lo", f"{c.key}_hi"]
    lines = []
    for r in table.rows:
        runs = ";".join(str(e.path) for e in r.runs)
        line = [r.scenario, r.method, *r.group, r.status, len(r.runs), r.seeds, runs]
        for c in table.columns:
            stat = r.cells[c.key]
            line += [stat.mean, stat.lo, stat.hi]
        lines.append(line)
    return render_csv(header, lines)


# --------------------------------------------------------------------------- comparison: figures

COMPARE_FIGURES = {
    "trajectories": "compare_trajectories.png",
    "error_norm": "compare_tracking_error.png",
    "nearest_clearance": "compare_clearance.png",
}


@dataclass(frozen=True, eq=False)
class Curve:
    """One run drawn in the comparison figures: its label, colour, line style and data."""

    label: str
    colour: str
    style: str
    run: RunData


def _by_scenario(curves: Sequence[Curve]) -> dict[str, list[Curve]]:
    groups: dict[str, list[Curve]] = {}
    for curve in curves:
        groups.setdefault(str(curve.run.attrs["scenario"]), []).append(curve)
    return groups


def _trajectories_figure(curves: Sequence[Curve]) -> Figure:
    """Build the figure of :func:`plot_trajectories` without saving it."""
    groups = _by_scenario(curves)
    n = max(len(groups), 1)
    fig, axes = plt.subplots(1, n, figsize=(8.0 * n, 6.0), squeeze=False)
    for ax, (scenario, group) in zip(axes.flat, groups.items(), strict=False):
        scene = group[0].run  # the reference and obstacles are the scenario's, the same in every run
        colours = obstacle_colours(scene)
        # Above the agents' paths: a method that tracks well would hide it.
        ax.plot(
            scene.x_d[:, 0],
            scene.x_d[:, 1],
            "--",
            color=REFERENCE_COLOUR,
            lw=1.2,
            label="reference",
            zorder=3,
        )
        for ob in scene.obstacles:
            colour = colours[ob.name]
            if ob.kind == "dynamic":
                ax.plot(
                    ob.position[:, 0], ob.position[:, 1], ":", color=colour, lw=1.0, label=f"{short(ob.name)} path"
                )
                ax.add_patch(obstacle_patch(ob, ob.position[0], "none", edgecolor=colour, lw=1.0))
            else:
                ax.add_patch(
                    obstacle_patch(
                        ob, ob.position[0], colour, edgecolor="k", lw=0.6, alpha=0.8, label=short(ob.name)
                    )
                )
        for curve in group:
            ax.plot(
                curve.run.x[:, 0],
                curve.run.x[:, 1],
                curve.style,
                color=curve.colour,
                lw=1.6,
                label=curve.label,
            )
        (xs, ys) = zip(*(scene_limits(c.run) for c in group), strict=True)
        ax.set_xlim(min(x[0] for x in xs), max(x[1] for x in xs))
        ax.set_ylim(min(y[0] for y in ys), max(y[1] for y in ys))
        ax.set_aspect("equal", adjustable="box")
        ax.set_xlabel("x [m]")
        ax.set_ylabel("y [m]")
        ax.grid(True, lw=0.4, alpha=0.5)
        ax.set_title(f"{short(scenario)}: trajectories (dynamic obstacles hollow at t = 0)", loc="left")
        # Outside the axes: a legend inside would cover some path, wherever it goes.
        ax.legend(loc="upper left", bbox_to_anchor=(1.01, 1.0), fontsize=8)
    fig.tight_layout()
    return fig


def plot_trajectories(curves: Sequence[Curve], path: Path) -> Path:
    """Agent paths of several runs in the x-y plane over the reference and obstacles, one panel per scenario.

    Parameters
    ----------
    curves : sequence of Curve
        Runs to draw; the first run of a scenario supplies its reference and obstacles.
    path : Path
        PNG to write.

    Returns
    -------
    Path
        ``path``.
    """
    return save_figure(_trajectories_figure(curves), path)


def _time_series_figure(curves: Sequence[Curve], series, ylabel: str, title: str, contact: bool) -> Figure:
    groups = _by_scenario(curves)
    n = max(len(groups), 1)
    fig, axes = plt.subplots(n, 1, figsize=(9, 3.6 * n), squeeze=False)
    for ax, (scenario, group) in zip(axes[:, 0], groups.items(), strict=False):
        for curve in group:
            ax.plot(
                curve.run.t, series(curve.run), curve.style, color=curve.colour, lw=1.2, label=curve.label
            )
        if contact:
            ax.axhline(0.0, color="k", lw=1.0, ls=":", label="contact (0 m)")
        ax.set_xlabel("time [s]")
        ax.set_ylabel(ylabel)
        ax.grid(True, lw=0.4, alpha=0.5)
        ax.set_title(f"{short(scenario)}: {title}", loc="left")
        ax.legend(loc="upper left", bbox_to_anchor=(1.01, 1.0), fontsize=8)
    fig.tight_layout()
    return fig


def _error_norm(run: RunData) -> np.ndarray:
    return np.linalg.norm(run.e, axis=1)


def _nearest_clearance(run: RunData) -> np.ndarray:
    """Clearance to the nearest obstacle per sample; NaN where no obstacle has a value (or there is none)."""
    c = np.min(np.where(np.isnan(run.clearance), np.inf, run.clearance), axis=1, initial=np.inf)
    return np.where(c == np.inf, np.nan, c)


def plot_error_norms(curves: Sequence[Curve], path: Path) -> Path:
    """Tracking-error norm ``||e||`` over time, one line per run, one panel per scenario.

    Parameters
    ----------
    curves : sequence of Curve
        Runs to draw.
    path : Path
        PNG to write.

    Returns
    -------
    Path
        ``path``.
    """
    fig = _time_series_figure(curves, _error_norm, r"$\|e\|$ [m]", "tracking error norm", contact=False)
    return save_figure(fig, path)


def plot_nearest_clearance(curves: Sequence[Curve], path: Path) -> Path:
    """Clearance to the nearest obstacle over time, one line per run, contact line at 0 m.

    Parameters
    ----------
    curves : sequence of Curve
        Runs to draw.
    path : Path
        PNG to write.

    Returns
    -------
    Path
        ``path``.
    """
    fig = _time_series_figure(
        curves, _nearest_clearance, "clearance [m]", "clearance to the nearest obstacle", contact=True
    )
    return save_figure(fig, path)


def _curves(rows: Sequence[Row]) -> tuple[list[Curve], list[Issue]]:
    """The first run (lowest seed) of each row whose run.h5 loads, as a figure curve; each that does not
    load is an issue."""
    methods = sorted({r.method for r in rows})
    palette = plt.get_cmap("tab10").colors
    colours = {m: palette[i % len(palette)] for i, m in enumerate(methods)}
    curves, issues = [], []
    for row in rows:
        for entry in row.runs:
            try:
                run = load_run(entry.path)
            except ArtifactError as exc:
                issues.append(Issue(entry.path, "partial", f"figures omit it: {exc}"))
                continue
            partial = row.status != "complete"
            label = f"{short(row.method)} ({short(row.status)})" if partial else short(row.method)
            curves.append(Curve(label, colours[row.method], "--" if partial else "-", run))
            break
    return curves, issues


# --------------------------------------------------------------------------- comparison: memory diagnostics


def bank_summaries(entries: Iterable[RunEntry]) -> list[BankSummary]:
    """Each distinct task bank the runs used, located once.

    Runs of one store root that name the same bank share it, so ``run.h5`` is
    read once per (store, bank) for its provenance (see
    :func:`alsl_cli.reports.report.locate_bank_summary`); banks are told apart by the
    summary found or, when none is, by name and the places looked.

    Parameters
    ----------
    entries : iterable of RunEntry
        The runs, e.g. from :func:`load_entries`.

    Returns
    -------
    list of BankSummary
        In the order the runs first name them; runs without a bank add none.
    """
    firsts: dict[tuple[str, Path], RunEntry] = {}
    for entry in entries:
        named = entry.summary.get("bank")
        if named is None and "bank" in entry.summary:
            continue  # the method loads no bank
        # A run whose summary names no bank names it only in its run.h5: a group of its own.
        store = entry.path.resolve().parent.parent if isinstance(named, str) else entry.path.resolve()
        firsts.setdefault((str(named), store), entry)
    banks: dict[Any, BankSummary] = {}
    for entry in firsts.values():
        bank = locate_bank_summary(entry.path, entry.summary, read_inputs(entry.path))
        if bank is not None:
            banks.setdefault(bank.path.resolve() if bank.path else (bank.name, bank.looked), bank)
    return list(banks.values())


# --------------------------------------------------------------------------- comparison: report


def _paired_blocks(table: ComparisonTable) -> list[Block]:
    """The "paired by seed" section; none when nothing is paired and no named baseline is missing."""
    if not table.paired and not table.unpaired:
        return []
    if table.baseline is None:
        against = (
            "the scenario's baseline (`alsl` if it ran, else the first method; `baseline=<method>` picks one)"
        )
    else:
        against = f"the baseline `{short(table.baseline)}`"
    blocks: list[Block] = [
        Heading("Paired by seed"),
        Paragraph(
            f"Each method minus {against} over the seeds both ran (mean and 95 % paired-bootstrap "
            "interval): the seed's common part cancels. Task windows are paired by their index."
        ),
    ]
    if table.unpaired:
        scenarios = ", ".join(f"`{short(s)}`" for s in table.unpaired)
        blocks.append(
            Paragraph(
                f"Baseline `{short(table.baseline)}` has no complete run in {scenarios}: nothing is paired there."
            )
        )
    if table.paired:
        blocks += _paired_tables(table)
    return blocks


def metric_blocks(table: ComparisonTable) -> list[Block]:
    """A heading and table per section of the table's metrics (overall, avoidance, task windows,
    forgetting); one line when there is no row."""
    if not table.rows:
        return [Paragraph("No run could be included.")]
    blocks: list[Block] = []
    for section in _sections(table):
        blocks += [Heading(section[0].upper() + section[1:])]
        if section == AVOIDANCE:
            blocks.append(Paragraph(AVOIDANCE_NOTE + " A side cell counts the runs that passed left."))
        blocks.append(_section_table(table, section))
    return blocks


def _comparison_blocks(
    folder: Path,
    table: ComparisonTable,
    banks: Sequence[BankSummary],
    issues: Sequence[Issue],
    figures: bool,
) -> list[Block]:
    complete = sum(len(r.runs) for r in table.rows if r.status == "complete")
    partial = sum(len(r.runs) for r in table.rows if r.status != "complete")
    blocks: list[Block] = [
        Heading(f"Comparison: {short(folder.resolve().name)}", 1),
        Bullets(
            (
                f"folder: `{folder}`",
                f"runs: {complete} complete, {partial} partial, "
                f"{sum(i.included == 'no' for i in issues)} not included",
                "scenarios: "
                + (", ".join(f"`{short(s)}`" for s in dict.fromkeys(r.scenario for r in table.rows)) or MISSING),
                "methods: "
                + (", ".join(f"`{short(m)}`" for m in sorted({r.method for r in table.rows})) or MISSING),
            )
        ),
        Paragraph(
            "Complete runs of a method share a row: a cell is the mean over its runs (seeds) and, with "
            "more than one, a 95 % percentile-bootstrap interval of the mean in brackets; `n` counts the "
            "runs. A partial run (not complete) has its own row. `—` marks a metric the summaries do not "
            "hold; `(k of n)` says how many of the row's runs hold a value."
        ),
    ]
    if issues:
        counts = {k: sum(i.included == k for i in issues) for k in ("no", "partial", "yes")}
        blocks.append(
            Note(
                f"**{counts['no']} run(s) not included, {counts['partial']} partial, {counts['yes']} "
                "warning(s)** — see the last section."
            )
        )
    blocks += metric_blocks(table)
    blocks += _paired_blocks(table)
    blocks.append(Heading(MEMORY_HEADING))
    for bank in banks:
        blocks += frozen_test_blocks(bank)
    if not banks:
        blocks.append(Paragraph("No run used a task bank."))
    blocks.append(Heading("Runs not included / partial"))
    if issues:
        blocks.append(
            Table(
                ("folder", "included", "reason"), tuple((str(i.path), i.included, i.reason) for i in issues)
            )
        )
    else:
        blocks.append(Paragraph("Every run found is complete and included."))
    if figures:
        blocks += [
            Heading("Figures"),
            Paragraph("The first seed of each row; a partial run is dashed."),
            Image(COMPARE_FIGURES["trajectories"], "Trajectories with the reference and obstacles"),
            Image(COMPARE_FIGURES["error_norm"], "Tracking error norm"),
            Image(COMPARE_FIGURES["nearest_clearance"], "Clearance to the nearest obstacle"),
        ]
    return blocks


def write_comparison(folder: Path, out_dir: Path, baseline: str | None = None) -> Path:
    """Compare every online run under ``folder``: ``comparison.csv``, ``comparison.md``, ``report.html`` and figures.

    Runs are found as :func:`find_runs` describes. Runs whose summary is
    missing or unreadable, runs that are not complete, and runs whose
    ``run.h5`` cannot be drawn are listed in the "runs not included /
    partial" section, never dropped silently. The memory diagnostics show
    the frozen-weight test of each distinct bank the runs used
    (:func:`bank_summaries`).

    Parameters
    ----------
    folder : Path
        A folder of runs: a Hydra multirun folder, ``<store.root>/online`` or any folder above them.
    out_dir : Path
        Output directory, replaced as a whole (see :func:`alsl_cli.reports.document.report_folder`).
    baseline : str or None
        Method the "paired by seed" tables subtract (see :func:`comparison_table`).

    Returns
    -------
    Path
        Path of ``comparison.md``.

    Raises
    ------
    alsl_cli.pipeline.errors.ArtifactError
        If ``folder`` is not a folder, or holds neither a run nor an online-run job, or ``out_dir`` cannot be
        written.
    """
    folder = Path(folder)
    run_dirs, issues = find_runs(folder)
    if not run_dirs and not issues:
        raise ArtifactError(
            f"{folder}: no online run found (no summary.json and no online-run job folder under it)"
        )
    entries, entry_issues = load_entries(run_dirs)
    keys, entries = config_groups(entries)
    entries, repeats = drop_repeats(entries)
    entry_issues += [Issue(r.path, "no", f"the same config and seed as {k.path}: a copy or a re-run, counted once")
                     for r, k in repeats]
    table = comparison_table(entries, baseline=baseline, group_keys=keys)
    curves, curve_issues = _curves(table.rows)
    issues = [*issues, *entry_issues, *curve_issues]
    blocks = _comparison_blocks(folder, table, bank_summaries(entries), issues, bool(curves))
    with report_folder(out_dir) as build:
        if curves:
            plot_trajectories(curves, build / COMPARE_FIGURES["trajectories"])
            plot_error_norms(curves, build / COMPARE_FIGURES["error_norm"])
            plot_nearest_clearance(curves, build / COMPARE_FIGURES["nearest_clearance"])
        write_text_atomic(build / "comparison.csv", comparison_csv(table))
        md = write_documents(blocks, f"Comparison: {short(folder.resolve().name)}", build, "comparison")
    return Path(out_dir) / md.name
