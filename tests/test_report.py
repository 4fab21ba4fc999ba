"""Tests of alsl_cli.report on a small synthetic run written through alsl_cli.artifacts."""

from __future__ import annotations

import csv
import json
import re
import shutil
from pathlib import Path

import matplotlib

matplotlib.use("Agg")

import matplotlib.image as mpimg  # noqa: E402
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
import pytest  # noqa: E402
import yaml  # noqa: E402
from conftest import SHORT_RUN, _workspace, assert_ok, error_line, run_batch  # noqa: E402
from matplotlib.patches import Circle, Rectangle  # noqa: E402

from alsl_cli import report  # noqa: E402
from alsl_cli.artifacts import collect_provenance, write_artifact  # noqa: E402
from alsl_cli.errors import ArtifactError  # noqa: E402
from alsl_cli.stats import bootstrap_ci, paired_bootstrap_ci  # noqa: E402

AGENT_RADIUS = 0.3
DT = 0.05
BOX = {"name": "building", "centre": (0.0, -7.6), "width": 2.5, "height": 1.5}
TASKS = [
    {
        "obstacle": "UAV-1",
        "kind": "dynamic",
        "start": 1.0,
        "end": 6.0,
        "selected": ["uav_cross_left", "uav_headon"],
        "selection_cost": [0.12, 0.48],
        "converge": 3.25,
    },
    {
        "obstacle": "UAV-2",
        "kind": "dynamic",
        "start": 7.5,
        "end": 12.0,
        "selected": ["uav_cross_up"],
        "selection_cost": [0.07],
        "converge": None,
    },
    {
        "obstacle": "building",
        "kind": "static",
        "start": 13.0,
        "end": 19.0,
        "selected": ["box_corner"],
        "selection_cost": [0.31],
        "converge": 15.5,
    },
]
RMSE = 0.123456


def _scene(n: int) -> dict:
    """Arrays of a plausible run: circular reference, decaying error, two disks crossing it, one box by it."""
    t = np.arange(n) * DT
    w = 2 * np.pi / 20.0
    x_d = 6.0 * np.stack([np.cos(w * t), np.sin(w * t)], axis=1)
    e = 0.5 * np.exp(-t / 3.0)[:, None] * np.stack([np.cos(3 * t), np.sin(2 * t)], axis=1)
    x = x_d + e
    disks = {
        "UAV-1": (0.5, np.stack([-4.0 + 1.0 * t, np.full(n, 6.9)], axis=1)),
        "UAV-2": (0.4, np.stack([np.full(n, -6.8), -9.0 + 0.9 * t], axis=1)),
    }
    clearance = [np.linalg.norm(x - p, axis=1) - AGENT_RADIUS - r for r, p in disks.values()]
    half = np.array([BOX["width"], BOX["height"]]) / 2
    outside = np.maximum(np.abs(x - np.array(BOX["centre"])) - half, 0.0)
    clearance.append(np.linalg.norm(outside, axis=1) - AGENT_RADIUS)
    clearance = np.stack(clearance, axis=1)
    e_hjb = 1e-2 * np.exp(-t) * (1 + 0.5 * np.sin(5 * t))
    e_hjb[-20:] = 0.0  # exact zeros must survive the log axis
    return {
        "t": t,
        "x": x,
        "x_d": x_d,
        "e": e,
        "u": -2.0 * e,
        "e_hjb": e_hjb,
        "barrier": clearance**2,
        "clearance": clearance,
        "disks": disks,
    }


