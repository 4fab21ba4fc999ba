"""One online run: reading it, drawing its figures and writing its report.

The run directory holds ``run.h5`` (schema ``alsl.run``, read through
:func:`alsl_cli.pipeline.artifacts.read_artifact`) and ``summary.json``.
:func:`load_run` loads both into a :class:`RunData`; the paper's figures are
drawn from it:

* Fig. 1 -- snapshots of the agent, the reference and the obstacles,
* Fig. 2 -- tracking error over time,
* Fig. 3 -- HJB residual over time,
* a task/selection timeline and the clearance to every obstacle,

and :func:`write_report` writes all of them plus ``report.md`` and the
self-contained ``report.html`` (see :mod:`alsl_cli.reports.document`). The report
opens with a headline (status, collisions, minimum clearance, RMSE, HJB
residual, the run's overrides, git commit and alsl version), then the
figures, then the tables (metrics, obstacles, tasks and selections,
forgetting, the frozen-weight test) and one list of the terms it uses
(:data:`TERMS`). The report's memory diagnostics show the frozen-weight test of the run's task bank, read
from the bank's ``summary.json`` (:func:`locate_bank_summary`,
:func:`frozen_test_blocks`). The comparison of many runs
(:mod:`alsl_cli.reports.compare`) reuses the loading, the scene drawing and these
diagnostics.
"""

from __future__ import annotations

import json
import math
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import matplotlib
import yaml

matplotlib.use("Agg")  # headless: reports are written on servers and in CI

import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
from matplotlib import patches  # noqa: E402
from matplotlib.axes import Axes  # noqa: E402
from matplotlib.figure import Figure  # noqa: E402
from matplotlib.transforms import blended_transform_factory  # noqa: E402

