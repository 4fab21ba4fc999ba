"""Runs that stop part-way lose nothing (issue 24, items 6 and 7).

A user plant (plant.target) whose f or g raises mid-run (sys.exit included), or returns complex numbers or a
wrong shape for some batch sizes: the run so far is saved and marked diverged, the command exits 1 with one line
naming plant.target and the call, on the numpy engine and on the compiled one (where an exception becomes NaN).
The loop is saved before the metrics after it: an interrupt (Ctrl-C) or a failure there loses none of it. Ctrl-C
on a joblib or submitit_local sweep keeps what the basic launcher keeps: the running jobs' partial runs, every
job's marker, the table, exit 130.
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pytest
from conftest import ALSL, _env, error_line, here

from alsl_cli.model.plants import Plant
from alsl_cli.pipeline import stages
from alsl_cli.pipeline.artifacts import read_artifact

# uav3's reference passes y = 5 m at t = 2.6 s; the plants below fail for one state there (the setup and the
# validation evaluate them at the start, y = 3 m, and at batches of states, where they are right)
SHORT = ("scenario.horizon=6.0", "scenario.dt=0.01", "method=no_memory", "progress=false")
FAILS_AT = 2.6


@dataclass(frozen=True)
class Drifting(Plant):
    """A planar vehicle whose f is a slight drag: x' = -0.1 x + u."""

    n: int = 2
    m: int = 2

    def f(self, x):
        return -0.1 * np.asarray(x, dtype=float)

    def g(self, x):
        return np.broadcast_to(np.eye(2), np.shape(x)[:-1] + (2, 2))


def _far(x) -> bool:
    """One state (not a batch) past y = 5 m: what the numpy engine's step evaluates from t = 2.6 s on."""
    return np.ndim(x) == 1 and x[1] > 5.0


@dataclass(frozen=True)
class RaisesMidRun(Drifting):
    """f raises ValueError past y = 5 m."""

    def f(self, x):
        if _far(x):
            raise ValueError("no data past y = 5 m")
        return -0.1 * np.asarray(x, dtype=float)


@dataclass(frozen=True)
class ExitsMidRun(Drifting):
    """g calls sys.exit(0) past y = 5 m (before: exit 0, nothing saved, no line)."""

    def g(self, x):
        if _far(x):
            sys.exit(0)
        return np.broadcast_to(np.eye(2), np.shape(x)[:-1] + (2, 2))


@dataclass(frozen=True)
class ComplexMidRun(Drifting):
    """f turns complex past y = 5 m (a square root of a negative number, say)."""

    def f(self, x):
        out = -0.1 * np.asarray(x, dtype=float)
        return out + 1e-3j if _far(x) else out


@dataclass(frozen=True)
class WrongForManyStates(Drifting):
    """g right for one state and small batches, of shape (..., 2, 3) for a batch of 256 states (the probe states
    a run remembers a task by, which it evaluates after the loop)."""

    def g(self, x):
        cols = 3 if np.ndim(x) == 2 and np.shape(x)[0] == 256 else 2
        return np.broadcast_to(np.eye(2, cols), np.shape(x)[:-1] + (2, cols))


@dataclass(frozen=True)
class RaisesCompiled(Drifting):
    """f raises past y = 5 m for one state, in numpy (x of shape (n,)) as in the compiled kernel (a (1, n) row):
    numba compiles the raise, and the kernel's wrapper turns it into NaN."""

    def f(self, x):
        if x.size == x.shape[-1] and x[..., 1].max() > 5.0:
            raise ValueError("no data past y = 5 m")
        return -0.1 * x


def _target(name: str) -> tuple[str, str]:
    return "plant=custom", f"plant.target=test_stopped_runs:{name}"


def _summary(root: Path) -> dict:
    return json.loads((root / "online" / "uav3-no_memory-s0" / "summary.json").read_text())


