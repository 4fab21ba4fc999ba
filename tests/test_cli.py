"""The `alsl` command line, run as a subprocess so Hydra's own argv handling is exercised."""

from __future__ import annotations

import json
import re
import shutil

import h5py
import pytest
import yaml
from conftest import (
    CONF,
    SHORT_TASK,
    STAGES,
    TASKS,
    _workspace,
    assert_ok,
    edited,
    error_line,
    in_process,
    run_batch,
)
from typer.testing import CliRunner

from alsl_cli import __version__
from alsl_cli.cli.app import app

# ------------------------------------------------------------------ help


def test_root_help(ws):
    out = assert_ok(ws.run("--help")).stdout
    for command in (*STAGES, "check-config", "inspect"):
        assert command in out
    assert "offline-train -> build-task-bank -> online-run -> report" in out


@pytest.mark.parametrize("stage,writes,groups", [
    ("offline-train", "<store.root>/offline/<task>/task.h5", {"plant": "planar_uav", "cost": "paper",
                                                              "task": "task01"}),
    ("build-task-bank", "<store.root>/bank/<bank>/bank.h5", {"bank": "default"}),
    ("online-run", "<store.root>/online/<run.name>/{run.h5,summary.json}",
     {"plant": "planar_uav", "cost": "paper", "scenario": "uav3", "method": "no_memory", "bank": "default"}),
    ("report", "<store.root>/reports/<run>/", {}),
])
def test_stage_help(ws, stage, writes, groups):
    flag = "-h" if stage == "online-run" else "--help"
    proc = assert_ok(ws.typer(stage, flag, root=False))
    out = proc.stdout
    assert out.startswith(f"Usage: alsl {stage} ")
    assert writes in out
    group_lines = {m.group(1): m.group(2) for m in re.finditer(r"^  (\w+) +(.+)$", out, re.M)}
    for group, option in groups.items():
        assert option in group_lines[group].split(", "), (group, out)
    if stage == "offline-train":
        assert group_lines["task"].split(", ") == sorted([*TASKS, "vl2010", "lqr"])
    if not groups:
        assert "(none)" in out
    assert not ws.root.exists()


def test_version_in_process():
    res = CliRunner().invoke(app, ["--version"])
    assert res.exit_code == 0 and res.output.strip() == f"alsl {__version__}"


def test_online_table_prints_a_dash_for_null_figures(capsys, monkeypatch):
    from alsl_cli.cli.commands.online_run import _table
    from alsl_cli.pipeline.summary import RunSummary

    monkeypatch.setenv("COLUMNS", "200")  # one row per line
    task = {"obstacle": "uav1", "start": 0.0, "end": 1.0, "rmse": 0.5, "hjb_median": None, "selected": []}
    summary = {"run": "r", "status": "diverged", "collisions": 0, "min_clearance": {"uav1": 0.25}, "rmse": 0.5,
               "max_error": 1.0, "control_effort": 2.0, "tasks": [task],
               "timing": {"loop_s": 0.0, "step_us_median": 80.0, "realtime_factor": None}}
    _table(RunSummary.model_validate(summary))
    out = capsys.readouterr().out
    assert "HJB median —, selected -" in out and "(numba 80 µs/step; loop — real time)" in out
    summary["tasks"][0]["hjb_median"], summary["timing"]["realtime_factor"] = 1.234e-4, 13.3
    _table(RunSummary.model_validate(summary))
    out = capsys.readouterr().out
    assert "HJB median 0.000123, selected -" in out and "(numba 80 µs/step; loop 13.3x real time)" in out


# ------------------------------------------------------------------ bad input: exit 2, one line, no traceback
BAD = [
    ("online-run", ["scenario.dt=0"], ["scenario.dt=0", "greater than 0"]),
    ("online-run", ["method.critic_rate=-1"], ["method.critic_rate=-1", "greater than or equal to 0"]),
    ("online-run", ["method.m_sel=0"], ["method.m_sel=0", "greater than or equal to 1"]),
    ("online-run", ["cost.Q=[[1,2],[2,1]]"], ["cost.Q=[[1, 2], [2, 1]]", "positive definite"]),
    ("offline-train", ["cost.Q=-1"], ["cost.Q=-1", "positive definite"]),
    ("offline-train", ["cost.R=[[1,2],[2,1]]"], ["cost.R=[[1, 2], [2, 1]]", "positive definite"]),
    ("online-run", ["scenario.reference.waypoints=[[0,6.5,3],[4,8,5.9],[2,10,7]]", "scenario.horizon=1"],
     ["scenario.reference.waypoints=", "waypoint times must be strictly increasing"]),
    ("online-run", ["scenario.horizon=25"], ["scenario.horizon (25.0) is past the last reference waypoint"]),
    ("offline-train", ["task.horizon=6.5"], ["task.horizon (6.5) is past the last reference waypoint"]),
    ("online-run", ["+extra_note=1"], ["extra_note: unknown key"]),
    ("offline-train", ["critic.init=bogus"], ["critic.init='bogus'", "'lqr', 'zeros' or 'given'"]),
    ("offline-train", ["offline.method=newton"], ["offline.method='newton'",
                                                  "'gauss_newton', 'gradient' or 'episodes'"]),
    ("online-run", ["scenario.dt=0", "method.critic_rate=-1", "method.m_sel=0", "cost.Q=-1"],
     ["scenario.dt=0", "method.critic_rate=-1", "method.m_sel=0", "cost.Q=-1"]),
    ("build-task-bank", ["bank.tasks=[]"], ["bank.tasks"]),
]


