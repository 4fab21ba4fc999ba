"""Bad input, refused clearly (issue 6): the config and artifact fault matrix through the real CLI, and property
tests (hypothesis) that whatever the config values or the artifact damage, the CLI answers with exit 0, 2
(config) or 3 (artifact) and at most one error line, never a traceback.

Exit codes: 2 a bad config, 3 a bad, missing or foreign artifact (alsl_cli.cli.commands.exit_code).
"""

from __future__ import annotations

import json
import re
import shutil
from pathlib import Path

import h5py
import numpy as np
import pytest
from conftest import SHORT_RUN, edited, error_line, in_process, in_stage, run_batch
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from test_inputs import offline_case, online_case
from test_report import make_run
from typer.testing import CliRunner

from alsl_cli.cli.app import app
from alsl_cli.pipeline.artifacts import describe, read_artifact
from alsl_cli.pipeline.errors import ArtifactError

# ------------------------------------------------------------------ the config matrix: exit 2, one line naming the key
# id -> (argv, needles of the one error line)
CONFIGS = {
    "wrong type (text for a number)": (["online-run", "scenario.dt=abc"], ["scenario.dt='abc'", "valid number"]),
    "wrong type (fraction for an integer)": (["online-run", "method.m_sel=1.5"], ["method.m_sel=1.5", "integer"]),
    "wrong type (list for an integer)": (["online-run", "seed=[1,2]"], ["seed=[1, 2]", "valid integer"]),
    "unknown nested key": (["online-run", "+method.lamda=0.1"], ["method.lamda: unknown key"]),
    "out of range (weight bound)": (["online-run", "run.diverge_weight=0"], ["run.diverge_weight=0", "greater than 0"]),
    "out of range (selection weight)": (["online-run", "selection.w_ac=-1"], ["selection.w_ac=-1"]),
    "A not square": (["offline-train", "task=lqr", "plant.A=[[0,1]]", "plant.B=[[0],[1]]"],
                     ["plant.A must be n x n", "(1, 2)"]),
    "B rows != states": (["offline-train", "task=lqr", "plant.B=[[1]]"], ["plant.B n x m", "(2, 2) and (1, 1)"]),
    "Q not positive definite": (["online-run", "cost.Q=[[1,2],[2,1]]"], ["cost.Q=", "positive definite"]),
    "R not positive definite": (["offline-train", "cost.R=-0.5"], ["cost.R=-0.5", "positive definite"]),
    "Q not square": (["offline-train", "cost.Q=[[1,0]]"], ["cost.Q=", "square"]),
    "waypoints not increasing": (["online-run", "scenario.reference.waypoints=[[0,6.5,3],[4,8,5.9],[2,10,7]]",
                                  "scenario.horizon=1"], ["strictly increasing"]),
    "horizon past the reference": (["online-run", "scenario.horizon=25"], ["scenario.horizon (25.0) is past"]),
    "two obstacles with one name": (["online-run", "scenario.obstacles.1.name=uav1"],
                                    ["obstacle names must be unique", "'uav1', 'uav1'"]),
    "x0 of the wrong size": (["online-run", "scenario.agent.x0=[1,2,3]"], ["scenario.agent.x0=[1, 2, 3]: has 3 entries"]),
}


def slug(case: str) -> str:
    """A case's folder name (Hydra's override grammar refuses spaces and brackets in store.root)."""
    return re.sub(r"\W+", "_", case).strip("_")


@pytest.fixture(scope="module")
def config_faults(tmp_path_factory):
    results = in_process(tmp_path_factory.mktemp("config_faults"), {slug(k): v[0] for k, v in CONFIGS.items()})
    for space, _ in results.values():
        space.assert_cwd_clean()
    return {k: results[slug(k)] for k in CONFIGS}


@pytest.mark.parametrize("case", list(CONFIGS))
def test_a_bad_config_exits_2_with_one_line_naming_the_key(config_faults, case):
    space, proc = config_faults[case]
    argv, needles = CONFIGS[case]
    error_line(proc, argv[0], "invalid config", *needles, code=2)
    assert not space.root.exists()   # refused before anything was written


