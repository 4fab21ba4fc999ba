"""`alsl offline-train`: train one task offline (config groups: plant, cost, task)."""

import hydra
from omegaconf import DictConfig

from ..config import OfflineConfig
from ..stages import offline_train
from . import CONF_DIR, log, progress_bar, run_stage


def _body(cfg: OfflineConfig, overrides, config_yaml):
    with progress_bar(cfg.progress, f"offline-train {cfg.task.name}") as bar:
        path = offline_train(cfg, overrides, config_yaml, bar)
    log.info("wrote %s", path)
    print(f"offline-train {cfg.task.name}: wrote {path}")
    return str(path)


@hydra.main(version_base="1.3", config_path=CONF_DIR, config_name="offline_train")
def main(cfg: DictConfig):
    return run_stage("offline-train", cfg, OfflineConfig, _body)
