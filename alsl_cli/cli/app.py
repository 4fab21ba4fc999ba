"""The `alsl` command line: a typer root whose stage commands hand their arguments to Hydra.

Each stage (`offline-train`, `build-task-bank`, `online-run`, `report`) owns a module-level `@hydra.main` in
`alsl_cli.cli.commands.<stage>`, so the whole Hydra grammar works (key=value, +key=, ~key, group choices, --cfg,
--info, -m, hydra.searchpath=[file://...]). Before Hydra runs, a preflight composes and validates the config
(for a sweep, its first combination) so a bad key or value stops with one line and exit code 2.
"""

from __future__ import annotations

import importlib
import os
import re
import sys
from pathlib import Path

import typer

from alsl_cli import __version__
from alsl_cli.pipeline.errors import AlslError

from .commands import (
    CONF_DIR,
    EXIT_CONFIG,
    EXIT_FAILED,
    EXIT_INTERNAL,
    PlantFault,
    container,
    fail,
    finish_sweep,
    sweep_started,
)

__all__ = ["app", "main", "STAGES"]

# stage -> (module, config name, pydantic model name, config groups it reads, what it does)
STAGES = {
    "offline-train": ("offline_train", "OfflineConfig", ["plant", "cost", "task"],
                      "Train one task's critic and actor offline; writes <store.root>/offline/<task>/task.h5."),
    "build-task-bank": ("build_task_bank", "BankConfig", ["bank"],
                        "Fit N(mu, Sigma) and the Fisher diagonal of every bank task; writes "
                        "<store.root>/bank/<bank>/bank.h5."),
    "online-run": ("online_run", "OnlineConfig", ["plant", "cost", "scenario", "method", "selection", "bank", "sweep"],
                   "Run the vehicle through a scenario with lifelong learning; writes "
                   "<store.root>/online/<run.name>/{run.h5,summary.json} (each job of a -m sweep: its own job "
                   "folder, <hydra.sweep.dir>/<job number>-<run.name>/)."),
    "report": ("report", "ReportConfig", [],
               "Figures (Fig. 1-3, timeline, clearance), report.md and a self-contained report.html of "
               "run=<run dir>; writes <store.root>/reports/<run>/. With compare=<dir>, every run under <dir> "
               "side by side: comparison.csv, comparison.md, report.html and figures in "
               "<store.root>/reports/compare-<dir>/. With sweep=<multirun dir>, one row per value of the "
               "overrides that differ between its jobs (seeds averaged), failed and unfinished jobs listed: "
               "sweep.csv, sweep.md, report.html and a box plot per metric in <store.root>/reports/sweep-<dir>/."),
}

# Config groups a stage does not read because its inputs fix them: a bank's plant, cost and tasks' settings are
# those its tasks were trained with (their task.h5, written by offline-train). Each names the override that opens
# the group all the same (None: none does): a user plant is a module alsl imports only as a command names it.
FROM_INPUTS = {"build-task-bank": {
    "plant": ("a bank's plant is the one its tasks were trained on: give plant= to offline-train (a user plant, "
              "which alsl imports only as a command names it, is named here as +plant=custom "
              "plant.target=module:Class)", "+plant=custom"),
    "cost": ("a bank's cost is the one its tasks were trained with: give cost= to offline-train", None),
    "task": ("a bank's tasks are bank.tasks (bank.tasks=[task01,...]), each trained by offline-train task=...",
             None),
}}

app = typer.Typer(add_completion=False, no_args_is_help=True,
                  help="alsl: adaptive lifelong safe learning for tracking control.\n\n"
                       "Pipeline: offline-train -> build-task-bank -> online-run -> report. Stage commands take "
                       "Hydra overrides (key=value, group=option, -m for sweeps); `alsl <stage> --help` lists them.")

_VALUE_FLAGS = {"--cfg", "-c", "--package", "-p", "--config-path", "-cp", "--config-name", "-cn",
                "--config-dir", "-cd", "--experimental-rerun", "--info", "-i"}
