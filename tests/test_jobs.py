"""alsl_cli.pipeline.jobs: how a sweep's jobs ended, counted from their folders; the one line the sweep ends with."""

from __future__ import annotations

import json
import os
from pathlib import Path

import yaml

from alsl_cli.pipeline import configdiff, jobs
from alsl_cli.pipeline.artifacts import JOB_MARKER


def _job(folder: Path, name: str, status: str | None, age: float = 0.0) -> Path:
    """A job folder set up now; its marker (if any) written `age` seconds before the job started."""
    (folder / name / ".hydra").mkdir(parents=True)
    (folder / name / ".hydra" / "config.yaml").write_text("{}\n")
    (folder / name / ".hydra" / "overrides.yaml").write_text(yaml.safe_dump([f"seed={name}"]))
    if status is not None:
        marker = folder / name / JOB_MARKER
        marker.write_text(json.dumps({"command": "online-run", "status": status}))
        if age:
            then = os.stat(folder / name / ".hydra" / "config.yaml").st_mtime - age
            os.utime(marker, (then, then))
    return folder / name


def test_outcomes_count_each_job_once_and_ignore_an_earlier_sweeps_marker(tmp_path):
    _job(tmp_path, "0", "complete")
    _job(tmp_path, "1", "failed")
    _job(tmp_path, "2", "diverged")
    _job(tmp_path, "3", None)                   # killed: no marker
    _job(tmp_path, "4", "complete", age=60)     # a marker older than the job: an earlier sweep's, not this one's
    found = {o.path.name: o.status for o in jobs.outcomes(tmp_path)}
    assert found == {"0": "complete", "1": "failed", "2": "diverged", "3": jobs.NO_OUTCOME, "4": jobs.NO_OUTCOME}
    ok, line = jobs.verdict(jobs.outcomes(tmp_path), expected=7)
    assert not ok
    assert line == "1 of 7 jobs diverged, 1 failed, 2 never started, 2 without an outcome"


def test_a_sweep_whose_jobs_all_completed_says_so(tmp_path):
    for k in range(3):
        _job(tmp_path, str(k), "complete")
    assert jobs.verdict(jobs.outcomes(tmp_path), expected=3) == (True, "3 of 3 jobs complete")
    assert jobs.verdict(jobs.outcomes(tmp_path), expected=None) == (True, "3 of 3 jobs complete")
    # one more job launched than folders found: not complete
    assert jobs.verdict(jobs.outcomes(tmp_path), expected=4) == (False, "1 of 4 jobs never started")


def test_an_unreadable_marker_is_a_failure_saying_so(tmp_path):
    job = _job(tmp_path, "0", None)
    (job / JOB_MARKER).write_text("{not json")
    (o,) = jobs.outcomes(tmp_path)
    assert o.status == jobs.FAILED and "unreadable" in o.detail["error"]


def test_jobs_set_up_before_the_sweep_started_are_not_its_own(tmp_path):
    old = _job(tmp_path, "old", "complete")
    then = os.stat(old / ".hydra" / "config.yaml").st_mtime - 120
    os.utime(old / ".hydra" / "config.yaml", (then, then))
    _job(tmp_path, "new", "failed")
    assert [o.path.name for o in jobs.outcomes(tmp_path, since=then + 60)] == ["new"]


