"""Reliability (issue 6): a diverged or interrupted run (online or offline) is saved, marked, reported, and the
process exits non-zero with one line: 1 diverged, 130 Ctrl-C (SIGINT), 143 SIGTERM. Crash safety (SIGKILL mid-write),
resumable offline training, determinism across processes, concurrent readers of a bank being rebuilt."""

from __future__ import annotations

import json
import shutil
import signal
import subprocess
import time

import h5py
import numpy as np
import pytest
from conftest import (
    ALSL,
    SHORT_RUN,
    SHORT_TASK,
    TASKS,
    _env,
    alsl,
    assert_ok,
    error_line,
    here,
    in_stage,
    invoke,
    run_batch,
)

from alsl_cli.pipeline.artifacts import read_artifact, sha256_file

DIVERGE = ("method=no_memory", "method.critic_rate=1e6", "critic.floor_error=null", "critic.floor_barrier=null",
           "control.max=1e9", "scenario.horizon=3.0", "scenario.dt=0.01", "progress=false")


def test_a_diverged_run_is_saved_marked_and_exits_1(tmp_path):
    proc = alsl(["online-run", *DIVERGE, f"store.root={tmp_path}"], tmp_path)
    line = error_line(proc, "online-run", "diverged at t = ", "(step ", "tracking error", "summary.json", code=1)
    run = tmp_path / "online" / "uav3-no_memory-s0"
    s = json.loads((run / "summary.json").read_text())
    assert s["status"] == "diverged" and s["diverged"]["step"] < 300 and s["diverged"]["t"] == s["t_end"]
    assert f"step {s['diverged']['step']}" in line
    rep = assert_ok(here(["report", f"run={run}", f"store.root={tmp_path}"], tmp_path))
    assert "diverged" in (tmp_path / "reports" / run.name / "report.md").read_text() and rep.returncode == 0


def test_a_diverged_run_does_not_stop_a_sweep(tmp_path):
    """In a -m sweep the diverged job prints its line; the next job still runs; the sweep then exits 1 counting
    it."""
    proc = alsl(["online-run", "-m", *DIVERGE, "method.critic_rate=1e6,1.0", f"store.root={tmp_path}",
                 f"hydra.sweep.dir={tmp_path / 'multi'}"], tmp_path)
    assert proc.returncode == 1, proc.stderr
    assert "diverged at t =" in proc.stderr and "1 of 2 jobs diverged" in proc.stderr.splitlines()[-1]
    status = {p.parent.name: json.loads(p.read_text())["status"] for p in (tmp_path / "multi").glob("*/summary.json")}
    assert status == {"000-uav3-no_memory-s0": "diverged", "001-uav3-no_memory-s0": "complete"}


@pytest.mark.slow
@pytest.mark.parametrize("sig,code", [(signal.SIGTERM, 143), (signal.SIGINT, 130)])
def test_a_signal_stops_the_run_within_a_second_and_saves_it(tmp_path, sig, code):
    """The numpy engine takes about 15 s for uav3: the signal arrives mid-run; the run stops, is written with
    status interrupted and the time it reached, and a report of it says it is partial. Ctrl-C comes three times
    (an impatient user): the ones after the first do not cut the save short (before: the run was lost and the
    message said nothing had been written)."""
    args = [str(ALSL), "online-run", "run.engine=numpy", "method=no_memory", f"store.root={tmp_path}",
            "progress=false"]
    p = subprocess.Popen(args, cwd=tmp_path, env=_env(False), stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                         text=True)
    run = tmp_path / "online" / "uav3-no_memory-s0"
    lock = run / ".alsl.lock"
    deadline = time.time() + 60
    while not lock.exists() and time.time() < deadline:  # the stage locked its run folder: the job has started
        time.sleep(0.1)
    # past the setup (the critic's LQR start, the actor fit): 2 s was not enough at a load average of 5 on 2 cores
    time.sleep(4.0)
    sent = time.time()
    p.send_signal(sig)
    for _ in range(2 if sig == signal.SIGINT else 0):
        time.sleep(0.05)
        p.send_signal(sig)
    out, err = p.communicate(timeout=60)
    assert p.returncode == code, err
    assert time.time() - sent < 3       # the save and the report table included; the loop itself stops at once
    assert "interrupted at t = " in err and "Traceback" not in err
    s = json.loads((run / "summary.json").read_text())
    assert s["status"] == "interrupted" and 0 < s["t_end"] < 20.0
    assert_ok(here(["report", f"run={run}", f"store.root={tmp_path}"], tmp_path))
    assert "interrupted" in (tmp_path / "reports" / run.name / "report.md").read_text()