def make_run(
    run_dir: Path,
    *,
    n: int = 400,
    status: str = "complete",
    summary: bool = True,
    extra_name: str | None = None,
    method: str = "alsl",
    seed: int = 7,
    summary_extra: dict | None = None,
    task_extra: list[dict] | None = None,
) -> dict:
    """Write run.h5 (and summary.json) of a synthetic run; return the written arrays.

    ``extra_name`` appends a name to ``obstacle_names`` without data, to make the file inconsistent;
    ``summary_extra`` and ``task_extra`` (one dict per task) add keys to summary.json.
    """
    s = _scene(n)
    names = [*s["disks"], BOX["name"]]
    critic_t = s["t"][::10]
    critic_weights = np.outer(1 - np.exp(-critic_t), np.arange(1, 7))
    datasets = {k: s[k] for k in ("t", "x", "x_d", "e", "u", "e_hjb", "barrier", "clearance")}
    datasets |= {"critic_t": critic_t, "critic_weights": critic_weights}
    attrs: dict[str, dict] = {
        "/": {
            "scenario": "two_uavs_building",
            "method": method,
            "seed": seed,
            "status": status,
            "dt": DT,
            "agent_radius": AGENT_RADIUS,
            "obstacle_names": names + ([extra_name] if extra_name else []),
            "feature_names": [f"phi{i}" for i in range(6)],
        }
    }
    for name, (radius, pos) in s["disks"].items():
        datasets[f"obstacles/{name}/position"] = pos
        attrs[f"obstacles/{name}"] = {"kind": "dynamic", "shape": "disk", "radius": radius}
    datasets[f"obstacles/{BOX['name']}/position"] = np.tile(BOX["centre"], (n, 1))
    attrs[f"obstacles/{BOX['name']}"] = {
        "kind": "static",
        "shape": "box",
        "width": BOX["width"],
        "height": BOX["height"],
    }
    for i, task in enumerate(TASKS, start=1):
        key = f"tasks/{i:02d}"
        datasets[f"{key}/candidates"] = [*task["selected"], "unused_task"]
        datasets[f"{key}/cost"] = np.array([*task["selection_cost"], 9.0])
        attrs[key] = {k: task[k] for k in ("obstacle", "kind", "start", "end", "selected", "selection_cost")}
    write_artifact(run_dir / "run.h5", "alsl.run", datasets, attrs, collect_provenance([], "x: 1"))
    if summary:
        doc = {
            "status": status,
            "scenario": "two_uavs_building",
            "method": method,
            "seed": seed,
            "collisions": 0,
            "min_clearance": {name: float(s["clearance"][:, q].min()) for q, name in enumerate(names)},
            "rmse": RMSE,
            "max_error": 0.51,
            "control_effort": 42.0,
            "tasks": [
                {
                    "obstacle": t["obstacle"],
                    "kind": t["kind"],
                    "start": t["start"],
                    "end": t["end"],
                    "rmse": 0.05 * i,
                    "hjb_median": 1e-4 * i,
                    "hjb_converge_time": t["converge"],
                    "selected": t["selected"],
                    "selection_cost": t["selection_cost"],
                    **(task_extra[i - 1] if task_extra else {}),
                }
                for i, t in enumerate(TASKS, start=1)
            ],
            "timing": {"wall_s": 1.5, "step_us_median": 80.0, "step_us_p99": 150.0, "realtime_factor": 13.3},
            **(summary_extra or {}),
        }
        (run_dir / "summary.json").write_text(json.dumps(doc))
    return s


@pytest.fixture(scope="module")
def run_dir(tmp_path_factory: pytest.TempPathFactory) -> Path:
    path = tmp_path_factory.mktemp("runs") / "demo_run"
    make_run(path)
    return path


@pytest.fixture(scope="module")
def written(run_dir: Path, tmp_path_factory: pytest.TempPathFactory) -> Path:
    return report.write_report(run_dir, tmp_path_factory.mktemp("out") / "report")


def test_write_report_writes_all_files_and_closes_figures(written: Path) -> None:
    assert written.name == "report.md" and written.is_file()
    for name in report.FIGURES.values():
        assert (written.parent / name).is_file(), name
    assert plt.get_fignums() == []


@pytest.mark.parametrize("name", list(report.FIGURES.values()))
def test_pngs_are_real_images(written: Path, name: str) -> None:
    image = mpimg.imread(written.parent / name)
    assert image.ndim == 3 and image.shape[2] in (3, 4)
    assert image.shape[0] > 200 and image.shape[1] > 400
    rgb = image[..., :3].reshape(-1, 3)
    assert np.unique(np.round(rgb, 2), axis=0).shape[0] > 20, "image is (nearly) one flat colour"


def test_report_md_contents(written: Path) -> None:
    text = written.read_text()
    assert text.startswith("# Run report: demo_run")
    assert f"{RMSE:.4g}" in text
    assert "**status:" not in text  # a complete run carries no warning banner
    for task in TASKS:
        assert f"| {task['obstacle']} | {task['kind']} |" in text
        for sel, cost in zip(task["selected"], task["selection_cost"], strict=True):
            assert f"{sel} (J = {cost:.3g})" in text
    assert "not reached" in text  # the UAV-2 task never converged
    assert "| 3.25 |" in text
    for metric in (
        "collisions",
        "min clearance UAV-1",
        "min clearance building",
        "RMSE",
        "max error",
        "control effort",
        "wall time",
        "real-time factor",
    ):
        assert metric in text, metric
    for name in report.FIGURES.values():
        assert f"]({name})" in text  # relative links next to report.md


