"""The online lifelong run (THEORY.md §9-10): the step engine advances the time loop until an event.

The events are handled here, in numpy, for both engines: a task switch (the previous task joins the bank), the end
of a probe period (selection, Eq. 17-20, and consolidation terms, Eq. 21-22), divergence.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

from alsl_cli.engine.numba_engine import make_engine
from alsl_cli.engine.state import (
    EVENT_DIVERGED,
    EVENT_SELECT,
    EVENT_SWITCH,
    Buffers,
    Grids,
    LoopState,
    OnlineSettings,
    make_grids,
)
from alsl_cli.model.barrier import BarrierPoint, barrier_at
from alsl_cli.model.basis import Basis, Context, encounter_frame
from alsl_cli.model.consolidation import consolidation_terms, fisher_diagonal, fit_gaussian, no_consolidation
from alsl_cli.model.critic import e_hjb, floored, hjb_terms, sigma
from alsl_cli.model.obstacles import Obstacle
from alsl_cli.model.params import LearningParams
from alsl_cli.model.plants import Plant
from alsl_cli.model.reference import Reference
from alsl_cli.model.selection import fairness_normaliser, js_gaussian_table, select_tasks, update_counts

__all__ = ["BankTask", "TaskRecord", "OnlineResult", "BankArrays", "CONSOLIDATION_RULES", "run_online"]


@dataclass(frozen=True)
class BankTask:
    """One remembered task: its weight distribution, Fisher diagonal, obstacle kind/shape and probe contexts."""

    name: str
    kind: str
    shape: object
    mean: np.ndarray
    cov: np.ndarray
    fisher: np.ndarray
    probe: np.ndarray   # rows of Context.stack()
    online: bool = False
    family: str = ""    # occurrences of one task share a family (an offline task is its own)
    frame: np.ndarray | None = None   # (n, n) the frame its weights live in (None: world)


@dataclass
class TaskRecord:
    """One task window of an online run."""

    obstacle: str
    kind: str
    start: float
    global_index: int
    family: str = ""
    end: float = float("nan")
    recalled_same: bool | None = None   # an earlier occurrence (same family) was consolidated; None: none existed
    selected_kinds: list = field(default_factory=list)
    selected: list = field(default_factory=list)
    selection_cost: list = field(default_factory=list)
    candidates: list = field(default_factory=list)
    cost: list = field(default_factory=list)
    terms: dict = field(default_factory=dict)
    selection_time_s: float = 0.0
    online_name: str | None = None   # the bank task the window became (None: too short to remember)


@dataclass(frozen=True)
class OnlineResult:
    """What an online run produced: its record (every step), the critic's record, the tasks and the timing."""

    t: np.ndarray
    x: np.ndarray
    x_d: np.ndarray
    u: np.ndarray
    e_hjb: np.ndarray
    barrier: np.ndarray        # (T, Q) safe-set value b_q
    clearance: np.ndarray      # (T, Q)
    obstacle_positions: np.ndarray   # (T, Q, 2)
    critic_t: np.ndarray
    critic_weights: np.ndarray
    tasks: list
    new_bank: list             # BankTask of the finished online tasks
    status: str
    step_s: np.ndarray         # wall seconds per step, one value per engine call (chunk mean)
    loop_s: float              # the time loop alone
    compile_s: float           # compiling (or loading from cache) the numba kernel; 0 for numpy
    engine: str
    infeasible: np.ndarray     # (T,) bool: steps where the CBF-QP filter had no feasible point
    W_final: np.ndarray        # critic weights at the end of the run
    u_ff: np.ndarray           # (T, m) the feedforward along the reference (zeros without it)
    e_hjb_start: np.ndarray    # (T,) e_HJB of the initial critic W0 at the run's own states (NaN outside tasks)
    diverged: dict | None = None   # status diverged: {"t", "step", "cause"}


