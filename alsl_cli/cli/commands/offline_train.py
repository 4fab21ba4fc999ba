"""`alsl offline-train`: train one task offline (config groups: plant, cost, task)."""

import hydra
from omegaconf import DictConfig

from alsl_cli.pipeline.config import OfflineConfig
from alsl_cli.pipeline.stages import finished_task, offline_train

from . import CONF_DIR, end_of_run, engine_note, log, progress_bar, run_stage


def _body(cfg: OfflineConfig, overrides, config_yaml):
    label = f"offline-train {cfg.task.name}"
    if cfg.offline.resume:
        kept, why = finished_task(cfg)
        if kept is not None:
            print(f"{label}: skipped, {why}: {kept}")
            return str(kept)
        log.info("%s: training (%s)", label, why)
    engine_note("offline-train", cfg.offline.engine, cfg.plant.instance)
    with progress_bar(cfg.progress, label) as bar:
        out = offline_train(cfg, overrides, config_yaml, bar)
    log.info("wrote %s status=%s", out.path, out.status)
    print(f"{label}: wrote {out.path}")
    end_of_run("offline-train", out.status, out.path, out.detail, out.kept)
    return str(out.path)


@hydra.main(version_base="1.3", config_path=CONF_DIR, config_name="offline_train")
def main(cfg: DictConfig):
    return run_stage("offline-train", cfg, OfflineConfig, _body)
