"""Figures and reports of one online run, and comparisons of many.

One run. The run directory holds ``run.h5`` (schema ``alsl.run``, read
through :func:`alsl_cli.artifacts.read_artifact`) and ``summary.json``. This
module loads both into a :class:`RunData` and renders the paper's figures
from it:

* Fig. 1 -- snapshots of the agent, the reference and the obstacles,
* Fig. 2 -- tracking error over time,
* Fig. 3 -- HJB residual over time,
* a task/selection timeline and the clearance to every obstacle,

and :func:`write_report` writes all of them plus ``report.md`` and
``report.html``.

A comparison. :func:`write_comparison` compares every run under a folder.
A Hydra multirun folder (``<store.root>/multirun/online/<date>/``) does not
hold the runs: each job subfolder has only ``.hydra/`` and a log, because
``online-run`` always writes to ``<store.root>/online/<run.name>``. So runs
are found two ways (:func:`find_runs`): every ``summary.json`` under the
folder, and every online-run job's ``.hydra/config.yaml``, from which
``store.root`` (relative to the job's ``hydra.runtime.cwd``) and the resolved
``run.name`` locate the run. The second way also finds jobs that crashed
before writing a summary, so they are listed as not included instead of
vanishing, and the same folder works whether it is a multirun folder,
``<store.root>/online`` or the store root itself. Summaries become a
:class:`ComparisonTable` once (means and bootstrap intervals over seeds, see
:mod:`alsl_cli.stats`), rendered to ``comparison.csv``, ``comparison.md``
and ``report.html``.

Reports are built as a list of document blocks (:class:`Heading`,
:class:`Paragraph`, :class:`Bullets`, :class:`Note`, :class:`Image`,
:class:`Table`) rendered by :func:`render_markdown` and :func:`render_html`;
the html page embeds its figures as base64 PNG and references no other file.
"""

from __future__ import annotations

import base64
import csv
import html
import io
import json
import math
import re
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import matplotlib

matplotlib.use("Agg")  # headless: reports are written on servers and in CI

import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
import yaml  # noqa: E402
from matplotlib import patches  # noqa: E402
from matplotlib.axes import Axes  # noqa: E402
from matplotlib.figure import Figure  # noqa: E402
from matplotlib.transforms import blended_transform_factory  # noqa: E402
from omegaconf import DictConfig, OmegaConf  # noqa: E402
from omegaconf.errors import OmegaConfBaseException  # noqa: E402

from alsl_cli.artifacts import Artifact, read_artifact, write_text_atomic  # noqa: E402
from alsl_cli.errors import ArtifactError  # noqa: E402
from alsl_cli.stats import bootstrap_ci, paired_bootstrap_ci  # noqa: E402

__all__ = [
    "ObstacleTrack",
    "TaskSegment",
    "RunData",
    "load_run",
    "plot_snapshots",
    "plot_tracking_error",
    "plot_hjb_error",
    "plot_timeline",
    "plot_clearance",
    "Heading",
    "Paragraph",
    "Bullets",
    "Note",
    "Image",
    "Table",
    "render_markdown",
    "render_html",
    "write_report",
    "Issue",
    "RunEntry",
    "find_runs",
    "load_entries",
    "Column",
    "Stat",
    "Row",
    "PairedRow",
    "ComparisonTable",
    "comparison_table",
    "comparison_csv",
    "Curve",
    "plot_trajectories",
    "plot_error_norms",
    "plot_nearest_clearance",
    "write_comparison",
]

RUN_FILE = "run.h5"
SUMMARY_FILE = "summary.json"
DPI = 120
SNAPSHOT_TIMES = (0.0, 7.0, 14.0, 20.0)
HJB_FLOOR = 1e-12

FIGURES = {
    "snapshots": "fig1_snapshots.png",
    "tracking_error": "fig2_tracking_error.png",
    "hjb_error": "fig3_hjb_error.png",
    "timeline": "timeline.png",
    "clearance": "clearance.png",
}

AGENT_COLOUR = "tab:orange"
REFERENCE_COLOUR = "red"
STATIC_COLOUR = "grey"
# The paper draws UAV-1 magenta and UAV-2 green; further movers cycle through the rest.
DYNAMIC_COLOURS = ("magenta", "green", "tab:blue", "tab:purple", "tab:brown", "tab:cyan", "tab:olive")
KIND_COLOURS = {"dynamic": "tab:blue", "static": "tab:grey"}

# Root datasets of alsl.run and their shapes; None is "any length".
_RUN_SHAPES: dict[str, tuple[int | None, ...]] = {
    "t": (None,),
    "x": (None, 2),
    "x_d": (None, 2),
    "e": (None, 2),
    "u": (None, 2),
    "e_hjb": (None,),
    "barrier": (None, None),
    "clearance": (None, None),
    "critic_t": (None,),
    "critic_weights": (None, None),
}


