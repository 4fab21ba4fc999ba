"""Hydra launchers: submitit_local runs a 2-job sweep; the slurm preset composes with the same job keys; a failing
job leaves its outcome in its own folder, the sweep goes on and then exits 1 with one line; every job writes its run
into its own job folder, whatever keys the sweep varies (issue 12)."""

from __future__ import annotations

import json
import re

import pytest
from conftest import CONF, SHORT_RUN, alsl, assert_ok

from alsl_cli.pipeline.artifacts import JOB_MARKER, LOCK_FILE

SHORT = ("method=no_memory", "scenario.horizon=1.0", "scenario.dt=0.01", "progress=false")


def _sweep(tmp_path, *extra, cwd=None):
    root, multi = tmp_path / "store", tmp_path / "multi"
    proc = alsl(["online-run", "-m", *SHORT, f"store.root={root}", f"hydra.sweep.dir={multi}", *extra],
                cwd or tmp_path)
    return proc, root, multi


def _runs(multi):
    """{job folder name: its summary} of every job folder holding a run."""
    return {p.parent.name: json.loads(p.read_text()) for p in sorted(multi.glob("*/summary.json"))}


@pytest.mark.slow
def test_submitit_local_runs_a_two_job_sweep(tmp_path):
    proc, root, multi = _sweep(tmp_path, "seed=0,1", "hydra/launcher=submitit_local", "hydra.launcher.timeout_min=5")
    assert_ok(proc)
    runs = _runs(multi)
    assert list(runs) == ["000-uav3-no_memory-s0", "001-uav3-no_memory-s1"]
    assert [(s["status"], s["seed"]) for s in runs.values()] == [("complete", 0), ("complete", 1)]
    assert not (root / "online").exists()     # a sweep's runs live in its own folder, never among single runs
    assert (multi / ".submitit").is_dir()     # the jobs really went through submitit
    assert proc.stdout.splitlines()[-1] == f"alsl online-run: 2 of 2 jobs complete: {multi}"


@pytest.mark.slow
def test_slurm_preset_has_the_job_keys_of_submitit_local(tmp_path):
    """conf/hydra/launcher/slurm.yaml composes (no SLURM needed to compose) and every submitit_local job key is
    one of its keys, so a sweep tried locally runs unchanged on the cluster."""
    import yaml

    cfgs = {}
    for launcher in ("slurm", "submitit_local"):
        proc = assert_ok(alsl(["online-run", f"hydra/launcher={launcher}", "--cfg", "hydra"], tmp_path))
        cfgs[launcher] = yaml.safe_load(proc.stdout)["hydra"]["launcher"]
    slurm, local = cfgs["slurm"], cfgs["submitit_local"]
    assert slurm["_target_"].endswith("SlurmLauncher") and slurm["partition"] and slurm["array_parallelism"] == 64
    assert set(local) - {"_target_"} <= set(slurm)
    assert (CONF / "hydra" / "launcher" / "slurm.yaml").is_file()


@pytest.mark.slow
def test_a_failing_job_does_not_stop_the_sweep_which_then_exits_1(tmp_path):
    """method.lam=-1 is refused for that job only: it prints its error line naming the job and leaves its outcome
    in its job folder; the jobs before and after it complete; then one line counts the failures and the sweep
    exits 1 (0 with allow_failed_jobs=true, the line still said)."""
    proc, _, multi = _sweep(tmp_path, "method.lam=0.1,-1,0.2")
    assert proc.returncode == 1 and "Traceback" not in proc.stderr
    errors = proc.stderr.splitlines()
    assert errors[0].startswith("alsl online-run 001-uav3-no_memory-s0: error: invalid config: method.lam=-1")
    assert errors[-1] == (f"alsl online-run: error: 1 of 3 jobs failed: see {multi}; alsl report sweep={multi} "
                          "lists them (allow_failed_jobs=true exits 0)")
    assert list(_runs(multi)) == ["000-uav3-no_memory-s0", "002-uav3-no_memory-s0"]
    marker = json.loads((multi / "001-uav3-no_memory-s0" / JOB_MARKER).read_text())
    assert marker["command"] == "online-run" and marker["status"] == "failed" and "method.lam=-1" in marker["error"]
    for ok in ("000-uav3-no_memory-s0", "002-uav3-no_memory-s0"):
        assert json.loads((multi / ok / JOB_MARKER).read_text())["status"] == "complete"
    # one line per job while it runs, then the table of jobs: nothing else on stdout (Hydra's listing is off)
    lines = proc.stdout.splitlines()
    assert lines[0] == f"alsl online-run: sweep into {multi} (one line per job, a table at the end)"
    assert [ln.split(":")[0] for ln in lines[1:3]] == ["online-run 000-uav3-no_memory-s0",
                                                      "online-run 002-uav3-no_memory-s0"]
    assert "[HYDRA]" not in proc.stdout and "[alsl][INFO]" not in proc.stdout

    (tmp_path / "allowed").mkdir()
    again, _, _ = _sweep(tmp_path / "allowed", "method.lam=0.1,-1", "allow_failed_jobs=true")
    assert again.returncode == 0
    assert again.stderr.splitlines()[-1].endswith("(exit 0: allow_failed_jobs=true)")
    assert "1 of 2 jobs failed" in again.stderr.splitlines()[-1]


