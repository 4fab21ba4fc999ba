"""The report of one Hydra sweep of online runs: sweep.csv, sweep.md, report.html and a plot per metric.

:func:`write_sweep` reads a multirun folder (``alsl online-run -m ...``). Its
jobs are found as the comparison finds them
(:func:`alsl_cli.reports.runs.find_jobs`): each job wrote its run into its own job
folder, and its ``.hydra/overrides.yaml`` names it. A config key whose value
differs between runs of one scenario and method is a group key
(:func:`alsl_cli.reports.runs.config_groups`), so ``method.lam=0.01,0.1,1`` gives a
row per λ; the seed is not one, because the seeds are the repetitions a row
averages over.
The numbers are the comparison's table (:func:`alsl_cli.reports.table.comparison_table`
with the group values): mean and 95 % bootstrap interval over the seeds of
each (scenario, method, group values). A job that is not in a complete row
is listed with why (:func:`collect_sweep`): its run did not complete
(diverged, interrupted: its own row), it failed (the marker
``.alsl_job.json`` it left in its folder says why), it has no summary of its own
yet (running or broken). A box
and strip plot per metric shows every run of every group.
"""

from __future__ import annotations

import math
import os
from collections import Counter
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path

import matplotlib.pyplot as plt
import numpy as np
from matplotlib.figure import Figure

from alsl_cli.pipeline.artifacts import write_text_atomic
from alsl_cli.pipeline.errors import ArtifactError
from alsl_cli.pipeline.jobs import FAILED, expected_jobs, mtime, read_marker, read_overrides, varying
from alsl_cli.pipeline.names import HYDRA_CONFIG, HYDRA_DIR, MULTIRUN_FILE, SUMMARY_FILE, SWEEP_STEM, Marker
from alsl_cli.pipeline.summary import KEYS, TIMING_KEYS
from alsl_cli.reports.document import (
    MISSING,
    Block,
    Bullets,
    Heading,
    Image,
    Note,
    Paragraph,
    Table,
    report_folder,
    short,
    write_documents,
)
from alsl_cli.reports.runs import RunEntry, config_groups, drop_repeats, find_jobs, load_entries
from alsl_cli.reports.style import headless, literal, save_figure
from alsl_cli.reports.table import (
    ComparisonTable,
    Row,
    comparison_csv,
    comparison_table,
    metric_blocks,
    metric_value,
)

__all__ = [
    "SWEEP_METRICS",
    "Job",
    "JobIssue",
    "Sweep",
    "read_job",
    "swept_keys",
    "collect_sweep",
    "plot_metric",
    "write_sweep",
]

MIN_CLEARANCE = KEYS.min_clearance  # the plots' "min clearance over obstacles": the minimum of min_clearance.*

# (summary key, label, PNG): one box/strip plot each. Labels follow the comparison's columns.
SWEEP_METRICS = (
    (KEYS.rmse, "RMSE [m]", "sweep_rmse.png"),
    (KEYS.max_error, "max error [m]", "sweep_max_error.png"),
    (KEYS.collisions, "collisions [steps]", "sweep_collisions.png"),
    (MIN_CLEARANCE, "min clearance over obstacles [m]", "sweep_min_clearance.png"),
    (KEYS.control_effort, "control effort", "sweep_control_effort.png"),
    (KEYS.feedback_effort, "feedback effort", "sweep_feedback_effort.png"),
    (KEYS.hjb_improvement, "HJB improvement over the start", "sweep_hjb_improvement.png"),
    (KEYS.selection_outcome, "selection outcome", "sweep_selection_outcome.png"),
    (KEYS.selection_relevance, "selection kind match", "sweep_selection_relevance.png"),
    (f"{KEYS.timing}.{TIMING_KEYS.wall_s}", "wall time [s]", "sweep_wall_time.png"),
)

RUNNING = "running or broken"
EARLIER = "earlier sweep"
_ISSUES_HEADING = "Failed, not complete and unfinished jobs"


