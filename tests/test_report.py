"""Tests of alsl_cli.report on a small synthetic run written through alsl_cli.artifacts."""

from __future__ import annotations

import json
from pathlib import Path

import matplotlib

matplotlib.use("Agg")

import matplotlib.image as mpimg  # noqa: E402
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
import pytest  # noqa: E402
from matplotlib.patches import Circle, Rectangle  # noqa: E402

from alsl_cli import report  # noqa: E402
from alsl_cli.artifacts import collect_provenance, write_artifact  # noqa: E402
from alsl_cli.errors import ArtifactError  # noqa: E402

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
) -> dict:
    """Write run.h5 (and summary.json) of a synthetic run; return the written arrays.

    ``extra_name`` appends a name to ``obstacle_names`` without data, to make the file inconsistent.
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
            "method": "alsl",
            "seed": 7,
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
            "method": "alsl",
            "seed": 7,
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
                }
                for i, t in enumerate(TASKS, start=1)
            ],
            "timing": {"wall_s": 1.5, "step_us_median": 80.0, "step_us_p99": 150.0, "realtime_factor": 13.3},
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
