"""Finding the online runs under a folder and reading them into :class:`RunEntry` objects, grouped by config.

A Hydra multirun folder (``<store.root>/multirun/<sweep>/``) holds a job folder per run: the job writes its
``run.h5`` and ``summary.json`` there. So runs are found two ways (:func:`find_runs`): every ``summary.json``
under the folder (not a bank's), and every online-run job's ``.hydra/config.yaml``. The second way also finds
jobs that crashed before writing a summary, so they are listed as not included instead of vanishing, and the same
folder works whether it is a multirun folder, ``<store.root>/online`` or the store root itself. Runs of one
(scenario, method) whose configs differ are told apart by the keys that differ (:func:`config_groups`), repeats
of one config and seed are counted once (:func:`drop_repeats`), and each distinct bank the runs used is located
once (:func:`bank_summaries`).
"""

from __future__ import annotations

import json
import os
from collections.abc import Iterable, Sequence
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

from alsl_cli.pipeline.configdiff import experiment
from alsl_cli.pipeline.errors import ArtifactError
from alsl_cli.pipeline.names import BANK_FILE, HYDRA_CONFIG, HYDRA_DIR, SUMMARY_FILE
from alsl_cli.pipeline.summary import RunSummary, read_run_summary
from alsl_cli.pipeline.yaml_guard import load_file
from alsl_cli.reports.document import MISSING
from alsl_cli.reports.rundata import BankSummary, locate_bank_summary, read_inputs

__all__ = ["Issue", "RunEntry", "INPUTS_KEY", "MAX_RUNS", "MAX_ENTRIES", "find_jobs", "find_runs", "load_entries",
           "config_groups", "drop_repeats", "bank_summaries"]

# What one comparison or sweep report reads, at most: MAX_RUNS run and job folders (a sweep of 10 methods x 10
# scenarios x 20 seeds; each is a summary.json and a job record parsed, about a millisecond each when well formed,
# and the table bootstraps each row) found among MAX_ENTRIES files and folders under the folder given (a store of
# 2,000 runs holds about 20,000). Past either the report stops with one line (exit 3) naming the folder, instead
# of reading for minutes.
MAX_RUNS = 2000
MAX_ENTRIES = 200_000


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
    """One run of a comparison: its folder, its ``summary.json`` and, in a sweep, the values of the config keys
    that split its (scenario, method) further (:func:`config_groups`)."""

    path: Path
    summary: RunSummary
    group: tuple[str, ...] = ()

    @property
    def scenario(self) -> str:
        """The run's scenario (``—`` when its summary does not say)."""
        return MISSING if self.summary.scenario is None else self.summary.scenario

    @property
    def method(self) -> str:
        """The run's method (``—`` when its summary does not say)."""
        return MISSING if self.summary.method is None else self.summary.method

    @property
    def status(self) -> str:
        """The run's status (``unknown`` when its summary does not say)."""
        return "unknown" if self.summary.status is None else self.summary.status

    @property
    def seed(self) -> int | None:
        """The run's seed, or None."""
        return self.summary.seed


def _job_run_dir(job: Path) -> Path | None:
    """The run folder of the online-run job of a Hydra sweep job folder (the job folder itself: a sweep job writes
    its run.h5 and summary.json there, so no two jobs share one); None for a job of another stage.
    """
    cfg = load_file(job / HYDRA_DIR / HYDRA_CONFIG)   # an ArtifactError if hostile (an alias bomb) or unreadable
    online = isinstance(cfg, dict) and "scenario" in cfg and isinstance(cfg.get("run"), dict)
    return job if online else None