from alsl_cli.pipeline.artifacts import (  # noqa: E402
    RUN_FILE,
    SUMMARY_FILE,
    Artifact,
    partial_name,
    read_artifact,
    reading,
    sha256_file,
)
from alsl_cli.pipeline.errors import ArtifactError  # noqa: E402
from alsl_cli.reports.document import (  # noqa: E402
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

__all__ = [
    "RUN_FILE",
    "SUMMARY_FILE",
    "FIGURES",
    "REFERENCE_COLOUR",
    "ObstacleTrack",
    "TaskSegment",
    "RunData",
    "read_summary",
    "read_inputs",
    "as_mapping",
    "as_list",
    "leaves",
    "load_run",
    "save_figure",
    "obstacle_colours",
    "obstacle_patch",
    "scene_limits",
    "snapshot_times",
    "plot_snapshots",
    "plot_tracking_error",
    "plot_hjb_error",
    "plot_timeline",
    "plot_clearance",
    "MEMORY_HEADING",
    "AVOIDANCE_NOTE",
    "HJB_LAST_SECOND_LABEL",
    "BankSummary",
    "locate_bank_summary",
    "frozen_test_blocks",
    "TERMS",
    "write_report",
]

DPI = 120
SNAPSHOT_PANELS = 4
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
    path : Path
        The run directory, as given to :func:`load_run`.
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
        Root attributes of ``run.h5``, its provenance included (``overrides``, ``git_sha``, ``git_dirty``,
        ``alsl_version``, ``created_utc``, ``inputs``).
    summary : dict
        Parsed ``summary.json``.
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
    summary: dict
    config_yaml: str = ""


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


def read_summary(run_dir: Path, status: str | None = None, run_sha: str | None = None) -> dict:
    """The parsed ``summary.json`` of a run directory (``summary.<status>.json``, the summary of an unfinished run
    saved beside a complete one, with `status`); an :class:`ArtifactError` naming it if unreadable, or if it is
    not the summary of the run.h5 beside it (its ``run_sha256``; `run_sha`: that file's digest, if read already)."""
    path = run_dir / SUMMARY_FILE if status is None else partial_name(run_dir / SUMMARY_FILE, status)
    summary = _read_json(path)
    expected = summary.get("run_sha256")
    run = run_dir / RUN_FILE if status is None else partial_name(run_dir / RUN_FILE, status)
    if isinstance(expected, str) and (run_sha is not None or run.is_file()):
        if (run_sha or sha256_file(run)) != expected:
            raise ArtifactError(f"{path} is not the summary of the {run.name} beside it (another run's: a writer "
                                f"was stopped between writing the two); run it again")
    return summary


def _read_json(path: Path) -> dict:
    """A run's summary file as a dict; an ArtifactError naming it if it is missing, unreadable or not an object."""
    try:
        summary = json.loads(path.read_text(encoding="utf-8"))
    except FileNotFoundError:
        raise ArtifactError(f"{path}: {path.name} not found in run directory {path.parent}") from None
    except RecursionError:   # arrays nested thousands deep: no summary alsl writes
        raise ArtifactError(f"{path}: cannot read {path.name}: nested too deeply to be a run summary") from None
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise ArtifactError(f"{path}: cannot read {path.name}: {exc}") from exc
    if not isinstance(summary, dict):
        raise ArtifactError(f"{path}: {path.name} must hold a JSON object, got {type(summary).__name__}")
    return summary


def read_inputs(run_dir: Path) -> Mapping[str, str]:
    """The input files (path to sha256) that ``run.h5``'s provenance lists; empty if it cannot be read."""
    try:
        return as_mapping(read_artifact(Path(run_dir) / RUN_FILE, "alsl.run").attrs.get("inputs"))
    except ArtifactError:
        return {}


def as_mapping(value: Any) -> Mapping[str, Any]:
    """``value`` if it is a mapping, else an empty one."""
    # summary.json is data from disk: a key of the wrong type reads as absent rather than crashing.
    return value if isinstance(value, Mapping) else {}


def as_list(value: Any) -> list:
    """``value`` if it is a list, else an empty one (see :func:`as_mapping`)."""
    return value if isinstance(value, list) else []


def _number(value: Any) -> float | None:
    """``value`` as a finite float if it is a real number (not a bool), else None."""
    if isinstance(value, bool) or not isinstance(value, int | float) or not math.isfinite(value):
        return None
    return float(value)


def leaves(value: Mapping[str, Any], prefix: str = "") -> Iterable[tuple[str, Any]]:
    """(dotted key, value) of every non-mapping entry of a nested mapping, in order."""
    for key, item in value.items():
        name = f"{prefix}{key}"
        if isinstance(item, Mapping):
            yield from leaves(item, f"{name}.")
        else:
            yield name, item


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
    art = read_artifact(path, "alsl.run", required=_RUN_SHAPES)
    with reading(path):
        return _run_data(run_dir, path, art, status)


def _run_data(run_dir: Path, path: Path, art: Artifact, status: str | None) -> RunData:
    summary = read_summary(run_dir, status, art.sha256)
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
        name=run_dir.resolve().name + ("" if status is None else f".{status}"),
        path=run_dir,
        **data,
        obstacles=_read_obstacles(art, names, n_steps, path),
        tasks=_read_tasks(art, path),
        attrs=attrs,
        summary=summary,
        config_yaml=art.config_yaml,
    )


# --------------------------------------------------------------------------- plotting helpers


def save_figure(fig: Figure, path: Path) -> Path:
    """Write ``fig`` as PNG and close it, also on failure, so batch reports do not leak figures."""
    path = Path(path)
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        fig.savefig(path, dpi=DPI, bbox_inches="tight")
    finally:
        plt.close(fig)
    return path


def obstacle_colours(run: RunData) -> dict[str, str]:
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


def obstacle_patch(ob: ObstacleTrack, centre: np.ndarray, colour: str, **kwargs: Any) -> patches.Patch:
    """The obstacle's body (disk or axis-aligned box) centred on ``centre``, to scale."""
    if ob.shape == "box":
        corner = (centre[0] - ob.width / 2, centre[1] - ob.height / 2)
        return patches.Rectangle(corner, ob.width, ob.height, facecolor=colour, **kwargs)
    return patches.Circle(tuple(centre), ob.radius, facecolor=colour, **kwargs)


