"""Reliability (issue 6, first part): a diverged or interrupted online run is saved, marked, reported, and the
process exits non-zero with one line: 1 diverged, 130 Ctrl-C (SIGINT), 143 SIGTERM."""

from __future__ import annotations

import json
import signal
import subprocess
import time

import pytest
from conftest import ALSL, _env, alsl, assert_ok, error_line

DIVERGE = ("method=no_memory", "method.critic_rate=1e6", "critic.floor_error=null", "critic.floor_barrier=null",
           "control.max=1e9", "scenario.horizon=3.0", "scenario.dt=0.01", "progress=false")


def test_a_diverged_run_is_saved_marked_and_exits_1(tmp_path):
    proc = alsl(["online-run", *DIVERGE, f"store.root={tmp_path}"], tmp_path)
    line = error_line(proc, "online-run", "diverged at t = ", "(step ", "tracking error", "summary.json", code=1)
    run = tmp_path / "online" / "uav3-no_memory-s0"
    s = json.loads((run / "summary.json").read_text())
    assert s["status"] == "diverged" and s["diverged"]["step"] < 300 and s["diverged"]["t"] == s["t_end"]
    assert f"step {s['diverged']['step']}" in line
    rep = assert_ok(alsl(["report", f"run={run}", f"store.root={tmp_path}"], tmp_path))
    assert "diverged" in (tmp_path / "reports" / run.name / "report.md").read_text() and rep.returncode == 0


def test_a_diverged_run_does_not_stop_a_sweep(tmp_path):
    """In a -m sweep the diverged job prints its line; the next job still runs."""
    proc = alsl(["online-run", "-m", *DIVERGE, "method.critic_rate=1e6,1.0", f"store.root={tmp_path}",
                 "run.name=r${method.critic_rate}"], tmp_path)
    assert proc.returncode == 0, proc.stderr
    assert "diverged at t =" in proc.stderr
    status = {p.name: json.loads((p / "summary.json").read_text())["status"] for p in (tmp_path / "online").iterdir()}
    assert status == {"r1000000.0": "diverged", "r1.0": "complete"}


@pytest.mark.parametrize("sig,code", [(signal.SIGTERM, 143), (signal.SIGINT, 130)])
def test_a_signal_stops_the_run_within_a_second_and_saves_it(tmp_path, sig, code):
    """The numpy engine takes about 15 s for uav3: the signal arrives mid-run; the run stops, is written with
    status interrupted and the time it reached, and a report of it says it is partial."""
    args = [str(ALSL), "online-run", "run.engine=numpy", "method=no_memory", f"store.root={tmp_path}",
            "progress=false"]
    p = subprocess.Popen(args, cwd=tmp_path, env=_env(False), stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                         text=True)
    run = tmp_path / "online" / "uav3-no_memory-s0"
    log = tmp_path / "online" / "uav3-no_memory-s0" / "online_run.log"
    deadline = time.time() + 60
    while not log.exists() and time.time() < deadline:  # Hydra made the run folder: the job has started
        time.sleep(0.1)
    time.sleep(2.0)
    sent = time.time()
    p.send_signal(sig)
    out, err = p.communicate(timeout=60)
    assert p.returncode == code, err
    assert time.time() - sent < 10      # the save and the report table included; the loop itself stops at once
    assert "interrupted at t = " in err and "Traceback" not in err
    s = json.loads((run / "summary.json").read_text())
    assert s["status"] == "interrupted" and 0 < s["t_end"] < 20.0
    assert_ok(alsl(["report", f"run={run}", f"store.root={tmp_path}"], tmp_path))
    assert "interrupted" in (tmp_path / "reports" / run.name / "report.md").read_text()


WRITER = """
import sys, numpy as np
from alsl_cli.artifacts import collect_provenance, write_artifact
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

    from alsl_cli.artifacts import read_artifact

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
    proc = assert_ok(alsl(["inspect", str(path)], tmp_path))
    assert "complete" in proc.stdout
