"""The consolidation rules of the baselines (THEORY.md §10): reset, ewc_all, ewc_random against alsl and no_memory; the
controls frozen (no learning) and nominal."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest
from conftest import online_config

from alsl_cli.model.consolidation import consolidation_terms
from alsl_cli.pipeline.stages import online_setup

SHORT = ("scenario.horizon=9.0", "scenario.dt=0.005")


def _run(trained, method, *extra, seed=0):
    cfg = online_config(f"method={method}", *SHORT, f"store.root={trained.root}", f"seed={seed}", *extra)
    setup = online_setup(cfg)
    return setup, setup.run(cfg)


def test_ewc_all_consolidates_toward_every_bank_task(trained):
    setup, res = _run(trained, "ewc_all")
    first = res.tasks[0]
    assert first.selected == [b.name for b in setup.bank]
    # the second task also sees the finished online task
    assert res.tasks[1].selected == [b.name for b in setup.bank] + ["online01"]
    # the terms are the collapsed O(d) sum over all of them
    terms = consolidation_terms(np.stack([b.fisher for b in setup.bank]), np.stack([b.mean for b in setup.bank]),
                                setup.settings.lam)
    assert np.allclose(terms.A, setup.settings.lam * sum(b.fisher for b in setup.bank))


def test_ewc_random_draws_m_sel_distinct_tasks_seeded(trained):
    _, a = _run(trained, "ewc_random")
    _, b = _run(trained, "ewc_random")
    _, c = _run(trained, "ewc_random", seed=3)
    for rec in a.tasks:
        assert len(rec.selected) == 2 and len(set(rec.selected)) == 2
    assert [r.selected for r in a.tasks] == [r.selected for r in b.tasks]
    assert [r.selected for r in a.tasks] != [r.selected for r in c.tasks]


def test_random_and_paper_selection_record_the_same_eq17_costs(trained):
    _, paper = _run(trained, "alsl")
    _, rand = _run(trained, "ewc_random")
    # the first selection happens before any consolidation differs, so Eq. 17 is evaluated on the same state
    np.testing.assert_allclose(paper.tasks[0].cost, rand.tasks[0].cost, rtol=1e-12)


def test_reset_restarts_the_critic_at_every_task(trained):
    setup, res = _run(trained, "reset", "run.record_every=1")
    assert len(res.tasks) == 2 and all(rec.selected == [] for rec in res.tasks)
    starts = [int(round(rec.start / 0.005)) for rec in res.tasks]
    for k in starts:
        np.testing.assert_array_equal(res.critic_weights[k], setup.W0)
    # it learned in between, so the restart is a real one
    assert not np.allclose(res.critic_weights[starts[1] - 1], setup.W0)
    _, carried = _run(trained, "no_memory", "run.record_every=1")
    assert not np.allclose(carried.critic_weights[starts[1]], setup.W0)


def test_frozen_never_updates_the_critic_or_the_actor(tmp_path):
    """frozen: the critic at its start (on its floors) for the whole run; the actor too (a learning actor on the
    same frozen critic applies other controls); everything else as no_memory (barrier, feedforward, saturation)."""
    from alsl_cli.model.critic import project_floors

    common = ("scenario.horizon=6.0", "scenario.dt=0.005", f"store.root={tmp_path}", "run.record_every=1")
    cfg = online_config("method=frozen", *common)
    setup = online_setup(cfg)
    res = setup.run(cfg)
    assert res.status == "complete" and len(res.tasks) >= 1 and all(not r.selected for r in res.tasks)
    start = project_floors(setup.W0, setup.params.floor_idx, setup.params.floors)
    assert np.array_equal(res.critic_weights, np.broadcast_to(start, res.critic_weights.shape))
    acting = online_config("method=frozen", "method.actor_rate=10.0", *common)
    moved = online_setup(acting).run(acting)
    # (the actor starts at the frozen critic's greedy law, so a learning one moves little, but it moves)
    assert np.array_equal(moved.critic_weights, res.critic_weights) and not np.array_equal(moved.u, res.u)
    learning = online_config("method=no_memory", *common)
    assert not np.allclose(online_setup(learning).run(learning).critic_weights[-1], start)


@pytest.mark.parametrize("plant", ["planar_uav", "double_integrator"])
def test_a_frozen_controller_is_the_same_in_every_frame(tmp_path, plant):
    """critic.frame=encounter changes the critic's monomials, not what a frozen controller does: its actor's
    features are of the world-frame error, so the trajectory is the world frame's (the critic's frame shows in
    e_HJB only). With the actor's features rotated and its weights not, uav3 seed 0 tracked at 3.50 m against
    1.11 m."""
    common = (f"plant={plant}", "method=frozen", "scenario.horizon=8.0", "scenario.dt=0.008", f"store.root={tmp_path}")
    world, enc = (online_setup(c).run(c) for c in (online_config(*common),
                                                  online_config(*common, "critic.frame=encounter")))
    assert world.status == enc.status == "complete" and len(enc.tasks) >= 2
    np.testing.assert_allclose(enc.x, world.x, rtol=0, atol=1e-12)
    np.testing.assert_allclose(enc.u, world.u, rtol=0, atol=1e-12)


@pytest.mark.parametrize("method", ["no_memory", "reset", "frozen"])
def test_methods_without_memory_need_no_bank(tmp_path, method):
    cfg = online_config(f"method={method}", "scenario.horizon=1.0", "scenario.dt=0.01", f"store.root={tmp_path}")
    res = online_setup(cfg).run(cfg)
    assert res.status == "complete"


def test_nominal_tracks_perfectly_and_collides_cbf_qp_does_not(tmp_path):
    """uav3's reference runs through all three obstacles (docs/RESULTS.md §1): tracking alone hits them, the filter does not."""
    runs = {}
    for method in ("nominal", "cbf_qp"):
        cfg = online_config(f"method={method}", "scenario.horizon=16.0", "scenario.dt=0.005", f"store.root={tmp_path}")
        runs[method] = online_setup(cfg).run(cfg)
    nom, qp = runs["nominal"], runs["cbf_qp"]
    # u = u_ff - K e from e(0) = 0 tracks but for the Euler error of a feedforward held over each step
    assert np.max(np.abs(nom.x - nom.x_d)) < 1e-2
    assert np.all(nom.clearance.min(axis=0) < 0)                # ... and hits UAV-1, the building and UAV-2
    assert qp.clearance.min() > 0.0                             # the filter keeps every clearance positive
    assert qp.clearance.min() > 0.1 - 0.02                      # ... close to its 0.1 m margin