@dataclass(frozen=True, eq=False)
class ObstacleTrack:
    """One obstacle's geometry and trajectory.

    Attributes
    ----------
    name : str
        Obstacle name, as in the run's ``obstacle_names``.
    kind : str
        ``"dynamic"`` or ``"static"``.
    shape : str
        ``"disk"`` or ``"box"``.
    radius : float
        Disk radius in metres (``nan`` for a box).
    width, height : float
        Box extent along x and y in metres (``nan`` for a disk); the box is
        axis-aligned and centred on ``position``.
    position : numpy.ndarray
        Centre over time, shape ``(T, 2)``.
    """

    name: str
    kind: str
    shape: str
    radius: float
    width: float
    height: float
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
    t : numpy.ndarray
        Time in seconds, ``(T,)``.
    x, x_d, e, u : numpy.ndarray
        Agent position, reference, error ``x - x_d`` and control, each ``(T, 2)``.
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
    summary : dict
        Parsed ``summary.json``.
    """

    name: str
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
    summary: dict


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


def _read_summary(run_dir: Path) -> dict:
    path = run_dir / SUMMARY_FILE
    try:
        summary = json.loads(path.read_text(encoding="utf-8"))
    except FileNotFoundError:
        raise ArtifactError(f"{path}: {SUMMARY_FILE} not found in run directory {run_dir}") from None
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise ArtifactError(f"{path}: cannot read {SUMMARY_FILE}: {exc}") from exc
    if not isinstance(summary, dict):
        raise ArtifactError(f"{path}: {SUMMARY_FILE} must hold a JSON object, got {type(summary).__name__}")
    return summary


def _read_obstacles(
    art: Artifact, names: tuple[str, ...], n_steps: int, path: Path
) -> tuple[ObstacleTrack, ...]:
    tracks = []
    for name in names:
        group = f"obstacles/{name}"
        ga = art.group_attrs.get(group)
        if ga is None:
            raise ArtifactError(f"{path}: group {group!r} missing (listed in obstacle_names)")
        position = np.asarray(art[f"{group}/position"], dtype=float)
        if position.shape != (n_steps, 2):
            raise ArtifactError(
                f"{path}: {group}/position has shape {position.shape}, expected ({n_steps}, 2)"
            )
        shape = str(_need(ga, "shape", group, path))
        if shape == "disk":
            radius, width, height = float(_need(ga, "radius", group, path)), math.nan, math.nan
        elif shape == "box":
            radius = math.nan
            width, height = float(_need(ga, "width", group, path)), float(_need(ga, "height", group, path))
        else:
            raise ArtifactError(f"{path}: {group} has shape {shape!r}, expected 'disk' or 'box'")
        tracks.append(
            ObstacleTrack(name, str(_need(ga, "kind", group, path)), shape, radius, width, height, position)
        )
    return tuple(tracks)


def _read_tasks(art: Artifact, path: Path) -> tuple[TaskSegment, ...]:
    tasks = []
    # A run without any task window has no tasks/ group at all.
    for index in art.group("tasks") if "tasks" in art.group_attrs else ():
        group = f"tasks/{index}"
        ga = art.group_attrs.get(group, {})
        selected = _str_tuple(ga.get("selected", ()))
        cost = _float_tuple(ga.get("selection_cost", ()))
        if len(selected) != len(cost):
            raise ArtifactError(
                f"{path}: {group} has {len(selected)} selected tasks but {len(cost)} selection costs"
            )
        tasks.append(
            TaskSegment(
                index=index,
                obstacle=str(_need(ga, "obstacle", group, path)),
                kind=str(_need(ga, "kind", group, path)),
                start=float(_need(ga, "start", group, path)),
                end=float(_need(ga, "end", group, path)),
                selected=selected,
                selection_cost=cost,
            )
        )
    return tuple(tasks)


def load_run(run_dir: Path) -> RunData:
    """Load ``run.h5`` and ``summary.json`` of one run directory.

    Parameters
    ----------
    run_dir : Path
        Directory holding ``run.h5`` and ``summary.json``.

    Returns
    -------
    RunData
        The run's time series, obstacles, task windows, root attributes and summary.

    Raises
    ------
    alsl_cli.errors.ArtifactError
        If either file is missing or unreadable, ``run.h5`` is not an
        ``alsl.run`` artifact, or its arrays disagree in shape.
    """
    run_dir = Path(run_dir)
    path = run_dir / RUN_FILE
    art = read_artifact(path, "alsl.run", required=_RUN_SHAPES)
    summary = _read_summary(run_dir)
    data = {key: np.asarray(art[key], dtype=float) for key in _RUN_SHAPES}

    # read_artifact checks each shape alone; the shared axes are checked here.
    n_steps = data["t"].shape[0]
    for key in ("x", "x_d", "e", "u", "e_hjb", "barrier", "clearance"):
        if data[key].shape[0] != n_steps:
            raise ArtifactError(f"{path}: {key} has {data[key].shape[0]} samples, t has {n_steps}")
    if n_steps == 0:
        raise ArtifactError(f"{path}: the run holds no samples")
    if data["critic_weights"].shape[0] != data["critic_t"].shape[0]:
        raise ArtifactError(
            f"{path}: critic_weights has {data['critic_weights'].shape[0]} rows, "
            f"critic_t has {data['critic_t'].shape[0]}"
        )

    attrs = dict(art.attrs)
    for key in ("scenario", "method", "seed", "status", "dt", "agent_radius", "obstacle_names"):
        _need(attrs, key, "the root", path)
    names = _str_tuple(attrs["obstacle_names"])
    for key in ("barrier", "clearance"):
        if data[key].shape[1] != len(names):
            raise ArtifactError(f"{path}: {key} has {data[key].shape[1]} columns for {len(names)} obstacles")

    return RunData(
        name=run_dir.resolve().name,
        **data,
        obstacles=_read_obstacles(art, names, n_steps, path),
        tasks=_read_tasks(art, path),
        attrs=attrs,
        summary=summary,
    )


# --------------------------------------------------------------------------- plotting helpers


def _save(fig: Figure, path: Path) -> Path:
    """Write ``fig`` as PNG and close it, also on failure, so batch reports do not leak figures."""
    path = Path(path)
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        fig.savefig(path, dpi=DPI, bbox_inches="tight")
    finally:
        plt.close(fig)
    return path


def _obstacle_colours(run: RunData) -> dict[str, str]:
    """Colour per obstacle: movers in the paper's order (magenta, green, ...), static ones grey."""
    colours, n_dynamic = {}, 0
    for ob in run.obstacles:
        if ob.kind == "dynamic":
            colours[ob.name] = DYNAMIC_COLOURS[n_dynamic % len(DYNAMIC_COLOURS)]
            n_dynamic += 1
        else:
            colours[ob.name] = STATIC_COLOUR
    return colours


def _sample_index(t: np.ndarray, time: float) -> int:
    """Index of the last sample at or before ``time``, clipped to the run."""
    return int(np.clip(np.searchsorted(t, time, side="right") - 1, 0, t.shape[0] - 1))


def _body(ob: ObstacleTrack, centre: np.ndarray, colour: str, **kwargs: Any) -> patches.Patch:
    if ob.shape == "box":
        corner = (centre[0] - ob.width / 2, centre[1] - ob.height / 2)
        return patches.Rectangle(corner, ob.width, ob.height, facecolor=colour, **kwargs)
    return patches.Circle(tuple(centre), ob.radius, facecolor=colour, **kwargs)


def _scene_limits(run: RunData) -> tuple[tuple[float, float], tuple[float, float]]:
    """Square-ish limits holding the reference, the agent and every obstacle over the whole run."""
    lo, hi = [], []
    for pts, pad in [(run.x_d, 0.0), (run.x, float(run.attrs["agent_radius"]))]:
        lo.append(pts - pad)
        hi.append(pts + pad)
    for ob in run.obstacles:
        half = np.array([ob.width / 2, ob.height / 2]) if ob.shape == "box" else np.full(2, ob.radius)
        lo.append(ob.position - half)
        hi.append(ob.position + half)
    lo_all, hi_all = np.concatenate(lo), np.concatenate(hi)
    lo_xy = np.nanmin(np.where(np.isfinite(lo_all), lo_all, np.nan), axis=0)
    hi_xy = np.nanmax(np.where(np.isfinite(hi_all), hi_all, np.nan), axis=0)
    margin = 0.05 * float(np.max(hi_xy - lo_xy)) or 1.0
    return (lo_xy[0] - margin, hi_xy[0] + margin), (lo_xy[1] - margin, hi_xy[1] + margin)


