"""One online run's report: ``report.md`` and the self-contained ``report.html`` with its figures.

:func:`write_report` loads the run (:func:`alsl_cli.reports.rundata.load_run`), draws its figures
(:mod:`alsl_cli.reports.figures`) and writes the document (:mod:`alsl_cli.reports.document`). The report opens
with a headline (status, collisions, minimum clearance, RMSE and full-state RMSE, HJB residual, the run's
overrides, git commit and alsl version), then the figures (the states and inputs among them), then the tables
(metrics, obstacles, tasks and selections, forgetting, the frozen-weight test of the run's bank,
:func:`alsl_cli.reports.blocks.frozen_test_blocks`) and one list of the terms it uses (:data:`TERMS`).
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any

import numpy as np

from alsl_cli.pipeline.names import REPORT_STEM, STATUS, Run
from alsl_cli.pipeline.summary import FORGETTING_TASK_KEYS
from alsl_cli.reports.blocks import (
    HJB_LAST_SECOND_LABEL,
    MEMORY_HEADING,
    frozen_test_blocks,
    full_state_label,
    selection_text,
)
from alsl_cli.reports.document import (
    MISSING,
    Block,
    Bullets,
    Fact,
    Facts,
    Heading,
    Image,
    Note,
    Paragraph,
    Table,
    fmt,
    report_folder,
    short,
    write_documents,
)
from alsl_cli.reports.figures import FIGURES, write_figures
from alsl_cli.reports.rundata import RunData, load_run, locate_bank_summary
from alsl_cli.reports.style import headless, time_label

# load_run: how a run is read for its report, under the name callers know
__all__ = ["TERMS", "load_run", "write_report"]

# Every term the run report uses that needs a definition, defined here once: the report's "Terms" list is the
# only place they are explained (tables and the headline use the names alone).
TERMS: tuple[tuple[str, str], ...] = (
    ("collisions", "the number of time steps at which the agent's disk overlaps an obstacle (clearance < 0)."),
    ("clearance", "edge-to-edge distance in metres between the agent's disk and an obstacle's body; below 0 is "
                  "contact. Min clearance is its minimum over the run."),
    ("RMSE", "√(mean over time of ‖e‖²) of the tracking error e = x − x_d (agent position minus reference); max "
             "error is the largest ‖e‖."),
    ("full-state RMSE", "√(mean over time of ‖x − x_d‖²) over all n state components, unweighted, so of mixed "
                        "units beyond the position (m and m/s for the double integrator's [p; v]); for a plant "
                        "whose state is its position (the planar UAV) it is the RMSE."),
    ("e_HJB", "the HJB residual of the critic at the current state (Eq. 14): eᵀQe + h + Wᵀ∇φ F − ¼ Wᵀ∇φ D ∇φᵀ W; "
              "0 where the critic's value function solves the HJB equation. The headline gives the median "
              "|e_HJB| over the recorded run."),
    ("δ_HJB", "the median |e_HJB| over the last second of a task window, the paper's convergence criterion."),
    ("HJB converge time", "seconds after a task window's start at which the median |e_HJB| over the next 0.1 s "
                          "first falls below `method.hjb_threshold`; not reached if it never does."),
    ("control effort", "∫ ‖u‖² dt over the recorded run, u the applied control (feedforward included)."),
    ("feedback effort", "∫ ûᵀRû dt, û = u − u_ff the control beyond the reference's feedforward: the paper's "
                        "input cost (Eq. 2)."),
    ("HJB start, improvement", "the same HJB figure of the run's initial critic (critic.init, on its floors) "
                               "evaluated at the run's own states, what a critic that never learns scores "
                               "there; improvement = the run's δ_HJB over the start's (below 1: learning "
                               "lowered the residual; 1: unchanged; — where the start's is 0, nothing to "
                               "learn). The overall figure is the median over task windows."),
    ("J", "the selection cost of a bank task for the current task window (Eq. 17): a weighted sum of the gap "
          "between the two critics' values, the Jensen-Shannon divergence of their weight distributions and "
          "the fairness term; the tasks of least J are selected and consolidated toward."),
    ("recalled same", "whether a task window that repeats an earlier encounter (the same family) selected the "
                      "bank task learned on that earlier occurrence (— when there was none)."),
    ("selection outcome", "whether the recalled bank tasks' weights fit the encounter better than the "
                          "candidates left out: each candidate's residual ½ mean e_HJB² on the states of the "
                          "window it was selected for, and the selected ones' normalised rank among the others "
                          "(1: best, ½: chance, 0: worst), averaged over the windows."),
    ("selection kind match", "the share of the selected bank tasks whose obstacle kind (dynamic or static) is "
                             "that of the window they were selected for (it reads the kinds, not the weights)."),
    ("filter infeasible steps", "steps where the CBF-QP safety filter had no feasible point and the unfiltered "
                                "control was applied."),
    ("lateral, side", "at the closest approach to an obstacle, the agent's offset from the reference across "
                      "the reference's direction (> 0: to its left), and the side it passed the obstacle on."),
    ("forgetting: own, best, final, ratio", "for each bank task, the residual ½ mean e_HJB² over the task's "
                                            "probe states of its stored critic weights (own), of its residual "
                                            "minimiser (best: a bounded least-squares fit from the stored and the "
                                            "final weights) and of the run's final weights (final); ratio = final "
                                            "/ best (1: nothing forgotten, never below 1). The medians leave out "
                                            "the run's last task (its stored weights are the final ones)."),
    ("real-time factor", "simulated time over the wall time of the time loop."),
)


def _yes_no(value: Any) -> str:
    return ("yes" if value else "no") if isinstance(value, bool) else MISSING


def _stop_text(run: RunData, status: str) -> str:
    """How an unfinished run ended: when, out of which horizon, and why when the summary says."""
    end = time_label(float(run.t[-1]))
    horizon = run.horizon
    of = f" of {time_label(horizon)} s" if horizon is not None else ""
    if status == "diverged":
        cause = run.summary.diverged.cause if run.summary.diverged else None
        return f"diverged at t = {end} s{of}" + (f": {short(cause, 200)}" if cause is not None else "")
    if status == "interrupted":
        return f"interrupted at t = {end} s{of}"
    return f"{short(status)} (unexpected status); the last sample is at t = {end} s{of}"


def _status_banner(run: RunData, status: str) -> list[Block]:
    if status == "complete":
        return []
    recorded = f"{time_label(float(run.t[0]))}–{time_label(float(run.t[-1]))} s"
    return [Note(f"**status: {short(status)}** — the run did not complete: every metric and figure covers only "
                 f"its recorded part, {recorded}.")]


def _hjb_median(run: RunData) -> float | None:
    magnitude = np.abs(run.e_hjb[np.isfinite(run.e_hjb)])
    return float(np.median(magnitude)) if magnitude.size else None


def _code(text: Any) -> str:
    """A name from the data as an inline code span (cut to NAME_LIMIT; a backtick would end the span)."""
    return f"`{short(text).replace('`', chr(39))}`"


def _finite(value: float | None) -> float | None:
    return value if value is not None and math.isfinite(value) else None


def _collision_fact(run: RunData) -> Fact:
    count = run.summary.collisions
    if count is None or count <= 0:
        return Fact("collisions", "0 steps in contact" if count == 0 else fmt(count))
    per = run.summary.collisions_per_obstacle
    which = [f"{short(ob.name)} {fmt(per.get(ob.name))}" for ob in run.obstacles if per.get(ob.name)]
    contact = np.flatnonzero(np.any(run.clearance < 0, axis=1))
    first = f", first at t = {time_label(float(run.t[contact[0]]))} s" if contact.size else ""
    return Fact("collisions", f"{fmt(count)} steps in contact" + (f" ({', '.join(which)})" if which else "")
                + first, alert=True)


def _clearance_fact(run: RunData) -> Fact:
    if not run.obstacles:
        return Fact("min clearance", "no obstacles")
    mins = run.summary.min_clearance
    known = [(value, ob.name) for ob in run.obstacles if (value := _finite(mins.get(ob.name))) is not None]
    if not known:
        return Fact("min clearance", MISSING)
    low, name = min(known)
    others = [f"{short(n)} {fmt(v)} m" for v, n in known if n != name]
    text = f"{fmt(low)} m to {short(name)}" + (f" (others: {', '.join(others)})" if others else "")
    return Fact("min clearance", text, alert=low < 0)


def _hjb_fact(run: RunData) -> str:
    tasks = run.summary.tasks
    text = f"median |e_HJB| {fmt(_hjb_median(run))} over the recorded run"
    if tasks:
        reached = sum(_finite(task.hjb_converge_time) is not None for task in tasks)
        text += f"; HJB converge time reached in {reached} of {len(tasks)} task windows"
    if run.summary.hjb_improvement is not None:   # summaries before issue 15 do not hold it
        text += (f"; δ_HJB {fmt(run.summary.hjb_improvement)}× the initial critic's at the same states "
                 "(median over windows; below 1: learning lowered it)")
    return text


def _provenance_facts(run: RunData) -> list[Fact]:
    p = run.provenance
    overrides = [o for o in p.overrides if isinstance(o, str)]
    shown = " ".join(_code(o) for o in overrides) if overrides else "none (the stage's defaults)"
    code = f"git {_code(p.git_sha)}"
    if p.git_dirty:
        code += " (dirty: uncommitted changes)"
    code += f" · alsl {_code(p.alsl_version)}"
    return [Fact("overrides", shown), Fact("code", code), Fact("written", short(p.created_utc))]


def _rmse_text(run: RunData) -> str:
    """The position RMSE and max error, and the full-state RMSE when the summary holds it (newer runs)."""
    s = run.summary
    text = f"{fmt(s.rmse)} m (max error {fmt(s.max_error)} m)"
    if s.rmse_state is not None:
        text += f"; {full_state_label(run.x.shape[1])} {fmt(s.rmse_state)}"
    return text


def _headline(run: RunData, status: str) -> Facts:
    """What a reader looks for first: how the run ended, whether it was safe, how well it tracked and learned,
    and exactly what was run (the overrides, the commit, the version)."""
    s = run.summary
    a = run.attrs
    what = (f"scenario {_code(a[Run.SCENARIO])} · method {_code(a[Run.METHOD])} · seed "
            f"{short(fmt(a[Run.SEED]))}" + (f" · bank {_code(s.bank)}" if s.bank is not None else ""))
    recorded = (f"{time_label(float(run.t[-1] - run.t[0]))} s recorded ({run.t.shape[0]} samples, dt = "
                f"{fmt(a[Run.DT])} s)")
    return Facts(
        (
            Fact("status", "complete" if status == "complete" else _stop_text(run, status),
                 alert=status != "complete"),
            Fact("run", what),
            Fact("duration", recorded),
            _collision_fact(run),
            _clearance_fact(run),
            Fact("RMSE", _rmse_text(run)),
            Fact("HJB", _hjb_fact(run)),
            *_provenance_facts(run),
        )
    )


def _metrics_table(run: RunData) -> Table:
    s = run.summary
    timing = s.timing
    rows = [
        ("collisions [steps]", fmt(s.collisions)),
        ("RMSE [m]", fmt(s.rmse)),
        ("max error [m]", fmt(s.max_error)),
        (full_state_label(run.x.shape[1]), fmt(s.rmse_state)),
        ("control effort", fmt(s.control_effort)),
        ("feedback effort", fmt(s.feedback_effort)),
        ("median |e_HJB|", fmt(_hjb_median(run))),
        ("HJB improvement over the start", fmt(s.hjb_improvement)),
        ("selection outcome", fmt(s.selection_outcome)),
        ("selection kind match", fmt(s.selection_relevance)),
        ("filter infeasible steps", fmt(s.filter_infeasible_steps)),
        ("wall time [s]", fmt(timing.wall_s)),
        ("step time median / p99 [µs]", f"{fmt(timing.step_us_median, 2)} / {fmt(timing.step_us_p99, 2)}"),
        ("real-time factor", fmt(timing.realtime_factor)),
    ]
    return Table(("metric", "value"), tuple(rows))


def _obstacle_table(run: RunData) -> Table | Paragraph:
    """Per obstacle of run.h5: its minimum clearance and steps in contact, and its closest approach from
    summary.json's ``avoidance`` (older summaries: —)."""
    if not run.obstacles:
        return Paragraph("The run has no obstacles.")
    s = run.summary
    rows = []
    for ob in run.obstacles:
        approach = s.avoidance.get(ob.name)
        passed = (approach.t, approach.lateral, approach.side) if approach else (None, None, None)
        rows.append((short(ob.name), short(ob.kind), fmt(s.min_clearance.get(ob.name)),
                     fmt(s.collisions_per_obstacle.get(ob.name)), *(short(fmt(v)) for v in passed)))
    header = ("obstacle", "kind", "min clearance [m]", "collisions [steps]", "closest approach at [s]",
              "lateral [m]", "side")
    return Table(header, tuple(rows))