def scene_limits(run: RunData) -> tuple[tuple[float, float], tuple[float, float]]:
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
    """Build Fig. 1 (one panel per time) without saving it; :func:`plot_snapshots` saves it."""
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
                ax.plot(path[:, 0], path[:, 1], color=colour, lw=1.0, alpha=0.7, label=short(ob.name))
                ax.add_patch(obstacle_patch(ob, ob.position[k], colour, edgecolor="k", lw=0.6, alpha=0.85))
            else:
                ax.add_patch(
                    obstacle_patch(
                        ob, ob.position[k], colour, edgecolor="k", lw=0.6, alpha=0.8, label=short(ob.name)
                    )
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
    fig.suptitle(f"{short(run.name)}: snapshots")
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
            mid, 1.01 + 0.06 * level, short(task.obstacle), transform=trans, ha="center", va="bottom", fontsize=8
        )


def _time_axis(ax: Axes, run: RunData) -> None:
    ax.set_xlim(float(run.t[0]), float(run.t[-1]))
    ax.grid(True, lw=0.4, alpha=0.5)


# --------------------------------------------------------------------------- figures


def plot_snapshots(run: RunData, path: Path, times: Sequence[float] | None = None) -> Path:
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
    times : sequence of float, optional
        Instants in seconds, one panel each; times outside the run clip to
        its first or last sample. Default: :func:`snapshot_times` of the run.

    Returns
    -------
    Path
        ``path``.
    """
    return save_figure(_snapshot_figure(run, times), path)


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
    fig.suptitle(f"{short(run.name)}: tracking error")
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
    return save_figure(_tracking_error_figure(run), path)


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
    fig.suptitle(f"{short(run.name)}: HJB residual")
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
    return save_figure(_hjb_error_figure(run), path)


def _selection_text(names: Sequence[str], costs: Sequence[float]) -> str:
    if not names:
        return "no bank task selected"
    return ", ".join(f"{short(n)} (J = {c:.3g})" for n, c in zip(names, costs, strict=True))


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
    ax.set_yticks(range(len(run.tasks)), [f"{short(t.index)} {short(t.obstacle)}" for t in run.tasks])
    ax.set_ylim(n - 0.4, -0.7)  # first task on top, room for the note above each bar
    ax.set_xlim(t0, t1)
    ax.set_xlabel("time [s]")
    ax.grid(True, axis="x", lw=0.4, alpha=0.5)
    kinds = sorted({t.kind for t in run.tasks})
    if kinds:
        handles = [patches.Patch(color=KIND_COLOURS.get(k, "tab:grey"), label=short(k)) for k in kinds]
        handles += ax.get_legend_handles_labels()[0]
        ax.legend(
            handles=handles, loc="lower right", fontsize=8, bbox_to_anchor=(1.0, 1.0), ncols=len(handles)
        )
    else:
        ax.text(0.5, 0.5, "no task windows", transform=ax.transAxes, ha="center", va="center")
    ax.set_title(f"{short(run.name)}: tasks and bank selections", loc="left")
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
    return save_figure(_timeline_figure(run), path)


def _clearance_figure(run: RunData) -> Figure:
    """Build the figure of :func:`plot_clearance` without saving it."""
    fig, ax = plt.subplots(figsize=(9, 4))
    colours = obstacle_colours(run)
    for q, ob in enumerate(run.obstacles):
        c = run.clearance[:, q]
        colour = colours[ob.name]
        ax.plot(run.t, c, color=colour, lw=1.2, label=short(ob.name))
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
    ax.set_title(f"{short(run.name)}: clearance to obstacles")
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
    return save_figure(_clearance_figure(run), path)


# --------------------------------------------------------------------------- memory diagnostics

BANK_FILE = "bank.h5"
MEMORY_HEADING = "Memory diagnostics: frozen-weight test"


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


def locate_bank_summary(
    run_dir: Path, summary: Mapping[str, Any], inputs: Mapping[str, Any]
) -> BankSummary | None:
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
    summary : mapping
        Its parsed ``summary.json``.
    inputs : mapping of str to str
        The input files of its ``run.h5`` provenance (see :func:`read_inputs`).

    Returns
    -------
    BankSummary or None
        None when the run used no bank (``bank`` is null) or names none.
    """
    named = summary.get("bank")
    banks = [Path(p) for p in inputs if Path(p).name == BANK_FILE]
    if isinstance(named, str):
        name = named
    elif "bank" not in summary and banks:
        name = banks[0].parent.name  # a summary of before the key: trust the provenance
    else:
        return None
    candidates = [b.parent / SUMMARY_FILE for b in banks if b.parent.name == name]
    candidates.append(Path(run_dir).resolve().parent.parent / "bank" / name / SUMMARY_FILE)
    looked = tuple(dict.fromkeys(candidates))
    return BankSummary(name, next((c for c in looked if c.is_file()), None), looked)


