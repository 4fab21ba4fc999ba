"""An example user plant for alsl: a planar vehicle whose velocity follows the commanded velocity with a lag.

    x = [px, py, vx, vy],   u = [ux, uy] (the commanded velocity, m/s),
    p' = v,   v' = (u - v) / T   (a first-order actuator lag of time constant T = plant.lag, s).

It is not one of alsl's built-in plants. Run it with the examples folder on PYTHONPATH:

    PYTHONPATH=examples alsl online-run plant=custom plant.target=lagged_vehicle:LaggedVehicle plant.lag=0.4 \\
        scenario=uav3 method=no_memory

What the class gives alsl (the plant contract, README "Bring your own plant"):
- n, m, position (the planar position's state components) and velocity (p' = x[velocity]: a second-order
  vehicle, so the shield uses a higher-order CBF and the critic's barrier looks ahead, see `barrier_point`);
- its parameters as dataclass fields (config keys plant.lag, plant.lookahead);
- f(x) and g(x) over a leading batch axis, numpy only;
- lift: the desired state a planar position reference asks for, x_d = [p_d; p_d'], x_d' = [p_d'; p_d''], so
  that the feedforward u_ff = g^+ (x_d' - f(x_d)) = p_d' + T p_d'' makes x_d a solution.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from alsl_cli.model.barrier import BarrierPoint
from alsl_cli.model.plants import Plant, PlantError


@dataclass(frozen=True)
class LaggedVehicle(Plant):
    """p' = v, v' = (u - v) / T: a velocity-commanded vehicle with a first-order actuator lag."""

    lag: float = 0.5
    lookahead: float = 0.5
    n: int = 4
    m: int = 2
    position: tuple[int, ...] = (0, 1)
    velocity: tuple[int, ...] = (2, 3)
    integrator: str = "rk4"

    def __post_init__(self):
        for key in ("lag", "lookahead"):
            v = getattr(self, key)
            if isinstance(v, bool) or not isinstance(v, int | float) or not np.isfinite(v) or v <= 0:
                raise PlantError(f"plant.{key} must be a number > 0 (s), got {v!r}")
            object.__setattr__(self, key, float(v))

    def f(self, x):
        """f = [v; -v / T]."""
        x = np.asarray(x, dtype=float)
        v = x[..., 2:4]
        return np.concatenate([v, -v / self.lag], axis=-1)

    def g(self, x):
        """g = [0; I / T]."""
        x = np.asarray(x, dtype=float)
        return np.broadcast_to(np.vstack([np.zeros((2, 2)), np.eye(2) / self.lag]), x.shape[:-1] + (4, 2))

    def lift(self, p_d, pd_dot, pd_ddot):
        """x_d = [p_d; p_d'], x_d' = [p_d'; p_d'']."""
        p_d, pd_dot, pd_ddot = (np.asarray(a, dtype=float) for a in (p_d, pd_dot, pd_ddot))
        return np.concatenate([p_d, pd_dot], axis=-1), np.concatenate([pd_dot, pd_ddot], axis=-1)

    def barrier_point(self):
        """The relative look-ahead point (p - z) + tau (v - z'), tau = plant.lookahead."""
        return BarrierPoint(tuple(self.position), tuple(self.velocity), self.lookahead)
