"""The jobs of a Hydra sweep (`alsl <stage> -m ...`) and how each ended, read from their folders.

Every sweep job leaves :data:`alsl_cli.pipeline.artifacts.JOB_MARKER` in its job folder when it ends (`complete`,
`diverged`, `interrupted`, `failed` with the error, `collided`: a complete run that touched an obstacle with
run.fail_on_collision=true, or `never started`: a signal had stopped the sweep before it); a job without one was
killed (SIGKILL, a scheduler's time limit) or is still running. The command that launched the sweep counts them
(:func:`outcomes`) and says, in one line, how many did not complete (:func:`verdict`); `report sweep=` lists them
one by one.
"""

from __future__ import annotations

import json
import math
import os
from collections import Counter
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

from alsl_cli.pipeline.errors import ArtifactError
from alsl_cli.pipeline.fs_errors import read_regular
from alsl_cli.pipeline.names import (
    HYDRA_CONFIG,
    HYDRA_DIR,
    HYDRA_OVERRIDES,
    JOB_MARKER,
    MULTIRUN_FILE,
    Marker,
)
from alsl_cli.pipeline.yaml_guard import load_file

__all__ = ["COMPLETE", "FAILED", "COLLIDED", "NO_OUTCOME", "NEVER_STARTED", "Outcome", "mtime", "read_marker", "read_overrides", "varying", "job_folders",
           "expected_jobs", "outcomes", "verdict"]

COMPLETE, FAILED, COLLIDED, NO_OUTCOME = "complete", "failed", "collided", "without an outcome"
# a job the sweep launched but never ran: it has no folder (the basic launcher stopped), or a marker saying so (a
# launcher's queue after Ctrl-C)
NEVER_STARTED = "never started"
MARKER_MAX_BYTES = 1 << 20   # a marker holds a command, a status and an error with its traceback: a few kB


@dataclass(frozen=True)
class Outcome:
    """How one sweep job ended.

    Attributes
    ----------
    path : Path
        The job folder.
    status : str
        ``complete``, ``diverged``, ``interrupted``, ``failed``, ``collided`` or ``without an outcome`` (no marker of
        this job: killed, or still running).
    detail : dict
        The marker's content (``command``, ``status``, ``error`` of a failed job, ``where`` it wrote).
    """

    path: Path
    status: str
    detail: dict


def mtime(path: Path) -> float | None:
    """The modification time of `path`, or None when it cannot be read."""
    try:
        return os.stat(path).st_mtime
    except OSError:
        return None


def read_marker(job: Path) -> dict | None:
    """The job's marker if it is this job's (written after its `.hydra/config.yaml`), else None.

    An unreadable marker reads as a failure saying so.
    """
    marker, since = job / JOB_MARKER, mtime(job / HYDRA_DIR / HYDRA_CONFIG)
    written = mtime(marker)
    if written is None or (since is not None and written < since):
        return None
    try:
        detail = json.loads(read_regular(marker, MARKER_MAX_BYTES).decode("utf-8"))
        if not isinstance(detail, dict) or not isinstance(detail.get(Marker.STATUS), str):
            raise ValueError("not an object with a status")
    except (OSError, ValueError, RecursionError) as exc:
        return {Marker.STATUS: FAILED, Marker.ERROR: f"its marker {marker} is unreadable ({type(exc).__name__}: {exc})"}
    return detail


def _split_override(text: str) -> tuple[str, str]:
    # An override reads [~|+|++]key[@package][=value]; a deletion without a value deletes.
    key, sep, value = str(text).partition("=")
    return key.lstrip("~+"), value if sep else "(deleted)"


def read_overrides(job: Path) -> tuple[tuple[str, str], ...]:
    """(key, value) of each override in the job's ``.hydra/overrides.yaml``, in order.

    Raises
    ------
    alsl_cli.pipeline.errors.ArtifactError
        If the file is missing or is not a YAML list.
    """
    path = Path(job) / HYDRA_DIR / HYDRA_OVERRIDES
    raw = load_file(path)
    if not isinstance(raw, list):
        raise ArtifactError(f"{path} must hold a list of overrides, got {type(raw).__name__}")
    return tuple(_split_override(o) for o in raw)


