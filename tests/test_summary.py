"""Tests of alsl_cli.pipeline.summary (the typed summary.json of a run and of a bank) and of the rule that the reports
and stages read and write through it and alsl_cli.pipeline.names, never spelling a key or a dataset themselves."""

from __future__ import annotations

import ast
import json
import math
from pathlib import Path

import pytest

from alsl_cli.pipeline import names
from alsl_cli.pipeline.errors import ArtifactError
from alsl_cli.pipeline.summary import (
    ABSENT,
    KEYS,
    TASK_KEYS,
    BankRecord,
    Forgetting,
    FrozenTest,
    RunSummary,
    TaskSummary,
    read_model,
    read_run_summary,
    value_at,
    write_summary,
)

PACKAGE = Path(__file__).resolve().parents[1] / "alsl_cli"

# A run's summary as online-run writes it (every key, in its order; NaN where a metric has no value).
WRITTEN = {
    "status": "complete", "scenario": "uav3", "method": "alsl", "seed": 0, "run": "uav3-alsl-s0", "bank": "default",
    "x0": [6.5, 3.0], "t_end": 3.0, "diverged": None, "collisions": 0,
    "collisions_per_obstacle": {"uav1": 0, "building": 0},
    "min_clearance": {"uav1": 0.399, "building": 4.2}, "min_safe_set": {"uav1": 0.95, "building": 24.6},
    "rmse": 0.13, "max_error": 0.41, "rmse_state": 0.13, "control_effort": 1.88, "feedback_effort": 0.42,
    "filter_infeasible_steps": 0,
    "avoidance": {"uav1": {"t": 3.0, "lateral": 0.31, "side": "left"}},
    "selection_relevance": 1.0, "selection_outcome": 0.75, "hjb_improvement": 1.3,
    "tasks": [{"obstacle": "uav1", "kind": "dynamic", "start": 0.0, "end": 3.0, "global_index": 11,
               "rmse": float("nan"), "hjb_median": 0.41, "hjb_last_second_mean": 1.79,
               "hjb_last_second_median": 1.65, "hjb_converge_time": None, "hjb_start_median": 0.2,
               "hjb_start_last_second_median": 1.27, "hjb_improvement": 1.3, "family": "uav",
               "selected": ["task07", "task04"], "selected_kinds": ["dynamic", "dynamic"],
               "selection_cost": [8.1e-13, 4.6e-12], "recalled_same": None, "selection_time_s": 0.0013,
               "selection_outcome": 0.75}],
    "overrides": ["scenario=uav3", "method=alsl"],
    "config": {"store": {"root": "/tmp/s"}, "seed": 0, "scenario": {"horizon": 3.0}},
    "forgetting": {"tasks": {"task01": {"own": 0.5, "best": 0.2, "final": 0.25, "excess": 0.05, "ratio": 1.25,
                                        "online": False, "last": False}},
                   "median_ratio_offline": 1.25, "median_ratio_online": None, "median_excess_offline": 0.05,
                   "median_excess_online": None},
    "metrics_missing": None,
    "timing": {"engine": "numba", "wall_s": 1.5, "loop_s": 0.01, "compile_s": 0.0, "step_us_median": 0.4,
               "step_us_p99": 0.9, "realtime_factor": 300.0, "selection_s": 0.0013},
    "input_sha256": ["043deace"],
    "run_sha256": "a313b605",
}


def _text(data) -> str:
    return json.dumps(data, indent=2, allow_nan=True) + "\n"


def test_a_written_summary_round_trips_byte_for_byte(tmp_path: Path) -> None:
    summary = RunSummary.exactly(WRITTEN)
    path = write_summary(tmp_path / "summary.json", summary)
    assert path.read_text() == _text(WRITTEN)          # the same keys, values (NaN too) and order
    again = read_model(path, RunSummary)
    assert _text(again.model_dump()) == _text(summary.model_dump()) and list(KEYS) == list(WRITTEN)
    assert math.isnan(again.tasks[0].rmse) and again.tasks[0].selected == ("task07", "task04")
    assert again.timing.engine == "numba" and again.avoidance["uav1"].side == "left"


def test_a_writer_is_refused_a_key_the_model_has_no_field_for() -> None:
    task = {**WRITTEN["tasks"][0], "new_metric": 1.0}
    with pytest.raises(ValueError, match=r"no field for tasks\.0\.new_metric, later"):
        RunSummary.exactly({**WRITTEN, "tasks": [task], "later": 2})


def test_an_older_summary_reads_with_its_keys_absent(tmp_path: Path) -> None:
    old = {k: WRITTEN[k] for k in ("status", "scenario", "method", "seed", "run", "collisions", "rmse")}
    old["tasks"] = [{"obstacle": "uav1", "rmse": 0.1, "selected": [], "selection_cost": []}]
    (tmp_path / "summary.json").write_text(json.dumps(old))
    summary = read_model(tmp_path / "summary.json", RunSummary)
    assert summary.forgetting is None and summary.timing.wall_s is None and summary.avoidance == {}
    assert not summary.bank_recorded and summary.bank is None          # before the key: not "no bank"
    assert RunSummary(bank=None).bank_recorded                          # null: the method loads none
    task = summary.tasks[0]
    assert task.held(TASK_KEYS.rmse) == 0.1 and task.held(TASK_KEYS.hjb_converge_time) is ABSENT
    assert value_at(summary, f"{KEYS.timing}.wall_s") is ABSENT and value_at(summary, KEYS.rmse) == 0.13
    assert value_at(RunSummary.exactly(WRITTEN), "min_clearance.uav1") == 0.399


