"""The comparison's figures: every run's path over its scenario, the tracking-error norms and the clearance to the
nearest obstacle, one line per run (a :class:`Curve`), one panel per scenario."""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import matplotlib.pyplot as plt
import numpy as np
from matplotlib.figure import Figure

from alsl_cli.pipeline.names import Run
from alsl_cli.reports.rundata import RunData
from alsl_cli.reports.style import (
    REFERENCE_COLOUR,
    literal,
    obstacle_colours,
    obstacle_patch,
    save_figure,
    scene_limits,
)

__all__ = ["COMPARE_FIGURES", "Curve", "write_figures"]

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
        groups.setdefault(str(curve.run.attrs[Run.SCENARIO]), []).append(curve)
    return groups


def _trajectories_figure(curves: Sequence[Curve]) -> Figure:
    """Agent paths of several runs in the x-y plane over the reference and obstacles, one panel per scenario."""
    groups = _by_scenario(curves)
    n = max(len(groups), 1)
    fig, axes = plt.subplots(1, n, figsize=(8.0 * n, 6.0), squeeze=False)
    for ax, (scenario, group) in zip(axes.flat, groups.items(), strict=False):
        scene = group[0].run  # the reference and obstacles are the scenario's, the same in every run
        colours = obstacle_colours(scene)
        # Above the agents' paths: a method that tracks well would hide it.
        ax.plot(
            scene.p_d[:, 0],
            scene.p_d[:, 1],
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
                    ob.position[:, 0], ob.position[:, 1], ":", color=colour, lw=1.0, label=f"{literal(ob.name)} path"
                )
                ax.add_patch(obstacle_patch(ob, ob.position[0], "none", edgecolor=colour, lw=1.0))
            else:
                ax.add_patch(
                    obstacle_patch(
                        ob, ob.position[0], colour, edgecolor="k", lw=0.6, alpha=0.8, label=literal(ob.name)
                    )
                )
        for curve in group:
            ax.plot(
                curve.run.p[:, 0],
                curve.run.p[:, 1],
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
        ax.set_title(f"{literal(scenario)}: trajectories (dynamic obstacles hollow at t = 0)", loc="left")
        # Outside the axes: a legend inside would cover some path, wherever it goes.
        ax.legend(loc="upper left", bbox_to_anchor=(1.01, 1.0), fontsize=8)
    fig.tight_layout()
    return fig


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
        ax.set_title(f"{literal(scenario)}: {title}", loc="left")
        ax.legend(loc="upper left", bbox_to_anchor=(1.01, 1.0), fontsize=8)
    fig.tight_layout()
    return fig


def _error_norm(run: RunData) -> np.ndarray:
    return np.linalg.norm(run.e_p, axis=1)


def _nearest_clearance(run: RunData) -> np.ndarray:
    """Clearance to the nearest obstacle per sample; NaN where no obstacle has a value (or there is none)."""
    c = np.min(np.where(np.isnan(run.clearance), np.inf, run.clearance), axis=1, initial=np.inf)
    return np.where(c == np.inf, np.nan, c)


def write_figures(curves: Sequence[Curve], folder: Path) -> list[Path]:
    """Write the comparison's figures into `folder`, named as :data:`COMPARE_FIGURES` says; returns their paths.

    The trajectories of every curve over the reference and obstacles of its scenario's first run, the
    tracking-error norm ``||e||`` and the clearance to the nearest obstacle (contact line at 0 m) over time: one
    line per run, one panel per scenario.
    """
    figures = {
        "trajectories": _trajectories_figure(curves),
        "error_norm": _time_series_figure(curves, _error_norm, r"$\|e\|$ [m]", "tracking error norm", False),
        "nearest_clearance": _time_series_figure(curves, _nearest_clearance, "clearance [m]",
                                                 "clearance to the nearest obstacle", True),
    }
    return [save_figure(fig, Path(folder) / COMPARE_FIGURES[name]) for name, fig in figures.items()]
