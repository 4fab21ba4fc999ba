"""Turn validated config models into the math objects (plants, reference, obstacles, basis, learning settings)."""

from __future__ import annotations

import numpy as np

from alsl_cli.model.barrier import BarrierParams
from alsl_cli.model.basis import Basis, make_basis
from alsl_cli.model.critic import lqr_weights
from alsl_cli.model.obstacles import make_obstacle
from alsl_cli.model.params import LearningParams
from alsl_cli.model.plants import Plant, PlantError, riccati
from alsl_cli.model.reference import Reference
from alsl_cli.pipeline.config import as_matrix
from alsl_cli.pipeline.errors import ConfigError

__all__ = ["make_reference", "make_obstacles", "make_task_basis",
           "learning_params", "initial_critic"]


def make_reference(ref_cfg, n: int) -> Reference:
    """The reference of a scenario's or task's `reference` section (None: hold x_d = 0 in n states)."""
    return Reference(None if ref_cfg is None else np.asarray(ref_cfg.waypoints, float), n)


def make_obstacles(obstacle_cfgs) -> list:
    """The obstacles of validated obstacle sections, in order."""
    return [make_obstacle(o) for o in obstacle_cfgs]


def barrier_params(cfg) -> BarrierParams:
    b = cfg.barrier
    return BarrierParams(b.gain, b.eps, b.sense_on, b.sense_off, b.box_p, b.continuation)


def make_task_basis(cfg, plant: Plant, shape, agent_radius: float) -> Basis:
    """The critic basis of the config, with the given obstacle shape for the barrier feature."""
    return make_basis(cfg.critic.basis, plant.n, cfg.basis.min_degree, cfg.basis.max_degree, shape,
                      agent_radius, barrier_params(cfg), plant.position, plant.barrier_point())


def _floors(cfg, basis: Basis) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The floored weights and their floors, and (critic.floor_form=eigen) the quadratic error monomials."""
    idx, val, quad = [], [], []
    eigen = cfg.critic.floor_form == "eigen"
    if cfg.critic.floor_error is not None:
        for k, row in enumerate(basis.exponents):
            if row.sum() != 2 or (basis.spec.relpos and row[basis.n:].sum() != 0):
                continue
            on = np.flatnonzero(row)   # e_i e_j: the error components of a quadratic monomial
            if eigen:
                quad.append((k, on[0], on[-1]))
            elif row.max() == 2:   # diagonal error weights: pure squares of one error component
                idx.append(k)
                val.append(cfg.critic.floor_error)
    if cfg.critic.floor_barrier is not None and basis.has_barrier:
        idx.append(basis.d - 1)
        val.append(cfg.critic.floor_barrier)
    return (np.asarray(idx, dtype=int), np.asarray(val, dtype=float),
            np.asarray(quad, dtype=np.int64).reshape(-1, 3))


def learning_params(cfg, plant: Plant, basis: Basis, critic_rate: float, actor_rate: float,
                    semi_implicit: bool = True) -> LearningParams:
    """Collect the step settings from a validated config."""
    Q = as_matrix(cfg.cost.Q, plant.n)
    R = as_matrix(cfg.cost.R, plant.m)
    if Q.shape != (plant.n, plant.n) or R.shape != (plant.m, plant.m):
        raise ConfigError(f"cost.Q must be {plant.n}x{plant.n} and cost.R {plant.m}x{plant.m} for plant "
                          f"{cfg.plant.name}, got {Q.shape} and {R.shape}")
    idx, val, quad = _floors(cfg, basis)
    ex = cfg.critic.extrapolation
    return LearningParams(Q, R, np.linalg.inv(R), critic_rate, actor_rate, cfg.critic.norm_power, idx, val,
                          semi_implicit, cfg.control.max, cfg.control.feedforward, ex.count, ex.spread_error,
                          ex.spread_position, barrier_params(cfg), ex.ahead, quad,
                          float(cfg.critic.floor_error) if len(quad) else 0.0)


def initial_critic(cfg, plant: Plant, basis: Basis, params: LearningParams, x_lin: np.ndarray) -> np.ndarray:
    """The critic's starting weights W_0 (critic.init).

    `lqr`: error weights from the Riccati solution of the linearised error dynamics, W_h = critic.init_barrier;
    `zeros`; or `given` (critic.init_weights).
    """
    if cfg.critic.init == "zeros":
        return np.zeros(basis.d)
    if cfg.critic.init == "given":
        w = np.asarray(cfg.critic.init_weights, dtype=float)
        if w.shape != (basis.d,):
            raise ConfigError(f"critic.init_weights has {w.size} entries, the basis has d={basis.d} "
                              f"({', '.join(basis.feature_names)})")
        return w
    try:
        P = riccati(plant, x_lin, params.Q, params.R, params.feedforward)
    except PlantError as err:
        raise ConfigError(f"critic.init=lqr: {err}; use critic.init=zeros or given") from None
    Pf = np.zeros((basis.xi_dim, basis.xi_dim))
    Pf[: plant.n, : plant.n] = P  # poly_relpos: no quadratic weight on the relative position at the start
    W = lqr_weights(Pf, basis.exponent_table)
    if basis.has_barrier:
        W[-1] = cfg.critic.init_barrier
    return W
