"""Offline training of one task (paper §IV first part, THEORY.md §8).

By batched episodes of the online law, Gauss-Newton on the HJB residual (Eq. 15), or the paper-literal gradient
law (Eq. 16) over samples.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, replace

import numpy as np
from scipy.optimize import least_squares

from alsl_cli.engine.episodes import run_episodes
from alsl_cli.engine.step import desired_states, fit_initial_actor, sample_contexts
from alsl_cli.model.barrier import barrier_at
from alsl_cli.model.basis import Basis, Context
from alsl_cli.model.critic import critic_gradient, e_hjb, hjb_terms, sigma
from alsl_cli.model.obstacles import Obstacle, perturbed
from alsl_cli.model.params import LearningParams
from alsl_cli.model.plants import Plant, feedforward
from alsl_cli.model.reference import Reference

__all__ = ["TrainResult", "randomised_obstacles", "train_episodes", "train_batch", "episode_costs"]


@dataclass(frozen=True)
class TrainResult:
    """A trained task: its weights, weight samples, actor, residual history and probe contexts."""

    W: np.ndarray              # (d,)
    samples: np.ndarray        # (B, d)
    Wu: np.ndarray             # (p, m)
    residual: np.ndarray       # (iterations,) E = 1/2 mean e_HJB^2
    stop: str                  # "threshold" | "cap" | "converged" | "interrupted" | "diverged"
    probe: Context
    diagnostics: dict
    t_end: float | None = None     # episodes: the time reached (the task horizon unless stopped)
    diverged: str | None = None    # with stop "diverged": which episode, when and why


def randomised_obstacles(ob: Obstacle, B: int, rnd, rng: np.random.Generator) -> list[Obstacle]:
    """B copies of the task obstacle with randomised speed, phase and position (seeded)."""
    return [perturbed(ob, rng, rnd.position_jitter, rnd.speed_scale, rnd.phase) for _ in range(B)]


def train_episodes(basis: Basis, plant: Plant, reference: Reference, obstacle: Obstacle, agent_radius: float,
                   W0: np.ndarray, P: LearningParams, horizon: float, dt: float, B: int, rnd, threshold: float,
                   probe_states: int, rng: np.random.Generator, progress: Callable[[float], None] | None = None,
                   engine: str = "numba", sensed_first: bool = True) -> TrainResult:
    """The online actor-critic law over B randomised episodes at once; final weights are the samples.

    `sensed_first`: the threshold stops training only once every episode has sensed its obstacle (see
    `run_episodes`).
    """
    obstacles = randomised_obstacles(obstacle, B, rnd, rng)
    x0 = desired_states(plant, reference, 0.0)[0] + rng.normal(0.0, rnd.initial_error, (B, plant.n))
    ctx = sample_contexts(reference, obstacle, np.linspace(0, horizon, 200), rng.uniform(-1.5, 1.5, (200, plant.n)),
                          plant=plant)
    Wu0 = fit_initial_actor(basis, plant, W0, ctx, P)
    ep = run_episodes(basis, plant, reference, obstacles, agent_radius, x0, W0, Wu0, P, horizon, dt, threshold,
                      probe_states, rng, progress, engine, sensed_first)
    diag = {"min_clearance": ep.min_clearance, "collisions": ep.collisions, "checkpoints": ep.checkpoints}
    return TrainResult(ep.W.mean(axis=0), ep.W, ep.Wu.mean(axis=0), ep.residual, ep.stop, ep.probe, diag,
                       ep.t_end, ep.diverged)


def episode_costs(basis: Basis, plant: Plant, reference: Reference, obstacle: Obstacle, agent_radius: float,
                  critics: dict, W0: np.ndarray, P: LearningParams, horizon: float, dt: float, B: int, rnd,
                  seed: int, engine: str = "numba") -> dict:
    """The frozen-weight test (issue 4, THEORY.md §8): the cost integral of e^T Q e + u_hat^T R u_hat per episode.

    Each named critic is frozen (its actor fitted to it, then learning as online), and Eq. 16 learns from W0
    (`learning`), over the same B randomised episodes of the task (paired: one seeded draw for all).
    """
    rng = np.random.default_rng([seed, 0xF0])
    obstacles = randomised_obstacles(obstacle, B, rnd, rng)
    x0 = desired_states(plant, reference, 0.0)[0] + rng.normal(0.0, rnd.initial_error, (B, plant.n))
    ctx = sample_contexts(reference, obstacle, np.linspace(0, horizon, 200), rng.uniform(-1.5, 1.5, (200, plant.n)),
                          plant=plant)
    runs = {**{name: (W, replace(P, critic_rate=0.0)) for name, W in critics.items()}, "learning": (W0, P)}
    out = {}
    for name, (W, Pk) in runs.items():
        ep = run_episodes(basis, plant, reference, obstacles, agent_radius, x0, W, fit_initial_actor(basis, plant, W, ctx, Pk),
                          Pk, horizon, dt, 0.0, 1, np.random.default_rng([seed, 0xF1]), engine=engine)
        if ep.stop == "interrupted":
            raise KeyboardInterrupt
        out[name] = ep.cost if ep.stop != "diverged" else np.full(B, np.inf)   # a diverged critic: unbounded cost
    return out


def _terms(basis, plant, P, ctx, obstacle, agent_radius):
    u_ff = feedforward(plant, ctx.x_d, ctx.xd_dot) if P.feedforward else np.zeros(ctx.x.shape[:-1] + (plant.m,))
    # the barrier sees the plant's barrier point, as the basis does
    h = 0.0 if obstacle is None else barrier_at(plant.barrier_point(), ctx.x, ctx.z, obstacle.shape, agent_radius,
                                                P.barrier)[0]
    return hjb_terms(basis, plant, ctx, P.Q, P.R_inv, u_ff, h)


def _take(terms, idx):
    return type(terms)(*(a[idx] for a in (terms.r0, terms.s0, terms.gphi, terms.M, terms.phi)))


def train_batch(method: str, basis: Basis, plant: Plant, reference: Reference, obstacle: Obstacle | None,
                agent_radius: float, W0: np.ndarray, P: LearningParams, horizon: float, states: int, B: int,
                low, high, rate: float, threshold: float, max_iterations: int, probe_states: int,
                rng: np.random.Generator, restarts: int = 20) -> TrainResult:
    """Fit W to E = 1/2 sum_k e_HJB(xi_k)^2 over sampled states (Eq. 15); B bootstrap resamples give the samples.

    The fit is by Gauss-Newton (`gauss_newton`) or by the normalised gradient law of Eq. 16 (`gradient`).
    """
    times = rng.uniform(0.0, horizon if np.isfinite(horizon) else 1.0, states)
    err = rng.uniform(low, high, (states, plant.n))
    ctx = sample_contexts(reference, obstacle, times, err, plant=plant)
    terms = _terms(basis, plant, P, ctx, obstacle, agent_radius)

    def fit(idx, start=W0):
        sub = _take(terms, idx)
        history = []
        if method == "gauss_newton":
            def fun(W):
                r = e_hjb(W, sub)
                history.append(0.5 * float(np.mean(r * r)))
                return r
            sol = least_squares(fun, start, jac=lambda W: sigma(W, sub), method="lm", xtol=1e-15, ftol=1e-15,
                                gtol=1e-15, max_nfev=max_iterations)
            W = sol.x
            E = 0.5 * float(np.mean(e_hjb(W, sub) ** 2))
            stop = "threshold" if E < threshold else ("cap" if sol.status == 0 else "converged")
            return W, history, stop
        W = np.array(start, dtype=float)
        stop = "cap"
        for _ in range(max_iterations):
            g, r = critic_gradient(W, sub, P.norm_power)
            history.append(0.5 * float(np.mean(r * r)))
            if history[-1] < threshold:
                stop = "threshold"
                break
            W = W - rate * g.mean(axis=0)
        return W, history, stop

    # a Ctrl-C or SIGTERM keeps the fits finished so far: W0 before the first, then the best fit, then the
    # bootstrap samples done
    W, history, stop, tries, done = np.array(W0, dtype=float), [], "interrupted", 0, []
    try:
        W, history, stop = fit(np.arange(states))
        # HJB residual zeros are not unique (every Riccati root zeroes it for a linear plant; VL2010 has a spurious
        # minimum from W = 0): a value function must be positive away from e = 0, so restart until it is.
        restart_rng = np.random.default_rng(rng.integers(2**32))
        while method == "gauss_newton" and not _positive(W, terms, ctx) and tries < restarts:
            tries += 1
            # widen the search as restarts fail: roots of large plants' Riccati equations lie far from zero
            W1, h1, s1 = fit(np.arange(states), restart_rng.uniform(-3.0, 3.0, W0.shape) * tries)
            history = history + h1
            if _positive(W1, terms, ctx):
                W, stop = W1, s1
        start = W.copy()
        for _ in range(B):
            done.append(fit(rng.integers(0, states, states), start)[0])
    except KeyboardInterrupt:
        stop = "interrupted"
    samples = np.stack(done) if done else np.empty((0, len(W)))
    Wu = fit_initial_actor(basis, plant, W, ctx, P)
    probe = ctx.take(np.arange(min(probe_states, states)))
    return TrainResult(W, samples, Wu, np.asarray(history), stop, probe, {"restarts": tries})


def _positive(W: np.ndarray, terms, ctx: Context) -> bool:
    """V = W^T phi > 0 at every sampled state with a nonzero error (a necessary property of a value function)."""
    away = np.linalg.norm(ctx.e, axis=-1) > 1e-6
    return bool(np.all(terms.phi[away] @ W > 0))