@pytest.mark.parametrize("text, needle", [
    ("[1, 2]", "must hold a JSON object, got list"),
    ('{"rmse": ', "cannot read summary.json"),
    ('{"tasks": [{"rmse": "fast"}]}', "summary.json is malformed: tasks.0.rmse: "),
    ('{"forgetting": {"tasks": []}}', "summary.json is malformed: forgetting.tasks: "),
])
def test_a_malformed_summary_is_one_error_naming_the_file(tmp_path: Path, text: str, needle: str) -> None:
    (tmp_path / "summary.json").write_text(text)
    with pytest.raises(ArtifactError) as err:
        read_run_summary(tmp_path)
    assert needle in str(err.value) and str(tmp_path / "summary.json") in str(err.value)
    assert "\n" not in str(err.value)


def test_a_summary_must_be_of_the_run_beside_it(tmp_path: Path) -> None:
    write_summary(tmp_path / "summary.json", RunSummary.exactly(WRITTEN))
    (tmp_path / "run.h5").write_bytes(b"another run")
    with pytest.raises(ArtifactError, match="is not the summary of the run.h5 beside it"):
        read_run_summary(tmp_path)


def test_the_frozen_test_and_the_bank_record() -> None:
    test = FrozenTest.of({"a": {"init": 2.0, "bank_mean": 2.5, "learning": 1.5},
                          "b": {"init": 4.0, "bank_mean": 3.0, "learning": 3.5},
                          "c": {"init": 0.0, "bank_mean": 1.0, "learning": 1.0}})
    assert [t.mean_vs_init for t in test.tasks.values()] == [0.25, -0.25, None]
    assert test.median_mean_vs_init == 0.0
    record = BankRecord(bank="default", cost={"name": "paper"}, frozen_test=test)
    dumped = record.model_dump()
    assert list(dumped) == ["bank", "cost", "frozen_test"]
    assert list(dumped["frozen_test"]["tasks"]["a"]) == ["init", "bank_mean", "learning", "mean_vs_init"]
    assert BankRecord.exactly(json.loads(json.dumps(dumped))) == record


def test_keys_are_the_fields_and_a_misspelt_one_fails() -> None:
    assert KEYS.rmse == "rmse" and TASK_KEYS.hjb_median == "hjb_median"
    with pytest.raises(AttributeError, match="no key 'rsme'"):
        _ = KEYS.rsme
    assert [m[:2] for m in Forgetting(median_ratio_online=1.0).medians()] == [("median_ratio_online", "online")]
    assert TaskSummary().selected == ()


# ------------------------------------------------------------------ nothing else spells a key or a dataset

def _is_config(node: ast.AST) -> bool:
    """A read from a Hydra config (`cfg`): its sections share names with summary keys (run, scenario)."""
    return isinstance(node, ast.Name) and node.id == "cfg"


def _string_reads(tree: ast.AST) -> list[tuple[int, str]]:
    """(line, key) of every x["key"] and x.get("key", ...) with a literal key, x not a Hydra config."""
    out = []
    for node in ast.walk(tree):
        if (isinstance(node, ast.Subscript) and isinstance(node.slice, ast.Constant)
                and isinstance(node.slice.value, str) and not _is_config(node.value)):
            out.append((node.lineno, node.slice.value))
        if (isinstance(node, ast.Call) and isinstance(node.func, ast.Attribute) and node.func.attr == "get"
                and node.args and isinstance(node.args[0], ast.Constant) and isinstance(node.args[0].value, str)
                and not _is_config(node.func.value)):
            out.append((node.lineno, node.args[0].value))
    return out


SUMMARY_KEYS = set().union(*(model.model_fields for model in (RunSummary, TaskSummary, Forgetting, BankRecord,
                                                               FrozenTest)))


@pytest.mark.parametrize("module", sorted(p.name for p in (PACKAGE / "reports").glob("*.py")))
def test_no_report_reads_a_summary_key_by_its_literal(module: str) -> None:
    source = (PACKAGE / "reports" / module).read_text()
    reads = [(line, key) for line, key in _string_reads(ast.parse(source)) if key in SUMMARY_KEYS]
    assert reads == [], f"reports/{module} reads summary keys as literals: {reads}"
    assert "as_mapping" not in source and "as_list" not in source


def _literals(path: Path) -> set[str]:
    return {n.value for n in ast.walk(ast.parse(path.read_text())) if isinstance(n, ast.Constant)
            and isinstance(n.value, str)}


ARTIFACT_NAMES = {value for cls in (names.Run, names.Task, names.Bank) for key, value in vars(cls).items()
                  if key.isupper() and "/" in value} | {names.RUN_SCHEMA, names.TASK_SCHEMA, names.BANK_SCHEMA,
                                                        names.RUN_FILE, names.BANK_FILE, names.TASK_FILE,
                                                        names.SUMMARY_FILE}


@pytest.mark.parametrize("module", ["pipeline/stages.py", "pipeline/summary.py", "cli/commands/report.py",
                                    *sorted(f"reports/{p.name}" for p in (PACKAGE / "reports").glob("*.py"))])
def test_stages_and_reports_spell_no_artifact_name(module: str) -> None:
    spelt = _literals(PACKAGE / module) & ARTIFACT_NAMES
    assert spelt == set(), f"{module} spells {sorted(spelt)}: use alsl_cli.pipeline.names"
