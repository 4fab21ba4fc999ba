"""Shared plumbing of the Hydra-driven commands: validation first, one clean error line, progress bars."""

from __future__ import annotations

import logging
import os
import sys
import traceback
import warnings
from collections.abc import Callable
from contextlib import contextmanager
from pathlib import Path

from hydra.errors import HydraException
from hydra.experimental.callback import Callback
from omegaconf import DictConfig, OmegaConf

from alsl_cli.pipeline.artifacts import JOB_MARKER, LOCK_FILE
from alsl_cli.pipeline.config import validate
from alsl_cli.pipeline.errors import AlslError, ArtifactError
from alsl_cli.pipeline.jobs import COLLIDED

__all__ = ["CONF_DIR", "JOB_MARKER", "EXIT_CONFIG", "EXIT_ARTIFACT", "EXIT_INTERNAL", "exit_code", "interruptible",
           "end_of_run", "run_stage", "fail", "cut_line", "ERROR_LINE_LIMIT", "debug_enabled", "progress_bar", "container", "sweep_job_dir",
           "SweepWatch", "finish_sweep", "sweep_started", "run_line", "significant", "engine_note"]

CONF_DIR = str(Path(__file__).resolve().parents[2] / "conf")  # package data: installed with alsl
log = logging.getLogger("alsl")


def engine_note(stage: str, engine: str, plant) -> None:
    """One line on stderr when the compiled engine was asked for but cannot run the plant, with the reason (a user
    plant whose f or g does not compile, or that overrides what the kernel cannot reproduce); nothing otherwise."""
    from alsl_cli.engine.numba_engine import NumbaEngine

    why = NumbaEngine.plant_reason(plant) if engine == "numba" else None
    if why is not None:
        print(f"alsl {stage}: note: plant {type(plant).__name__}'s {why}: it runs on the numpy engine, about 1 ms "
              "per step", file=sys.stderr)


def _job_subdir(mode) -> str | None:
    """hydra.output_subdir: `.hydra` for the jobs of a -m sweep (its report reads them), none for a single run, so
    Hydra writes only its log (under <store.root>/logs/) and nothing into the folders of artifacts."""
    from alsl_cli.pipeline.names import HYDRA_DIR

    return HYDRA_DIR if str(mode).endswith("MULTIRUN") else None


def _job_folder(num, name) -> str:
    """hydra.sweep.subdir of an online-run sweep job: its number, then its run.name (`007-uav3-alsl-s2`), so no two
    jobs share a folder whatever keys they sweep, and the folders sort in launch order."""
    return f"{int(num):03d}-{name}"


OmegaConf.register_new_resolver("alsl_job_subdir", _job_subdir, replace=True)
OmegaConf.register_new_resolver("alsl_job_folder", _job_folder, replace=True)


def debug_enabled() -> bool:
    return os.environ.get("ALSL_DEBUG", "") not in ("", "0", "false")


# Exit codes: 2 a bad config or argument, 3 a bad, missing or unwritable artifact, 70 an internal error (a bug);
# 1 a diverged run, 130 / 143 a run stopped by SIGINT / SIGTERM (saved and marked).
EXIT_CONFIG, EXIT_ARTIFACT, EXIT_INTERNAL = 2, 3, 70
# An error line's length past which it is cut (a message naming 60,000 unknown keys would be a 1.8 MB line): long
# enough for any path, key and hint alsl writes, short enough to read in a terminal and a log.
ERROR_LINE_LIMIT = 1000


def exit_code(err: BaseException) -> int:
    """2 for bad configs and arguments, 3 for artifacts (and files that cannot be read or written)."""
    return EXIT_ARTIFACT if isinstance(err, ArtifactError | OSError) else EXIT_CONFIG


def cut_line(text: str, limit: int = ERROR_LINE_LIMIT) -> str:
    """``text`` cut to ``limit`` characters, ending with how many were cut; unchanged when it is no longer."""
    if len(text) <= limit:
        return text
    note = f" … ({len(text) - limit} more characters cut)"
    return text[:limit] + note