BAD_IDS = [f"{b[0]} {' '.join(b[1])}" for b in BAD]

# Further failing calls, run in the same batch: id -> argv
OTHER = {
    "debug_env": ["online-run", "scenario.dt=0"],
    "debug_flag": ["--debug", "online-run", "scenario.dt=0"],
    "unknown_scenario": ["online-run", "scenario=nope"],
    "unknown_key": ["online-run", "foo=1"],
    "unknown_task": ["offline-train", "task=99"],
    "cfg_validates": ["online-run", "--cfg", "job", "scenario.dt=0"],
    "check_config_bad": ["check-config", "online-run", "scenario.dt=-1"],
    "check_config_stage": ["check-config", "nope"],
    "report_no_run": ["report"],
}
# refused before Hydra runs: in process too
PREFLIGHT = {"unknown_scenario", "unknown_key", "unknown_task", "check_config_bad", "check_config_stage",
             "report_no_run"}


@pytest.fixture(scope="module")
def failing(tmp_path_factory):
    """Every failing call of this section, side by side, each in its own empty workspace."""
    base = tmp_path_factory.mktemp("failing")
    debug = {"debug_env"}
    # the config matrix in process (the preflight refuses it before Hydra runs), the other calls as subprocesses
    results = in_process(base, {f"bad{i}": [stage, *ovs] for i, (stage, ovs, _) in enumerate(BAD)})
    results |= in_process(base, {k: v for k, v in OTHER.items() if k in PREFLIGHT})
    results |= run_batch(base, {k: v for k, v in OTHER.items() if k not in debug | PREFLIGHT})
    for key in debug:  # ALSL_DEBUG=1 needs its own environment
        space = _workspace(base / key)
        results[key] = (space, space.run(*OTHER[key], debug=True))
    for space, _ in results.values():
        space.assert_cwd_clean()
    return results


@pytest.mark.parametrize("case", range(len(BAD)), ids=BAD_IDS)
def test_bad_input_exits_2_with_one_line(failing, case):
    stage, _, needles = BAD[case]
    space, proc = failing[f"bad{case}"]
    error_line(proc, stage, "invalid config", *needles)
    assert not space.root.exists()  # stopped before Hydra made its output folder


def test_bad_input_with_debug_shows_traceback(failing):
    _, proc = failing["debug_env"]
    assert proc.returncode == 2
    assert "Traceback" in proc.stderr and "ConfigError" in proc.stderr
    assert proc.stderr.strip().splitlines()[-1].startswith("alsl online-run: error: invalid config: scenario.dt=0")
    _, proc = failing["debug_flag"]
    assert proc.returncode == 2 and "Traceback" in proc.stderr


def test_unknown_scenario(failing):
    line = error_line(failing["unknown_scenario"][1], "online-run", "scenario/nope", code=None)
    assert "uav3" in line  # lists the available options


def test_unknown_key(failing):
    line = error_line(failing["unknown_key"][1], "online-run", "foo", code=None)
    assert "+foo=1" in line


def test_unknown_task_number(failing):
    error_line(failing["unknown_task"][1], "offline-train", "task/task99", code=None)


def test_cfg_job_still_validates(failing):
    error_line(failing["cfg_validates"][1], "online-run", "scenario.dt=0")


def test_report_needs_a_run(failing):
    error_line(failing["report_no_run"][1], "report", "report needs run=")


def test_check_config_errors(failing):
    error_line(failing["check_config_bad"][1], "check-config", "scenario.dt=-1")
    error_line(failing["check_config_stage"][1], "check-config", "unknown stage 'nope'")


def test_hydra_argument_errors_are_one_line(ws):
    # Hydra refuses --cfg together with -m; that error is raised before any job runs.
    error_line(ws.run("online-run", "--cfg", "job", "-m", "method=alsl,no_memory"), "online-run",
               "Only one of", code=2)
    assert not ws.root.exists()


