"""The actor-critic step (Eq. 14-16, 21-22, 25-28) and the loops that run it: batched training episodes and the
online lifelong run with task detection, selection and consolidation (SPEC §5)."""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

from .actor import actor_control, actor_step, fit_actor, saturate
from .barrier import barrier
from .basis import Basis, Context
from .build import LearningParams
from .consolidation import (
    ConsolidationTerms,
    consolidated_step,
    consolidation_terms,
    fisher_diagonal,
    fit_gaussian,
    no_consolidation,
)
from .critic import critic_gradient, greedy_control, hjb_terms, project_floors, sigma
from .obstacles import Obstacle, clearance
from .plants import Plant, feedforward, integrate
from .reference import Reference
from .selection import SelectionWeights, select_tasks, update_counts

__all__ = ["StepOut", "learn_step", "fit_initial_actor", "EpisodeResult", "run_episodes", "BankTask",
           "OnlineSettings", "TaskRecord", "OnlineResult", "run_online"]


@dataclass(frozen=True)
class StepOut:
    W: np.ndarray
    Wu: np.ndarray
    u_hat: np.ndarray
    e_hjb: np.ndarray


def total_barrier(p: np.ndarray, zs: np.ndarray, obstacles, agent_radius: float, params) -> np.ndarray:
    """h = sum_q h_q(p - z_q) over every obstacle (the running cost's barrier term)."""
    h = 0.0
    for q, ob in enumerate(obstacles):
        h = h + barrier(p - zs[..., q, :], ob.shape, agent_radius, params)[0]
    return h


def reference_feedforward(plant: Plant, reference: Reference, t: np.ndarray, P: LearningParams) -> np.ndarray:
    """u_ff along the reference at the times t (zeros when controller feedforward is off): (T, m)."""
    if not P.feedforward:
        return np.zeros(np.shape(t) + (plant.m,))
    return feedforward(plant, reference.position(t), reference.velocity(t))


def learn_step(basis: Basis, plant: Plant, ctx: Context, u_ff, h_total, W, Wu, P: LearningParams,
               cons: ConsolidationTerms, dt: float, rng: np.random.Generator | None = None, hb=None) -> StepOut:
    """One step of the critic (Eq. 16 with consolidation, Eq. 22) and the actor (Eq. 28); returns the control.

    u_ff is the feedforward at x_d (it depends on time only, so callers precompute it along the reference);
    hb the task barrier (h, dh/dp) if the caller has evaluated it.
    """
    terms = hjb_terms(basis, plant, ctx, P.Q, P.R_inv, u_ff, h_total, hb)
    grad, e = critic_gradient(W, terms, P.norm_power)
    if P.extrapolation and rng is not None:
        grad = (grad + P.extrapolation * _extrapolated_gradient(basis, plant, ctx, W, P, rng)) / (1 + P.extrapolation)
    W_new = project_floors(consolidated_step(W, grad, cons, P.critic_rate, dt, P.semi_implicit), P.floor_idx, P.floors)
    phi_u = basis.actor_features(ctx, hb)
    u_greedy = greedy_control(W, terms, P.R_inv)
    Wu_new = actor_step(Wu, phi_u, u_greedy, P.actor_rate, dt)
    u_hat = saturate(actor_control(Wu, phi_u), P.u_max)
    return StepOut(W_new, Wu_new, u_ff + u_hat, e)


def _extrapolated_gradient(basis, plant, ctx: Context, W, P: LearningParams, rng) -> np.ndarray:
    """Mean normalised gradient at states sampled around the current one (Bellman-error extrapolation)."""
    K = P.extrapolation
    shp = (K,) + ctx.x.shape
    de = rng.normal(0.0, P.spread_error, shp)
    dp = rng.normal(0.0, P.spread_position, shp)
    x_d = ctx.x_d + dp
    ext = Context(ctx.x + dp + de, x_d, np.broadcast_to(ctx.xd_dot, shp), np.broadcast_to(ctx.z, shp),
                  np.broadcast_to(ctx.z_dot, shp))
    u_ff = feedforward(plant, ext.x_d, ext.xd_dot) if P.feedforward else np.zeros(shp[:-1] + (plant.m,))
    h = (barrier(ext.x[..., list(plant.position)] - ext.z, basis.shape, basis.agent_radius, P.barrier)[0]
         if basis.shape is not None else 0.0)
    grad, _ = critic_gradient(W, hjb_terms(basis, plant, ext, P.Q, P.R_inv, u_ff, h), P.norm_power)
    return grad.mean(axis=0)


