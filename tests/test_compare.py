"""Tests of alsl_cli.reports.compare: the comparison table, finding runs, the figures and `alsl report compare=`."""

from __future__ import annotations

import csv
import json
import shutil
from pathlib import Path

import matplotlib

matplotlib.use("Agg")

import matplotlib.image as mpimg  # noqa: E402
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
import pytest  # noqa: E402
import yaml  # noqa: E402
from conftest import SHORT_RUN, _workspace, assert_ok, in_stage  # noqa: E402
from test_report import (  # noqa: E402
    _run_markdown,
    assert_self_contained,
    make_run,
    memory_section,
    write_bank_summary,
)

from alsl_cli.model.stats import bootstrap_ci, paired_bootstrap_ci  # noqa: E402
from alsl_cli.pipeline.errors import ArtifactError  # noqa: E402
from alsl_cli.pipeline.summary import RunSummary  # noqa: E402
from alsl_cli.reports import blocks as rblocks  # noqa: E402
from alsl_cli.reports import compare, document  # noqa: E402
from alsl_cli.reports import compare_figures as cfigures  # noqa: E402
from alsl_cli.reports import rundata as rdata  # noqa: E402
from alsl_cli.reports import runs as rruns  # noqa: E402
from alsl_cli.reports import table as rtable  # noqa: E402


@pytest.fixture(scope="module")
def run_dir(tmp_path_factory: pytest.TempPathFactory) -> Path:
    path = tmp_path_factory.mktemp("runs") / "demo_run"
    make_run(path)
    return path


# ------------------------------------------------------------------ the table


def _entry(method: str, seed: int, status: str = "complete", **keys) -> rruns.RunEntry:
    summary = {"status": status, "scenario": "uav3", "method": method, "seed": seed, **keys}
    return rruns.RunEntry(Path(f"/runs/{method}-s{seed}-{status}"), RunSummary.model_validate(summary))


def _row(table: rtable.ComparisonTable, method: str, status: str = "complete") -> rtable.Row:
    (row,) = [r for r in table.rows if r.method == method and r.status == status]
    return row


def test_seeds_share_a_row_with_a_bootstrap_interval() -> None:
    entries = [_entry("alsl", s, rmse=v) for s, v in ((2, 4.0), (0, 1.0), (1, 2.0))]
    entries.append(_entry("no_memory", 0, rmse=3.0, collisions=2))
    table = rtable.comparison_table(entries)
    alsl, no_memory = _row(table, "alsl"), _row(table, "no_memory")
    assert [r.method for r in table.rows] == ["alsl", "no_memory"]
    assert alsl.seeds == "0, 1, 2" and len(alsl.runs) == 3
    assert alsl.cells["rmse"] == rtable.Stat(*bootstrap_ci([1.0, 2.0, 4.0]), 3, 3)
    assert no_memory.cells["rmse"] == rtable.Stat(3.0, 3.0, 3.0, 1, 1)
    assert alsl.cells["collisions"].of == 0 and no_memory.cells["collisions"].mean == 2.0
    overall = document.render_markdown([rtable._section_table(table, rtable.OVERALL)])
    mean, lo, hi = bootstrap_ci([1.0, 2.0, 4.0])
    assert f"| alsl | complete | 3 | 0, 1, 2 | — | {mean:.4g} [{lo:.4g}, {hi:.4g}] |" in overall
    lines = list(csv.DictReader(rtable.comparison_csv(table).splitlines()))
    assert [(line["method"], line["n"]) for line in lines] == [("alsl", "3"), ("no_memory", "1")]
    assert float(lines[0]["rmse_lo"]) == lo and float(lines[1]["rmse"]) == 3.0
    assert lines[0]["collisions"] == ""


def test_a_partial_run_gets_its_own_row() -> None:
    entries = [
        _entry("alsl", 0, rmse=1.0),
        _entry("alsl", 1, rmse=1.5),
        _entry("alsl", 2, "diverged", rmse=9.0),
    ]
    table = rtable.comparison_table(entries)
    assert [(r.status, len(r.runs)) for r in table.rows] == [("complete", 2), ("diverged", 1)]
    assert _row(table, "alsl").cells["rmse"].mean == 1.25
    assert _row(table, "alsl", "diverged").cells["rmse"].mean == 9.0


