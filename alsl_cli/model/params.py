"""The learning settings the actor-critic step reads besides the state (THEORY.md §7), as one frozen dataclass."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from alsl_cli.model.barrier import BarrierParams

__all__ = ["LearningParams"]


@dataclass(frozen=True)
class LearningParams:
    """Everything the actor-critic step needs besides the state: cost, rates, normalisation, floors."""

    Q: np.ndarray
    R: np.ndarray
    R_inv: np.ndarray
    critic_rate: float
    actor_rate: float
    norm_power: float
    floor_idx: np.ndarray
    floors: np.ndarray
    semi_implicit: bool
    u_max: float
    feedforward: bool
    extrapolation: int
    spread_error: float
    spread_position: float
    barrier: BarrierParams
    ahead: float = 0.0          # extrapolation over the reference up to `ahead` seconds later (0: around now)
    # critic.floor_form=eigen: the quadratic error weights' matrix P kept at eigenvalues >= eig_floor; quad rows
    # are (weight index k, i, j) of each monomial e_i e_j (P_ii = W_k, P_ij = W_k / 2); none: no such projection
    quad: np.ndarray = field(default_factory=lambda: np.zeros((0, 3), dtype=np.int64))
    eig_floor: float = 0.0