def fail(command: str, err: BaseException, code: int | None = None):
    """Print one error line (the traceback too with ALSL_DEBUG=1) and exit with `code` (default: exit_code(err))."""
    if debug_enabled():
        traceback.print_exception(err)
    # Hydra's messages span lines (the key, a hint, the available options, the search path): keep the
    # first two lines and the available options, folded into one line.
    # a file-system error (not Hydra's missing-config IOError) names its path and why, in words
    if isinstance(err, OSError) and not isinstance(err, HydraException):
        from alsl_cli.pipeline.fs_errors import describe

        text = describe(err)
    else:
        text = str(err).split("Config search path")[0].strip()
    lines = [ln.strip() for ln in text.splitlines() if ln.strip()]
    if any(ln.startswith("Available options") for ln in lines):
        k = next(i for i, ln in enumerate(lines) if ln.startswith("Available options"))
        lines = lines[:1] + [lines[k] + " " + ", ".join(lines[k + 1:])]
    msg = " ".join(lines[:2]) if lines else type(err).__name__
    if code == EXIT_INTERNAL:
        msg = (f"internal error {type(err).__name__}: {msg} (a bug in alsl; ALSL_DEBUG=1 shows the traceback)"
               if not debug_enabled() else f"internal error {type(err).__name__}: {msg}")
    print(cut_line(f"alsl {command}: error: {msg}"), file=sys.stderr)
    raise SystemExit(exit_code(err) if code is None else code)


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


def sweep_job_dir() -> Path | None:
    """The job's output folder when running as one job of a -m sweep, else None."""
    from hydra.core.hydra_config import HydraConfig
    from hydra.types import RunMode

    try:
        hc = HydraConfig.get()
    except ValueError:
        return None
    return Path(hc.runtime.output_dir) if hc.mode == RunMode.MULTIRUN else None


# Whether the current sweep job has said how it ended (end_of_run does for runs that computed something).
_job_recorded = {"done": False}


def _record_job(command: str, status: str, err: BaseException | None = None, where: Path | str = "") -> None:
    """In a sweep job, how it ended as one JSON object in its folder (atomically): the launching command counts
    them and `report sweep=` lists them. Nothing outside a sweep."""
    import json

    from alsl_cli.pipeline.artifacts import write_text_atomic

    job_dir = sweep_job_dir()
    if job_dir is None:
        return
    from alsl_cli.pipeline.names import Marker

    detail = {Marker.COMMAND: command, Marker.STATUS: status}
    if where:
        detail[Marker.WHERE] = str(where)
    if err is not None:
        detail.update({Marker.ERROR: " ".join(str(err).split()) or type(err).__name__,
                       Marker.TYPE: type(err).__name__})
        if not isinstance(err, AlslError):
            detail[Marker.TRACEBACK] = "".join(traceback.format_exception(err))
    write_text_atomic(job_dir / JOB_MARKER, json.dumps(detail) + "\n")
    _job_recorded["done"] = True


class SweepWatch(Callback):
    """Hydra callback (hydra.callbacks in conf/common.yaml): notes, in the launching process, where a -m sweep
    writes its jobs and when it started, so :func:`finish_sweep` can count how they ended."""

    def on_multirun_start(self, config: DictConfig, **kwargs) -> None:
        import time

        from alsl_cli.pipeline.artifacts import folder_lock

        command = str(config.hydra.job.name).replace("_", "-")
        if command == "report":   # report jobs keep no .hydra/ (they write only their report): nothing to count
            return
        folder = Path(str(config.hydra.sweep.dir))
        # one sweep per folder at a time: a second one would overwrite the first's job folders and markers.
        # (Hydra turns a callback's exception into a warning: the refusal exits here, with its one line.)
        lock = folder_lock(folder)
        try:
            lock.__enter__()
        except ArtifactError:
            holder = (folder / LOCK_FILE).read_text(errors="replace").strip() or "unknown"
            print(f"alsl {command}: error: {folder} is being swept by another alsl process (pid {holder}): wait "
                  "for it to finish, or give this sweep another hydra.sweep.dir", file=sys.stderr)
            raise SystemExit(EXIT_ARTIFACT) from None
        except OSError as err:
            fail(command, err)
        # mtimes may lag the clock by a tick: a job folder set up at or after (start - 1 s) is this sweep's
        _sweep.update(folder=folder, since=time.time() - 1.0, lock=lock)
        print(f"alsl {command}: sweep into {folder} (one line per job, a table at the end)")


_sweep: dict = {"folder": None, "since": None, "lock": None}


def sweep_started() -> bool:
    """Whether a -m sweep of this process has begun (SweepWatch saw it) and :func:`finish_sweep` has not run."""
    return _sweep["folder"] is not None


