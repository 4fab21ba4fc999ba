"""Obstacles (Eq. 2): a shape (model/shapes.py) and a motion in closed form.

The motions are static, drift_sine and waypoints.

Every motion has an analytic derivative; positions broadcast over a time array and over batched
parameters (one row of parameters per training episode).
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np

from alsl_cli.model.reference import Reference
from alsl_cli.model.shapes import SHAPES, Box, Disk, Shape, shape_from_attrs

__all__ = ["Shape", "SHAPES", "Disk", "Box", "shape_from_attrs", "Static", "DriftSine", "Waypoints", "Obstacle",
           "clearance", "make_obstacle", "perturbed"]


def _t(t) -> np.ndarray:
    # time as a trailing singleton axis so (T,) times broadcast against (..., 2) parameters
    t = np.asarray(t, dtype=float)
    return t[..., None] if t.ndim else t


@dataclass(frozen=True)
class Static:
    """z(t) = position."""

    position: np.ndarray
    type: str = "static"

    def position_at(self, t) -> np.ndarray:
        """z(t), (..., T, 2) for times (T,)."""
        t = np.asarray(t, dtype=float)
        p = np.asarray(self.position, dtype=float)
        return np.broadcast_to(p, np.broadcast_shapes(t.shape + (1,), p.shape)).copy()

    def velocity_at(self, t) -> np.ndarray:
        """z'(t) = 0."""
        return np.zeros_like(self.position_at(t))

    def acceleration_at(self, t) -> np.ndarray:
        """z''(t) = 0."""
        return np.zeros_like(self.position_at(t))


@dataclass(frozen=True)
class DriftSine:
    """Per axis z(t) = start + velocity t + amplitude sin(frequency t + phase) (Eq. 30-31 in closed form)."""

    start: np.ndarray
    velocity: np.ndarray
    amplitude: np.ndarray
    frequency: np.ndarray
    phase: np.ndarray
    type: str = "drift_sine"

    def position_at(self, t) -> np.ndarray:
        """z(t) of Eq. 30-31, (..., T, 2) for times (T,) and batched parameters (..., 2)."""
        tt = _t(t)
        return self.start + self.velocity * tt + self.amplitude * np.sin(self.frequency * tt + self.phase)

    def velocity_at(self, t) -> np.ndarray:
        """z'(t), the analytic derivative of `position_at`."""
        tt = _t(t)
        v = self.velocity + self.amplitude * self.frequency * np.cos(self.frequency * tt + self.phase)
        return np.broadcast_to(v, np.broadcast_shapes(v.shape, np.shape(self.start))).copy()

    def acceleration_at(self, t) -> np.ndarray:
        """z''(t), the analytic second derivative of `position_at`."""
        tt = _t(t)
        a = -self.amplitude * self.frequency**2 * np.sin(self.frequency * tt + self.phase)
        return np.broadcast_to(a, np.broadcast_shapes(a.shape, np.shape(self.start))).copy()


@dataclass(frozen=True)
class Waypoints:
    """A cubic spline through timed points rows [t, x, y]; held at the ends (zero velocity)."""

    points: np.ndarray
    type: str = "waypoints"

    def __post_init__(self):
        pts = np.asarray(self.points, dtype=float)
        object.__setattr__(self, "points", pts)
        # the same held natural spline as the agent's reference
        object.__setattr__(self, "_path", Reference(pts))

    def position_at(self, t) -> np.ndarray:
        """z(t) on the spline, (T, 2)."""
        return self._path.position(t)

    def velocity_at(self, t) -> np.ndarray:
        """z'(t), the spline's derivative (zero where held)."""
        return self._path.velocity(t)

    def acceleration_at(self, t) -> np.ndarray:
        """z''(t), the spline's second derivative (zero where held)."""
        return self._path.acceleration(t)


@dataclass(frozen=True)
class Obstacle:
    """A named obstacle: kind (`dynamic`/`static`), shape and motion."""

    name: str
    kind: str
    shape: Shape
    motion: Static | DriftSine | Waypoints
    family: str = ""   # encounters of one family are occurrences of the same task (repeat_ab, uav3's two UAVs)


def clearance(p: np.ndarray, z: np.ndarray, shape: Shape, agent_radius: float) -> np.ndarray:
    """Edge-to-edge distance (metres) between the agent's disk at p and the obstacle's physical shape at z.

    Negative means overlap: a collision (no safety margin, THEORY.md §1).
    """
    return shape.clearance(np.asarray(p, dtype=float) - np.asarray(z, dtype=float), agent_radius)


def make_obstacle(spec) -> Obstacle:
    """Build an Obstacle from a validated config section (attributes name, kind, shape, motion)."""
    shape = SHAPES[spec.shape.type].from_mapping(lambda name: getattr(spec.shape, name))
    mo = spec.motion
    arr = lambda v: np.asarray(v, dtype=float)  # noqa: E731
    if mo.type == "static":
        motion = Static(arr(mo.position))
    elif mo.type == "drift_sine":
        motion = DriftSine(arr(mo.start), arr(mo.velocity), arr(mo.amplitude), arr(mo.frequency), arr(mo.phase))
    else:
        motion = Waypoints(arr(mo.points))
    return Obstacle(spec.name, spec.kind, shape, motion, getattr(spec, "family", None) or spec.name)


def perturbed(ob: Obstacle, rng: np.random.Generator, jitter: float = 0.0, speed_scale=(1.0, 1.0),
              phase=(0.0, 0.0), time_shift=(0.0, 0.0)) -> Obstacle:
    """The obstacle randomised for one training episode (THEORY.md §8).

    Its position jittered (normal, std `jitter`), and a moving one's speed scaled, sine phase shifted and clock
    shifted by tau (z(t) -> z(t + tau)), each uniform over its range (seeded).

    The draws are always jitter, speed, phase, then tau only when its range is not (0, 0), so a training stream that
    never shifts the clock is unchanged by the time shift's existence.
    """
    m = ob.motion
    dz = rng.normal(0.0, jitter, 2)
    if isinstance(m, DriftSine):
        scale = rng.uniform(*speed_scale)
        ph = rng.uniform(*phase)
        tau = rng.uniform(*time_shift) if any(time_shift) else 0.0
        v = m.velocity * scale
        m = replace(m, start=m.start + dz + v * tau, velocity=v, phase=m.phase + ph + m.frequency * tau)
    elif isinstance(m, Static):
        m = replace(m, position=np.asarray(m.position) + dz)
    elif isinstance(m, Waypoints):
        tau = rng.uniform(*time_shift) if any(time_shift) else 0.0
        pts = m.points.copy()
        pts[:, 0] -= tau
        pts[:, 1:] += dz
        m = Waypoints(pts)
    return replace(ob, motion=m)
