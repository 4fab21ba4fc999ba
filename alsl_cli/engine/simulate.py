"""The actor-critic step (Eq. 14-16, 21-22, 25-28) and the loops that run it: batched training episodes and the
online lifelong run with task detection, selection and consolidation (SPEC §5)."""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

from alsl_cli.model.actor import actor_control, actor_step, fit_actor, saturate
from alsl_cli.model.barrier import barrier
from alsl_cli.model.basis import Basis, Context, encounter_frame
from alsl_cli.model.consolidation import (
    ConsolidationTerms,
    consolidated_step,
    consolidation_terms,
    fisher_diagonal,
    fit_gaussian,
    no_consolidation,
)
from alsl_cli.model.critic import critic_gradient, greedy_control, hjb_terms, project_floors, sigma
from alsl_cli.model.obstacles import Obstacle, clearance
from alsl_cli.model.params import LearningParams
from alsl_cli.model.plants import Plant, feedforward, integrate
from alsl_cli.model.reference import Reference
from alsl_cli.model.selection import SelectionWeights, js_gaussian_table, select_tasks, update_counts
from alsl_cli.model.shield import cbf_constraints, qp_filter

__all__ = ["StepOut", "reference_feedforward", "learn_step", "extrapolation_draws", "ahead_context",
           "fit_initial_actor",
           "sample_contexts", "EpisodeResult", "run_episodes", "BankTask", "OnlineSettings", "TaskRecord",
           "OnlineResult", "Grids", "LoopState", "Buffers", "NumpyEngine", "NumbaEngine", "make_grids", "run_online"]


@dataclass(frozen=True)
class StepOut:
    W: np.ndarray
    Wu: np.ndarray
    u_hat: np.ndarray
    e_hjb: np.ndarray


def reference_feedforward(plant: Plant, reference: Reference, t: np.ndarray, P: LearningParams) -> np.ndarray:
    """u_ff along the reference at the times t (zeros when controller feedforward is off): (T, m)."""
    if not P.feedforward:
        return np.zeros(np.shape(t) + (plant.m,))
    return feedforward(plant, reference.position(t), reference.velocity(t))


def learn_step(basis: Basis, plant: Plant, ctx: Context, u_ff, h_total, W, Wu, P: LearningParams,
               cons: ConsolidationTerms, dt: float, draws=None, hb=None, ahead=None) -> StepOut:
    """One step of the critic (Eq. 16 with consolidation, Eq. 22) and the actor (Eq. 28); returns the control.

    u_ff is the feedforward at x_d (it depends on time only, so callers precompute it along the reference);
    draws = (de, dp), each (K, ..., n): the extrapolation offsets of this step (None: no extrapolation);
    hb the task barrier (h, dh/dp) if the caller has evaluated it; ahead = (Context, u_ff), each (K, ...): the
    reference and obstacle at each extrapolation state's later time, the current error carried (None: now).
    """
    terms = hjb_terms(basis, plant, ctx, P.Q, P.R_inv, u_ff, h_total, hb)
    grad, e = critic_gradient(W, terms, P.norm_power)
    if draws is not None and len(draws[0]):
        K = len(draws[0])
        base, u_base = ahead if ahead is not None else (ctx, u_ff)
        grad = (grad + K * _extrapolated_gradient(basis, plant, base, W, P, u_base, *draws)) / (1 + K)
    W_new = project_floors(consolidated_step(W, grad, cons, P.critic_rate, dt, P.semi_implicit), P.floor_idx, P.floors)
    phi_u = basis.actor_features(ctx, hb)
    u_greedy = greedy_control(W, terms, P.R_inv)
    Wu_new = actor_step(Wu, phi_u, u_greedy, P.actor_rate, dt)
    u_hat = saturate(actor_control(Wu, phi_u), P.u_max)
    return StepOut(W_new, Wu_new, u_ff + u_hat, e)


def extrapolation_draws(rng: np.random.Generator, P: LearningParams, shape: tuple, dt: float):
    """Offsets in the error (spread_error) and in the position (spread_position) of the extrapolation states, and
    each state's step offset along the reference, uniform over [0, ahead] (drawn only when ahead > 0, so the
    other draws do not depend on whether the option exists)."""
    de, dp = rng.normal(0.0, P.spread_error, shape), rng.normal(0.0, P.spread_position, shape)
    lead = (np.round(rng.uniform(0.0, P.ahead, shape[:2]) / dt).astype(np.int64) if P.ahead > 0
            else np.zeros(shape[:2], dtype=np.int64))
    return de, dp, lead


