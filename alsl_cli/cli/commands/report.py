"""`alsl report run=<run dir>` (figures, report.md and report.html of one online run, or the training report of
an offline task's folder),
`alsl report compare=<folder> [baseline=<method>]` (comparison.csv, comparison.md, report.html and figures of
every run under it; the paired-by-seed tables subtract `baseline`, default alsl) or
`alsl report sweep=<multirun folder>` (sweep.csv, sweep.md, report.html and a plot per metric, rows split by
the overrides that differ between the sweep's jobs; failed and unfinished jobs listed)."""

from pathlib import Path

import hydra
from omegaconf import DictConfig

from alsl_cli.pipeline.config import ReportConfig, run_source
from alsl_cli.pipeline.errors import ArtifactError
from alsl_cli.pipeline.names import (
    MULTIRUN,
    MULTIRUN_FILE,
    OFFLINE,
    ONLINE,
    REPORTS,
    RUN_FILE,
    TASK_FILE,
)
from alsl_cli.pipeline.summary import read_run_summary
from alsl_cli.reports.compare import write_comparison
from alsl_cli.reports.report import write_report
from alsl_cli.reports.sweep import write_sweep
from alsl_cli.reports.task_report import write_task_report

from . import CONF_DIR, log, run_stage


def _store(source: Path, root: str, overrides, folder_of_runs: bool = False) -> Path:
    """The store a report goes to: store.root when the command line gives it, else the store the source lives in,
    else store.root.

    The store a source lives in is the folder above its online/, offline/ or multirun/: `report
    run=/abs/store/online/x` writes /abs/store/reports/x wherever it is started, and so does a sweep job's
    /abs/store/multirun/online/<date>/<job>. A folder of runs (compare=, sweep=) may be such a folder itself
    (`compare=/abs/store/online`) or a store root (a folder holding online/ or multirun/). A sweep's job folder
    outside any store: the store its run recorded, when that was an absolute path.
    """
    if not any(o.split("=", 1)[0].lstrip("+") == "store.root" for o in overrides):
        here = source.resolve()
        for parent in ([here] if folder_of_runs else []) + list(here.parents):
            # a sweep's folder is <store>/multirun/online/<date>: its online/ is not the store's
            if parent.name == MULTIRUN or (parent.name in (ONLINE, OFFLINE) and parent.parent.name != MULTIRUN):
                return parent.parent
        if folder_of_runs and any((here / part).is_dir() for part in (ONLINE, MULTIRUN)):
            return here
        recorded = _recorded_store(source)
        if recorded is not None:
            return recorded
    return Path(root)


def _recorded_store(run_dir: Path) -> Path | None:
    try:
        # the summary as its run vouches for it: an edited one directs no report anywhere
        root = read_run_summary(run_dir).config["store"]["root"]
    except (ArtifactError, KeyError, TypeError):
        return None
    return Path(root) if Path(str(root)).is_absolute() else None


def _report_name(run_dir: Path) -> str:
    """A run's report folder name: its folder's, with its sweep's folder in front for a sweep job (two sweeps'
    job 000-uav3-alsl-s0 must not share one report)."""
    return f"{run_dir.parent.name}-{run_dir.name}" if (run_dir.parent / MULTIRUN_FILE).exists() else run_dir.name


def _body(cfg: ReportConfig, overrides, config_yaml):
    # which source was given, and that it is one, is checked by ReportConfig; sweep= reaches the config as
    # sweep_dir (the CLI renames it: Hydra reads sweep= as a conf/sweep choice)
    source = Path(cfg.compare or cfg.sweep_dir or run_source(cfg.run)[0])
    reports = _store(source, cfg.store.root, overrides, folder_of_runs=bool(cfg.compare or cfg.sweep_dir)) / REPORTS
    if cfg.compare:
        folder = Path(cfg.compare)
        out = Path(cfg.out) if cfg.out else reports / f"compare-{folder.resolve().name}"
        path = write_comparison(folder, out, baseline=cfg.baseline)
    elif cfg.sweep_dir:
        folder = Path(cfg.sweep_dir)
        name = folder.resolve().name
        out = Path(cfg.out) if cfg.out else reports / (name if name.startswith("sweep-") else f"sweep-{name}")
        path = write_sweep(folder, out)
    else:
        run_dir, status = run_source(cfg.run)
        name = _report_name(run_dir) if status is None else f"{_report_name(run_dir)}.{status}"
        out = Path(cfg.out) if cfg.out else reports / name
        # an offline task's folder holds task.h5 (and no run.h5): its training report
        is_task = status is None and (run_dir / TASK_FILE).exists() and not (run_dir / RUN_FILE).exists()
        path = write_task_report(run_dir, out) if is_task else write_report(run_dir, out, status)
    log.info("wrote %s", path)
    print(f"report: wrote {path}")
    return str(path)


@hydra.main(version_base="1.3", config_path=CONF_DIR, config_name="report")
def main(cfg: DictConfig):
    return run_stage("report", cfg, ReportConfig, _body)
