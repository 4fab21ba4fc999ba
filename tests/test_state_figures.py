"""Metrics and reports for any plant (issue 14, item 4): the full-state RMSE beside the position RMSE, and the run
report's figure of every state component and every input over time."""

from __future__ import annotations

import dataclasses
import json
import math
from pathlib import Path
from types import SimpleNamespace

import matplotlib

matplotlib.use("Agg")

import matplotlib.image as mpimg  # noqa: E402
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
import pytest  # noqa: E402
from conftest import online_config  # noqa: E402
from test_report import make_run  # noqa: E402

from alsl_cli.engine.online import TaskRecord  # noqa: E402
from alsl_cli.model.metrics import rmse, rmse_state, summarise  # noqa: E402
from alsl_cli.pipeline import stages  # noqa: E402
from alsl_cli.pipeline.summary import ABSENT, KEYS, RunSummary, read_model, write_summary  # noqa: E402
from alsl_cli.reports import document, report  # noqa: E402
from alsl_cli.reports import figures as rfigures  # noqa: E402
from alsl_cli.reports import rundata as rdata  # noqa: E402
from alsl_cli.reports.blocks import full_state_label  # noqa: E402

# no test here runs the numba kernel: the two real runs are on the numpy engine
pytestmark = pytest.mark.kernel_free


def _result(x: np.ndarray, x_d: np.ndarray) -> SimpleNamespace:
    """An OnlineResult-like record of the states `x`, `x_d` (T, n) at 0.01 s, one obstacle, one task window."""
    t = np.arange(len(x)) * 0.01
    return SimpleNamespace(t=t, x=x, x_d=x_d, u=np.zeros((len(t), 2)), u_ff=np.zeros((len(t), 2)),
                           e_hjb=np.zeros(len(t)), e_hjb_start=np.zeros(len(t)),
                           clearance=np.ones((len(t), 1)), barrier=np.ones((len(t), 1)),
                           infeasible=np.zeros(len(t), dtype=bool),
                           tasks=[TaskRecord(obstacle="ob", kind="static", start=0.0, end=float(t[-1]),
                                             global_index=1)])


# ------------------------------------------------------------------ the full-state RMSE
def test_rmse_state_known_answer() -> None:
    """Four steps of a state [px, py, vx, vy] whose error has |e|^2 = 9, 16, 25, 14: sqrt(64 / 4) = 4 exactly;
    the position RMSE of the same record is sqrt((9 + 16 + 0 + 5) / 4)."""
    e = np.array([[3.0, 0.0, 0.0, 0.0],
                  [0.0, 4.0, 0.0, 0.0],
                  [0.0, 0.0, 3.0, 4.0],
                  [1.0, 2.0, 3.0, 0.0]])
    x_d = np.array([[1.0, 2.0, 0.5, -0.5]] * 4) + np.arange(4)[:, None]
    assert rmse_state(x_d + e, x_d) == 4.0
    s = summarise(_result(x_d + e, x_d), ["ob"], 0.1, 0.01, (0, 1))
    assert s["rmse_state"] == 4.0
    assert s["rmse"] == pytest.approx(math.sqrt(7.5), rel=1e-15)
    assert math.isnan(rmse_state(np.zeros((0, 4)), np.zeros((0, 4))))   # an empty record, as rmse


def test_rmse_state_is_the_position_rmse_of_a_2_state_plant_and_counts_the_velocity_of_a_4_state_one() -> None:
    """For a state that is its position the two are one number; for [p; v] the velocity error counts: a metric
    computed on the position alone (or on any subset) fails here."""
    t = np.linspace(0.0, 2.0, 201)
    p_d = np.stack([t, np.sin(t)], axis=1)
    e_p = np.stack([0.1 * np.cos(3 * t), 0.2 * np.sin(2 * t)], axis=1)
    planar = summarise(_result(p_d + e_p, p_d), ["ob"], 0.1, 0.01, (0, 1))
    assert planar["rmse_state"] == planar["rmse"] == rmse(e_p)

    x_d = np.concatenate([p_d, np.gradient(p_d, t, axis=0)], axis=1)
    e_v = np.stack([0.5 * np.ones_like(t), -0.3 * t], axis=1)        # a velocity error, m/s
    e = np.concatenate([e_p, e_v], axis=1)
    s = summarise(_result(x_d + e, x_d), ["ob"], 0.1, 0.01, (0, 1))
    want = math.sqrt(np.mean(np.sum(e_p ** 2, axis=1) + np.sum(e_v ** 2, axis=1)))
    assert s["rmse_state"] == pytest.approx(want, rel=1e-12)
    assert s["rmse"] == rmse(e_p)                                      # the position RMSE is unchanged
    assert s["rmse_state"] > s["rmse"] + 0.3                           # the velocity error is not ignored
    for ignored in ((0, 1), (0, 1, 2), (0, 1, 3)):
        assert not math.isclose(s["rmse_state"], rmse(e[:, list(ignored)]), rel_tol=1e-6), ignored
    # no velocity error: the same as the position RMSE again
    still = summarise(_result(x_d + np.concatenate([e_p, 0 * e_v], axis=1), x_d), ["ob"], 0.1, 0.01, (0, 1))
    assert still["rmse_state"] == pytest.approx(still["rmse"], rel=1e-15)