@pytest.mark.parametrize("name,call,what", [
    ("RaisesMidRun", "f(x)", "raised ValueError: no data past y = 5 m"),
    ("ExitsMidRun", "g(x)", "raised SystemExit: 0"),
    ("ComplexMidRun", "f(x)", "returned complex128 values for x of shape (2,); expected real numbers"),
])
def test_a_user_plant_failing_mid_run_saves_the_run_and_names_the_call(tmp_path, name, call, what):
    """Before: exit 70 naming no plant (raise, complex) or exit 0 with nothing saved and no line (sys.exit). Now
    the steps before the failing one are saved, marked diverged at its time, and the line names the plant and the
    call."""
    proc = here(["online-run", *_target(name), *SHORT, "run.engine=numpy", f"store.root={tmp_path}"], tmp_path)
    line = error_line(proc, "online-run", f"diverged at t = {FAILS_AT:.3f} s (step 260)",
                      f"plant.target='test_stopped_runs:{name}': {call} {what}", "saved and marked diverged",
                      code=1)
    s = _summary(tmp_path)
    assert s["status"] == "diverged" and s["diverged"]["step"] == 260 and f"{call} {what}" in s["diverged"]["cause"]
    assert s["t_end"] == pytest.approx(FAILS_AT - 0.01) and s["metrics_missing"] is None, line
    art = read_artifact(tmp_path / "online" / "uav3-no_memory-s0" / "run.h5", "alsl.run")
    assert art.attrs["status"] == "diverged" and art["x"].shape == (260, 2) and np.all(np.isfinite(art["x"]))


def test_a_plant_wrong_for_a_batch_size_after_the_loop_is_named(tmp_path):
    """The loop completes; remembering its task evaluates g at 256 states, where its shape is wrong (before:
    exit 70, `matmul: Input operand 1 has a mismatch`, nothing saved): saved, diverged at the last step, exit 1."""
    proc = here(["online-run", *_target("WrongForManyStates"), *SHORT, "run.engine=numpy",
                 f"store.root={tmp_path}"], tmp_path)
    error_line(proc, "online-run", "diverged at t = 6.000 s (step 600)",
               "plant.target='test_stopped_runs:WrongForManyStates'",
               "g(x) returned shape (256, 2, 3) for x of shape (256, 2); expected (256, 2, 2)", code=1)
    s = _summary(tmp_path)
    assert s["status"] == "diverged" and s["t_end"] == 6.0


def test_a_compiled_user_plant_that_raises_is_named_too(tmp_path):
    """On numba the raise becomes NaN in the kernel (before: exit 70 `ValueError: no data` from the numpy
    evaluation after the loop, nothing saved): the step is taken again in numpy to name the call."""
    proc = here(["online-run", *_target("RaisesCompiled"), *SHORT, "run.engine=numba", f"store.root={tmp_path}"],
                tmp_path)
    error_line(proc, "online-run", f"diverged at t = {FAILS_AT:.3f} s (step 260)", "the state is not finite",
               "plant.target='test_stopped_runs:RaisesCompiled': f(x) raised ValueError: no data past y = 5 m",
               code=1)
    s = _summary(tmp_path)
    assert s["status"] == "diverged" and s["timing"]["engine"] == "numba"


def test_a_plant_failing_before_the_loop_exits_1_naming_it(tmp_path):
    """A shape wrong for the grid's batch (the 256 steps of the reference at once) fails in the setup: nothing to
    save, exit 1 and one line naming the plant (before: exit 70, `operands could not be broadcast`)."""
    proc = here(["online-run", *_target("WrongForManyStates"), *SHORT, "scenario.horizon=2.55",
                 "run.engine=numpy", f"store.root={tmp_path}"], tmp_path)
    error_line(proc, "online-run", "plant.target='test_stopped_runs:WrongForManyStates': g(x) returned shape "
               "(256, 2, 3)", code=1)
    assert not (tmp_path / "online" / "uav3-no_memory-s0" / "run.h5").exists()


@dataclass(frozen=True)
class ExitsInEpisodes(Drifting):
    """f calls sys.exit(0) for the batch of the four training episodes (the contract check's batch is 3)."""

    def f(self, x):
        if np.ndim(x) == 2 and np.shape(x)[0] == 4:
            sys.exit(0)
        return -0.1 * np.asarray(x, dtype=float)