def test_a_scenario_without_obstacles_is_tracking_only(tmp_path):
    """No obstacles is allowed: a pure tracking run (no task windows, no clearance columns), learning from a start
    1.2 m off the reference with extrapolation ahead; the compiled loop and the numpy reference agree."""
    args = ["online-run", "method=no_memory", "scenario.obstacles=[]", "scenario.agent.x0=[6.0,4.0]",
            "critic.extrapolation.count=2", "critic.extrapolation.ahead=1.0", *SHORT_RUN, "progress=false"]
    done = run_batch(tmp_path, {e: [*args, f"run.engine={e}"] for e in ("numba", "numpy")})
    runs = {}
    for engine, (space, proc) in done.items():
        assert proc.returncode == 0, proc.stderr
        run = space.root / "online" / "uav3-no_memory-s0"
        s = json.loads((run / "summary.json").read_text())
        assert s["status"] == "complete" and s["tasks"] == [] and s["collisions"] == 0
        assert s["max_error"] > 1.0 > s["rmse"]   # the initial offset is learned away
        runs[engine] = read_artifact(run / "run.h5", "alsl.run")
        assert runs[engine]["clearance"].shape[1] == 0
    np.testing.assert_allclose(runs["numba"]["x"], runs["numpy"]["x"], atol=1e-9)
    np.testing.assert_allclose(runs["numba"]["critic_weights"], runs["numpy"]["critic_weights"], atol=1e-9)


# ------------------------------------------------------------------ the artifact matrix: exit 3, one line naming the file
def _copy_bank(trained, space, name="default") -> Path:
    dst = space.root / "bank" / name / "bank.h5"
    dst.parent.mkdir(parents=True, exist_ok=True)
    shutil.copy(trained.root / "bank" / "default" / "bank.h5", dst)
    return dst


def _copy_task(trained, space, task="task01") -> Path:
    dst = space.root / "offline" / task / "task.h5"
    dst.parent.mkdir(parents=True, exist_ok=True)
    shutil.copy(trained.root / "offline" / task / "task.h5", dst)
    return dst


def _edit(path: Path, fn) -> Path:
    """Change an artifact and reseal it (conftest.edited), so the check behind the seal is the one tested."""
    with edited(path) as f:
        fn(f)
    return path


def _unsealed_edit(path: Path) -> None:
    with h5py.File(path, "r+") as f:
        f.attrs["note"] = "changed by hand"


def _zero(path: Path, at: float, size: int = 512) -> None:
    raw = bytearray(path.read_bytes())
    k = int(at * len(raw))
    raw[k:k + size] = bytes(size)
    path.write_bytes(bytes(raw))


def _replace(name, value):
    def fn(f):
        del f[name]
        f[name] = value
    return fn


def _bank_file(space) -> Path:
    p = space.root / "bank" / "default" / "bank.h5"
    p.parent.mkdir(parents=True, exist_ok=True)
    return p