def test_null_absent_and_flag_cells() -> None:
    task = {"obstacle": "uav1", "kind": "dynamic", "hjb_converge_time": None}
    entries = [
        _entry("alsl", 0, selection_relevance=0.5, tasks=[{**task, "recalled_same": True}]),
        _entry("alsl", 1, selection_relevance=None, tasks=[{**task, "recalled_same": False}]),
        _entry("alsl", 2, tasks=[task], forgetting={"median_ratio_offline": 2.0,
                                                     "tasks": {"task01": {"own": 1.0, "final": 2.0, "ratio": 2.0}}}),
    ]
    table = rtable.comparison_table(entries)
    cells = _row(table, "alsl").cells
    assert cells["selection_relevance"] == rtable.Stat(0.5, 0.5, 0.5, 1, 2)
    text = {c.key: rtable._stat_text(cells[c.key], c.kind) for c in table.columns}
    assert text["selection_relevance"] == "0.5 (1 of 2)"
    assert text["filter_infeasible_steps"] == "—"
    assert text["task1.uav1.hjb_converge_time"] == "not reached"
    assert text["task1.uav1.recalled_same"] == "1 of 2"  # run 2 lacks the key: not counted
    assert text["forgetting.median_ratio_offline"] == "2" and text["forgetting.tasks.task01.ratio"] == "2"
    assert "forgetting.tasks.task01.own" not in text     # the residuals stay in summary.json
    assert [c.section for c in table.columns][-1] == rtable.FORGETTING


def test_columns_keep_their_order_whatever_the_reading_order() -> None:
    a = _entry("alsl", 0, min_clearance={"uav1": 0.3}, tasks=[{"obstacle": "uav1", "rmse": 0.1}])
    b = _entry("reset", 0, min_clearance={"box": 0.2}, forgetting={"median_ratio_online": 1.0})
    for entries in ([a, b], [b, a]):
        keys = [c.key for c in rtable.comparison_table(entries).columns]
        assert keys[0] == "collisions" and {keys[1], keys[2]} == {"min_clearance.uav1", "min_clearance.box"}
        assert keys[3:11] == [
            "rmse",
            "max_error",
            "control_effort",
            "feedback_effort",
            "hjb_improvement",
            "selection_outcome",
            "selection_relevance",
            "filter_infeasible_steps",
        ]
        assert keys[11:] == [
            "timing.wall_s",
            *(f"task1.uav1.{f}" for f, _, _ in rtable._TASK_FIELDS),
            "forgetting.median_ratio_online",
        ]


def test_paired_rows_difference_by_seed() -> None:
    entries = [_entry("alsl", s, rmse=float(s), collisions=s) for s in range(4)]
    entries += [_entry("no_memory", s, rmse=s + 1.0 + 0.1 * s, collisions=s) for s in range(4)]
    entries += [_entry("reset", 0, rmse=1.0)]  # one shared seed: no paired row
    (row,) = rtable.comparison_table(entries).paired
    assert (row.method, row.baseline, row.pairs) == ("no_memory", "alsl", 4)
    diffs = [1.0 + 0.1 * s for s in range(4)]
    assert row.cells["rmse"] == rtable.Stat(*paired_bootstrap_ci(diffs, [0.0] * 4), 4, 4)
    assert row.cells["collisions"] == rtable.Stat(0.0, 0.0, 0.0, 4, 4)


def _pairing(table: rtable.ComparisonTable) -> list[tuple[str, str, str]]:
    return [(r.scenario, r.method, r.baseline) for r in table.paired]


def test_the_baseline_is_alsl_else_the_first_method() -> None:
    entries = [_entry(m, s, rmse=float(s)) for m in ("aaa", "alsl", "reset") for s in range(2)]
    entries += [_entry(m, s, scenario="box", rmse=1.0) for m in ("nominal", "reset") for s in range(2)]
    table = rtable.comparison_table(entries)
    assert _pairing(table) == [
        ("box", "reset", "nominal"),
        ("uav3", "aaa", "alsl"),
        ("uav3", "reset", "alsl"),
    ]
    assert table.baseline is None and table.unpaired == ()
    assert "`alsl` if it ran, else the first method" in document.render_markdown(
        rtable.paired_blocks(table)
    )