_NO_PREFLIGHT = {"--help", "-h", "--hydra-help", "--info", "-i", "--shell-completion", "-sc", "--version"}


def _task_alias(arg: str, stage: str = "") -> str:
    """task=3 -> task=task03, also in comma sweeps (Hydra refuses a bare integer as a group option); and
    report's sweep=<dir> -> sweep_dir=<dir> (Hydra would read `sweep=` as a choice of the conf/sweep group)."""
    if stage == "report" and arg.startswith("sweep="):
        return "sweep_dir=" + arg[len("sweep="):]
    m = re.fullmatch(r"(\+{0,2}task)=([0-9][0-9,\s]*)", arg)
    if not m:
        return arg
    opts = [f"task{int(v):02d}" for v in m.group(2).split(",") if v.strip()]
    return f"{m.group(1)}={','.join(opts)}"


def _overrides(args: list[str]) -> list[str]:
    out, skip = [], False
    for a in args:
        if skip:
            skip = False
            continue
        if a in _VALUE_FLAGS:
            skip = True
            continue
        if a.startswith("-"):
            continue
        out.append(a)
    return out


def _first_of_sweeps(overrides: list[str], command: str = "alsl") -> list[str]:
    """The first combination of a -m sweep (glob sweeps are left to the jobs)."""
    from hydra.core.override_parser.overrides_parser import OverridesParser

    try:
        parsed = OverridesParser.create().parse_overrides(overrides)
    except Exception as err:   # Hydra's override grammar (e.g. glob(task0[1-3])): one line, exit 2
        fail(command, err, EXIT_CONFIG)
    out = []
    for raw, ov in zip(overrides, parsed, strict=True):
        if not ov.is_sweep_override():
            out.append(raw)
            continue
        try:
            first = next(iter(ov.sweep_string_iterator()))
        except Exception:  # glob() needs the config loader: the job validates it
            continue
        out.append(f"{ov.get_key_element()}={first}")
    return out


def compose_config(config_name: str, overrides: list[str]):
    """Compose a stage config with the compose API (hydra.searchpath honoured; other hydra.* ignored)."""
    from hydra import compose, initialize_config_dir

    kept = [o for o in overrides if not re.match(r"~?\+{0,2}hydra[./]", o) or o.startswith("hydra.searchpath")]
    with initialize_config_dir(config_dir=CONF_DIR, version_base="1.3"):
        return compose(config_name=config_name, overrides=kept)


def _validate(stage: str, overrides: list[str], command: str | None = None):
    from alsl_cli.pipeline import config as schema

    module, model, _, _ = STAGES[stage]
    command = command or stage
    try:
        cfg = compose_config(module, overrides)
    except Exception as err:  # Hydra's composition errors: unknown key, unknown group option, parse errors
        fail(command, err, EXIT_CONFIG)   # (an unknown option is Hydra's MissingConfigException, an IOError)
    try:
        data = container(cfg)   # resolving interpolations can fail too (e.g. ${nope})
    except Exception as err:
        fail(command, err, EXIT_CONFIG)
    try:   # the stage's own validation (commands.run_stage calls the same config.validate on the same container)
        return schema.validate(data, getattr(schema, model))
    except AlslError as err:
        fail(command, err)
    except PlantFault as err:   # a user plant's call in validation failed (it raised, sys.exit included)
        fail(command, err, EXIT_FAILED)
    except Exception as err:   # a bug in a validator: one line, exit 70, as a stage reports it
        fail(command, err, EXIT_INTERNAL)


