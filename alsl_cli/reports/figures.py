"""The figures of one run's report: the paper's Fig. 1-3, the task/selection timeline, the clearance and the states.

* Fig. 1 -- snapshots of the agent, the reference and the obstacles,
* Fig. 2 -- tracking error over time,
* Fig. 3 -- HJB residual over time,
* the task windows and the bank tasks selected for each,
* the clearance to every obstacle,
* every state component against its reference and every input over time, for any n and m.

Each ``_*_figure`` builds one of them; :func:`write_figures` saves them all as the PNGs named in :data:`FIGURES`.
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Sequence
from pathlib import Path

import matplotlib.pyplot as plt
import numpy as np
from matplotlib import patches
from matplotlib.axes import Axes
from matplotlib.figure import Figure
from matplotlib.transforms import blended_transform_factory

from alsl_cli.pipeline.names import Run
from alsl_cli.reports.blocks import selection_text
from alsl_cli.reports.rundata import RunData, TaskSegment
from alsl_cli.reports.style import (
    AGENT_COLOUR,
    KIND_COLOURS,
    REFERENCE_COLOUR,
    literal,
    obstacle_colours,
    obstacle_patch,
    save_figure,
    scene_limits,
    time_label,
)

__all__ = ["FIGURES", "SNAPSHOT_PANELS", "HJB_FLOOR", "snapshot_times", "write_figures"]

SNAPSHOT_PANELS = 4
HJB_FLOOR = 1e-12

FIGURES = {
    "snapshots": "fig1_snapshots.png",
    "tracking_error": "fig2_tracking_error.png",
    "hjb_error": "fig3_hjb_error.png",
    "timeline": "timeline.png",
    "clearance": "clearance.png",
    "states": "states_inputs.png",
}


def _sample_index(t: np.ndarray, time: float) -> int:
    """Index of the last sample at or before ``time``, clipped to the run."""
    return int(np.clip(np.searchsorted(t, time, side="right") - 1, 0, t.shape[0] - 1))


def _round_step(step: float) -> float:
    """``step`` to one significant digit (6.67 -> 7), or two when one would move it by more than 10 % (1.49 -> 1.5)."""
    exponent = math.floor(math.log10(step))
    rounded = round(step, -exponent)
    return rounded if abs(rounded - step) <= 0.1 * step else round(step, 1 - exponent)


def snapshot_times(run: RunData, panels: int = SNAPSHOT_PANELS) -> tuple[float, ...]:
    """The instants of Fig. 1, chosen from the run's own recorded time [t_0, t_end].

    The first and the last sample, and between them ``panels - 2`` instants a round step apart: the step is
    (t_end - t_0) / (panels - 1) rounded to one significant digit (two when one would move it by more than
    10 %), so the panels are nearly evenly spaced on round times. On the paper's 20 s scenario this gives its
    0, 7, 14 and 20 s; a 3 s run gives 0, 1, 2, 3 s and a run that diverged at 1.2 s 0, 0.4, 0.8, 1.2 s. Each
    instant is snapped to the nearest sample, so every panel shows a recorded state, and a run of fewer
    distinct samples than ``panels`` gets fewer panels.

    Parameters
    ----------
    run : RunData
        Loaded run (its ``t`` is what was recorded: an unfinished run's ends where it stopped).
    panels : int
        Number of instants wanted (at least 1).

    Returns
    -------
    tuple of float
        Sample times, increasing, all within ``[t[0], t[-1]]``.
    """
    t0, t1 = float(run.t[0]), float(run.t[-1])
    span = t1 - t0
    if panels <= 1 or not span > 0:
        return (t0,)
    step = _round_step(span / (panels - 1))
    wanted = [t0 + k * step for k in range(panels - 1)] + [t1]
    picked = sorted({int(np.argmin(np.abs(run.t - w))) for w in wanted})
    return tuple(float(run.t[k]) for k in picked)


def _snapshot_figure(run: RunData, times: Sequence[float] | None = None) -> Figure:
    """Fig. 1: the scene at a few instants.

    Each panel shows the full reference (red dashed), the agent's path up to
    the instant and its body to scale, the moving obstacles' paths and bodies
    and the static boxes, with equal aspect and the same limits everywhere.
    """
    times = snapshot_times(run) if times is None else times
    n = len(times)
    ncols = 2 if n > 1 else 1
    nrows = math.ceil(n / ncols)
    xlim, ylim = scene_limits(run)
    # Size panels to the scene's aspect so equal-aspect axes do not float in white space.
    aspect = float(np.clip((ylim[1] - ylim[0]) / (xlim[1] - xlim[0]), 0.4, 2.5))
    fig, axes = plt.subplots(
        nrows,
        ncols,
        figsize=(5.2 * ncols, (4.6 * aspect + 0.9) * nrows),
        sharex=True,
        sharey=True,
        squeeze=False,
    )
    colours = obstacle_colours(run)
    radius = float(run.attrs[Run.AGENT_RADIUS])
    for ax, time in zip(axes.flat, times, strict=False):
        k = _sample_index(run.t, time)
        ax.plot(run.p_d[:, 0], run.p_d[:, 1], "--", color=REFERENCE_COLOUR, lw=1.2, label="reference")
        ax.plot(run.p[: k + 1, 0], run.p[: k + 1, 1], color=AGENT_COLOUR, lw=1.8, label="agent")
        if np.all(np.isfinite(run.p[k])):
            ax.add_patch(
                patches.Circle(tuple(run.p[k]), radius, facecolor=AGENT_COLOUR, edgecolor="k", lw=0.6)
            )
        for ob in run.obstacles:
            colour = colours[ob.name]
            if ob.kind == "dynamic":
                path = ob.position[: k + 1]
                ax.plot(path[:, 0], path[:, 1], color=colour, lw=1.0, alpha=0.7, label=literal(ob.name))
                ax.add_patch(obstacle_patch(ob, ob.position[k], colour, edgecolor="k", lw=0.6, alpha=0.85))
            else:
                ax.add_patch(
                    obstacle_patch(
                        ob, ob.position[k], colour, edgecolor="k", lw=0.6, alpha=0.8, label=literal(ob.name)
                    )
                )
        clipped = f" (end of run; {time_label(time)} s asked)" if time > run.t[-1] else ""
        ax.set_title(f"t = {time_label(float(run.t[k]))} s{clipped}")
        ax.set_xlim(xlim)
        ax.set_ylim(ylim)
        ax.set_aspect("equal", adjustable="box")
        ax.grid(True, lw=0.4, alpha=0.5)
    for ax in axes[-1]:
        ax.set_xlabel("x [m]")
    for ax in axes[:, 0]:
        ax.set_ylabel("y [m]")
    for ax in list(axes.flat)[n:]:
        ax.set_visible(False)
    axes[0, 0].legend(loc="best", fontsize=8, framealpha=0.85)
    fig.suptitle(f"{literal(run.name)}: snapshots")
    fig.tight_layout()
    return fig


def _shade_tasks(ax: Axes, tasks: Iterable[TaskSegment], labels: bool) -> None:
    """Shade each task window inside the current x limits; with ``labels`` name its obstacle above the axes."""
    trans = blended_transform_factory(ax.transData, ax.transAxes)
    lo, hi = ax.get_xlim()
    last_mid, level = -math.inf, 0
    for task in tasks:
        # Only the recorded part of a window is drawn (a diverged run ends before its last windows).
        start, end = max(task.start, lo), min(task.end, hi)
        if end <= start:
            continue
        ax.axvspan(start, end, color=KIND_COLOURS.get(task.kind, "tab:grey"), alpha=0.15, lw=0)
        if not labels:
            continue
        mid = 0.5 * (start + end)
        # Stagger labels of neighbouring windows so they do not print over each other.
        level = 1 - level if mid - last_mid < 0.08 * (hi - lo) else 0
        last_mid = mid
        ax.text(
            mid, 1.01 + 0.06 * level, literal(task.obstacle), transform=trans, ha="center", va="bottom", fontsize=8
        )


def _time_axis(ax: Axes, run: RunData) -> None:
    ax.set_xlim(float(run.t[0]), float(run.t[-1]))
    ax.grid(True, lw=0.4, alpha=0.5)



def _tracking_error_figure(run: RunData) -> Figure:
    """Fig. 2: tracking error components and norm over time, task windows shaded."""
    fig, (ax_c, ax_n) = plt.subplots(2, 1, figsize=(9, 5.5), sharex=True)
    ax_c.plot(run.t, run.e_p[:, 0], lw=1.2, label="$e_x$")
    ax_c.plot(run.t, run.e_p[:, 1], lw=1.2, label="$e_y$")
    ax_c.axhline(0.0, color="k", lw=0.6)
    ax_c.set_ylabel("error [m]")
    ax_c.legend(loc="upper right", fontsize=8, ncols=2)
    ax_n.plot(run.t, np.linalg.norm(run.e_p, axis=1), color="k", lw=1.2, label=r"$\|e\|$")
    ax_n.set_ylabel(r"$\|e\|$ [m]")
    ax_n.set_xlabel("time [s]")
    ax_n.legend(loc="upper right", fontsize=8)
    for ax in (ax_c, ax_n):
        _time_axis(ax, run)
    _shade_tasks(ax_c, run.tasks, labels=True)
    _shade_tasks(ax_n, run.tasks, labels=False)
    fig.suptitle(f"{literal(run.name)}: tracking error")
    fig.tight_layout()
    return fig



def _hjb_error_figure(run: RunData) -> Figure:
    """Fig. 3: magnitude of the HJB residual on a log axis, task windows shaded.

    Values are floored at ``1e-12`` so exact zeros stay on the log axis;
    non-finite values are left as gaps.
    """
    fig, ax = plt.subplots(figsize=(9, 4))
    magnitude = np.abs(run.e_hjb)
    magnitude = np.where(np.isfinite(magnitude), np.maximum(magnitude, HJB_FLOOR), np.nan)
    ax.semilogy(
        run.t,
        magnitude,
        color="tab:purple",
        lw=1.0,
        label=rf"$|e_\mathrm{{HJB}}|$ (floored at {HJB_FLOOR:g})",
    )
    ax.set_xlabel("time [s]")
    ax.set_ylabel(r"$|e_\mathrm{HJB}|$")
    ax.legend(loc="upper right", fontsize=8)
    _time_axis(ax, run)
    _shade_tasks(ax, run.tasks, labels=True)
    fig.suptitle(f"{literal(run.name)}: HJB residual")
    fig.tight_layout()
    return fig



def _timeline_figure(run: RunData) -> Figure:
    """Task/selection timeline: one bar per task window, coloured by obstacle kind.

    Each bar is annotated with the bank tasks selected for it and their
    selection cost J.
    """
    n = max(len(run.tasks), 1)
    fig, ax = plt.subplots(figsize=(9, 1.2 + 0.7 * n))
    t_end = float(run.t[-1])
    # Windows planned past the last sample (an early stop) stay visible on a hatched strip.
    t0 = min([float(run.t[0]), *(t.start for t in run.tasks)])
    t1 = max([t_end, *(t.end for t in run.tasks)])
    if t1 > t_end:
        ax.axvspan(
            t_end,
            t1,
            facecolor="none",
            edgecolor="tab:red",
            hatch="//",
            lw=0,
            alpha=0.4,
            label="after the run stopped",
        )
    for row, task in enumerate(run.tasks):
        ax.barh(
            row,
            task.end - task.start,
            left=task.start,
            height=0.45,
            color=KIND_COLOURS.get(task.kind, "tab:grey"),
            edgecolor="k",
            lw=0.6,
        )
        text = literal(selection_text(task.selected, task.selection_cost), None)
        # Anchor the note at the bar end facing the longer free side so it stays inside the axes.
        if 0.5 * (task.start + task.end) <= 0.5 * (t0 + t1):
            ax.text(max(task.start, t0), row - 0.3, text, ha="left", va="bottom", fontsize=8)
        else:
            ax.text(min(task.end, t1), row - 0.3, text, ha="right", va="bottom", fontsize=8)
    ax.set_yticks(range(len(run.tasks)), [f"{literal(t.index)} {literal(t.obstacle)}" for t in run.tasks])
    ax.set_ylim(n - 0.4, -0.7)  # first task on top, room for the note above each bar
    ax.set_xlim(t0, t1)
    ax.set_xlabel("time [s]")
    ax.grid(True, axis="x", lw=0.4, alpha=0.5)
    kinds = sorted({t.kind for t in run.tasks})
    if kinds:
        handles = [patches.Patch(color=KIND_COLOURS.get(k, "tab:grey"), label=literal(k)) for k in kinds]
        handles += ax.get_legend_handles_labels()[0]
        ax.legend(
            handles=handles, loc="lower right", fontsize=8, bbox_to_anchor=(1.0, 1.0), ncols=len(handles)
        )
    else:
        ax.text(0.5, 0.5, "no task windows", transform=ax.transAxes, ha="center", va="center")
    ax.set_title(f"{literal(run.name)}: tasks and bank selections", loc="left")
    fig.tight_layout()
    return fig



def _clearance_figure(run: RunData) -> Figure:
    """Edge-to-edge clearance to every obstacle over time, with the contact line at 0 m.

    The minimum of each curve is marked and labelled.
    """
    fig, ax = plt.subplots(figsize=(9, 4))
    colours = obstacle_colours(run)
    for q, ob in enumerate(run.obstacles):
        c = run.clearance[:, q]
        colour = colours[ob.name]
        ax.plot(run.t, c, color=colour, lw=1.2, label=literal(ob.name))
        if np.any(np.isfinite(c)):
            k = int(np.nanargmin(c))
            ax.plot(run.t[k], c[k], "o", color=colour, ms=4)
            # Above the minimum, so the label stays clear of the contact line it is close to.
            ax.annotate(
                f"min {c[k]:.2f} m",
                (run.t[k], c[k]),
                xytext=(5, 6),
                textcoords="offset points",
                fontsize=8,
                color=colour,
            )
    ax.axhline(0.0, color="k", lw=1.0, ls=":", label="contact (0 m)")
    ax.set_xlabel("time [s]")
    ax.set_ylabel("clearance [m]")
    _time_axis(ax, run)
    ax.legend(loc="upper left", bbox_to_anchor=(1.01, 1.0), fontsize=8)
    ax.set_title(f"{literal(run.name)}: clearance to obstacles")
    fig.tight_layout()
    return fig


def _state_label(run: RunData, i: int) -> str:
    """The y label of state component `i`: its index, and the unit for a position component (others: none known)."""
    return f"$x_{{{i}}}$ [m]" if i in run.position else f"$x_{{{i}}}$"


def _state_figure(run: RunData) -> Figure:
    """Every state component against its reference and every input over time, one panel each, task windows shaded.

    The n state panels (x_i solid, x_d,i dashed over it; the position components in metres) come first, then
    the m input panels (u_j), all on one time axis: any plant's width.
    """
    n, m = run.x.shape[1], run.u.shape[1]
    fig, axes = plt.subplots(n + m, 1, figsize=(9, 1.2 + 1.45 * (n + m)), sharex=True, squeeze=False)
    axes = axes[:, 0]
    for i, ax in enumerate(axes[:n]):
        # the reference dashed over the agent, so both show where the agent tracks it closely
        ax.plot(run.t, run.x[:, i], color=AGENT_COLOUR, lw=1.8, label="agent $x$")
        ax.plot(run.t, run.x_d[:, i], "--", color=REFERENCE_COLOUR, lw=1.1, label="reference $x_d$")
        ax.set_ylabel(_state_label(run, i))
    for j, ax in enumerate(axes[n:]):
        ax.plot(run.t, run.u[:, j], color="tab:blue", lw=1.1)
        ax.set_ylabel(f"$u_{{{j}}}$")
    for ax in axes:
        _time_axis(ax, run)
        ax.yaxis.set_label_coords(-0.07, 0.5)   # the labels of all panels in one column
    _shade_tasks(axes[0], run.tasks, labels=True)
    for ax in axes[1:]:
        _shade_tasks(ax, run.tasks, labels=False)
    axes[0].legend(loc="upper right", fontsize=8, ncols=2, framealpha=0.85)
    axes[-1].set_xlabel("time [s]")
    fig.suptitle(f"{literal(run.name)}: states ({n}) and inputs ({m})")
    fig.tight_layout()
    return fig


def write_figures(run: RunData, folder: Path) -> list[Path]:
    """Write every figure of a run's report into `folder`, named as :data:`FIGURES` says; returns their paths."""
    builders = {"snapshots": _snapshot_figure, "tracking_error": _tracking_error_figure,
                "hjb_error": _hjb_error_figure, "timeline": _timeline_figure, "clearance": _clearance_figure,
                "states": _state_figure}
    return [save_figure(build(run), Path(folder) / FIGURES[name]) for name, build in builders.items()]