def test_load_run_round_trips(run_dir: Path) -> None:
    scene = _scene(400)
    run = report.load_run(run_dir)
    assert run.name == "demo_run"
    for key in ("t", "x", "x_d", "e", "u", "e_hjb", "barrier", "clearance"):
        np.testing.assert_array_equal(getattr(run, key), scene[key])
    assert run.critic_weights.shape == (40, 6) and run.critic_t.shape == (40,)
    assert [ob.name for ob in run.obstacles] == ["UAV-1", "UAV-2", "building"]
    uav1, _, box = run.obstacles
    assert (uav1.kind, uav1.shape, uav1.radius) == ("dynamic", "disk", 0.5)
    np.testing.assert_array_equal(uav1.position, scene["disks"]["UAV-1"][1])
    assert (box.kind, box.shape, box.width, box.height) == ("static", "box", 2.5, 1.5)
    assert [t.index for t in run.tasks] == ["01", "02", "03"]
    first = run.tasks[0]
    assert (first.obstacle, first.kind, first.start, first.end) == ("UAV-1", "dynamic", 1.0, 6.0)
    assert first.selected == ("uav_cross_left", "uav_headon") and first.selection_cost == (0.12, 0.48)
    assert run.attrs["status"] == "complete" and run.summary["rmse"] == RMSE


def test_missing_summary_names_the_file(tmp_path: Path) -> None:
    make_run(tmp_path / "r", n=50, summary=False)
    with pytest.raises(ArtifactError, match="summary.json"):
        report.load_run(tmp_path / "r")


def test_missing_run_file_is_an_artifact_error(tmp_path: Path) -> None:
    with pytest.raises(ArtifactError, match="run.h5"):
        report.load_run(tmp_path)


def test_obstacle_names_must_match_clearance_columns(tmp_path: Path) -> None:
    make_run(tmp_path / "r", n=50, extra_name="UAV-3")
    with pytest.raises(ArtifactError, match="4 obstacles"):
        report.load_run(tmp_path / "r")


def test_diverged_run_is_flagged_at_the_top(tmp_path: Path) -> None:
    make_run(tmp_path / "bad", n=250, status="diverged")
    text = report.write_report(tmp_path / "bad", tmp_path / "out").read_text()
    head = text.split("## Metrics")[0]
    assert "**status: diverged**" in head and "t = 12.45 s" in head


def test_snapshots_draw_bodies_to_scale(run_dir: Path) -> None:
    run = report.load_run(run_dir)
    fig = report._snapshot_figure(run, times=(0.0, 7.0, 14.0, 50.0))
    try:
        panels = [ax for ax in fig.axes if ax.get_visible()]
        assert len(panels) == 4
        assert [ax.get_title() for ax in panels[:3]] == ["t = 0 s", "t = 7 s", "t = 14 s"]
        assert panels[3].get_title().startswith("t = 19.95 s")  # 50 s clips to the last sample
        assert len({(ax.get_xlim(), ax.get_ylim()) for ax in panels}) == 1
        assert panels[0].get_legend() is not None
        for ax, k in zip(panels, (0, 140, 280, 399), strict=True):
            circles = [p for p in ax.patches if isinstance(p, Circle)]
            agent = [c for c in circles if np.isclose(c.radius, AGENT_RADIUS)]
            assert len(agent) == 1 and np.allclose(agent[0].center, run.x[k])
            uav1 = [c for c in circles if np.isclose(c.radius, 0.5)]
            assert len(uav1) == 1 and np.allclose(uav1[0].center, run.obstacles[0].position[k])
            assert np.allclose(uav1[0].get_facecolor()[:3], matplotlib.colors.to_rgb("magenta"))
            uav2 = [c for c in circles if np.isclose(c.radius, 0.4)]
            assert np.allclose(uav2[0].get_facecolor()[:3], matplotlib.colors.to_rgb("green"))
            boxes = [p for p in ax.patches if isinstance(p, Rectangle)]
            assert len(boxes) == 1
            assert (boxes[0].get_width(), boxes[0].get_height()) == (2.5, 1.5)
            assert np.allclose(boxes[0].get_xy(), np.array(BOX["centre"]) - (1.25, 0.75))  # centred
    finally:
        plt.close(fig)