def _jobs_of(module: str, overrides: list[str]) -> tuple[list[list[str]], str]:
    """The jobs a -m sweep of these overrides launches, as Hydra's basic sweeper expands them (the preset's
    hydra.sweeper.params first, then the command line; glob() included), and the sweep folder (its time stamp
    is the moment of this call; a launch sets its own)."""
    from hydra import compose, initialize_config_dir
    from hydra._internal.core_plugins.basic_sweeper import BasicSweeper
    from hydra.core.global_hydra import GlobalHydra
    from hydra.core.override_parser.overrides_parser import OverridesParser

    with initialize_config_dir(config_dir=CONF_DIR, version_base="1.3"):
        cfg = compose(config_name=module, overrides=_first_of_sweeps(overrides), return_hydra_config=True)
        params = [f"{k}={v}" for k, v in (cfg.hydra.sweeper.get("params") or {}).items()]
        parser = OverridesParser.create(config_loader=GlobalHydra.instance().config_loader())
        jobs = BasicSweeper.split_arguments(parser.parse_overrides(params + overrides), None)[0]
        return jobs, str(cfg.hydra.sweep.dir)


def _writes(stage: str, data: dict, k: int) -> str:
    """Where job `k` of a sweep writes (its job folder's name for online-run; the artifact folder otherwise)."""
    def get(dotted: str) -> str:
        node = data
        for part in dotted.split("."):
            node = node.get(part, {}) if isinstance(node, dict) else {}
        return str(node) if node != {} else "?"

    if stage == "online-run":
        return f"{k:03d}-{get('run.name')}/"
    if stage == "offline-train":
        return f"{get('store.root')}/offline/{get('task.name')}/"
    if stage == "build-task-bank":
        return f"{get('store.root')}/bank/{get('bank.name')}/"
    return get("out") if get("out") not in ("?", "None") else f"{get('store.root')}/reports/"


def _dry_run(stage: str, overrides: list[str]) -> None:
    """`-m --dry-run`: each job's number, overrides and folder, and whether its config is valid; nothing runs or
    is written. Exit 2 when a job's config is refused (each such job named), else 0."""

    from alsl_cli.pipeline import config as schema

    module, model = STAGES[stage][:2]
    try:
        jobs, folder = _jobs_of(module, [o for o in overrides if not o.startswith("hydra/launcher")])
    except Exception as err:   # a sweep Hydra cannot expand (e.g. an interval sweep with the basic sweeper)
        fail(stage, err, EXIT_CONFIG)
    bad = 0
    print(f"alsl {stage}: dry run, {len(jobs)} jobs into {folder} (nothing runs)")
    for k, job in enumerate(jobs):
        data: dict = {}
        try:
            data = container(compose_config(module, job))
            schema.validate(data, getattr(schema, model))
            state = "ok"
        except Exception as err:  # a job the stage would refuse: said here, before any job is sent anywhere
            bad += 1
            state = f"refused: {' '.join(str(err).split())}"
        print(f"  #{k:<3} {' '.join(job)}  -> {_writes(stage, data, k)}  {state}")
    if bad:
        print(f"alsl {stage}: error: {bad} of {len(jobs)} jobs have a config the stage refuses (listed above)",
              file=sys.stderr)
        raise SystemExit(EXIT_CONFIG)


def _check_swept_options(stage: str, overrides: list[str]) -> None:
    """Every value a sweep gives a config group (method=alsl,bogus) is one of its options: Hydra would otherwise
    stop the sweep at that job's batch, after running the jobs before it (exit 2, one line)."""
    from hydra.core.override_parser.overrides_parser import OverridesParser

    module = STAGES[stage][0]
    parsed = OverridesParser.create().parse_overrides(overrides)
    swept = {}
    for o in parsed:
        key = o.get_key_element()
        if not (o.is_sweep_override() and o.is_discrete_sweep() and "." not in key and (Path(CONF_DIR) / key).is_dir()):
            continue
        try:
            swept[key] = list(o.sweep_string_iterator())
        except Exception:  # glob() needs Hydra's config loader: it expands to options that exist anyway
            continue
    if not swept:
        return
    options = _group_options(module, list(swept), overrides)
    for group, values in swept.items():
        unknown = [v for v in values if v not in options[group]]
        if unknown:
            fail(stage, AlslError(f"{group}={','.join(values)}: {', '.join(unknown)} is not a {group} option; "
                                  f"available: {', '.join(options[group])}"), EXIT_CONFIG)