WRITER = """
import sys, numpy as np
from alsl_cli.pipeline.artifacts import collect_provenance, write_artifact
path = sys.argv[1]
prov = collect_provenance([], "x: 1")
big = np.random.default_rng(0).normal(size=(1500, 1000))          # 12 MB: a write takes a while
for i in range(10**6):
    write_artifact(path, "alsl.task", {"big": big, "counter": np.array([i])}, {"/": {"task": "t"}}, prov)
    print(i, flush=True)
"""


def test_sigkill_during_a_write_leaves_the_previous_artifact_intact(tmp_path):
    """A writer killed with SIGKILL in the middle of rewriting an artifact: the file under the final name is the
    previous complete artifact (readable, `complete`), never a torn one; the stray temporary file is not an
    artifact and `alsl inspect` of the real one works."""
    import sys

    path = tmp_path / "task.h5"
    p = subprocess.Popen([sys.executable, "-c", WRITER, str(path)], stdout=subprocess.PIPE, text=True, cwd=tmp_path)
    written = [int(p.stdout.readline()) for _ in range(2)]        # two complete writes ...
    time.sleep(0.05)                                               # ... and the third one under way
    p.kill()
    p.wait(timeout=30)
    art = read_artifact(path, "alsl.task")
    assert art["counter"][0] >= written[-1] and art["big"].shape == (1500, 1000)
    strays = [q for q in tmp_path.iterdir() if q.name.startswith(".task.h5.") and q.name.endswith(".tmp")]
    assert all(q != path for q in strays)
    proc = assert_ok(invoke("inspect", path))   # in process: inspect never reaches Hydra
    assert "complete:  yes" in proc.stdout
    listing = assert_ok(invoke("inspect", tmp_path)).stdout   # the folder, strays included
    assert "task.h5  alsl.task 1.1.0, complete" in listing
    for q in strays:
        assert f"{q.name}  ignored: the temporary file of a write that did not finish" in listing


# ------------------------------------------------------------------ divergence: the weight bound, offline too
def test_a_weight_past_the_bound_stops_the_run_in_both_engines(tmp_path):
    """run.diverge_weight: with a huge critic rate the weights pass 100 long before anything is NaN; both engines
    stop there, name the weight and the bound, save the run marked diverged and exit 1."""
    cases = {e: ["online-run", *DIVERGE, "run.diverge_weight=100", f"run.engine={e}"] for e in ("numba", "numpy")}
    steps = {}
    for engine, (space, proc) in run_batch(tmp_path, cases).items():
        line = error_line(proc, "online-run", "diverged at t = ", "critic weight |W[", "run.diverge_weight = 100",
                          code=1)
        s = json.loads((space.root / "online" / "uav3-no_memory-s0" / "summary.json").read_text())
        assert s["status"] == "diverged" and "run.diverge_weight" in s["diverged"]["cause"], line
        steps[engine] = s["diverged"]["step"]
    assert steps["numba"] == steps["numpy"] < 300


def test_a_diverged_offline_training_is_saved_marked_and_exits_1(ws):
    proc = ws.run("offline-train", "task=3", *SHORT_TASK, "offline.actor_rate=1e6", "critic.floor_error=null",
                  "critic.floor_barrier=null", "control.max=1e9", "progress=false")
    error_line(proc, "offline-train", "the run diverged (episode ", "saved and marked diverged", code=1)
    art = read_artifact(ws.root / "offline" / "task03" / "task.h5", "alsl.task")
    assert art.attrs["status"] == "diverged" and np.all(np.isfinite(art["critic/weights"]))


# ------------------------------------------------------------------ interrupts in offline-train
def _start(args, cwd):
    return subprocess.Popen([str(ALSL), *args], cwd=cwd, env=_env(False), stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True)


def _wait_for(path, timeout=60.0):
    deadline = time.time() + timeout
    while not path.exists() and time.time() < deadline:
        time.sleep(0.05)
    assert path.exists(), f"{path} did not appear"


