"""The actor-critic step in numpy (Eq. 14-16, 21-22, 25-28), over any leading batch axes, and what it is fed.

That is the feedforward along the reference, the extrapolation draws, sample contexts and the actor's start.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from alsl_cli.model.actor import actor_control, actor_step, fit_actor, saturate
from alsl_cli.model.barrier import barrier_at
from alsl_cli.model.basis import Basis, Context
from alsl_cli.model.consolidation import ConsolidationTerms, consolidated_step
from alsl_cli.model.critic import critic_gradient, floored, greedy_control, hjb_terms
from alsl_cli.model.obstacles import Obstacle
from alsl_cli.model.params import LearningParams
from alsl_cli.model.plants import Plant, feedforward
from alsl_cli.model.reference import Reference

__all__ = ["StepOut", "desired_states", "lifted_x0", "reference_feedforward", "learn_step", "extrapolation_draws", "fit_initial_actor",
           "sample_contexts"]


@dataclass(frozen=True)
class StepOut:
    """The outcome of one `learn_step`.

    Attributes
    ----------
    W : ndarray, shape (..., d)
        The updated critic weights.
    Wu : ndarray, shape (..., p, m)
        The updated actor weights.
    u_hat : ndarray, shape (..., m)
        The control u_ff + u_hat applied over the step.
    e_hjb : ndarray, shape (...)
        The HJB residual at the state, before the update.
    """

    W: np.ndarray
    Wu: np.ndarray
    u_hat: np.ndarray
    e_hjb: np.ndarray


def desired_states(plant: Plant, reference: Reference, t) -> tuple[np.ndarray, np.ndarray]:
    """The desired state x_d and its derivative x_d' at the times t: the reference lifted by the plant (THEORY.md §1).

    Parameters
    ----------
    plant : Plant
        Its `Plant.lift` maps the position reference to a dynamically consistent desired state.
    reference : Reference
        The position reference; one without waypoints (a validation task) holds x_d = 0 in all n states.
    t : float or ndarray
        The times, s.

    Returns
    -------
    x_d, xd_dot : ndarray, shape t.shape + (n,)
    """
    if reference.waypoints is None:
        zero = reference.position(t)
        return zero, np.zeros_like(zero)
    return plant.lift(reference.position(t), reference.velocity(t), reference.acceleration(t))


def lifted_x0(plant: Plant, reference: Reference, x0) -> np.ndarray:
    """A scenario's initial state: a planar position x0 lifted at t = 0, or a full state (n entries) as given.

    The position x0 replaces the lifted reference position: x(0) = lift(x0, p_d'(0), p_d''(0))[0] (THEORY.md §12), so
    the plant starts where the scenario says, moving as the reference does; for the planar UAV that is x0 itself.

    Parameters
    ----------
    plant : Plant
        The plant (`Plant.lift`).
    reference : Reference
        The scenario's position reference.
    x0 : array_like, shape (2,) or (n,)
        A planar position (m) or a full state.

    Returns
    -------
    ndarray, shape (n,)
    """
    x0 = np.asarray(x0, dtype=float)
    if len(x0) == plant.n and (plant.n != len(plant.position) or reference.waypoints is None):
        return x0   # a full state
    return plant.lift(x0, reference.velocity(0.0), reference.acceleration(0.0))[0]


def reference_feedforward(plant: Plant, reference: Reference, t: np.ndarray, P: LearningParams) -> np.ndarray:
    """U_ff along the reference at the times t, shape (T, m) (zeros when controller feedforward is off).

    u_ff = g(x_d)^+ (x_d' - f(x_d)) at the lifted desired state (`desired_states`).
    """
    if not P.feedforward:
        return np.zeros(np.shape(t) + (plant.m,))
    return feedforward(plant, *desired_states(plant, reference, t))


def learn_step(basis: Basis, plant: Plant, ctx: Context, u_ff, h_total, W, Wu, P: LearningParams,
               cons: ConsolidationTerms, dt: float, draws=None, hb=None, ahead=None) -> StepOut:
    """One step of the critic (Eq. 16 with consolidation, Eq. 22) and the actor (Eq. 28); returns the control.

    Parameters
    ----------
    basis, plant : Basis, Plant
        The task's basis (its obstacle shape and frame) and the plant.
    ctx : Context
        The state, reference and task obstacle now, leading batch axes (...).
    u_ff : ndarray, shape (..., m)
        The feedforward at x_d (it depends on time only, so callers precompute it along the reference).
    h_total : float or ndarray, shape (...)
        The sum over obstacles of the barriers h_q (the cost's barrier term).
    W, Wu : ndarray, shapes (..., d), (..., p, m)
        The critic and actor weights.
    P : LearningParams
        Cost, rates, normalisation and floors.
    cons : ConsolidationTerms
        The consolidation pull of Eq. 22.
    dt : float
        The time step, s.
    draws : (ndarray, ndarray), each shape (K, ..., n), optional
        The extrapolation offsets (de, dp) of this step (None: no extrapolation).
    hb : (ndarray, ndarray), optional
        The task barrier (h, dh/dp) if the caller has evaluated it.
    ahead : (Context, ndarray), each with leading (K, ...), optional
        The reference and obstacle at each extrapolation state's later time, the current error carried, and the
        feedforward there (None: the extrapolation states are around now).

    Returns
    -------
    StepOut
    """
    terms = hjb_terms(basis, plant, ctx, P.Q, P.R_inv, u_ff, h_total, hb)
    grad, e = critic_gradient(W, terms, P.norm_power)
    if draws is not None and len(draws[0]):
        K = len(draws[0])
        base, u_base = ahead if ahead is not None else (ctx, u_ff)
        grad = (grad + K * _extrapolated_gradient(basis, plant, base, W, P, u_base, *draws)) / (1 + K)
    W_new = floored(consolidated_step(W, grad, cons, P.critic_rate, dt, P.semi_implicit), P)
    phi_u = basis.actor_features(ctx, hb)
    u_greedy = greedy_control(W, terms, P.R_inv)
    Wu_new = actor_step(Wu, phi_u, u_greedy, P.actor_rate, dt)
    u_hat = saturate(actor_control(Wu, phi_u), P.u_max)
    return StepOut(W_new, Wu_new, u_ff + u_hat, e)


def extrapolation_draws(rng: np.random.Generator, P: LearningParams, shape: tuple, dt: float):
    """The offsets of the extrapolation states: in the error, in the position and in time.

    The error offsets have spread_error, the position offsets spread_position; each state's step offset along the
    reference is uniform over [0, ahead] (drawn only when ahead > 0, so the other draws do not depend on whether
    the option exists).

    Parameters
    ----------
    rng : numpy.random.Generator
        The stream drawn from.
    P : LearningParams
        The spreads and `ahead`, s.
    shape : tuple
        (T, K, ..., n): steps, states per step, batch axes, state dimension.
    dt : float
        The time step, s.

    Returns
    -------
    de, dp : ndarray, shape `shape`
    lead : ndarray of int64, shape (T, K)
    """
    de, dp = rng.normal(0.0, P.spread_error, shape), rng.normal(0.0, P.spread_position, shape)
    lead = (np.round(rng.uniform(0.0, P.ahead, shape[:2]) / dt).astype(np.int64) if P.ahead > 0
            else np.zeros(shape[:2], dtype=np.int64))
    return de, dp, lead


def _extrapolated_gradient(basis, plant, ctx: Context, W, P: LearningParams, u_ff, de, dp) -> np.ndarray:
    """Mean normalised gradient at states sampled around ctx (Bellman-error extrapolation).

    The reference is shifted by dp and the error by de, with ctx's feedforward (ctx: the current context, or one
    per draw).
    """
    shp = de.shape
    zshp = shp[:-1] + (2,)   # the obstacle is planar whatever the plant's n
    ext = Context(ctx.x + dp + de, ctx.x_d + dp, np.broadcast_to(ctx.xd_dot, shp), np.broadcast_to(ctx.z, zshp),
                  np.broadcast_to(ctx.z_dot, zshp))
    u_ff = np.broadcast_to(u_ff, shp[:-1] + (plant.m,))
    h = (barrier_at(plant.barrier_point(), ext.x, ext.z, basis.shape, basis.agent_radius, P.barrier)[0]
         if basis.shape is not None else 0.0)
    grad, _ = critic_gradient(W, hjb_terms(basis, plant, ext, P.Q, P.R_inv, u_ff, h), P.norm_power)
    return grad.mean(axis=0)


def fit_initial_actor(basis: Basis, plant: Plant, W: np.ndarray, ctx: Context, P: LearningParams) -> np.ndarray:
    """W_u fitted by least squares to the critic's greedy control on sample contexts (the actor's start), (p, m)."""
    u_ff = np.zeros(ctx.x.shape[:-1] + (plant.m,))
    terms = hjb_terms(basis, plant, ctx, P.Q, P.R_inv, u_ff, 0.0)
    return fit_actor(basis.actor_features(ctx), greedy_control(W, terms, P.R_inv))


def sample_contexts(reference: Reference, obstacle: Obstacle | None, times: np.ndarray, errors: np.ndarray,
                    z_far: float = 1e3, plant: Plant | None = None) -> Context:
    """Contexts at the given times with x = x_d + error (an absent obstacle is parked z_far away).

    x_d and x_d' are the reference lifted by `plant` (`desired_states`) and z, z' the obstacle's point where the
    plant's barrier looks (`BarrierPoint.anchor`); without a plant, the reference's position and velocity
    themselves and the obstacle's (a plant whose state is its planar position). errors: times.shape + (n,).
    """
    if plant is None:
        x_d, xd_dot = reference.position(times), reference.velocity(times)
    else:
        x_d, xd_dot = desired_states(plant, reference, times)
    if obstacle is None:
        z = np.full(times.shape + (2,), z_far)
        z_dot = np.zeros_like(z)
    else:
        m = obstacle.motion
        z, z_dot = m.position_at(times), m.velocity_at(times)
        if plant is not None:   # the obstacle's point where the plant's barrier looks
            z, z_dot = plant.barrier_point().anchor(z, z_dot, m.acceleration_at(times))
    return Context(x_d + errors, x_d, xd_dot, z, z_dot)