@pytest.fixture(scope="module")
def artifact_faults(trained, tmp_path_factory):
    """Each case damages one artifact in its own store, then runs the command that reads it."""
    bank = lambda space: _copy_bank(trained, space)  # noqa: E731
    task = lambda space: _copy_task(trained, space)  # noqa: E731

    def foreign(space):   # an HDF5 file without any schema attributes
        with h5py.File(_bank_file(space), "w") as f:
            f["data"] = np.arange(4.0)

    def other_project(space):   # an HDF5 file of another tool, with its own schema attributes
        with h5py.File(_bank_file(space), "w") as f:
            f.attrs["schema"], f.attrs["version"] = "nwb", "2.6.0"
            f["acquisition/data"] = np.zeros((3, 3))

    def run_dir(space):
        make_run(space.root / "online" / "r", n=50)
        return space.root / "online" / "r"

    def cut_run(space):
        p = run_dir(space) / "run.h5"
        p.write_bytes(p.read_bytes()[:2000])

    def stray(space):
        _copy_bank(trained, space)
        (space.root / "bank" / "default" / ".bank.h5.x1y2.tmp").write_bytes(b"\0" * 100)

    online = ["online-run", "method=alsl", *SHORT_RUN, "progress=false"]
    cases = {
        "truncated bank": (online, lambda s: bank(s).write_bytes(bank(s).read_bytes()[:5000]), ["truncated"]),
        "foreign HDF5 as bank": (online, foreign, ["not an alsl artifact", "foreign"]),
        "another project's HDF5": (online, other_project, ["not an alsl artifact", "no alsl_schema"]),
        "a task file given as the bank": (online, lambda s: shutil.copy(trained.root / "offline" / "task01" /
                                                                        "task.h5", _bank_file(s)),
                                          ["'alsl.task' artifact, expected 'alsl.bank'"]),
        "future schema major": (online, lambda s: _edit(bank(s), lambda f: f.attrs.__setitem__(
            "alsl_schema_version", "2.0.0")), ["schema version 2.0.0", "reads 1.x"]),
        "complete flag missing": (online, lambda s: _edit(bank(s), lambda f: f.attrs.__delitem__("complete")),
                                  ["incomplete"]),
        "NaN inside": (online, lambda s: _edit(bank(s), lambda f: f["tasks/task02/mean"].__setitem__(0, np.nan)),
                       ["tasks/task02/mean", "non-finite"]),
        "wrong shape": (online, lambda s: _edit(bank(s), _replace("tasks/task03/cov", np.eye(3))),
                        ["tasks/task03/cov", "shape"]),
        "covariance not PSD": (online, lambda s: _edit(bank(s), _replace("tasks/task03/cov", -np.eye(4))),
                               ["tasks/task03/cov", "positive semi-definite"]),
        "bank basis differs from the critic's": ([*online, "basis.max_degree=3"], bank, ["critic basis", "differs"]),
        "malformed attribute": (online, lambda s: _edit(bank(s), lambda f: f.attrs.__setitem__("cost", "{not json")),
                                ["malformed"]),
        "task NaN inside": (["build-task-bank", "bank.tasks=[task01]"],
                            lambda s: _edit(task(s), lambda f: f["critic/samples"].__setitem__((0, 0), np.inf)),
                            ["critic/samples", "non-finite"]),
        "task wrong shape": (["build-task-bank", "bank.tasks=[task01]"],
                             lambda s: _edit(task(s), _replace("critic/samples", np.ones(4))),
                             ["critic/samples", "shape"]),
        "task stored config unusable": (["build-task-bank", "bank.tasks=[task01]"],
                                        lambda s: _edit(task(s), _replace("provenance/config", "seed: [1, 2]\n")),
                                        ["malformed", "seed"]),
        "truncated run for report": (["report", "run=STORE/online/r"], cut_run, ["truncated"]),
        "edited outside alsl (seal broken)": (online, lambda s: _unsealed_edit(bank(s)),
                                              ["damaged", "edited outside alsl"]),
        "zeroed bytes inside": (online, lambda s: _zero(bank(s), 0.6), ["damaged", "do not match the checksum"]),
        "seal overwritten": (online, lambda s: _zero(bank(s), 0.0), ["damaged", "seal"]),
        "stray temporary file": (["inspect", "STORE/bank/default/.bank.h5.x1y2.tmp"], stray,
                                 ["not an artifact", "temporary file"]),
        "text file named .h5": (["inspect", "STORE/notes.h5"],
                                lambda s: (s.root.mkdir(parents=True), (s.root / "notes.h5").write_text("hi")),
                                ["not an alsl artifact"]),
    }
    base = tmp_path_factory.mktemp("artifact_faults")
    argv = {slug(k): [a.replace("STORE", str(base / slug(k) / "store")) for a in v[0]] for k, v in cases.items()}
    prepare = {slug(k): v[1] for k, v in cases.items()}
    # one case per command through the console script; the others run the same stage entry in this process
    cli = {slug(k) for k in THROUGH_THE_CLI}
    results = run_batch(base, {k: v for k, v in argv.items() if k in cli}, {k: prepare[k] for k in cli})
    results |= in_stage(base, {k: v for k, v in argv.items() if k not in cli}, prepare)
    return {k: (results[slug(k)], cases[k][0][0], cases[k][2]) for k in cases}


THROUGH_THE_CLI = ("truncated bank", "task NaN inside", "truncated run for report", "text file named .h5")
ARTIFACT_CASES = ["truncated bank", "foreign HDF5 as bank", "another project's HDF5", "a task file given as the bank",
                  "future schema major", "complete flag missing", "NaN inside", "wrong shape", "covariance not PSD",
                  "bank basis differs from the critic's", "malformed attribute", "task NaN inside", "task wrong shape",
                  "task stored config unusable", "truncated run for report", "edited outside alsl (seal broken)",
                  "zeroed bytes inside", "seal overwritten", "stray temporary file", "text file named .h5"]


@pytest.mark.parametrize("case", ARTIFACT_CASES)
def test_a_bad_artifact_exits_3_with_one_line_naming_the_file(artifact_faults, case):
    (space, proc), command, needles = artifact_faults[case]
    line = error_line(proc, command, *needles, code=3)
    assert str(space.root) in line   # the file is named by its path
    assert not list(space.root.rglob("run.h5")) or case == "truncated run for report"


# ------------------------------------------------------------------ properties: never a traceback
runner = CliRunner()
# examples per property: 25 in make test; HYPOTHESIS_PROFILE=explore (tests/conftest.py) draws 300 new ones
_EXAMPLES = 25 if settings().derandomize else settings().max_examples


