"""Run metrics (SPEC §7): selection relevance, forgetting, seeded scenarios and the bank's cost check."""

from __future__ import annotations

import numpy as np
from conftest import online_config

from alsl_cli.engine.online import TaskRecord
from alsl_cli.model.metrics import forgetting, probe_residual, selection_relevance
from alsl_cli.pipeline.stages import online_setup


def _rec(kind, selected_kinds):
    rec = TaskRecord("o", kind, 0.0, 1)
    rec.selected_kinds = list(selected_kinds)
    return rec


def test_selection_relevance_is_the_share_of_same_kind_selections():
    recs = [_rec("dynamic", ["dynamic", "static"]), _rec("static", ["static", "static"]), _rec("dynamic", [])]
    assert selection_relevance(recs) == 0.75
    assert selection_relevance([_rec("dynamic", [])]) is None


def test_forgetting_of_a_task_own_weights_is_one(trained):
    cfg = online_config(f"store.root={trained.root}")
    s = online_setup(cfg)
    f = forgetting(s.template, s.plant, s.params, s.bank, s.bank[2].mean, s.agent_radius)
    assert f["tasks"]["task03"]["ratio"] == 1.0
    assert f["tasks"]["task03"]["own"] == probe_residual(s.template, s.plant, s.params, s.bank[2], s.bank[2].mean,
                                                         s.agent_radius) > 0
    # another task's weights fit task03's probe states worse than its own
    assert f["tasks"]["task08"]["ratio"] != 1.0 and f["median_ratio_online"] is None


def test_seed_zero_is_the_scenario_as_written_other_seeds_perturb_it(trained):
    base = online_setup(online_config(f"store.root={trained.root}"))
    zero = online_setup(online_config(f"store.root={trained.root}", "seed=0"))
    one, one_again = (online_setup(online_config(f"store.root={trained.root}", "seed=1")) for _ in range(2))
    two = online_setup(online_config(f"store.root={trained.root}", "seed=2"))
    off = online_setup(online_config(f"store.root={trained.root}", "seed=2", "scenario.randomize.enabled=false"))
    t = np.linspace(0, 20, 11)
    pos = lambda s: np.stack([ob.motion.position_at(t) for ob in s.obstacles])  # noqa: E731
    np.testing.assert_array_equal(zero.x0, [6.5, 3.0])
    np.testing.assert_array_equal(pos(zero), pos(base))
    np.testing.assert_array_equal(pos(one), pos(one_again))
    np.testing.assert_array_equal(one.x0, one_again.x0)
    assert not np.allclose(one.x0, two.x0) and not np.allclose(pos(one)[0], pos(two)[0])
    np.testing.assert_array_equal(pos(off), pos(base))
    np.testing.assert_array_equal(pos(one)[1], pos(base)[1])   # the building has no clock: it stays put


def test_a_bank_of_another_cost_is_refused(trained, tmp_path):
    """Consolidating toward weights learned for another cost is meaningless: one line naming both costs."""
    from conftest import alsl, error_line

    w = trained.copy(tmp_path)   # the refused run leaves its log and lock file in the store: not the shared one
    proc = alsl(["online-run", "cost=tracking", "scenario.horizon=1.0", f"store.root={w.root}",
                 "progress=false", "run.name=another-cost"], w.cwd)
    error_line(proc, "online-run", "bank.h5", "cost=paper", "cost=tracking", code=3)


def test_avoidance_side_of_a_detour():
    """Heading east along y = 0, a detour north (+y) is a left turn, south a right one; the offset is in metres."""
    from alsl_cli.model.metrics import avoidance_side

    t = np.linspace(0.0, 10.0, 101)
    x_d = np.stack([t, np.zeros_like(t)], axis=1)
    bump = 0.4 * np.exp(-((t - 5.0) ** 2))
    clearance = np.abs(t - 5.0)
    left = avoidance_side(t, x_d + np.stack([0 * t, bump], axis=1), x_d, clearance)
    right = avoidance_side(t, x_d - np.stack([0 * t, bump], axis=1), x_d, clearance)
    assert left == {"t": 5.0, "lateral": 0.4, "side": "left"}
    assert right["side"] == "right" and right["lateral"] == -0.4


def test_rmse_and_max_error_are_position_errors_in_metres():
    """summarise on a 4-state record [p; v]: rmse, max_error and each task's rmse see the position error only."""
    from types import SimpleNamespace

    from alsl_cli.model.metrics import summarise

    t = np.linspace(0.0, 4.0, 401)
    x_d = np.stack([t, np.zeros_like(t), np.ones_like(t), np.zeros_like(t)], axis=1)   # east at 1 m/s
    e = np.zeros_like(x_d)
    e[:, 1] = 0.3 * np.sin(np.pi * t / 4.0) ** 2    # north of the reference, 0.3 m at most (t = 2 s)
    e[:, 2:] = 5.0                                 # a large velocity error (m/s): not a position error
    res = SimpleNamespace(t=t, x=x_d + e, x_d=x_d, u=np.zeros((len(t), 2)), e_hjb=np.zeros(len(t)),
                          clearance=np.abs(t - 2.0)[:, None], barrier=np.ones((len(t), 1)),
                          infeasible=np.zeros(len(t), dtype=bool), tasks=[
                              TaskRecord(obstacle="ob", kind="static", start=0.0, end=4.0, global_index=1)])
    s = summarise(res, ["ob"], 0.1, 0.01, (0, 1))
    want = float(np.sqrt(np.mean(e[:, 1] ** 2)))
    assert s["rmse"] == want and s["tasks"][0]["rmse"] == want
    assert abs(s["max_error"] - 0.3) < 1e-12
    assert s["avoidance"]["ob"]["side"] == "left" and abs(s["avoidance"]["ob"]["lateral"] - 0.3) < 1e-12
    # the same record read as if the velocities were the position: the components are chosen by `pos`
    assert summarise(res, ["ob"], 0.1, 0.01, (2, 3))["rmse"] == 5.0 * np.sqrt(2.0)
