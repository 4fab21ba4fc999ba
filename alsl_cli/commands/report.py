"""`alsl report run=<run dir>` (figures, report.md and report.html of one online run, or the training report of
an offline task's folder),
`alsl report compare=<folder> [baseline=<method>]` (comparison.csv, comparison.md, report.html and figures of
every run under it; the paired-by-seed tables subtract `baseline`, default alsl) or
`alsl report sweep=<multirun folder>` (sweep.csv, sweep.md, report.html and a plot per metric, rows split by
the overrides that differ between the sweep's jobs; failed and unfinished jobs listed)."""

from pathlib import Path

import hydra
from omegaconf import DictConfig

from ..compare import write_comparison
from ..config import ReportConfig
from ..errors import ConfigError
from ..report import RUN_FILE, write_report
from ..sweep import write_sweep
from ..task_report import TASK_FILE, write_task_report
from . import CONF_DIR, log, run_stage

_CHOICES = "run=<online run or offline task folder>, compare=<folder of runs> or sweep=<multirun folder>"


def _body(cfg: ReportConfig, overrides, config_yaml):
    # sweep= reaches the config as sweep_dir (the CLI renames it: Hydra reads sweep= as a conf/sweep choice)
    given = {key: value for key, value in (("run", cfg.run), ("compare", cfg.compare), ("sweep", cfg.sweep_dir))
             if value}
    if len(given) > 1:
        got = " and ".join(f"{key}={value}" for key, value in given.items())
        raise ConfigError(f"report takes one of {_CHOICES}, not {'both' if len(given) == 2 else 'all three'} "
                          f"(got {got})")
    if cfg.baseline and not cfg.compare:
        raise ConfigError(f"baseline={cfg.baseline} pairs the runs of compare=<folder of runs>; "
                          "a single-run or sweep report has nothing to pair")
    reports = Path(cfg.store.root) / "reports"
    if cfg.compare:
        folder = Path(cfg.compare)
        out = Path(cfg.out) if cfg.out else reports / f"compare-{folder.resolve().name}"
        path = write_comparison(folder, out, baseline=cfg.baseline)
    elif cfg.sweep_dir:
        folder = Path(cfg.sweep_dir)
        name = folder.resolve().name
        out = Path(cfg.out) if cfg.out else reports / (name if name.startswith("sweep-") else f"sweep-{name}")
        path = write_sweep(folder, out)
    elif cfg.run:
        run_dir = Path(cfg.run)
        if run_dir.is_file():   # e.g. run=<run>/run.h5: the folder is what a report reads (run.h5 and summary.json)
            raise ConfigError(f"run= takes a run folder (or an offline task's folder), not a file: got run={run_dir}; "
                              f"give its folder, run={run_dir.parent}")
        out = Path(cfg.out) if cfg.out else reports / run_dir.name
        # an offline task's folder holds task.h5 (and no run.h5): its training report
        is_task = (run_dir / TASK_FILE).exists() and not (run_dir / RUN_FILE).exists()
        path = write_task_report(run_dir, out) if is_task else write_report(run_dir, out)
    else:
        raise ConfigError(f"report needs {_CHOICES}, e.g. run=runs/online/uav3-alsl-s0, "
                          "compare=runs/multirun/online/<date> or sweep=runs/multirun/online/<date>")
    log.info("wrote %s", path)
    print(f"report: wrote {path}")
    return str(path)


@hydra.main(version_base="1.3", config_path=CONF_DIR, config_name="report")
def main(cfg: DictConfig):
    return run_stage("report", cfg, ReportConfig, _body)