def _task_table(run: RunData) -> Table | Paragraph:
    tasks = run.summary.tasks
    if not tasks:
        return Paragraph("No task windows were recorded.")
    header = (
        "#",
        "obstacle",
        "kind",
        "window [s]",
        "RMSE [m]",
        "HJB median",
        HJB_LAST_SECOND_LABEL,
        "start's δ_HJB",
        "improvement",
        "HJB converge time [s]",
        "recalled same",
        "selected (J)",
        "outcome",
    )
    rows = []
    for i, task in enumerate(tasks, start=1):
        selected, costs = task.selected, task.selection_cost
        rows.append(
            (
                f"{i:02d}",
                short(fmt(task.obstacle)),
                short(fmt(task.kind)),
                f"{fmt(task.start)} – {fmt(task.end)}",
                fmt(task.rmse),
                fmt(task.hjb_median),
                fmt(task.hjb_last_second_median),
                fmt(task.hjb_start_last_second_median),
                fmt(task.hjb_improvement),
                "not reached" if task.hjb_converge_time is None else fmt(task.hjb_converge_time),
                _yes_no(task.recalled_same),
                selection_text(selected, costs) if len(selected) == len(costs) else ", ".join(map(short, selected)),
                fmt(task.selection_outcome),
            )
        )
    return Table(header, tuple(rows))


