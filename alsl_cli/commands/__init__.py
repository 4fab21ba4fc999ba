"""Shared plumbing of the Hydra-driven commands: validation first, one clean error line, progress bars."""

from __future__ import annotations

import logging
import os
import sys
import traceback
from collections.abc import Callable
from contextlib import contextmanager
from pathlib import Path

from omegaconf import DictConfig, OmegaConf

from ..config import validate
from ..errors import AlslError

__all__ = ["CONF_DIR", "run_stage", "run_with_progress", "fail", "debug_enabled", "progress_bar", "container"]

CONF_DIR = str(Path(__file__).resolve().parents[2] / "conf")
log = logging.getLogger("alsl")


def debug_enabled() -> bool:
    return os.environ.get("ALSL_DEBUG", "") not in ("", "0", "false")


def fail(command: str, err: BaseException, code: int = 2):
    """Print one error line (the traceback too with ALSL_DEBUG=1) and exit with `code`."""
    if debug_enabled():
        traceback.print_exception(err)
    # Hydra's messages span lines (the key, a hint, the available options, the search path): keep the
    # first two lines and the available options, folded into one line.
    text = str(err).split("Config search path")[0].strip()
    lines = [ln.strip() for ln in text.splitlines() if ln.strip()]
    if any(ln.startswith("Available options") for ln in lines):
        k = next(i for i, ln in enumerate(lines) if ln.startswith("Available options"))
        lines = lines[:1] + [lines[k] + " " + ", ".join(lines[k + 1:])]
    msg = " ".join(lines[:2]) if lines else type(err).__name__
    print(f"alsl {command}: error: {msg}", file=sys.stderr)
    raise SystemExit(code)


def container(cfg: DictConfig) -> dict:
    """The resolved config without Hydra's own node."""
    data = OmegaConf.to_container(cfg, resolve=True)
    data.pop("hydra", None)
    return data


@contextmanager
def progress_bar(enabled: bool, description: str):
    """A rich progress bar fed with fractions in [0, 1]; silent when disabled or without a TTY."""
    if not (enabled and sys.stderr.isatty()):
        yield None
        return
    from rich.progress import BarColumn, Progress, TextColumn, TimeElapsedColumn

    with Progress(TextColumn("{task.description}"), BarColumn(), TextColumn("{task.percentage:>3.0f}%"),
                  TimeElapsedColumn(), transient=False) as bar:
        task = bar.add_task(description, total=1.0)
        yield lambda frac: bar.update(task, completed=frac)


def run_with_progress(command: str, cfg, label: str, stage: Callable, overrides, config_yaml, done: str):
    """Run a stage function under a progress bar, log and print where its artifact went."""
    with progress_bar(cfg.progress, f"{command} {label}") as bar:
        path = stage(cfg, overrides, config_yaml, bar)
    log.info("wrote %s", path)
    print(f"{command} {label}: {done}wrote {path}")
    return str(path)


def run_stage(command: str, cfg: DictConfig, model, body: Callable):
    """Validate the composed config first, then run body(validated, overrides, config_yaml)."""
    from hydra.core.hydra_config import HydraConfig

    try:
        overrides = list(HydraConfig.get().overrides.task)
    except ValueError:  # not under @hydra.main (tests calling directly)
        overrides = []
    try:
        data = container(cfg)
        validated = validate(data, model)
        return body(validated, overrides, OmegaConf.to_yaml(data))
    except AlslError as err:
        fail(command, err)
