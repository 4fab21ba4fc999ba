"""`alsl build-task-bank`: fit each task's weight distribution and Fisher diagonal (config group: bank)."""

import hydra
from omegaconf import DictConfig

from alsl_cli.pipeline.config import BankConfig
from alsl_cli.pipeline.stages import build_task_bank

from . import CONF_DIR, log, progress_bar, run_stage


def _body(cfg: BankConfig, overrides, config_yaml):
    with progress_bar(cfg.progress, f"build-task-bank {cfg.bank.name}") as bar:
        path = build_task_bank(cfg, overrides, config_yaml, bar)
    log.info("wrote %s", path)
    print(f"build-task-bank {cfg.bank.name}: {len(cfg.bank.tasks)} tasks, wrote {path}")
    return str(path)


@hydra.main(version_base="1.3", config_path=CONF_DIR, config_name="build_task_bank")
def main(cfg: DictConfig):
    return run_stage("build-task-bank", cfg, BankConfig, _body)
