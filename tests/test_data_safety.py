"""Data safety (issue 11): names are names, a complete artifact is never replaced by an unfinished one, one writer
per folder, provenance of the bytes used, and the plant as part of every artifact's identity. Each case is one that
lost or mislabelled data before, run through the real CLI where it can be.
"""

from __future__ import annotations

import hashlib
import json
import os
import shutil
import signal
import subprocess
import sys

import pytest
from conftest import (
    ALSL,
    CONF,
    SHORT_RUN,
    SHORT_TASK,
    alsl,
    assert_ok,
    error_line,
    here,
    in_process,
    remount,
)
from test_reliability import DIVERGE

from alsl_cli.pipeline.artifacts import LOCK_FILE, collect_provenance, folder_lock, read_artifact
from alsl_cli.pipeline.errors import ArtifactError


def _sha(path) -> str:
    return hashlib.sha256(path.read_bytes()).hexdigest()


def _store(trained, tmp_path):
    """A private copy of the trained store (offline tasks and the default bank)."""
    store = tmp_path / "store"
    shutil.copytree(trained.root / "offline", store / "offline")
    shutil.copytree(trained.root / "bank", store / "bank")
    return store


# ------------------------------------------------------------------ 1. names are one path component
NAMES = {
    "run name climbing out": (["online-run", "run.name=../bank/default"], "run.name='../bank/default'"),
    "bank name climbing out": (["build-task-bank", "bank.name=../online/uav3-alsl-s0"], "bank.name="),
    "task name climbing out": (["offline-train", "task.name=../task02"], "task.name='../task02'"),
    "absolute run name": (["online-run", "run.name=/tmp/elsewhere"], "run.name='/tmp/elsewhere'"),
    "empty run name": (["online-run", "run.name=''"], "run.name=''"),
    "dot name": (["online-run", "run.name=.."], "run.name='..'"),
    "name over 200 bytes": (["online-run", "run.name=" + "x" * 201], "at most 200 bytes, got 201"),
    "bank task climbing out": (["build-task-bank", "bank.tasks=[task01,../online/x]"], "bank.tasks[1]="),
}


def test_names_are_one_path_component_and_nothing_is_written(tmp_path):
    """run, bank and task names with separators, `..`, a leading dot, nothing at all or over 200 bytes are refused
    (exit 2, one line naming the key and value) before anything is written, by the stage command and by
    check-config (both through the typer app in process: the preflight refuses them before Hydra runs)."""
    from typer.testing import CliRunner

    from alsl_cli.cli.app import app

    done = in_process(tmp_path, {str(i): argv for i, (argv, _) in enumerate(NAMES.values())})
    for i, (key, (argv, needle)) in enumerate(NAMES.items()):
        space, proc = done[str(i)]
        error_line(proc, argv[0], "invalid config", needle, code=2)
        assert not space.root.exists(), key
        check = CliRunner().invoke(app, ["check-config", *argv, f"store.root={space.root}"])
        assert check.exit_code == 2 and needle in check.output and "Traceback" not in check.output, key


# ------------------------------------------------------------------ 2. a complete artifact is never replaced
def test_an_unfinished_online_rerun_is_saved_beside_the_complete_run(ws):
    """A diverged re-run under the name of a complete run is saved as run.diverged.h5 and summary.diverged.json;
    run.h5 and summary.json stay byte for byte; the message names both files."""
    assert_ok(ws.here("online-run", "method=no_memory", *SHORT_RUN, "run.name=r", "progress=false"))
    run = ws.root / "online" / "r"
    before = {f: _sha(run / f) for f in ("run.h5", "summary.json")}
    proc = ws.here("online-run", *DIVERGE, "run.name=r", "run.overwrite=true")   # another config, on purpose
    line = error_line(proc, "online-run", "the run diverged", "run.diverged.h5 and summary.diverged.json",
                      f"beside the complete {run / 'run.h5'}, kept as it was", code=1)
    assert {f: _sha(run / f) for f in before} == before, line
    assert read_artifact(run / "run.diverged.h5", "alsl.run").attrs["status"] == "diverged"
    assert json.loads((run / "summary.diverged.json").read_text())["status"] == "diverged"
    assert json.loads((run / "summary.json").read_text())["status"] == "complete"
    # both can be reported: the folder is the complete run, run=<folder>/run.diverged.h5 the one beside it
    assert_ok(ws.here("report", f"run={run / 'run.diverged.h5'}"))
    assert "**status: diverged**" in (ws.root / "reports" / "r.diverged" / "report.md").read_text()
    for command in ("report", "check-config"):   # another file is not a run: check-config refuses what report does
        args = [command, f"run={run / 'summary.json'}"] if command == "report" else \
            [command, "report", f"run={run / 'summary.json'}"]
        error_line(ws.here(*args), command, "run= takes a run folder", f"run={run}", code=2)


