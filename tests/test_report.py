"""Tests of alsl_cli.reports.report on a small synthetic run written through alsl_cli.pipeline.artifacts."""

from __future__ import annotations

import dataclasses
import json
import re
from pathlib import Path

import matplotlib

matplotlib.use("Agg")

import matplotlib.image as mpimg  # noqa: E402
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
import pytest  # noqa: E402
from conftest import error_line, in_process  # noqa: E402
from matplotlib.patches import Circle, Polygon  # noqa: E402

from alsl_cli.model.shapes import Box, Disk  # noqa: E402
from alsl_cli.pipeline.artifacts import collect_provenance, sha256_file, write_artifact  # noqa: E402
from alsl_cli.pipeline.errors import ArtifactError  # noqa: E402
from alsl_cli.reports import blocks as rblocks  # noqa: E402
from alsl_cli.reports import document, report  # noqa: E402
from alsl_cli.reports import figures as rfigures  # noqa: E402
from alsl_cli.reports import rundata as rdata  # noqa: E402

pytestmark = pytest.mark.kernel_free   # never runs the numba kernel: need not wait for it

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
    inputs: tuple[Path, ...] = (),
    provenance: dict | None = None,
    velocity: bool = False,
    summary_drop: tuple[str, ...] = (),
    scenario: str = "two_uavs_building",
    rename: dict[str, str] | None = None,
) -> dict:
    """Write run.h5 (and summary.json) of a synthetic run; return the written arrays.

    ``extra_name`` appends a name to ``obstacle_names`` without data, to make the file inconsistent;
    ``summary_extra`` and ``task_extra`` (one dict per task) add keys to summary.json; ``inputs`` are the
    input files the run.h5 provenance lists, ``provenance`` replaces fields of it (e.g. ``git_sha``);
    ``velocity`` makes the state [p; v] (4 columns, a second-order vehicle's), the position first; ``rename``
    maps obstacle names (UAV-1, UAV-2, building) to others; ``summary_drop`` leaves those keys out of summary.json
    (a summary of before them). The pair is written as online-run writes it: run.h5 holds the summary's record,
    summary.json the digest of run.h5.
    """
    s = _scene(n)
    rename = rename or {}
    s["disks"] = {rename.get(k, k): v for k, v in s["disks"].items()}
    box = rename.get(BOX["name"], BOX["name"])
    tasks = [{**t, "obstacle": rename.get(t["obstacle"], t["obstacle"])} for t in TASKS]
    if velocity:
        for key in ("x", "x_d", "e"):
            s[key] = np.concatenate([s[key], np.gradient(s[key], DT, axis=0)], axis=1)
    names = [*s["disks"], box]
    critic_t = s["t"][::10]
    critic_weights = np.outer(1 - np.exp(-critic_t), np.arange(1, 7))
    datasets = {k: s[k] for k in ("t", "x", "x_d", "e", "u", "e_hjb", "barrier", "clearance")}
    datasets |= {"critic_t": critic_t, "critic_weights": critic_weights}
    attrs: dict[str, dict] = {
        "/": {
            "scenario": scenario,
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
    datasets[f"obstacles/{box}/position"] = np.tile(BOX["centre"], (n, 1))
    attrs[f"obstacles/{box}"] = {
        "kind": "static",
        "shape": "box",
        "width": BOX["width"],
        "height": BOX["height"],
    }
    for i, task in enumerate(tasks, start=1):
        key = f"tasks/{i:02d}"
        datasets[f"{key}/candidates"] = [*task["selected"], "unused_task"]
        datasets[f"{key}/cost"] = np.array([*task["selection_cost"], 9.0])
        attrs[key] = {k: task[k] for k in ("obstacle", "kind", "start", "end", "selected", "selection_cost")}
    prov = dataclasses.replace(collect_provenance([], "x: 1", inputs), **(provenance or {}))
    doc = None
    if summary:
        doc = {
            "status": status,
            "scenario": scenario,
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
                for i, t in enumerate(tasks, start=1)
            ],
            "timing": {"wall_s": 1.5, "step_us_median": 80.0, "step_us_p99": 150.0, "realtime_factor": 13.3},
            **(summary_extra or {}),
        }
        doc = {k: v for k, v in doc.items() if k not in summary_drop}
    write_artifact(run_dir / "run.h5", "alsl.run", datasets, attrs, prov, None if doc is None else json.dumps(doc))
    if doc is not None:
        (run_dir / "summary.json").write_text(json.dumps({**doc, "run_sha256": sha256_file(run_dir / "run.h5")}))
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
    for name in rfigures.FIGURES.values():
        assert (written.parent / name).is_file(), name
    assert plt.get_fignums() == []


@pytest.mark.parametrize("name", list(rfigures.FIGURES.values()))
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
    assert "> **status:" not in text and "⚠" not in text  # a complete run without contact carries no warning
    for task in TASKS:
        assert f"| {task['obstacle']} | {task['kind']} |" in text
        for sel, cost in zip(task["selected"], task["selection_cost"], strict=True):
            assert f"{sel} (J = {cost:.3g})" in text
    assert "not reached" in text  # the UAV-2 task never converged
    assert "| 3.25 |" in text
    obstacles = text.split("## Obstacles\n")[1].split("\n## ")[0]
    for q, name in enumerate(("UAV-1", "UAV-2", "building")):
        assert f"| {name} | {'static' if q == 2 else 'dynamic'} | {_scene(400)['clearance'][:, q].min():.4g} |" \
            in obstacles, name
    for metric in (
        "collisions",
        "min clearance",
        "RMSE",
        "max error",
        "control effort",
        "wall time",
        "real-time factor",
    ):
        assert metric in text, metric
    for name in rfigures.FIGURES.values():
        assert f"]({name})" in text  # relative links next to report.md


def test_load_run_round_trips(run_dir: Path) -> None:
    scene = _scene(400)
    run = rdata.load_run(run_dir)
    assert run.name == "demo_run"
    for key in ("t", "x", "x_d", "e", "u", "e_hjb", "barrier", "clearance"):
        np.testing.assert_array_equal(getattr(run, key), scene[key])
    assert run.critic_weights.shape == (40, 6) and run.critic_t.shape == (40,)
    assert [ob.name for ob in run.obstacles] == ["UAV-1", "UAV-2", "building"]
    uav1, _, box = run.obstacles
    assert (uav1.kind, uav1.shape) == ("dynamic", Disk(0.5))
    np.testing.assert_array_equal(uav1.position, scene["disks"]["UAV-1"][1])
    assert (box.kind, box.shape) == ("static", Box(2.5, 1.5))
    assert [t.index for t in run.tasks] == ["01", "02", "03"]
    first = run.tasks[0]
    assert (first.obstacle, first.kind, first.start, first.end) == ("UAV-1", "dynamic", 1.0, 6.0)
    assert first.selected == ("uav_cross_left", "uav_headon") and first.selection_cost == (0.12, 0.48)
    assert run.attrs["status"] == "complete" and run.summary.rmse == RMSE


def test_missing_summary_names_the_file(tmp_path: Path) -> None:
    make_run(tmp_path / "r", n=50, summary=False)
    with pytest.raises(ArtifactError, match="summary.json"):
        rdata.load_run(tmp_path / "r")


def test_missing_run_file_is_an_artifact_error(tmp_path: Path) -> None:
    with pytest.raises(ArtifactError, match="run.h5"):
        rdata.load_run(tmp_path)


def test_obstacle_names_must_match_clearance_columns(tmp_path: Path) -> None:
    make_run(tmp_path / "r", n=50, extra_name="UAV-3")
    with pytest.raises(ArtifactError, match="4 obstacles"):
        rdata.load_run(tmp_path / "r")


def test_diverged_run_is_flagged_at_the_top(tmp_path: Path) -> None:
    make_run(tmp_path / "bad", n=250, status="diverged")
    text = report.write_report(tmp_path / "bad", tmp_path / "out").read_text()
    head = text.split("## Metrics")[0]
    assert "**status: diverged**" in head and "t = 12.45 s" in head


def test_snapshots_draw_bodies_to_scale(run_dir: Path) -> None:
    run = rdata.load_run(run_dir)
    fig = rfigures._snapshot_figure(run, times=(0.0, 7.0, 14.0, 50.0))
    try:
        panels = [ax for ax in fig.axes if ax.get_visible()]
        assert len(panels) == 4
        assert [ax.get_title() for ax in panels[:3]] == ["t = 0 s", "t = 7 s", "t = 14 s"]
        assert panels[3].get_title().startswith("t = 19.95 s")  # 50 s clips to the last sample
        assert len({(ax.get_xlim(), ax.get_ylim()) for ax in panels}) == 1
        assert panels[0].get_legend() is not None
        for ax, k in zip(panels, (0, 140, 280, 399), strict=True):
            circles = [p for p in ax.patches if isinstance(p, Circle)]
            (agent,) = circles   # the agent's disk; obstacles are their shapes' outlines
            assert np.isclose(agent.radius, AGENT_RADIUS) and np.allclose(agent.center, run.x[k])
            bodies = [p for p in ax.patches if isinstance(p, Polygon)]

            # each obstacle: the polygons whose vertices are its outline at its position
            outlines = [ob.position[k] + ob.shape.outline() for ob in run.obstacles]
            uav1, uav2, box = ([p for p in bodies if p.get_xy()[: len(want)].shape == want.shape
                                and np.allclose(p.get_xy()[: len(want)], want)] for want in outlines)
            assert len(uav1) == len(uav2) == len(box) == 1 and len(bodies) == 3
            assert np.allclose(uav1[0].get_facecolor()[:3], matplotlib.colors.to_rgb("magenta"))
            assert np.allclose(uav2[0].get_facecolor()[:3], matplotlib.colors.to_rgb("green"))
            corners = box[0].get_xy()
            assert np.allclose(corners.min(axis=0), np.array(BOX["centre"]) - (1.25, 0.75))  # centred, to scale
            assert np.allclose(corners.max(axis=0), np.array(BOX["centre"]) + (1.25, 0.75))
    finally:
        plt.close(fig)


def test_hjb_plot_is_log_and_floors_zeros(run_dir: Path) -> None:
    run = rdata.load_run(run_dir)
    fig = rfigures._hjb_error_figure(run)
    try:
        ax = fig.axes[0]
        assert ax.get_yscale() == "log"
        y = ax.lines[0].get_ydata()
        assert np.all(np.isfinite(y)) and y.min() == rfigures.HJB_FLOOR
        assert {t.get_text() for t in ax.texts} >= {"UAV-1", "UAV-2", "building"}
    finally:
        plt.close(fig)


def test_timeline_annotates_selections(run_dir: Path) -> None:
    run = rdata.load_run(run_dir)
    fig = rfigures._timeline_figure(run)
    try:
        texts = " ".join(t.get_text() for t in fig.axes[0].texts)
        assert "uav_headon (J = 0.48)" in texts and "box_corner (J = 0.31)" in texts
        assert len(fig.axes[0].patches) == len(TASKS)
    finally:
        plt.close(fig)


def test_timeline_keeps_windows_after_an_early_stop(tmp_path: Path) -> None:
    make_run(tmp_path / "short", n=250, status="diverged")  # stops at 12.45 s, task 03 runs 13-19 s
    run = rdata.load_run(tmp_path / "short")
    fig = rfigures._timeline_figure(run)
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
    assert_self_contained(page, len(rfigures.FIGURES))
    assert "<h1>Run report: demo_run</h1>" in page
    assert "<td>uav_cross_left (J = 0.12), uav_headon (J = 0.48)</td>" in page  # same rows as report.md
    assert f"<td>{RMSE:.4g}</td>" in page


def test_absent_optional_keys_read_as_a_dash(written: Path) -> None:
    text = written.read_text()
    for metric in ("selection kind match", "selection outcome", "feedback effort", "HJB improvement over the start",
                   "filter infeasible steps"):
        assert f"| {metric} | — |" in text, metric
    assert "## Forgetting\n\nNot measured:" in text
    assert "| recalled same |" in text and "| 3.25 | — |" in text
    assert f"| {rblocks.HJB_LAST_SECOND_LABEL} |" in text and "| 0.0001 | — | — | — | 3.25 |" in text
    obstacles = text.split("## Obstacles\n")[1].split("\n## ")[0].splitlines()
    rows = [line.split(" | ")[3:] for line in obstacles if line.startswith("| UAV")]
    assert rows == [["—"] * 3 + ["— |"]] * 2  # collisions per obstacle and the closest approach


def _run_markdown(run_dir: Path) -> str:
    """report.md's text without drawing the figures (the same blocks write_report renders)."""
    return document.render_markdown(report._run_blocks(rdata.load_run(run_dir)))


def test_optional_keys_are_shown_when_present(tmp_path: Path) -> None:
    extra = {
        "selection_relevance": 0.8125,
        "selection_outcome": 0.375,
        "feedback_effort": 2.5,
        "hjb_improvement": 0.625,
        "filter_infeasible_steps": 3,
        "forgetting": {"median_ratio_offline": 1.25, "tasks": {"task01": {"ratio": 2.0}}},
        "collisions_per_obstacle": {"UAV-1": 0, "UAV-2": 0, "building": 0},
    }
    extra["avoidance"] = {
        "UAV-1": {"t": 3.5, "lateral": 0.42, "side": "left"},
        "UAV-2": {"t": 9.25, "lateral": -0.125, "side": "right"},
    }
    recalled = [
        {"recalled_same": True, "hjb_last_second_median": 2.5e-5},
        {"recalled_same": False, "hjb_last_second_median": None},
        {"recalled_same": None},
    ]
    make_run(tmp_path / "r", n=60, summary_extra=extra, task_extra=recalled)
    text = _run_markdown(tmp_path / "r")
    for row in (
        "| selection kind match | 0.8125 |",
        "| selection outcome | 0.375 |",
        "| feedback effort | 2.5 |",
        "| HJB improvement over the start | 0.625 |",
        "δ_HJB 0.625× the initial critic's at the same states",   # the headline's HJB line
        "| filter infeasible steps | 3 |",
        "| task01 | — | — | — | 2 |",  # forgetting: a row per task, what the summary holds
        "Median ratio: offline bank tasks 1.25.",
    ):
        assert row in text, row
    tasks = text.split("## Tasks and selections")[1].split("## Forgetting")[0].splitlines()
    cells = [line.split(" | ") for line in tasks if line.startswith("| 0")]
    assert [c[10] for c in cells] == ["yes", "no", "—"]
    assert [c[6] for c in cells] == ["2.5e-05", "—", "—"]  # δ_HJB: last-second median
    obstacles = text.split("## Obstacles\n")[1].split("\n## ")[0].splitlines()
    assert [line.split(" | ", 3)[3] for line in obstacles if line.startswith("| ")][1:] == [  # after the header
        "0 | 3.5 | 0.42 | left |",
        "0 | 9.25 | -0.125 | right |",
        "0 | — | — | — |",  # summary.json holds no closest approach for it
    ]


@pytest.mark.parametrize("odd, where", [({"tasks": "oops"}, "tasks"), ({"forgetting": 3.5}, "forgetting"),
                                         ({"rmse": "x"}, "rmse"), ({"timing": {"wall_s": [1]}}, "timing.wall_s"),
                                         ({"min_clearance": [1, 2]}, "min_clearance")])
def test_a_summary_of_an_odd_shape_is_one_error_naming_the_key(tmp_path: Path, odd: dict, where: str) -> None:
    make_run(tmp_path / "r", n=60, summary_extra=odd)
    with pytest.raises(ArtifactError, match=rf"summary.json is malformed: {re.escape(where)}: ") as err:
        rdata.load_run(tmp_path / "r")
    assert "\n" not in str(err.value) and str(tmp_path / "r" / "summary.json") in str(err.value)


def test_an_older_summary_without_the_newer_parts_reads(tmp_path: Path) -> None:
    """A summary of before timing, forgetting, avoidance and the task windows' later keys: they read as absent."""
    make_run(tmp_path / "r", n=60, summary_drop=("timing", "tasks"))
    run = rdata.load_run(tmp_path / "r")
    assert not run.summary.recorded("timing") and run.summary.timing.wall_s is None and run.summary.tasks == ()
    text = _run_markdown(tmp_path / "r")
    assert "| wall time [s] | — |" in text and "No task windows were recorded." in text
    assert "## Forgetting\n\nNot measured:" in text


def test_renderers_escape_and_mark_up() -> None:
    blocks = [
        document.Heading("T <1>", 1),
        document.Paragraph("a <b> & **bold** `code`"),
        document.Table(("a|b", "c"), (("<x>", "1"),)),
    ]
    md = document.render_markdown(blocks)
    # no raw HTML from the text in markdown either: a tag's < is escaped, the inline markup kept
    assert md.startswith("# T <1>\n\na \\<b> & **bold** `code`\n")
    assert "| a\\|b | c |\n|---|---|\n| \\<x> | 1 |" in md
    page = document.render_html(blocks, "t", Path("."))
    assert "<h1>T &lt;1&gt;</h1>" in page
    assert "<p>a &lt;b&gt; &amp; <strong>bold</strong> <code>code</code></p>" in page
    assert "<th>a|b</th><th>c</th>" in page and "<td>&lt;x&gt;</td><td>1</td>" in page


# ------------------------------------------------------------------ memory diagnostics: the frozen-weight test

FROZEN = {
    "tasks": {
        "task01": {"init": 2.0, "bank_mean": 2.5, "learning": 1.5, "mean_vs_init": 0.25},
        "task02": {"init": 4.0, "bank_mean": 3.0, "learning": 3.5, "mean_vs_init": -0.25},
    },
    "median_mean_vs_init": 0.0,
}


def write_bank_summary(folder: Path, name: str, frozen_test: object = FROZEN) -> Path:
    """``<folder>/bank/<name>/summary.json`` as build-task-bank writes it, and a stand-in bank.h5 beside it."""
    bank = folder / "bank" / name
    bank.mkdir(parents=True, exist_ok=True)
    (bank / "bank.h5").write_bytes(b"stand-in")
    doc = {"bank": name, "cost": {"name": "paper"}}
    (bank / "summary.json").write_text(
        json.dumps(doc | ({} if frozen_test is None else {"frozen_test": frozen_test}))
    )
    return bank / "bank.h5"


def memory_section(text: str) -> list[str]:
    """The non-empty lines of the report's memory-diagnostics section."""
    section = text.split(f"## {rblocks.MEMORY_HEADING}\n")[1].split("\n## ")[0]
    return [line for line in section.splitlines() if line.strip()]


def test_frozen_test_is_found_under_the_store_root(tmp_path: Path) -> None:
    write_bank_summary(tmp_path / "store", "default")
    make_run(tmp_path / "store" / "online" / "r", n=40, summary_extra={"bank": "default"})
    lines = memory_section(_run_markdown(tmp_path / "store" / "online" / "r"))
    assert "Bank `default`" in lines[0] and "positive means remembering" in lines[0]
    assert lines[1] == "| task | init | bank mean | learning | bank mean vs init [%] |"
    assert lines[3:5] == ["| task01 | 2 | 2.5 | 1.5 | +25.00 |", "| task02 | 4 | 3 | 3.5 | -25.00 |"]
    assert lines[5] == "Median bank mean vs init: **+0.00 %**."


def test_frozen_test_follows_the_provenance_first(tmp_path: Path) -> None:
    moved = {
        "tasks": {"task07": {"init": 1.0, "bank_mean": 1.1, "learning": 0.9, "mean_vs_init": 0.1}},
        "median_mean_vs_init": 0.1,
    }
    bank_h5 = write_bank_summary(tmp_path / "elsewhere", "mine", moved)
    write_bank_summary(tmp_path / "store", "mine")  # the store-root fallback, not used while the input exists
    run = tmp_path / "store" / "online" / "r"
    make_run(run, n=40, summary_extra={"bank": "mine"}, inputs=(bank_h5,))
    text = _run_markdown(run)
    assert "| task07 | 1 | 1.1 | 0.9 | +10.00 |" in text and "| task01 |" not in text
    assert str(bank_h5.parent / "summary.json") in text
    # A summary.json of before the `bank` key: the provenance names the bank.
    make_run(tmp_path / "old", n=40, inputs=(bank_h5,))
    assert "| task07 | 1 | 1.1 | 0.9 | +10.00 |" in _run_markdown(tmp_path / "old")


@pytest.mark.parametrize(
    "case,needle",
    [
        ("no_bank", "No task bank"),
        ("not_found", "was not found"),
        ("no_frozen_test", "has no frozen_test"),
        ("no_tasks", "holds no task"),
        ("garbled", "Cannot read the summary of bank `default`"),
        ("odd", "| task01 | — | — | — | — |"),
        ("malformed", "Cannot read the summary of bank `default`"),
    ],
)
def test_frozen_test_absent_or_odd_says_so_without_crashing(tmp_path: Path, case: str, needle: str) -> None:
    store = tmp_path / "store"
    if case == "no_frozen_test":
        write_bank_summary(store, "default", frozen_test=None)
    elif case == "no_tasks":
        write_bank_summary(store, "default", {"tasks": {}, "median_mean_vs_init": None})
    elif case == "garbled":
        write_bank_summary(store, "default")
        (store / "bank" / "default" / "summary.json").write_text('{"frozen_test": ')
    elif case == "odd":
        write_bank_summary(store, "default", {"tasks": {"task01": {"init": None}}})
    elif case == "malformed":
        write_bank_summary(store, "default", {"tasks": {"task01": {"init": None, "mean_vs_init": "x"}}})
    bank = None if case == "no_bank" else "default"
    make_run(store / "online" / "r", n=40, summary_extra={"bank": bank})
    lines = memory_section(_run_markdown(store / "online" / "r"))
    if case == "odd":
        assert needle in lines and lines[-1] == "Median bank mean vs init: —."
    else:
        assert len(lines) == 1 and needle in lines[0], lines
    if case == "not_found":
        assert str(store / "bank" / "default" / "summary.json") in lines[0]


def test_report_takes_run_or_compare(tmp_path) -> None:
    cases = {
        "both": ["report", "run=somewhere", "compare=elsewhere"],
        "neither": ["report"],
        "baseline": ["report", "run=somewhere", "baseline=reset"],
    }
    results = in_process(tmp_path, cases)
    error_line(results["baseline"][1], "report", "baseline=reset", "compare=")
    error_line(results["both"][1], "report", "not both", "run=somewhere", "compare=elsewhere")
    error_line(results["neither"][1], "report", "report needs run=", "compare=")


def test_a_run_of_a_plant_with_more_states_than_its_position_is_reported(tmp_path: Path) -> None:
    """A state [p; v] (n = 4): the report draws and measures the position columns (issue 14, item 4); a state of
    one column or an error of another width than the state is one ArtifactError naming the file."""
    from alsl_cli.pipeline.errors import ArtifactError
    from alsl_cli.reports.rundata import load_run

    written = make_run(tmp_path / "di", velocity=True)
    run = load_run(tmp_path / "di")
    assert run.x.shape[1] == 4 and np.array_equal(run.x[:, :2], written["x"][:, :2])
    out = report.write_report(tmp_path / "di", tmp_path / "out")
    assert out.exists() and (tmp_path / "out" / "fig1_snapshots.png").exists()
    assert (tmp_path / "out" / "fig2_tracking_error.png").exists()
    bad = make_run(tmp_path / "bad", velocity=True)
    import h5py

    from alsl_cli.pipeline.artifacts import seal

    with h5py.File(tmp_path / "bad" / "run.h5", "r+") as f:
        del f["e"]
        f["e"] = bad["e"][:, :2]
    seal(tmp_path / "bad" / "run.h5")
    with pytest.raises(ArtifactError, match="e has 2 columns, x has 4"):
        load_run(tmp_path / "bad")
