"""`alsl report run=<run dir>`: figures and report.md of an online run."""

from pathlib import Path

import hydra
from omegaconf import DictConfig

from ..config import ReportConfig
from ..errors import ConfigError
from ..report import write_report
from . import CONF_DIR, log, run_stage


def _body(cfg: ReportConfig, overrides, config_yaml):
    if not cfg.run:
        raise ConfigError("report needs run=<online run folder>, e.g. run=runs/online/uav3-alsl-s0")
    run_dir = Path(cfg.run)
    out = Path(cfg.out) if cfg.out else Path(cfg.store.root) / "reports" / run_dir.name
    path = write_report(run_dir, out)
    log.info("wrote %s", path)
    print(f"report: wrote {path}")
    return str(path)


@hydra.main(version_base="1.3", config_path=CONF_DIR, config_name="report")
def main(cfg: DictConfig):
    return run_stage("report", cfg, ReportConfig, _body)