def test_an_unfinished_offline_rerun_keeps_the_complete_task_and_the_bank_builds(ws):
    """A diverged re-training of a complete task03 goes to task.diverged.h5; task.h5 is untouched, so the bank
    still builds from it (before, the bank then refused task03)."""
    assert_ok(ws.here("offline-train", "task=3", *SHORT_TASK, "progress=false"))
    task = ws.root / "offline" / "task03"
    before = _sha(task / "task.h5")
    proc = ws.here("offline-train", "task=3", *SHORT_TASK, "offline.actor_rate=1e6", "critic.floor_error=null",
                  "critic.floor_barrier=null", "control.max=1e9", "progress=false", "offline.overwrite=true")
    error_line(proc, "offline-train", "the run diverged", "task.diverged.h5", "beside the complete", code=1)
    assert _sha(task / "task.h5") == before
    assert read_artifact(task / "task.diverged.h5", "alsl.task").attrs["status"] == "diverged"
    assert_ok(ws.here("build-task-bank", "bank.tasks=[task03]", "bank.frozen_test=false", "progress=false"))


def test_only_a_complete_artifact_is_kept_from_an_unfinished_one(tmp_path):
    """stages._destination: an interrupted or diverged artifact goes beside a complete one of its name, and
    replaces an unfinished, damaged or missing one; a complete one always takes the name."""
    from alsl_cli.pipeline.artifacts import write_artifact
    from alsl_cli.pipeline.stages import _destination

    target = tmp_path / "run.h5"
    prov = collect_provenance([], "x: 1")
    assert _destination(target, "alsl.run", "interrupted") == (target, None)
    write_artifact(target, "alsl.run", {"t": [0.0]}, {"/": {"status": "complete"}}, prov)
    for status in ("interrupted", "diverged"):
        assert _destination(target, "alsl.run", status) == (tmp_path / f"run.{status}.h5", target)
    assert _destination(target, "alsl.run", "complete") == (target, None)
    write_artifact(target, "alsl.run", {"t": [0.0]}, {"/": {"status": "interrupted"}}, prov)
    assert _destination(target, "alsl.run", "diverged") == (target, None)
    target.write_bytes(b"damaged")
    assert _destination(target, "alsl.run", "interrupted") == (target, None)


# ------------------------------------------------------------------ 3. one writer per folder
@pytest.mark.slow
def test_a_second_writer_of_a_run_folder_is_refused_and_a_dead_writer_leaves_no_lock(ws):
    """While one process holds a run folder (here this test, through the stage's own lock), an online-run of the
    same name refuses at once with exit 3 naming the folder and the holder's pid; a holder killed with SIGKILL
    leaves nothing stuck: the next run goes ahead."""
    run = ws.root / "online" / "r"
    args = ["online-run", "method=no_memory", *SHORT_RUN, "run.name=r", "progress=false"]
    with folder_lock(run):
        error_line(ws.run(*args), "online-run", f"{run} is being written by another alsl process (pid {os.getpid()})",
                   code=3)
    assert not (run / "run.h5").exists()
    holder = subprocess.Popen([sys.executable, "-c", "import sys, time; from alsl_cli.pipeline.artifacts import folder_lock\n"
                               "with folder_lock(sys.argv[1]):\n print('held', flush=True); time.sleep(60)",
                               str(run)], stdout=subprocess.PIPE, text=True)
    assert holder.stdout.readline().strip() == "held"
    error_line(ws.run(*args), "online-run", "being written by another alsl process", code=3)
    holder.send_signal(signal.SIGKILL)
    holder.wait(timeout=10)
    assert_ok(ws.run(*args))
    assert json.loads((run / "summary.json").read_text())["status"] == "complete"