def _group_options(module: str, groups: list[str], overrides: list[str]) -> dict[str, list[str]]:
    """The options of each config group, from alsl's conf/ and every folder hydra.searchpath adds (a user's own
    scenarios and plants); options whose name starts with `_` are bases the others extend, not choices."""
    from hydra import initialize_config_dir
    from hydra.core.global_hydra import GlobalHydra

    kept = [o for o in overrides if o.startswith("hydra.searchpath")]
    with initialize_config_dir(config_dir=CONF_DIR, version_base="1.3"):
        loader = GlobalHydra.instance().config_loader()
        return {g: sorted(o for o in loader.get_group_options(g, config_name=module, overrides=kept)
                          if not o.startswith("_")) for g in groups}


def _stage_help(stage: str, overrides: list[str] = ()) -> str:
    module, _, groups, what = STAGES[stage]
    lines = [f"Usage: alsl {stage} [OVERRIDES]... [-m [--dry-run]] [--cfg job] [--info] [--hydra-help]", "", what,
             "", "Config groups it reads (choose with group=option):"]
    if not groups:
        lines.append("  (none)")
    try:
        options = _group_options(module, groups, list(overrides))
    except Exception as err:   # a bad search path: the help still helps, and says why it lists less
        options = {g: sorted(p.stem for p in (Path(CONF_DIR) / g).glob("*.yaml") if not p.stem.startswith("_"))
                   for g in groups}
        lines.append(f"  (hydra.searchpath not read: {' '.join(str(err).split())[:120]})")
    for g in groups:
        lines.append(f"  {g:<10} {', '.join(options[g])}")
    lines += ["", f"Primary config: {module}.yaml (plus common.yaml) in {CONF_DIR}. Examples:"]
    examples = {"offline-train": ["alsl offline-train task=3", "alsl offline-train -m 'task=glob(task*)'",
                                  "alsl offline-train task=vl2010 offline.method=gauss_newton"],
                "build-task-bank": ["alsl build-task-bank", "alsl build-task-bank bank=default store.root=runs"],
                "online-run": ["alsl online-run scenario=uav3 method=alsl",
                               "alsl online-run -m method=alsl,no_memory seed=0,1",
                               "alsl online-run -m sweep=methods --dry-run   # list the jobs, check each config"],
                "report": ["alsl report run=runs/online/uav3-alsl-s0",
                           "alsl report compare=runs/multirun/online/<date>",
                           "alsl report sweep=runs/multirun/sweep-methods/<date>"]}[stage]
    lines += [f"  {e}" for e in examples]
    lines += ["", "Bad keys or values exit with code 2 and one line; ALSL_DEBUG=1 shows the traceback."]
    return "\n".join(lines)


def _guard_yaml(command: str, args: list[str]) -> None:
    """Refuse (exit 2, one line naming the file and the limit) an oversized YAML file or an alias bomb anywhere
    on the config search path the arguments give, and in conf/, before Hydra composes any of it."""
    from alsl_cli.pipeline.yaml_guard import check_search_path

    try:
        check_search_path(args, CONF_DIR)
    except AlslError as err:
        fail(command, err, EXIT_CONFIG)


def _guard_subdir(command: str, args: list[str]) -> None:
    """hydra.sweep.subdir names a job's folder inside the sweep folder: `..` or an absolute path would put jobs
    (and their runs) outside it, where neither the sweep's count nor its report finds them (exit 2)."""
    for a in args:
        key, _, value = a.partition("=")
        if key.lstrip("+") == "hydra.sweep.subdir" and (value.startswith("/") or ".." in Path(value).parts):
            fail(command, AlslError(f"hydra.sweep.subdir={value}: a job folder must stay inside hydra.sweep.dir "
                                    "(no '..', not absolute); the default numbers each job: "
                                    "${alsl_job_folder:${hydra.job.num},${run.name}}"), EXIT_CONFIG)


