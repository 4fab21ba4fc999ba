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

from ..artifacts import ERROR_MARKER
from ..config import validate
from ..errors import AlslError

__all__ = ["CONF_DIR", "ERROR_MARKER", "interruptible", "end_of_run", "run_stage", "run_with_progress", "fail", "debug_enabled", "progress_bar", "container"]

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




def _sweep_job_dir() -> Path | None:
    """The job's output folder when running as one job of a -m sweep, else None."""
    from hydra.core.hydra_config import HydraConfig
    from hydra.types import RunMode

    try:
        hc = HydraConfig.get()
    except ValueError:
        return None
    return Path(hc.runtime.output_dir) if hc.mode == RunMode.MULTIRUN else None


def _record_failure(job_dir: Path, command: str, err: BaseException) -> None:
    """The job's error as one JSON line in its folder (atomically), so a sweep goes on and its report says why."""
    import json

    from ..artifacts import write_text_atomic

    text = " ".join(str(err).split()) or type(err).__name__
    detail = {"command": command, "error": text, "type": type(err).__name__}
    if not isinstance(err, AlslError):
        detail["traceback"] = "".join(traceback.format_exception(err))
    write_text_atomic(job_dir / ERROR_MARKER, json.dumps(detail) + "\n")


@contextmanager
def interruptible():
    """SIGTERM raised as KeyboardInterrupt inside the block, like Ctrl-C, so a run saves what it has; yields a
    dict whose "signal" says which one came (exit 130 for SIGINT, 143 for SIGTERM)."""
    import signal

    seen = {"signal": None}

    def on_term(signum, frame):
        seen["signal"] = signal.SIGTERM
        raise KeyboardInterrupt

    try:
        previous = signal.signal(signal.SIGTERM, on_term)
    except ValueError:  # not the main thread (a launcher's worker): leave the handler alone
        yield seen
        return
    try:
        yield seen
    finally:
        signal.signal(signal.SIGTERM, previous)


def end_of_run(command: str, status: str, where: Path, signal_seen, detail: str = "") -> None:
    """A run that did not complete is saved and marked; say so in one line and exit non-zero (130 interrupted by
    Ctrl-C, 143 by SIGTERM, 1 diverged). In a sweep job only the line: the sweep goes on, its report lists it."""
    if status == "complete":
        return
    print(f"alsl {command}: error: the run {status}{detail}; saved and marked {status} in {where}", file=sys.stderr)
    if _sweep_job_dir() is not None and status == "diverged":
        return
    import signal

    raise SystemExit(1 if status == "diverged" else 143 if signal_seen == signal.SIGTERM else 130)


def run_stage(command: str, cfg: DictConfig, model, body: Callable):
    """Validate the composed config first, then run body(validated, overrides, config_yaml).

    In a -m sweep a failing job (a bad value, a missing artifact, an unexpected error) does not stop the sweep: it
    prints its one error line, leaves `.alsl_error.json` in its job folder and returns, so the other jobs run.
    """
    from hydra.core.hydra_config import HydraConfig

    try:
        overrides = list(HydraConfig.get().overrides.task)
    except ValueError:  # not under @hydra.main (tests calling directly)
        overrides = []
    job_dir = _sweep_job_dir()
    if job_dir is not None:  # a marker left by an earlier sweep into this folder is not this job's
        (job_dir / ERROR_MARKER).unlink(missing_ok=True)
    try:
        data = container(cfg)
        validated = validate(data, model)
        return body(validated, overrides, OmegaConf.to_yaml(data))
    except Exception as err:
        if job_dir is None:
            if isinstance(err, AlslError):
                fail(command, err)
            raise
        _record_failure(job_dir, command, err)
        try:
            fail(command, err)
        except SystemExit:
            return None