def _time_label(seconds: float) -> str:
    return f"{round(seconds, 2):g}"


def _snapshot_figure(run: RunData, times: Sequence[float] = SNAPSHOT_TIMES) -> Figure:
    """Build Fig. 1 (one panel per time) without saving it; :func:`plot_snapshots` saves it."""
    n = len(times)
    ncols = 2 if n > 1 else 1
    nrows = math.ceil(n / ncols)
    xlim, ylim = _scene_limits(run)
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
    colours = _obstacle_colours(run)
    radius = float(run.attrs["agent_radius"])
    for ax, time in zip(axes.flat, times, strict=False):
        k = _sample_index(run.t, time)
        ax.plot(run.x_d[:, 0], run.x_d[:, 1], "--", color=REFERENCE_COLOUR, lw=1.2, label="reference")
        ax.plot(run.x[: k + 1, 0], run.x[: k + 1, 1], color=AGENT_COLOUR, lw=1.8, label="agent")
        if np.all(np.isfinite(run.x[k])):
            ax.add_patch(
                patches.Circle(tuple(run.x[k]), radius, facecolor=AGENT_COLOUR, edgecolor="k", lw=0.6)
            )
        for ob in run.obstacles:
            colour = colours[ob.name]
            if ob.kind == "dynamic":
                path = ob.position[: k + 1]
                ax.plot(path[:, 0], path[:, 1], color=colour, lw=1.0, alpha=0.7, label=ob.name)
                ax.add_patch(_body(ob, ob.position[k], colour, edgecolor="k", lw=0.6, alpha=0.85))
            else:
                ax.add_patch(
                    _body(ob, ob.position[k], colour, edgecolor="k", lw=0.6, alpha=0.8, label=ob.name)
                )
        clipped = f" (end of run; {_time_label(time)} s asked)" if time > run.t[-1] else ""
        ax.set_title(f"t = {_time_label(float(run.t[k]))} s{clipped}")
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
    fig.suptitle(f"{run.name}: snapshots")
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
            mid, 1.01 + 0.06 * level, task.obstacle, transform=trans, ha="center", va="bottom", fontsize=8
        )


def _time_axis(ax: Axes, run: RunData) -> None:
    ax.set_xlim(float(run.t[0]), float(run.t[-1]))
    ax.grid(True, lw=0.4, alpha=0.5)


# --------------------------------------------------------------------------- figures


def plot_snapshots(run: RunData, path: Path, times: Sequence[float] = SNAPSHOT_TIMES) -> Path:
    """Fig. 1: the scene at a few instants.

    Each panel shows the full reference (red dashed), the agent's path up to
    the instant and its body to scale, the moving obstacles' paths and bodies
    and the static boxes, with equal aspect and the same limits everywhere.

    Parameters
    ----------
    run : RunData
        Loaded run.
    path : Path
        PNG to write.
    times : sequence of float
        Instants in seconds, one panel each; times outside the run clip to
        its first or last sample.

    Returns
    -------
    Path
        ``path``.
    """
    return _save(_snapshot_figure(run, times), path)


def _tracking_error_figure(run: RunData) -> Figure:
    """Build the figure of :func:`plot_tracking_error` without saving it."""
    fig, (ax_c, ax_n) = plt.subplots(2, 1, figsize=(9, 5.5), sharex=True)
    ax_c.plot(run.t, run.e[:, 0], lw=1.2, label="$e_x$")
    ax_c.plot(run.t, run.e[:, 1], lw=1.2, label="$e_y$")
    ax_c.axhline(0.0, color="k", lw=0.6)
    ax_c.set_ylabel("error [m]")
    ax_c.legend(loc="upper right", fontsize=8, ncols=2)
    ax_n.plot(run.t, np.linalg.norm(run.e, axis=1), color="k", lw=1.2, label=r"$\|e\|$")
    ax_n.set_ylabel(r"$\|e\|$ [m]")
    ax_n.set_xlabel("time [s]")
    ax_n.legend(loc="upper right", fontsize=8)
    for ax in (ax_c, ax_n):
        _time_axis(ax, run)
    _shade_tasks(ax_c, run.tasks, labels=True)
    _shade_tasks(ax_n, run.tasks, labels=False)
    fig.suptitle(f"{run.name}: tracking error")
    fig.tight_layout()
    return fig


def plot_tracking_error(run: RunData, path: Path) -> Path:
    """Fig. 2: tracking error components and norm over time, task windows shaded.

    Parameters
    ----------
    run : RunData
        Loaded run.
    path : Path
        PNG to write.

    Returns
    -------
    Path
        ``path``.
    """
    return _save(_tracking_error_figure(run), path)


def _hjb_error_figure(run: RunData) -> Figure:
    """Build the figure of :func:`plot_hjb_error` without saving it."""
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
    fig.suptitle(f"{run.name}: HJB residual")
    fig.tight_layout()
    return fig


def plot_hjb_error(run: RunData, path: Path) -> Path:
    """Fig. 3: magnitude of the HJB residual on a log axis, task windows shaded.

    Values are floored at ``1e-12`` so exact zeros stay on the log axis;
    non-finite values are left as gaps.

    Parameters
    ----------
    run : RunData
        Loaded run.
    path : Path
        PNG to write.

    Returns
    -------
    Path
        ``path``.
    """
    return _save(_hjb_error_figure(run), path)


def _selection_text(names: Sequence[str], costs: Sequence[float]) -> str:
    if not names:
        return "no bank task selected"
    return ", ".join(f"{n} (J = {c:.3g})" for n, c in zip(names, costs, strict=True))


def _timeline_figure(run: RunData) -> Figure:
    """Build the figure of :func:`plot_timeline` without saving it."""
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
        text = _selection_text(task.selected, task.selection_cost)
        # Anchor the note at the bar end facing the longer free side so it stays inside the axes.
        if 0.5 * (task.start + task.end) <= 0.5 * (t0 + t1):
            ax.text(max(task.start, t0), row - 0.3, text, ha="left", va="bottom", fontsize=8)
        else:
            ax.text(min(task.end, t1), row - 0.3, text, ha="right", va="bottom", fontsize=8)
    ax.set_yticks(range(len(run.tasks)), [f"{t.index} {t.obstacle}" for t in run.tasks])
    ax.set_ylim(n - 0.4, -0.7)  # first task on top, room for the note above each bar
    ax.set_xlim(t0, t1)
    ax.set_xlabel("time [s]")
    ax.grid(True, axis="x", lw=0.4, alpha=0.5)
    kinds = sorted({t.kind for t in run.tasks})
    if kinds:
        handles = [patches.Patch(color=KIND_COLOURS.get(k, "tab:grey"), label=k) for k in kinds]
        handles += ax.get_legend_handles_labels()[0]
        ax.legend(
            handles=handles, loc="lower right", fontsize=8, bbox_to_anchor=(1.0, 1.0), ncols=len(handles)
        )
    else:
        ax.text(0.5, 0.5, "no task windows", transform=ax.transAxes, ha="center", va="center")
    ax.set_title(f"{run.name}: tasks and bank selections", loc="left")
    fig.tight_layout()
    return fig