def varying(jobs: Sequence[Sequence[tuple[str, str]]]) -> tuple[tuple[str, ...], tuple[str, ...]]:
    """The override keys whose value differs between jobs, and the overrides the same in every job.

    Each job is a sequence of (key, value).

    A key some jobs lack differs (its value there is ``—``). Keys keep the order the jobs first name them.

    Returns
    -------
    varying : tuple of str
        Keys with more than one value, seed, scenario and method included.
    fixed : tuple of str
        ``key=value`` of the overrides every job has with the same value.
    """
    keys = list(dict.fromkeys(k for job in jobs for k, _ in job))
    values = {k: {dict(job).get(k, "—") for job in jobs} for k in keys}
    return (tuple(k for k in keys if len(values[k]) > 1),
            tuple(f"{k}={next(iter(values[k]))}" for k in keys if len(values[k]) == 1))


def job_folders(folder: Path, since: float | None = None) -> list[Path]:
    """The job folders under a sweep folder (each holds `.hydra/config.yaml`), sorted.

    With `since`, only those Hydra set up at or after it (a sweep into a reused folder is not mixed with an
    earlier one's jobs).
    """
    jobs = sorted(c.parent.parent for c in Path(folder).rglob(f"{HYDRA_DIR}/{HYDRA_CONFIG}"))
    if since is None:
        return jobs
    return [j for j in jobs if (mtime(j / HYDRA_DIR / HYDRA_CONFIG) or 0.0) >= since]


def expected_jobs(folder: Path) -> int | None:
    """Jobs the sweep launched, from its ``multirun.yaml``; None when unknown.

    As Hydra's basic sweeper counts them: the sweeper's params (e.g. from a conf/sweep preset) then the
    command line's overrides, a later one of a key replacing an earlier one, each sweep contributing its
    number of values.
    """
    from hydra.core.override_parser.overrides_parser import OverridesParser

    try:
        hydra = load_file(Path(folder) / MULTIRUN_FILE)["hydra"]
        params = [f"{k}={v}" for k, v in (hydra["sweeper"].get("params") or {}).items()]
        counts = {}
        for override in OverridesParser.create().parse_overrides(params + list(hydra["overrides"]["task"])):
            values = list(override.sweep_string_iterator()) if override.is_sweep_override() else [None]
            counts[override.get_key_element()] = len(values)
    except Exception:  # no multirun.yaml, an odd one, or glob()/interval sweeps that need the config loader
        return None
    return math.prod(counts.values())


def outcomes(folder: Path, since: float | None = None) -> list[Outcome]:
    """How each job under the sweep folder ended (see :func:`job_folders` for `since`)."""
    out = []
    for job in job_folders(folder, since):
        detail = read_marker(job)
        out.append(Outcome(job, NO_OUTCOME if detail is None else detail[Marker.STATUS], detail or {}))
    return out


def verdict(found: list[Outcome], expected: int | None) -> tuple[bool, str]:
    """(every job complete, one line), e.g. ``2 of 55 jobs failed, 1 diverged`` or ``55 of 55 jobs complete``.

    Jobs multirun.yaml counts but that have no folder are ``never started``.
    """
    total = max(len(found), expected or 0)
    counts = Counter(o.status for o in found)
    if total > len(found):
        counts[NEVER_STARTED] += total - len(found)
    bad = [(s, n) for s, n in sorted(counts.items()) if s != COMPLETE]
    if not bad:
        return True, f"{total} of {total} jobs complete"
    return False, f"{bad[0][1]} of {total} jobs {bad[0][0]}" + "".join(f", {n} {s}" for s, n in bad[1:])