# the tasks a median ratio of forgetting is over (Forgetting.medians)
_LEARNED_IN = {"offline": "offline bank tasks", "online": "this run's tasks"}


def _forgetting_blocks(run: RunData) -> list[Block]:
    """summary.json's ``forgetting`` as one table, a row per bank task (own, best, final, ratio), and its medians."""
    forgetting = run.summary.forgetting
    if forgetting is None:
        return [Paragraph("Not measured: there was no task bank to measure it on, or the run's final critic "
                          "weights are not finite.")]
    # summaries written before the residual minimiser hold final / own as the ratio, and no best
    best = any(task.recorded(FORGETTING_TASK_KEYS.best) for task in forgetting.tasks.values())
    rows = []
    for name, task in forgetting.tasks.items():
        learned = MISSING if task.online is None else "this run" if task.online else "offline bank"
        if task.last:
            learned += " (last: not in the median)"
        rows.append((short(name), learned, fmt(task.own), *((fmt(task.best),) if best else ()), fmt(task.final),
                     fmt(task.ratio)))
    header = ("task", "learned in", "own", *(("best",) if best else ()), "final",
              "ratio (final / best)" if best else "ratio (final / own)")
    blocks: list[Block] = [
        Table(header, tuple(rows)) if rows
        else Paragraph("No bank task to measure forgetting on.")
    ]
    medians = [f"{_LEARNED_IN[learned]} {fmt(value)}" for _, learned, value in forgetting.medians()]
    if medians:
        blocks.append(Paragraph(f"Median ratio: {'; '.join(medians)}."))
    return blocks


