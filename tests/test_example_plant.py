"""The example user plant (examples/lagged_vehicle.py, not a built-in) through every stage, as a user runs it.

offline-train, build-task-bank, online-run and report from the command line with the examples folder on
PYTHONPATH and `plant=custom plant.target=lagged_vehicle:LaggedVehicle` (README "Bring your own plant"). Its f
and g compile (alsl_cli.engine.userplant), so every stage runs it on the compiled engine and prints no note.
"""

from __future__ import annotations

import json
import os
import subprocess
from pathlib import Path

import numpy as np
import pytest
from conftest import ALSL, EXAMPLES, SHORT_RUN, SHORT_TASK

from alsl_cli.pipeline.artifacts import read_artifact

PLANT = ("plant=custom", "plant.target=lagged_vehicle:LaggedVehicle")


def _alsl(cwd: Path, *args) -> subprocess.CompletedProcess:
    env = {**os.environ, "PYTHONPATH": str(EXAMPLES), "COLUMNS": "200"}
    env.pop("ALSL_DEBUG", None)
    proc = subprocess.run([str(ALSL), *args], cwd=cwd, env=env, capture_output=True, text=True, timeout=240,
                          check=False)
    assert proc.returncode == 0, f"alsl {' '.join(args)}: exit {proc.returncode}\n{proc.stdout}\n{proc.stderr}"
    return proc


@pytest.mark.slow
def test_the_example_user_plant_trains_banks_runs_and_reports(tmp_path):
    store = f"store.root={tmp_path / 'store'}"
    common = (*PLANT, store, "progress=false")
    for task in ("task01", "task08"):   # a dynamic and a static encounter
        trained = _alsl(tmp_path, "offline-train", f"task={task}", *SHORT_TASK, *common)
        # compiled: no note
        assert "note:" not in trained.stderr, trained.stderr
    # the bank builds a user plant only as its own command names it (a task.h5 naming a module imports nothing)
    _alsl(tmp_path, "build-task-bank", "bank.tasks=[task01,task08]", "bank.frozen_test=false", store,
          "progress=false", "+plant=custom", PLANT[1])
    ran = _alsl(tmp_path, "online-run", "scenario=uav3", "method=alsl", *SHORT_RUN, *common)
    assert "note:" not in ran.stderr and "Warning" not in ran.stderr, ran.stderr
    folder = tmp_path / "store" / "online" / "uav3-alsl-s0"
    summary = json.loads((folder / "summary.json").read_text())
    assert summary["status"] == "complete" and len(summary["x0"]) == 4
    assert summary["timing"]["engine"] == "numba"   # the user plant on the compiled engine
    assert summary["rmse_state"] > summary["rmse"] > 0   # the velocity error counts in the full-state figure only
    art = read_artifact(folder / "run.h5", "alsl.run")
    assert art["x"].shape[1] == 4 and art["u"].shape[1] == 2 and np.all(np.isfinite(art["x"]))
    _alsl(tmp_path, "report", f"run={folder}", store)
    reports = tmp_path / "store" / "reports" / "uav3-alsl-s0"
    assert (reports / "report.html").exists() and (reports / "states_inputs.png").exists()
    bank = read_artifact(tmp_path / "store" / "bank" / "default" / "bank.h5", "alsl.bank")
    assert "lagged_vehicle:LaggedVehicle" in json.dumps(dict(bank.attrs), default=str)   # the bank records the plant
