"""File-system trouble and hostile input, refused clearly (issue 11): through the real CLI, each case answers with
exit 3 (a file or folder that cannot be written) or 2 (a config or argument), one `alsl <command>: error:` line
naming the path, never a traceback; a report writes nothing but its output folder, and replaces it as a whole.

Read-only and full file systems are real ones: a tmpfs mounted for the test (root only; skipped otherwise) and
`chattr +i` (root on ext4 and the like; skipped where it does not work). Every mount is undone at teardown.
"""

from __future__ import annotations

import hashlib
import shutil
import time
from pathlib import Path

import pytest
from conftest import error_line, remount, run_batch, sh
from test_report import make_run

from alsl_cli.pipeline.errors import ArtifactError, ConfigError
from alsl_cli.reports.document import report_folder

RUN_FILES = {"fig1_snapshots.png", "fig2_tracking_error.png", "fig3_hjb_error.png", "timeline.png",
             "clearance.png", "states_inputs.png", "report.md", "report.html"}
COMPARE_FILES = {"compare_trajectories.png", "compare_tracking_error.png", "compare_clearance.png",
                 "comparison.csv", "comparison.md", "report.html"}
LONG = "a" * 300   # a folder name over the 255 bytes of a name


# ------------------------------------------------------------------ real read-only, full and immutable folders
@pytest.fixture
def immutable():
    """`immutable(folder)` sets chattr +i on a folder (skips where the file system or user cannot); cleared at
    teardown so pytest can delete it."""
    done: list[Path] = []

    def freeze(folder: Path) -> Path:
        proc = sh("chattr", "+i", str(folder))
        if proc.returncode:
            pytest.skip(f"chattr +i does not work here: {proc.stderr.strip()}")
        done.append(folder)
        probe = folder / "probe"
        try:
            probe.mkdir()
        except PermissionError:
            return folder
        probe.rmdir()
        pytest.skip("chattr +i does not stop this user from writing")

    yield freeze
    for folder in done:
        sh("chattr", "-i", str(folder))


def _fill(folder: Path) -> None:
    """Use up a small tmpfs: its inodes (so not even a folder can be made) and its blocks."""
    for i in range(10_000):
        try:
            (folder / f"f{i}").write_bytes(b"x" * 4096)
        except OSError:
            break


def _digest(folder: Path) -> dict[str, str]:
    return {p.name: hashlib.sha256(p.read_bytes()).hexdigest() for p in sorted(folder.iterdir())}


def _temporaries(folder: Path) -> list[str]:
    return sorted(p.name for p in folder.iterdir() if p.name.endswith(".tmp"))


# ------------------------------------------------------------------ 1. Hydra's job set-up: exit 3, one line naming the path
def _as_file(space):
    space.root.parent.mkdir(parents=True, exist_ok=True)
    space.root.write_text("not a folder\n")


def _long_name(space):
    space.root = space.root.parent / LONG


def _check_set_up_errors(done, cases) -> None:
    for key, (argv, _, needles) in cases.items():
        space, proc = done[key]
        line = error_line(proc, argv[0], *needles, code=3)
        assert str(space.root) in line, (key, line)
        space.assert_cwd_clean()


def test_a_file_as_store_and_a_name_over_255_bytes_exit_3_naming_the_path(tmp_path):
    """store.root naming a regular file, and a folder name over 255 bytes: Hydra creating the job folder fails
    (before: a traceback and exit 1); the CLI names the file in the way, or the name and its length."""
    cases = {"file": (["offline-train", "task=3", "progress=false"], _as_file, ["is a file, not a folder"]),
             "long": (["build-task-bank", "progress=false"], _long_name, ["300 bytes, over 255"])}
    _check_set_up_errors(run_batch(tmp_path, {k: v[0] for k, v in cases.items()},
                                   {k: v[1] for k, v in cases.items()}), cases)


def test_read_only_immutable_and_full_file_systems_exit_3_naming_the_path(tmp_path, mounts, immutable):
    """A read-only mount, an immutable folder (chattr +i: root ignores permission bits, not these) and a full
    disk (a tmpfs out of inodes and blocks) under the store: one line naming the folder and the system's reason."""

    def read_only(space):
        mounts(space.root, "size=1m")
        remount(space.root, "ro")

    def frozen(space):
        space.root.mkdir(parents=True)
        immutable(space.root)

    def full(space):
        mounts(space.root, "size=64k", "nr_inodes=16")
        _fill(space.root)

    bank = ["build-task-bank", "progress=false"]
    cases = {"read_only": (bank, read_only, ["Read-only file system"]),
             "immutable": (["online-run", "progress=false"], frozen, ["Operation not permitted"]),
             "full": (bank, full, ["No space left on device"])}
    _check_set_up_errors(run_batch(tmp_path, {k: v[0] for k, v in cases.items()},
                                   {k: v[1] for k, v in cases.items()}), cases)