def plot_timeline(run: RunData, path: Path) -> Path:
    """Task/selection timeline: one bar per task window, coloured by obstacle kind.

    Each bar is annotated with the bank tasks selected for it and their
    selection cost J.

    Parameters
    ----------
    run : RunData
        Loaded run.
    path : Path
        PNG to write.

    Returns
    -------
    Path
        ``path``.
    """
    return _save(_timeline_figure(run), path)


def _clearance_figure(run: RunData) -> Figure:
    """Build the figure of :func:`plot_clearance` without saving it."""
    fig, ax = plt.subplots(figsize=(9, 4))
    colours = _obstacle_colours(run)
    for q, ob in enumerate(run.obstacles):
        c = run.clearance[:, q]
        colour = colours[ob.name]
        ax.plot(run.t, c, color=colour, lw=1.2, label=ob.name)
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
    ax.set_title(f"{run.name}: clearance to obstacles")
    fig.tight_layout()
    return fig


def plot_clearance(run: RunData, path: Path) -> Path:
    """Edge-to-edge clearance to every obstacle over time, with the contact line at 0 m.

    The minimum of each curve is marked and labelled.

    Parameters
    ----------
    run : RunData
        Loaded run.
    path : Path
        PNG to write.

    Returns
    -------
    Path
        ``path``.
    """
    return _save(_clearance_figure(run), path)


# --------------------------------------------------------------------------- documents: markdown and html

MISSING = "—"  # a metric that is absent from summary.json or null

_CSS = (
    "body{font-family:system-ui,sans-serif;max-width:1200px;margin:2em auto;padding:0 1em;color:#222}"
    "table{border-collapse:collapse;margin:.5em 0 1.5em;font-size:.9em}"
    "th,td{border:1px solid #ccc;padding:.25em .6em;text-align:left;vertical-align:top}"
    "th{background:#f2f2f2}.wide{overflow-x:auto}"
    "blockquote{border-left:4px solid #c33;margin:1em 0;padding:.3em 1em;background:#fdf3f3}"
    "code{background:#f2f2f2;padding:0 .2em}img{max-width:100%}"
    "figure{margin:1em 0}figcaption{color:#555;font-size:.9em}"
)


@dataclass(frozen=True)
class Heading:
    """A section heading; level 1 is the title."""

    text: str
    level: int = 2


@dataclass(frozen=True)
class Paragraph:
    """Text with inline ``code`` spans and ``**bold**``."""

    text: str


@dataclass(frozen=True)
class Bullets:
    """An unordered list; items use the inline markup of :class:`Paragraph`."""

    items: tuple[str, ...]


@dataclass(frozen=True)
class Note:
    """A highlighted note (a markdown block quote), e.g. the status banner of a partial run."""

    text: str


@dataclass(frozen=True)
class Image:
    """A PNG beside the document: linked from markdown, embedded in html."""

    file: str
    caption: str


@dataclass(frozen=True)
class Table:
    """A table of plain-text cells."""

    header: tuple[str, ...]
    rows: tuple[tuple[str, ...], ...]


Block = Heading | Paragraph | Bullets | Note | Image | Table


def _md_cell(text: str) -> str:
    # A bare pipe would split the markdown table cell.
    return text.replace("|", r"\|")


def _md_block(block: Block) -> list[str]:
    match block:
        case Heading(text, level):
            return [f"{'#' * level} {text}"]
        case Paragraph(text):
            return [text]
        case Bullets(items):
            return [f"- {item}" for item in items]
        case Note(text):
            return [f"> {text}"]
        case Image(file, caption):
            return [f"![{caption}]({file})"]
        case Table(header, rows):
            return [
                "| " + " | ".join(_md_cell(h) for h in header) + " |",
                "|" + "---|" * len(header),
                *("| " + " | ".join(_md_cell(c) for c in row) + " |" for row in rows),
            ]
    raise TypeError(f"not a document block: {block!r}")


def render_markdown(blocks: Iterable[Block]) -> str:
    """Render document blocks as markdown, one blank line after each.

    Parameters
    ----------
    blocks : iterable of Block
        Headings, paragraphs, bullet lists, notes, images and tables.

    Returns
    -------
    str
        The markdown text; images are relative links to their files.
    """
    lines: list[str] = []
    for block in blocks:
        lines += [*_md_block(block), ""]
    return "\n".join(lines)


def _inline_html(text: str) -> str:
    """Escape ``text`` and turn the two inline marks the reports use into tags."""
    out = html.escape(text, quote=False)
    out = re.sub(r"\*\*(.+?)\*\*", r"<strong>\1</strong>", out)
    return re.sub(r"`([^`]+)`", r"<code>\1</code>", out)


def _html_block(block: Block, image_dir: Path) -> str:
    match block:
        case Heading(text, level):
            return f"<h{level}>{_inline_html(text)}</h{level}>"
        case Paragraph(text):
            return f"<p>{_inline_html(text)}</p>"
        case Bullets(items):
            return "<ul>" + "".join(f"<li>{_inline_html(item)}</li>" for item in items) + "</ul>"
        case Note(text):
            return f"<blockquote><p>{_inline_html(text)}</p></blockquote>"
        case Image(file, caption):
            data = base64.b64encode((image_dir / file).read_bytes()).decode("ascii")
            alt = html.escape(caption)
            return (
                f'<figure><img src="data:image/png;base64,{data}" alt="{alt}">'
                f"<figcaption>{html.escape(caption, quote=False)}</figcaption></figure>"
            )
        case Table(header, rows):
            head = "".join(f"<th>{html.escape(h, quote=False)}</th>" for h in header)
            body = "".join(
                "<tr>" + "".join(f"<td>{html.escape(c, quote=False)}</td>" for c in row) + "</tr>"
                for row in rows
            )
            return (
                f'<div class="wide"><table><thead><tr>{head}</tr></thead><tbody>{body}</tbody></table></div>'
            )
    raise TypeError(f"not a document block: {block!r}")