@pytest.mark.slow
def test_a_signal_stops_offline_training_and_saves_it(tmp_path, sig=signal.SIGTERM, code=143):
    """Training with the numpy engine at dt = 0.1 ms takes about 30 s: SIGTERM 2 s in (a node going down; Ctrl-C
    takes the same path, tested with online-run) stops it at the next step; task.h5 is written with status
    interrupted and the time reached, a report of the task folder says so, and build-task-bank refuses the
    unfinished task (exit 3)."""
    task = tmp_path / "offline" / "task03"
    p = _start(["offline-train", "task=3", "offline.engine=numpy", "task.dt=0.0001", f"store.root={tmp_path}",
                "progress=false"], tmp_path)
    _wait_for(task / ".alsl.lock")
    time.sleep(4.0)   # past the first checkpoint (about 1 s; 2 s was not enough at a load average of 5)
    sent = time.time()
    p.send_signal(sig)
    _, err = p.communicate(timeout=60)
    assert p.returncode == code, err
    assert time.time() - sent < 3       # the save included: the loop stops at the next step
    assert "the run interrupted at t = " in err and "of 6 s" in err and "Traceback" not in err
    art = read_artifact(task / "task.h5", "alsl.task")
    assert art.attrs["status"] == "interrupted" and 0 < art.attrs["t_end"] < 6.0
    assert art["train/checkpoints"][-1] == pytest.approx(art.attrs["t_end"])
    assert_ok(here(["report", f"run={task}", f"store.root={tmp_path}"], tmp_path))
    text = (tmp_path / "reports" / "task03" / "report.md").read_text()
    assert "**status: interrupted**" in text and (tmp_path / "reports" / "task03" / "training.png").stat().st_size
    error_line(alsl(["build-task-bank", "bank.tasks=[task03]", f"store.root={tmp_path}"], tmp_path),
               "build-task-bank", "task03/task.h5 is interrupted", "offline.resume=true", code=3)


# ------------------------------------------------------------------ resumable offline training
@pytest.mark.slow
def test_an_interrupted_multirun_resumes_where_it_stopped(tmp_path):
    """offline-train -m over the ten tasks, stopped by SIGTERM once three are written; the rerun with
    offline.resume=true keeps the complete tasks (same config hash: files untouched) and trains the rest; a task
    whose config changed is trained again."""
    short = ["task.horizon=0.5", "task.dt=0.01", "offline.samples=2"]
    args = ["offline-train", "-m", "task=glob(task*)", *short, f"store.root={tmp_path}", "progress=false"]
    p = _start(args, tmp_path)
    files = {t: tmp_path / "offline" / t / "task.h5" for t in TASKS}
    deadline = time.time() + 120
    while sum(f.exists() for f in files.values()) < 3 and time.time() < deadline:
        time.sleep(0.02)
    p.send_signal(signal.SIGTERM)
    p.communicate(timeout=60)
    assert p.returncode != 0
    kept = {}
    for t, f in files.items():
        if f.exists() and read_artifact(f, "alsl.task").attrs["status"] == "complete":
            kept[t] = (f.stat().st_mtime_ns, f.stat().st_ino)
    assert 3 <= len(kept) < len(TASKS)
    proc = assert_ok(alsl([*args, "offline.resume=true"], tmp_path))
    skipped = {t for t in TASKS if f"offline-train {t}: skipped, complete, same config" in proc.stdout}
    assert skipped == set(kept)
    for t, f in files.items():
        assert read_artifact(f, "alsl.task").attrs["status"] == "complete"
        if t in kept:
            assert (f.stat().st_mtime_ns, f.stat().st_ino) == kept[t], f"{t} was rewritten"
    first = sorted(kept)[0]
    again = assert_ok(alsl(["offline-train", f"task={first}", *short, "offline.samples=3", "offline.resume=true",
                            f"store.root={tmp_path}", "progress=false"], tmp_path))
    assert "skipped" not in again.stdout and files[first].stat().st_ino != kept[first][1]
    assert read_artifact(files[first], "alsl.task")["critic/samples"].shape[0] == 3


# ------------------------------------------------------------------ determinism across processes
def _digest(proc) -> str:
    line = next(ln for ln in proc.stdout.splitlines() if ln.strip().startswith("data:"))
    return line.split("sha256:")[1].split()[0]