def _job_row(o) -> tuple[str, str]:
    """(status, what it gave) of one sweep job for the end-of-sweep table."""
    from alsl_cli.pipeline.names import SUMMARY_FILE, Marker
    from alsl_cli.pipeline.summary import RunSummary, read_model

    detail = o.detail.get(Marker.ERROR) or o.detail.get(Marker.WHERE, "")
    summary = o.path / SUMMARY_FILE
    if o.detail.get(Marker.COMMAND) == "online-run" and o.status != "failed" and summary.exists():
        try:
            detail = run_line(read_model(summary, RunSummary))
        except ArtifactError:
            pass   # the job's own marker says where it wrote; report sweep= says what is wrong with it
    return o.status, " ".join(str(detail).split())[:160]


def finish_sweep(command: str, allow_failed: bool) -> None:
    """After a -m sweep: a table of its jobs (one row each) and one line counting them; exit 1 when any job did not
    complete (failed, diverged, interrupted, killed or never started) unless `allow_failed` (allow_failed_jobs)."""
    from alsl_cli.pipeline.jobs import expected_jobs, outcomes, verdict

    folder, since, lock = _sweep["folder"], _sweep["since"], _sweep["lock"]
    if folder is None:
        return
    _sweep.update(folder=None, since=None, lock=None)
    lock.__exit__(None, None, None)
    found = outcomes(folder, since)
    ok, line = verdict(found, expected_jobs(folder))
    if found:
        from rich.console import Console
        from rich.table import Table

        from alsl_cli.pipeline.errors import ArtifactError
        from alsl_cli.pipeline.jobs import read_overrides, varying

        def overrides(job: Path) -> tuple:
            try:
                return read_overrides(job)
            except ArtifactError:
                return ()

        given = {o.path: overrides(o.path) for o in found}
        keys = varying(list(given.values()))[0]
        table = Table(title=f"{command} sweep: {folder}", title_justify="left")
        for col in ("job", "overrides that differ", "status", "result"):
            table.add_column(col, overflow="fold")
        for o in found:
            status, detail = _job_row(o)
            table.add_row(o.path.name, " ".join(f"{k}={v}" for k, v in given[o.path] if k in keys),
                          status if status == "complete" else f"[red]{status}[/red]", detail)
        Console().print(table)
    where = f"{folder}" + (f"; alsl report sweep={folder} lists them" if command == "online-run" else "")
    if ok:
        print(f"alsl {command}: {line}: {folder}")
    elif allow_failed:
        print(f"alsl {command}: {line}: see {where} (exit 0: allow_failed_jobs=true)", file=sys.stderr)
    else:
        print(f"alsl {command}: error: {line}: see {where} (allow_failed_jobs=true exits 0)", file=sys.stderr)
        raise SystemExit(1)


def significant(value: float | None, digits: int = 2) -> str:
    """`value` to `digits` significant digits, trailing zeros kept and no exponent (0.60, 4.1, 12, 120, 0.012);
    — for None or NaN."""
    import math

    from alsl_cli.reports.document import MISSING

    if value is None or value != value or math.isinf(value):
        return MISSING
    if value == 0:
        return "0"
    decimals = max(0, digits - 1 - math.floor(math.log10(abs(float(f"{value:.{digits}g}")))))
    return f"{value:.{decimals}f}"


def run_line(summary) -> str:
    """One line of an online run's headline numbers (a RunSummary): RMSE, collisions, the smallest clearance, step
    time."""
    clear = {k: v for k, v in summary.min_clearance.items() if v is not None}
    nearest = min(clear, key=clear.get) if clear else None
    rmse, tm = summary.rmse, summary.timing
    parts = [f"RMSE {rmse:.3g} m" if rmse is not None else "RMSE —", f"{summary.collisions} collision steps"]
    if nearest is not None:
        parts.append(f"min clearance {clear[nearest]:.3g} m ({nearest})")
    parts.append(f"{tm.engine or 'numba'} {significant(tm.step_us_median)} µs/step")
    return ", ".join(parts)


# The signal that stopped the current stage (SIGTERM is raised as KeyboardInterrupt, like Ctrl-C's SIGINT).
_stopped_by = {"signal": None}