def render_html(blocks: Iterable[Block], title: str, image_dir: Path) -> str:
    """Render document blocks as one self-contained html page.

    Images are read from ``image_dir`` and embedded as base64 data URIs and the
    style sheet is inline, so the page references no other file.

    Parameters
    ----------
    blocks : iterable of Block
        As for :func:`render_markdown`.
    title : str
        Page title.
    image_dir : Path
        Folder holding the PNG files the :class:`Image` blocks name.

    Returns
    -------
    str
        The html text.
    """
    body = "\n".join(_html_block(block, Path(image_dir)) for block in blocks)
    return (
        '<!DOCTYPE html>\n<html lang="en">\n<head>\n<meta charset="utf-8">\n'
        f"<title>{html.escape(title, quote=False)}</title>\n<style>{_CSS}</style>\n</head>\n"
        f"<body>\n{body}\n</body>\n</html>\n"
    )


def _write_documents(blocks: Sequence[Block], title: str, out_dir: Path, stem: str) -> Path:
    """Write ``<stem>.md`` and ``report.html`` from the same blocks; return the markdown path."""
    write_text_atomic(out_dir / "report.html", render_html(blocks, title, out_dir))
    return write_text_atomic(out_dir / f"{stem}.md", render_markdown(blocks))


# --------------------------------------------------------------------------- run report


def _fmt(value: Any, digits: int = 4) -> str:
    """Format a metric for a table; missing values read ``—``."""
    if value is None:
        return MISSING
    if isinstance(value, bool | str):
        return str(value)
    if isinstance(value, int | np.integer):
        return str(int(value))
    try:
        return f"{float(value):.{digits}g}"
    except (TypeError, ValueError):
        return str(value)


def _yes_no(value: Any) -> str:
    return ("yes" if value else "no") if isinstance(value, bool) else MISSING


def _as_dict(value: Any) -> Mapping[str, Any]:
    # summary.json is data from disk: a key of the wrong type reads as absent rather than crashing.
    return value if isinstance(value, Mapping) else {}


def _as_list(value: Any) -> list:
    return value if isinstance(value, list) else []


def _leaves(value: Mapping[str, Any], prefix: str = "") -> Iterable[tuple[str, Any]]:
    """(dotted key, value) of every non-mapping entry of a nested mapping, in order."""
    for key, item in value.items():
        name = f"{prefix}{key}"
        if isinstance(item, Mapping):
            yield from _leaves(item, f"{name}.")
        else:
            yield name, item


def _status_banner(run: RunData, status: str) -> list[Block]:
    if status == "complete":
        return []
    end = _time_label(float(run.t[-1]))
    if status == "diverged":
        why = f"the run stopped early at t = {end} s"
    elif status == "interrupted":
        why = f"the run was interrupted at t = {end} s"
    else:
        why = f"unexpected status; the last sample is at t = {end} s"
    return [Note(f"**status: {status}** — {why}; every metric and figure covers only the recorded part.")]


def _metrics_table(run: RunData) -> Table:
    s = run.summary
    timing = _as_dict(s.get("timing"))
    rows = [("collisions [steps]", _fmt(s.get("collisions")))]
    min_clearance = _as_dict(s.get("min_clearance"))
    for ob in run.obstacles:
        rows.append((f"min clearance {ob.name} [m]", _fmt(min_clearance.get(ob.name))))
    rows += [
        ("RMSE [m]", _fmt(s.get("rmse"))),
        ("max error [m]", _fmt(s.get("max_error"))),
        ("control effort", _fmt(s.get("control_effort"))),
        ("selection relevance", _fmt(s.get("selection_relevance"))),
        ("filter infeasible steps", _fmt(s.get("filter_infeasible_steps"))),
    ]
    forgetting = s.get("forgetting")
    leaves = list(_leaves(forgetting)) if isinstance(forgetting, Mapping) else []
    if leaves:
        rows += [(f"forgetting {key}", _fmt(value)) for key, value in leaves]
    else:
        rows.append(("forgetting", MISSING if isinstance(forgetting, Mapping) else _fmt(forgetting)))
    rows += [
        ("wall time [s]", _fmt(timing.get("wall_s"))),
        (
            "step time median / p99 [µs]",
            f"{_fmt(timing.get('step_us_median'))} / {_fmt(timing.get('step_us_p99'))}",
        ),
        ("real-time factor", _fmt(timing.get("realtime_factor"))),
    ]
    return Table(("metric", "value"), tuple(rows))


def _task_table(run: RunData) -> Table | Paragraph:
    tasks = [_as_dict(task) for task in _as_list(run.summary.get("tasks"))]
    if not tasks:
        return Paragraph("No task windows were recorded.")
    header = (
        "#",
        "obstacle",
        "kind",
        "window [s]",
        "RMSE [m]",
        "HJB median",
        "HJB converge time [s]",
        "recalled same",
        "selected (J)",
    )
    rows = []
    for i, task in enumerate(tasks, start=1):
        converge = task.get("hjb_converge_time")
        selected = _as_list(task.get("selected"))
        costs = _as_list(task.get("selection_cost"))
        rows.append(
            (
                f"{i:02d}",
                str(task.get("obstacle", MISSING)),
                str(task.get("kind", MISSING)),
                f"{_fmt(task.get('start'))} – {_fmt(task.get('end'))}",
                _fmt(task.get("rmse")),
                _fmt(task.get("hjb_median")),
                "not reached" if converge is None else _fmt(converge),
                _yes_no(task.get("recalled_same")),
                _selection_text(selected, costs) if len(selected) == len(costs) else ", ".join(selected),
            )
        )
    return Table(header, tuple(rows))


def _run_blocks(run: RunData) -> list[Block]:
    """The run report as document blocks (rendered to report.md and report.html)."""
    status = str(run.attrs["status"])
    blocks: list[Block] = [Heading(f"Run report: {run.name}", 1), *_status_banner(run, status)]
    summary_status = run.summary.get("status")
    if summary_status is not None and summary_status != status:
        blocks.append(
            Note(f"**warning:** summary.json says status {summary_status!r}, run.h5 says {status!r}.")
        )
    blocks += [
        Bullets(
            (
                f"scenario: `{str(run.attrs['scenario'])}`",
                f"method: `{str(run.attrs['method'])}`",
                f"seed: {_fmt(run.attrs['seed'])}",
                f"status: {status}",
                f"duration: {_time_label(float(run.t[-1] - run.t[0]))} s ({run.t.shape[0]} samples, "
                f"dt = {_fmt(run.attrs['dt'])} s)",
            )
        ),
        Heading("Metrics"),
        _metrics_table(run),
        Heading("Tasks"),
        _task_table(run),
        Heading("Figures"),
        Image(FIGURES["snapshots"], "Fig. 1: snapshots of the agent, reference and obstacles"),
        Image(FIGURES["tracking_error"], "Fig. 2: tracking error"),
        Image(FIGURES["hjb_error"], "Fig. 3: HJB residual"),
        Image(FIGURES["timeline"], "Task and bank-selection timeline"),
        Image(FIGURES["clearance"], "Clearance to obstacles"),
    ]
    return blocks


