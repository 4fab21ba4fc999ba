"""The report of one offline task (``alsl report run=<store>/offline/<task>``): how its training went.

Reads ``task.h5`` and writes ``training.png`` (the HJB residual E = 1/2 mean e_HJB^2 at each checkpoint),
``report.md`` and the self-contained ``report.html`` (the output folder is replaced as a whole, see
:func:`alsl_cli.reports.document.report_folder`). A task whose training was interrupted or diverged is reported too,
flagged at the top as partial.
"""

from __future__ import annotations

from pathlib import Path

import matplotlib.pyplot as plt
import numpy as np

from alsl_cli.pipeline.artifacts import TASK_REPORT_REQUIRED, read_artifact, reading
from alsl_cli.pipeline.names import REPORT_STEM, STATUS, TASK_FILE, TASK_SCHEMA, Task
from alsl_cli.reports.document import (
    Bullets,
    Heading,
    Image,
    Note,
    Table,
    fmt,
    report_folder,
    short,
    write_documents,
)
from alsl_cli.reports.style import headless, save_figure

__all__ = ["TRAINING_FIGURE", "write_task_report"]

TRAINING_FIGURE = "training.png"


def _training_figure(residual: np.ndarray, at: np.ndarray | None, path: Path) -> Path:
    fig, ax = plt.subplots(figsize=(7, 3.5))
    x = at if at is not None and len(at) == len(residual) else np.arange(len(residual))
    if len(residual):
        ax.semilogy(x, np.maximum(residual, 1e-300), marker=".", lw=1)
    ax.set_xlabel("episode time of the checkpoint (s)" if at is not None else "evaluation")
    ax.set_ylabel("E = 1/2 mean e_HJB^2")
    ax.grid(True, which="both", alpha=0.3)
    return save_figure(fig, path)


def write_task_report(task_dir: Path, out_dir: Path) -> Path:
    """Render the training curve and a report of the task artifact in ``task_dir``; returns ``report.md``.

    Raises
    ------
    alsl_cli.pipeline.errors.ArtifactError
        If ``task.h5`` is missing or not a readable task artifact.
    """
    path = Path(task_dir) / TASK_FILE
    art = read_artifact(path, TASK_SCHEMA, required=TASK_REPORT_REQUIRED)
    with reading(path):
        residual, at, name, blocks = _blocks(task_dir, art)
    headless()
    with report_folder(out_dir) as build:
        _training_figure(residual, at, build / TRAINING_FIGURE)
        md = write_documents(blocks, f"Task report: {name}", build, REPORT_STEM)
    return Path(out_dir) / md.name


def _blocks(task_dir: Path, art):
    """The training curve (residual, checkpoint times or None), the task's shown name and the report's blocks."""
    a = art.attrs
    status = str(a.get(STATUS, "complete"))
    residual = np.asarray(art[Task.RESIDUAL], dtype=float)
    at = art.datasets.get(Task.CHECKPOINTS)
    at = None if at is None else np.asarray(at, dtype=float)
    name = short(a.get(Task.NAME, Path(task_dir).name))
    blocks = [Heading(f"Task report: {name}", 1)]
    if status != "complete":
        reached = f" at t = {fmt(a[Task.T_END])} s" if Task.T_END in a else ""
        blocks.append(Note(f"**status: {short(status)}** — training stopped early{reached}; the weights are those of "
                           "the last finished checkpoint and `build-task-bank` refuses this task until it is "
                           f"trained again (`alsl offline-train task={name} offline.resume=true`)."))
    blocks.append(Bullets(tuple(f"{key}: {short(fmt(a.get(key)))}" for key in
                                (Task.KIND, Task.METHOD, Task.PLANT, Task.BASIS, Task.STOP_REASON,
                                 Task.CONFIG_HASH) if key in a)
                          + (f"status: {short(status)}",)))
    names = art.datasets.get(Task.CRITIC_FEATURE_NAMES)
    W, W0 = art[Task.CRITIC_WEIGHTS], art[Task.CRITIC_INIT]
    samples = art.datasets.get(Task.CRITIC_SAMPLES)
    spread = np.std(samples, axis=0) if samples is not None and len(samples) > 1 else np.full(len(W), np.nan)
    labels = ([short(n) for n in names] if names is not None and len(names) == len(W)
              else [f"W[{i}]" for i in range(len(W))])
    blocks += [Heading("Critic weights"),
               Table(("feature", "init", "trained", "std over samples"),
                     tuple((lab, fmt(w0), fmt(w), fmt(s)) for lab, w0, w, s in zip(labels, W0, W, spread,
                                                                                    strict=True)))]
    if Task.MIN_CLEARANCE in art.datasets:
        clear, hits = art[Task.MIN_CLEARANCE], art.datasets.get(Task.COLLISIONS)
        closest = np.nanmin(clear) if np.isfinite(clear).any() else None
        contact = int(np.count_nonzero(hits)) if hits is not None else None
        blocks += [Heading("Training episodes"),
                   Bullets((f"episodes: {len(clear)}", f"min clearance: {fmt(closest)} m",
                            f"episodes with contact: {fmt(contact)}"))]
    blocks += [Heading("Training"),
               Bullets((f"checkpoints: {len(residual)}",
                        f"final E: {fmt(residual[-1]) if len(residual) else fmt(None)}")),
               Image(TRAINING_FIGURE, "HJB residual E over training")]
    return residual, at, name, blocks
