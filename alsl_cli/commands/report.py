"""`alsl report run=<run dir>` (figures, report.md and report.html of one online run) or
`alsl report compare=<folder> [baseline=<method>]` (comparison.csv, comparison.md, report.html and figures of
every run under it; the paired-by-seed tables subtract `baseline`, default alsl)."""

from pathlib import Path

import hydra
from omegaconf import DictConfig

from ..compare import write_comparison
from ..config import ReportConfig
from ..errors import ConfigError
from ..report import write_report
from . import CONF_DIR, log, run_stage


def _body(cfg: ReportConfig, overrides, config_yaml):
    if cfg.run and cfg.compare:
        raise ConfigError(f"report takes run=<online run folder> or compare=<folder of runs>, not both "
                          f"(got run={cfg.run} and compare={cfg.compare})")
    if cfg.baseline and not cfg.compare:
        raise ConfigError(f"baseline={cfg.baseline} pairs the runs of compare=<folder of runs>; "
                          "a single-run report has nothing to pair")
    if cfg.compare:
        folder = Path(cfg.compare)
        out = Path(cfg.out) if cfg.out else Path(cfg.store.root) / "reports" / f"compare-{folder.resolve().name}"
        path = write_comparison(folder, out, baseline=cfg.baseline)
    elif cfg.run:
        run_dir = Path(cfg.run)
        out = Path(cfg.out) if cfg.out else Path(cfg.store.root) / "reports" / run_dir.name
        path = write_report(run_dir, out)
    else:
        raise ConfigError("report needs run=<online run folder> or compare=<folder of runs>, e.g. "
                          "run=runs/online/uav3-alsl-s0 or compare=runs/multirun/online/<date>")
    log.info("wrote %s", path)
    print(f"report: wrote {path}")
    return str(path)


@hydra.main(version_base="1.3", config_path=CONF_DIR, config_name="report")
def main(cfg: DictConfig):
    return run_stage("report", cfg, ReportConfig, _body)
