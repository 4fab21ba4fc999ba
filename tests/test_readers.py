"""Readers read only what they should (issue 24, item 1), through the commands a user runs.

A task.h5 or run.h5 made to point outside itself (HDF5 external storage, virtual datasets, links), to declare
sizes it cannot hold, to nest its JSON past any bound, or to name a module: `report`, `build-task-bank` and
`alsl inspect` refuse it with exit 3 and one line naming the file and the object, before reading any data and
without importing anything. A summary.json is checked against the run.h5 it goes with: its digest is required,
and what can be recomputed from run.h5 is, so an edited value is refused, not shown.
"""

from __future__ import annotations

import hashlib
import json
import shutil
from pathlib import Path

import h5py
import pytest
import yaml
from conftest import SHORT_RUN, SHORT_TASK, assert_ok, edited, error_line, here

from alsl_cli.pipeline.artifacts import seal

SECRET = "TOP SECRET: the colleague's private key\n"


@pytest.fixture(scope="module")
def store(tmp_path_factory) -> Path:
    """A store with task01 trained short and two short online runs, seeds 0 and 1 (read-only: tests copy what
    they change)."""
    base = tmp_path_factory.mktemp("readers")
    root = base / "store"
    for args in (["offline-train", "task=1", *SHORT_TASK], ["online-run", "method=no_memory", *SHORT_RUN],
                 ["online-run", "method=no_memory", *SHORT_RUN, "seed=1"]):
        proc = here([*args, f"store.root={root}", "progress=false"], base)
        assert proc.returncode == 0, proc.stderr
    return root


def _copy(store: Path, tmp_path: Path) -> Path:
    root = tmp_path / "store"
    shutil.copytree(store, root)
    return root


