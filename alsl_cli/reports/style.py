"""The look shared by every report figure: the backend, resolution, colours, obstacle bodies and scene limits.

Figures are drawn headless (reports are written on servers and in CI): every report writer calls
:func:`headless` before it draws, so importing a report module chooses no backend.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import matplotlib
import matplotlib.pyplot as plt
import numpy as np
from matplotlib import patches
from matplotlib.figure import Figure

from alsl_cli.pipeline.names import Run
from alsl_cli.reports.document import NAME_LIMIT, short
from alsl_cli.reports.rundata import ObstacleTrack, RunData

__all__ = ["DPI", "AGENT_COLOUR", "REFERENCE_COLOUR", "STATIC_COLOUR", "DYNAMIC_COLOURS", "KIND_COLOURS",
           "headless", "literal", "save_figure", "obstacle_colours", "obstacle_patch", "scene_limits", "time_label"]

DPI = 120
AGENT_COLOUR = "tab:orange"
REFERENCE_COLOUR = "red"
STATIC_COLOUR = "grey"
# The paper draws UAV-1 magenta and UAV-2 green; further movers cycle through the rest.
DYNAMIC_COLOURS = ("magenta", "green", "tab:blue", "tab:purple", "tab:brown", "tab:cyan", "tab:olive")
KIND_COLOURS = {"dynamic": "tab:blue", "static": "tab:grey"}


def headless() -> None:
    """Draw with matplotlib's Agg backend (no display needed) and its own text layout (a matplotlibrc's
    ``text.usetex: True`` would hand every name to LaTeX); called by each report writer before it draws."""
    matplotlib.use("Agg")
    matplotlib.rcParams["text.usetex"] = False


def literal(text: Any, limit: int | None = NAME_LIMIT) -> str:
    """Text from the data (a run, scenario, method, obstacle or task name, an override value) as figure text that
    matplotlib draws as written: cut to ``limit`` characters (:func:`~alsl_cli.reports.document.short`; None:
    not cut) and every ``$`` escaped, so a name such as ``$\\frac^$`` is never read as mathtext (which would
    stop the report). The figures' own labels keep their mathtext. A name starting with ``_``, which a legend
    would leave out (matplotlib's mark of a hidden label), gets a zero-width space in front.
    """
    text = str(text) if limit is None else short(text, limit)
    return ("\u200b" + text if text.startswith("_") else text).replace("$", r"\$")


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


def obstacle_patch(ob: ObstacleTrack, centre: np.ndarray, colour: str, **kwargs: Any) -> patches.Patch:
    """The obstacle's body (its shape's outline) centred on ``centre``, to scale."""
    return patches.Polygon(np.asarray(centre) + ob.shape.outline(), closed=True, facecolor=colour, **kwargs)


def scene_limits(run: RunData) -> tuple[tuple[float, float], tuple[float, float]]:
    """Square-ish limits holding the reference, the agent and every obstacle over the whole run."""
    lo, hi = [], []
    for pts, pad in [(run.p_d, 0.0), (run.p, float(run.attrs[Run.AGENT_RADIUS]))]:
        lo.append(pts - pad)
        hi.append(pts + pad)
    for ob in run.obstacles:
        half = ob.shape.half_extent()
        lo.append(ob.position - half)
        hi.append(ob.position + half)
    lo_all, hi_all = np.concatenate(lo), np.concatenate(hi)
    lo_xy = np.nanmin(np.where(np.isfinite(lo_all), lo_all, np.nan), axis=0)
    hi_xy = np.nanmax(np.where(np.isfinite(hi_all), hi_all, np.nan), axis=0)
    margin = 0.05 * float(np.max(hi_xy - lo_xy)) or 1.0
    return (lo_xy[0] - margin, hi_xy[0] + margin), (lo_xy[1] - margin, hi_xy[1] + margin)


def time_label(seconds: float) -> str:
    """A time in seconds as figures and reports show it (two decimals at most, no trailing zeros)."""
    return f"{round(seconds, 2):g}"