@pytest.mark.slow
def test_same_config_and_seed_give_byte_identical_data_in_two_processes(tmp_path):
    """Two processes with one config and seed write artifacts with one data digest (every dataset's bytes;
    provenance and its timestamps excluded); another seed gives another digest. Offline training and online run."""
    offline = ["offline-train", "task=task03", *SHORT_TASK, "progress=false"]
    online = ["online-run", "method=no_memory", *SHORT_RUN, "progress=false"]
    done = run_batch(tmp_path, {"off_a": offline, "off_b": offline, "on_a": online, "on_b": online})
    # another seed gives another digest: that needs no second process
    done |= in_stage(tmp_path, {"off_seed": [*offline, "seed=1"], "on_seed": [*online, "seed=1"]})
    digests = {}
    for key, (space, proc) in done.items():
        assert_ok(proc)
        art = (space.root / "offline" / "task03" / "task.h5" if key.startswith("off")
               else next((space.root / "online").glob("*/run.h5")))
        digests[key] = _digest(assert_ok(invoke("inspect", art)))   # in process: the runs were the processes
    assert digests["off_a"] == digests["off_b"] != digests["off_seed"]
    assert digests["on_a"] == digests["on_b"] != digests["on_seed"]


# ------------------------------------------------------------------ concurrency
@pytest.mark.slow
def test_runs_read_one_bank_while_it_is_rebuilt(trained, tmp_path):
    """Two online-runs read one bank at once (writing different runs) while build-task-bank rewrites that bank and
    this test reads it in a loop: every process completes, every read sees a whole artifact (the old or the new),
    and each run's provenance names the bank file it read by a digest of one of the two."""
    store = tmp_path / "store"
    shutil.copytree(trained.root / "offline", store / "offline")
    shutil.copytree(trained.root / "bank", store / "bank")
    bank = store / "bank" / "default" / "bank.h5"
    old = sha256_file(bank)
    run = ["online-run", "method=alsl", *SHORT_RUN, f"store.root={store}", "progress=false"]
    procs = [_start([*run, "run.name=a"], tmp_path), _start([*run, "run.name=b"], tmp_path),
             _start(["build-task-bank", "bank.frozen_episodes=4", "bank.overwrite=true", f"store.root={store}",
                     "progress=false"], tmp_path)]
    reads = 0
    while procs[2].poll() is None:
        assert read_artifact(bank, "alsl.bank")["exponents"].shape[0] > 0
        reads += 1
    outs = [p.communicate(timeout=120) for p in procs]
    assert [p.returncode for p in procs] == [0, 0, 0], [o[1] for o in outs]
    new = sha256_file(bank)
    assert reads > 0 and new != old   # the bank really was rewritten (4 frozen-test episodes instead of 8)
    for name in ("a", "b"):
        s = json.loads((store / "online" / name / "summary.json").read_text())
        assert s["status"] == "complete"
        inputs = read_artifact(store / "online" / name / "run.h5", "alsl.run").attrs["inputs"]
        assert inputs[str(bank.resolve())] in (old, new)
    assert not [p for p in bank.parent.iterdir() if p.name.endswith(".tmp")]


# ------------------------------------------------------------------ stray temporary files
def test_inspect_of_a_folder_lists_artifacts_and_ignores_stray_temporary_files(tmp_path):
    from alsl_cli.pipeline.artifacts import collect_provenance, write_artifact

    prov = collect_provenance([], "x: 1")
    write_artifact(tmp_path / "a" / "task.h5", "alsl.task", {"w": np.ones(3)}, {"/": {"status": "complete"}}, prov)
    (tmp_path / "a" / ".task.h5.k3j4.tmp").write_bytes(b"\x89HDF\r\n")   # a killed writer's leftover
    with h5py.File(tmp_path / "b.h5", "w") as f:
        f["x"] = np.zeros(2)
    out = assert_ok(alsl(["inspect", tmp_path], tmp_path)).stdout
    assert "a/task.h5  alsl.task 1.1.0, complete, status complete" in out
    assert "a/.task.h5.k3j4.tmp  ignored: the temporary file of a write that did not finish" in out
    assert "b.h5  is not an alsl artifact" in out
    assert read_artifact(tmp_path / "a" / "task.h5", "alsl.task")["w"].shape == (3,)