def test_a_named_baseline_and_one_line_where_it_did_not_run() -> None:
    entries = [_entry(m, s, rmse=float(s)) for m in ("alsl", "ewc_other", "reset") for s in range(2)]
    entries += [_entry(m, s, scenario="box", rmse=1.0) for m in ("alsl", "reset") for s in range(2)]
    entries.append(_entry("ewc_other", 0, "diverged", scenario="box"))  # a partial run is no baseline
    table = rtable.comparison_table(entries, baseline="ewc_other")
    assert _pairing(table) == [("uav3", "alsl", "ewc_other"), ("uav3", "reset", "ewc_other")]
    assert table.unpaired == ("box",)
    text = document.render_markdown(rtable.paired_blocks(table))
    assert "Each method minus the baseline `ewc_other`" in text
    assert [line for line in text.splitlines() if "box" in line] == [
        "Baseline `ewc_other` has no complete run in `box`: nothing is paired there."
    ]
    # Named but absent everywhere: the section is that line alone, no table.
    alone = rtable.comparison_table(entries, baseline="nothing")
    assert alone.paired == () and alone.unpaired == ("box", "uav3")
    blocks = rtable.paired_blocks(alone)
    assert not any(isinstance(b, document.Table) for b in blocks)
    assert "Baseline `nothing` has no complete run in `box`, `uav3`" in document.render_markdown(blocks)


def _windows(rmse: list[float], hjb: list[float]) -> list[dict]:
    return [
        {"obstacle": f"uav{k}", "kind": "dynamic", "rmse": r, "hjb_median": h}
        for k, (r, h) in enumerate(zip(rmse, hjb, strict=True), start=1)
    ]


def test_task_windows_are_paired_by_index() -> None:
    # Per seed and window the method differs from alsl by a constant (dyadic numbers: exact sums).
    entries = []
    for s in range(3):
        rmse = [0.5 * s + 0.25 * k for k in (1, 2, 3)]
        hjb = [0.0625 * (s + 1) * k for k in (1, 2, 3)]
        entries.append(_entry("alsl", s, selection_relevance=0.5, tasks=_windows(rmse, hjb)))
        entries.append(
            _entry(
                "no_memory",
                s,
                selection_relevance=0.75,
                tasks=_windows([r + 0.125 for r in rmse], [h - 0.03125 for h in hjb]),
            )
        )
    table = rtable.comparison_table(entries)
    (row,) = table.paired
    for k in (1, 2, 3):
        assert row.cells[f"task{k}.uav{k}.rmse"] == rtable.Stat(0.125, 0.125, 0.125, 3, 3)
        assert row.cells[f"task{k}.uav{k}.hjb_median"] == rtable.Stat(-0.03125, -0.03125, -0.03125, 3, 3)
    assert row.cells["selection_relevance"] == rtable.Stat(0.25, 0.25, 0.25, 3, 3)
    overall, windows = [b for b in rtable.paired_blocks(table) if isinstance(b, document.Table)]
    assert overall.header[-1] == "Δ selection kind match" and overall.rows[0][-1] == "0.25 [0.25, 0.25]"
    assert windows.header == (
        "scenario",
        "method",
        "baseline",
        "pairs",
        "task window",
        "Δ RMSE [m]",
        "Δ HJB median",
    )
    assert windows.rows == tuple(
        (
            "uav3",
            "no_memory",
            "alsl",
            "3",
            f"task {k}: uav{k} (dynamic)",
            "0.125 [0.125, 0.125]",
            "-0.03125 [-0.03125, -0.03125]",
        )
        for k in (1, 2, 3)
    )