REPEAT = ("scenario=repeat_ab", "scenario.horizon=21.0", "scenario.dt=0.005")


def test_fairness_counts_one_population_and_w_c_acts_once_the_terms_are_normalised(trained):
    """The fairness term F_c = (S_j / N_i)^2 (Eq. 17): with Eq. 19-20's N_i (selections the bank's offline tasks
    would have made) over this run's counts S_j it stays below 0.01; counting one population (selection.fairness
    =run) it reaches 1/4 (two selections, one of them this task). With raw terms the value gap (metres of value
    apart) outweighs it and w_c picks the same tasks; each term divided by its spread (selection.normalise), w_c
    changes the selections."""
    def run(*extra):
        return _run(trained, "alsl", *REPEAT, *extra)[1].tasks

    for fairness, top in (("eq20", 0.01), ("run", 0.25)):
        peak = max(max(r.terms["fairness"], default=0.0) for r in run(f"selection.fairness={fairness}"))
        assert (peak < top) if fairness == "eq20" else (peak >= top), (fairness, peak)
    picks = {wc: [r.selected for r in run("selection.fairness=run", "selection.normalise=true",
                                          f"selection.w_c={wc}")] for wc in ("0.0", "1.0")}
    assert picks["0.0"] != picks["1.0"]


def test_ewc_exact_recalls_exactly_the_earlier_occurrences(trained):
    """repeat_ab meets A1, B1, A2, B2 by t = 21 s: A2 consolidates toward online01 (A1), B2 toward online02 (B1)."""
    _, res = _run(trained, "ewc_exact", *REPEAT)
    assert [r.obstacle for r in res.tasks] == ["A1", "B1", "A2", "B2"]
    assert [r.selected for r in res.tasks] == [[], [], ["online01"], ["online02"]]
    assert [r.recalled_same for r in res.tasks] == [None, None, True, True]