def _one_clean_answer(result, command: str, codes=(0, 2, 3)) -> None:
    """The CLI answered with an expected code; on failure exactly one `alsl <command>: error:` line."""
    assert result.exception is None or isinstance(result.exception, SystemExit), repr(result.exception)
    assert result.exit_code in codes, (result.exit_code, result.output)
    assert "Traceback" not in result.output
    if result.exit_code:
        lines = [ln for ln in result.output.splitlines() if ln.strip()]
        assert len(lines) == 1 and lines[0].startswith(f"alsl {command}: error: "), result.output


# Leaf keys of the online-run config (and a few offline ones) a user might set; values of every kind.
KEYS = ["seed", "scenario.dt", "scenario.horizon", "scenario.agent.radius", "scenario.agent.x0", "method.lam",
        "method.m_sel", "method.critic_rate", "method.consolidation", "selection.w_ac", "selection.max_cost",
        "selection.variant", "cost.Q", "cost.R", "critic.norm_power", "critic.extrapolation.count",
        "barrier.gain", "control.max", "run.diverge_error", "run.record_every", "tasks.switch",
        "scenario.reference.waypoints", "scenario.obstacles", "bank.name", "store.root", "progress"]
VALUES = st.one_of(
    st.integers(-10**6, 10**6).map(str),
    st.floats(allow_nan=True, allow_infinity=True, width=32).map(lambda v: repr(float(v))),
    st.text(alphabet="abcxyz_-.0123456789", min_size=0, max_size=8),
    st.sampled_from(["null", "true", "false", "[]", "{}", "[1,2]", "[[1,0],[0,1]]", "[[0,1,2]]", "'1e309'",
                     "[[0,0,0],[1,1,1]]", "nan", "-inf", "[a,b]", "{a: 1}", "${seed}", "${nope}"]),
)


OFFLINE_KEYS = ["task.horizon", "task.dt", "task.kind", "task.obstacle.shape", "task.obstacle.motion",
                "task.state_low", "offline.method", "offline.samples", "offline.threshold", "offline.resume",
                "plant.A", "plant.B", "plant.wind", "critic.init", "critic.init_weights", "basis.max_degree"]
STAGE_KEYS = st.one_of(st.tuples(st.just("online-run"), st.sampled_from(KEYS)),
                       st.tuples(st.just("offline-train"), st.sampled_from(OFFLINE_KEYS)))


