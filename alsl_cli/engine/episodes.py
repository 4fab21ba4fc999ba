"""Training episodes (THEORY.md §8): the online law over B episodes of one task at once.

Each episode has its own randomised obstacle; a step engine runs them checkpoint by checkpoint until the batch's
HJB residual is small.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from alsl_cli.engine.numba_engine import make_engine
from alsl_cli.engine.state import EVENT_DIVERGED, S_TRAIN, Buffers, Grids, LoopState
from alsl_cli.engine.step import desired_states, extrapolation_draws, reference_feedforward
from alsl_cli.model.basis import Basis, Context
from alsl_cli.model.consolidation import no_consolidation
from alsl_cli.model.obstacles import Obstacle
from alsl_cli.model.params import LearningParams
from alsl_cli.model.plants import Plant
from alsl_cli.model.reference import Reference

__all__ = ["EpisodeResult", "run_episodes"]


@dataclass(frozen=True)
class EpisodeResult:
    """Outcome of B batched episodes of one task.

    Attributes
    ----------
    W : ndarray, shape (B, d)
        Final critic weights: the task's weight samples.
    Wu : ndarray, shape (B, p, m)
        Final actor weights.
    checkpoints : ndarray, shape (C,)
        Times of the residual record, s.
    residual : ndarray, shape (C,)
        E = 1/2 mean over episodes of e_HJB^2 at each checkpoint.
    stop : str
        "threshold", "cap", "interrupted" (Ctrl-C, SIGTERM) or "diverged".
    probe : Context
        Contexts visited (K, ...), for the Fisher diagonal and forgetting.
    min_clearance : ndarray, shape (B,)
        Each episode's least clearance, m.
    collisions : ndarray, shape (B,)
        Steps in contact.
    cost : ndarray, shape (B,)
        The integral of e^T Q e + u_hat^T R u_hat over the steps run (u_hat = u - u_ff).
    t_end : float
        Time reached (the last checkpoint), s.
    diverged : str or None
        With stop "diverged": which episode, when.
    """

    W: np.ndarray
    Wu: np.ndarray
    checkpoints: np.ndarray
    residual: np.ndarray
    stop: str
    probe: Context
    min_clearance: np.ndarray
    collisions: np.ndarray
    cost: np.ndarray
    t_end: float = 0.0
    diverged: str | None = None


def run_episodes(basis: Basis, plant: Plant, reference: Reference, obstacles: list[Obstacle], agent_radius: float,
                 x0: np.ndarray, W0: np.ndarray, Wu0: np.ndarray, P: LearningParams, horizon: float, dt: float,
                 threshold: float, probe_states: int, rng: np.random.Generator,
                 progress: Callable[[float], None] | None = None, engine: str = "numba",
                 sensed_first: bool = True) -> EpisodeResult:
    """Run the online law over B episodes; obstacles[b] is episode b's randomised obstacle (THEORY.md §8).

    The engine advances the batch from checkpoint to checkpoint (100 over the horizon); at each the batch residual
    E is recorded and the run stops once E < threshold, and (`sensed_first`) every episode has sensed its
    obstacle (its clearance has been below the sensing band's outer edge, `BarrierParams.sense_off`): before
    that the residual of an LQR start is exactly 0 and says nothing about the encounter. engine="numpy" steps all episodes at once, vectorised over
    the batch (the reference); "numba" runs each episode through the compiled kernel.

    Parameters
    ----------
    basis : Basis
        The task's critic basis (its obstacle's shape, its frame).
    plant : Plant
        The plant.
    reference : Reference
        The task's reference.
    obstacles : list of Obstacle
        One per episode (B), all of the task obstacle's shape.
    agent_radius : float
        The agent's radius, m.
    x0 : ndarray, shape (B, n)
        The episodes' initial states.
    W0 : ndarray, shape (d,)
        The initial critic weights.
    Wu0 : ndarray, shape (p, m)
        The initial actor weights.
    P : LearningParams
        Cost, rates, normalisation, floors, barrier, extrapolation.
    horizon, dt : float
        The episodes' length and time step, s.
    threshold : float
        The residual E below which training stops.
    probe_states : int
        How many visited contexts to keep.
    rng : numpy.random.Generator
        The extrapolation draws' stream.
    progress : callable, optional
        Called with the fraction done at each checkpoint.
    engine : str
        "numba" (where the kernel supports the plant) or "numpy".
    sensed_first : bool
        Stop at the threshold only once every episode has sensed its obstacle (False: at any checkpoint).

    Returns
    -------
    EpisodeResult
        With stop "interrupted" or "diverged", the weights of the last finished checkpoint.
    """
    B = len(obstacles)
    steps = int(round(horizon / dt))
    t = np.arange(steps) * dt
    every = max(1, steps // 100)
    marks = sorted({*range(0, steps, every), steps - 1})
    keep = np.unique(np.linspace(0, steps - 1, max(1, -(-probe_states // B))).astype(int))
    Z, Zd, Zdd = (np.stack([getattr(ob.motion, what)(t) for ob in obstacles])     # (B, T, 2) each
                  for what in ("position_at", "velocity_at", "acceleration_at"))
    X_d, Xd_dot = desired_states(plant, reference, t)
    U_ff = reference_feedforward(plant, reference, t, P)
    DE, DP, lead = extrapolation_draws(rng, P, (steps, P.extrapolation, B, plant.n), dt)
    # the grids of a batch: one obstacle per episode, Z (T, 1, B, 2)
    g = Grids(t, X_d, Xd_dot, U_ff, *(np.moveaxis(a, 0, 1)[:, None] for a in (Z, Zd, Zdd)), DE, DP, lead,
              np.zeros(steps, dtype=np.int64))
    eng = make_engine(engine, basis, plant, obstacles[:1], agent_radius, P, S_TRAIN, g, dt, False, 0)
    st = LoopState(np.array(x0, dtype=float), np.broadcast_to(W0, (B, len(W0))).copy(),
                   np.broadcast_to(Wu0, (B,) + Wu0.shape).copy(), cur=0, selected=True,
                   cons=no_consolidation(len(W0)), frame=basis.T.copy())
    out = Buffers.empty((B,), steps, plant.n, plant.m, 1, len(W0))
    checkpoints, residual = [], []
    stop, k, why = "cap", 0, None
    # the weights at the last finished checkpoint: what a stopped training keeps
    W_done, Wu_done = st.W.copy(), st.Wu.copy()
    sensed = np.zeros(B, dtype=bool)
    try:
        for mark in marks:
            k_end, event, which = eng.advance(k, mark + 1, st, out)
            if event == EVENT_DIVERGED:
                why = f"episode {which} at t = {t[k_end - 1]:.3f} s"
                stop = "diverged"
                break
            sensed |= np.any(out.cq[:, k:mark + 1, 0] < P.barrier.sense_off, axis=1)
            k = mark + 1
            W_done, Wu_done = st.W.copy(), st.Wu.copy()
            E = 0.5 * float(np.mean(out.ehjb[:, mark] ** 2))
            checkpoints.append(t[mark])
            residual.append(E)
            if progress:
                progress(k / steps)
            if E < threshold and (sensed.all() or not sensed_first):
                stop = "threshold"
                break
    except KeyboardInterrupt:
        stop = "interrupted"
    keep = keep[keep < k]
    xs, cq = out.xs, out.cq[..., 0]
    rows = [np.swapaxes(a, 0, 1).reshape(-1, a.shape[-1]) for a in
            (xs[:, keep], np.broadcast_to(X_d[keep], (B, len(keep), plant.n)),
             np.broadcast_to(Xd_dot[keep], (B, len(keep), plant.n)),
             *plant.barrier_point().anchor(Z[:, keep], Zd[:, keep], Zdd[:, keep]))]
    probe = Context(*(r[:probe_states] for r in rows))
    done = cq[:, :k]
    e, uh = xs[:, :k] - X_d[:k], out.us[:, :k] - U_ff[:k]
    cost = (np.einsum("btn,nm,btm->b", e, P.Q, e) + np.einsum("bti,ij,btj->b", uh, P.R, uh)) * dt
    return EpisodeResult(W_done, Wu_done, np.asarray(checkpoints), np.asarray(residual), stop, probe,
                         done.min(axis=1) if k else np.full(B, np.nan), (done < 0).sum(axis=1), cost,
                         float(t[k - 1]) if k else 0.0, why)
