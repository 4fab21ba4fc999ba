"""Reading many or hostile folders stays bounded (issue 24, item 5): every YAML alsl reads goes through the YAML
guard (a sweep job's `.hydra/config.yaml` and `overrides.yaml`, the config an artifact stored), a job record that is
an alias bomb, too deep or not a regular file is listed as not included in seconds, and `report compare=` or
`sweep=` over too many runs or files stops with one line."""

from __future__ import annotations

import os
import subprocess
import sys
import time
from pathlib import Path
from types import SimpleNamespace

import pytest
from conftest import error_line, here
from test_filesystem import _bomb
from test_report import make_run
from test_sweep import _lam_job

from alsl_cli.pipeline import stages, yaml_guard
from alsl_cli.pipeline.errors import ArtifactError
from alsl_cli.pipeline.names import HYDRA_OVERRIDES, JOB_MARKER
from alsl_cli.reports import runs as rruns
from alsl_cli.reports.compare import write_comparison
from alsl_cli.reports.rundata import RunData

pytestmark = pytest.mark.kernel_free


def _list_bomb(levels: int) -> str:
    """A YAML list (an overrides.yaml's shape) whose aliases expand ninefold per level."""
    lines = ["- &a0 [x, x, x, x, x, x, x, x, x]"]
    lines += [f"- &a{k} [{', '.join([f'*a{k - 1}'] * 9)}]" for k in range(1, levels + 1)]
    return "\n".join(lines) + "\n"


def _deep(levels: int) -> str:
    return "[" * levels + "]" * levels + "\n"


HOSTILE = {
    # 9 ** 9 nodes expanded: no end before (OmegaConf expands every alias)
    "config-bomb": ("config.yaml", lambda p: p.write_text(_bomb(9))),
    # a list of 9 ** 9 nodes: 105 s, then exit 70 MemoryError before
    "overrides-bomb": ("overrides.yaml", lambda p: p.write_text(_list_bomb(9))),
    # 100,000 levels: RecursionError in the loader
    "config-deep": ("config.yaml", lambda p: p.write_text(_deep(100_000))),
    # a pipe: open() would wait for a writer forever
    "config-fifo": ("config.yaml", lambda p: (p.unlink(), os.mkfifo(p))),
}


# Both reports of a folder, in a subprocess: a read that never ends fails the test (timeout) instead of hanging it.
_BOTH = """
import sys
from pathlib import Path
from alsl_cli.reports.compare import write_comparison
from alsl_cli.reports.sweep import write_sweep
folder, out = Path(sys.argv[1]), Path(sys.argv[2])
write_sweep(folder, out / "sweep")
write_comparison(folder, out / "compare")
"""


def test_hostile_job_records_are_listed_as_not_included_in_seconds(tmp_path: Path) -> None:
    """A sweep of two good jobs and one per hostile .hydra record (an alias bomb, a nesting 100,000 deep, a pipe)
    and one whose job marker is a pipe: the sweep report and the comparison of its folder both finish within
    seconds (before: no end, or 105 s then MemoryError), each hostile job listed with its file named."""
    folder = tmp_path / "sweep-x"
    for lam in ("0.1", "0.2"):
        _lam_job(folder, lam, 0)
    bad = {}
    for k, (case, (name, spoil)) in enumerate(HOSTILE.items()):
        job = _lam_job(folder, f"{k + 3}", 0)
        spoil(job / ".hydra" / name)
        bad[case] = (job, name)
    piped = _lam_job(folder, "9", 0)
    os.mkfifo(piped / JOB_MARKER)   # how the job ended, as a pipe: reading it would wait forever
    proc = subprocess.run([sys.executable, "-c", _BOTH, str(folder), str(tmp_path / "out")], capture_output=True,
                          text=True, timeout=60, check=False, cwd=tmp_path)
    assert proc.returncode == 0, proc.stderr
    sweep_md = (tmp_path / "out" / "sweep" / "sweep.md").read_text()
    compare_md = (tmp_path / "out" / "compare" / "comparison.md").read_text()
    assert f"jobs: {3 + len(bad)} (2 complete, 1 failed, {len(bad)} unreadable)" in sweep_md
    line = next(ln for ln in sweep_md.splitlines() if piped.name in ln and "|" in ln)
    assert f"its marker {piped / JOB_MARKER} is unreadable" in line and "not a regular file" in line
    # the comparison finds each run by its summary.json too, and lists the records it cannot read
    assert f"runs: {3 + len(bad)} complete, 0 partial, {len(bad) - 1} not included" in compare_md
    for case, (job, name) in bad.items():
        texts = (sweep_md,) if name == HYDRA_OVERRIDES else (sweep_md, compare_md)   # a comparison reads no overrides
        for text in texts:
            line = next(ln for ln in text.splitlines() if job.name in ln and "|" in ln)
            assert str(job / ".hydra" / name) in line, (case, line)