def test_hjb_plot_is_log_and_floors_zeros(run_dir: Path) -> None:
    run = report.load_run(run_dir)
    fig = report._hjb_error_figure(run)
    try:
        ax = fig.axes[0]
        assert ax.get_yscale() == "log"
        y = ax.lines[0].get_ydata()
        assert np.all(np.isfinite(y)) and y.min() == report.HJB_FLOOR
        assert {t.get_text() for t in ax.texts} >= {"UAV-1", "UAV-2", "building"}
    finally:
        plt.close(fig)


def test_timeline_annotates_selections(run_dir: Path) -> None:
    run = report.load_run(run_dir)
    fig = report._timeline_figure(run)
    try:
        texts = " ".join(t.get_text() for t in fig.axes[0].texts)
        assert "uav_headon (J = 0.48)" in texts and "box_corner (J = 0.31)" in texts
        assert len(fig.axes[0].patches) == len(TASKS)
    finally:
        plt.close(fig)


def test_timeline_keeps_windows_after_an_early_stop(tmp_path: Path) -> None:
    make_run(tmp_path / "short", n=250, status="diverged")  # stops at 12.45 s, task 03 runs 13-19 s
    run = report.load_run(tmp_path / "short")
    fig = report._timeline_figure(run)
    try:
        assert fig.axes[0].get_xlim() == (0.0, 19.0)
    finally:
        plt.close(fig)


# ------------------------------------------------------------------ html and the optional summary keys

SRC_OR_HREF = re.compile(r"""(?:src|href)\s*=\s*["']?([^"'\s>]*)""", re.IGNORECASE)


def assert_self_contained(page: str, images: int) -> None:
    """The page embeds `images` PNGs and references no other file."""
    assert page.startswith("<!DOCTYPE html>") and page.rstrip().endswith("</html>")
    assert page.count('src="data:image/png;base64,') == images
    assert all(ref.startswith("data:") for ref in SRC_OR_HREF.findall(page)), SRC_OR_HREF.findall(page)
    assert "<link" not in page and "@import" not in page and "url(" not in page


def test_run_report_html_is_self_contained(written: Path) -> None:
    page = (written.parent / "report.html").read_text()
    assert_self_contained(page, len(report.FIGURES))
    assert "<h1>Run report: demo_run</h1>" in page
    assert "<td>uav_cross_left (J = 0.12), uav_headon (J = 0.48)</td>" in page  # same rows as report.md
    assert f"<td>{RMSE:.4g}</td>" in page


def test_absent_optional_keys_read_as_a_dash(written: Path) -> None:
    text = written.read_text()
    for metric in ("selection relevance", "filter infeasible steps", "forgetting"):
        assert f"| {metric} | — |" in text, metric
    assert "| recalled same |" in text and "| 3.25 | — |" in text


def _run_markdown(run_dir: Path) -> str:
    """report.md's text without drawing the figures (the same blocks write_report renders)."""
    return report.render_markdown(report._run_blocks(report.load_run(run_dir)))


def test_optional_keys_are_shown_when_present(tmp_path: Path) -> None:
    extra = {
        "selection_relevance": 0.8125,
        "filter_infeasible_steps": 3,
        "forgetting": {"median_ratio": 1.25, "tasks": {"task01": {"ratio": 2.0}}},
    }
    recalled = [{"recalled_same": True}, {"recalled_same": False}, {"recalled_same": None}]
    make_run(tmp_path / "r", n=60, summary_extra=extra, task_extra=recalled)
    text = _run_markdown(tmp_path / "r")
    for row in (
        "| selection relevance | 0.8125 |",
        "| filter infeasible steps | 3 |",
        "| forgetting median_ratio | 1.25 |",
        "| forgetting tasks.task01.ratio | 2 |",
    ):
        assert row in text, row
    tasks = text.split("## Tasks")[1].split("## Figures")[0].splitlines()
    assert [line.split(" | ")[7] for line in tasks if line.startswith("| 0")] == ["yes", "no", "—"]


def test_summary_of_an_odd_shape_does_not_crash(tmp_path: Path) -> None:
    odd = {"tasks": "oops", "timing": None, "min_clearance": [1, 2], "forgetting": 3.5, "rmse": "x"}
    make_run(tmp_path / "r", n=60, summary_extra=odd)
    text = _run_markdown(tmp_path / "r")
    assert "No task windows were recorded." in text
    assert "| forgetting | 3.5 |" in text and "| wall time [s] | — |" in text
    assert "| min clearance UAV-1 [m] | — |" in text and "| RMSE [m] | x |" in text