def test_rmse_state_is_a_summary_key_and_older_summaries_read_without_it(tmp_path: Path) -> None:
    assert KEYS.rmse_state == "rmse_state"
    names = list(KEYS)
    assert names.index("rmse_state") == names.index("max_error") + 1   # written beside the position RMSE
    written = write_summary(tmp_path / "summary.json", RunSummary.exactly({"rmse": 0.1, "rmse_state": 0.25}))
    assert json.loads(written.read_text())["rmse_state"] == 0.25
    assert read_model(written, RunSummary).rmse_state == 0.25
    (tmp_path / "summary.json").write_text(json.dumps({"status": "complete", "rmse": 0.1, "max_error": 0.2}))
    old = read_model(written, RunSummary)
    assert old.rmse_state is None and old.held(KEYS.rmse_state) is ABSENT and old.rmse == 0.1


def test_the_full_state_label_says_its_units() -> None:
    assert full_state_label(2) == "full-state RMSE (2 states = position, m)"
    assert full_state_label(4) == "full-state RMSE (4 states; unweighted, mixed units)"
    assert "unweighted, mixed units" in full_state_label(None)


def test_the_console_table_shows_the_full_state_rmse_next_to_the_rmse(capsys, monkeypatch) -> None:
    from alsl_cli.cli.commands.online_run import _table

    monkeypatch.setenv("COLUMNS", "200")  # one row per line
    base = {"run": "r", "status": "complete", "collisions": 0, "rmse": 0.5, "max_error": 1.0,
            "control_effort": 2.0, "timing": {"loop_s": 0.1, "step_us_median": 80.0, "realtime_factor": 2.0}}
    _table(RunSummary.model_validate({**base, "x0": [0.0, 1.0, 2.0, 3.0], "rmse_state": 0.75}))
    lines = capsys.readouterr().out.splitlines()
    rows = [line for line in lines if "RMSE" in line or "max error" in line]
    assert "RMSE (m)" in rows[0] and "max error (m)" in rows[1]
    assert "full-state RMSE (4 states; unweighted, mixed units)" in rows[2] and "0.75" in rows[2]
    _table(RunSummary.model_validate(base))                        # an older summary: no key, no x0
    out = capsys.readouterr().out
    assert "full-state RMSE (all states; unweighted, mixed units)" in out and "—" in out


# ------------------------------------------------------------------ the state and input figure
def _axes(fig) -> list:
    return [ax for ax in fig.axes if ax.get_visible()]


@pytest.mark.parametrize("velocity, n", [(False, 2), (True, 4)])
def test_the_state_figure_has_a_panel_per_state_and_per_input(tmp_path: Path, velocity: bool, n: int) -> None:
    make_run(tmp_path / "r", n=80, velocity=velocity)
    run = rdata.load_run(tmp_path / "r")
    assert run.x.shape[1] == n and run.u.shape[1] == 2
    fig = rfigures._state_figure(run)
    try:
        axes = _axes(fig)
        assert len(axes) == len(fig.axes) == n + 2
        labels = [ax.get_ylabel() for ax in axes]
        assert labels == ["$x_{0}$ [m]", "$x_{1}$ [m]", *(f"$x_{{{i}}}$" for i in range(2, n)), "$u_{0}$",
                          "$u_{1}$"]
        for i, ax in enumerate(axes[:n]):   # the agent and its reference, component i
            agent, ref = ax.get_lines()[:2]
            np.testing.assert_array_equal(agent.get_ydata(), run.x[:, i])
            np.testing.assert_array_equal(ref.get_ydata(), run.x_d[:, i])
        for j, ax in enumerate(axes[n:]):
            np.testing.assert_array_equal(ax.get_lines()[0].get_ydata(), run.u[:, j])
        assert axes[-1].get_xlabel() == "time [s]"
    finally:
        plt.close(fig)