def _guard_inputs(command: str, stage: str, args: list[str]) -> None:
    """Refuse (exit 2, one line) a key of a group the stage takes from its inputs (FROM_INPUTS), saying where it
    comes from: Hydra's own hint (`+plant=custom`) would append a key the stage ignores."""
    given = _overrides(args)
    for a in given:
        key = a.partition("=")[0].lstrip("~+")
        group = re.split(r"[./]", key, maxsplit=1)[0]
        where, opening = FROM_INPUTS.get(stage, {}).get(group, (None, None))
        if where and opening not in given:
            fail(command, AlslError(f"invalid config: {a}: {stage} takes no {group}: {where}, whose task.h5 the "
                                    "bank reads"), EXIT_CONFIG)


def _guard_blanks(command: str, args: list[str]) -> None:
    """Refuse (exit 2) an override whose value starts or ends with blanks: Hydra strips them from an unquoted
    value, so `critic.floor_form=' eigen'` as the shell passes it (`critic.floor_form= eigen`) would silently
    become `eigen`; alsl takes values as given and strips nothing."""
    for a in _overrides(args):
        key, eq, value = a.partition("=")
        if eq and value != value.strip():
            fail(command, AlslError(f"invalid config: {key}={value!r}: leading or trailing blanks, which Hydra "
                                    f"would drop and alsl does not: give {key}={value.strip()}"), EXIT_CONFIG)


def _file_system_cause(err: BaseException, hydra_error: type) -> OSError | None:
    """The file-system error behind `err` (itself, or what caused it: Hydra's logging set-up reports a log file it
    cannot open as a ValueError caused by the OSError), not Hydra's missing-config IOError; None if there is none."""
    seen = err
    while seen is not None:
        if isinstance(seen, OSError) and not isinstance(seen, hydra_error):
            return seen
        seen = seen.__cause__ or seen.__context__
    return None