def test_renderers_escape_and_mark_up() -> None:
    blocks = [
        report.Heading("T <1>", 1),
        report.Paragraph("a <b> & **bold** `code`"),
        report.Table(("a|b", "c"), (("<x>", "1"),)),
    ]
    md = report.render_markdown(blocks)
    assert md.startswith("# T <1>\n\na <b> & **bold** `code`\n")
    assert "| a\\|b | c |\n|---|---|\n| <x> | 1 |" in md
    page = report.render_html(blocks, "t", Path("."))
    assert "<h1>T &lt;1&gt;</h1>" in page
    assert "<p>a &lt;b&gt; &amp; <strong>bold</strong> <code>code</code></p>" in page
    assert "<th>a|b</th><th>c</th>" in page and "<td>&lt;x&gt;</td><td>1</td>" in page


# ------------------------------------------------------------------ comparison: the table


def _entry(method: str, seed: int, status: str = "complete", **keys) -> report.RunEntry:
    summary = {"status": status, "scenario": "uav3", "method": method, "seed": seed, **keys}
    return report.RunEntry(Path(f"/runs/{method}-s{seed}-{status}"), summary)


def _row(table: report.ComparisonTable, method: str, status: str = "complete") -> report.Row:
    (row,) = [r for r in table.rows if r.method == method and r.status == status]
    return row


def test_seeds_share_a_row_with_a_bootstrap_interval() -> None:
    entries = [_entry("alsl", s, rmse=v) for s, v in ((2, 4.0), (0, 1.0), (1, 2.0))]
    entries.append(_entry("no_memory", 0, rmse=3.0, collisions=2))
    table = report.comparison_table(entries)
    alsl, no_memory = _row(table, "alsl"), _row(table, "no_memory")
    assert [r.method for r in table.rows] == ["alsl", "no_memory"]
    assert alsl.seeds == "0, 1, 2" and len(alsl.runs) == 3
    assert alsl.cells["rmse"] == report.Stat(*bootstrap_ci([1.0, 2.0, 4.0]), 3, 3)
    assert no_memory.cells["rmse"] == report.Stat(3.0, 3.0, 3.0, 1, 1)
    assert alsl.cells["collisions"].of == 0 and no_memory.cells["collisions"].mean == 2.0
    overall = report.render_markdown([report._section_table(table, report.OVERALL)])
    mean, lo, hi = bootstrap_ci([1.0, 2.0, 4.0])
    assert f"| alsl | complete | 3 | 0, 1, 2 | — | {mean:.4g} [{lo:.4g}, {hi:.4g}] |" in overall
    lines = list(csv.DictReader(report.comparison_csv(table).splitlines()))
    assert [(line["method"], line["n"]) for line in lines] == [("alsl", "3"), ("no_memory", "1")]
    assert float(lines[0]["rmse_lo"]) == lo and float(lines[1]["rmse"]) == 3.0
    assert lines[0]["collisions"] == ""


def test_a_partial_run_gets_its_own_row() -> None:
    entries = [
        _entry("alsl", 0, rmse=1.0),
        _entry("alsl", 1, rmse=1.5),
        _entry("alsl", 2, "diverged", rmse=9.0),
    ]
    table = report.comparison_table(entries)
    assert [(r.status, len(r.runs)) for r in table.rows] == [("complete", 2), ("diverged", 1)]
    assert _row(table, "alsl").cells["rmse"].mean == 1.25
    assert _row(table, "alsl", "diverged").cells["rmse"].mean == 9.0


def test_null_absent_and_flag_cells() -> None:
    task = {"obstacle": "uav1", "kind": "dynamic", "hjb_converge_time": None}
    entries = [
        _entry("alsl", 0, selection_relevance=0.5, tasks=[{**task, "recalled_same": True}]),
        _entry("alsl", 1, selection_relevance=None, tasks=[{**task, "recalled_same": False}]),
        _entry("alsl", 2, tasks=[task], forgetting={"ratio": 2.0}),
    ]
    table = report.comparison_table(entries)
    cells = _row(table, "alsl").cells
    assert cells["selection_relevance"] == report.Stat(0.5, 0.5, 0.5, 1, 2)
    text = {c.key: report._stat_text(cells[c.key], c.kind) for c in table.columns}
    assert text["selection_relevance"] == "0.5 (1 of 2)"
    assert text["filter_infeasible_steps"] == "—"
    assert text["task1.uav1.hjb_converge_time"] == "not reached"
    assert text["task1.uav1.recalled_same"] == "1/2 yes"  # run 2 lacks the key: not counted
    assert text["forgetting.ratio"] == "2"
    assert [c.section for c in table.columns][-1] == report.FORGETTING