def write_report(run_dir: Path, out_dir: Path) -> Path:
    """Render every figure of one run and a report linking (markdown) or embedding (html) them.

    Writes ``fig1_snapshots.png``, ``fig2_tracking_error.png``,
    ``fig3_hjb_error.png``, ``timeline.png``, ``clearance.png``,
    ``report.md`` and the self-contained ``report.html`` into ``out_dir``
    (created if needed).

    Parameters
    ----------
    run_dir : Path
        Run directory holding ``run.h5`` and ``summary.json``.
    out_dir : Path
        Output directory.

    Returns
    -------
    Path
        Path of ``report.md``.

    Raises
    ------
    alsl_cli.errors.ArtifactError
        If the run cannot be loaded (see :func:`load_run`).
    """
    run = load_run(run_dir)
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    plot_snapshots(run, out_dir / FIGURES["snapshots"])
    plot_tracking_error(run, out_dir / FIGURES["tracking_error"])
    plot_hjb_error(run, out_dir / FIGURES["hjb_error"])
    plot_timeline(run, out_dir / FIGURES["timeline"])
    plot_clearance(run, out_dir / FIGURES["clearance"])
    return _write_documents(_run_blocks(run), f"Run report: {run.name}", out_dir, "report")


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
    """One run of a comparison: its folder and parsed ``summary.json``."""

    path: Path
    summary: dict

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
    """Where the online-run job of a Hydra job folder wrote its run; None for a job of another stage.

    The stage writes ``<store.root>/online/<run.name>`` (stages.online_run), resolved from the job's
    ``.hydra/config.yaml``; a relative store.root is relative to the folder the sweep was started in
    (``hydra.runtime.cwd``), because the stages run with ``hydra.job.chdir=false``.
    """
    hydra_dir = job / ".hydra"
    try:
        cfg = OmegaConf.load(hydra_dir / "config.yaml")
        if (
            not isinstance(cfg, DictConfig)
            or "scenario" not in cfg
            or not isinstance(cfg.get("run"), DictConfig)
        ):
            return None
        name = OmegaConf.select(cfg, "run.name", throw_on_resolution_failure=True)
        root = Path(str(OmegaConf.select(cfg, "store.root", default="runs")))
    except (OSError, yaml.YAMLError, OmegaConfBaseException) as exc:
        raise ArtifactError(
            f"cannot read run.name and store.root from {hydra_dir / 'config.yaml'}: {exc}"
        ) from exc
    if name is None:
        return None
    if not root.is_absolute():
        try:
            meta = yaml.safe_load((hydra_dir / "hydra.yaml").read_text(encoding="utf-8"))
            cwd = Path(meta["hydra"]["runtime"]["cwd"])
        except (OSError, yaml.YAMLError, KeyError, TypeError):
            cwd = Path.cwd()  # no record of the launch folder: assume this one
        root = cwd / root
    return root / "online" / str(name)


def find_runs(folder: Path) -> tuple[list[Path], list[Issue]]:
    """Every online run folder under ``folder``, and the job folders whose run cannot be located.

    A run folder is found by its ``summary.json`` or, for a Hydra multirun
    folder (which holds only each job's ``.hydra/`` and log), through the
    job's ``.hydra/config.yaml`` (see :func:`_job_run_dir`); such a run may
    lack its ``summary.json`` (the job crashed), and is still returned so
    the comparison lists it. Folders are de-duplicated; a run folder written
    by several jobs (a sweep over a key that is not part of ``run.name``)
    is reported, because only the last job's output survives.

    Parameters
    ----------
    folder : Path
        Folder to search recursively.

    Returns
    -------
    runs : list of Path
        Run folders, sorted.
    issues : list of Issue
        Job folders that name no readable run, and run folders written by
        several jobs.

    Raises
    ------
    alsl_cli.errors.ArtifactError
        If ``folder`` is not a folder.
    """
    folder = Path(folder)
    if not folder.is_dir():
        raise ArtifactError(f"{folder} does not exist or is not a folder")
    runs: dict[Path, Path] = {}  # resolved -> as found
    jobs: dict[Path, list[Path]] = {}
    issues: list[Issue] = []
    for summary in sorted(folder.rglob(SUMMARY_FILE)):
        runs.setdefault(summary.parent.resolve(), summary.parent)
    for config in sorted(folder.rglob(".hydra/config.yaml")):
        job = config.parent.parent
        try:
            run_dir = _job_run_dir(job)
        except ArtifactError as exc:
            issues.append(Issue(job, "no", str(exc)))
            continue
        if run_dir is not None:
            runs.setdefault(run_dir.resolve(), run_dir)
            jobs.setdefault(run_dir.resolve(), []).append(job)
    for key, writers in jobs.items():
        if len({w.resolve() for w in writers}) > 1:
            names = ", ".join(str(w) for w in writers)
            issues.append(
                Issue(
                    runs[key],
                    "yes",
                    f"written by {len(writers)} jobs ({names}); only the last one's output is there",
                )
            )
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
            entry = RunEntry(Path(run_dir), _read_summary(Path(run_dir)))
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


# --------------------------------------------------------------------------- comparison: table