def _secret(tmp_path: Path, size: int) -> Path:
    path = tmp_path / "secret.txt"
    path.write_bytes((SECRET * (size // len(SECRET) + 1)).encode()[:size])
    return path


def _external(path: Path, name: str, secret: Path) -> None:
    """Replace dataset `name` of the artifact by one of its shape and dtype whose bytes are `secret`'s."""
    with edited(path) as f:
        shape, dtype = f[name].shape, f[name].dtype
        del f[name]
        f.create_dataset(name, shape=shape, dtype=dtype, external=[(str(secret), 0, secret.stat().st_size)])


def _repair(run: Path) -> None:
    """Name the edited run.h5's digest in its summary, as someone who edits both would (the pairing check alone
    then passes)."""
    digest = hashlib.sha256((run / "run.h5").read_bytes()).hexdigest()
    _edit_summary(run, lambda doc: doc.update(run_sha256=digest))


def _no_secret_anywhere(root: Path) -> None:
    for p in root.rglob("*"):
        if p.is_file() and p.name != "secret.txt":
            assert b"TOP SECRET" not in p.read_bytes(), p


def test_a_task_with_external_storage_is_refused_by_report_bank_and_inspect(store, tmp_path):
    """Before: `report run=<task>` wrote the secret's text into the report and `build-task-bank` copied it into
    bank.h5 (both exit 0). Now each command, and `alsl inspect` of the file and of its folder, says exit 3 naming
    the file and the dataset, and no file holds the secret."""
    root = _copy(store, tmp_path)
    task = root / "offline" / "task01" / "task.h5"
    with h5py.File(task) as f:
        size = f["critic/weights"].size * 8
    _external(task, "critic/weights", _secret(tmp_path, size))
    words = f"{task}: dataset 'critic/weights' keeps its data in another file (HDF5 external storage)"
    cwd = tmp_path / "cwd"
    cwd.mkdir()
    error_line(here(["report", f"run={task.parent}", f"store.root={root}"], cwd), "report", words, code=3)
    error_line(here(["build-task-bank", "bank.tasks=[task01]", "bank.frozen_test=false", f"store.root={root}",
                     "progress=false"], cwd), "build-task-bank", words, code=3)
    error_line(here(["inspect", str(task)], cwd), "inspect", words, code=3)
    listing = here(["inspect", str(root)], cwd)
    assert listing.returncode == 0 and "offline/task01/task.h5  dataset 'critic/weights' keeps its data in another" \
        in listing.stdout
    _no_secret_anywhere(root)


def test_a_run_whose_e_hjb_is_a_system_file_is_refused_by_report(store, tmp_path):
    """Before: the run report plotted the bytes of the file e_hjb pointed at (exit 0)."""
    root = _copy(store, tmp_path)
    run = root / "online" / "uav3-no_memory-s0"
    with h5py.File(run / "run.h5") as f:
        size = f["e_hjb"].size * 8
    _external(run / "run.h5", "e_hjb", _secret(tmp_path, size))
    _repair(run)
    error_line(here(["report", f"run={run}", f"store.root={root}"], tmp_path), "report",
               f"{run / 'run.h5'}: dataset 'e_hjb' keeps its data in another file (HDF5 external storage)", code=3)
    _no_secret_anywhere(root)


@pytest.mark.parametrize("kind", ["soft link", "external link"])
def test_links_in_a_run_are_refused_by_report_and_inspect(store, tmp_path, kind):
    """A soft or an external link in place of a dataset (before: followed, or read as a missing dataset)."""
    root = _copy(store, tmp_path)
    run = root / "online" / "uav3-no_memory-s0"
    with edited(run / "run.h5") as f:
        del f["e_hjb"]
        f["e_hjb"] = h5py.SoftLink("/t") if kind == "soft link" else h5py.ExternalLink(str(tmp_path / "x.h5"), "/t")
    _repair(run)
    words = f"{run / 'run.h5'}: 'e_hjb' is {'a' if kind == 'soft link' else 'an'} {kind}"
    error_line(here(["report", f"run={run}", f"store.root={root}"], tmp_path), "report", words, code=3)
    error_line(here(["inspect", str(run / "run.h5")], tmp_path), "inspect", words, code=3)


def test_sizes_no_file_holds_are_refused_by_report_and_inspect(store, tmp_path):
    """A dataset of 1e12 declared rows (before: MemoryError, exit 70)."""
    root = _copy(store, tmp_path)
    run = root / "online" / "uav3-no_memory-s0"
    with edited(run / "run.h5") as f:
        f.create_dataset("tasks/01/huge", shape=(10**12, 4), dtype="f8")
    _repair(run)
    words = f"{run / 'run.h5'}: dataset 'tasks/01/huge' declares shape (1000000000000, 4) of float64"
    error_line(here(["report", f"run={run}", f"store.root={root}"], tmp_path), "report", words, code=3)
    error_line(here(["inspect", str(run / "run.h5")], tmp_path), "inspect", words, code=3)


@pytest.mark.parametrize(("attr", "value", "words"), [
    ("inputs", "[" * 50_000 + "]" * 50_000, "cannot read its 'inputs' attribute: nested 50000 levels deep"),
    ("packages", '["numpy"]', "its 'packages' attribute holds a list, expected a mapping of text to text"),
])
def test_deep_or_mistyped_provenance_is_refused_by_report_and_inspect(store, tmp_path, attr, value, words):
    """JSON nested past the recursion limit (before: RecursionError, exit 70) and a list where a mapping
    belongs (before: exit 70 in `inspect`, a TypeError in the report)."""
    root = _copy(store, tmp_path)
    run = root / "online" / "uav3-no_memory-s0"
    with edited(run / "run.h5") as f:
        f.attrs[attr] = value
    _repair(run)
    for args in (["report", f"run={run}", f"store.root={root}"], ["inspect", str(run / "run.h5")]):
        error_line(here(args, tmp_path), args[0], str(run / "run.h5"), words, code=3)


@pytest.mark.parametrize(("target", "shown"), [
    ("alsl_test_hostile_plant:Plant", "alsl_test_hostile_plant:Plant"),
    ("alsl_test_hostile_plant:Plant\n$(rm -rf ~)", "module:Class"),   # repeated only if it reads as a path
])
def test_build_task_bank_imports_no_module_a_task_names(store, tmp_path, monkeypatch, target, shown):
    """A task.h5 whose stored config names plant=custom with a module of the attacker's choice (before:
    validating it imported the module, which ran, then exit 3). Now the stored target is text: exit 3 naming it
    and how to name the plant in the command, in one line, and the module never ran."""
    root = _copy(store, tmp_path)
    modules = tmp_path / "modules"
    modules.mkdir()
    marker = tmp_path / "MARKER"
    (modules / "alsl_test_hostile_plant.py").write_text(f"open({str(marker)!r}, 'w').write('ran')\n")
    monkeypatch.syspath_prepend(str(modules))
    task = root / "offline" / "task01" / "task.h5"
    with edited(task) as f:
        config = yaml.safe_load(f["provenance/config"].asstr()[()])
        config["plant"] = {"name": "custom", "target": target}
        del f["provenance/config"]
        f.create_dataset("provenance/config", data=yaml.safe_dump(config), dtype=h5py.string_dtype())
    args = ["build-task-bank", "bank.tasks=[task01]", "bank.frozen_test=false", f"store.root={root}", "progress=false"]
    error_line(here(args, tmp_path), "build-task-bank",
               f"{task}: trained on the user plant plant.target={target!r}; alsl imports no module an artifact "
               "names", f"+plant=custom plant.target={shown}`", code=3)
    assert not marker.exists(), "the module the task names ran"


def test_build_task_bank_refuses_a_task_of_another_plant_than_the_command_names(store, tmp_path):
    """The command names a plant (+plant=unicycle): every task must have been trained on it, compared as text."""
    root = _copy(store, tmp_path)
    args = ["build-task-bank", "bank.tasks=[task01]", "bank.frozen_test=false", f"store.root={root}",
            "progress=false", "+plant=unicycle"]
    error_line(here(args, tmp_path), "build-task-bank", f"{root / 'offline' / 'task01' / 'task.h5'}: trained on "
               "another plant than the command names (plant.name: 'planar_uav' -> 'unicycle'", code=3)
    assert not (root / "bank").exists() or not list((root / "bank").rglob("bank.h5"))


# ------------------------------------------------------------------ summaries checked against their run
def _edit_summary(run: Path, change) -> Path:
    path = run / "summary.json"
    doc = json.loads(path.read_text())
    change(doc)
    path.write_text(json.dumps(doc, indent=2, allow_nan=True))
    return path


def _as_written_before_the_record(run: Path) -> None:
    """The pair as online-run wrote it before run.h5 held the summary's record: run.h5 without
    provenance/summary, the summary naming that run.h5's digest."""
    with h5py.File(run / "run.h5", "r+") as f:
        del f["provenance/summary"]
    seal(run / "run.h5")
    _repair(run)


EDITS = {   # an edit of summary.json -> the key the refusal names
    "rmse": (lambda doc: doc.update(rmse=doc["rmse"] / 10), "rmse"),
    "collisions": (lambda doc: doc.update(collisions=0 if doc["collisions"] else 5), "collisions"),
    "min clearance": (lambda doc: doc["min_clearance"].update(uav1=9.0), "min_clearance.uav1"),
    "a task's rmse": (lambda doc: doc["tasks"][0].update(rmse=0.001), "tasks.0.rmse"),
    "status": (lambda doc: doc.update(status="diverged"), "status"),
}


@pytest.mark.parametrize("record", [True, False], ids=["with its record", "written before the record"])
def test_report_refuses_an_edited_summary_naming_the_key(store, tmp_path, record):
    """Before: an edited rmse (collisions, clearance, a task window's rmse, status) was shown as is (exit 0).
    Now `report run=` says exit 3 naming the summary and the key, and so does every reader of the summary:
    checked against the record run.h5 holds, or, for a run written before it, against the values recomputed
    from run.h5's time series. The unedited summary reads as before."""
    from alsl_cli.pipeline.errors import ArtifactError
    from alsl_cli.reports.rundata import load_run

    root = _copy(store, tmp_path)
    run = root / "online" / "uav3-no_memory-s0"
    if not record:
        _as_written_before_the_record(run)
    assert load_run(run).summary.rmse > 0   # unedited: read as before
    original = (run / "summary.json").read_text()
    for change, key in EDITS.values():
        (run / "summary.json").write_text(original)
        summary = _edit_summary(run, change)
        with pytest.raises(ArtifactError, match=f"^{summary}: {key} is .* \\(an edited summary\\)"):
            load_run(run)
    error_line(here(["report", f"run={run}", f"store.root={root}"], tmp_path), "report",
               f"{summary}: {key} is ", "(an edited summary)", code=3)


def test_a_key_added_to_a_summary_is_refused(store, tmp_path):
    root = _copy(store, tmp_path)
    run = root / "online" / "uav3-no_memory-s0"
    summary = _edit_summary(run, lambda doc: doc["min_clearance"].update(ghost=0.1))
    error_line(here(["report", f"run={run}", f"store.root={root}"], tmp_path), "report",
               f"{summary}: min_clearance.ghost is in summary.json, not in the run.h5", code=3)


def test_a_summary_without_its_digest_is_refused_even_of_another_seed(store, tmp_path):
    """Before: deleting run_sha256 turned the pairing check off, and seed 0's summary beside seed 1's run.h5
    was reported as that run (exit 0)."""
    root = _copy(store, tmp_path)
    online = root / "online"
    summary = _edit_summary(online / "uav3-no_memory-s0", lambda doc: doc.pop("run_sha256"))
    error_line(here(["report", f"run={summary.parent}", f"store.root={root}"], tmp_path), "report",
               f"{summary} names no run_sha256", code=3)
    shutil.copy(summary, online / "uav3-no_memory-s1" / "summary.json")
    error_line(here(["report", f"run={online / 'uav3-no_memory-s1'}", f"store.root={root}"], tmp_path), "report",
               f"{online / 'uav3-no_memory-s1' / 'summary.json'} names no run_sha256", code=3)


def test_compare_lists_an_edited_summary_as_not_included_with_the_reason(store, tmp_path):
    """`report compare=` reads every run's summary through the same check: an edited one is left out of the
    table, listed as not included with the reason (before: its edited rmse entered the means)."""
    root = _copy(store, tmp_path)
    online = root / "online"
    edited_summary = _edit_summary(online / "uav3-no_memory-s1", lambda doc: doc.update(rmse=1e-6))
    assert_ok(here(["report", f"compare={online}", f"out={tmp_path / 'cmp'}", f"store.root={root}"], tmp_path))
    text = (tmp_path / "cmp" / "comparison.md").read_text()
    section = text.split("## Runs not included / partial")[1]
    assert f"| {online / 'uav3-no_memory-s1'} | no | {edited_summary}: rmse is 1e-06 in summary.json" in section
    assert "| no_memory | complete | 1 | 0 |" in text   # the other seed alone


def test_online_run_refuses_a_bank_whose_plant_json_nests_past_any_bound(store, tmp_path):
    """The bank's plant and cost signatures are JSON attributes too (before: RecursionError, exit 70)."""
    root = _copy(store, tmp_path)
    assert_ok(here(["build-task-bank", "bank.tasks=[task01]", "bank.name=one", "bank.frozen_test=false",
                    f"store.root={root}", "progress=false"], tmp_path))
    bank = root / "bank" / "one" / "bank.h5"
    with edited(bank) as f:
        f.attrs["plant"] = "[" * 100_000 + "]" * 100_000
    error_line(here(["online-run", "method=alsl", "bank.name=one", *SHORT_RUN, f"store.root={root}",
                     "progress=false"], tmp_path), "online-run",
               f"{bank}: cannot read its 'plant' attribute: nested 100000 levels deep", code=3)


def test_an_edited_or_planted_summary_directs_no_report_anywhere(store, tmp_path):
    """A folder outside a store's online/ and offline/ reports into the store its summary records (a sweep
    job's): that store.root is read from the summary only as its run vouches for it. Before: an edited summary
    beside a run, or one planted beside a shared task.h5, sent the report to any absolute folder."""
    victim = tmp_path / "victim"
    job, task = tmp_path / "jobs" / "j0", tmp_path / "shared" / "task01"
    shutil.copytree(store / "online" / "uav3-no_memory-s0", job)
    _edit_summary(job, lambda doc: doc["config"]["store"].update(root=str(victim)))
    task.mkdir(parents=True)
    shutil.copy(store / "offline" / "task01" / "task.h5", task)
    shutil.copy(job / "summary.json", task)
    cwd = tmp_path / "cwd"
    cwd.mkdir()
    error_line(here(["report", f"run={job}"], cwd), "report", f"{job / 'summary.json'}: config.store.root is ",
               code=3)
    assert_ok(here(["report", f"run={task}"], cwd))
    assert (cwd / "runs" / "reports" / "task01").is_dir() and not victim.exists()


def test_inspect_shows_the_summary_record_of_a_run(store, tmp_path):
    proc = assert_ok(here(["inspect", str(store / "online" / "uav3-no_memory-s0" / "run.h5")], tmp_path))
    assert "  summary:   a record of the summary.json beside it" in proc.stdout and "at provenance/summary" in proc.stdout


def test_a_key_added_to_a_summary_is_named_on_one_line_whatever_its_text(store, tmp_path):
    from alsl_cli.pipeline.errors import ArtifactError
    from alsl_cli.pipeline.summary import read_run_summary

    root = _copy(store, tmp_path)
    run = root / "online" / "uav3-no_memory-s0"
    _edit_summary(run, lambda doc: doc["min_clearance"].update({"a\nb": 0.1}))
    with pytest.raises(ArtifactError, match="'min_clearance.a\\\\nb' is in summary.json") as err:
        read_run_summary(run)
    assert "\n" not in str(err.value)


def test_a_summary_that_is_a_pipe_or_too_large_is_refused_at_once(tmp_path):
    """A summary.json that is a named pipe blocked `report` and `report compare=` for ever (the read waits for a
    writer); one past any size alsl writes would be read whole. Both are refused, one line naming the file, before
    a byte is read."""
    import os
    import threading

    from alsl_cli.pipeline.errors import ArtifactError
    from alsl_cli.pipeline.summary import SUMMARY_MAX_BYTES, RunSummary, read_model

    pipe = tmp_path / "pipe" / "summary.json"
    pipe.parent.mkdir()
    os.mkfifo(pipe)
    said: list[str] = []

    def read() -> None:
        try:
            read_model(pipe, RunSummary)
        except ArtifactError as err:
            said.append(str(err))

    reader = threading.Thread(target=read, daemon=True)
    reader.start()
    reader.join(10)
    if reader.is_alive():   # release the blocked open, then fail
        os.close(os.open(pipe, os.O_WRONLY | os.O_NONBLOCK))
        pytest.fail("reading a summary.json that is a pipe blocked")
    assert said and said[0].startswith(f"{pipe}: ") and "not a regular file" in said[0], said
    big = tmp_path / "big" / "summary.json"
    big.parent.mkdir()
    with open(big, "wb") as fh:   # sparse: the size without the bytes
        fh.truncate(SUMMARY_MAX_BYTES + 1)
    with pytest.raises(ArtifactError, match="over the limit of"):
        read_model(big, RunSummary)