@pytest.mark.slow
def test_the_four_job_sweep_of_one_name_keeps_four_runs_and_its_report_four_configs(tmp_path, trained):
    """The issue's case: `-m method=alsl,no_memory method.critic_rate=0.5,2.0 seed=0` (run.name is
    scenario-method-seed, the same for two jobs each) on two joblib workers keeps 4 runs, each in its own job
    folder with its own config; `report sweep=` has 4 rows (method x critic_rate) and `report compare=` of the
    same folder 4 configurations too, never pooled as seeds; a single run of that name elsewhere is untouched."""
    w = trained.copy(tmp_path)
    single = assert_ok(alsl(["online-run", "method=no_memory", *SHORT_RUN, f"store.root={w.root}",
                             "run.name=kept-single", "progress=false"], w.cwd))
    before = (w.root / "online" / "kept-single" / "run.h5").read_bytes()
    multi = tmp_path / "multi"
    proc = alsl(["online-run", "-m", "method=alsl,no_memory", "method.critic_rate=0.5,2.0", "seed=0", *SHORT_RUN,
                 "hydra/launcher=joblib", "hydra.launcher.n_jobs=2", f"store.root={w.root}",
                 f"hydra.sweep.dir={multi}", "progress=false"], w.cwd)
    assert_ok(proc)
    assert single.returncode == 0 and (w.root / "online" / "kept-single" / "run.h5").read_bytes() == before
    runs = _runs(multi)
    assert len(runs) == 4
    got = sorted((s["method"], s["config"]["method"]["critic_rate"]) for s in runs.values())
    assert got == [("alsl", 0.5), ("alsl", 2.0), ("no_memory", 0.5), ("no_memory", 2.0)]
    for job in runs:
        assert sorted(p.name for p in (multi / job).iterdir() if not p.name.startswith(".hydra")) == [
            LOCK_FILE, JOB_MARKER, "online_run.log", "run.h5", "summary.json"]
    out = tmp_path / "out"
    for kind in ("sweep", "compare"):
        assert_ok(alsl(["report", f"{kind}={multi}", f"out={out / kind}", f"store.root={w.root}"], w.cwd))
    rows = (out / "sweep" / "sweep.csv").read_text().splitlines()[1:]
    assert len(rows) == 4 and all(",complete,1,0," in r for r in rows)
    cmp_rows = (out / "compare" / "comparison.csv").read_text().splitlines()
    assert "method.critic_rate" in cmp_rows[0].split(",") and len(cmp_rows) == 5
    text = (out / "sweep" / "sweep.md").read_text()
    assert "- jobs: 4 (4 complete)" in text and "`method.critic_rate`" in text
    w.assert_cwd_clean()


KILLER = '''
import os
import signal

from alsl_cli.model.plants import PlanarUAV


class Killer(PlanarUAV):
    """The planar UAV, except that the first submitit job to build it is killed (as a scheduler kills a job)."""

    def __init__(self, *args, **kwargs):
        if os.environ.get("SUBMITIT_EXECUTOR"):
            try:
                os.close(os.open(os.environ["ALSL_KILL_ONCE"], os.O_CREAT | os.O_EXCL))
                os.kill(os.getpid(), signal.SIGKILL)
            except FileExistsError:
                pass
        super().__init__(*args, **kwargs)
'''


@pytest.mark.slow
def test_a_job_the_launcher_loses_is_counted_and_the_sweep_exits_1(tmp_path):
    """A job killed under submitit (SIGKILL, as SLURM's time limit or scancel does) makes the launcher give up;
    the command still prints its line, the table and the count (the killed job without an outcome), exit 1."""
    import os

    (tmp_path / "killer.py").write_text(KILLER)
    # submitit waits 15 s for a result file a lagging network file system may not show yet; here there is none
    # to wait for (the job was killed), so the launcher's process waits 1 s (the path taken is the same)
    (tmp_path / "sitecustomize.py").write_text("import submitit.core.core\nsubmitit.core.core.Job._results_timeout_s = 1\n")
    env = {"PYTHONPATH": str(tmp_path), "ALSL_KILL_ONCE": str(tmp_path / "killed")}
    old = {k: os.environ.get(k) for k in env}
    os.environ.update(env)
    try:
        proc, _, multi = _sweep(tmp_path, "seed=0,1", "plant=custom", "plant.target=killer:Killer",
                                "hydra/launcher=submitit_local", "hydra.launcher.timeout_min=5")
    finally:
        for k, v in old.items():
            os.environ.pop(k) if v is None else os.environ.__setitem__(k, v)
    assert proc.returncode == 1 and "Traceback" not in proc.stderr, proc.stderr
    lines = proc.stderr.splitlines()
    assert any(ln.startswith("alsl online-run: error: the launcher stopped: ") for ln in lines)
    # the killed job has no outcome; the other one too when it is still running as the launcher gives up (the two
    # jobs race on a loaded machine: seen 1 time in 3 before this line accepted it)
    assert re.match(r"alsl online-run: error: [12] of 2 jobs without an outcome: see ", lines[-1]), lines[-1]
    assert "without an outcome" in proc.stdout   # the killed job's row in the table
