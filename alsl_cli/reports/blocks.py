"""Document blocks more than one report shows: the frozen-weight test of a bank, the selection text, the labels
the run and comparison reports share (so both name a metric the same)."""

from __future__ import annotations

import math
from collections.abc import Sequence

from alsl_cli.pipeline.errors import ArtifactError
from alsl_cli.pipeline.summary import BankRecord, read_model
from alsl_cli.reports.document import MISSING, Block, Paragraph, Table, fmt, short
from alsl_cli.reports.rundata import BankSummary

__all__ = ["MEMORY_HEADING", "AVOIDANCE_NOTE", "HJB_LAST_SECOND_LABEL", "full_state_label", "selection_text",
           "frozen_test_blocks"]

MEMORY_HEADING = "Memory diagnostics: frozen-weight test"
AVOIDANCE_NOTE = (
    "At the closest approach to each obstacle: the agent's lateral offset from the reference (> 0: left of "
    "the reference direction) and the side it passed on."
)
HJB_LAST_SECOND_LABEL = "δ_HJB: last-second HJB median"


def full_state_label(n: int | None) -> str:
    """The name of the full-state RMSE (``rmse_state``) for a state of `n` components, with its units.

    It is unweighted over every state component, so its units are mixed beyond the position; an online run's
    state holds its 2-D position, so a 2-state run's state is the position (m) and the value is the RMSE.

    Parameters
    ----------
    n : int or None
        The number of state components (None: not known, e.g. a summary without ``x0``).

    Returns
    -------
    str
        E.g. ``full-state RMSE (4 states; unweighted, mixed units)``.
    """
    if n == 2:
        return "full-state RMSE (2 states = position, m)"
    return f"full-state RMSE ({'all' if n is None else n} states; unweighted, mixed units)"


def selection_text(names: Sequence[str], costs: Sequence[float]) -> str:
    """The bank tasks selected for a task window with their selection cost J, e.g. ``task07 (J = 0.12)``."""
    if not names:
        return "no bank task selected"
    return ", ".join(f"{short(n)} (J = {c:.3g})" for n, c in zip(names, costs, strict=True))


def _percent(value: float | None) -> str:
    return MISSING if value is None or not math.isfinite(value) else f"{100.0 * value:+.2f}"


def frozen_test_blocks(bank: BankSummary | None) -> list[Block]:
    """The frozen-weight test of a bank as a table and its median, or one line saying why there is none.

    Parameters
    ----------
    bank : BankSummary or None
        From :func:`alsl_cli.reports.rundata.locate_bank_summary`.

    Returns
    -------
    list of Block
        The blocks under the "memory diagnostics" heading; a missing, unreadable or malformed bank summary is one
        paragraph saying so.
    """
    if bank is None:
        return [Paragraph("No task bank: the run names none (its method does not consolidate).")]
    if bank.path is None:
        where = ", ".join(f"`{p}`" for p in bank.looked)
        return [Paragraph(f"The summary of bank `{short(bank.name)}` was not found (looked for {where}).")]
    try:
        record = read_model(bank.path, BankRecord)
    except ArtifactError as exc:
        why = str(exc).removeprefix(f"{bank.path}: ")
        return [Paragraph(f"Cannot read the summary of bank `{short(bank.name)}`, `{bank.path}`: {why}.")]
    test = record.frozen_test
    if test is None:
        return [Paragraph(f"The summary of bank `{short(bank.name)}` (`{bank.path}`) has no frozen_test.")]
    if not test.tasks:
        return [
            Paragraph(
                f"The frozen_test of bank `{short(bank.name)}` (`{bank.path}`) holds no task (built with "
                "`bank.frozen_test=false`, or the bank has no obstacle encounter)."
            )
        ]
    rows = tuple((short(name), fmt(task.init), fmt(task.bank_mean), fmt(task.learning), _percent(task.mean_vs_init))
                 for name, task in test.tasks.items())
    median = _percent(test.median_mean_vs_init)
    median = MISSING if median == MISSING else f"**{median} %**"
    return [
        Paragraph(
            f"Bank `{short(bank.name)}` (`{bank.path}`): the mean episode cost ∫ eᵀQe + ûᵀRû dt of each offline "
            "task with the initial critic frozen (init), the task's bank-mean critic frozen (bank mean) and "
            "Eq. 16 learning from the init (learning). Bank mean vs init = bank mean / init − 1: positive "
            "means remembering the task's weights costs more than the initial weights."
        ),
        Table(("task", "init", "bank mean", "learning", "bank mean vs init [%]"), rows),
        Paragraph(f"Median bank mean vs init: {median}."),
    ]