# ------------------------------------------------------------------ Hydra grammar
def test_cfg_job_prints_the_config_and_writes_nothing(ws):
    proc = assert_ok(ws.run("online-run", "--cfg", "job", "scenario.dt=0.01", "method=no_memory"))
    cfg = yaml.safe_load(proc.stdout)
    assert "hydra" not in cfg
    assert cfg["scenario"]["dt"] == 0.01
    assert cfg["method"]["name"] == "no_memory"
    assert cfg["store"]["root"] == str(ws.root)
    assert cfg["run"]["name"] == "${scenario.name}-${method.name}-s${seed}"  # --cfg shows it unresolved
    assert not ws.root.exists()


def test_info(ws):
    out = assert_ok(ws.run("online-run", "--info", "defaults", "method=no_memory")).stdout
    assert "Defaults List" in out
    for entry in ("online_run", "common", "scenario/uav3", "method/no_memory", "bank/default"):
        assert entry in out
    assert not ws.root.exists()


def test_plus_adds_and_tilde_removes(ws):
    # ~ removes the key from the composition; the preflight still passes (the pydantic default fills in)
    proc = assert_ok(ws.run("online-run", "--cfg", "job", "~selection.window"))
    selection = yaml.safe_load(proc.stdout)["selection"]
    assert "window" not in selection and "probe" in selection
    # + adds it back with another value
    proc = assert_ok(ws.run("online-run", "--cfg", "job", "~selection.window", "+selection.window=1.25"))
    assert yaml.safe_load(proc.stdout)["selection"]["window"] == 1.25
    assert not ws.root.exists()


def test_group_choice(ws):
    out = assert_ok(ws.typer("check-config", "online-run", "method=no_memory", "seed=4")).stdout
    cfg = yaml.safe_load(out.rsplit("check-config", 1)[0])
    assert cfg["method"]["name"] == "no_memory"
    assert cfg["method"]["consolidation"] == "none"
    assert cfg["run"]["name"] == "uav3-no_memory-s4"
    assert out.strip().endswith("check-config online-run: ok")


def test_check_config_task_alias(ws):
    out = assert_ok(ws.typer("check-config", "offline-train", "task=3")).stdout
    cfg = yaml.safe_load(out.rsplit("check-config", 1)[0])
    assert cfg["task"]["name"] == "task03"
    assert cfg["store"]["root"] == str(ws.root)
    assert out.strip().endswith("check-config offline-train: ok")
    assert not ws.root.exists()


def test_multirun_with_task_alias(ws):
    proc = assert_ok(ws.run("offline-train", "-m", "task=1,2", *SHORT_TASK, "progress=false"))
    for task in ("task01", "task02"):
        path = ws.root / "offline" / task / "task.h5"
        assert path.is_file(), proc.stdout
        with h5py.File(path, "r") as f:
            assert f.attrs["task"] == task
            assert f["critic/samples"].shape[0] == 4  # offline.samples=4 reached every job
        assert f"offline-train {task}: wrote {path}" in proc.stdout
    assert sorted(p.name for p in (ws.root / "offline").iterdir()) == ["task01", "task02"]
    assert (ws.root / "multirun" / "offline").is_dir()  # Hydra's sweep folder is under store.root too


SCENARIO = """\
name: mine
horizon: 1.0
dt: 0.01
agent: {x0: [0.0, 0.0], radius: 0.5}
reference:
  waypoints: [[0.0, 0.0, 0.0], [1.0, 0.5, 0.5], [2.0, 1.0, 1.5]]
obstacles:
  - name: rock
    kind: static
    shape: {type: disk, radius: 0.3}
    motion: {type: static, position: [3.0, 3.0]}
"""


def test_user_scenario_through_searchpath(ws, tmp_path):
    (tmp_path / "myconf" / "scenario").mkdir(parents=True)
    (tmp_path / "myconf" / "scenario" / "mine.yaml").write_text(SCENARIO)
    search = f"hydra.searchpath=[file://{tmp_path / 'myconf'}]"
    error_line(ws.typer("check-config", "online-run", "scenario=mine"), "check-config", "scenario/mine", code=None)
    assert_ok(ws.typer("check-config", "online-run", "scenario=mine", search))
    proc = assert_ok(ws.run("online-run", "scenario=mine", search, "method=no_memory", "progress=false"))
    run_dir = ws.root / "online" / "mine-no_memory-s0"
    summary = json.loads((run_dir / "summary.json").read_text())
    assert summary["scenario"] == "mine" and summary["status"] == "complete"
    assert list(summary["min_clearance"]) == ["rock"]
    with h5py.File(run_dir / "run.h5", "r") as f:
        assert f["t"][-1] == pytest.approx(1.0)
    assert not (run_dir / ".hydra").exists()  # the run folder holds alsl's files only; Hydra's log is under logs/
    assert (ws.root / "logs" / "online" / "mine-no_memory-s0" / "online_run.log").is_file()
    assert "online-run: wrote" in proc.stdout