def _percent(value: Any) -> str:
    number = _number(value)
    return MISSING if number is None else f"{100.0 * number:+.2f}"


def frozen_test_blocks(bank: BankSummary | None) -> list[Block]:
    """The frozen-weight test of a bank as a table and its median, or one line saying why there is none.

    Parameters
    ----------
    bank : BankSummary or None
        From :func:`locate_bank_summary`.

    Returns
    -------
    list of Block
        The blocks under the "memory diagnostics" heading; never raises on a
        missing or malformed bank summary.
    """
    if bank is None:
        return [Paragraph("No task bank: the run names none (its method does not consolidate).")]
    if bank.path is None:
        where = ", ".join(f"`{p}`" for p in bank.looked)
        return [Paragraph(f"The summary of bank `{short(bank.name)}` was not found (looked for {where}).")]
    try:
        doc = json.loads(bank.path.read_text(encoding="utf-8"))
    except (OSError, UnicodeDecodeError, json.JSONDecodeError, RecursionError) as exc:
        return [Paragraph(f"Cannot read the summary of bank `{short(bank.name)}`, `{bank.path}`: {exc}.")]
    test = as_mapping(doc).get("frozen_test")
    if not isinstance(test, Mapping):
        return [Paragraph(f"The summary of bank `{short(bank.name)}` (`{bank.path}`) has no frozen_test.")]
    tasks = as_mapping(test.get("tasks"))
    if not tasks:
        return [
            Paragraph(
                f"The frozen_test of bank `{short(bank.name)}` (`{bank.path}`) holds no task (built with "
                "`bank.frozen_test=false`, or the bank has no obstacle encounter)."
            )
        ]
    rows = []
    for name, task in tasks.items():
        task = as_mapping(task)
        costs = (fmt(task.get(key)) for key in ("init", "bank_mean", "learning"))
        rows.append((short(name), *costs, _percent(task.get("mean_vs_init"))))
    median = _percent(test.get("median_mean_vs_init"))
    median = MISSING if median == MISSING else f"**{median} %**"
    return [
        Paragraph(
            f"Bank `{short(bank.name)}` (`{bank.path}`): the mean episode cost ∫ eᵀQe + ûᵀRû dt of each offline "
            "task with the initial critic frozen (init), the task's bank-mean critic frozen (bank mean) and "
            "Eq. 16 learning from the init (learning). Bank mean vs init = bank mean / init − 1: positive "
            "means remembering the task's weights costs more than the initial weights."
        ),
        Table(("task", "init", "bank mean", "learning", "bank mean vs init [%]"), tuple(rows)),
        Paragraph(f"Median bank mean vs init: {median}."),
    ]


# --------------------------------------------------------------------------- run report