def test_avoidance_sides_and_the_last_second_median() -> None:
    lateral = [0.25 * (s + 1) if s < 7 else -0.5 for s in range(8)]
    last = [0.001 * (s + 1) for s in range(8)]
    entries = [
        _entry(
            "alsl",
            s,
            avoidance={"uav1": {"t": 2.0, "lateral": lateral[s], "side": "left" if s < 7 else "right"}},
            tasks=[{"obstacle": "uav1", "hjb_last_second_median": last[s], "recalled_same": s < 5}],
        )
        for s in range(8)
    ]
    # An older summary (no avoidance, no last-second median) and one with nothing earlier to recall.
    entries += [_entry("old", s, tasks=[{"obstacle": "uav1", "recalled_same": None}]) for s in range(2)]
    entries += [
        _entry("mix", s, tasks=[{"obstacle": "uav1", "recalled_same": v}])
        for s, v in enumerate((True, None, False))
    ]
    table = rtable.comparison_table(entries)
    text = {
        (r.method, c.key): rtable._stat_text(r.cells[c.key], c.kind)
        for r in table.rows
        for c in table.columns
    }
    mean, lo, hi = bootstrap_ci(lateral)
    assert text["alsl", "avoidance.uav1.lateral"] == f"{mean:.4g} [{lo:.4g}, {hi:.4g}]"
    assert text["alsl", "avoidance.uav1.left"] == "left 7 of 8"
    mean, lo, hi = bootstrap_ci(last)
    assert text["alsl", "task1.uav1.hjb_last_second_median"] == f"{mean:.4g} [{lo:.4g}, {hi:.4g}]"
    assert text["alsl", "task1.uav1.recalled_same"] == "5 of 8"
    assert text["mix", "task1.uav1.recalled_same"] == "1 of 2"  # null is left out
    for key in (
        "avoidance.uav1.lateral",
        "avoidance.uav1.left",
        "task1.uav1.hjb_last_second_median",
        "task1.uav1.recalled_same",
    ):
        assert text["old", key] == "—", key
    sections = rtable._sections(table)
    assert sections[:3] == [rtable.OVERALL, rtable.AVOIDANCE, "task 1: uav1"]
    avoidance = rtable._section_table(table, rtable.AVOIDANCE)
    assert avoidance.header[-2:] == ("uav1 lateral [m]", "uav1 side")
    assert [r[0] for r in avoidance.rows] == ["alsl"]  # rows with no value in the section are left out
    (line,) = [x for x in csv.DictReader(rtable.comparison_csv(table).splitlines()) if x["method"] == "alsl"]
    assert float(line["avoidance.uav1.left"]) == 7 / 8


def test_write_comparison_shows_avoidance_and_last_second(tmp_path: Path) -> None:
    approach = {"UAV-1": {"t": 3.5, "lateral": 0.42, "side": "left"}}
    last = [{"hjb_last_second_median": 2.5e-5}, {}, {}]
    make_run(tmp_path / "runs" / "a", n=40, summary_extra={"avoidance": approach}, task_extra=last)
    make_run(tmp_path / "runs" / "old", n=40, method="old")
    text = compare.write_comparison(tmp_path / "runs", tmp_path / "out").read_text()
    section = text.split("## Avoidance\n")[1].split("\n## ")[0]
    assert "| alsl | complete | 1 | 7 | 0.42 | left 1 of 1 |" in section.splitlines()
    assert "| old |" not in section
    assert "| alsl | complete | 1 | 7 | 0.05 | 0.0001 | 2.5e-05 | — | 3.25 | — |" in text
    assert "| old | complete | 1 | 7 | 0.05 | 0.0001 | — | — | 3.25 | — |" in text


def test_report_compare_takes_a_baseline(tmp_path: Path) -> None:
    runs = tmp_path / "runs"
    for method in ("alsl", "reset"):
        for seed in (0, 1):
            make_run(runs / f"{method}-s{seed}", n=40, method=method, seed=seed)
    cases = {
        "reset": ["report", f"compare={runs}", "baseline=reset"],
        "missing": ["report", f"compare={runs}", "baseline=ewc_other"],
    }
    results = in_stage(tmp_path / "cli", cases)
    texts = {}
    for key, (w, proc) in results.items():
        assert_ok(proc)
        texts[key] = (w.root / "reports" / "compare-runs" / "comparison.md").read_text()
    assert "| two_uavs_building | alsl | reset | 2 | 0 [0, 0] |" in texts["reset"]
    assert "Baseline `ewc_other` has no complete run in `two_uavs_building`" in texts["missing"]


# ------------------------------------------------------------------ comparison: finding runs


def _job(folder: Path, scenario: str, method: str, seed: int) -> Path:
    """A Hydra multirun job folder of online-run (only .hydra/, as Hydra leaves it; the job writes its run here)."""
    hydra_dir = folder / f"{seed:03d}-{scenario}-{method}-s{seed}" / ".hydra"
    hydra_dir.mkdir(parents=True)
    config = {
        "seed": seed,
        "scenario": {"name": scenario},
        "method": {"name": method},
        "run": {"name": "${scenario.name}-${method.name}-s${seed}"},
    }
    (hydra_dir / "config.yaml").write_text(yaml.safe_dump(config))
    return hydra_dir.parent