@pytest.mark.slow
@settings(max_examples=_EXAMPLES, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(stage_key=STAGE_KEYS, value=VALUES, extra=st.sampled_from(["", "task=lqr", "plant=linear"]))
def test_any_config_value_gets_a_clean_answer(stage_key, value, extra):
    stage, key = stage_key
    args = ["check-config", stage, f"{key}={value}", *([extra] if extra and stage == "offline-train" else [])]
    _one_clean_answer(runner.invoke(app, args), "check-config", codes=(0, 2))


def _mutations(draw_paths):
    """Damage of every kind: truncation and zeroed bytes (the seal catches them), a dataset or attribute removed
    or replaced (resealed, so the readers' own checks must catch them)."""
    text = st.text("abc xyz01é.-", max_size=5)   # what HDF5 strings hold (UTF-8, no NUL)
    values = st.one_of(st.integers(-3, 3), st.floats(allow_nan=True, allow_infinity=True), text,
                       st.just([1.0, 2.0]), st.just(np.zeros((2, 3))), st.just(np.full(4, np.nan)))
    return st.one_of(
        st.tuples(st.just("truncate"), st.floats(0.0, 0.99)),
        st.tuples(st.just("zero"), st.floats(0.0, 0.99), st.integers(1, 512)),
        st.tuples(st.just("del_dataset"), st.sampled_from(draw_paths["datasets"])),
        st.tuples(st.just("set_dataset"), st.sampled_from(draw_paths["datasets"]), values),
        st.tuples(st.just("del_attr"), st.sampled_from(draw_paths["attrs"])),
        st.tuples(st.just("set_attr"), st.sampled_from(draw_paths["attrs"]), values),
    )


def _apply(path: Path, mutation) -> None:
    kind = mutation[0]
    if kind in ("truncate", "zero"):
        raw = bytearray(path.read_bytes())
        at = int(mutation[1] * len(raw))
        if kind == "truncate":
            raw = raw[:at]
        else:
            raw[at:at + mutation[2]] = bytes(len(raw[at:at + mutation[2]]))
        path.write_bytes(bytes(raw))
        return
    with edited(path) as f:   # resealed: the readers' checks behind the seal get the damage
        name = mutation[1]
        if kind == "del_dataset":
            del f[name]
        elif kind == "set_dataset":
            del f[name]
            f[name] = mutation[2]
        elif kind == "del_attr":
            del f.attrs[name]
        else:
            f.attrs[name] = mutation[2]


def _layout(path: Path) -> dict:
    names = []
    with h5py.File(path, "r") as f:
        f.visititems(lambda n, o: names.append(n) if isinstance(o, h5py.Dataset) else None)
        attrs = sorted(f.attrs)
    return {"datasets": sorted(names), "attrs": attrs}


@pytest.fixture(scope="module")
def pristine(trained, tmp_path_factory):
    """A bank, a task and a run to damage (copies made per example)."""
    base = tmp_path_factory.mktemp("pristine")
    make_run(base / "run", n=40)
    files = {"bank": trained.root / "bank" / "default" / "bank.h5",
             "task": trained.root / "offline" / "task01" / "task.h5", "run": base / "run" / "run.h5"}
    return base, files, {k: _layout(v) for k, v in files.items()}


def _readers(kind: str, path: Path, trained_root: Path):
    """What reads this artifact in the pipeline: each call either returns or raises ArtifactError."""
    from alsl_cli.pipeline.config import BankConfig, validate
    from alsl_cli.pipeline.stages import build_task_bank, load_bank
    from alsl_cli.reports.report import load_run

    if kind == "bank":
        good = read_artifact(trained_root / "bank" / "default" / "bank.h5", "alsl.bank")
        return [lambda: load_bank(path, good["exponents"], json.loads(good.attrs["cost"]))]
    if kind == "task":
        root = path.parents[2]
        cfg = validate({"store": {"root": str(root)}, "seed": 0, "progress": False,
                        "bank": {"name": "prop", "tasks": ["task01"], "frozen_test": False}}, BankConfig)
        return [lambda: build_task_bank(cfg, [], "x: 1")]
    return [lambda: load_run(path.parent)]


@pytest.mark.parametrize("kind", ["bank", "task", "run"])
def test_any_damaged_artifact_is_refused_cleanly(pristine, trained, tmp_path_factory, kind):
    base, files, layouts = pristine
    work = tmp_path_factory.mktemp(f"damaged-{kind}")
    counter = iter(range(10**6))

    @settings(max_examples=_EXAMPLES, deadline=None, suppress_health_check=[HealthCheck.too_slow,
                                                                      HealthCheck.function_scoped_fixture])
    @given(mutation=_mutations(layouts[kind]))
    def check(mutation):
        folder = work / str(next(counter))
        target = folder / ("offline/task01/task.h5" if kind == "task" else files[kind].name)
        target.parent.mkdir(parents=True)
        shutil.copy(files[kind], target)
        if kind == "run":
            shutil.copy(files["run"].parent / "summary.json", target.parent / "summary.json")
        _apply(target, mutation)
        for read in _readers(kind, target, trained.root):
            try:
                read()
            except ArtifactError as err:
                assert str(target.parent) in str(err) or str(target) in str(err)
        try:
            describe(target)
        except ArtifactError:
            pass
        _one_clean_answer(runner.invoke(app, ["inspect", str(target)]), "inspect", codes=(0, 3))

    check()


# Run, bank and task names a user might type: good ones, and ones that are not one folder name.
NAMES = st.sampled_from(["r1", "my-run_2", "../bank/default", "''", "/tmp/abs", ".hidden", "a/b", "x" * 201, ".."])


@pytest.mark.slow
@settings(max_examples=_EXAMPLES, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(data=st.data())
def test_any_combination_of_keys_gets_a_clean_answer_from_the_cli(data):
    """Combinations of dimensions, time grids, obstacle lists, schedules, plants and names (tests/test_inputs.py's
    strategies) through the real CLI's check-config: exit 0 or 2, never a traceback, one line when refused."""
    if data.draw(st.booleans()):
        stage, ovs = "online-run", [*data.draw(online_case()), f"run.name={data.draw(NAMES)}"]
        ovs.append(f"bank.name={data.draw(NAMES)}")
    else:
        stage, ovs = "offline-train", [*data.draw(offline_case()), f"task.name={data.draw(NAMES)}"]
    _one_clean_answer(runner.invoke(app, ["check-config", stage, *ovs]), "check-config", codes=(0, 2))