def _records(folder: Path) -> tuple[list[Path], list[Path]]:
    """Every run's ``summary.json`` (not a bank's) and every job's ``.hydra/config.yaml`` under ``folder``, sorted.

    One walk (links to folders not followed), refused (ArtifactError) past :data:`MAX_ENTRIES` entries or
    :data:`MAX_RUNS` of the two.
    """
    summaries, configs, seen = [], [], 0
    for root, dirs, files in os.walk(folder):
        seen += len(dirs) + len(files)
        if seen > MAX_ENTRIES:
            raise ArtifactError(f"{folder} holds more than {MAX_ENTRIES} files and folders (the most a comparison "
                                "or sweep report looks through): give it a sweep folder or <store.root>/online")
        here = Path(root)
        if SUMMARY_FILE in files and BANK_FILE not in files:   # a bank's summary.json (beside its bank.h5) is no run's
            summaries.append(here / SUMMARY_FILE)
        if here.name == HYDRA_DIR and HYDRA_CONFIG in files:
            configs.append(here / HYDRA_CONFIG)
        if len(summaries) + len(configs) > 2 * MAX_RUNS:   # a run of a sweep job has both
            break
    runs = {p.parent.resolve() for p in summaries} | {p.parent.parent.resolve() for p in configs}
    if len(runs) > MAX_RUNS:
        raise ArtifactError(f"{folder} holds more than {MAX_RUNS} runs and sweep jobs (the most one comparison or "
                            "sweep report reads): give it one sweep's folder or <store.root>/online, or a folder "
                            "of fewer runs")
    return sorted(summaries), sorted(configs)


def find_jobs(folder: Path) -> tuple[list[tuple[Path, Path]], list[Issue]]:
    """Every online-run job folder under ``folder`` (one holding ``.hydra/config.yaml``) and its run folder.

    Parameters
    ----------
    folder : Path
        Folder to search recursively, e.g. a Hydra multirun folder.

    Returns
    -------
    jobs : list of (Path, Path)
        (job folder, run folder it writes, see :func:`_job_run_dir`), sorted by job folder; jobs of
        other stages are left out.
    issues : list of Issue
        Job folders whose ``.hydra/config.yaml`` cannot be read (not included).

    Raises
    ------
    alsl_cli.pipeline.errors.ArtifactError
        Past :data:`MAX_ENTRIES` files and folders or :data:`MAX_RUNS` runs and jobs under ``folder``.
    """
    return _jobs(_records(Path(folder))[1])


def _jobs(configs: Iterable[Path]) -> tuple[list[tuple[Path, Path]], list[Issue]]:
    jobs, issues = [], []
    for config in configs:
        job = config.parent.parent
        try:
            run_dir = _job_run_dir(job)
        except ArtifactError as exc:
            issues.append(Issue(job, "no", str(exc)))
            continue
        if run_dir is not None:
            jobs.append((job, run_dir))
    return jobs, issues


def find_runs(folder: Path) -> tuple[list[Path], list[Issue]]:
    """Every online run folder under ``folder``, and the job folders whose config cannot be read.

    A run folder is found by its ``summary.json`` or, in a Hydra multirun
    folder, as an online-run job folder (see :func:`_job_run_dir`); such a
    run may lack its ``summary.json`` (the job failed or crashed), and is
    still returned so the comparison lists it.

    Parameters
    ----------
    folder : Path
        Folder to search recursively.

    Returns
    -------
    runs : list of Path
        Run folders, sorted.
    issues : list of Issue
        Job folders whose ``.hydra/config.yaml`` cannot be read.

    Raises
    ------
    alsl_cli.pipeline.errors.ArtifactError
        If ``folder`` is not a folder, or holds more than :data:`MAX_ENTRIES` files and folders or :data:`MAX_RUNS`
        runs and jobs.
    """
    folder = Path(folder)
    if not folder.is_dir():
        raise ArtifactError(f"{folder} does not exist or is not a folder")
    summaries, configs = _records(folder)
    runs: dict[Path, Path] = {}  # resolved -> as found
    for summary in summaries:
        runs.setdefault(summary.parent.resolve(), summary.parent)
    found, issues = _jobs(configs)
    for _, run_dir in found:
        runs.setdefault(run_dir.resolve(), run_dir)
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
            entry = RunEntry(Path(run_dir), read_run_summary(Path(run_dir)))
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


def _value_text(value: Any) -> str:
    return json.dumps(value) if isinstance(value, list | dict) else str(value)


INPUTS_KEY = "inputs"   # the group column of the bank (and other artifacts) a run read, by digest