def ahead_context(g: Grids, k: int, lead: np.ndarray, cur: int, e: np.ndarray) -> tuple[Context, np.ndarray]:
    """Contexts (K, n) of the extrapolation states lead[j] steps on (clipped to the grid), with the error e."""
    kk = np.minimum(k + lead, len(g.t) - 1)
    z, z_dot = (g.Z[kk, cur], g.Zd[kk, cur]) if cur >= 0 else (np.zeros((len(kk), 2)), np.zeros((len(kk), 2)))
    return Context(g.X_d[kk] + e, g.X_d[kk], g.Xd_dot[kk], z, z_dot), g.U_ff[kk]


def _extrapolated_gradient(basis, plant, ctx: Context, W, P: LearningParams, u_ff, de, dp) -> np.ndarray:
    """Mean normalised gradient at states sampled around ctx (Bellman-error extrapolation): the reference
    shifted by dp and the error by de, with ctx's feedforward (ctx: the current context, or one per draw)."""
    shp = de.shape
    ext = Context(ctx.x + dp + de, ctx.x_d + dp, np.broadcast_to(ctx.xd_dot, shp), np.broadcast_to(ctx.z, shp),
                  np.broadcast_to(ctx.z_dot, shp))
    u_ff = np.broadcast_to(u_ff, shp[:-1] + (plant.m,))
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
    stop: str                   # "threshold", "cap", "interrupted" (Ctrl-C, SIGTERM) or "diverged"
    probe: Context              # (K, ...) contexts visited, for the Fisher diagonal and forgetting
    min_clearance: np.ndarray   # (B,)
    collisions: np.ndarray      # (B,) steps in contact
    cost: np.ndarray            # (B,) integral of e^T Q e + u_hat^T R u_hat over the steps run (u_hat = u - u_ff)
    t_end: float = 0.0          # time reached (the last checkpoint)
    diverged: str | None = None  # with stop "diverged": which episode, when and why


