"""The learning settings the actor-critic step reads besides the state (SPEC §5), as one frozen dataclass."""

from __future__ import annotations

from dataclasses import dataclass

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
