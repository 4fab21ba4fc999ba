"""Figures and a markdown report for one online run.

The run directory holds ``run.h5`` (schema ``alsl.run``, read through
:func:`alsl_cli.artifacts.read_artifact`) and ``summary.json``.  This module
loads both into a :class:`RunData` and renders the paper's figures from it:

* Fig. 1 -- snapshots of the agent, the reference and the obstacles,
* Fig. 2 -- tracking error over time,
* Fig. 3 -- HJB residual over time,
* a task/selection timeline and the clearance to every obstacle,

and :func:`write_report` writes all of them plus ``report.md``.
"""

from __future__ import annotations

import json
import math
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import matplotlib

matplotlib.use("Agg")  # headless: reports are written on servers and in CI

import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
from matplotlib import patches  # noqa: E402
from matplotlib.axes import Axes  # noqa: E402
from matplotlib.figure import Figure  # noqa: E402
from matplotlib.transforms import blended_transform_factory  # noqa: E402

from alsl_cli.artifacts import Artifact, read_artifact  # noqa: E402
from alsl_cli.errors import ArtifactError  # noqa: E402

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
    "write_report",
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


# --------------------------------------------------------------------------- report


def _fmt(value: Any, digits: int = 4) -> str:
    """Format a metric for markdown; missing values read ``n/a``."""
    if value is None:
        return "n/a"
    if isinstance(value, bool | str):
        return str(value)
    if isinstance(value, int | np.integer):
        return str(int(value))
    try:
        return f"{float(value):.{digits}g}"
    except (TypeError, ValueError):
        return str(value)


def _cell(text: Any) -> str:
    # A bare pipe would split the markdown table cell.
    return str(text).replace("|", r"\|")


def _status_banner(run: RunData, status: str) -> list[str]:
    if status == "complete":
        return []
    end = _time_label(float(run.t[-1]))
    if status == "diverged":
        why = f"the run stopped early at t = {end} s"
    elif status == "interrupted":
        why = f"the run was interrupted at t = {end} s"
    else:
        why = f"unexpected status; the last sample is at t = {end} s"
    return [f"> **status: {status}** — {why}; every metric and figure covers only the recorded part.", ""]


def _metrics_table(run: RunData) -> list[str]:
    s = run.summary
    timing = s.get("timing") or {}
    rows = [("collisions [steps]", _fmt(s.get("collisions")))]
    min_clearance = s.get("min_clearance") or {}
    for ob in run.obstacles:
        rows.append((f"min clearance {ob.name} [m]", _fmt(min_clearance.get(ob.name))))
    rows += [
        ("RMSE [m]", _fmt(s.get("rmse"))),
        ("max error [m]", _fmt(s.get("max_error"))),
        ("control effort", _fmt(s.get("control_effort"))),
        ("wall time [s]", _fmt(timing.get("wall_s"))),
        (
            "step time median / p99 [µs]",
            f"{_fmt(timing.get('step_us_median'))} / {_fmt(timing.get('step_us_p99'))}",
        ),
        ("real-time factor", _fmt(timing.get("realtime_factor"))),
    ]
    return ["| metric | value |", "|---|---|", *(f"| {_cell(k)} | {v} |" for k, v in rows)]


def _task_table(run: RunData) -> list[str]:
    tasks = run.summary.get("tasks") or []
    if not tasks:
        return ["No task windows were recorded."]
    lines = [
        "| # | obstacle | kind | window [s] | RMSE [m] | HJB median | HJB converge time [s] | selected (J) |",
        "|---|---|---|---|---|---|---|---|",
    ]
    for i, task in enumerate(tasks, start=1):
        converge = task.get("hjb_converge_time")
        selected = _selection_text(task.get("selected") or [], task.get("selection_cost") or [])
        window = f"{_fmt(task.get('start'))} – {_fmt(task.get('end'))}"
        cells = [
            f"{i:02d}",
            task.get("obstacle", "n/a"),
            task.get("kind", "n/a"),
            window,
            _fmt(task.get("rmse")),
            _fmt(task.get("hjb_median")),
            "not reached" if converge is None else _fmt(converge),
            selected,
        ]
        lines.append("| " + " | ".join(_cell(c) for c in cells) + " |")
    return lines


def write_report(run_dir: Path, out_dir: Path) -> Path:
    """Render every figure of one run and a markdown report linking them.

    Writes ``fig1_snapshots.png``, ``fig2_tracking_error.png``,
    ``fig3_hjb_error.png``, ``timeline.png``, ``clearance.png`` and
    ``report.md`` into ``out_dir`` (created if needed).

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

    status = str(run.attrs["status"])
    lines = [f"# Run report: {run.name}", ""]
    lines += _status_banner(run, status)
    summary_status = run.summary.get("status")
    if summary_status is not None and summary_status != status:
        lines += [f"> **warning:** summary.json says status {summary_status!r}, run.h5 says {status!r}.", ""]
    lines += [
        f"- scenario: `{str(run.attrs['scenario'])}`",
        f"- method: `{str(run.attrs['method'])}`",
        f"- seed: {_fmt(run.attrs['seed'])}",
        f"- status: {status}",
        f"- duration: {_time_label(float(run.t[-1] - run.t[0]))} s ({run.t.shape[0]} samples, "
        f"dt = {_fmt(run.attrs['dt'])} s)",
        "",
        "## Metrics",
        "",
        *_metrics_table(run),
        "",
        "## Tasks",
        "",
        *_task_table(run),
        "",
        "## Figures",
        "",
        f"![Fig. 1: snapshots of the agent, reference and obstacles]({FIGURES['snapshots']})",
        "",
        f"![Fig. 2: tracking error]({FIGURES['tracking_error']})",
        "",
        f"![Fig. 3: HJB residual]({FIGURES['hjb_error']})",
        "",
        f"![Task and bank-selection timeline]({FIGURES['timeline']})",
        "",
        f"![Clearance to obstacles]({FIGURES['clearance']})",
        "",
    ]
    path = out_dir / "report.md"
    path.write_text("\n".join(lines), encoding="utf-8")
    return path
