"""Run metrics (THEORY.md §13): selection relevance (kind and outcome), forgetting, feedback effort, the HJB improvement
over the initial critic, seeded scenarios and the bank's cost check. Each metric is fed a broken mechanism (equal
or swapped weights, a critic that never learns) and must say so."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest
from conftest import online_config

from alsl_cli.engine.online import TaskRecord
from alsl_cli.model.metrics import (
    best_residual,
    feedback_effort,
    forgetting,
    improvement,
    outcome_rank,
    probe_residual,
    selection_outcome,
    selection_relevance,
)
from alsl_cli.pipeline.stages import online_setup


def _rec(kind, selected_kinds):
    rec = TaskRecord("o", kind, 0.0, 1)
    rec.selected_kinds = list(selected_kinds)
    return rec


def test_selection_relevance_is_the_share_of_same_kind_selections():
    recs = [_rec("dynamic", ["dynamic", "static"]), _rec("static", ["static", "static"]), _rec("dynamic", [])]
    assert selection_relevance(recs) == 0.75
    assert selection_relevance([_rec("dynamic", [])]) is None


def test_outcome_rank_known_answers():
    res = {"a": 1.0, "b": 2.0, "c": 3.0, "d": 2.0}
    assert outcome_rank(res, ["a"]) == 1.0                       # better than every other candidate
    assert outcome_rank(res, ["c"]) == 0.0                       # worse than every other
    assert outcome_rank(res, ["b"]) == 0.5                       # one better, one worse, one tie: (1 + 0.5) / 3
    assert outcome_rank(res, ["a", "c"]) == 0.5                  # each against the two left out
    assert outcome_rank({k: 7.0 for k in res}, ["a", "b"]) == 0.5   # equal residuals: chance, exactly
    assert outcome_rank(res, []) is None and outcome_rank(res, list(res)) is None


@pytest.fixture(scope="module")
def alsl_run(trained):
    """alsl on uav3 for 9 s on the trained bank (three encounters, each selects two of the bank)."""
    cfg = online_config("scenario.horizon=9.0", "scenario.dt=0.005", f"store.root={trained.root}")
    s = online_setup(cfg)
    return s, s.run(cfg)


def _outcome(s, res, memory):
    return selection_outcome(s.template, s.plant, s.params, memory, res.tasks, s.agent_radius)


def test_selection_outcome_says_chance_for_equal_weights_and_zero_or_one_for_the_worst_or_best_recall(alsl_run):
    """The outcome reads the recalled weights: equal weights in every task give chance exactly; giving the
    recalled tasks the encounter's residual minimiser gives 1, giving it to the tasks left out gives 0. The
    kind-match figure does not move with any of it (it reads the obstacles' kinds)."""
    s, res = alsl_run
    memory = [*s.bank, *res.new_bank]
    selecting = [rec for rec in res.tasks if rec.selected]
    assert len(selecting) >= 2 and all(rec.online_name for rec in selecting)
    real = _outcome(s, res, memory)
    assert len(real["windows"]) == len(selecting) and 0.0 <= real["mean"] <= 1.0
    equal = [replace(b, mean=np.mean([t.mean for t in memory], axis=0)) for b in memory]
    assert _outcome(s, res, equal)["windows"] == [0.5] * len(selecting)
    by_name = {b.name: b for b in memory}
    for rec in selecting:
        enc = by_name[rec.online_name]
        starts = [by_name[c].mean for c in rec.candidates if c in by_name]
        _, W_best = best_residual(s.template, s.plant, s.params, enc, starts, s.agent_radius)
        for give_to, want in ((set(rec.selected), 1.0), (set(rec.candidates) - set(rec.selected), 0.0)):
            moved = [replace(b, mean=W_best) if b.name in give_to else b for b in memory]
            score = selection_outcome(s.template, s.plant, s.params, moved, [rec], s.agent_radius)
            assert score["windows"] == [want], (rec.obstacle, give_to)
    assert selection_relevance(res.tasks) == 1.0   # the kind match: the same whatever the weights


def test_forgetting_is_measured_against_each_task_s_residual_minimiser(alsl_run):
    """1 (excess 0) for a task's own minimiser, above 1 for a critic that never learned (every weight at its
    floor, else 0) and for another task's weights; never below 1; the last online task (its stored weights are
    the final ones) stays out of the online median, and an excess of exactly 0 counts in the offline one."""
    s, res = alsl_run
    P, bank = s.params, s.bank
    task = bank[2]
    _, W_best = best_residual(s.template, s.plant, P, task, [task.mean], s.agent_radius)
    assert probe_residual(s.template, s.plant, P, task, W_best, s.agent_radius) <= probe_residual(
        s.template, s.plant, P, task, task.mean, s.agent_radius)
    at_best = forgetting(s.template, s.plant, P, bank, W_best, s.agent_radius)
    row = at_best["tasks"][task.name]
    assert row["ratio"] == pytest.approx(1.0, abs=1e-9) and row["excess"] == pytest.approx(0.0, abs=1e-12)
    never = np.zeros_like(task.mean)
    never[P.floor_idx] = P.floors
    untrained = forgetting(s.template, s.plant, P, bank, never, s.agent_radius)
    assert all(v["ratio"] >= 1.0 - 1e-12 and v["excess"] >= -1e-12 for f in (at_best, untrained)
               for v in f["tasks"].values())
    assert untrained["tasks"][task.name]["ratio"] > 1.5 and untrained["median_ratio_offline"] > 1.5
    assert at_best["tasks"][bank[0].name]["ratio"] > 1.0   # another task's minimiser is not task01's
    # the run's own memory: the last online task is marked and left out of the online median
    memory = [*bank, *res.new_bank]
    f = forgetting(s.template, s.plant, P, memory, res.W_final, s.agent_radius)
    last = res.new_bank[-1].name
    assert [n for n, v in f["tasks"].items() if v["last"]] == [last]
    online = [v["ratio"] for n, v in f["tasks"].items() if v["online"] and n != last]
    assert f["median_ratio_online"] == pytest.approx(float(np.median(online)))
    # zeros are kept: one offline task whose excess is exactly 0 enters the median
    one = forgetting(s.template, s.plant, P, [task], W_best, s.agent_radius)
    assert one["median_excess_offline"] == one["tasks"][task.name]["excess"] == pytest.approx(0.0, abs=1e-12)
    assert one["median_excess_offline"] is not None


def test_feedback_effort_is_the_integral_of_u_hat_r_u_hat_without_the_feedforward():
    t = np.arange(0.0, 2.0, 0.01)
    u_ff = np.stack([np.cos(t), np.sin(t)], axis=1)
    du = np.stack([0.5 * np.ones_like(t), -np.ones_like(t)], axis=1)
    R = np.array([[2.0, 0.0], [0.0, 3.0]])
    # (2 * 0.25 + 3 * 1) per second over 2 s
    assert feedback_effort(u_ff + du, u_ff, R, 0.01) == pytest.approx(7.0, rel=1e-12)
    assert feedback_effort(u_ff, u_ff, R, 0.01) == 0.0   # pure feedforward: no feedback effort, however large


def test_feedback_effort_of_nominal_tracking_from_zero_error_is_near_zero(tmp_path):
    """u = u_ff - K e from e(0) = 0: the control is the feedforward; the total effort is not small."""
    from alsl_cli.model.metrics import summarise

    cfg = online_config("method=nominal", "scenario.horizon=4.0", "scenario.dt=0.005", f"store.root={tmp_path}")
    s = online_setup(cfg)
    res = s.run(cfg)
    m = summarise(res, [o.name for o in s.obstacles], 0.1, 0.005, s.plant.position, s.params.R)
    assert m["feedback_effort"] < 1e-3 * m["control_effort"] and m["control_effort"] > 1.0


def test_the_initial_critic_s_residual_is_the_run_s_own_for_frozen_and_its_improvement_is_one(tmp_path):
    """A critic that never learns scores hjb_improvement = 1 exactly (the audit: the old figures rewarded it);
    the recomputed start residual equals the engine's record there, in both engines."""
    from alsl_cli.model.metrics import summarise

    for plant in ("planar_uav", "unicycle"):   # the unicycle's start sits below its floors: W0 is projected
        cfg = online_config(f"plant={plant}", "method=frozen", "scenario.horizon=6.0", "scenario.dt=0.01",
                            f"store.root={tmp_path}")
        s = online_setup(cfg)
        for engine in ("numpy", "numba"):
            res = s.run(cfg, engine=engine)
            inside = ~np.isnan(res.e_hjb_start)
            assert inside.all() and len(res.tasks) >= 1
            scale = max(1.0, float(np.max(np.abs(res.e_hjb))))
            np.testing.assert_allclose(res.e_hjb_start, res.e_hjb, rtol=0, atol=1e-12 * scale)
            m = summarise(res, [o.name for o in s.obstacles], 0.1, 0.01, s.plant.position, s.params.R)
            assert all(t["hjb_improvement"] == pytest.approx(1.0, abs=1e-9) for t in m["tasks"]
                       if t["hjb_start_last_second_median"])
            assert m["hjb_improvement"] == pytest.approx(1.0, abs=1e-9)


def test_a_learning_critic_s_improvement_is_its_hjb_over_the_start_s(alsl_run):
    from alsl_cli.model.metrics import summarise

    s, res = alsl_run
    m = summarise(res, [o.name for o in s.obstacles], 0.1, 0.005, s.plant.position, s.params.R)
    for t in m["tasks"]:
        assert t["hjb_improvement"] == pytest.approx(t["hjb_last_second_median"] / t["hjb_start_last_second_median"])
        assert t["hjb_improvement"] != 1.0
    assert improvement(0.3, 0.0) is None and improvement(None, 1.0) is None and improvement(0.2, 0.4) == 0.5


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
    res = SimpleNamespace(t=t, x=x_d + e, x_d=x_d, u=np.zeros((len(t), 2)), u_ff=np.zeros((len(t), 2)),
                          e_hjb=np.zeros(len(t)), e_hjb_start=np.zeros(len(t)),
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