def test_columns_keep_their_order_whatever_the_reading_order() -> None:
    a = _entry("alsl", 0, min_clearance={"uav1": 0.3}, tasks=[{"obstacle": "uav1", "rmse": 0.1}])
    b = _entry("reset", 0, min_clearance={"box": 0.2}, forgetting={"x": 1.0})
    for entries in ([a, b], [b, a]):
        keys = [c.key for c in report.comparison_table(entries).columns]
        assert keys[0] == "collisions" and {keys[1], keys[2]} == {"min_clearance.uav1", "min_clearance.box"}
        assert keys[3:8] == [
            "rmse",
            "max_error",
            "control_effort",
            "selection_relevance",
            "filter_infeasible_steps",
        ]
        assert keys[8:] == [
            "timing.wall_s",
            *(f"task1.uav1.{f}" for f, _, _ in report._TASK_FIELDS),
            "forgetting.x",
        ]


def test_paired_rows_difference_by_seed() -> None:
    entries = [_entry("alsl", s, rmse=float(s), collisions=s) for s in range(4)]
    entries += [_entry("no_memory", s, rmse=s + 1.0 + 0.1 * s, collisions=s) for s in range(4)]
    entries += [_entry("reset", 0, rmse=1.0)]  # one shared seed: no paired row
    (row,) = report.comparison_table(entries).paired
    assert (row.method, row.baseline, row.pairs) == ("no_memory", "alsl", 4)
    diffs = [1.0 + 0.1 * s for s in range(4)]
    assert row.cells["rmse"] == report.Stat(*paired_bootstrap_ci(diffs, [0.0] * 4), 4, 4)
    assert row.cells["collisions"] == report.Stat(0.0, 0.0, 0.0, 4, 4)


# ------------------------------------------------------------------ comparison: finding runs


def _job(folder: Path, cwd: Path, root: str, scenario: str, method: str, seed: int) -> Path:
    """A Hydra multirun job folder of online-run (only .hydra/, as Hydra leaves it)."""
    hydra_dir = folder / f"{scenario}-{method}-s{seed}" / ".hydra"
    hydra_dir.mkdir(parents=True)
    config = {
        "store": {"root": root},
        "seed": seed,
        "scenario": {"name": scenario},
        "method": {"name": method},
        "run": {"name": "${scenario.name}-${method.name}-s${seed}"},
    }
    (hydra_dir / "config.yaml").write_text(yaml.safe_dump(config))
    (hydra_dir / "hydra.yaml").write_text(yaml.safe_dump({"hydra": {"runtime": {"cwd": str(cwd)}}}))
    return hydra_dir.parent


def test_find_runs_follows_multirun_jobs_to_the_store(tmp_path: Path) -> None:
    sweep = tmp_path / "store" / "multirun" / "online" / "2026-01-01_00-00-00"
    _job(sweep, tmp_path, "store", "uav3", "alsl", 0)  # relative root: relative to the launch folder
    _job(sweep, tmp_path / "elsewhere", str(tmp_path / "store"), "uav3", "reset", 0)
    crashed = _job(sweep, tmp_path, "store", "uav3", "alsl", 1)
    offline = tmp_path / "store" / "multirun" / "offline" / "x" / "task01" / ".hydra"
    offline.mkdir(parents=True)
    (offline / "config.yaml").write_text(yaml.safe_dump({"task": {"name": "task01"}, "run": None}))
    unreadable = sweep / "garbled" / ".hydra"
    unreadable.mkdir(parents=True)
    (unreadable / "config.yaml").write_text("run: [unclosed\n")
    for name in ("uav3-alsl-s0", "uav3-reset-s0"):
        make_run(tmp_path / "store" / "online" / name, n=30)

    runs, issues = report.find_runs(sweep)
    online = tmp_path / "store" / "online"
    assert [p.resolve() for p in runs] == [
        online / n for n in ("uav3-alsl-s0", "uav3-alsl-s1", "uav3-reset-s0")
    ]
    assert [(i.path, i.included) for i in issues] == [(unreadable.parent, "no")]
    entries, missing = report.load_entries(runs)
    assert len(entries) == 2 and [(i.included, "summary.json" in i.reason) for i in missing] == [("no", True)]
    assert missing[0].path.resolve() == online / crashed.name

    # From the store root, the runs are found by their summaries and by the jobs: once each.
    runs_from_root, _ = report.find_runs(tmp_path / "store")
    assert sorted(p.resolve() for p in runs_from_root) == sorted(p.resolve() for p in runs)