def test_varying_overrides_and_config_changes():
    a = (("method", "alsl"), ("seed", "0"), ("method.critic_rate", "0.5"))
    b = (("method", "alsl"), ("seed", "1"), ("method.critic_rate", "2.0"))
    assert jobs.varying([a, b]) == (("seed", "method.critic_rate"), ("method=alsl",))
    old = {"seed": 0, "store": {"root": "a"}, "method": {"critic_rate": 0.5, "lam": 0.1}, "run": {"name": "x"}}
    new = {"seed": 3, "store": {"root": "b"}, "method": {"critic_rate": 2.0, "lam": 0.1}, "run": {"name": "y"}}
    # where it is stored and its name are not what a run computes; the seed is (a stage refuses to replace a run
    # of another seed), but runs that differ only in it share a report row
    assert configdiff.config_changes(old, new) == [("seed", 0, 3), ("method.critic_rate", 0.5, 2.0)]
    assert configdiff.config_changes(old, new, configdiff.NOT_EXPERIMENT) == [("method.critic_rate", 0.5, 2.0)]
    assert configdiff.config_changes(old, old) == []
    assert configdiff.describe_changes([("k", 1, 2)] * 5, most=2) == "k: 1 -> 2; k: 1 -> 2; and 3 more"


def test_reports_group_runs_by_the_config_keys_that_differ():
    """Two critic rates of one method are two configurations, never seeds of one; equal configs pool."""
    from alsl_cli.pipeline.summary import RunSummary
    from alsl_cli.reports.runs import RunEntry, config_groups
    from alsl_cli.reports.table import comparison_table

    def entry(name, seed, rate, method="alsl"):
        config = {"seed": seed, "run": {"name": name}, "method": {"name": method, "critic_rate": rate}}
        return RunEntry(Path(name), RunSummary(status="complete", scenario="uav3", method=method, seed=seed,
                                               rmse=rate + seed, config=config))

    runs = [entry("a", 0, 0.5), entry("b", 1, 0.5), entry("c", 0, 2.0), entry("d", 0, 2.0, "reset")]
    keys, grouped = config_groups(runs)
    assert keys == ("method.critic_rate",)
    table = comparison_table(grouped, n_boot=100, group_keys=keys)
    assert [(r.method, r.group, len(r.runs)) for r in table.rows] == [
        ("alsl", ("0.5",), 2), ("alsl", ("2.0",), 1), ("reset", ("2.0",), 1)]
    same = [entry("a", 0, 0.5), entry("b", 1, 0.5)]
    assert config_groups(same)[0] == ()       # seeds of one config: one row
    legacy = [RunEntry(Path("x"), RunSummary(status="complete", method="alsl", seed=0))]
    assert config_groups(legacy) == ((), legacy)   # a summary without a config takes no part


def test_a_run_of_another_config_is_not_replaced_without_overwrite(ws):
    from conftest import SHORT_RUN, assert_ok, error_line

    run = ws.root / "online" / "r"
    assert_ok(ws.run("online-run", "method=no_memory", *SHORT_RUN, "run.name=r", "progress=false"))
    before = (run / "run.h5").read_bytes()
    refused = ws.run("online-run", "method=no_memory", *SHORT_RUN, "run.name=r", "method.critic_rate=2.5",
                     "progress=false")
    error_line(refused, "online-run", f"{run / 'run.h5'} holds a complete run of another config",
               "method.critic_rate: 1.0 -> 2.5", "run.overwrite=true", code=2)
    assert (run / "run.h5").read_bytes() == before
    assert_ok(ws.run("online-run", "method=no_memory", *SHORT_RUN, "run.name=r", "method.critic_rate=2.5",
                     "progress=false", "run.overwrite=true"))
    summary = json.loads((run / "summary.json").read_text())
    assert summary["config"]["method"]["critic_rate"] == 2.5 and summary["status"] == "complete"


