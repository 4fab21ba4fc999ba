"""The comparison of many online runs (``alsl report compare=<folder>``): ``comparison.csv``, ``comparison.md``,
``report.html`` and figures.

:func:`write_comparison` finds every run under a folder and groups it by config (:mod:`alsl_cli.reports.runs`),
computes the table once (:mod:`alsl_cli.reports.table`), draws the first seed of each row
(:mod:`alsl_cli.reports.compare_figures`) and shows the frozen-weight test of each distinct task bank the runs
used (:func:`alsl_cli.reports.blocks.frozen_test_blocks`). Runs it cannot include, or only in part, are listed
with why, never dropped silently.
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

import matplotlib.pyplot as plt

from alsl_cli.pipeline.artifacts import write_text_atomic
from alsl_cli.pipeline.errors import ArtifactError
from alsl_cli.pipeline.names import COMPARISON_STEM
from alsl_cli.reports.blocks import MEMORY_HEADING, frozen_test_blocks
from alsl_cli.reports.compare_figures import COMPARE_FIGURES, Curve, write_figures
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
from alsl_cli.reports.rundata import BankSummary, load_run
from alsl_cli.reports.runs import Issue, bank_summaries, config_groups, drop_repeats, find_runs, load_entries
from alsl_cli.reports.style import headless, literal
from alsl_cli.reports.table import (
    ComparisonTable,
    Row,
    comparison_csv,
    comparison_table,
    metric_blocks,
    paired_blocks,
)

__all__ = ["write_comparison"]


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
            label = literal(f"{short(row.method)} ({short(row.status)})", None) if partial else literal(row.method)
            curves.append(Curve(label, colours[row.method], "--" if partial else "-", run))
            break
    return curves, issues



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
    blocks += paired_blocks(table)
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
    headless()
    with report_folder(out_dir) as build:
        if curves:
            write_figures(curves, build)
        write_text_atomic(build / f"{COMPARISON_STEM}.csv", comparison_csv(table))
        md = write_documents(blocks, f"Comparison: {short(folder.resolve().name)}", build, COMPARISON_STEM)
    return Path(out_dir) / md.name
