"""`alsl online-run`: run the vehicle through a scenario (config groups: plant, cost, scenario, method, bank)."""

import hydra
from omegaconf import DictConfig

from alsl_cli.pipeline.config import OnlineConfig
from alsl_cli.pipeline.jobs import COLLIDED
from alsl_cli.pipeline.stages import online_run
from alsl_cli.pipeline.summary import RunSummary
from alsl_cli.reports.blocks import full_state_label
from alsl_cli.reports.document import MISSING

from . import (
    CONF_DIR,
    end_of_run,
    engine_note,
    log,
    progress_bar,
    run_line,
    run_stage,
    significant,
    sweep_job_dir,
)


def _num(value, spec: str, unit: str = "") -> str:
    """`value` formatted with `spec` and followed by `unit`, or — when it is None (summary.json's null)."""
    return MISSING if value is None else format(value, spec) + unit


def _table(summary: RunSummary) -> None:
    from rich.console import Console
    from rich.table import Table

    t = Table(title=f"{summary.run}  [{summary.status}]")
    t.add_column("metric")
    t.add_column("value", justify="right")
    hit = bool(summary.collisions)
    t.add_row("[bold red]collisions (steps)[/]" if hit else "collisions (steps)",
              f"[bold red]{summary.collisions}[/]" if hit else str(summary.collisions))
    for name, c in summary.min_clearance.items():
        t.add_row(f"min clearance {name} (m)", _num(c, ".3f"))
    t.add_row("RMSE (m)", _num(summary.rmse, ".3g"))
    t.add_row("max error (m)", _num(summary.max_error, ".3g"))
    n = len(summary.x0) if summary.x0 is not None else None
    t.add_row(full_state_label(n), _num(summary.rmse_state, ".3g"))
    t.add_row("control effort", _num(summary.control_effort, ".2f"))
    for k, task in enumerate(summary.tasks, 1):
        sel = ", ".join(task.selected) or "-"
        t.add_row(f"task {k} ({task.obstacle}, {task.start:.1f}-{task.end:.1f} s)",
                  f"RMSE {_num(task.rmse, '.3f')}, HJB median {_num(task.hjb_median, '.3g')}, selected {sel}")
    tm = summary.timing
    rate = significant(tm.realtime_factor, 3)
    t.add_row("loop wall time (s)", f"{tm.loop_s:.2f}  ({tm.engine or 'numba'} "
              f"{significant(tm.step_us_median)} µs/step; loop {rate if rate == MISSING else rate + 'x'} real time)")
    Console(stderr=False).print(t)


def collision_line(summary: RunSummary) -> str | None:
    """The one line a run that touched an obstacle prints (in red on a terminal), or None without contact."""
    if not summary.collisions:
        return None
    per = ", ".join(f"{name} {n}" for name, n in summary.collisions_per_obstacle.items() if n)
    return f"online-run: {summary.collisions} collision steps ({per})"


def _body(cfg: OnlineConfig, overrides, config_yaml):
    engine_note("online-run", cfg.run.engine, cfg.plant.instance)
    with progress_bar(cfg.progress, f"online-run {cfg.run.name}") as bar:
        out = online_run(cfg, overrides, config_yaml, bar, sweep_job_dir())
    summary = out.summary
    log.info("wrote %s status=%s", out.run_file, summary.status)
    job = sweep_job_dir()
    if job is None:
        _table(summary)
        print(f"online-run: wrote {out.run_file} and {out.summary_file.name}")
        hit = collision_line(summary)
        if hit:
            from rich.console import Console

            Console(stderr=True).print(hit, style="bold red", highlight=False, soft_wrap=True)
    else:   # a sweep job: one line (the sweep prints a table of its jobs at the end)
        print(f"online-run {job.name}: {summary.status}, {run_line(summary)}")
    d = summary.diverged
    detail = (f" at t = {d.t:.3f} s (step {d.step}): {d.cause}" if d
              else f" at t = {summary.t_end:.3f} s" if summary.status == "interrupted" else "")
    where = f"{out.run_file} and {out.summary_file.name}"
    if isinstance(out.metrics_error, KeyboardInterrupt):   # the loop had finished and is saved
        end_of_run("online-run", "interrupted", where, f" while computing its metrics after the loop{detail}",
                   out.kept, saved=f"its loop is saved ({summary.status}) without them (summary.json's "
                                   "metrics_missing says so)")
        return str(out.run_dir)
    if out.metrics_error is not None:
        detail += f" (its metrics after the loop are missing: {summary.metrics_missing})"
    if summary.status == "complete" and summary.collisions and cfg.run.fail_on_collision:
        end_of_run("online-run", COLLIDED, where, collision_line(summary).removeprefix("online-run: "))
        return str(out.run_dir)
    end_of_run("online-run", summary.status, where, detail, out.kept)
    return str(out.run_dir)


@hydra.main(version_base="1.3", config_path=CONF_DIR, config_name="online_run")
def main(cfg: DictConfig):
    return run_stage("online-run", cfg, OnlineConfig, _body)