# --------------------------------------------------------------------------- sweep: jobs


@dataclass(frozen=True)
class Job:
    """One online-run job of a sweep.

    Attributes
    ----------
    path : Path
        The job folder (Hydra's ``hydra.runtime.output_dir``).
    name : str
        The job folder relative to the sweep folder.
    run_dir : Path
        Where the job writes its run (see :func:`alsl_cli.reports.runs.find_jobs`).
    overrides : tuple of (str, str)
        (key, value) of each override in ``.hydra/overrides.yaml``, in order.
    """

    path: Path
    name: str
    run_dir: Path
    overrides: tuple[tuple[str, str], ...]

    def value(self, key: str) -> str:
        return dict(self.overrides).get(key, MISSING)


@dataclass(frozen=True)
class JobIssue:
    """A job (or the sweep folder) that adds nothing to a complete row, and why.

    Attributes
    ----------
    job : str
        The job folder relative to the sweep folder (``.`` for the sweep as a whole).
    overrides : str
        The job's overrides whose values differ between jobs (all of them when none differs).
    state : str
        ``failed``, ``running or broken``, a run status other than ``complete`` (``diverged``, ...),
        ``unreadable``, ``earlier sweep`` (a job folder older than the sweep's multirun.yaml), ``repeat``
        (the same config and seed as another job's run) or ``missing jobs``.
    reason : str
        Why, in one line.
    """

    job: str
    overrides: str
    state: str
    reason: str


@dataclass(frozen=True)
class Sweep:
    """What :func:`collect_sweep` found.

    Attributes
    ----------
    folder : Path
        The sweep folder.
    jobs : int
        Job folders found (online-run jobs and unreadable ones).
    group_keys : tuple of str
        Config keys whose values differ between runs of one scenario and method: the table's group columns.
    fixed : tuple of str
        Overrides with the same value in every job, as ``key=value``.
    entries : tuple of RunEntry
        The runs with a summary of their own, complete or not, with their group values.
    issues : tuple of JobIssue
        Every job not in a complete row, and sweep-wide problems.
    """

    folder: Path
    jobs: int
    group_keys: tuple[str, ...]
    fixed: tuple[str, ...]
    entries: tuple[RunEntry, ...]
    issues: tuple[JobIssue, ...]


def read_job(job: Path, run_dir: Path, folder: Path) -> Job:
    """The job of folder ``job``, with the overrides of its ``.hydra/overrides.yaml``.

    Raises
    ------
    alsl_cli.pipeline.errors.ArtifactError
        If the overrides file is missing or is not a YAML list.
    """
    return Job(job, _relative(job, folder), run_dir, read_overrides(job))


def _relative(path: Path, folder: Path) -> str:
    try:
        return str(path.relative_to(folder))
    except ValueError:
        return str(path)


def swept_keys(jobs: Sequence[Job]) -> tuple[tuple[str, ...], tuple[str, ...]]:
    """The override keys whose value differs between jobs, and the overrides the same in every job
    (:func:`alsl_cli.pipeline.jobs.varying`)."""
    return varying([job.overrides for job in jobs])


def _is_current(path: Path, since: float) -> bool:
    """Whether ``path`` exists and was written after the job started (Hydra writes .hydra/ first): a
    summary from an earlier run into the same folder is not this job's."""
    written = mtime(path)
    return written is not None and written >= since


def _outcome(job: Job) -> RunEntry | tuple[str, str]:
    """The job's run, or (state, reason) when the table has no run of it."""
    since = os.stat(job.path / HYDRA_DIR / HYDRA_CONFIG).st_mtime
    summary = job.run_dir / SUMMARY_FILE
    marker = read_marker(job.path)
    if marker is not None and marker[Marker.STATUS] == FAILED:
        return FAILED, f"{marker.get(Marker.COMMAND, '?')}: {marker.get(Marker.ERROR, '(no error recorded)')}"
    if not summary.exists():
        return RUNNING, f"no summary yet ({summary} not found)"
    if not _is_current(summary, since):
        return RUNNING, f"no summary of its own yet: {summary} predates the job"
    entries, problems = load_entries([job.run_dir])
    return entries[0] if entries else ("unreadable", problems[0].reason)