# Shared with the comparison (alsl_cli.reports.compare), so both reports name these the same.
AVOIDANCE_NOTE = (
    "At the closest approach to each obstacle: the agent's lateral offset from the reference (> 0: left of "
    "the reference direction) and the side it passed on."
)
HJB_LAST_SECOND_LABEL = "δ_HJB: last-second HJB median"

# Every term the run report uses that needs a definition, defined here once: the report's "Terms" list is the
# only place they are explained (tables and the headline use the names alone).
TERMS: tuple[tuple[str, str], ...] = (
    ("collisions", "the number of time steps at which the agent's disk overlaps an obstacle (clearance < 0)."),
    ("clearance", "edge-to-edge distance in metres between the agent's disk and an obstacle's body; below 0 is "
                  "contact. Min clearance is its minimum over the run."),
    ("RMSE", "√(mean over time of ‖e‖²) of the tracking error e = x − x_d (agent position minus reference); max "
             "error is the largest ‖e‖."),
    ("e_HJB", "the HJB residual of the critic at the current state (Eq. 14): eᵀQe + h + Wᵀ∇φ F − ¼ Wᵀ∇φ D ∇φᵀ W; "
              "0 where the critic's value function solves the HJB equation. The headline gives the median "
              "|e_HJB| over the recorded run."),
    ("δ_HJB", "the median |e_HJB| over the last second of a task window, the paper's convergence criterion."),
    ("HJB converge time", "seconds after a task window's start at which the median |e_HJB| over the next 0.1 s "
                          "first falls below `method.hjb_threshold`; not reached if it never does."),
    ("control effort", "∫ ‖u‖² dt over the recorded run, u the applied control."),
    ("J", "the selection cost of a bank task for the current task window (Eq. 17): a weighted sum of the gap "
          "between the two critics' values, the Jensen-Shannon divergence of their weight distributions and "
          "the fairness term; the tasks of least J are selected and consolidated toward."),
    ("recalled same", "whether a task window that repeats an earlier encounter (the same family) selected the "
                      "bank task learned on that earlier occurrence (— when there was none)."),
    ("selection relevance", "the share of the selected bank tasks whose obstacle kind (dynamic or static) is "
                            "that of the window they were selected for."),
    ("filter infeasible steps", "steps where the CBF-QP safety filter had no feasible point and the unfiltered "
                                "control was applied."),
    ("lateral, side", "at the closest approach to an obstacle, the agent's offset from the reference across "
                      "the reference's direction (> 0: to its left), and the side it passed the obstacle on."),
    ("forgetting: own, final, ratio", "for each bank task, the residual ½ mean e_HJB² over the task's probe "
                                      "states of its own mean critic weights (own) and of the run's final "
                                      "weights (final), and final / own (ratio; 1: nothing forgotten, lower is "
                                      "better)."),
    ("real-time factor", "simulated time over the wall time of the time loop."),
)


def _yes_no(value: Any) -> str:
    return ("yes" if value else "no") if isinstance(value, bool) else MISSING


def _horizon(run: RunData) -> float | None:
    """The scenario horizon in seconds from the run's stored config, or None if it does not say."""
    try:
        cfg = yaml.safe_load(run.config_yaml) if run.config_yaml else None
    except yaml.YAMLError:
        return None
    return _number(as_mapping(as_mapping(cfg).get("scenario")).get("horizon"))


def _stop_text(run: RunData, status: str) -> str:
    """How an unfinished run ended: when, out of which horizon, and why when the summary says."""
    end = _time_label(float(run.t[-1]))
    horizon = _horizon(run)
    of = f" of {_time_label(horizon)} s" if horizon is not None else ""
    if status == "diverged":
        cause = as_mapping(run.summary.get("diverged")).get("cause")
        return f"diverged at t = {end} s{of}" + (f": {short(cause, 200)}" if isinstance(cause, str) else "")
    if status == "interrupted":
        return f"interrupted at t = {end} s{of}"
    return f"{short(status)} (unexpected status); the last sample is at t = {end} s{of}"


