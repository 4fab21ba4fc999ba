"""`alsl offline-train`: train one task offline (config groups: plant, cost, task)."""

import hydra
from omegaconf import DictConfig

from ..config import OfflineConfig
from ..stages import offline_train
from . import CONF_DIR, run_stage, run_with_progress


def _body(cfg: OfflineConfig, overrides, config_yaml):
    return run_with_progress("offline-train", cfg, cfg.task.name, offline_train, overrides, config_yaml, "")


@hydra.main(version_base="1.3", config_path=CONF_DIR, config_name="offline_train")
def main(cfg: DictConfig):
    return run_stage("offline-train", cfg, OfflineConfig, _body)