def test_hydra_config_errors_stay_one_line_with_exit_2(ws):
    """Hydra's own errors now reach the CLI as exceptions (HYDRA_FULL_ERROR): a missing config (an IOError to
    Hydra) is still a config error, exit 2, not a file-system one. --info skips the preflight, so Hydra finds it."""
    error_line(ws.run("online-run", "--info", "all", "scenario=nope"), "online-run",
               "Could not find 'scenario/nope'", "Available options in 'scenario'", "uav3", code=2)


# ------------------------------------------------------------------ 2. report and inspect on a read-only store
def test_report_and_inspect_work_on_a_read_only_store(tmp_path, mounts):
    """Nothing but its output folder is written by a report (no .hydra/ record, no log file, no job folder), so
    with a writable out= it runs on a read-only store; without one it says it cannot write the report there."""
    store = mounts(tmp_path / "ro", "size=4m")
    make_run(store / "online" / "r", n=60)
    before = sorted(str(p.relative_to(store)) for p in store.rglob("*"))
    remount(store, "ro")

    def on(space):
        space.root = store

    cases = {
        "run": ["report", "run=" + str(store / "online" / "r"), "out=" + str(tmp_path / "out_run")],
        "default_out": ["report", "run=" + str(store / "online" / "r")],
        "inspect": ["inspect", str(store / "online" / "r" / "run.h5")],
    }
    done = run_batch(tmp_path / "cases", cases, {k: on for k in cases})
    for key in ("run", "inspect"):
        space, proc = done[key]
        assert proc.returncode == 0, (key, proc.stderr)
        space.assert_cwd_clean()
    assert {p.name for p in (tmp_path / "out_run").iterdir()} == RUN_FILES
    assert "alsl.run" in done["inspect"][1].stdout and "complete" in done["inspect"][1].stdout
    line = error_line(done["default_out"][1], "report", str(store / "reports" / "r"), "Read-only file system",
                      "nothing was written", code=3)
    assert "Traceback" not in line
    assert sorted(str(p.relative_to(store)) for p in store.rglob("*")) == before


# ------------------------------------------------------------------ 3. a report is written as a whole, or not at all
def test_a_report_replaces_its_folder_as_a_whole(tmp_path, mounts):
    """A report of another kind into the same folder leaves none of the earlier one's files; a rewrite that fails
    on a full disk leaves the earlier report complete and byte for byte as it was, and no temporary folder."""
    runs = tmp_path / "store" / "online"
    make_run(runs / "first", n=60)
    make_run(runs / "second", n=80, method="no_memory")
    disk = mounts(tmp_path / "disk", "size=8m")
    to_compare, small = tmp_path / "a" / "report", disk / "report"
    run1, run2, every = "run=" + str(runs / "first"), "run=" + str(runs / "second"), "compare=" + str(runs)

    first = run_batch(tmp_path / "one", {"to_compare": ["report", run1, f"out={to_compare}"]})
    assert first["to_compare"][1].returncode == 0, first["to_compare"][1].stderr
    assert {p.name for p in to_compare.iterdir()} == RUN_FILES
    shutil.copytree(to_compare, small)   # the same report on the small disk
    kept = _digest(small)
    used = int(sh("du", "-sk", str(disk)).stdout.split()[0])
    remount(disk, f"size={used + 64}k")   # room for a few files of the next report, not for all of it

    second = run_batch(tmp_path / "two", {"to_compare": ["report", every, f"out={to_compare}"],
                                          "full": ["report", run2, f"out={small}"]})
    assert second["to_compare"][1].returncode == 0, second["to_compare"][1].stderr
    assert {p.name for p in to_compare.iterdir()} == COMPARE_FILES   # no figure of the run report is left
    error_line(second["full"][1], "report", str(small), "No space left on device",
               "the earlier report there is unchanged", code=3)
    assert _digest(small) == kept and "Run report: first" in (small / "report.md").read_text()
    assert _temporaries(disk) == [] and _temporaries(to_compare.parent) == []


def test_a_failing_writer_leaves_the_earlier_folder_and_no_temporary_one(tmp_path):
    """An interrupted writer (here a KeyboardInterrupt) changes nothing; a folder that is not a report (files no
    report writes: a run folder given as out=, notes of one's own) is never replaced."""
    run = tmp_path / "run"
    make_run(run, n=20)
    with pytest.raises(ArtifactError, match=r"not a report folder \(it holds run\.h5, summary\.json\)"), \
            report_folder(run):
        pass
    assert {p.name for p in run.iterdir()} == {"run.h5", "summary.json"}
    target = tmp_path / "report"
    with report_folder(target) as build:
        (build / "report.html").write_text("one")
        (build / "report.md").write_text("one")
    with pytest.raises(KeyboardInterrupt), report_folder(target) as build:
        (build / "report.html").write_text("two")
        raise KeyboardInterrupt
    assert {p.name: p.read_text() for p in target.iterdir()} == {"report.html": "one", "report.md": "one"}
    assert sorted(p.name for p in tmp_path.iterdir()) == ["report", "run"]
    (target / "notes.txt").write_text("mine")
    with pytest.raises(ArtifactError, match="not a report folder"), report_folder(target):
        pass
    assert (target / "notes.txt").read_text() == "mine"