def _terms_blocks() -> list[Block]:
    return [Heading("Terms"), Bullets(tuple(f"**{term}**: {definition}" for term, definition in TERMS))]


def _run_blocks(run: RunData) -> list[Block]:
    """The run report as document blocks (rendered to report.md and report.html): the headline, the figures,
    the tables, the terms."""
    status = str(run.attrs[STATUS])
    # the summary's status is run.h5's (read_run_summary refuses a summary that says otherwise)
    blocks: list[Block] = [Heading(f"Run report: {short(run.name)}", 1), *_status_banner(run, status)]
    blocks += [
        _headline(run, status),
        Heading("Figures"),
        Image(FIGURES["snapshots"], "Fig. 1: snapshots of the agent, reference and obstacles"),
        Image(FIGURES["tracking_error"], "Fig. 2: tracking error"),
        Image(FIGURES["hjb_error"], "Fig. 3: HJB residual |e_HJB|"),
        Image(FIGURES["timeline"], "Task windows and the bank tasks selected for each"),
        Image(FIGURES["clearance"], "Clearance to obstacles"),
        Image(FIGURES["states"], f"States and inputs over time: each of the {run.x.shape[1]} state components "
                                 f"(agent x, reference x_d) and each of the {run.u.shape[1]} inputs u"),
        Heading("Metrics"),
        _metrics_table(run),
        Heading("Obstacles"),
        _obstacle_table(run),
        Heading("Tasks and selections"),
        _task_table(run),
        Heading("Forgetting"),
        *_forgetting_blocks(run),
        Heading(MEMORY_HEADING),
        *frozen_test_blocks(locate_bank_summary(run.path, run.summary, run.provenance.inputs)),
        *_terms_blocks(),
    ]
    return blocks


def write_report(run_dir: Path, out_dir: Path, status: str | None = None) -> Path:
    """Render every figure of one run and a report linking (markdown) or embedding (html) them.

    Writes ``fig1_snapshots.png``, ``fig2_tracking_error.png``,
    ``fig3_hjb_error.png``, ``timeline.png``, ``clearance.png``, ``states_inputs.png``,
    ``report.md`` and the self-contained ``report.html`` into ``out_dir``,
    which is replaced as a whole (see :func:`alsl_cli.reports.document.report_folder`).

    Parameters
    ----------
    run_dir : Path
        Run directory holding ``run.h5`` and ``summary.json``.
    out_dir : Path
        Output directory.
    status : str, optional
        Report the unfinished run of this status saved beside the complete one (see :func:`load_run`).

    Returns
    -------
    Path
        Path of ``report.md``.

    Raises
    ------
    alsl_cli.pipeline.errors.ArtifactError
        If the run cannot be loaded (see :func:`load_run`), or ``out_dir`` cannot be written.
    """
    run = load_run(run_dir, status)
    blocks = _run_blocks(run)
    headless()
    with report_folder(out_dir) as build:
        write_figures(run, build)
        md = write_documents(blocks, f"Run report: {short(run.name)}", build, REPORT_STEM)
    return Path(out_dir) / md.name