def test_find_runs_finds_multirun_jobs_with_or_without_their_run(tmp_path: Path) -> None:
    sweep = tmp_path / "store" / "multirun" / "online" / "2026-01-01_00-00-00"
    done = [_job(sweep, "uav3", "alsl", 0), _job(sweep, "uav3", "reset", 2)]
    crashed = _job(sweep, "uav3", "alsl", 1)
    offline = tmp_path / "store" / "multirun" / "offline" / "x" / "task01" / ".hydra"
    offline.mkdir(parents=True)
    (offline / "config.yaml").write_text(yaml.safe_dump({"task": {"name": "task01"}, "run": None}))
    unreadable = sweep / "garbled" / ".hydra"
    unreadable.mkdir(parents=True)
    (unreadable / "config.yaml").write_text("run: [unclosed\n")
    for job in done:
        make_run(job, n=30)
    make_run(tmp_path / "store" / "online" / "single", n=30)   # a single run: not in the sweep

    runs, issues = rruns.find_runs(sweep)
    assert [p.resolve() for p in runs] == sorted(p.resolve() for p in [*done, crashed])
    assert [(i.path, i.included) for i in issues] == [(unreadable.parent, "no")]
    entries, missing = rruns.load_entries(runs)
    assert len(entries) == 2 and [(i.included, "summary.json" in i.reason) for i in missing] == [("no", True)]
    assert missing[0].path.resolve() == crashed.resolve()

    # From the store root, the runs are found by their summaries and by the jobs: once each, the single run too.
    runs_from_root, _ = rruns.find_runs(tmp_path / "store")
    assert sorted(p.resolve() for p in runs_from_root) == sorted(
        p.resolve() for p in [*runs, tmp_path / "store" / "online" / "single"])


def test_find_runs_follows_symlinked_run_folders_and_ends_on_a_loop(tmp_path: Path) -> None:
    """Run folders linked into a comparison folder are found (before: "no online run found"), a link loop ends,
    and a run reached twice (by its folder and a link) counts once."""
    store = tmp_path / "store" / "online"
    for name in ("a", "b"):
        make_run(store / name, n=30)
    pick = tmp_path / "pick"
    pick.mkdir()
    (pick / "a").symlink_to(store / "a", target_is_directory=True)
    (pick / "b").symlink_to(store / "b", target_is_directory=True)
    (pick / "again").symlink_to(pick, target_is_directory=True)   # a loop
    (pick / "a-too").symlink_to(store / "a", target_is_directory=True)
    runs, issues = rruns.find_runs(pick)
    assert sorted(p.resolve() for p in runs) == [(store / "a").resolve(), (store / "b").resolve()]
    assert issues == []
    sweep = tmp_path / "sweep"
    sweep.mkdir()
    (sweep / "000-job").symlink_to(_job(tmp_path / "jobs", "uav3", "alsl", 0), target_is_directory=True)
    jobs, _ = rruns.find_jobs(sweep)
    assert [job.name for job, _ in jobs] == ["000-job"]


def test_find_runs_needs_a_folder(tmp_path: Path) -> None:
    with pytest.raises(ArtifactError, match="does not exist"):
        rruns.find_runs(tmp_path / "nothing")
    with pytest.raises(ArtifactError, match="no online run found"):
        compare.write_comparison(tmp_path, tmp_path / "out")