def _hydra_stage(stage: str):
    module = STAGES[stage][0]

    def command(ctx: typer.Context):
        args = [_task_alias(a, stage) for a in ctx.args]
        if any(a in ("--help", "-h") for a in args):
            typer.echo(_stage_help(stage, _overrides(args)))
            raise typer.Exit(0)
        _guard_yaml(stage, args)
        _guard_subdir(stage, args)
        _guard_blanks(stage, args)
        _guard_inputs(stage, stage, args)
        multirun = any(a in ("-m", "--multirun") for a in args)
        if "--dry-run" in args:
            if not multirun:
                fail(stage, AlslError("--dry-run lists the jobs of a -m sweep: add -m (a single run's config is "
                                      f"checked by `alsl check-config {stage} ...`)"), EXIT_CONFIG)
            _dry_run(stage, _overrides(args))
            raise typer.Exit(0)
        allow_failed = False
        if not any(a in _NO_PREFLIGHT for a in args):
            ovs = _overrides(args)
            allow_failed = _validate(stage, _first_of_sweeps(ovs, stage) if multirun else ovs).allow_failed_jobs
            if multirun:
                _check_swept_options(stage, ovs)
        from hydra.errors import HydraException

        entry = importlib.import_module(f"alsl_cli.cli.commands.{module}").main
        argv, full_error = sys.argv, os.environ.get("HYDRA_FULL_ERROR")
        sys.argv = [f"{Path(argv[0]).name} {stage}", *args]
        # Hydra prints a traceback and exits 1 for an error outside the job (e.g. creating its folder on a read-only
        # or full disk) unless HYDRA_FULL_ERROR is set; then the error reaches here and gets its one line.
        os.environ["HYDRA_FULL_ERROR"] = "1"
        try:
            try:
                entry()
            except SystemExit as stop:   # a job stopped the sweep (Ctrl-C, SIGTERM): say how far it got, then go
                if multirun and sweep_started() and stop.code not in (0, None):
                    try:
                        finish_sweep(stage, allow_failed, stop.code)
                    except SystemExit:
                        pass
                raise
            if multirun:   # how the jobs ended: a table, one line, exit 1 if any did not complete
                finish_sweep(stage, allow_failed)
        except Exception as err:  # Hydra's own argument errors (e.g. --cfg with -m) raise before any job runs
            # (a missing config file is Hydra's MissingConfigException, an IOError: a config error all the same)
            if multirun and sweep_started():   # the launcher gave up on a job (e.g. SLURM cancelled or timed it
                print(f"alsl {stage}: error: the launcher stopped: {' '.join(str(err).split())[:300]}",  # out)
                      file=sys.stderr)
                finish_sweep(stage, allow_failed)   # the jobs' table and count; exit 1 unless allowed
                raise SystemExit(0 if allow_failed else 1) from None
            cause = _file_system_cause(err, HydraException)
            if cause is not None:
                fail(stage, cause)  # exit 3: the job folder or its log cannot be written (fail names the path)
            fail(stage, err, None if isinstance(err, AlslError) else EXIT_CONFIG)   # e.g. a sweep folder in use: 3
        finally:
            sys.argv = argv
            if full_error is None:
                os.environ.pop("HYDRA_FULL_ERROR", None)
            else:
                os.environ["HYDRA_FULL_ERROR"] = full_error

    command.__doc__ = STAGES[stage][3] + f" Reads config groups: {', '.join(STAGES[stage][2]) or 'none'}."
    return command


for _stage in STAGES:
    app.command(_stage, context_settings={"allow_extra_args": True, "ignore_unknown_options": True,
                                          "help_option_names": []})(_hydra_stage(_stage))


@app.command("check-config")
def check_config(stage: str = typer.Argument(..., help="offline-train | build-task-bank | online-run | report"),
                 overrides: list[str] = typer.Argument(None, help="Hydra overrides")):
    """Compose and validate a stage's config without running it; prints the resolved config."""
    _guard_yaml("check-config", list(overrides or []))
    _guard_blanks("check-config", list(overrides or []))
    _guard_inputs("check-config", stage, list(overrides or []))
    if stage not in STAGES:
        fail("check-config", AlslError(f"unknown stage {stage!r}; expected one of {', '.join(STAGES)}"))
    from omegaconf import OmegaConf

    validated = _validate(stage, [_task_alias(o, stage) for o in overrides or []], "check-config")
    typer.echo(OmegaConf.to_yaml(validated.model_dump()))
    typer.echo(f"check-config {stage}: ok")


@app.command("inspect")
def inspect(file: Path = typer.Argument(..., help="an alsl artifact (.h5), or a folder to list")):
    """Print an artifact's schema, provenance, completeness, datasets and data digest (or list a folder's
    artifacts and stray temporary files); says so, exit 3, when a file is not an alsl artifact."""
    from alsl_cli.pipeline.artifacts import describe

    try:
        typer.echo(describe(file))
    except AlslError as err:
        fail("inspect", err)
    except Exception as err:   # a bug: one line, not typer's traceback
        fail("inspect", err, EXIT_INTERNAL)


def _version(value: bool):
    if value:
        typer.echo(f"alsl {__version__}")
        raise typer.Exit()


@app.callback()
def root(debug: bool = typer.Option(False, "--debug", help="show tracebacks (same as ALSL_DEBUG=1)"),
         version: bool = typer.Option(False, "--version", callback=_version, is_eager=True,
                                      help="print the version")):
    """alsl: adaptive lifelong safe learning for tracking control."""
    if debug:
        os.environ["ALSL_DEBUG"] = "1"


def main():
    app()