OVERALL = "overall"
FORGETTING = "forgetting"
_ABSENT = object()  # a key missing from summary.json (null is present but empty)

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
    ("hjb_converge_time", "HJB converge time [s]", "converge"),
    ("recalled_same", "recalled same", "flag"),
)
_PAIRED_KEYS = ("collisions", "rmse", "max_error", "control_effort")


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
        Table the column is shown in: ``overall``, ``task <i>: <obstacle> (<kind>)`` or ``forgetting``.
    kind : str
        ``number``; ``converge`` (null means "not reached"); ``flag`` (a boolean, averaged as a fraction).
    rank : tuple of int
        (section, place in section): fixes the column order whatever order the runs are read in.
    """

    key: str
    label: str
    section: str
    kind: str = "number"
    rank: tuple[int, int] = (0, 0)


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
    """One row of the comparison: the complete runs of a (scenario, method), or one partial run."""

    scenario: str
    method: str
    status: str
    runs: tuple[RunEntry, ...]
    cells: Mapping[str, Stat]

    @property
    def seeds(self) -> str:
        return ", ".join(_fmt(r.seed) for r in self.runs)


@dataclass(frozen=True)
class PairedRow:
    """One method minus its scenario's baseline, over the seeds both ran (cells keyed as ``_PAIRED_KEYS``)."""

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
        scenario's baseline (``alsl`` if it ran, else the first method).
    """

    columns: tuple[Column, ...]
    rows: tuple[Row, ...]
    paired: tuple[PairedRow, ...]


def _lookup(mapping: Mapping[str, Any], dotted: str) -> Any:
    value: Any = mapping
    for part in dotted.split("."):
        if not isinstance(value, Mapping) or part not in value:
            return _ABSENT
        value = value[part]
    return value


def _summary_metrics(summary: Mapping[str, Any]) -> list[tuple[Column, Any]]:
    """Every metric of one summary.json the comparison shows, with its raw value (or _ABSENT)."""
    out = [
        (Column(key, label, OVERALL, rank=(0, place)), _lookup(summary, key))
        for key, label, place in _OVERALL_FIELDS
    ]
    for name, value in _as_dict(summary.get("min_clearance")).items():
        out.append(
            (Column(f"min_clearance.{name}", f"min clearance {name} [m]", OVERALL, rank=(0, 1)), value)
        )
    for i, task in enumerate(_as_list(summary.get("tasks")), start=1):
        task = _as_dict(task)
        obstacle = str(task.get("obstacle", MISSING))
        section = f"task {i}: {obstacle}" + (f" ({task['kind']})" if "kind" in task else "")
        for place, (field, label, kind) in enumerate(_TASK_FIELDS):
            column = Column(f"task{i}.{obstacle}.{field}", label, section, kind, rank=(i, place))
            out.append((column, task.get(field, _ABSENT)))
    forgetting = summary.get("forgetting", _ABSENT)
    if isinstance(forgetting, Mapping):
        # One rank for all: the leaves (often one per task) keep the order the runs list them in.
        for key, value in _leaves(forgetting):
            out.append((Column(f"forgetting.{key}", key, FORGETTING, rank=(10**6, 0)), value))
    elif forgetting is not _ABSENT:
        out.append((Column("forgetting", "forgetting", FORGETTING, rank=(10**6, 0)), forgetting))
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
        first["forgetting"] = (len(first), Column("forgetting", "forgetting", FORGETTING, rank=(10**6, 0)))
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


def _stat(values: Sequence[Any], level: float, n_boot: int, seed: int) -> Stat:
    present = [v for v in values if v is not _ABSENT]
    numbers = np.array([_number(v) for v in present], dtype=float)
    mean, lo, hi = bootstrap_ci(numbers, level, n_boot, seed)
    return Stat(mean, lo, hi, int(np.count_nonzero(~np.isnan(numbers))), len(present))


def _seed_order(entry: RunEntry) -> tuple:
    seed = entry.seed
    return (0, seed, str(entry.path)) if isinstance(seed, int) else (1, 0, str(entry.path))


def _paired_rows(
    rows: Sequence[Row], metrics: Mapping[Path, Mapping[str, Any]], level: float, n_boot: int, seed: int
) -> tuple[PairedRow, ...]:
    """Each method minus the scenario's baseline (alsl if present), paired by seed."""
    out = []
    for scenario in dict.fromkeys(r.scenario for r in rows):
        complete = [r for r in rows if r.scenario == scenario and r.status == "complete"]
        methods = [r.method for r in complete]
        if len(complete) < 2:
            continue
        base = complete[methods.index("alsl")] if "alsl" in methods else complete[0]
        base_by_seed = {e.seed: e for e in base.runs if e.seed is not None}
        for row in complete:
            if row is base:
                continue
            pairs = [(e, base_by_seed[e.seed]) for e in row.runs if e.seed in base_by_seed]
            if len(pairs) < 2:
                continue
            cells = {}
            for key in _PAIRED_KEYS:
                a = [_number(metrics[e.path].get(key)) for e, _ in pairs]
                b = [_number(metrics[f.path].get(key)) for _, f in pairs]
                mean, lo, hi = paired_bootstrap_ci(a, b, level, n_boot, seed)
                n = int(np.count_nonzero(~np.isnan(np.subtract(a, b))))
                cells[key] = Stat(mean, lo, hi, n, len(pairs))
            out.append(PairedRow(scenario, row.method, base.method, len(pairs), cells))
    return tuple(out)