def _status_banner(run: RunData, status: str) -> list[Block]:
    if status == "complete":
        return []
    recorded = f"{_time_label(float(run.t[0]))}–{_time_label(float(run.t[-1]))} s"
    return [Note(f"**status: {short(status)}** — the run did not complete: every metric and figure covers only "
                 f"its recorded part, {recorded}.")]


def _hjb_median(run: RunData) -> float | None:
    magnitude = np.abs(run.e_hjb[np.isfinite(run.e_hjb)])
    return float(np.median(magnitude)) if magnitude.size else None


def _code(text: Any) -> str:
    """A name from the data as an inline code span (cut to NAME_LIMIT; a backtick would end the span)."""
    return f"`{short(text).replace('`', chr(39))}`"


def _collision_fact(run: RunData) -> Fact:
    count = run.summary.get("collisions")
    steps = _number(count)
    if steps is None or steps <= 0:
        return Fact("collisions", "0 steps in contact" if steps == 0 else fmt(count))
    per = as_mapping(run.summary.get("collisions_per_obstacle"))
    which = [f"{short(ob.name)} {fmt(per.get(ob.name))}" for ob in run.obstacles if _number(per.get(ob.name))]
    contact = np.flatnonzero(np.any(run.clearance < 0, axis=1))
    first = f", first at t = {_time_label(float(run.t[contact[0]]))} s" if contact.size else ""
    return Fact("collisions", f"{fmt(count)} steps in contact" + (f" ({', '.join(which)})" if which else "")
                + first, alert=True)


def _clearance_fact(run: RunData) -> Fact:
    if not run.obstacles:
        return Fact("min clearance", "no obstacles")
    mins = as_mapping(run.summary.get("min_clearance"))
    known = [(value, ob.name) for ob in run.obstacles if (value := _number(mins.get(ob.name))) is not None]
    if not known:
        return Fact("min clearance", MISSING)
    low, name = min(known)
    others = [f"{short(n)} {fmt(v)} m" for v, n in known if n != name]
    text = f"{fmt(low)} m to {short(name)}" + (f" (others: {', '.join(others)})" if others else "")
    return Fact("min clearance", text, alert=low < 0)


def _hjb_fact(run: RunData) -> str:
    tasks = [as_mapping(task) for task in as_list(run.summary.get("tasks"))]
    text = f"median |e_HJB| {fmt(_hjb_median(run))} over the recorded run"
    if tasks:
        reached = sum(_number(task.get("hjb_converge_time")) is not None for task in tasks)
        text += f"; HJB converge time reached in {reached} of {len(tasks)} task windows"
    return text


def _provenance_facts(run: RunData) -> list[Fact]:
    a = run.attrs
    overrides = [o for o in as_list(a.get("overrides")) if isinstance(o, str)]
    shown = " ".join(_code(o) for o in overrides) if overrides else "none (the stage's defaults)"
    sha = a.get("git_sha")
    code = f"git {_code(sha)}" if isinstance(sha, str) else f"git {MISSING}"
    if a.get("git_dirty") is True:
        code += " (dirty: uncommitted changes)"
    code += f" · alsl {_code(a.get('alsl_version', MISSING))}"
    facts = [Fact("overrides", shown), Fact("code", code)]
    if isinstance(a.get("created_utc"), str):
        facts.append(Fact("written", short(a["created_utc"])))
    return facts