def test_an_offline_sweep_of_one_task_keeps_the_first_and_counts_the_refused_job(ws):
    """`-m task=1 offline.samples=2,3`: two jobs of one task name; each has its own job folder, the second is
    refused (a complete task of another config is not replaced without offline.overwrite=true), and the sweep
    exits 1 saying so."""
    multi = ws.root / "multi"
    proc = ws.run("offline-train", "-m", "task=1", "offline.samples=2,3", "task.horizon=0.5", "task.dt=0.01",
                  "progress=false", f"hydra.sweep.dir={multi}")
    assert proc.returncode == 1 and "Traceback" not in proc.stderr
    assert proc.stderr.splitlines()[-1].startswith(f"alsl offline-train: error: 1 of 2 jobs failed: see {multi}")
    assert sorted(p.name for p in multi.iterdir() if p.is_dir()) == ["000-task01", "001-task01"]
    refused = json.loads((multi / "001-task01" / JOB_MARKER).read_text())
    assert refused["status"] == "failed" and "offline.samples: 2 -> 3" in refused["error"]
    from alsl_cli.pipeline.artifacts import read_artifact

    task = read_artifact(ws.root / "offline" / "task01" / "task.h5", "alsl.task")
    assert task["critic/samples"].shape[0] == 2   # the first job's task, kept


def test_repeats_and_earlier_sweeps_are_left_out_of_a_sweep_report(tmp_path):
    """A job folder older than the sweep's multirun.yaml (an earlier sweep into the folder) and a run with the
    same config and seed as another (a re-run, a copy) are listed, never pooled as more seeds; a bank's
    summary.json is not a run."""
    from test_report import make_run

    from alsl_cli.reports import runs as rruns
    from alsl_cli.reports import sweep

    folder = tmp_path / "multi"

    def job(name, seed, rate):
        path = folder / name
        (path / ".hydra").mkdir(parents=True)
        (path / ".hydra" / "config.yaml").write_text(yaml.safe_dump({"scenario": {"name": "s"}, "run": {"name": name}}))
        (path / ".hydra" / "overrides.yaml").write_text(yaml.safe_dump([f"seed={seed}", f"method.critic_rate={rate}"]))
        config = {"seed": seed, "method": {"critic_rate": rate}, "run": {"name": name}}
        make_run(path, n=30, seed=seed, summary_extra={"config": config, "input_sha256": ["ab" * 32]})
        return path

    old = job("000-old", 0, 9.0)
    (folder / "multirun.yaml").write_text("hydra: {}\n")
    then = os.stat(folder / "multirun.yaml").st_mtime - 30
    os.utime(old / ".hydra" / "config.yaml", (then, then))
    job("001-a", 0, 0.5)
    job("002-b", 1, 0.5)
    job("003-again", 0, 0.5)   # the same config and seed as 001-a
    found = sweep.collect_sweep(folder)
    states = {i.job: i.state for i in found.issues}
    assert states == {"000-old": "earlier sweep", "003-again": "repeat"}
    assert sorted(e.path.name for e in found.entries) == ["001-a", "002-b"]
    assert found.group_keys == ()   # the earlier sweep's critic_rate 9.0 does not make a group
    (tmp_path / "bank").mkdir()
    (tmp_path / "bank" / "summary.json").write_text("{}")   # a bank's summary, beside its bank.h5: not a run
    (tmp_path / "bank" / "bank.h5").write_bytes(b"")
    runs, _ = rruns.find_runs(tmp_path)
    assert (tmp_path / "bank") not in runs


def test_a_second_sweep_into_a_folder_in_use_is_refused(tmp_path):
    """While a sweep holds its folder, another sweep into it exits 3 with one line naming the holder."""
    import subprocess
    import sys

    from alsl_cli.pipeline.artifacts import folder_lock

    folder = tmp_path / "multi"
    with folder_lock(folder):
        proc = subprocess.run([str(Path(sys.executable).parent / "alsl"), "online-run", "-m", "method=nominal",
                               "seed=0,1", f"hydra.sweep.dir={folder}", f"store.root={tmp_path}", "progress=false"],
                              capture_output=True, text=True, cwd=tmp_path)
    assert proc.returncode == 3 and "Traceback" not in proc.stderr
    assert proc.stderr.strip().splitlines()[-1] == (
        f"alsl online-run: error: {folder} is being swept by another alsl process (pid {os.getpid()}): wait for "
        "it to finish, or give this sweep another hydra.sweep.dir")
    assert not list(folder.glob("0*"))   # no job started


