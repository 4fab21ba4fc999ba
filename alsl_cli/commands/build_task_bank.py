"""`alsl build-task-bank`: fit each task's weight distribution and Fisher diagonal (config group: bank)."""

import hydra
from omegaconf import DictConfig

from ..config import BankConfig
from ..stages import build_task_bank
from . import CONF_DIR, run_stage, run_with_progress


def _body(cfg: BankConfig, overrides, config_yaml):
    return run_with_progress("build-task-bank", cfg, cfg.bank.name, build_task_bank, overrides, config_yaml,
                             f"{len(cfg.bank.tasks)} tasks, ")


@hydra.main(version_base="1.3", config_path=CONF_DIR, config_name="build_task_bank")
def main(cfg: DictConfig):
    return run_stage("build-task-bank", cfg, BankConfig, _body)