def test_write_comparison_of_synthetic_runs(tmp_path: Path) -> None:
    runs = tmp_path / "runs"
    make_run(runs / "a-s0", n=80, method="alsl", seed=0)
    make_run(runs / "a-s1", n=80, method="alsl", seed=1)
    make_run(runs / "b-s0", n=80, method="reset", seed=0)
    make_run(runs / "b-s1", n=60, method="reset", seed=1, status="diverged")
    (runs / "cut").mkdir()
    (runs / "cut" / "summary.json").write_text('{"status": "complete", "rmse": 0.')
    (runs / "no_h5").mkdir()
    (runs / "no_h5" / "summary.json").write_text(
        json.dumps({"status": "complete", "scenario": "two_uavs_building", "method": "nominal", "seed": 0,
                    "run_sha256": "0" * 64})
    )

    md = compare.write_comparison(runs, tmp_path / "out")
    assert plt.get_fignums() == []
    text = md.read_text()
    section = text.split("## Runs not included / partial")[1].split("## Figures")[0]
    assert f"| {runs / 'cut'} | no |" in section and "cannot read summary.json" in section
    assert f"| {runs / 'b-s1'} | partial | status diverged" in section
    # a summary without its run.h5 cannot be checked: left out (issue 24)
    assert f"| {runs / 'no_h5'} | no | {runs / 'no_h5' / 'summary.json'}: the run.h5 it goes with is missing" in section
    assert "| reset | diverged | 1 | 1 |" in text and "| alsl | complete | 2 | 0, 1 |" in text
    lines = list(csv.DictReader((md.parent / "comparison.csv").open()))
    assert [(x["method"], x["status"]) for x in lines] == [
        ("alsl", "complete"),
        ("reset", "complete"),
        ("reset", "diverged"),
    ]
    for name in cfigures.COMPARE_FIGURES.values():
        image = mpimg.imread(md.parent / name)
        assert (
            image.shape[0] > 200
            and np.unique(np.round(image[..., :3].reshape(-1, 3), 2), axis=0).shape[0] > 20
        )
    assert_self_contained((md.parent / "report.html").read_text(), len(cfigures.COMPARE_FIGURES))


def test_trajectories_overlay_every_run(run_dir: Path) -> None:
    run = rdata.load_run(run_dir)
    curves = [
        cfigures.Curve("alsl", "tab:blue", "-", run),
        cfigures.Curve("reset (diverged)", "tab:red", "--", run),
    ]
    fig = cfigures._trajectories_figure(curves)
    try:
        (ax,) = fig.axes
        labels = [line.get_label() for line in ax.lines]
        assert labels == ["reference", "UAV-1 path", "UAV-2 path", "alsl", "reset (diverged)"]
        np.testing.assert_array_equal(ax.lines[3].get_xydata(), run.x)
        assert ax.lines[4].get_linestyle() == "--"
        assert len(ax.patches) == 3  # two movers (hollow, at t = 0) and the box
    finally:
        plt.close(fig)


def test_nearest_clearance_is_the_minimum_over_obstacles(run_dir: Path) -> None:
    run = rdata.load_run(run_dir)
    np.testing.assert_array_equal(cfigures._nearest_clearance(run), run.clearance.min(axis=1))


# ------------------------------------------------------------------ comparison: the command

METHODS = ("alsl", "no_memory", "cbf_qp")


@pytest.fixture(scope="module")
def compared(trained, tmp_path_factory):
    """Three methods in one short -m sweep on a store with the trained bank (and its summary.json), a
    truncated summary.json dropped into the sweep folder, and `alsl report compare=<sweep folder>`."""
    w = _workspace(tmp_path_factory.mktemp("compare"))
    bank = w.root / "bank" / "default"
    bank.mkdir(parents=True)
    for name in ("bank.h5", "summary.json"):
        shutil.copy(trained.root / "bank" / "default" / name, bank / name)
    assert_ok(w.run("online-run", "-m", f"method={','.join(METHODS)}", *SHORT_RUN, "progress=false"))
    (sweep,) = (w.root / "multirun" / "online").iterdir()
    (sweep / "broken").mkdir()
    (sweep / "broken" / "summary.json").write_text('{"status": "complete", "rmse": 0.1')
    proc = assert_ok(w.run("report", f"compare={sweep}"))
    w.assert_cwd_clean()
    return w, sweep, proc