def collect_sweep(folder: Path) -> Sweep:
    """Every job of a sweep folder: its run with its group values, or why it has none.

    Parameters
    ----------
    folder : Path
        A Hydra multirun folder of ``online-run``.

    Returns
    -------
    Sweep
        The group keys, the runs and the jobs to list.

    Raises
    ------
    alsl_cli.pipeline.errors.ArtifactError
        If ``folder`` is not a folder or holds no online-run job.
    """
    folder = Path(folder)
    if not folder.is_dir():
        raise ArtifactError(f"{folder} does not exist or is not a folder")
    found, unreadable = find_jobs(folder)
    if not found and not unreadable:
        raise ArtifactError(
            f"{folder}: no online-run job found (sweep= takes the folder of an `alsl online-run -m` sweep, "
            "e.g. runs/multirun/online/<date>; compare= takes any folder of runs)"
        )
    jobs, issues = [], [JobIssue(_relative(i.path, folder), "", "unreadable", i.reason) for i in unreadable]
    # Hydra writes multirun.yaml when a sweep starts: a job folder set up before it is an earlier sweep's
    start = mtime(folder / MULTIRUN_FILE)
    earlier = [j for j, _ in found if start is not None and mtime(j / HYDRA_DIR / HYDRA_CONFIG) < start - 1.0]
    issues += [JobIssue(_relative(j, folder), "", EARLIER, "set up before this folder's last sweep started "
                        "(multirun.yaml): an earlier sweep's job, left out") for j in earlier]
    found = [(j, r) for j, r in found if j not in earlier]
    for job_dir, run_dir in found:
        try:
            jobs.append(read_job(job_dir, run_dir, folder))
        except ArtifactError as exc:
            issues.append(JobIssue(_relative(job_dir, folder), "", "unreadable", str(exc)))
    varying, fixed = swept_keys(jobs)
    entries, partial = [], []
    for job in jobs:
        # The job's differing overrides name it in the list (the fixed ones are stated once).
        label = " ".join(f"{k}={v}" for k, v in job.overrides if k in varying or not varying)
        outcome = _outcome(job)
        if isinstance(outcome, tuple):
            issues.append(JobIssue(job.name, label, *outcome))
            continue
        entries.append(outcome)
        if outcome.status != "complete":
            partial.append(
                JobIssue(
                    job.name,
                    label,
                    outcome.status,
                    f"its run stopped with status {outcome.status}: shown in its own row, its metrics "
                    "cover only the recorded part",
                )
            )
    issues += partial
    group_keys, entries = config_groups(entries)
    entries, repeats = drop_repeats(entries)
    issues += [JobIssue(_relative(r.path, folder), "", "repeat", f"the same config and seed as "
                        f"{_relative(k.path, folder)}: counted once") for r, k in repeats]
    expected, present = expected_jobs(folder), len(found) + len(unreadable)
    if expected is not None and present < expected:
        issues.append(
            JobIssue(
                ".",
                "",
                "missing jobs",
                f"multirun.yaml sweeps {expected} jobs but {present} job folders are here: the sweep is still "
                "running, or its launcher lost jobs before they started (a SLURM job cancelled in the queue)",
            )
        )
    return Sweep(folder, present, group_keys, fixed, tuple(entries), tuple(issues))


# --------------------------------------------------------------------------- sweep: figures


def _run_value(entry: RunEntry, key: str) -> float:
    if key != MIN_CLEARANCE:
        return metric_value(entry.summary, key)
    values = [metric_value(entry.summary, f"{MIN_CLEARANCE}.{name}") for name in entry.summary.min_clearance]
    return min((v for v in values if not math.isnan(v)), default=math.nan)