# ------------------------------------------------------------------ inspect
def test_inspect_task_and_bank(ws, trained):
    out = assert_ok(ws.typer("inspect", trained.root / "offline" / "task01" / "task.h5")).stdout
    assert "schema:    alsl.task 1.1.0" in out
    assert "complete:  yes" in out
    for name in ("critic/weights", "critic/exponents", "critic/samples", "actor/weights", "probe/states"):
        assert re.search(rf"^\s+{re.escape(name)}\s+\(", out, re.M), name
    assert re.search(r"critic/samples\s+\(4, \d+\)\s+float64", out)
    assert "task.horizon=1.0" in out  # the overrides
    out = assert_ok(ws.typer("inspect", trained.root / "bank" / "default" / "bank.h5")).stdout
    assert "schema:    alsl.bank 1.1.0" in out
    assert "tasks/task10/fisher" in out
    assert str(trained.root / "offline" / "task10" / "task.h5") in out  # inputs with their digests


def test_inspect_truncated_and_missing(ws, trained):
    src = trained.root / "bank" / "default" / "bank.h5"
    bad = ws.cwd.parent / "truncated.h5"
    bad.write_bytes(src.read_bytes()[: src.stat().st_size // 2])
    error_line(ws.typer("inspect", bad), "inspect", str(bad), "truncated", code=3)
    error_line(ws.typer("inspect", ws.cwd.parent / "none.h5"), "inspect", "does not exist", code=3)
    other = ws.cwd.parent / "copy.h5"
    shutil.copy(src, other)
    with edited(other) as f:
        del f.attrs["alsl_schema"]
    error_line(ws.typer("inspect", other), "inspect", "foreign", code=3)


def test_online_help_lists_every_scenario(ws):
    out = assert_ok(ws.typer("online-run", "--help", root=False)).stdout
    line = next(ln for ln in out.splitlines() if ln.strip().startswith("scenario "))
    assert line.split(None, 1)[1].split(", ") == sorted(p.stem for p in (CONF / "scenario").glob("*.yaml"))



def test_a_run_with_collisions_says_so_in_one_line_and_in_red_on_a_terminal(capsys, monkeypatch):
    """Issue 14, item 4 (the console part): the table's collision row is red when a step collided, and one line
    after the table names the obstacles; a run without contact prints neither."""
    from rich.console import Console

    from alsl_cli.cli.commands import online_run
    from alsl_cli.pipeline.summary import RunSummary

    base = {"run": "r", "status": "complete", "min_clearance": {"uav1": -0.1, "building": 0.3}, "rmse": 0.5,
            "max_error": 1.0, "control_effort": 2.0, "tasks": [],
            "timing": {"loop_s": 0.01, "step_us_median": 0.4, "realtime_factor": 2000.0}}
    hit = RunSummary.model_validate({**base, "collisions": 12, "collisions_per_obstacle": {"uav1": 12, "building": 0}})
    clean = RunSummary.model_validate({**base, "collisions": 0, "collisions_per_obstacle": {"uav1": 0}})
    assert online_run.collision_line(hit) == "online-run: 12 collision steps (uav1 12)"
    assert online_run.collision_line(clean) is None
    red = "\x1b[1;31m"
    monkeypatch.setattr("rich.console.Console", lambda **kw: Console(force_terminal=True, width=200, **kw))
    online_run._table(hit)
    assert red + "collisions (steps)" in capsys.readouterr().out
    online_run._table(clean)
    assert red not in capsys.readouterr().out


def test_fail_on_collision_fails_a_complete_run_that_touched_an_obstacle(ws):
    """run.fail_on_collision=true: a complete run with collision steps is saved (complete) and exits 1 with one line;
    the default exits 0; a run without contact exits 0 either way; the key does not make another experiment (the
    run of the same config is replaced, not refused)."""
    import json

    short = ("online-run", "method=nominal", "scenario.horizon=7", "progress=false")   # nominal hits uav1 by t = 7 s
    res = ws.here(*short, "run.name=hit", "run.fail_on_collision=true")
    assert res.returncode == 1, res.stderr
    line = res.stderr.strip().splitlines()[-1]
    assert "collision steps (uav1" in line and "run.fail_on_collision=true" in line and "saved, complete" in line
    summary = json.loads((ws.root / "online" / "hit" / "summary.json").read_text())
    assert summary["status"] == "complete" and summary["collisions"] > 0
    assert ws.here(*short, "run.name=hit").returncode == 0          # the same config again, default: exit 0
    safe = ws.here("online-run", "method=cbf_qp", "scenario.horizon=7", "progress=false", "run.name=safe",
                   "run.fail_on_collision=true")
    assert safe.returncode == 0, safe.stderr