def test_a_user_plant_exiting_in_offline_training_exits_1_naming_it(tmp_path):
    """Before: exit 0, no task.h5, no line. The training keeps no partial weights of a failed plant: one line."""
    proc = here(["offline-train", "task=3", "task.horizon=1.0", "task.dt=0.01", "offline.samples=4",
                 "offline.engine=numpy", *_target("ExitsInEpisodes"), "progress=false", f"store.root={tmp_path}"],
                tmp_path)
    error_line(proc, "offline-train", "plant.target='test_stopped_runs:ExitsInEpisodes': f(x) raised SystemExit: 0",
               code=1)


# ------------------------------------------------------------------ the metrics after the loop
def _raising(exc):
    calls = []

    def metric(*args, **kwargs):
        calls.append(args)
        raise exc
    return metric, calls


def test_ctrl_c_in_the_metrics_after_the_loop_keeps_the_finished_loop(tmp_path, monkeypatch):
    """Before: "interrupted before there was anything to save; nothing written". The loop is saved complete first;
    its summary says the metrics are missing and why; exit 130 with one line."""
    metric, calls = _raising(KeyboardInterrupt)
    monkeypatch.setattr(stages, "forgetting", metric)
    proc = here(["online-run", *SHORT, f"store.root={tmp_path}"], tmp_path)
    error_line(proc, "online-run", "interrupted while computing its metrics after the loop",
               "its loop is saved (complete) without them", "metrics_missing", code=130)
    assert calls, "forgetting was not computed (no bank task, no online task?)"
    s = _summary(tmp_path)
    assert s["status"] == "complete" and s["t_end"] == 6.0 and s["forgetting"] is None
    assert s["metrics_missing"].startswith("interrupted") and s["selection_outcome"] is None
    art = read_artifact(tmp_path / "online" / "uav3-no_memory-s0" / "run.h5", "alsl.run")
    assert art.attrs["status"] == "complete" and art["x"].shape == (601, 2)


def test_a_diverged_run_is_saved_when_its_metrics_fail(tmp_path, monkeypatch):
    """Before: the metrics' error (exit 70) and no run. Now the diverged run is saved and its line says what the
    summary lacks."""
    metric, _ = _raising(np.linalg.LinAlgError("SVD did not converge"))
    monkeypatch.setattr(stages, "selection_outcome", metric)
    proc = here(["online-run", *_target("RaisesMidRun"), *SHORT, "run.engine=numpy", f"store.root={tmp_path}"],
                tmp_path)
    error_line(proc, "online-run", "diverged at t = 2.600 s", "its metrics after the loop are missing: they "
               "failed: LinAlgError: SVD did not converge", "saved and marked diverged", code=1)
    s = _summary(tmp_path)
    assert s["status"] == "diverged" and s["metrics_missing"] == "they failed: LinAlgError: SVD did not converge"


def test_a_complete_run_whose_metrics_fail_is_saved_before_the_error(tmp_path, monkeypatch):
    """A failing metric of a complete run is a bug (exit 70, one line), but the run is on disk by then."""
    metric, _ = _raising(ValueError("a bug in a metric"))
    monkeypatch.setattr(stages, "selection_outcome", metric)
    proc = here(["online-run", *SHORT, f"store.root={tmp_path}"], tmp_path)
    error_line(proc, "online-run", "internal error ValueError: a bug in a metric", code=70)
    s = _summary(tmp_path)
    assert s["status"] == "complete" and s["metrics_missing"] == "they failed: ValueError: a bug in a metric"


# ------------------------------------------------------------------ Ctrl-C on a sweep of another launcher
def test_jobs_marked_never_started_count_with_those_without_a_folder(tmp_path):
    """A launcher's queued job after Ctrl-C has a folder (Hydra made it) and a `never started` marker; a basic
    sweep's has no folder. Both are counted once, together (before: the marker's count was replaced)."""
    from test_jobs import _job

    from alsl_cli.pipeline import jobs

    _job(tmp_path, "0", "interrupted")
    _job(tmp_path, "1", jobs.NEVER_STARTED)
    assert jobs.verdict(jobs.outcomes(tmp_path), expected=3) == (False, "1 of 3 jobs interrupted, 2 never started")


@pytest.mark.slow
@pytest.mark.parametrize("launcher,to", [("joblib", "group"), ("joblib", "main"), ("submitit_local", "main"),
                                         ("basic", "group")])
