"""The comparison table of many runs: its numbers (means and bootstrap intervals over seeds), its CSV and its
document blocks.

:func:`comparison_table` turns the runs' summaries (:class:`alsl_cli.reports.runs.RunEntry`) into a
:class:`ComparisonTable` once: a row per (scenario, method, group values) of complete runs, a row per partial run;
a column per metric (overall, per obstacle the side passed, per task window its metrics, forgetting), each cell the
mean and bootstrap interval over the row's seeds (:mod:`alsl_cli.model.stats`); and each method minus a baseline
paired by seed. :func:`comparison_csv` and :func:`metric_blocks` (with the paired tables) render it; the
comparison and the sweep report both show it.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from alsl_cli.model.stats import bootstrap_ci, paired_bootstrap_ci
from alsl_cli.pipeline.summary import (
    ABSENT,
    APPROACH_KEYS,
    FORGETTING_KEYS,
    FORGETTING_TASK_KEYS,
    KEYS,
    TASK_KEYS,
    TIMING_KEYS,
    RunSummary,
    value_at,
)
from alsl_cli.reports.blocks import AVOIDANCE_NOTE, HJB_LAST_SECOND_LABEL
from alsl_cli.reports.document import MISSING, Block, Heading, Paragraph, Table, fmt, render_csv, short
from alsl_cli.reports.runs import RunEntry

__all__ = ["OVERALL", "AVOIDANCE", "FORGETTING", "Column", "Stat", "Row", "PairedRow", "ComparisonTable",
           "comparison_table", "comparison_csv", "metric_value", "metric_blocks", "paired_blocks"]

OVERALL = "overall"
AVOIDANCE = "avoidance"
FORGETTING = "forgetting"

# Section ranks (first element of Column.rank): overall, avoidance, then task window i at 1 + i, forgetting last.
_AVOIDANCE_RANK = 1
_FORGETTING_RANK = 10**6

# (dotted key in summary.json, label, place in the overall section); min clearance columns take place 1.
_OVERALL_FIELDS = (
    (KEYS.collisions, "collisions [steps]", 0),
    (KEYS.rmse, "RMSE [m]", 2),
    (KEYS.max_error, "max error [m]", 3),
    (KEYS.control_effort, "control effort", 4),
    (KEYS.feedback_effort, "feedback effort", 5),
    (KEYS.hjb_improvement, "HJB improvement over the start", 6),
    (KEYS.selection_outcome, "selection outcome", 7),
    (KEYS.selection_relevance, "selection kind match", 8),
    (KEYS.filter_infeasible_steps, "filter infeasible steps", 9),
    (f"{KEYS.timing}.{TIMING_KEYS.wall_s}", "wall time [s]", 10),
)
# (key of a task in summary.json's tasks, label, kind)
_TASK_FIELDS = (
    (TASK_KEYS.rmse, "RMSE [m]", "number"),
    (TASK_KEYS.hjb_median, "HJB median", "number"),
    (TASK_KEYS.hjb_last_second_median, HJB_LAST_SECOND_LABEL, "number"),
    (TASK_KEYS.hjb_improvement, "HJB improvement", "number"),
    (TASK_KEYS.hjb_converge_time, "HJB converge time [s]", "converge"),
    (TASK_KEYS.recalled_same, "recalled same", "flag"),
)
# Metrics the "paired by seed" tables difference: overall keys, and task fields per task window.
_PAIRED_KEYS = (KEYS.collisions, KEYS.rmse, KEYS.max_error, KEYS.control_effort, KEYS.feedback_effort,
                KEYS.hjb_improvement, KEYS.selection_outcome, KEYS.selection_relevance)
_PAIRED_TASK_FIELDS = (TASK_KEYS.rmse, TASK_KEYS.hjb_median)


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


def _passed_left(side: str) -> bool | None:
    """An avoidance side as a flag (left is True), so the runs passing left count like a boolean; an odd
    value is null (shown, not counted)."""
    return side == "left" if side in ("left", "right") else None


def _summary_metrics(summary: RunSummary) -> list[tuple[Column, Any]]:
    """Every metric of one summary.json the comparison shows, with its raw value (or ABSENT)."""
    out = [
        (Column(key, label, OVERALL, rank=(0, place), paired=key in _PAIRED_KEYS), value_at(summary, key))
        for key, label, place in _OVERALL_FIELDS
    ]
    for name, value in summary.min_clearance.items():
        column = Column(f"{KEYS.min_clearance}.{name}", f"min clearance {short(name)} [m]", OVERALL, rank=(0, 1))
        out.append((column, value))
    for name, approach in summary.avoidance.items():
        # One rank for all: each obstacle's lateral offset and side stay together, in the runs' order.
        rank = (_AVOIDANCE_RANK, 0)
        at = f"{KEYS.avoidance}.{name}"
        lateral = Column(f"{at}.{APPROACH_KEYS.lateral}", f"{short(name)} lateral [m]", AVOIDANCE, rank=rank)
        side = Column(f"{at}.left", f"{short(name)} side", AVOIDANCE, "side", rank)
        out += [(lateral, approach.lateral), (side, _passed_left(approach.side))]
    for i, task in enumerate(summary.tasks, start=1):
        obstacle = MISSING if task.obstacle is None else task.obstacle
        section = f"task {i}: {short(obstacle)}" + (f" ({short(task.kind)})" if task.kind is not None else "")
        for place, (field, label, kind) in enumerate(_TASK_FIELDS):
            column = Column(
                f"task{i}.{obstacle}.{field}",
                label,
                section,
                kind,
                rank=(_AVOIDANCE_RANK + i, place),
                paired=field in _PAIRED_TASK_FIELDS,
            )
            out.append((column, task.held(field)))
    rank = (_FORGETTING_RANK, 0)
    forgetting = summary.forgetting
    if forgetting is not None:
        # Each task's ratio (its residuals and flags stay in summary.json), then the median ratios; one rank for
        # all, so the tasks keep the order the runs list them in.
        for name, task in forgetting.tasks.items():
            if task.recorded(FORGETTING_TASK_KEYS.ratio):
                key = f"{KEYS.forgetting}.{FORGETTING_KEYS.tasks}.{name}.{FORGETTING_TASK_KEYS.ratio}"
                out.append((Column(key, short(name), FORGETTING, rank=rank), task.ratio))
        for key, learned, value in forgetting.medians():
            column = Column(f"{KEYS.forgetting}.{key}", f"{learned} tasks (median ratio)", FORGETTING, rank=rank)
            out.append((column, value))
    elif summary.recorded(KEYS.forgetting):
        out.append((Column(KEYS.forgetting, "forgetting", FORGETTING, rank=rank), None))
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
        first[KEYS.forgetting] = (
            len(first),
            Column(KEYS.forgetting, "forgetting", FORGETTING, rank=(_FORGETTING_RANK, 0)),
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


def metric_value(summary: RunSummary, key: str) -> float:
    """The metric ``key`` (dotted, e.g. ``timing.wall_s``) of a summary as a float; NaN when it is
    absent, null or not a number (the same reading as the table's cells)."""
    return _number(value_at(summary, key))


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
    present = [v for v in values if v is not ABSENT]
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
                # A run with a task window holds every field's key of it (maybe ABSENT-valued).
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
            c.key: _stat([metrics[e.path].get(c.key, ABSENT) for e in runs], level, n_boot, seed)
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



def paired_blocks(table: ComparisonTable) -> list[Block]:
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