# ------------------------------------------------------------------ 4. YAML: oversized files and alias bombs
def _bomb(levels: int) -> str:
    lines = ["name: bomb", "a0: &a0 [x, x, x, x, x, x, x, x, x]"]
    lines += [f"a{k}: &a{k} [{', '.join([f'*a{k - 1}'] * 9)}]" for k in range(1, levels + 1)]
    return "\n".join(lines) + "\n"


def test_alias_bombs_and_oversized_yaml_are_refused_before_hydra_composes(tmp_path):
    """A 5-level alias bomb (83 s and 1.4 GB in Hydra) in the user's search path: exit 2 and one line naming the
    file and the limit, from the stage and from check-config, in seconds."""
    bombs = tmp_path / "bombs"
    (bombs / "scenario").mkdir(parents=True)
    (bombs / "scenario" / "bomb.yaml").write_text(_bomb(5))
    search = f"hydra.searchpath=[file://{bombs}]"
    cases = {"stage": ["online-run", search, "scenario=bomb", "progress=false"],
             "check": ["check-config", "online-run", search, "scenario=bomb"]}
    start = time.monotonic()
    done = run_batch(tmp_path / "cases", cases)
    assert time.monotonic() - start < 60   # the bomb composed would take minutes
    for key, command in (("stage", "online-run"), ("check", "check-config")):
        space, proc = done[key]
        error_line(proc, command, str(bombs / "scenario" / "bomb.yaml"), "20000 nodes added by aliases", code=2)
        assert not space.root.exists()


def test_the_yaml_limits(tmp_path):
    """Over 1 MiB, or aliases adding over 20,000 nodes (4 levels of nine: 74,740), is refused; 3 levels (8,309
    nodes, about a second in Hydra), a scenario reusing an anchor and alsl's own conf/ pass; the search path of
    the arguments is found in all its spellings."""
    from alsl_cli.pipeline import yaml_guard

    conf = Path(__file__).resolve().parents[1] / "alsl_cli" / "conf"
    (tmp_path / "scenario").mkdir()
    files = {"huge": "name: huge\n" + "#" * (1 << 20) + "\n", "bomb4": _bomb(4), "bomb3": _bomb(3),
             "mine": (conf / "scenario" / "uav3.yaml").read_text().replace(
                 "shape: {type: disk, radius: 0.5}", "shape: &disk {type: disk, radius: 0.5}", 1)}
    files["mine"] = files["mine"].replace("shape: {type: disk, radius: 0.5}", "shape: *disk")
    for name, text in files.items():
        (tmp_path / "scenario" / f"{name}.yaml").write_text(text)
    check = {name: tmp_path / "scenario" / f"{name}.yaml" for name in files}
    with pytest.raises(ConfigError, match="over the limit of 1048576 bytes"):
        yaml_guard.check_file(check["huge"])
    with pytest.raises(ConfigError, match="expand 58 nodes to 74740"):
        yaml_guard.check_file(check["bomb4"])
    assert yaml_guard.expanded_nodes(yaml_guard.yaml.parse(files["bomb3"]))[:2] == (47, 8309)
    for name in ("bomb3", "mine"):
        yaml_guard.check_file(check[name])
    yaml_guard.check_search_path([], conf)
    args = [f"hydra.searchpath=[file://{tmp_path}/a,pkg://x]", f"+hydra.searchpath=[file://{tmp_path}/b]",
            "-cd", str(tmp_path / "c"), f"--config-dir={tmp_path}/d", "seed=1", "-cp", "../../conf"]
    commands = Path(yaml_guard.__file__).parents[1] / "cli" / "commands"
    assert yaml_guard.search_dirs(args) == [*(tmp_path / x for x in "abcd"), commands / "../../conf"]


# ------------------------------------------------------------------ 5. long names; 6. run= given a file
def test_long_names_are_cut_in_figures_tables_and_html_and_run_needs_a_folder(tmp_path):
    """A 100,000-character method name (147 s of figure layout before) is cut to 60 characters with an ellipsis
    in comparison.md and report.html (the CSV keeps it whole); `run=<a file>` says run= takes a folder."""
    runs = tmp_path / "store" / "online"
    name = "m" * 100_000
    make_run(runs / "long", n=60, method=name)
    make_run(runs / "plain", n=60)
    out = tmp_path / "out"
    start = time.monotonic()
    done = run_batch(tmp_path / "cases", {"compare": ["report", "compare=" + str(runs), f"out={out}"],
                                          "file": ["report", "run=" + str(runs / "plain" / "run.h5")]})
    assert time.monotonic() - start < 60
    proc = done["compare"][1]
    assert proc.returncode == 0, proc.stderr
    cut = "m" * 59 + "…"
    for page in ("comparison.md", "report.html"):
        text = (out / page).read_text()
        assert cut in text and "m" * 61 not in text, page
    assert name in (out / "comparison.csv").read_text()
    error_line(done["file"][1], "report", "run= takes a run folder", str(runs / "plain" / "run.h5"),
               f"run={runs / 'plain'}", code=2)
    shutil.rmtree(out)