def run_episodes(basis: Basis, plant: Plant, reference: Reference, obstacles: list[Obstacle], agent_radius: float,
                 x0: np.ndarray, W0: np.ndarray, Wu0: np.ndarray, P: LearningParams, horizon: float, dt: float,
                 threshold: float, probe_states: int, rng: np.random.Generator,
                 progress: Callable[[float], None] | None = None, engine: str = "numba") -> EpisodeResult:
    """Run the online law over B episodes; obstacles[b] is episode b's randomised obstacle (SPEC §4).

    engine="numpy" steps all episodes at once, vectorised over the batch (the reference); "numba" runs each
    episode through the compiled kernel, checkpoint by checkpoint, so the stop rule sees the same batch residual.
    """
    B = len(obstacles)
    steps = int(round(horizon / dt))
    t = np.arange(steps) * dt
    every = max(1, steps // 100)
    marks = sorted({*range(0, steps, every), steps - 1})
    keep = np.unique(np.linspace(0, steps - 1, max(1, -(-probe_states // B))).astype(int))
    Z = np.stack([ob.motion.position_at(t) for ob in obstacles])            # (B, T, 2)
    Zd = np.stack([ob.motion.velocity_at(t) for ob in obstacles])
    X_d, Xd_dot = reference.position(t), reference.velocity(t)
    U_ff = reference_feedforward(plant, reference, t, P)
    DE, DP, LEAD = extrapolation_draws(rng, P, (steps, P.extrapolation, B, plant.n), dt)
    W = np.broadcast_to(W0, (B, len(W0))).copy()
    Wu = np.broadcast_to(Wu0, (B,) + Wu0.shape).copy()
    x = np.array(x0, dtype=float)
    xs = np.full((B, steps, plant.n), np.nan)
    us = np.full((B, steps, plant.m), np.nan)
    ehjb = np.full((B, steps), np.nan)
    cq = np.full((B, steps), np.nan)
    use_kernel = engine == "numba" and NumbaEngine.supports(plant, basis)
    if use_kernel:
        S = S_TRAIN
        grids = [Grids(t, X_d, Xd_dot, U_ff, Z[b][:, None], Zd[b][:, None], np.ascontiguousarray(DE[:, :, b]),
                       np.ascontiguousarray(DP[:, :, b]), LEAD, np.zeros(steps, dtype=np.int64)) for b in range(B)]
        eng = NumbaEngine(basis, plant, obstacles[:1], agent_radius, P, S, grids[0], dt, False, 0)
        states = [LoopState(x[b].copy(), W[b].copy(), Wu[b].copy(), cur=0, selected=True,
                            cons=no_consolidation(len(W0)), frame=basis.T.copy()) for b in range(B)]
        bufs = [Buffers(xs[b], us[b], ehjb[b], np.empty((steps, 1)), cq[b][:, None],
                        np.empty((steps, len(W0))), np.zeros(steps, dtype=bool)) for b in range(B)]
    else:
        none = no_consolidation(len(W0))
        pos = list(plant.position)
        shape = obstacles[0].shape
    checkpoints, residual = [], []
    stop, k, why = "cap", 0, None
    # the weights at the last finished checkpoint: what a stopped training keeps (episodes advance one by one)
    W_done, Wu_done = W.copy(), Wu.copy()
    try:
        for mark in marks:
            if use_kernel:
                for b in range(B):
                    eng.g = grids[b]
                    k_end, event, _ = eng.advance(k, mark + 1, states[b], bufs[b])
                    if event == EVENT_DIVERGED:
                        why = f"episode {b} at t = {t[k_end - 1]:.3f} s"
                        break
            else:
                for j in range(k, mark + 1):
                    ctx = Context(x, np.broadcast_to(X_d[j], x.shape), np.broadcast_to(Xd_dot[j], x.shape),
                                  Z[:, j], Zd[:, j])
                    p = x[..., pos]
                    h, dh, _ = barrier(p - Z[:, j], shape, agent_radius, P.barrier)
                    draws = (DE[j], DP[j]) if P.extrapolation else None
                    ahead = None
                    if draws is not None and P.ahead > 0:   # (K, B, ...) contexts lead[j] steps on, per episode
                        kk = np.minimum(j + LEAD[j], steps - 1)
                        e = x - X_d[j]
                        ahead = (Context(X_d[kk][:, None] + e,
                                         np.broadcast_to(X_d[kk][:, None], (len(kk),) + x.shape),
                                         np.broadcast_to(Xd_dot[kk][:, None], (len(kk),) + x.shape),
                                         np.swapaxes(Z[:, kk], 0, 1), np.swapaxes(Zd[:, kk], 0, 1)),
                                 np.broadcast_to(U_ff[kk][:, None], (len(kk), B, plant.m)))
                    out = learn_step(basis, plant, ctx, U_ff[j], h, W, Wu, P, none, dt, draws,
                                     (h, dh) if basis.has_barrier else None, ahead)
                    xs[:, j], us[:, j], ehjb[:, j] = x, out.u_hat, out.e_hjb
                    cq[:, j] = clearance(p, Z[:, j], shape, agent_radius)
                    W, Wu = out.W, out.Wu
                    x = integrate(plant, x, out.u_hat, dt)
                    bad = ~(np.all(np.isfinite(x), axis=-1) & np.all(np.abs(W) <= S_TRAIN.diverge_weight, axis=-1))
                    if bad.any():
                        why = f"episode {int(np.argmax(bad))} at t = {t[j]:.3f} s"
                        break
            if why is not None:
                stop = "diverged"
                break
            k = mark + 1
            W_done, Wu_done = (np.stack([s.W for s in states]), np.stack([s.Wu for s in states])) if use_kernel \
                else (W.copy(), Wu.copy())
            E = 0.5 * float(np.mean(ehjb[:, mark] ** 2))
            checkpoints.append(t[mark])
            residual.append(E)
            if progress:
                progress(k / steps)
            if E < threshold:
                stop = "threshold"
                break
    except KeyboardInterrupt:
        stop = "interrupted"
    W, Wu = W_done, Wu_done
    keep = keep[keep < k]
    rows = [np.swapaxes(a, 0, 1).reshape(-1, a.shape[-1]) for a in
            (xs[:, keep], np.broadcast_to(X_d[keep], (B, len(keep), plant.n)),
             np.broadcast_to(Xd_dot[keep], (B, len(keep), plant.n)), Z[:, keep], Zd[:, keep])]
    probe = Context(*(r[:probe_states] for r in rows))
    done = cq[:, :k]
    e, uh = xs[:, :k] - X_d[:k], us[:, :k] - U_ff[:k]
    cost = (np.einsum("btn,nm,btm->b", e, P.Q, e) + np.einsum("bti,ij,btj->b", uh, P.R, uh)) * dt
    return EpisodeResult(W, Wu, np.asarray(checkpoints), np.asarray(residual), stop, probe,
                         done.min(axis=1) if k else np.full(B, np.nan), (done < 0).sum(axis=1), cost,
                         float(t[k - 1]) if k else 0.0, why)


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
    family: str = ""    # occurrences of one task share a family (an offline task is its own)
    frame: np.ndarray | None = None   # (n, n) the frame its weights live in (None: world)


@dataclass(frozen=True)
class OnlineSettings:
    """Task switching, selection and consolidation settings of an online run, and the step engine."""

    consolidate: bool = True
    rule: str = "selected"     # bank tasks consolidated: selected (Eq. 17) | all (EWC) | random | exact | other
    pool: str = "all"          # all | offline (the offline bank only) | online (the run's finished tasks only)
    variant: str = "paper"     # paper | calibrated (SPEC §5)
    ahead: float = 2.0         # calibrated: seconds of reference the predicted encounter states cover
    spread: float = 0.0        # calibrated: metres off the reference the encounter states also sit
    max_cost: float = float("inf")   # a selected task is consolidated only if its J is at most this (relevance gate)
    recall: str = "pull"       # pull (Eq. 22: the EWC term) | start (the critic restarts at the recalled weights) | both
    normalise: bool = False    # calibrated: each Eq. 17 term divided by its spread over the candidates
    frame: str = "world"       # world | encounter: the critic's error monomials in each task's approach frame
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
    js: str = "table"
    states: int = 50
    record_every: int = 10
    diverge_error: float = 1e3
    diverge_weight: float = 1e6   # largest |W_i| of the critic (NaN fails this too)
    controller: str = "learned"  # learned (the actor) | nominal (u = u_ff - K e, SPEC §6)
    nominal_gain: float = 2.0
    shield: bool = False       # pass the control through the CBF-QP filter (cbf_qp, alsl_shielded)
    cbf_gamma: float = 2.0
    cbf_margin: float = 0.1    # metres added to the agent radius in the filter's safe sets
    engine: str = "numba"      # numba (compiled loop) | numpy (the reference implementation)
    chunk: int = 1000          # steps per engine call: the granularity of step timing and Ctrl-C
    probe_states: int = 256    # states a finished online task keeps (its Fisher diagonal is taken over them)


# Training episodes: one task on a schedule, no tracking-error bound (NaN, Inf and the weight bound stop them).
S_TRAIN = OnlineSettings(consolidate=False, switch="schedule", diverge_error=np.inf)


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
    step_s: np.ndarray         # wall seconds per step, one value per engine call (chunk mean)
    loop_s: float              # the time loop alone
    compile_s: float           # compiling (or loading from cache) the numba kernel; 0 for numpy
    engine: str
    infeasible: np.ndarray     # (T,) bool: steps where the CBF-QP filter had no feasible point
    W_final: np.ndarray        # critic weights at the end of the run
    diverged: dict | None = None   # status diverged: {"t", "step", "cause"}


@dataclass(frozen=True)
class Grids:
    """Everything that depends on time only, precomputed once for the whole run."""

    t: np.ndarray
    X_d: np.ndarray
    Xd_dot: np.ndarray
    U_ff: np.ndarray
    Z: np.ndarray        # (T, Q, 2)
    Zd: np.ndarray
    DE: np.ndarray       # (T, K, n) extrapolation offsets in the error
    DP: np.ndarray       # (T, K, n) ... in the position
    lead: np.ndarray     # (T, K) int: ... and in time, steps along the reference (extrapolation.ahead)
    sched: np.ndarray    # (T,) scheduled obstacle index (switch=schedule)


@dataclass
class LoopState:
    """The mutable state the engines advance in place."""

    x: np.ndarray
    W: np.ndarray
    Wu: np.ndarray
    cur: int = -1
    start: int = 0
    selected: bool = False
    cons: ConsolidationTerms | None = None
    frame: np.ndarray | None = None   # (n, n) the current task's frame T (identity: world)


@dataclass(frozen=True)
class Buffers:
    xs: np.ndarray
    us: np.ndarray
    ehjb: np.ndarray
    bq: np.ndarray
    cq: np.ndarray
    Wall: np.ndarray     # critic weights at every step (before the step's update)
    infeasible: np.ndarray   # (T,) bool: the CBF-QP filter had no feasible point (the control passed unfiltered)


class NumpyEngine:
    """The reference step engine: plain numpy, one step at a time, the same events as the compiled kernel."""

    name = "numpy"

    def __init__(self, template, plant, obstacles, agent_radius, P, S, g: Grids, dt, consolidate, n_bank):
        self.template, self.plant, self.obstacles, self.ra, self.P, self.S = template, plant, obstacles, agent_radius, P, S
        self.g, self.dt, self.consolidate, self.n_bank = g, dt, consolidate, n_bank
        self.pos = list(plant.position)
        self.probe_steps = S.probe / dt

    def warmup(self):
        return 0.0

    def advance(self, k0, k_stop, st: LoopState, out: Buffers):
        g, P, S = self.g, self.P, self.S
        steps = len(g.t)
        for k in range(k0, k_stop):
            p = st.x[self.pos]
            c_all = np.array([clearance(p, g.Z[k, q], ob.shape, self.ra) for q, ob in enumerate(self.obstacles)])
            if not self.obstacles:   # tracking only: no tasks
                pass
            elif S.switch == "proximity":
                cand = int(np.argmin(c_all))
                if st.cur < 0 or (cand != st.cur and c_all[cand] < c_all[st.cur] - S.hysteresis):
                    return k, EVENT_SWITCH, cand
            elif g.sched[k] != st.cur:
                return k, EVENT_SWITCH, int(g.sched[k])
            if (self.consolidate and not st.selected and self.n_bank > 0 and k - st.start >= self.probe_steps
                    and k - st.start >= 2):
                return k, EVENT_SELECT, st.cur
            # without a current obstacle (a scenario without obstacles) there is no barrier and z = 0, as in the kernel
            cur = st.cur
            basis = self.template.with_shape(self.obstacles[cur].shape if cur >= 0 else None).with_frame(st.frame)
            z, z_dot = (g.Z[k, cur], g.Zd[k, cur]) if cur >= 0 else (np.zeros(2), np.zeros(2))
            ctx = Context(st.x, g.X_d[k], g.Xd_dot[k], z, z_dot)
            hq = [barrier(p - g.Z[k, q], ob.shape, self.ra, P.barrier) for q, ob in enumerate(self.obstacles)]
            hb = (hq[cur][:2] if cur >= 0 else (0.0, np.zeros(2))) if basis.has_barrier else None
            draws = (g.DE[k], g.DP[k]) if g.DE.shape[1] else None
            ahead = (ahead_context(g, k, g.lead[k], st.cur, st.x - g.X_d[k])
                     if draws is not None and P.ahead > 0 else None)
            res = learn_step(basis, self.plant, ctx, g.U_ff[k], sum(h[0] for h in hq), st.W, st.Wu, P, st.cons,
                             self.dt, draws, hb, ahead)
            u = res.u_hat
            if S.controller == "nominal":
                u = g.U_ff[k] - S.nominal_gain * (st.x - g.X_d[k])
            if S.shield:
                A, c = cbf_constraints(p, g.Z[k], g.Zd[k], [ob.shape for ob in self.obstacles],
                                       self.ra + S.cbf_margin, P.barrier.box_p, self.plant.f(st.x)[self.pos],
                                       self.plant.g(st.x)[self.pos], S.cbf_gamma)
                u, feasible = qp_filter(u, A, c)
                out.infeasible[k] = not feasible
            out.xs[k], out.us[k], out.ehjb[k], out.Wall[k] = st.x, u, res.e_hjb, st.W
            out.cq[k] = c_all
            out.bq[k] = [h[2] for h in hq]
            st.W[:], st.Wu[:] = res.W, res.Wu
            if k < steps - 1:
                st.x[:] = integrate(self.plant, st.x, u, self.dt)
            if (not (np.all(np.isfinite(st.x)) and np.all(np.abs(st.W) <= S.diverge_weight))
                    or np.linalg.norm(st.x - g.X_d[k]) > S.diverge_error):
                return k + 1, EVENT_DIVERGED, st.cur
        return k_stop, EVENT_NONE, st.cur


def _pairs(rows: list) -> np.ndarray:
    """(obstacles, 2) per-obstacle half extents, also for a scenario without obstacles (the kernel wants 2-D)."""
    return np.array(rows, dtype=float).reshape(len(rows), 2)


class NumbaEngine:
    """The compiled engine: `kernel.advance` over the built-in plants and bases."""

    name = "numba"

    def __init__(self, template, plant, obstacles, agent_radius, P, S, g: Grids, dt, consolidate, n_bank):
        from alsl_cli.engine import kernel
        from alsl_cli.model.barrier import safe_set_geometry

        self.kernel = kernel
        self.g, self.S = g, S
        code = type(plant).compiled_code()
        n, m = plant.n, plant.m
        wind = np.asarray(getattr(plant, "wind", np.zeros(n)), dtype=float)
        A = np.asarray(getattr(plant, "A", np.zeros((n, n))), dtype=float)
        B = np.asarray(plant.g(np.zeros(n)), dtype=float) if code in (0, 1) else np.zeros((n, m))
        geo = [safe_set_geometry(ob.shape, agent_radius, P.barrier.box_p) for ob in obstacles]
        b = P.barrier
        self.static = (
            code, wind, A, B, kernel.BASIS_CODES[template.kind], template.exponents.astype(np.int64),
            template.actor_exponents.astype(np.int64), np.asarray(template.position[:2], dtype=np.int64),
            template.kind == "error_barrier",
            np.array([0 if ob.shape.type == "disk" else 1 for ob in obstacles], dtype=np.int64),
            _pairs([h for h, _ in geo]), np.array([sc for _, sc in geo], dtype=float),
            _pairs([ob.shape.half_extent() for ob in obstacles]), float(agent_radius),
            float(b.box_p), float(b.gain), float(b.eps), float(b.sense_on), float(b.sense_off),
            P.Q, P.R_inv, float(P.critic_rate), float(P.actor_rate), float(P.norm_power),
            P.floor_idx.astype(np.int64), P.floors.astype(float), bool(P.semi_implicit), float(P.u_max), float(dt),
            0 if S.switch == "proximity" else 1, float(S.hysteresis), float(S.probe / dt), float(S.diverge_error),
            float(S.diverge_weight),
            int(S.controller == "nominal"), bool(S.shield), float(S.nominal_gain), float(S.cbf_gamma),
            *self._shield_geometry(obstacles, agent_radius + S.cbf_margin, P.barrier.box_p))
        self.consolidate, self.n_bank = consolidate, n_bank
        d = template.d
        self.scratch = kernel.scratch(n, m, d, len(obstacles), template.xi_dim,
                                      len(template.actor_exponents) + (n if template.has_barrier else 0),
                                      len(template.actor_exponents))

    @staticmethod
    def _shield_geometry(obstacles, radius, box_p):
        from alsl_cli.model.barrier import safe_set_geometry

        geo = [safe_set_geometry(ob.shape, radius, box_p) for ob in obstacles]
        return _pairs([h for h, _ in geo]), np.array([sc for _, sc in geo], dtype=float)

    @staticmethod
    def supports(plant, template) -> bool:
        return (isinstance(plant, Plant) and type(plant).compiled_code() is not None
                and template.kind in ("error", "error_barrier", "poly_relpos"))

    def _call(self, k0, k_stop, st: LoopState, out: Buffers):
        g = self.g
        cons = st.cons
        return self.kernel.advance(k0, k_stop, st.x, st.W, st.Wu, st.frame, st.cur, st.start, st.selected, self.consolidate,
                                   self.n_bank, cons.A, cons.c, g.t, g.X_d, g.Xd_dot, g.U_ff, g.Z, g.Zd, g.DE, g.DP,
                                   g.lead,
                                   g.sched, *self.static, out.xs, out.us, out.ehjb, out.bq, out.cq, out.Wall,
                                   out.infeasible,
                                   *self.scratch)

    def warmup(self) -> float:
        """Compile (or load from numba's cache) with a call that runs no step; returns the seconds taken."""
        t0 = time.perf_counter()
        g = self.g
        d = self.static[5].shape[0] + int(self.static[8])
        st = LoopState(np.zeros(g.X_d.shape[1]), np.zeros(d),
                       np.zeros((self.static[6].shape[0] + (g.X_d.shape[1] if self.static[8] else 0), g.U_ff.shape[1])),
                       cur=0, cons=no_consolidation(d), frame=np.eye(g.X_d.shape[1]))
        out = Buffers(*(np.empty((0,) + a.shape[1:]) for a in (g.X_d, g.U_ff, g.t, g.Z[:, :, 0], g.Z[:, :, 0])),
                      np.empty((0, d)), np.zeros(0, dtype=bool))
        self._call(0, 0, st, out)
        return time.perf_counter() - t0

    def advance(self, k0, k_stop, st: LoopState, out: Buffers):
        k, event, cand = self._call(k0, k_stop, st, out)
        return int(k), int(event), int(cand)


EVENT_NONE, EVENT_SWITCH, EVENT_SELECT, EVENT_DIVERGED = 0, 1, 2, 3


class BankArrays:
    """The bank as stacked arrays (means, covariances, names, online flags, families, shape ids), kept beside the
    task list: building them from a large bank at every selection would cost more than the selection."""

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
        self.mean = np.vstack([self.mean, b.mean[None]])
        self.cov = np.concatenate([self.cov, b.cov[None]])
        self.names.append(b.name)
        self.online = np.append(self.online, b.online)
        self.family = np.append(self.family, np.array([b.family], dtype=object))
        self.shape_id = np.append(self.shape_id, self._shape_id(b.shape))


def _encounter_rows(g: Grids, k: int, cur: int, S: OnlineSettings, dt: float) -> np.ndarray:
    """Predicted encounter states (calibrated selection): on the reference over the next S.ahead seconds, the
    current obstacle moving on at its current velocity, and (S.spread > 0) also S.spread off the reference along
    each position axis.

    On the reference e = 0, so every candidate's tracking part of the value vanishes and the terms compare how the
    tasks value this encounter's geometry; with the current error carried along, the world-frame error weights
    (which differ by reference heading, not by obstacle kind) dominated and the box recalled dynamic tasks. The
    offsets let the error weights tell apart candidates of one kind (whose barrier weights sit at their floor).
    """
    n_off = 1 if S.spread <= 0 else 5
    tau = np.linspace(0.0, S.ahead, max(1, S.states // n_off))
    idx = np.minimum(k + np.round(tau / dt).astype(int), len(g.t) - 1)
    z = g.Z[k, cur] + tau[:, None] * g.Zd[k, cur]
    zd = np.broadcast_to(g.Zd[k, cur], z.shape)
    n = g.X_d.shape[1]
    offsets = np.zeros((n_off, n))
    for j in range(1, n_off):  # +-spread along the first two state axes (the planar positions)
        offsets[j, (j - 1) // 2] = S.spread * (1 if j % 2 else -1)
    rows = [Context(g.X_d[idx] + o, g.X_d[idx], g.Xd_dot[idx], z, zd).stack() for o in offsets]
    return np.concatenate(rows)


def _candidate_features(basis_i: Basis, ctx: Context, arrays: BankArrays, cand: np.ndarray,
                        own: bool) -> tuple[np.ndarray, np.ndarray]:
    """phi_i (K, d) of the current task and phi_j of the candidates: shared (K, d), or with own=True each
    candidate's features under its own obstacle's barrier (J, K, d), evaluated once per distinct shape (in the
    current task's frame: the weights of every task live in their own encounter's frame)."""
    phi_i = basis_i.values(ctx)
    if not own:
        return phi_i, phi_i
    ids, inverse = np.unique(arrays.shape_id[cand], return_inverse=True)
    per_shape = np.stack([basis_i.with_shape(arrays.shapes[i]).values(ctx) if arrays.shapes[i] is not None
                          else phi_i for i in ids])
    return phi_i, per_shape[inverse.ravel()]


def _consolidated(rule: str, res, cand: np.ndarray, earlier: np.ndarray, bank: list[BankTask], rec: TaskRecord,
                  m_sel: int, rng: np.random.Generator, max_cost: float = np.inf) -> list[int]:
    """Bank indices consolidated toward under the method's rule (cand: the indices in the memory pool; earlier: the
    earlier occurrences of this task among them; res: Eq. 17 over cand, whose selections are kept only at a cost of
    at most max_cost)."""
    if rule == "all":
        return [int(j) for j in cand]
    if rule == "exact":  # the most recent earlier occurrences of this very task
        return [int(j) for j in earlier[-m_sel:]] if m_sel else []
    if rule in ("random", "other"):
        pool = cand if rule == "random" else np.array([j for j in cand if bank[j].kind != rec.kind], dtype=int)
        return [int(j) for j in rng.choice(pool, size=min(m_sel, len(pool)), replace=False)] if len(pool) else []
    return [int(cand[j]) for j in res.selected if res.cost[j] <= max_cost]


def _select(rec: TaskRecord, bank: list[BankTask], arrays: BankArrays, counts: np.ndarray,
            basis: Basis, w_hist: np.ndarray, ctx_rows: np.ndarray, S: OnlineSettings, n: int,
            rng: np.random.Generator):
    """Eq. 17-20 over the memory pool after the probe period; returns the consolidation terms, the new counts and
    the recalled weights (None when nothing is recalled).

    ctx_rows are the states the value terms are averaged over: the S.states recent probe states (paper) or the
    predicted encounter states (calibrated, which also values each candidate with its own obstacle's barrier and
    floors the covariances). The tasks consolidated follow S.rule (see `_consolidated`); Eq. 17 is evaluated in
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
    res = select_tasks(mu_i, cov_i, arrays.mean[cand], arrays.cov[cand], phi_i, phi_j, counts[cand],
                       task_index=rec.global_index, m_sel=S.m_sel, weights=S.weights, cov_floor=S.cov_floor,
                       nodes=S.nodes, js=S.js, normalise=S.normalise)
    earlier = cand[arrays.online[cand] & (arrays.family[cand] == rec.family)]
    sel = _consolidated(S.rule, res, cand, earlier, bank, rec, S.m_sel, rng, S.max_cost)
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


def make_grids(plant, reference, obstacles, P: LearningParams, S: OnlineSettings, horizon, dt, rng) -> Grids:
    """Precompute the reference, feedforward, obstacle motions, extrapolation draws and schedule on the time grid."""
    steps = int(round(horizon / dt)) + 1
    t = np.arange(steps) * dt
    # (steps, obstacles, 2); a scenario without obstacles (tracking only) has an empty obstacle axis
    Z = np.stack([ob.motion.position_at(t) for ob in obstacles], axis=1) if obstacles else np.zeros((steps, 0, 2))
    Zd = np.stack([ob.motion.velocity_at(t) for ob in obstacles], axis=1) if obstacles else np.zeros((steps, 0, 2))
    DE, DP, lead = extrapolation_draws(rng, P, (steps, P.extrapolation, plant.n), dt)
    sched = np.zeros(steps, dtype=np.int64)
    if S.switch == "schedule":
        names = [ob.name for ob in obstacles]
        for ta, name in sorted((float(a), b) for a, b in S.schedule):
            sched[t >= ta - 1e-12] = names.index(name)
    return Grids(t, reference.position(t), reference.velocity(t), reference_feedforward(plant, reference, t, P),
                 Z, Zd, DE, DP, lead, sched)


def run_online(template: Basis, plant: Plant, reference: Reference, obstacles: list[Obstacle], agent_radius: float,
               x0: np.ndarray, W0: np.ndarray, Wu0: np.ndarray, P: LearningParams, bank: list[BankTask],
               S: OnlineSettings, horizon: float, dt: float, rng: np.random.Generator,
               progress: Callable[[float], None] | None = None) -> OnlineResult:
    """Run the agent through the scenario with lifelong learning (SPEC §5); never raises on divergence.

    The engine (S.engine) advances the time loop until an event: a task switch (the previous task joins the bank,
    a new window starts), the end of a probe period (selection, Eq. 17-20, and consolidation terms, Eq. 21-22),
    divergence, or the end of a chunk. Events are handled here, in numpy, for both engines.
    """
    g = make_grids(plant, reference, obstacles, P, S, horizon, dt, rng)
    sel_rng = np.random.default_rng(rng.integers(2**32))  # draws of the `random` consolidation rule
    steps, nq, n = len(g.t), len(obstacles), plant.n
    out = Buffers(np.full((steps, n), np.nan), np.full((steps, plant.m), np.nan), np.full(steps, np.nan),
                  np.full((steps, nq), np.nan), np.full((steps, nq), np.nan), np.full((steps, len(W0)), np.nan),
                  np.zeros(steps, dtype=bool))
    bank = list(bank)
    arrays = BankArrays(bank, len(W0))
    counts = np.zeros(len(bank), dtype=int)
    new_bank: list[BankTask] = []
    tasks: list[TaskRecord] = []
    st = LoopState(np.array(x0, dtype=float), W0.astype(float).copy(), Wu0.astype(float).copy(),
                   cons=no_consolidation(len(W0)), frame=np.eye(n))
    pos = list(plant.position)
    cls = NumbaEngine if S.engine == "numba" and NumbaEngine.supports(plant, template) else NumpyEngine
    engine = cls(template, plant, obstacles, agent_radius, P, S, g, dt, S.consolidate, len(bank))
    compile_s = engine.warmup()
    if S.consolidate and bank and S.js == "table":
        # the JS table and its compiled lookup are built on first use: count them with compilation, not the loop
        t_w = time.perf_counter()
        js_gaussian_table(0.0, 1.0, 1.0, 2.0)
        compile_s += time.perf_counter() - t_w

    def window(k_end: int, at_most: int | None = None):
        """Weights and context rows of the current task window (rows at <= at_most evenly spaced steps)."""
        idx = np.arange(st.start, k_end)
        if at_most is not None and len(idx) > at_most:
            idx = idx[np.unique(np.linspace(0, len(idx) - 1, at_most).astype(int))]
        rows = Context(out.xs[idx], g.X_d[idx], g.Xd_dot[idx], g.Z[idx, st.cur], g.Zd[idx, st.cur]).stack()
        return out.Wall[st.start:k_end], rows, idx

    def finish_task(k_end: int):
        nonlocal counts
        rec = tasks[-1]
        rec.end = float(g.t[min(k_end, steps) - 1]) if k_end > 0 else 0.0
        # the task's probe states: evenly spaced over its window, as many as an offline task keeps
        w_hist, rows, idx = window(k_end, S.probe_states)
        if len(w_hist) < 2:
            return
        basis = template.with_shape(obstacles[st.cur].shape).with_frame(st.frame)
        _, cov = fit_gaussian(w_hist[-max(2, int(S.window / dt)):])
        ctx = Context.unstack(rows, n)
        h = barrier(ctx.x[..., pos] - ctx.z, basis.shape, agent_radius, P.barrier)[0]
        # the task is remembered by its final weights; its Fisher diagonal is taken there
        W_end = st.W.copy()
        fisher = fisher_diagonal(sigma(W_end, hjb_terms(basis, plant, ctx, P.Q, P.R_inv, g.U_ff[idx], h)))
        bt = BankTask(f"online{len(new_bank) + 1:02d}", rec.kind, obstacles[st.cur].shape, W_end, cov, fisher,
                      rows, online=True, family=rec.family, frame=st.frame.copy())
        new_bank.append(bt)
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
                    st.frame[:] = encounter_frame(g.Xd_dot[k], g.Zd[k, cand], n, plant.position)
                tasks.append(TaskRecord(obstacles[cand].name, obstacles[cand].kind, float(g.t[k]),
                                        global_index=len(bank) + 1, family=obstacles[cand].family))
                if S.reset_per_task:
                    st.W[:], st.Wu[:] = W0, Wu0
            elif event == EVENT_SELECT:
                w_hist, rows, _ = window(k, S.states)
                if S.variant == "calibrated":
                    rows = _encounter_rows(g, k, st.cur, S, dt)
                basis = template.with_shape(obstacles[st.cur].shape).with_frame(st.frame)
                st.cons, counts, start = _select(tasks[-1], bank, arrays, counts, basis, w_hist, rows, S, n,
                                                 sel_rng)
                if start is not None and S.recall != "pull":
                    st.W[:] = project_floors(start, P.floor_idx, P.floors)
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
                        engine.name, out.infeasible[sl], st.W.copy(), diverged)