def _experiment(summary: RunSummary) -> dict | None:
    """The run's flattened config without what does not change its numbers, plus the digests of what it read."""
    if summary.config is None:
        return None
    flat = experiment(summary.config)
    if summary.input_sha256 is not None:
        flat[INPUTS_KEY] = " ".join(d[:8] for d in summary.input_sha256) or "none"
    return flat


def drop_repeats(entries: Sequence[RunEntry]) -> tuple[list[RunEntry], list[tuple[RunEntry, RunEntry]]]:
    """The entries with every repeat of a complete run left out, and (repeat, the run it repeats).

    A repeat is a complete run with the same scenario, method, group values (:func:`config_groups`: the same
    config) and seed as an earlier one (by folder): a copy, or a re-run of one config and seed, whose numbers
    are that run's again; counted as another seed it would narrow the interval for nothing.
    """
    first: dict[tuple, RunEntry] = {}
    kept, repeats = [], []
    for e in sorted(entries, key=lambda e: str(e.path)):
        key = (e.scenario, e.method, e.group, str(e.seed))
        if e.status == "complete" and key in first:
            repeats.append((e, first[key]))
            continue
        if e.status == "complete":
            first[key] = e
        kept.append(e)
    return kept, repeats


def config_groups(entries: Sequence[RunEntry]) -> tuple[tuple[str, ...], list[RunEntry]]:
    """The config keys that split runs of one (scenario, method) into configurations, and the entries with their
    values as :attr:`RunEntry.group`.

    A key is a group key when two runs of the same scenario and method hold different values of it in their
    resolved config (summary ``config``; the seed and keys that change nothing computed,
    :data:`alsl_cli.pipeline.configdiff.NOT_EXPERIMENT`, left out), so runs of different configs never pool as if they
    were seeds of one. A run whose summary holds no config (written before alsl recorded it) takes no part in
    finding the keys and shows ``—`` for each.

    Returns
    -------
    keys : tuple of str
        Dotted config keys, in the order the runs' configs name them.
    entries : list of RunEntry
        The entries, in order, with ``group`` set to the text of their values of ``keys``.
    """
    flat = [_experiment(e.summary) for e in entries]
    rows: dict[tuple[str, str], list[dict]] = {}
    for e, f in zip(entries, flat, strict=True):
        if f is not None:
            rows.setdefault((e.scenario, e.method), []).append(f)
    keys: dict[str, None] = {}
    for configs in rows.values():
        for k in dict.fromkeys(k for f in configs for k in f):
            if len({_value_text(f.get(k, MISSING)) for f in configs}) > 1:
                keys.setdefault(k)
    out = tuple(keys)
    grouped = [
        replace(e, group=tuple(MISSING if f is None else _value_text(f.get(k, MISSING)) for k in out))
        for e, f in zip(entries, flat, strict=True)
    ]
    return out, grouped



def bank_summaries(entries: Iterable[RunEntry]) -> list[BankSummary]:
    """Each distinct task bank the runs used, located once.

    Runs of one store root that name the same bank share it, so ``run.h5`` is
    read once per (store, bank) for its provenance (see
    :func:`alsl_cli.reports.rundata.locate_bank_summary`); banks are told apart by the
    summary found or, when none is, by name and the places looked.

    Parameters
    ----------
    entries : iterable of RunEntry
        The runs, e.g. from :func:`load_entries`.

    Returns
    -------
    list of BankSummary
        In the order the runs first name them; runs without a bank add none.
    """
    firsts: dict[tuple[str, Path], RunEntry] = {}
    for entry in entries:
        named = entry.summary.bank
        if named is None and entry.summary.bank_recorded:
            continue  # the method loads no bank
        # A run whose summary names no bank names it only in its run.h5: a group of its own.
        store = entry.path.resolve().parent.parent if named is not None else entry.path.resolve()
        firsts.setdefault((str(named), store), entry)
    banks: dict[Any, BankSummary] = {}
    for entry in firsts.values():
        bank = locate_bank_summary(entry.path, entry.summary, read_inputs(entry.path))
        if bank is not None:
            banks.setdefault(bank.path.resolve() if bank.path else (bank.name, bank.looked), bank)
    return list(banks.values())