def test_compare_csv_has_each_runs_numbers(compared) -> None:
    w, sweep, _ = compared
    lines = list(csv.DictReader((w.root / "reports" / f"compare-{sweep.name}" / "comparison.csv").open()))
    assert sorted(line["method"] for line in lines) == sorted(METHODS)
    for line in lines:
        (found,) = sweep.glob(f"*-uav3-{line['method']}-s0/summary.json")   # each job's run is in its job folder
        summary = json.loads(found.read_text())
        assert (line["status"], line["n"], line["seeds"]) == ("complete", "1", "0")
        for key in ("collisions", "rmse", "max_error", "control_effort"):
            assert float(line[key]) == summary[key] == float(line[f"{key}_lo"]) == float(line[f"{key}_hi"])
        for name, value in summary["min_clearance"].items():
            assert float(line[f"min_clearance.{name}"]) == value
        assert float(line["timing.wall_s"]) == summary["timing"]["wall_s"]
        for i, task in enumerate(summary["tasks"], start=1):
            prefix = f"task{i}.{task['obstacle']}"
            assert float(line[f"{prefix}.rmse"]) == task["rmse"]
            assert float(line[f"{prefix}.hjb_median"]) == task["hjb_median"]
            converge = line[f"{prefix}.hjb_converge_time"]
            assert (float(converge) if converge else None) == task["hjb_converge_time"]


def test_compare_writes_md_and_self_contained_html(compared) -> None:
    w, sweep, proc = compared
    out = w.root / "reports" / f"compare-{sweep.name}"
    assert f"report: wrote {out / 'comparison.md'}" in proc.stdout
    text = (out / "comparison.md").read_text()
    assert text.startswith(f"# Comparison: {sweep.name}")
    for method in METHODS:
        assert f"| {method} | complete | 1 | 0 |" in text
    section = text.split("## Runs not included / partial")[1]
    assert f"| {sweep / 'broken'} | no |" in section and "cannot read summary.json" in section
    page = (out / "report.html").read_text()
    assert_self_contained(page, len(cfigures.COMPARE_FIGURES))
    assert "Runs not included / partial" in page and "<td>no_memory</td>" in page


def _frozen_rows(bank_summary: Path) -> list[str]:
    """The frozen-weight table rows a report shows for a bank summary written by build-task-bank."""
    test = json.loads(bank_summary.read_text())["frozen_test"]
    assert test["tasks"], "the trained bank has no frozen-weight test to show"
    return [
        f"| {name} | {document.fmt(t['init'])} | {document.fmt(t['bank_mean'])} | {document.fmt(t['learning'])} "
        f"| {100 * t['mean_vs_init']:+.2f} |"
        for name, t in test["tasks"].items()
    ]


def test_compare_and_run_reports_show_the_banks_frozen_test(compared) -> None:
    w, sweep, _ = compared
    rows = _frozen_rows(w.root / "bank" / "default" / "summary.json")
    text = (w.root / "reports" / f"compare-{sweep.name}" / "comparison.md").read_text()
    lines = memory_section(text)
    assert text.count(f"## {rblocks.MEMORY_HEADING}") == 1
    assert sum(line.startswith("| task | init |") for line in lines) == 1  # alsl alone used the bank
    assert all(row in lines for row in rows)
    assert lines[-1].startswith("Median bank mean vs init: ")
    (alsl_job,) = sweep.glob("*-uav3-alsl-s0")
    (no_memory_job,) = sweep.glob("*-uav3-no_memory-s0")
    run_lines = memory_section(_run_markdown(alsl_job))
    assert all(row in run_lines for row in rows)
    assert memory_section(_run_markdown(no_memory_job))[0].startswith(
        "No task bank"
    )


def test_write_comparison_shows_each_distinct_bank_once(tmp_path: Path) -> None:
    store = tmp_path / "store"
    write_bank_summary(store, "default")
    for name, bank in (("a-s0", "default"), ("a-s1", "default"), ("b-s0", "other"), ("c-s0", None)):
        method, seed = name.split("-s")
        make_run(store / "online" / name, n=40, method=method, seed=int(seed), summary_extra={"bank": bank})
    lines = memory_section(compare.write_comparison(store / "online", tmp_path / "out").read_text())
    assert sum(line.startswith("| task | init |") for line in lines) == 1
    assert "| task01 | 2 | 2.5 | 1.5 | +25.00 |" in lines
    (missing,) = [line for line in lines if "not found" in line]
    assert "bank `other`" in missing and str(store / "bank" / "other" / "summary.json") in missing
    assert not any("No task bank" in line for line in lines)  # c-s0 used none: nothing to show for it


def test_write_comparison_without_any_bank_says_so(tmp_path: Path) -> None:
    make_run(tmp_path / "online" / "r", n=40, summary_extra={"bank": None})
    lines = memory_section(compare.write_comparison(tmp_path / "online", tmp_path / "out").read_text())
    assert lines == ["No run used a task bank."]