def _headline(run: RunData, status: str) -> Facts:
    """What a reader looks for first: how the run ended, whether it was safe, how well it tracked and learned,
    and exactly what was run (the overrides, the commit, the version)."""
    s = run.summary
    bank = s.get("bank")
    what = (f"scenario {_code(run.attrs['scenario'])} · method {_code(run.attrs['method'])} · seed "
            f"{short(fmt(run.attrs['seed']))}" + (f" · bank {_code(bank)}" if isinstance(bank, str) else ""))
    recorded = (f"{_time_label(float(run.t[-1] - run.t[0]))} s recorded ({run.t.shape[0]} samples, dt = "
                f"{fmt(run.attrs['dt'])} s)")
    return Facts(
        (
            Fact("status", "complete" if status == "complete" else _stop_text(run, status),
                 alert=status != "complete"),
            Fact("run", what),
            Fact("duration", recorded),
            _collision_fact(run),
            _clearance_fact(run),
            Fact("RMSE", f"{fmt(s.get('rmse'))} m (max error {fmt(s.get('max_error'))} m)"),
            Fact("HJB", _hjb_fact(run)),
            *_provenance_facts(run),
        )
    )


def _metrics_table(run: RunData) -> Table:
    s = run.summary
    timing = as_mapping(s.get("timing"))
    rows = [
        ("collisions [steps]", fmt(s.get("collisions"))),
        ("RMSE [m]", fmt(s.get("rmse"))),
        ("max error [m]", fmt(s.get("max_error"))),
        ("control effort", fmt(s.get("control_effort"))),
        ("median |e_HJB|", fmt(_hjb_median(run))),
        ("selection relevance", fmt(s.get("selection_relevance"))),
        ("filter infeasible steps", fmt(s.get("filter_infeasible_steps"))),
        ("wall time [s]", fmt(timing.get("wall_s"))),
        (
            "step time median / p99 [µs]",
            f"{fmt(timing.get('step_us_median'), 2)} / {fmt(timing.get('step_us_p99'), 2)}",
        ),
        ("real-time factor", fmt(timing.get("realtime_factor"))),
    ]
    return Table(("metric", "value"), tuple(rows))


def _obstacle_table(run: RunData) -> Table | Paragraph:
    """Per obstacle of run.h5: its minimum clearance and steps in contact, and its closest approach from
    summary.json's ``avoidance`` (older summaries: —)."""
    if not run.obstacles:
        return Paragraph("The run has no obstacles.")
    s = run.summary
    mins, contact = as_mapping(s.get("min_clearance")), as_mapping(s.get("collisions_per_obstacle"))
    avoidance = as_mapping(s.get("avoidance"))
    rows = []
    for ob in run.obstacles:
        approach = as_mapping(avoidance.get(ob.name))
        rows.append((short(ob.name), short(ob.kind), fmt(mins.get(ob.name)), fmt(contact.get(ob.name)),
                     *(short(fmt(approach.get(key))) for key in ("t", "lateral", "side"))))
    header = ("obstacle", "kind", "min clearance [m]", "collisions [steps]", "closest approach at [s]",
              "lateral [m]", "side")
    return Table(header, tuple(rows))


def _task_table(run: RunData) -> Table | Paragraph:
    tasks = [as_mapping(task) for task in as_list(run.summary.get("tasks"))]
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
        "HJB converge time [s]",
        "recalled same",
        "selected (J)",
    )
    rows = []
    for i, task in enumerate(tasks, start=1):
        converge = task.get("hjb_converge_time")
        selected = as_list(task.get("selected"))
        costs = as_list(task.get("selection_cost"))
        rows.append(
            (
                f"{i:02d}",
                short(task.get("obstacle", MISSING)),
                short(task.get("kind", MISSING)),
                f"{fmt(task.get('start'))} – {fmt(task.get('end'))}",
                fmt(task.get("rmse")),
                fmt(task.get("hjb_median")),
                fmt(task.get("hjb_last_second_median")),
                "not reached" if converge is None else fmt(converge),
                _yes_no(task.get("recalled_same")),
                _selection_text(selected, costs) if len(selected) == len(costs) else ", ".join(map(short, selected)),
            )
        )
    return Table(header, tuple(rows))


_FORGETTING_MEDIANS = {"median_ratio_offline": "offline bank tasks", "median_ratio_online": "this run's tasks"}