def test_dry_run_needs_a_sweep_and_a_bank_of_another_config_is_refused(ws):
    from conftest import error_line

    error_line(ws.run("online-run", "--dry-run"), "online-run", "--dry-run lists the jobs of a -m sweep: add -m")
    error_line(ws.run("build-task-bank", "bank.tasks=[task01,task01]"), "build-task-bank",
               "bank.tasks", "task01 more than once")


def test_a_user_config_shadowing_alsls_own_and_a_job_folder_outside_the_sweep_are_refused(tmp_path):
    from conftest import CONF, error_line, in_process

    mine = tmp_path / "mine" / "scenario"
    mine.mkdir(parents=True)
    (mine / "uav3.yaml").write_text((CONF / "scenario" / "uav3.yaml").read_text())
    results = in_process(tmp_path / "cli", {
        "shadow": ["online-run", f"hydra.searchpath=[file://{mine.parent}]"],
        "escape": ["online-run", "-m", "seed=0,1", "hydra.sweep.subdir=../out"],
        "absolute": ["online-run", "-m", "seed=0,1", "hydra.sweep.subdir=/tmp/x"],
    })
    error_line(results["shadow"][1], "online-run", f"{mine / 'uav3.yaml'} has the name of alsl's own",
               "scenario/my_uav3")
    for key in ("escape", "absolute"):
        error_line(results[key][1], "online-run", "a job folder must stay inside hydra.sweep.dir")


def test_a_sweep_jobs_report_goes_to_its_store_under_its_sweeps_name(tmp_path):
    from alsl_cli.cli.commands.report import _report_name, _store

    job = tmp_path / "store" / "multirun" / "sweep-x" / "000-uav3-alsl-s0"
    job.mkdir(parents=True)
    (job.parent / "multirun.yaml").write_text("{}")
    assert _store(job, "runs", []) == tmp_path / "store" and _report_name(job) == "sweep-x-000-uav3-alsl-s0"
    assert _store(job, "elsewhere", ["store.root=elsewhere"]) == Path("elsewhere")
    from test_report import make_run

    loose = tmp_path / "a" / "001-r"
    make_run(loose, n=40, summary_extra={"config": {"store": {"root": str(tmp_path / "s")}}})
    assert _store(loose, "runs", []) == tmp_path / "s"   # outside any store: the store its run recorded
    planted = tmp_path / "b" / "001-r"   # a summary no run vouches for records no store (issue 24)
    planted.mkdir(parents=True)
    (planted / "summary.json").write_text(json.dumps({"config": {"store": {"root": str(tmp_path / "s")}}}))
    assert _store(planted, "runs", []) == Path("runs")
    assert _report_name(tmp_path / "store" / "online" / "r") == "r"


def test_a_sweep_over_an_unknown_group_option_is_refused_before_any_job_runs(tmp_path):
    from conftest import error_line, in_process

    results = in_process(tmp_path, {"late": ["online-run", "-m", "method=no_memory,bogus", "seed=0,1"]})
    space, proc = results["late"]
    error_line(proc, "online-run", "method=no_memory,bogus: bogus is not a method option", "no_memory, nominal")
    assert not space.root.exists()   # nothing ran, nothing written


def test_a_collided_job_makes_the_sweep_fail_and_is_named(tmp_path):
    """A job whose complete run collided under run.fail_on_collision=true is not complete for the verdict."""
    found = [jobs.Outcome(tmp_path / "000", jobs.COMPLETE, {}), jobs.Outcome(tmp_path / "001", jobs.COLLIDED, {})]
    assert jobs.verdict(found, 2) == (False, "1 of 2 jobs collided")
    assert jobs.verdict(found[:1], 1) == (True, "1 of 1 jobs complete")
    # the key decides how a run ends, not what it computes: runs differing only in it are one experiment
    assert configdiff.config_changes({"run": {"fail_on_collision": False}}, {"run": {"fail_on_collision": True}}) == []