def test_every_yaml_guard_limit_is_a_clear_refusal(tmp_path: Path) -> None:
    """load_text and load_file refuse, naming the file: an alias bomb, a nesting past MAX_DEPTH, more than
    MAX_BYTES, a pipe, text that is not YAML or not UTF-8; and load what is within the limits."""
    cases = {"bomb": _bomb(4), "deep": _deep(yaml_guard.MAX_DEPTH + 1), "huge": "a: " + "x" * yaml_guard.MAX_BYTES,
             "broken": "a: [1, 2\n", "fine": "a: &x [1, 2]\nb: *x\n"}
    for key, text in cases.items():
        (tmp_path / f"{key}.yaml").write_text(text)
    (tmp_path / "latin1.yaml").write_bytes(b"a: \xe9\n")
    os.mkfifo(tmp_path / "pipe.yaml")
    needles = {"bomb": "aliases expand", "deep": f"more than {yaml_guard.MAX_DEPTH}", "huge": "over the limit",
               "broken": "not YAML", "latin1": "not UTF-8", "pipe": "not a regular file"}
    for key, needle in needles.items():
        path = tmp_path / f"{key}.yaml"
        with pytest.raises(ArtifactError, match=needle) as caught:
            yaml_guard.load_file(path)
        assert str(path) in str(caught.value) and "\n" not in str(caught.value)
    assert yaml_guard.load_file(tmp_path / "fine.yaml") == {"a": [1, 2], "b": [1, 2]}
    with pytest.raises(ArtifactError, match="x.h5: its stored config"):
        yaml_guard.load_text(_bomb(4), "x.h5: its stored config")
    assert yaml_guard.load_text("a: 1", "t") == {"a": 1}


def test_a_stored_config_that_is_a_bomb_is_refused_not_expanded() -> None:
    """The config an artifact stored (provenance/config): an alias bomb is one ArtifactError naming the file
    (before: loaded, then expanded by the comparison with the command's config); a run report's horizon from it
    is unknown (None), not a hang."""
    art = SimpleNamespace(path=Path("store/offline/t/task.h5"), config_yaml=_bomb(9))
    start = time.monotonic()
    with pytest.raises(ArtifactError, match=r"task\.h5: its stored config \(provenance/config\): its YAML aliases"):
        stages.stored_config(art)
    run = RunData.__new__(RunData)
    object.__setattr__(run, "config_yaml", _bomb(9))
    assert run.horizon is None
    assert time.monotonic() - start < 5


def test_a_comparison_over_too_many_runs_or_files_stops_with_one_line(tmp_path: Path, monkeypatch) -> None:
    """More run folders than MAX_RUNS, or more files and folders than MAX_ENTRIES, under compare=: one
    ArtifactError naming the folder and the limit (exit 3 from the CLI), nothing read past it."""
    folder = tmp_path / "store" / "online"
    for seed in range(4):
        make_run(folder / f"r{seed}", n=20, seed=seed)
    monkeypatch.setattr(rruns, "MAX_RUNS", 3)
    with pytest.raises(ArtifactError, match=f"{folder} holds more than 3 runs"):
        write_comparison(folder, tmp_path / "out")
    monkeypatch.setattr(rruns, "MAX_RUNS", 4)
    write_comparison(folder, tmp_path / "out")
    monkeypatch.setattr(rruns, "MAX_ENTRIES", 6)
    with pytest.raises(ArtifactError, match=f"{folder} holds more than 6 files and folders"):
        write_comparison(folder, tmp_path / "out")


def test_the_limits_reach_the_command_line(tmp_path: Path, monkeypatch) -> None:
    """`report compare=` over a folder of more than MAX_ENTRIES entries: exit 3, one line naming it."""
    folder = tmp_path / "many"
    for i in range(8):
        (folder / f"d{i}").mkdir(parents=True)
    monkeypatch.setattr(rruns, "MAX_ENTRIES", 6)
    proc = here(["report", f"compare={folder}", f"store.root={tmp_path / 'store'}"], tmp_path)
    error_line(proc, "report", str(folder), "more than 6 files and folders", code=3)


def test_a_comparison_goes_into_the_store_of_its_source(tmp_path: Path) -> None:
    """`report compare=<store>/online` from another folder writes <store>/reports/compare-online (before:
    ./runs/reports/compare-online under the working folder, where two stores' comparisons overwrite each other);
    so do a store root, a sweep folder <store>/multirun/online/<date> and a sweep job's run report;
    store.root= still says otherwise."""
    from alsl_cli.cli.commands.report import _store

    cwd = tmp_path / "cwd"
    cwd.mkdir()
    outs = {}
    for store in ("a", "b"):
        make_run(tmp_path / store / "online" / "r", n=20, seed=0)
        proc = here(["report", f"compare={tmp_path / store / 'online'}"], cwd)
        assert proc.returncode == 0, proc.stderr
        outs[store] = tmp_path / store / "reports" / "compare-online" / "comparison.md"
        assert outs[store].exists()
    assert list(cwd.iterdir()) == []
    store = tmp_path / "a"
    date = store / "multirun" / "online" / "2026-01-01_00-00-00"
    (date / "000-uav3-alsl-s0").mkdir(parents=True)
    assert _store(store, "runs", [], folder_of_runs=True) == store
    assert _store(store / "online", "runs", [], folder_of_runs=True) == store
    assert _store(date, "runs", [], folder_of_runs=True) == store
    assert _store(store / "multirun", "runs", [], folder_of_runs=True) == store
    assert _store(date / "000-uav3-alsl-s0", "runs", []) == store   # a sweep job's run: was <store>/multirun
    assert _store(store / "online", "elsewhere", ["store.root=elsewhere"], folder_of_runs=True) == Path("elsewhere")
