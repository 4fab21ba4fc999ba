"""Hydra launchers (issue 5): submitit_local runs a 2-job sweep; the slurm preset composes with the same job keys;
a failing job leaves its error in its own folder and the sweep goes on; every job writes only its own run folder."""

from __future__ import annotations

import json

from conftest import CONF, alsl, assert_ok

from alsl_cli.artifacts import LOCK_FILE

SHORT = ("method=no_memory", "scenario.horizon=1.0", "scenario.dt=0.01", "progress=false")


def _sweep(tmp_path, *extra):
    root, multi = tmp_path / "store", tmp_path / "multi"
    proc = alsl(["online-run", "-m", *SHORT, f"store.root={root}", f"hydra.sweep.dir={multi}",
                 "run.name=job-${method.lam}-s${seed}", *extra], tmp_path)
    return proc, root, multi


def test_submitit_local_runs_a_two_job_sweep(tmp_path):
    proc, root, multi = _sweep(tmp_path, "seed=0,1", "hydra/launcher=submitit_local", "hydra.launcher.timeout_min=5")
    assert_ok(proc)
    runs = sorted(p.name for p in (root / "online").iterdir())
    assert runs == ["job-0.0-s0", "job-0.0-s1"]
    for name in runs:
        summary = json.loads((root / "online" / name / "summary.json").read_text())
        assert summary["status"] == "complete" and summary["seed"] == int(name[-1])
    assert (multi / ".submitit").is_dir()     # the jobs really went through submitit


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


def test_a_failing_job_does_not_stop_the_sweep(tmp_path):
    """method.lam=-1 is refused for that job only: it prints its error line and leaves .alsl_error.json in its job
    folder; the jobs before and after it complete."""
    proc, root, multi = _sweep(tmp_path, "method.lam=0.1,-1,0.2")
    assert "method.lam=-1" in proc.stderr and "Traceback" not in proc.stderr
    assert sorted(p.name for p in (root / "online").iterdir()) == ["job-0.1-s0", "job-0.2-s0"]
    marker = json.loads((multi / "job--1-s0" / ".alsl_error.json").read_text())
    assert marker["command"] == "online-run" and "method.lam=-1" in marker["error"]
    assert not (multi / "job-0.1-s0" / ".alsl_error.json").exists()


def test_every_job_writes_its_own_run_folder(tmp_path):
    """Joblib on two workers: 4 jobs, 4 run folders, each holding exactly one run (its own seed and lambda)."""
    proc, root, _ = _sweep(tmp_path, "seed=0,1", "method.lam=0.0,0.5", "hydra/launcher=joblib",
                           "hydra.launcher.n_jobs=2")
    assert_ok(proc)
    dirs = sorted((root / "online").iterdir())
    assert len(dirs) == 4
    for d in dirs:
        s = json.loads((d / "summary.json").read_text())
        assert d.name == f"job-{float(d.name.split('-')[1])}-s{s['seed']}"
        assert sorted(p.name for p in d.iterdir()) == [LOCK_FILE, "run.h5", "summary.json"]