def test_find_runs_flags_a_folder_written_by_two_jobs(tmp_path: Path) -> None:
    for date in ("d1", "d2"):
        _job(tmp_path / "multirun" / date, tmp_path, str(tmp_path / "store"), "uav3", "alsl", 0)
    runs, issues = report.find_runs(tmp_path / "multirun")
    assert len(runs) == 1
    assert [(i.included, "2 jobs" in i.reason) for i in issues] == [("yes", True)]


def test_find_runs_needs_a_folder(tmp_path: Path) -> None:
    with pytest.raises(ArtifactError, match="does not exist"):
        report.find_runs(tmp_path / "nothing")
    with pytest.raises(ArtifactError, match="no online run found"):
        report.write_comparison(tmp_path, tmp_path / "out")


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
        json.dumps({"status": "complete", "scenario": "two_uavs_building", "method": "nominal", "seed": 0})
    )

    md = report.write_comparison(runs, tmp_path / "out")
    assert plt.get_fignums() == []
    text = md.read_text()
    section = text.split("## Runs not included / partial")[1].split("## Figures")[0]
    assert f"| {runs / 'cut'} | no |" in section and "cannot read summary.json" in section
    assert f"| {runs / 'b-s1'} | partial | status diverged" in section
    assert f"| {runs / 'no_h5'} | partial | figures omit it" in section
    assert "| reset | diverged | 1 | 1 |" in text and "| alsl | complete | 2 | 0, 1 |" in text
    lines = list(csv.DictReader((md.parent / "comparison.csv").open()))
    assert [(x["method"], x["status"]) for x in lines] == [
        ("alsl", "complete"),
        ("nominal", "complete"),
        ("reset", "complete"),
        ("reset", "diverged"),
    ]
    for name in report.COMPARE_FIGURES.values():
        image = mpimg.imread(md.parent / name)
        assert (
            image.shape[0] > 200
            and np.unique(np.round(image[..., :3].reshape(-1, 3), 2), axis=0).shape[0] > 20
        )
    assert_self_contained((md.parent / "report.html").read_text(), len(report.COMPARE_FIGURES))


def test_trajectories_overlay_every_run(run_dir: Path) -> None:
    run = report.load_run(run_dir)
    curves = [
        report.Curve("alsl", "tab:blue", "-", run),
        report.Curve("reset (diverged)", "tab:red", "--", run),
    ]
    fig = report._trajectories_figure(curves)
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
    run = report.load_run(run_dir)
    np.testing.assert_array_equal(report._nearest_clearance(run), run.clearance.min(axis=1))


# ------------------------------------------------------------------ comparison: the command

METHODS = ("alsl", "no_memory", "cbf_qp")


@pytest.fixture(scope="module")
def compared(trained, tmp_path_factory):
    """Three methods in one short -m sweep on a store with the trained bank, a truncated summary.json
    dropped into the sweep folder, and `alsl report compare=<sweep folder>`."""
    w = _workspace(tmp_path_factory.mktemp("compare"))
    bank = w.root / "bank" / "default" / "bank.h5"
    bank.parent.mkdir(parents=True)
    shutil.copy(trained.root / "bank" / "default" / "bank.h5", bank)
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
        summary = json.loads((w.root / "online" / f"uav3-{line['method']}-s0" / "summary.json").read_text())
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
    assert_self_contained(page, len(report.COMPARE_FIGURES))
    assert "Runs not included / partial" in page and "<td>no_memory</td>" in page


def test_report_takes_run_or_compare(tmp_path) -> None:
    cases = {"both": ["report", "run=somewhere", "compare=elsewhere"], "neither": ["report"]}
    results = run_batch(tmp_path, cases)
    error_line(results["both"][1], "report", "not both", "run=somewhere", "compare=elsewhere")
    error_line(results["neither"][1], "report", "report needs run=", "compare=")