def _group_label(row: Row, table: ComparisonTable, scenario: bool) -> str:
    lines = ([row.scenario] if scenario else []) + [row.method]
    return "\n".join(map(literal, lines + [f"{k}={v}" for k, v in zip(table.group_keys, row.group, strict=True)]))


def _metric_figure(table: ComparisonTable, key: str, label: str) -> Figure:
    """Build the figure of :func:`plot_metric` without saving it."""
    several = len({r.scenario for r in table.rows}) > 1
    # A group's partial runs (own rows) share the position of its complete ones.
    positions = {
        ident: i for i, ident in enumerate(dict.fromkeys((r.scenario, r.method, r.group) for r in table.rows))
    }
    labels: dict[int, str] = {}
    boxes: dict[int, list[float]] = {}
    points: list[tuple[int, float, bool]] = []
    for row in table.rows:
        at = positions[(row.scenario, row.method, row.group)]
        labels.setdefault(at, _group_label(row, table, several))
        values = [v for v in (_run_value(e, key) for e in row.runs) if not math.isnan(v)]
        complete = row.status == "complete"
        if complete and values:
            boxes[at] = values
        points += [(at, v, complete) for v in values]
    fig, ax = plt.subplots(figsize=(max(4.0, 1.2 * len(positions) + 2.0), 4.2))
    if boxes:
        ax.boxplot(
            list(boxes.values()),
            positions=list(boxes),
            widths=0.5,
            showfliers=False,  # every run is drawn as a point anyway
            medianprops={"color": "k"},
        )
    # Fixed jitter seed: the same sweep gives the same picture.
    jitter = np.random.default_rng(0).uniform(-0.15, 0.15, len(points))
    for done, style in (
        (True, {"marker": "o", "color": "tab:blue", "alpha": 0.7, "label": "run"}),
        (False, {"marker": "x", "color": "tab:red", "label": "run not complete"}),
    ):
        xs = [at + j for (at, _, c), j in zip(points, jitter, strict=True) if c is done]
        ys = [v for at, v, c in points if c is done]
        if xs:
            ax.plot(xs, ys, ls="none", ms=5, zorder=3, **style)
    ax.set_xticks(list(labels), [labels[i] for i in labels], fontsize=8)
    ax.set_xlim(-0.6, len(positions) - 0.4)
    ax.set_ylabel(label)
    ax.grid(True, axis="y", lw=0.4, alpha=0.5)
    ax.set_title(f"{label} per group (box: complete runs)", loc="left")
    if any(not c for _, _, c in points):
        ax.legend(loc="upper left", bbox_to_anchor=(1.01, 1.0), fontsize=8)
    fig.tight_layout()
    return fig


def plot_metric(table: ComparisonTable, key: str, label: str, path: Path) -> Path | None:
    """A box over each group's complete runs and every run as a jittered point; a partial run is a red x.

    Parameters
    ----------
    table : ComparisonTable
        The sweep's table (rows split by group values).
    key : str
        Summary key (dotted), or ``min_clearance`` for the minimum over the obstacles.
    label : str
        Axis label.
    path : Path
        PNG to write.

    Returns
    -------
    Path or None
        ``path``; None (nothing written) when no run holds a value of ``key``.
    """
    if not any(not math.isnan(_run_value(e, key)) for r in table.rows for e in r.runs):
        return None
    return save_figure(_metric_figure(table, key, label), path)


# --------------------------------------------------------------------------- sweep: report


def _states(issues: Sequence[JobIssue]) -> str:
    return ", ".join(f"{n} {state}" for state, n in sorted(Counter(i.state for i in issues).items()))


def _counts(sweep: Sweep) -> str:
    complete = sum(e.status == "complete" for e in sweep.entries)
    jobs = [i for i in sweep.issues if i.job != "."]  # "." is the sweep as a whole, not a job
    return f"jobs: {sweep.jobs} ({', '.join(filter(None, (f'{complete} complete', _states(jobs))))})"