def test_ewc_other_consolidates_only_toward_the_other_kind(trained):
    setup, res = _run(trained, "ewc_other", *REPEAT)
    kinds = {b.name: b.kind for b in setup.bank} | {b.name: b.kind for b in res.new_bank}
    for rec in res.tasks:
        assert len(rec.selected) == 2 and all(kinds[name] != rec.kind for name in rec.selected)
    assert res.tasks[2].recalled_same is False          # A1 existed and was not recalled


def test_bank_only_memory_never_recalls_online_tasks(trained):
    _, res = _run(trained, "alsl_bank", *REPEAT)
    assert all(name.startswith("task") for rec in res.tasks for name in rec.selected)
    assert all(len(rec.candidates) == 10 for rec in res.tasks)


@pytest.mark.parametrize("variant", ["paper", "calibrated"])
def test_selection_variants_rank_the_same_bank(trained, variant):
    """Both variants evaluate Eq. 17 over every candidate; only calibrated values candidates on the reference ahead
    with their own barrier, which on repeat_ab picks the static tasks for the box (relevance of the first B)."""
    _, res = _run(trained, "alsl", *REPEAT, f"selection={variant}")
    b1 = res.tasks[1]
    assert b1.obstacle == "B1" and len(b1.cost) == len(b1.candidates) == 11
    if variant == "calibrated":
        assert b1.selected_kinds == ["static", "static"]


def test_encounter_states_lie_on_the_reference_ahead_with_optional_offsets(trained):
    """calibrated selection's states: the reference over the next `ahead` seconds with the obstacle moving on at
    its current velocity; with selection.spread the same states also sit +-spread off along each axis."""
    from alsl_cli.engine.online import _encounter_rows
    from alsl_cli.engine.state import make_grids
    from alsl_cli.model.basis import Context

    cfg = online_config(*SHORT, f"store.root={trained.root}")
    s = online_setup(cfg)
    g = make_grids(s.plant, s.reference, s.obstacles, s.params, s.settings, 9.0, 0.005, np.random.default_rng(0))
    k = 400
    for spread, copies in ((0.0, 1), (0.5, 5)):
        S = replace(s.settings, spread=spread, states=50, ahead=2.0)
        ctx = Context.unstack(_encounter_rows(g, k, 0, S, 0.005, s.plant.barrier_point()), 2)
        K = 50 // copies
        steps = k + np.round(np.linspace(0, 2.0, K) / 0.005)          # on the time grid
        np.testing.assert_allclose(ctx.x_d[:K], s.reference.position(steps * 0.005), atol=1e-9)
        np.testing.assert_allclose(ctx.z[K - 1], g.Z[k, 0] + 2.0 * g.Zd[k, 0])
        offs = np.unique(np.round(ctx.x - ctx.x_d, 12), axis=0)
        assert len(offs) == copies and np.abs(offs).max() == spread


def test_online_pool_recalls_only_finished_tasks_of_this_run(trained):
    _, res = _run(trained, "alsl", *REPEAT, "method.pool=online", "method.m_sel=1")
    assert res.tasks[0].selected == [] and res.tasks[0].candidates == []
    assert res.tasks[1].candidates == ["online01"] and res.tasks[1].selected == ["online01"]
    assert all(name.startswith("online") for rec in res.tasks for name in rec.selected)
    assert [len(rec.candidates) for rec in res.tasks] == [0, 1, 2, 3]