class BankArrays:
    """The bank as stacked arrays (means, covariances, names, online flags, families, shape ids).

    Kept beside the task list: building them from a large bank at every selection would cost more than the
    selection.
    """

    def __init__(self, bank: list[BankTask], d: int):
        self.mean = np.array([b.mean for b in bank]).reshape(-1, d)
        self.cov = np.array([b.cov for b in bank]).reshape(-1, d, d)
        self.names = [b.name for b in bank]
        self.online = np.array([b.online for b in bank], dtype=bool)
        self.family = np.array([b.family for b in bank], dtype=object)
        self.shapes: list = []
        self.shape_id = np.array([self._shape_id(b.shape) for b in bank], dtype=int)

    def _shape_id(self, shape) -> int:
        if shape not in self.shapes:
            self.shapes.append(shape)
        return self.shapes.index(shape)

    def append(self, b: BankTask):
        """Add a task that joined the bank."""
        self.mean = np.vstack([self.mean, b.mean[None]])
        self.cov = np.concatenate([self.cov, b.cov[None]])
        self.names.append(b.name)
        self.online = np.append(self.online, b.online)
        self.family = np.append(self.family, np.array([b.family], dtype=object))
        self.shape_id = np.append(self.shape_id, self._shape_id(b.shape))


def _encounter_rows(g: Grids, k: int, cur: int, S: OnlineSettings, dt: float, look: BarrierPoint) -> np.ndarray:
    """Predicted encounter states (calibrated selection) as context rows (the obstacle at its point, `look`).

    They sit on the reference over the next S.ahead seconds, the current obstacle moving on at its current
    velocity, and (S.spread > 0) also S.spread off the reference along each position axis.

    On the reference e = 0, so every candidate's tracking part of the value vanishes and the terms compare how the
    tasks value this encounter's geometry; with the current error carried along, the world-frame error weights
    (which differ by reference heading, not by obstacle kind) dominated and the box recalled dynamic tasks. The
    offsets let the error weights tell apart candidates of one kind (whose barrier weights sit at their floor).
    """
    n_off = 1 if S.spread <= 0 else 5
    tau = np.linspace(0.0, S.ahead, max(1, S.states // n_off))
    idx = np.minimum(k + np.round(tau / dt).astype(int), len(g.t) - 1)
    z = g.Z[k, cur] + tau[:, None] * g.Zd[k, cur]
    z, zd = look.anchor(z, np.broadcast_to(g.Zd[k, cur], z.shape), np.zeros_like(z))
    n = g.X_d.shape[1]
    offsets = np.zeros((n_off, n))
    for j in range(1, n_off):  # +-spread along the first two state axes (the planar positions)
        offsets[j, (j - 1) // 2] = S.spread * (1 if j % 2 else -1)
    rows = [Context(g.X_d[idx] + o, g.X_d[idx], g.Xd_dot[idx], z, zd).stack() for o in offsets]
    return np.concatenate(rows)


def _candidate_features(basis_i: Basis, ctx: Context, arrays: BankArrays, cand: np.ndarray,
                        own: bool) -> tuple[np.ndarray, np.ndarray]:
    """phi_i (K, d) of the current task and phi_j of the candidates.

    phi_j is shared (K, d), or with own=True each candidate's features under its own obstacle's barrier (J, K, d),
    evaluated once per distinct shape (in the current task's frame: the weights of every task live in their own
    encounter's frame).
    """
    phi_i = basis_i.values(ctx)
    if not own:
        return phi_i, phi_i
    ids, inverse = np.unique(arrays.shape_id[cand], return_inverse=True)
    per_shape = np.stack([basis_i.with_shape(arrays.shapes[i]).values(ctx) if arrays.shapes[i] is not None
                          else phi_i for i in ids])
    return phi_i, per_shape[inverse.ravel()]


def _by_eq17(res, cand, earlier, bank, rec, m_sel, rng, max_cost) -> list[int]:
    """Eq. 17's selection, each kept at a cost of at most max_cost (the paper's rule)."""
    return [int(cand[j]) for j in res.selected if res.cost[j] <= max_cost]


def _every_task(res, cand, earlier, bank, rec, m_sel, rng, max_cost) -> list[int]:
    """Every task in the memory pool (EWC over the whole bank)."""
    return [int(j) for j in cand]


def _same_task(res, cand, earlier, bank, rec, m_sel, rng, max_cost) -> list[int]:
    """The most recent earlier occurrences of this very task (an oracle of task identity)."""
    return [int(j) for j in earlier[-m_sel:]] if m_sel else []


def _draw(pool: np.ndarray, m_sel: int, rng: np.random.Generator) -> list[int]:
    return [int(j) for j in rng.choice(pool, size=min(m_sel, len(pool)), replace=False)] if len(pool) else []


def _random_tasks(res, cand, earlier, bank, rec, m_sel, rng, max_cost) -> list[int]:
    """m_sel tasks of the pool drawn at random (seeded)."""
    return _draw(cand, m_sel, rng)


def _other_kind(res, cand, earlier, bank, rec, m_sel, rng, max_cost) -> list[int]:
    """m_sel tasks drawn at random among those of the other obstacle kind (a wrong recall on purpose)."""
    return _draw(np.array([j for j in cand if bank[j].kind != rec.kind], dtype=int), m_sel, rng)


# method.consolidation: which bank tasks the Eq. 21 penalty pulls toward, in the config's order. Each rule gets
# (Eq. 17's result over cand, cand: the memory pool's indices, earlier: this task's earlier occurrences among
# them, the bank, the task record, m_sel, the rule's random stream, max_cost). `none` is never called: its run is
# built with consolidate=False, so it never selects (a bank, if any, is read for the forgetting metric only).
CONSOLIDATION_RULES = {"selected": _by_eq17, "all": _every_task, "random": _random_tasks, "exact": _same_task,
                       "other": _other_kind, "none": _by_eq17}


def _select(rec: TaskRecord, bank: list[BankTask], arrays: BankArrays, counts: np.ndarray,
            basis: Basis, w_hist: np.ndarray, ctx_rows: np.ndarray, S: OnlineSettings, n: int,
            rng: np.random.Generator):
    """Eq. 17-20 over the memory pool after the probe period.

    Returns the consolidation terms, the new counts and the recalled weights (None when nothing is recalled).

    ctx_rows are the states the value terms are averaged over: the S.states recent probe states (paper) or the
    predicted encounter states (calibrated, which also values each candidate with its own obstacle's barrier and
    floors the covariances). The tasks consolidated follow S.rule (see `CONSOLIDATION_RULES`); Eq. 17 is evaluated in
    every case, so its costs are on record.
    """
    t0 = time.perf_counter()
    mu_i, cov_i = fit_gaussian(w_hist)
    ctx = Context.unstack(ctx_rows, n)
    cand = np.arange(len(bank)) if S.pool == "all" else np.flatnonzero(arrays.online == (S.pool == "online"))
    if not len(cand):  # nothing in the memory pool yet (pool=online before the first task has finished)
        rec.selection_time_s = time.perf_counter() - t0
        return no_consolidation(len(mu_i)), counts, None
    phi_i, phi_j = _candidate_features(basis, ctx, arrays, cand, S.variant == "calibrated")
    # the fairness term's N_i: the count Eq. 19-20 give for the bank's and this run's tasks, or (run) the
    # selections S_j actually counts, this run's: one population, so F_c = (S_j / N)^2 can reach 1
    normaliser = (int(counts.sum()) if S.fairness == "run" else
                  fairness_normaliser(rec.global_index, S.m_sel, literal=S.fairness == "eq19"))
    res = select_tasks(mu_i, cov_i, arrays.mean[cand], arrays.cov[cand], phi_i, phi_j, counts[cand],
                       task_index=rec.global_index, m_sel=S.m_sel, weights=S.weights, cov_floor=S.cov_floor,
                       nodes=S.nodes, js=S.js, normalise=S.normalise, normaliser=normaliser)
    earlier = cand[arrays.online[cand] & (arrays.family[cand] == rec.family)]
    sel = CONSOLIDATION_RULES[S.rule](res, cand, earlier, bank, rec, S.m_sel, rng, S.max_cost)
    rec.selected = [bank[j].name for j in sel]
    rec.selected_kinds = [bank[j].kind for j in sel]
    rec.selection_cost = res.cost[np.searchsorted(cand, sel)].astype(float).tolist() if sel else []
    rec.candidates = [arrays.names[j] for j in cand] if S.pool != "all" else list(arrays.names)
    rec.cost = np.asarray(res.cost, dtype=float)
    rec.terms = {"value_gap": res.value_gap, "js": res.js, "fairness": res.fairness}
    rec.recalled_same = bool(set(earlier.tolist()) & set(sel)) if len(earlier) else None
    start = None
    if sel:
        F, Wj = np.stack([bank[j].fisher for j in sel]), np.stack([bank[j].mean for j in sel])
        cons = consolidation_terms(F, Wj, S.lam)
        # the recalled weights: the Fisher-weighted mean (the minimiser of the Eq. 21 penalty), plain mean where
        # no task has information on a weight
        fs = F.sum(axis=0)
        start = np.where(fs > 0, (F * Wj).sum(axis=0) / np.where(fs > 0, fs, 1.0), Wj.mean(axis=0))
    else:
        cons = no_consolidation(len(mu_i))
    rec.selection_time_s = time.perf_counter() - t0
    return cons, update_counts(counts, np.asarray(sel, dtype=int)), start


def _divergence(st: LoopState, g: Grids, k: int, S: OnlineSettings) -> dict:
    """Where and why the run stopped as diverged (the engines stop after the step that broke a bound)."""
    j = max(k - 1, 0)
    if not np.all(np.isfinite(st.x)):
        cause = "the state is not finite (NaN or Inf)"
    elif not np.all(np.isfinite(st.W)):
        cause = "the critic weights are not finite (NaN or Inf)"
    elif np.max(np.abs(st.W)) > S.diverge_weight:
        i = int(np.argmax(np.abs(st.W)))
        cause = f"the critic weight |W[{i}]| = {abs(st.W[i]):.4g} passed run.diverge_weight = {S.diverge_weight:g}"
    else:
        err = float(np.linalg.norm(st.x - g.X_d[j]))
        cause = f"the tracking error {err:.4g} m passed run.diverge_error = {S.diverge_error:g} m"
    return {"t": float(g.t[j]), "step": int(j), "cause": cause}


def run_online(template: Basis, plant: Plant, reference: Reference, obstacles: list[Obstacle], agent_radius: float,
               x0: np.ndarray, W0: np.ndarray, Wu0: np.ndarray, P: LearningParams, bank: list[BankTask],
               S: OnlineSettings, horizon: float, dt: float, rng: np.random.Generator,
               progress: Callable[[float], None] | None = None) -> OnlineResult:
    """Run the agent through the scenario with lifelong learning (THEORY.md §9-10); never raises on divergence.

    The engine (S.engine) advances the time loop until an event: a task switch (the previous task joins the bank,
    a new window starts), the end of a probe period (selection, Eq. 17-20, and consolidation terms, Eq. 21-22),
    divergence, or the end of a chunk. Events are handled here, in numpy, for both engines.
    """
    g = make_grids(plant, reference, obstacles, P, S, horizon, dt, rng)
    sel_rng = np.random.default_rng(rng.integers(2**32))  # draws of the `random` consolidation rule
    steps, nq, n = len(g.t), len(obstacles), plant.n
    out = Buffers.empty((), steps, n, plant.m, nq, len(W0))
    e_start = np.full(steps, np.nan)
    W_start = floored(W0, P)   # the start as the critic holds it (the first step projects)
    bank = list(bank)
    arrays = BankArrays(bank, len(W0))
    counts = np.zeros(len(bank), dtype=int)
    new_bank: list[BankTask] = []
    tasks: list[TaskRecord] = []
    st = LoopState(np.array(x0, dtype=float), W0.astype(float).copy(), Wu0.astype(float).copy(),
                   cons=no_consolidation(len(W0)), frame=np.eye(n))
    look = plant.barrier_point()
    engine = make_engine(S.engine, template, plant, obstacles, agent_radius, P, S, g, dt, S.consolidate, len(bank))
    compile_s = engine.warmup()
    if S.consolidate and bank and S.js == "table":
        # the JS table (and, for a bank large enough to compile it, the compiled lookup) is built on first use:
        # count it with compilation, not the loop; a selection reads about len(bank) x S.states pairs
        t_w = time.perf_counter()
        js_gaussian_table(np.zeros(len(bank) * S.states), 1.0, 1.0, 2.0)
        compile_s += time.perf_counter() - t_w

    def window(k_end: int, at_most: int | None = None):
        """Weights and context rows of the current task window (rows at <= at_most evenly spaced steps)."""
        idx = np.arange(st.start, k_end)
        if at_most is not None and len(idx) > at_most:
            idx = idx[np.unique(np.linspace(0, len(idx) - 1, at_most).astype(int))]
        rows = Context(out.xs[idx], g.X_d[idx], g.Xd_dot[idx],
                       *look.anchor(g.Z[idx, st.cur], g.Zd[idx, st.cur], g.Zdd[idx, st.cur])).stack()
        return out.Wall[st.start:k_end], rows, idx

    def start_residual(k_end: int, basis: Basis):
        """e_HJB of the initial critic (W0 on its floors) at every step of the window.

        At the run's own states, with the task's basis and the cost's barrier over all obstacles: what the critic
        of `frozen` scores there.
        """
        _, rows, idx = window(k_end)
        ctx = Context.unstack(rows, n)
        h_total = sum(barrier_at(look, ctx.x, look.anchor(g.Z[idx, q], g.Zd[idx, q], g.Zdd[idx, q])[0], ob.shape,
                                 agent_radius, P.barrier)[0] for q, ob in enumerate(obstacles))
        e_start[idx] = e_hjb(W_start, hjb_terms(basis, plant, ctx, P.Q, P.R_inv, g.U_ff[idx], h_total))

    def finish_task(k_end: int):
        nonlocal counts
        rec = tasks[-1]
        rec.end = float(g.t[min(k_end, steps) - 1]) if k_end > 0 else 0.0
        basis = template.with_shape(obstacles[st.cur].shape).with_frame(st.frame)
        if min(k_end, steps) > st.start:
            start_residual(min(k_end, steps), basis)
        # the task's probe states: evenly spaced over its window, as many as an offline task keeps
        w_hist, rows, idx = window(k_end, S.probe_states)
        if len(w_hist) < 2:
            return
        _, cov = fit_gaussian(w_hist[-max(2, int(S.window / dt)):])
        ctx = Context.unstack(rows, n)
        h = barrier_at(look, ctx.x, ctx.z, basis.shape, agent_radius, P.barrier)[0]
        # the task is remembered by its final weights; its Fisher diagonal is taken there
        W_end = st.W.copy()
        fisher = fisher_diagonal(sigma(W_end, hjb_terms(basis, plant, ctx, P.Q, P.R_inv, g.U_ff[idx], h)),
                                 S.fisher_normalised)
        bt = BankTask(f"online{len(new_bank) + 1:02d}", rec.kind, obstacles[st.cur].shape, W_end, cov, fisher,
                      rows, online=True, family=rec.family, frame=st.frame.copy())
        new_bank.append(bt)
        rec.online_name = bt.name
        bank.append(bt)
        arrays.append(bt)
        engine.n_bank = len(bank)
        counts = np.append(counts, 0)

    status, diverged = "complete", None
    chunk_s: list[tuple[float, int]] = []
    k = 0
    t0 = time.perf_counter()
    try:
        while k < steps:
            ts = time.perf_counter()
            k_new, event, cand = engine.advance(k, min(k + S.chunk, steps), st, out)
            if k_new > k:
                chunk_s.append((time.perf_counter() - ts, k_new - k))
            k = k_new
            if event == EVENT_SWITCH:
                if st.cur >= 0:
                    finish_task(k)
                st.cur, st.start, st.selected = cand, k, False
                st.cons = no_consolidation(len(W0))
                if S.frame == "encounter":
                    st.frame[:] = encounter_frame(g.Xd_dot[k], g.Zd[k, cand], n, plant.position,
                                                   plant.velocity)
                tasks.append(TaskRecord(obstacles[cand].name, obstacles[cand].kind, float(g.t[k]),
                                        global_index=len(bank) + 1, family=obstacles[cand].family))
                if S.reset_per_task:
                    st.W[:], st.Wu[:] = W0, Wu0
            elif event == EVENT_SELECT:
                w_hist, rows, _ = window(k, S.states)
                if S.variant == "calibrated":
                    rows = _encounter_rows(g, k, st.cur, S, dt, look)
                basis = template.with_shape(obstacles[st.cur].shape).with_frame(st.frame)
                st.cons, counts, start = _select(tasks[-1], bank, arrays, counts, basis, w_hist, rows, S, n,
                                                 sel_rng)
                if start is not None and S.recall != "pull":
                    st.W[:] = floored(start, P)
                    if S.recall == "start":
                        st.cons = no_consolidation(len(W0))
                st.selected = True
            elif event == EVENT_DIVERGED:
                status = "diverged"
                diverged = _divergence(st, g, k, S)
                break
            if progress:
                progress(k / steps)
    except KeyboardInterrupt:
        status = "interrupted"
    loop_s = time.perf_counter() - t0
    done = k
    if tasks:
        finish_task(done)
    sl = slice(0, max(done, 1))
    rec_idx = np.arange(0, max(done, 1), S.record_every)
    step_s = np.concatenate([np.full(c, s / c) for s, c in chunk_s]) if chunk_s else np.zeros(1)
    return OnlineResult(g.t[sl], out.xs[sl], g.X_d[sl], out.us[sl], out.ehjb[sl], out.bq[sl], out.cq[sl], g.Z[sl],
                        g.t[rec_idx], out.Wall[rec_idx], tasks, new_bank, status, step_s, loop_s, compile_s,
                        engine.name, out.infeasible[sl], st.W.copy(), g.U_ff[sl], e_start[sl], diverged)