def _sweep_blocks(
    sweep: Sweep, table: ComparisonTable, figures: Mapping[str, str], empty: Sequence[str]
) -> list[Block]:
    keys = ", ".join(f"`{short(k)}`" for k in sweep.group_keys) or "none (only seed, scenario or method differ)"
    blocks: list[Block] = [
        Heading(f"Sweep: {short(sweep.folder.resolve().name)}", 1),
        Bullets(
            (
                f"folder: `{sweep.folder}`",
                _counts(sweep),
                f"group keys (config keys that differ between runs of one scenario and method): {keys}",
                "same in every job: " + (", ".join(f"`{short(o)}`" for o in sweep.fixed) or MISSING),
            )
        ),
        Paragraph(
            "Complete runs of a (scenario, method) and group-key values share a row: a cell is the mean over "
            "its runs (seeds) and, with more than one, a 95 % percentile-bootstrap interval of the mean in "
            "brackets; `n` counts the runs. A run that did not complete has its own row. `—` marks a metric "
            "the summaries do not hold; `(k of n)` says how many of the row's runs hold a value."
        ),
    ]
    if sweep.issues:
        blocks.append(
            Note(
                f"**Jobs without a complete run: {_states(sweep.issues)}** — see {_ISSUES_HEADING.lower()} below."
            )
        )
    blocks += metric_blocks(table)
    blocks.append(Heading(_ISSUES_HEADING))
    if sweep.issues:
        rows = tuple((short(i.job, 200), short(i.overrides, 200), short(i.state), i.reason) for i in sweep.issues)
        blocks.append(Table(("job", "overrides", "state", "reason"), rows))
    else:
        blocks.append(Paragraph("Every job has a complete run, and every run is in the table."))
    blocks.append(Heading("Figures"))
    if figures:
        blocks.append(
            Paragraph(
                "Per group, a box over its complete runs (median, quartiles, whiskers to 1.5 IQR) and every "
                "run as a point, jittered sideways; a red x is a run that did not complete."
            )
        )
        blocks += [Image(file, label) for label, file in figures.items()]
    if empty:
        blocks.append(Paragraph("No run holds a value of: " + ", ".join(empty) + " (no figure)."))
    return blocks


def write_sweep(folder: Path, out_dir: Path) -> Path:
    """Report a sweep: ``sweep.csv``, ``sweep.md``, a self-contained ``report.html`` and a PNG per metric.

    Jobs, group keys and listed jobs are as :func:`collect_sweep` finds them; the table and its CSV are
    the comparison's (:func:`alsl_cli.reports.table.comparison_table`, :func:`alsl_cli.reports.table.comparison_csv`)
    with a column per group key.

    Parameters
    ----------
    folder : Path
        A Hydra multirun folder of ``online-run``.
    out_dir : Path
        Output directory, replaced as a whole (see :func:`alsl_cli.reports.document.report_folder`).

    Returns
    -------
    Path
        Path of ``sweep.md``.

    Raises
    ------
    alsl_cli.pipeline.errors.ArtifactError
        If ``folder`` is not a folder or holds no online-run job.
    """
    sweep = collect_sweep(folder)
    table = comparison_table(list(sweep.entries), group_keys=sweep.group_keys)
    headless()
    with report_folder(out_dir) as build:
        figures, empty = {}, []
        for key, label, file in SWEEP_METRICS:
            if plot_metric(table, key, label, build / file) is None:
                empty.append(label)
            else:
                figures[label] = file
        write_text_atomic(build / f"{SWEEP_STEM}.csv", comparison_csv(table))
        blocks = _sweep_blocks(sweep, table, figures, empty)
        md = write_documents(blocks, f"Sweep: {short(sweep.folder.resolve().name)}", build, SWEEP_STEM)
    return Path(out_dir) / md.name