def test_ctrl_c_on_a_sweep_of_another_launcher_keeps_what_the_basic_one_keeps(tmp_path, launcher, to):
    """Three 20 s runs on the numpy engine, SIGINT once the launcher's running jobs are under way, to the process
    group (a terminal's Ctrl-C) or to the launching process only. Before, with joblib: exit 130, no per-job lines,
    no table, no run.h5 and no marker of the running jobs (joblib killed its workers). Now the running jobs save
    their runs marked interrupted, a queued one does not start, and the table and the count are printed. joblib
    runs two jobs at a time here, submitit_local all three (as its own processes' children, which a signal to
    the launching process only did not reach); the basic launcher one, in the launching process itself (its
    line said `allow_failed_jobs=true exits 0`, which it does not: 130)."""
    sweep = tmp_path / "sweep"
    workers = {"joblib": ["hydra/launcher=joblib", "hydra.launcher.n_jobs=2"],
               "submitit_local": ["hydra/launcher=submitit_local", "hydra.launcher.timeout_min=5"],
               "basic": []}[launcher]
    args = [str(ALSL), "online-run", "-m", "method=no_memory", "seed=0,1,2", "run.engine=numpy", *workers,
            f"hydra.sweep.dir={sweep}", f"store.root={tmp_path}", "progress=false"]
    p = subprocess.Popen(args, cwd=tmp_path, env=_env(False), stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                         text=True, start_new_session=True)
    running = {"joblib": (0, 1), "submitit_local": (0, 1, 2), "basic": (0,)}[launcher]
    locks = [sweep / f"00{k}-uav3-no_memory-s{k}" / ".alsl.lock" for k in running]
    deadline = time.time() + 90
    while not all(lock.exists() for lock in locks) and time.time() < deadline:   # the stages have started
        time.sleep(0.1)
    time.sleep(4.0)   # past their setup, into the loop
    if to == "group":
        os.killpg(p.pid, signal.SIGINT)
    else:
        p.send_signal(signal.SIGINT)
    out, err = p.communicate(timeout=60)
    assert p.returncode == 130, err
    count = {"joblib": "2 of 3 jobs interrupted, 1 never started", "submitit_local": "3 of 3 jobs interrupted",
             "basic": "1 of 3 jobs interrupted, 2 never started"}[launcher]
    lines = err.splitlines()
    assert "Traceback" not in err and lines and f"{count} (SIGINT stopped the sweep)" in lines[-1], err
    assert "interrupted" in out   # the table of the jobs
    for k in running:
        job = sweep / f"00{k}-uav3-no_memory-s{k}"
        s = json.loads((job / "summary.json").read_text())
        assert s["status"] == "interrupted" and 0 < s["t_end"] < 20.0, s
        assert read_artifact(job / "run.h5", "alsl.run").attrs["status"] == "interrupted"
        assert json.loads((job / ".alsl_job.json").read_text())["status"] == "interrupted"
    if launcher == "joblib":
        queued = sweep / "002-uav3-no_memory-s2"
        assert json.loads((queued / ".alsl_job.json").read_text())["status"] == "never started"
        assert not (queued / "run.h5").exists()
        assert here(["report", f"sweep={sweep}", f"out={tmp_path / 'report'}"], tmp_path).returncode == 0
        text = (tmp_path / "report" / "sweep.md").read_text()
        assert "2 interrupted, 1 never started" in text and "running or broken" not in text


@dataclass(frozen=True)
class ExitsInLift(Drifting):
    """lift calls sys.exit(0): alsl calls it when it validates the scenario, before anything runs."""

    def lift(self, p_d, pd_dot, pd_ddot):
        sys.exit(0)


def test_a_user_plant_failing_in_lift_is_named_never_exit_0(tmp_path):
    """Before: sys.exit(0) in lift, which validation calls, ended check-config and the stage with exit 0 and no
    line. Now it is the plant's fault, exit 1, one line naming plant.target and lift, as a fault in the run is."""
    for command in (["check-config", "online-run"], ["online-run"]):
        proc = here([*command, *_target("ExitsInLift"), *SHORT, f"store.root={tmp_path}"], tmp_path)
        error_line(proc, command[0], "plant.target='test_stopped_runs:ExitsInLift': lift(...) raised SystemExit: 0",
                   code=1)