def test_the_state_figure_takes_any_number_of_inputs(tmp_path: Path) -> None:
    make_run(tmp_path / "r", n=40, velocity=True)
    run = rdata.load_run(tmp_path / "r")
    for m in (1, 3):
        wide = dataclasses.replace(run, u=np.tile(run.u[:, :1], (1, m)))
        fig = rfigures._state_figure(wide)
        try:
            assert len(_axes(fig)) == 4 + m and _axes(fig)[-1].get_ylabel() == f"$u_{{{m - 1}}}$"
        finally:
            plt.close(fig)


def test_the_report_shows_the_state_figure_and_the_full_state_rmse(tmp_path: Path) -> None:
    make_run(tmp_path / "r", n=80, velocity=True, summary_extra={"rmse_state": 0.4321})
    md = report.write_report(tmp_path / "r", tmp_path / "out")
    name = rfigures.FIGURES["states"]
    image = mpimg.imread(md.parent / name)
    assert image.shape[0] > 600 and image.shape[1] > 600 and plt.get_fignums() == []
    text = md.read_text()
    assert f"]({name})" in text and "each of the 4 state components" in text and "each of the 2 inputs" in text
    assert "| full-state RMSE (4 states; unweighted, mixed units) | 0.4321 |" in text
    assert "RMSE:** 0.1235 m (max error 0.51 m); full-state RMSE (4 states; unweighted, mixed units) 0.4321" in text
    metrics = text.split("## Metrics\n")[1].split("\n## ")[0].splitlines()
    order = [line.split(" | ")[0] for line in metrics if line.startswith("| ")]
    assert order.index("| full-state RMSE (4 states; unweighted, mixed units)") == order.index("| max error [m]") + 1
    assert "- **full-state RMSE**: " in text
    page = (md.parent / "report.html").read_text()
    assert page.count('src="data:image/png;base64,') == len(rfigures.FIGURES)
    # an older summary without the key: a dash in the table, nothing in the headline
    make_run(tmp_path / "old", n=40)
    old = document.render_markdown(report._run_blocks(rdata.load_run(tmp_path / "old")))
    assert "| full-state RMSE (2 states = position, m) | — |" in old and "; full-state" not in old


# ------------------------------------------------------------------ real runs, planar UAV and double integrator
@pytest.fixture(scope="module")
def real_runs(tmp_path_factory) -> dict[str, Path]:
    """uav3 without a bank on the numpy engine: the planar UAV (2 states) and the double integrator (4)."""
    root = tmp_path_factory.mktemp("store")
    out = {}
    for plant in ("planar_uav", "double_integrator"):
        cfg = online_config(f"plant={plant}", "scenario=uav3", "scenario.horizon=1", "run.engine=numpy",
                            "method=no_memory", f"store.root={root}", "progress=false", f"run.name={plant}")
        out[plant] = stages.online_run(cfg, [], "x: 1").run_dir
    return out


def test_real_runs_write_the_full_state_rmse(real_runs: dict[str, Path]) -> None:
    planar = rdata.load_run(real_runs["planar_uav"])
    assert planar.x.shape[1] == 2 and planar.summary.rmse_state == planar.summary.rmse
    double = rdata.load_run(real_runs["double_integrator"])
    s = double.summary
    assert double.x.shape[1] == 4 and s.rmse_state == rmse_state(double.x, double.x_d)
    assert s.rmse == rmse(double.e[:, :2])                        # the position RMSE, m
    assert np.any(double.e[:, 2:] != 0) and s.rmse_state > s.rmse   # the velocity error counts


@pytest.mark.parametrize("plant, n", [("planar_uav", 2), ("double_integrator", 4)])
def test_real_runs_draw_a_panel_per_state_and_input(real_runs: dict[str, Path], plant: str, n: int,
                                                    tmp_path: Path) -> None:
    md = report.write_report(real_runs[plant], tmp_path / "report")
    assert (md.parent / rfigures.FIGURES["states"]).is_file()
    run = rdata.load_run(real_runs[plant])
    fig = rfigures._state_figure(run)
    try:
        assert len(_axes(fig)) == n + 2
    finally:
        plt.close(fig)
    assert f"each of the {n} state components" in md.read_text()