def comparison_table(
    entries: Sequence[RunEntry], level: float = 0.95, n_boot: int = 10000, seed: int = 0
) -> ComparisonTable:
    """Group runs and compute every metric's mean and bootstrap interval over seeds.

    Complete runs of the same (scenario, method) share a row; every other run
    (diverged, interrupted, ...) gets a row of its own, so a partial run never
    shifts the statistics of the complete ones but is still shown. A key a
    summary lacks (or holds as null, or as a non-number) adds nothing to a cell.

    Parameters
    ----------
    entries : sequence of RunEntry
        The runs, e.g. from :func:`load_entries`.
    level, n_boot, seed
        Passed to :func:`alsl_cli.stats.bootstrap_ci`.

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
        key = (e.scenario, e.method, partial, str(e.path) if partial else "")
        groups.setdefault(key, []).append(e)
    rows = []
    for (scenario, method, _, _), runs in sorted(groups.items(), key=lambda kv: kv[0]):
        runs = sorted(runs, key=_seed_order)
        cells = {
            c.key: _stat([metrics[e.path].get(c.key, _ABSENT) for e in runs], level, n_boot, seed)
            for c in columns
        }
        rows.append(Row(scenario, method, runs[0].status, tuple(runs), cells))
    return ComparisonTable(columns, tuple(rows), _paired_rows(rows, metrics, level, n_boot, seed))


def _stat_text(stat: Stat, kind: str = "number") -> str:
    if stat.n == 0:
        return "not reached" if kind == "converge" and stat.of else MISSING
    if kind == "flag":
        yes = round(stat.mean * stat.n)
        text = ("yes" if yes else "no") if stat.n == 1 else f"{yes}/{stat.n} yes"
    elif stat.n == 1:
        text = _fmt(stat.mean)
    else:
        text = f"{_fmt(stat.mean)} [{_fmt(stat.lo)}, {_fmt(stat.hi)}]"
    # Some runs of the row hold the key without a value (e.g. the HJB residual never converged).
    return text if stat.n == stat.of else f"{text} ({stat.n} of {stat.of})"


def _sections(table: ComparisonTable) -> list[str]:
    return list(dict.fromkeys(c.section for c in table.columns))


def _section_table(table: ComparisonTable, section: str) -> Table:
    """One section of the comparison as a text table; rows without any value in it are left out,
    unless no row has one (then every row shows its "—")."""
    columns = [c for c in table.columns if c.section == section]
    several = len({r.scenario for r in table.rows}) > 1
    keys = (("scenario",) if several else ()) + ("method", "status", "n", "seeds")
    shown = [r for r in table.rows if any(r.cells[c.key].of for c in columns)] or list(table.rows)
    rows = tuple(
        ((r.scenario,) if several else ())
        + (r.method, r.status, str(len(r.runs)), r.seeds)
        + tuple(_stat_text(r.cells[c.key], c.kind) for c in columns)
        for r in shown
    )
    return Table(keys + tuple(c.label for c in columns), rows)


def _paired_table(table: ComparisonTable) -> Table:
    labels = dict((key, label) for key, label, _ in _OVERALL_FIELDS)
    header = ("scenario", "method", "baseline", "pairs", *(f"Δ {labels[k]}" for k in _PAIRED_KEYS))
    rows = tuple(
        (r.scenario, r.method, r.baseline, str(r.pairs), *(_stat_text(r.cells[k]) for k in _PAIRED_KEYS))
        for r in table.paired
    )
    return Table(header, rows)


def _csv_value(value: float) -> str:
    return "" if math.isnan(value) else repr(value)


def comparison_csv(table: ComparisonTable) -> str:
    """The comparison as CSV: one line per row, each metric as ``key``, ``key_lo``, ``key_hi``.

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
    buffer = io.StringIO()
    writer = csv.writer(buffer, lineterminator="\n")
    header = ["scenario", "method", "status", "n", "seeds", "runs"]
    for c in table.columns:
        header += [c.key, f"{c.key}_lo", f"{c.key}_hi"]
    writer.writerow(header)
    for r in table.rows:
        line = [r.scenario, r.method, r.status, len(r.runs), r.seeds, ";".join(str(e.path) for e in r.runs)]
        for c in table.columns:
            stat = r.cells[c.key]
            line += [_csv_value(stat.mean), _csv_value(stat.lo), _csv_value(stat.hi)]
        writer.writerow(line)
    return buffer.getvalue()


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
        colours = _obstacle_colours(scene)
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
                    ob.position[:, 0], ob.position[:, 1], ":", color=colour, lw=1.0, label=f"{ob.name} path"
                )
                ax.add_patch(_body(ob, ob.position[0], "none", edgecolor=colour, lw=1.0))
            else:
                ax.add_patch(
                    _body(ob, ob.position[0], colour, edgecolor="k", lw=0.6, alpha=0.8, label=ob.name)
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
        (xs, ys) = zip(*(_scene_limits(c.run) for c in group), strict=True)
        ax.set_xlim(min(x[0] for x in xs), max(x[1] for x in xs))
        ax.set_ylim(min(y[0] for y in ys), max(y[1] for y in ys))
        ax.set_aspect("equal", adjustable="box")
        ax.set_xlabel("x [m]")
        ax.set_ylabel("y [m]")
        ax.grid(True, lw=0.4, alpha=0.5)
        ax.set_title(f"{scenario}: trajectories (dynamic obstacles hollow at t = 0)", loc="left")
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
    return _save(_trajectories_figure(curves), path)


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
        ax.set_title(f"{scenario}: {title}", loc="left")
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
    return _save(fig, path)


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
    return _save(fig, path)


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
            label = f"{row.method} ({row.status})" if partial else row.method
            curves.append(Curve(label, colours[row.method], "--" if partial else "-", run))
            break
    return curves, issues


# --------------------------------------------------------------------------- comparison: report


def _comparison_blocks(
    folder: Path, table: ComparisonTable, issues: Sequence[Issue], figures: bool
) -> list[Block]:
    complete = sum(len(r.runs) for r in table.rows if r.status == "complete")
    partial = sum(len(r.runs) for r in table.rows if r.status != "complete")
    blocks: list[Block] = [
        Heading(f"Comparison: {folder.resolve().name}", 1),
        Bullets(
            (
                f"folder: `{folder}`",
                f"runs: {complete} complete, {partial} partial, "
                f"{sum(i.included == 'no' for i in issues)} not included",
                "scenarios: "
                + (", ".join(f"`{s}`" for s in dict.fromkeys(r.scenario for r in table.rows)) or MISSING),
                "methods: "
                + (", ".join(f"`{m}`" for m in sorted({r.method for r in table.rows})) or MISSING),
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
    if not table.rows:
        blocks.append(Paragraph("No run could be included."))
    else:
        for section in _sections(table):
            title = "Overall" if section == OVERALL else section[0].upper() + section[1:]
            blocks += [Heading(title), _section_table(table, section)]
    if table.paired:
        blocks += [
            Heading("Paired by seed"),
            Paragraph(
                "Each method minus the baseline over the seeds both ran (mean and 95 % paired-bootstrap "
                "interval): the seed's common part cancels."
            ),
            _paired_table(table),
        ]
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


def write_comparison(folder: Path, out_dir: Path) -> Path:
    """Compare every online run under ``folder``: ``comparison.csv``, ``comparison.md``, ``report.html`` and figures.

    Runs are found as :func:`find_runs` describes. Runs whose summary is
    missing or unreadable, runs that are not complete, and runs whose
    ``run.h5`` cannot be drawn are listed in the "runs not included /
    partial" section, never dropped silently.

    Parameters
    ----------
    folder : Path
        A folder of runs: a Hydra multirun folder, ``<store.root>/online`` or any folder above them.
    out_dir : Path
        Output directory (created if needed).

    Returns
    -------
    Path
        Path of ``comparison.md``.

    Raises
    ------
    alsl_cli.errors.ArtifactError
        If ``folder`` is not a folder, or holds neither a run nor an online-run job.
    """
    folder = Path(folder)
    run_dirs, issues = find_runs(folder)
    if not run_dirs and not issues:
        raise ArtifactError(
            f"{folder}: no online run found (no summary.json and no online-run job folder under it)"
        )
    entries, entry_issues = load_entries(run_dirs)
    table = comparison_table(entries)
    curves, curve_issues = _curves(table.rows)
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    if curves:
        plot_trajectories(curves, out_dir / COMPARE_FIGURES["trajectories"])
        plot_error_norms(curves, out_dir / COMPARE_FIGURES["error_norm"])
        plot_nearest_clearance(curves, out_dir / COMPARE_FIGURES["nearest_clearance"])
    write_text_atomic(out_dir / "comparison.csv", comparison_csv(table))
    blocks = _comparison_blocks(folder, table, [*issues, *entry_issues, *curve_issues], bool(curves))
    return _write_documents(blocks, f"Comparison: {folder.resolve().name}", out_dir, "comparison")
