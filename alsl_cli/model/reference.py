"""Reference trajectory x_d(t): a natural cubic spline through timed waypoints, with its analytic derivatives."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

__all__ = ["Reference"]


@dataclass(frozen=True)
class Reference:
    """The reference through waypoint rows [t, x_1, ..., x_k]; `None` waypoints give x_d = 0 (regulation).

    A scenario's or encounter task's rows are a planar position [t, x, y] (m), which the plant lifts to its
    desired state (`Plant.lift`); without waypoints the reference holds all n states at 0 (a validation task).

    Outside the waypoint times the spline is held at its end values (position) with zero velocity and
    acceleration, so a tracking task never extrapolates a cubic. The natural cubic spline is C^2: its
    acceleration is continuous (what a second-order plant's feedforward needs, THEORY.md §1).
    """

    waypoints: np.ndarray | None
    n: int = 2

    def __post_init__(self):
        if self.waypoints is not None:
            from scipy.interpolate import CubicSpline  # here, not at import: a CLI start-up needs no scipy

            wp = np.asarray(self.waypoints, dtype=float)
            object.__setattr__(self, "waypoints", wp)
            object.__setattr__(self, "n", wp.shape[1] - 1)
            object.__setattr__(self, "_spline", CubicSpline(wp[:, 0], wp[:, 1:], bc_type="natural"))

    @property
    def t_end(self) -> float:
        """The last waypoint's time (s); infinite for a reference without waypoints."""
        return float("inf") if self.waypoints is None else float(self.waypoints[-1, 0])

    def position(self, t) -> np.ndarray:
        """x_d(t), shape t.shape + (n,)."""
        t = np.asarray(t, dtype=float)
        if self.waypoints is None:
            return np.zeros(t.shape + (self.n,))
        tc = np.clip(t, self.waypoints[0, 0], self.waypoints[-1, 0])
        return self._spline(tc)

    def velocity(self, t) -> np.ndarray:
        """x_d'(t), the spline's analytic derivative (zero outside the waypoint times)."""
        t = np.asarray(t, dtype=float)
        if self.waypoints is None:
            return np.zeros(t.shape + (self.n,))
        inside = (t >= self.waypoints[0, 0]) & (t <= self.waypoints[-1, 0])
        v = self._spline(np.clip(t, self.waypoints[0, 0], self.waypoints[-1, 0]), 1)
        return np.where(inside[..., None], v, 0.0)

    def acceleration(self, t) -> np.ndarray:
        """x_d''(t), the spline's analytic second derivative (zero outside the waypoint times)."""
        t = np.asarray(t, dtype=float)
        if self.waypoints is None:
            return np.zeros(t.shape + (self.n,))
        inside = (t >= self.waypoints[0, 0]) & (t <= self.waypoints[-1, 0])
        a = self._spline(np.clip(t, self.waypoints[0, 0], self.waypoints[-1, 0]), 2)
        return np.where(inside[..., None], a, 0.0)