def test_two_runs_of_one_name_at_once_never_mix(ws):
    """Two online-runs of one run name and different seeds started together: each either completes or is refused
    (exit 3, one line); the folder holds run.h5 and summary.json of one and the same run, and no Hydra files."""
    args = ["online-run", "method=no_memory", "scenario.horizon=6.0", "run.name=r", "progress=false",
            f"store.root={ws.root}"]
    procs = [subprocess.Popen([str(ALSL), *args, f"seed={s}"],
                              cwd=ws.cwd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
             for s in (1, 2)]
    outs = [p.communicate(timeout=240) for p in procs]
    codes = [p.returncode for p in procs]
    assert sorted(codes) in ([0, 0], [0, 3]), outs
    for p, (_, err) in zip(procs, outs, strict=True):
        if p.returncode == 3:
            assert "being written by another alsl process" in err and err.count("\n") == 1, err
    run = ws.root / "online" / "r"
    seed = json.loads((run / "summary.json").read_text())["seed"]
    assert read_artifact(run / "run.h5", "alsl.run").attrs["seed"] == seed
    assert sorted(p.name for p in run.iterdir()) == [LOCK_FILE, "run.h5", "summary.json"]


def test_a_failed_rerun_leaves_the_folder_as_it_was(ws):
    """A re-run that fails (a missing bank: exit 3) changes nothing in the complete run's folder (before, Hydra
    rewrote its .hydra/); Hydra's log goes under logs/, never into an artifact's folder."""
    assert_ok(ws.here("online-run", "method=no_memory", *SHORT_RUN, "run.name=r", "progress=false"))
    run = ws.root / "online" / "r"
    before = {p.name: _sha(p) for p in run.iterdir() if p.name != LOCK_FILE}
    error_line(ws.run("online-run", "method=alsl", "bank.name=nowhere", *SHORT_RUN, "run.name=r", "progress=false",
                      "run.overwrite=true"),
               "online-run", "bank/nowhere/bank.h5 does not exist", code=3)
    assert {p.name: _sha(p) for p in run.iterdir() if p.name != LOCK_FILE} == before
    assert (ws.root / "logs" / "online" / "r" / "online_run.log").is_file()


def test_a_failed_bank_rebuild_leaves_the_bank_folder_as_it_was(tmp_path, trained):
    """A bank build that fails (a task that does not exist: exit 3) leaves bank.h5, summary.json and everything
    else in the bank's folder as they were (before, Hydra rewrote its .hydra/ there)."""
    store = _store(trained, tmp_path)
    folder = store / "bank" / "default"
    before = {p.name: _sha(p) for p in folder.iterdir() if p.is_file() and p.name != LOCK_FILE}
    error_line(alsl(["build-task-bank", "bank.tasks=[task01,nope]", "bank.overwrite=true", f"store.root={store}",
                     "progress=false"],
                    tmp_path), "build-task-bank", "offline/nope/task.h5 does not exist", code=3)
    assert {p.name: _sha(p) for p in folder.iterdir() if p.is_file() and p.name != LOCK_FILE} == before
    assert not (folder / ".hydra").exists()


# ------------------------------------------------------------------ 4. provenance of the bytes used
def test_provenance_is_of_the_bytes_read_even_if_the_file_changes(tmp_path, trained):
    """An input's sha256 is of the bytes the stage read: rewriting the file afterwards changes neither the
    digest recorded nor whether the provenance can be collected (before: the digest of the new file)."""
    bank = _store(trained, tmp_path) / "bank" / "default" / "bank.h5"
    original = _sha(bank)
    art = read_artifact(bank, "alsl.bank")
    bank.write_bytes(b"rebuilt meanwhile")
    assert art.sha256 == original
    assert collect_provenance([], "", [art]).inputs == {str(bank.resolve()): original}
    bank.unlink()
    assert collect_provenance([], "", [art]).inputs == {str(bank.resolve()): original}
    with pytest.raises(ArtifactError, match="cannot hash"):   # a path alone is hashed when collected
        collect_provenance([], "", [bank])


def test_a_finished_run_is_kept_when_its_bank_disappears_before_the_save(tmp_path, trained, monkeypatch):
    """The bank is removed while the run is in its loop: the run is still saved (before: exit 3, "cannot hash
    bank.h5", the run lost) and its provenance names the bank by the digest of the bytes it recalled from."""
    from hydra import compose, initialize_config_dir

    from alsl_cli.cli.commands import CONF_DIR, container
    from alsl_cli.pipeline import stages
    from alsl_cli.pipeline.config import OnlineConfig, validate

    store = _store(trained, tmp_path)
    bank = store / "bank" / "default" / "bank.h5"
    original = _sha(bank)
    with initialize_config_dir(config_dir=CONF_DIR, version_base="1.3"):
        cfg = validate(container(compose("online_run", overrides=["method=alsl", *SHORT_RUN, f"store.root={store}",
                                                                  "progress=false"])), OnlineConfig)
    run = stages.OnlineSetup.run

    def run_then_remove(self, *args, **kwargs):
        out = run(self, *args, **kwargs)
        bank.unlink()
        return out

    monkeypatch.setattr(stages.OnlineSetup, "run", run_then_remove)
    out = stages.online_run(cfg, [], "x: 1")
    assert not bank.exists() and out.summary.status == "complete"
    assert read_artifact(out.run_file, "alsl.run").attrs["inputs"] == {str(bank.resolve()): original}


# ------------------------------------------------------------------ 5. the plant is part of the identity
def test_a_bank_refuses_a_task_of_another_plant_or_name_and_a_run_a_bank_of_another_plant(tmp_path, trained):
    """task02 retrained with other wind is refused by the bank; a task01 file copied over task02's name too; a run
    on another plant refuses the default bank (each exit 3, one line naming the file and both sides)."""
    store = _store(trained, tmp_path)
    bank = ["build-task-bank", "bank.tasks=[task01,task02]", "bank.frozen_test=false", f"store.root={store}",
            "progress=false", "bank.overwrite=true"]
    assert_ok(here(["offline-train", "task=2", "plant.wind=[0.5,0.0]", *SHORT_TASK, f"store.root={store}",
                    "progress=false", "offline.overwrite=true"], tmp_path))   # another config, on purpose
    error_line(here(bank, tmp_path), "build-task-bank", "task02/task.h5: trained on plant=planar_uav (wind=[0.5, 0.0])",
               "(task01) on plant=planar_uav (wind=[0.0, 0.0])", "one plant", code=3)
    shutil.copy(store / "offline" / "task01" / "task.h5", store / "offline" / "task02" / "task.h5")
    error_line(here(bank, tmp_path), "build-task-bank", "task02/task.h5 holds task 'task01', not 'task02'", code=3)
    run = here(["online-run", "method=alsl", "plant.wind=[0.3,0.0]", *SHORT_RUN, f"store.root={store}",
                "progress=false"], tmp_path)
    error_line(run, "online-run", "bank/default/bank.h5: its tasks were learned on plant=planar_uav (wind=[0.0, 0.0])",
               "this run uses plant=planar_uav (wind=[0.3, 0.0])", code=3)
    shutil.copytree(store / "bank" / "default", store / "bank" / "other")   # a bank copied under another name
    error_line(here(["online-run", "method=alsl", "bank.name=other", *SHORT_RUN, f"store.root={store}",
                     "progress=false"], tmp_path), "online-run", "other/bank.h5 holds bank 'default', not 'other'",
               code=3)
    # another cost: the two descriptions differ where the costs do (before, both read "Q diag [1.0, 1.0]")
    other = here(["online-run", "method=alsl", "cost.R=3.0", *SHORT_RUN, f"store.root={store}", "progress=false"],
                 tmp_path)
    error_line(other, "online-run", "learned with cost=paper (Q diag [1.0, 1.0], R^-1 diag [0.666667, 0.666667]",
               "this run uses cost=paper (Q diag [1.0, 1.0], R^-1 diag [0.333333, 0.333333]", code=3)
    assert not (store / "online").exists() or not list((store / "online").rglob("run.h5"))


def test_training_waits_for_its_obstacle_and_a_bank_refuses_a_task_without_spread(tmp_path, trained):
    """offline.early_stop=any with a threshold the start already meets stops task01 at its first checkpoint
    (t = 0, before its obstacle is in range: the critic has learned one step); the default (sensed) trains on
    until every episode has sensed it. One critic sample is a point, not a distribution: build-task-bank
    refuses it (exit 3, one line naming the file and what to do)."""
    import h5py

    store = _store(trained, tmp_path)
    common = ["offline-train", "task=1", *SHORT_TASK, "offline.threshold=1e-3", f"store.root={store}",
              "progress=false", "offline.overwrite=true"]
    task = store / "offline" / "task01" / "task.h5"
    for mode, stop, at_zero in (("any", "threshold", True), ("sensed", "cap", False)):
        assert_ok(here([*common, f"offline.early_stop={mode}"], tmp_path))
        with h5py.File(task) as f:
            assert f.attrs["stop_reason"] == stop and (f.attrs["t_end"] == 0.0) == at_zero, mode
    assert_ok(here([*common, "offline.samples=1"], tmp_path))
    bank = ["build-task-bank", "bank.tasks=[task01,task02]", "bank.frozen_test=false", f"store.root={store}",
            "progress=false", "bank.overwrite=true"]
    error_line(here(bank, tmp_path), "build-task-bank", "task01/task.h5: its 1 critic weight samples have no spread",
               "offline.samples >= 2", code=3)


# ------------------------------------------------------------------ found by the hostile pass
@pytest.mark.slow
def test_a_full_disk_while_a_run_is_saved_is_one_line_and_the_complete_run_stays(tmp_path, mounts):
    """A disk that fills while run.h5 is written: exit 3 naming run.h5 (before: libhdf5 failed mid-flush and the
    process died of SIGSEGV, 200 lines of tracebacks); the complete run of that name is untouched."""
    disk = mounts(tmp_path / "disk", "size=2m")
    args = ["online-run", "method=no_memory", *SHORT_RUN, "run.name=r", f"store.root={disk}", "progress=false"]
    assert_ok(alsl(args, tmp_path))
    run = disk / "online" / "r"
    before = _sha(run / "run.h5")
    free = os.statvfs(disk).f_bavail * os.statvfs(disk).f_frsize
    (disk / "filler").write_bytes(b"\0" * (free - 40 * 1024))   # room for the log, not for a run.h5 (~100 KiB)
    proc = alsl([*args, "seed=1", "run.overwrite=true"], tmp_path)   # another seed into r, on purpose
    error_line(proc, "online-run", f"cannot create or write {run / 'run.h5'}: No space left on device", code=3)
    assert _sha(run / "run.h5") == before and not [p for p in run.iterdir() if p.name.endswith(".tmp")]


def test_a_read_only_store_with_its_logs_already_there_is_exit_3_naming_the_log(tmp_path, mounts):
    """A store used before, then mounted read-only: Hydra cannot open the run's existing log (before: exit 2,
    "Unable to configure handler 'file'", no path)."""
    store = mounts(tmp_path / "ro", "size=2m")
    args = ["online-run", "method=no_memory", *SHORT_RUN, f"store.root={store}", "progress=false"]
    assert_ok(alsl(args, tmp_path))
    remount(store, "ro")
    log = store / "logs" / "online" / "uav3-no_memory-s0" / "online_run.log"
    error_line(alsl(args, tmp_path), "online-run", f"cannot create or write {log}: Read-only file system", code=3)


def test_a_summary_of_another_run_beside_a_run_is_refused_by_every_reader(ws):
    """run.h5 of one run and summary.json of another (a writer killed between its two renames): report refuses
    the run, compare leaves it out and says why (before: each showed the other run's numbers as this one's)."""
    for name, seed in (("a", 0), ("b", 1)):
        assert_ok(ws.here("online-run", "method=no_memory", *SHORT_RUN, f"run.name={name}", f"seed={seed}",
                         "progress=false"))
    online = ws.root / "online"
    shutil.copy(online / "b" / "summary.json", online / "a" / "summary.json")
    error_line(ws.here("report", f"run={online / 'a'}"), "report",
               f"{online / 'a' / 'summary.json'} is not the summary of the run.h5 beside it", code=3)
    assert_ok(ws.here("report", f"compare={online}", f"out={ws.root / 'cmp'}"))
    text = (ws.root / "cmp" / "comparison.md").read_text()
    assert "is not the summary of the run.h5 beside it" in text


def test_readers_of_odd_files_answer_with_one_artifact_error(tmp_path, monkeypatch):
    """A summary nested 100,000 deep (before: RecursionError, exit 70), an artifact too large for the process's
    memory (before: MemoryError, a traceback), costs that differ in the 7th digit (before: taken as equal), and a
    search-path folder that does not exist (before: Hydra's warning, then another config)."""
    from alsl_cli.pipeline.stages import _same_cost
    from alsl_cli.pipeline.summary import read_run_summary
    from alsl_cli.pipeline.yaml_guard import check_search_path

    (tmp_path / "summary.json").write_text("[" * 100_000 + "]" * 100_000)
    with pytest.raises(ArtifactError, match="nested 100000 levels deep"):
        read_run_summary(tmp_path)
    big = tmp_path / "run.h5"
    big.write_bytes(b"\0" * 1024)
    monkeypatch.setattr(type(big), "read_bytes", lambda self: (_ for _ in ()).throw(MemoryError()))
    with pytest.raises(ArtifactError, match="1024 bytes do not fit in this process's memory"):
        read_artifact(big, "alsl.run")
    cost = {"Q": [[1.0]], "R_inv": [[0.5]], "barrier_gain": 1.0}
    assert _same_cost(cost, dict(cost))
    assert not _same_cost(cost, {**cost, "Q": [[1.0000001]]})
    from alsl_cli.pipeline.errors import ConfigError
    with pytest.raises(ConfigError, match="nowhere does not exist"):
        check_search_path([f"hydra.searchpath=[file://{tmp_path / 'nowhere'}]"])


def test_a_refused_run_leaves_no_folder(tmp_path):
    """A run refused once its folder is locked (here: no bank to consolidate toward) leaves neither its folder nor
    the store folders it created (before: an empty <root>/online/<run> holding only .alsl.lock)."""
    from conftest import online_config

    from alsl_cli.pipeline import stages

    root = tmp_path / "store"
    cfg = online_config(f"store.root={root}", "scenario.horizon=0.1", "scenario.dt=0.01")
    with pytest.raises(ArtifactError, match="bank.h5 does not exist"):
        stages.online_run(cfg, [], "{}")
    assert not root.exists(), sorted(p.relative_to(tmp_path) for p in tmp_path.rglob("*"))


@pytest.mark.kernel_free
def test_the_lock_removes_only_the_empty_folders_it_created(tmp_path):
    """folder_lock removes, on the way out, the folders it created when they hold nothing but its lock; a folder
    that existed, or that holds anything else, stays with its lock (one lock file per folder for its writers)."""
    made = tmp_path / "a" / "b" / "run"
    with pytest.raises(RuntimeError), folder_lock(made):
        raise RuntimeError("refused")
    assert not (tmp_path / "a").exists()
    kept = tmp_path / "kept"
    kept.mkdir()
    with folder_lock(kept):
        pass
    assert sorted(p.name for p in kept.iterdir()) == [LOCK_FILE]
    with folder_lock(made) as folder:
        (folder / "run.h5").write_bytes(b"x")
    assert sorted(p.name for p in made.iterdir()) == [LOCK_FILE, "run.h5"]
    # a second writer, refused while the lock is held, leaves the holder's lock and folder alone
    fresh = tmp_path / "fresh"
    with folder_lock(fresh):
        with pytest.raises(ArtifactError, match="being written by another"), folder_lock(fresh):
            pass
        assert (fresh / LOCK_FILE).exists()


def test_a_frozen_test_past_the_memory_budget_is_refused(trained, tmp_path, monkeypatch):
    """bank.frozen_episodes is checked on each task's own grid, as offline.samples was at training (the budget
    scaled down to 1 MB here, the arithmetic the same): too many episodes exit 2 naming the key and the task
    (before: any count within its bound was run, 1000 episodes of a long grid past any memory); 8 build."""
    from hydra import compose, initialize_config_dir
    from omegaconf import OmegaConf

    from alsl_cli.pipeline import config, stages
    from alsl_cli.pipeline.errors import ConfigError

    w = trained.copy(tmp_path)

    def bank(episodes: int):
        with initialize_config_dir(config_dir=str(CONF), version_base="1.3"):
            data = OmegaConf.to_container(compose("build_task_bank", [
                f"store.root={w.root}", "bank.name=small", "bank.tasks=[task01]",
                f"bank.frozen_episodes={episodes}"]), resolve=True)
        data.pop("hydra", None)
        return config.validate(data, config.BankConfig)

    monkeypatch.setattr(config, "MEMORY_BUDGET", 2**20)
    with pytest.raises(ConfigError, match=r"bank.frozen_episodes=1000: the records of 1000 x 101 steps.*task "
                                          r"task01.*task.dt=0.01"):
        stages.build_task_bank(bank(1000), [], "{}")
    assert not (w.root / "bank" / "small").exists()
    assert stages.build_task_bank(bank(8), [], "{}").exists()