def fit_initial_actor(basis: Basis, plant: Plant, W: np.ndarray, ctx: Context, P: LearningParams) -> np.ndarray:
    """W_u fitted by least squares to the critic's greedy control on sample contexts (the actor's start)."""
    u_ff = np.zeros(ctx.x.shape[:-1] + (plant.m,))
    terms = hjb_terms(basis, plant, ctx, P.Q, P.R_inv, u_ff, 0.0)
    return fit_actor(basis.actor_features(ctx), greedy_control(W, terms, P.R_inv))


def sample_contexts(reference: Reference, obstacle: Obstacle | None, times: np.ndarray, errors: np.ndarray,
                    z_far: float = 1e3) -> Context:
    """Contexts at the given times with x = x_d + error (an absent obstacle is parked far away)."""
    x_d = reference.position(times)
    xd_dot = reference.velocity(times)
    if obstacle is None:
        z = np.full(times.shape + (2,), z_far)
        z_dot = np.zeros_like(z)
    else:
        z, z_dot = obstacle.motion.position_at(times), obstacle.motion.velocity_at(times)
    return Context(x_d + errors, x_d, xd_dot, z, z_dot)


# --------------------------------------------------------------------------- batched training episodes
@dataclass(frozen=True)
class EpisodeResult:
    """Outcome of B batched episodes of one task."""

    W: np.ndarray               # (B, d) final critic weights: the task's weight samples
    Wu: np.ndarray              # (B, p, m) final actor weights
    checkpoints: np.ndarray     # (C,) times of the residual record
    residual: np.ndarray        # (C,) E = 1/2 mean over episodes of e_HJB^2
    stop: str                   # "threshold" or "cap"
    probe: Context              # (K, ...) contexts visited, for the Fisher diagonal and forgetting
    min_clearance: np.ndarray   # (B,)
    collisions: np.ndarray      # (B,) steps in contact