@contextmanager
def interruptible():
    """SIGINT (Ctrl-C) and SIGTERM raised as KeyboardInterrupt inside the block, so a stage saves what it has;
    which signal came is kept for end_of_run (exit 130 for SIGINT, 143 for SIGTERM). After the first, both stay
    ignored, also past the block (the process is on its way out): a second Ctrl-C must not cut short the save of
    the run the first one stopped, nor turn its exit 130 into a death by SIGINT."""
    import signal

    _stopped_by["signal"] = signal.SIGINT
    signals = (signal.SIGINT, signal.SIGTERM)
    hit = []

    def on_signal(signum, frame):
        _stopped_by["signal"] = signum
        hit.append(signum)
        for s in signals:
            signal.signal(s, signal.SIG_IGN)
        raise KeyboardInterrupt

    try:
        previous = {s: signal.signal(s, on_signal) for s in signals}
    except ValueError:  # not the main thread (a launcher's worker): leave the handlers alone
        yield
        return
    try:
        yield
    finally:
        if not hit:
            for s, handler in previous.items():
                signal.signal(s, handler)


def _signal_code() -> int:
    import signal

    return 143 if _stopped_by["signal"] == signal.SIGTERM else 130


def end_of_run(command: str, status: str, where: Path | str, detail: str = "", kept: Path | None = None) -> None:
    """A run that did not complete is saved and marked; say so in one line and exit non-zero (130 interrupted by
    Ctrl-C, 143 by SIGTERM, 1 diverged). `kept`: the complete artifact of the same name it was saved beside. In a
    sweep job only the line: the sweep goes on, its report lists it."""
    _record_job(command, status, where=where)
    if status == "complete":
        return
    if status == COLLIDED:   # the run is complete and saved; the user asked for a collision to fail it
        print(f"alsl {command}: error: {detail} (run.fail_on_collision=true); the run is saved, complete, in {where}",
              file=sys.stderr)
        if sweep_job_dir() is None:
            raise SystemExit(1)
        return
    beside = f" (beside the complete {kept}, kept as it was)" if kept is not None else ""
    print(f"alsl {command}: error: the run {status}{detail}; saved and marked {status} in {where}{beside}",
          file=sys.stderr)
    if sweep_job_dir() is not None and status == "diverged":
        return
    raise SystemExit(1 if status == "diverged" else _signal_code())


def run_stage(command: str, cfg: DictConfig, model, body: Callable):
    """Validate the composed config first, then run body(validated, overrides, config_yaml) with SIGTERM handled
    like Ctrl-C (a stage saves what it computed, marked interrupted, and calls end_of_run).

    A bad config exits 2, a bad artifact 3, an unexpected error 70, each with one line (ALSL_DEBUG=1 adds the
    traceback); a signal before anything was computed exits 130/143 with one line. In a -m sweep a failing job
    does not stop the sweep: it prints its line and returns. Every sweep job leaves `.alsl_job.json` in its job
    folder saying how it ended (alsl_cli.pipeline.jobs).
    """
    from hydra.core.hydra_config import HydraConfig

    try:
        overrides = list(HydraConfig.get().overrides.task)
    except ValueError:  # not under @hydra.main (tests calling directly)
        overrides = []
    job_dir = sweep_job_dir()
    if job_dir is not None:  # a marker left by an earlier sweep into this folder is not this job's
        (job_dir / JOB_MARKER).unlink(missing_ok=True)
    _job_recorded["done"] = False
    try:
        with interruptible(), warnings.catch_warnings():
            if not debug_enabled():   # numpy's overflow warnings of a diverging run: its one line says what happened
                warnings.simplefilter("ignore", RuntimeWarning)
            data = container(cfg)
            validated = validate(data, model)
            result = body(validated, overrides, OmegaConf.to_yaml(data))
        if not _job_recorded["done"]:
            _record_job(command, "complete", where=result or "")
        return result
    except KeyboardInterrupt:
        _record_job(command, "interrupted")
        print(f"alsl {command}: error: interrupted before there was anything to save; nothing written (an earlier "
              "artifact under the same name is intact)", file=sys.stderr)
        raise SystemExit(_signal_code()) from None
    except Exception as err:
        code = None if isinstance(err, AlslError | OSError) else EXIT_INTERNAL
        if job_dir is None:
            fail(command, err, code)
        _record_job(command, "failed", err)
        try:
            fail(f"{command} {job_dir.name}", err, code)
        except SystemExit:
            return None