def _forgetting_blocks(run: RunData) -> list[Block]:
    """summary.json's ``forgetting`` as one table, a row per bank task (own, final, ratio), and its medians."""
    forgetting = run.summary.get("forgetting")
    if forgetting is None:
        return [Paragraph("Not measured: there was no task bank to measure it on, or the run's final critic "
                          "weights are not finite.")]
    if not isinstance(forgetting, Mapping):
        return [Paragraph(f"summary.json's forgetting is {short(fmt(forgetting))}, not a table of tasks.")]
    rows = []
    for name, task in as_mapping(forgetting.get("tasks")).items():
        task = as_mapping(task)
        online = task.get("online")
        learned = ("this run" if online else "offline bank") if isinstance(online, bool) else MISSING
        rows.append((short(name), learned, *(fmt(task.get(key)) for key in ("own", "final", "ratio"))))
    blocks: list[Block] = [
        Table(("task", "learned in", "own", "final", "ratio (final / own)"), tuple(rows)) if rows
        else Paragraph("No bank task to measure forgetting on.")
    ]
    medians = [f"{short(_FORGETTING_MEDIANS.get(key, key))} {fmt(value)}" for key, value in forgetting.items()
               if key != "tasks" and not isinstance(value, Mapping | list)]
    if medians:
        blocks.append(Paragraph(f"Median ratio: {'; '.join(medians)}."))
    return blocks


def _terms_blocks() -> list[Block]:
    return [Heading("Terms"), Bullets(tuple(f"**{term}**: {definition}" for term, definition in TERMS))]


def _run_blocks(run: RunData) -> list[Block]:
    """The run report as document blocks (rendered to report.md and report.html): the headline, the figures,
    the tables, the terms."""
    status = str(run.attrs["status"])
    blocks: list[Block] = [Heading(f"Run report: {short(run.name)}", 1), *_status_banner(run, status)]
    summary_status = run.summary.get("status")
    if summary_status is not None and summary_status != status:
        blocks.append(
            Note(f"**warning:** summary.json says status {short(repr(summary_status))}, run.h5 says "
                 f"{short(repr(status))}.")
        )
    blocks += [
        _headline(run, status),
        Heading("Figures"),
        Image(FIGURES["snapshots"], "Fig. 1: snapshots of the agent, reference and obstacles"),
        Image(FIGURES["tracking_error"], "Fig. 2: tracking error"),
        Image(FIGURES["hjb_error"], "Fig. 3: HJB residual |e_HJB|"),
        Image(FIGURES["timeline"], "Task windows and the bank tasks selected for each"),
        Image(FIGURES["clearance"], "Clearance to obstacles"),
        Heading("Metrics"),
        _metrics_table(run),
        Heading("Obstacles"),
        _obstacle_table(run),
        Heading("Tasks and selections"),
        _task_table(run),
        Heading("Forgetting"),
        *_forgetting_blocks(run),
        Heading(MEMORY_HEADING),
        *frozen_test_blocks(locate_bank_summary(run.path, run.summary, as_mapping(run.attrs.get("inputs")))),
        *_terms_blocks(),
    ]
    return blocks


def write_report(run_dir: Path, out_dir: Path, status: str | None = None) -> Path:
    """Render every figure of one run and a report linking (markdown) or embedding (html) them.

    Writes ``fig1_snapshots.png``, ``fig2_tracking_error.png``,
    ``fig3_hjb_error.png``, ``timeline.png``, ``clearance.png``,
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
    with report_folder(out_dir) as build:
        plot_snapshots(run, build / FIGURES["snapshots"])
        plot_tracking_error(run, build / FIGURES["tracking_error"])
        plot_hjb_error(run, build / FIGURES["hjb_error"])
        plot_timeline(run, build / FIGURES["timeline"])
        plot_clearance(run, build / FIGURES["clearance"])
        md = write_documents(blocks, f"Run report: {short(run.name)}", build, "report")
    return Path(out_dir) / md.name