def run_episodes(basis: Basis, plant: Plant, reference: Reference, obstacles: list[Obstacle], agent_radius: float,
                 x0: np.ndarray, W0: np.ndarray, Wu0: np.ndarray, P: LearningParams, horizon: float, dt: float,
                 threshold: float, probe_states: int, rng: np.random.Generator,
                 progress: Callable[[float], None] | None = None) -> EpisodeResult:
    """Run the online law over B episodes at once; obstacles[b] is episode b's randomised obstacle (SPEC §4)."""
    B = len(obstacles)
    steps = int(round(horizon / dt))
    W = np.broadcast_to(W0, (B, len(W0))).copy()
    Wu = np.broadcast_to(Wu0, (B,) + Wu0.shape).copy()
    x = np.array(x0, dtype=float)
    shape = obstacles[0].shape
    every = max(1, steps // 100)
    keep = np.unique(np.linspace(0, steps - 1, max(1, -(-probe_states // B))).astype(int))
    checkpoints, residual, probes = [], [], []
    min_clear = np.full(B, np.inf)
    collisions = np.zeros(B, dtype=int)
    stop = "cap"
    none = no_consolidation(len(W0))
    pos = list(plant.position)
    U_ff = reference_feedforward(plant, reference, np.arange(steps) * dt, P)
    for k in range(steps):
        t = k * dt
        z = np.stack([ob.motion.position_at(t) for ob in obstacles])
        z_dot = np.stack([ob.motion.velocity_at(t) for ob in obstacles])
        x_d = np.broadcast_to(reference.position(t), x.shape)
        xd_dot = np.broadcast_to(reference.velocity(t), x.shape)
        ctx = Context(x, x_d, xd_dot, z, z_dot)
        p = x[..., pos]
        h, dh, _ = barrier(p - z, shape, agent_radius, P.barrier)
        out = learn_step(basis, plant, ctx, U_ff[k], h, W, Wu, P, none, dt, rng, (h, dh) if basis.has_barrier else None)
        c = clearance(p, z, shape, agent_radius)
        min_clear = np.minimum(min_clear, c)
        collisions += c < 0
        if k in keep:
            probes.append(ctx)
        if k % every == 0 or k == steps - 1:
            E = 0.5 * float(np.mean(out.e_hjb**2))
            checkpoints.append(t)
            residual.append(E)
            if progress:
                progress((k + 1) / steps)
            if E < threshold:
                stop = "threshold"
        W, Wu = out.W, out.Wu
        x = integrate(plant, x, out.u_hat, dt)
        if not (np.all(np.isfinite(x)) and np.all(np.isfinite(W))):
            raise FloatingPointError(f"training episodes diverged at t = {t:.3f} s")
        if stop == "threshold":
            break
    probe = Context(*(np.concatenate([getattr(p, f) for p in probes])[:probe_states]
                      for f in ("x", "x_d", "xd_dot", "z", "z_dot")))
    return EpisodeResult(W, Wu, np.asarray(checkpoints), np.asarray(residual), stop, probe, min_clear, collisions)


# --------------------------------------------------------------------------- online lifelong run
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


@dataclass(frozen=True)
class OnlineSettings:
    """Task switching, selection and consolidation settings of an online run."""

    consolidate: bool = True
    lam: float = 0.1
    m_sel: int = 2
    reset_per_task: bool = False
    switch: str = "proximity"
    hysteresis: float = 0.3
    schedule: tuple = ()
    probe: float = 0.5
    window: float = 2.0
    weights: SelectionWeights = SelectionWeights()
    cov_floor: float = 0.0
    nodes: int = 32
    states: int = 50
    record_every: int = 10
    diverge_error: float = 1e3


@dataclass
class TaskRecord:
    """One task window of an online run."""

    obstacle: str
    kind: str
    start: float
    global_index: int
    end: float = float("nan")
    selected: list = field(default_factory=list)
    selection_cost: list = field(default_factory=list)
    candidates: list = field(default_factory=list)
    cost: list = field(default_factory=list)
    terms: dict = field(default_factory=dict)
    selection_time_s: float = 0.0


@dataclass(frozen=True)
class OnlineResult:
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
    step_s: np.ndarray         # wall seconds per step
    loop_s: float


def _running_distribution(samples: np.ndarray):
    mean, cov = fit_gaussian(samples)
    return mean, cov


def _evenly(items: list, count: int) -> np.ndarray:
    idx = np.unique(np.linspace(0, len(items) - 1, min(count, len(items))).astype(int))
    return np.asarray([items[i] for i in idx])


def _select(rec: TaskRecord, bank: list[BankTask], counts: np.ndarray, basis: Basis, w_hist, ctx_hist,
            S: OnlineSettings, n: int):
    """Eq. 17-20 over the bank after the probe period; returns the consolidation terms and the new counts."""
    t0 = time.perf_counter()
    mu_i, cov_i = _running_distribution(np.asarray(w_hist))
    ctx = Context.unstack(_evenly(ctx_hist, S.states), n)
    phi_i = basis.features(ctx)[0]
    mu_j = np.stack([b.mean for b in bank])
    cov_j = np.stack([b.cov for b in bank])
    res = select_tasks(mu_i, cov_i, mu_j, cov_j, phi_i, phi_i, counts, task_index=rec.global_index,
                       m_sel=S.m_sel, weights=S.weights, cov_floor=S.cov_floor, nodes=S.nodes)
    sel = [int(j) for j in res.selected]
    rec.selected = [bank[j].name for j in sel]
    rec.selection_cost = [float(res.cost[j]) for j in sel]
    rec.candidates = [b.name for b in bank]
    rec.cost = [float(c) for c in res.cost]
    rec.terms = {"value_gap": res.value_gap.tolist(), "js": res.js.tolist(), "fairness": res.fairness.tolist()}
    cons = consolidation_terms(np.stack([bank[j].fisher for j in sel]), np.stack([bank[j].mean for j in sel]), S.lam)
    rec.selection_time_s = time.perf_counter() - t0
    return cons, update_counts(counts, res.selected)


def run_online(template: Basis, plant: Plant, reference: Reference, obstacles: list[Obstacle], agent_radius: float,
               x0: np.ndarray, W0: np.ndarray, Wu0: np.ndarray, P: LearningParams, bank: list[BankTask],
               S: OnlineSettings, horizon: float, dt: float, rng: np.random.Generator,
               progress: Callable[[float], None] | None = None) -> OnlineResult:
    """Run the agent through the scenario with lifelong learning (SPEC §5); never raises on divergence."""
    steps = int(round(horizon / dt)) + 1
    t = np.arange(steps) * dt
    nq = len(obstacles)
    Z = np.stack([ob.motion.position_at(t) for ob in obstacles], axis=1)       # (T, Q, 2)
    Zd = np.stack([ob.motion.velocity_at(t) for ob in obstacles], axis=1)
    X_d, Xd_dot = reference.position(t), reference.velocity(t)
    U_ff = reference_feedforward(plant, reference, t, P)
    n = plant.n
    pos = list(plant.position)
    xs = np.full((steps, n), np.nan)
    us = np.full((steps, plant.m), np.nan)
    ehjb = np.full(steps, np.nan)
    bq = np.full((steps, nq), np.nan)
    cq = np.full((steps, nq), np.nan)
    step_s = np.zeros(steps)
    crit_t, crit_w = [], []
    bank = list(bank)
    counts = np.zeros(len(bank), dtype=int)
    new_bank: list[BankTask] = []
    tasks: list[TaskRecord] = []
    x = np.array(x0, dtype=float)
    W, Wu = W0.copy(), Wu0.copy()
    cons = no_consolidation(len(W0))
    current = -1
    task_start_k = 0
    w_hist: list[np.ndarray] = []
    ctx_hist: list[np.ndarray] = []
    selected_done = False
    status = "complete"
    names = [ob.name for ob in obstacles]
    schedule = sorted((float(a), names.index(b)) for a, b in S.schedule) if S.switch == "schedule" else []
    basis = template.with_shape(obstacles[0].shape)

    def finish_task(k_end: int):
        nonlocal counts
        rec = tasks[-1]
        rec.end = float(t[min(k_end, steps - 1)])
        if len(w_hist) < 2:
            return
        win = max(2, int(S.window / dt))
        mean, cov = _running_distribution(np.asarray(w_hist[-win:]))
        rows = np.asarray(ctx_hist)
        ctx = Context.unstack(rows, n)
        u_ff = feedforward(plant, ctx.x_d, ctx.xd_dot) if P.feedforward else np.zeros(ctx.x.shape[:-1] + (plant.m,))
        h = barrier(ctx.x[..., pos] - ctx.z, basis.shape, agent_radius, P.barrier)[0]
        fisher = fisher_diagonal(sigma(mean, hjb_terms(basis, plant, ctx, P.Q, P.R_inv, u_ff, h)))
        bt = BankTask(f"online{len(new_bank) + 1:02d}", rec.kind, obstacles[current].shape, W.copy(), cov, fisher,
                      rows, online=True)
        new_bank.append(bt)
        bank.append(bt)
        counts = np.append(counts, 0)

    t0 = time.perf_counter()
    try:
        for k in range(steps):
            ts = time.perf_counter()
            p = x[pos]
            c_all = np.array([clearance(p, Z[k, q], obstacles[q].shape, agent_radius) for q in range(nq)])
            # ---- task detection
            if S.switch == "proximity":
                cand = int(np.argmin(c_all))
                switch = current < 0 or (cand != current and c_all[cand] < c_all[current] - S.hysteresis)
            else:
                due = [q for (ta, q) in schedule if ta <= t[k]]
                cand = due[-1] if due else 0
                switch = current < 0 or cand != current
            if switch:
                if current >= 0:
                    finish_task(k)
                current = cand
                basis = template.with_shape(obstacles[current].shape)
                tasks.append(TaskRecord(names[current], obstacles[current].kind, float(t[k]),
                                        global_index=len(bank) + 1))
                task_start_k = k
                w_hist, ctx_hist = [], []
                selected_done = False
                cons = no_consolidation(len(W))
                if S.reset_per_task:
                    W, Wu = W0.copy(), Wu0.copy()
            ctx = Context(x, X_d[k], Xd_dot[k], Z[k, current], Zd[k, current])
            # ---- selection at the end of the probe period
            if (S.consolidate and not selected_done and bank and (k - task_start_k) * dt >= S.probe
                    and len(w_hist) >= 2):
                cons, counts = _select(tasks[-1], bank, counts, basis, w_hist, ctx_hist, S, n)
                selected_done = True
            hq = [barrier(p - Z[k, q], obstacles[q].shape, agent_radius, P.barrier) for q in range(nq)]
            h_tot = sum(hh[0] for hh in hq)
            hb = hq[current][:2] if basis.has_barrier else None
            out = learn_step(basis, plant, ctx, U_ff[k], h_tot, W, Wu, P, cons, dt, rng, hb)
            xs[k], us[k], ehjb[k] = x, out.u_hat, out.e_hjb
            cq[k] = c_all
            bq[k] = [hh[2] for hh in hq]
            if k % S.record_every == 0:
                crit_t.append(t[k])
                crit_w.append(W.copy())
            w_hist.append(W.copy())
            ctx_hist.append(ctx.stack())
            W, Wu = out.W, out.Wu
            if k < steps - 1:
                x = integrate(plant, x, out.u_hat, dt)
            step_s[k] = time.perf_counter() - ts
            if not (np.all(np.isfinite(x)) and np.all(np.isfinite(W))) or np.linalg.norm(x - X_d[k]) > S.diverge_error:
                status = "diverged"
                break
            if progress and k % 500 == 0:
                progress(k / (steps - 1))
    except KeyboardInterrupt:
        status = "interrupted"
    last = int(np.max(np.flatnonzero(np.isfinite(ehjb)), initial=0))
    if tasks:
        finish_task(last)
    loop_s = time.perf_counter() - t0
    sl = slice(0, last + 1)
    return OnlineResult(t[sl], xs[sl], X_d[sl], us[sl], ehjb[sl], bq[sl], cq[sl], Z[sl], np.asarray(crit_t),
                        np.asarray(crit_w), tasks, new_bank, status, step_s[sl], loop_s)