def test_relevance_gate_drops_costly_selections(trained):
    """selection.max_cost: Eq. 17 still ranks every candidate (the same costs on record), but a selection whose J
    exceeds the gate is not consolidated: the box B1, whose only candidate is the UAV encounter A1, recalls nothing."""
    common = (*REPEAT, "method.pool=online", "method.m_sel=1")
    _, free = _run(trained, "alsl", *common)
    gate = 0.5
    assert free.tasks[1].selection_cost[0] > gate            # B1 -> A1 is costly: the gate has something to do
    _, gated = _run(trained, "alsl", *common, f"selection.max_cost={gate}")
    np.testing.assert_array_equal(gated.tasks[1].cost, free.tasks[1].cost)
    assert gated.tasks[1].selected == []
    assert all(c <= gate for rec in gated.tasks for c in rec.selection_cost)
    assert gated.tasks[2].selected == ["online01"]            # A2 -> A1: cheap, kept


def test_recall_start_restarts_the_critic_at_the_recalled_weights(trained):
    """method.recall=start: at A2's selection the critic jumps to A1's remembered weights (one recalled task: its
    Fisher-weighted mean is its mean) and is not pulled afterwards; recall=pull leaves the weights continuous."""
    from alsl_cli.model.critic import project_floors

    setup, res = _run(trained, "ewc_exact", *REPEAT, "method.m_sel=1", "method.recall=start", "run.record_every=1")
    a2 = res.tasks[2]
    assert a2.obstacle == "A2" and a2.selected == ["online01"]
    k = int(round(a2.start / 0.005)) + int(round(setup.settings.probe / 0.005))
    expected = project_floors(res.new_bank[0].mean, setup.params.floor_idx, setup.params.floors)
    np.testing.assert_allclose(res.critic_weights[k], expected, rtol=0, atol=1e-12)
    assert not np.allclose(res.critic_weights[k - 1], expected)
    _, pulled = _run(trained, "ewc_exact", *REPEAT, "method.m_sel=1", "run.record_every=1")
    step = np.abs(np.diff(pulled.critic_weights[k - 2:k + 2], axis=0)).max()
    assert step < 1e-2 < np.abs(res.critic_weights[k] - res.critic_weights[k - 1]).max()


def test_a_normalised_fisher_bank_bounds_every_pull_and_the_run_s_tasks_follow_it(trained, tmp_path):
    """bank.fisher=normalised: every Fisher diagonal of the bank at most 1 (raw: the static tasks' barrier weight
    in the hundreds), recorded in bank.h5; the run's own tasks join the bank in the same form."""
    import shutil

    from conftest import assert_ok, here

    from alsl_cli.model.consolidation import fisher_diagonal
    from alsl_cli.model.critic import sigma
    from alsl_cli.model.metrics import probe_terms
    from alsl_cli.pipeline.artifacts import read_artifact
    from alsl_cli.pipeline.names import Bank

    store = tmp_path / "store"
    shutil.copytree(trained.root / "offline", store / "offline")
    assert_ok(here(["build-task-bank", "bank.name=norm", "bank.fisher=normalised", "bank.frozen_test=false",
                    f"store.root={store}", "progress=false"], tmp_path))
    art = read_artifact(store / "bank" / "norm" / "bank.h5", "alsl.bank")
    assert art.attrs[Bank.FISHER_FORM] == "normalised"
    cfg = online_config("bank.name=norm", "scenario.horizon=9.0", "scenario.dt=0.005", f"store.root={store}")
    setup = online_setup(cfg)
    assert all(b.fisher.sum() <= 1.0 for b in setup.bank)
    res = setup.run(cfg)
    for bt in res.new_bank:   # the run's tasks: sigma at their stored weights on their probe states, normalised
        s = sigma(bt.mean, probe_terms(setup.template, setup.plant, setup.params, bt, setup.agent_radius))
        np.testing.assert_allclose(bt.fisher, fisher_diagonal(s, normalised=True), rtol=1e-9, atol=1e-15)
        assert not np.allclose(bt.fisher, fisher_diagonal(s), rtol=1e-6, atol=0)
