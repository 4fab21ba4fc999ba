"""Obstacle shapes (Eq. 2, THEORY.md §2): each class owns its safe set b(r), its clearance and its description.

A shape is found by its `type` through the registry `SHAPES` (filled when a subclass is defined), never by a list
of names: the barrier, the clearance, the artifacts (`attrs` / `shape_from_attrs`), the figures (`outline`) and the
compiled kernel (`kernel_code`) all ask the shape itself.
"""

from __future__ import annotations

from dataclasses import dataclass, fields
from functools import lru_cache
from typing import ClassVar

import numpy as np

__all__ = ["Shape", "SHAPES", "Disk", "Box", "shape_from_attrs"]

SHAPES: dict[str, type[Shape]] = {}


class Shape:
    """Base of the obstacle shapes: a frozen dataclass whose float fields are its sizes in metres.

    A subclass sets `type` (its name in configs and artifacts) and `kernel_code` (its branch in the compiled
    kernel) and implements `half_extent`, `inflated`, `safe_set`, `safe_set_hessian`, `clearance` and `outline`.
    """

    type: ClassVar[str]
    kernel_code: ClassVar[int]

    def __init_subclass__(cls, **kwargs):
        super().__init_subclass__(**kwargs)
        SHAPES[cls.type] = cls

    @classmethod
    def sizes(cls) -> tuple[str, ...]:
        """The names of the shape's sizes (its dataclass fields), as in configs and artifact attributes."""
        return tuple(f.name for f in fields(cls))

    @classmethod
    def from_mapping(cls, get) -> Shape:
        """The shape whose sizes `get(name)` returns (a config section's getattr or an attribute dict's get)."""
        return cls(*(float(get(name)) for name in cls.sizes()))

    def attrs(self) -> dict:
        """The artifact attributes describing the shape: {"shape": type, size: value, ...}."""
        return {"shape": self.type, **{name: getattr(self, name) for name in self.sizes()}}

    def geometry(self, agent_radius: float, box_p: float = 8.0) -> tuple[np.ndarray, float]:
        """The inflated half sizes and the scale L^2 that `safe_set` uses (for compiled code re-implementing it)."""
        half = self.inflated(agent_radius, box_p)
        return half, self.scale(half)


def shape_from_attrs(attrs) -> Shape | None:
    """The shape an `attrs()` mapping describes; None for {"shape": "none"} or no shape key (a validation task).

    Raises
    ------
    KeyError
        When the mapping names a shape type that is not registered, or lacks one of its sizes.
    """
    kind = attrs.get("shape", "none")
    if kind == "none":
        return None
    return SHAPES[kind].from_mapping(lambda name: attrs[name])


@dataclass(frozen=True)
class Disk(Shape):
    """A disk of the given radius."""

    radius: float
    type: ClassVar[str] = "disk"
    kernel_code: ClassVar[int] = 0

    def half_extent(self) -> np.ndarray:
        """Half width and half height of the bounding box, (2,)."""
        return np.array([self.radius, self.radius])

    def inflated(self, agent_radius: float, box_p: float = 8.0) -> np.ndarray:
        """Half sizes of the safe set's boundary, the disk grown by the agent's radius, (2,)."""
        return self.half_extent() + agent_radius

    @staticmethod
    def scale(half: np.ndarray) -> float:
        """L^2 = (rho + r_a)^2: b is in m^2."""
        return float(half[0] ** 2)

    def safe_set(self, r: np.ndarray, agent_radius: float, box_p: float = 8.0):
        """b = |r|^2 - (rho + r_a)^2 and db/dr = 2 r (see `alsl_cli.model.barrier.safe_set`)."""
        half = self.inflated(agent_radius, box_p)
        return np.sum(r * r, axis=-1) - half[0] ** 2, 2.0 * r, self.scale(half)

    def safe_set_hessian(self, r: np.ndarray, agent_radius: float, box_p: float = 8.0) -> np.ndarray:
        """d^2 b / dr^2 = 2 I, (..., 2, 2)."""
        return np.broadcast_to(2.0 * np.eye(2), np.shape(r)[:-1] + (2, 2)).copy()

    def clearance(self, r: np.ndarray, agent_radius: float) -> np.ndarray:
        """Edge-to-edge distance |r| - rho - r_a (see `alsl_cli.model.obstacles.clearance`)."""
        return np.linalg.norm(r, axis=-1) - self.radius - agent_radius

    def outline(self, k: int = 64) -> np.ndarray:
        """The boundary around the origin as a closed polygon of k points, (k, 2) (figures)."""
        t = np.linspace(0.0, 2.0 * np.pi, k)
        return self.radius * np.stack([np.cos(t), np.sin(t)], axis=-1)


@lru_cache(maxsize=256)
def _box_growth(hx: float, hy: float, agent_radius: float, p: float) -> float:
    """Factor k >= 1 such that the superellipse of half sizes k (hx + r_a, hy + r_a) contains the inflated box.

    The collision region is the Minkowski sum of the box and the agent disk (straight edges, rounded corners).
    With half sizes hx + r_a, hy + r_a alone the superellipse cuts off the ends of the straight edges (at
    (hx + r_a, hy) its value exceeds 1), so it would miss part of the collision region. By symmetry and
    convexity it suffices that the corner arc (hx + r_a cos t, hy + r_a sin t), t in [0, pi/2], is inside.
    """
    from scipy.optimize import minimize_scalar  # here: scipy.optimize costs every command 0.3 s to import

    a, b = hx + agent_radius, hy + agent_radius

    def S(t):
        return ((hx + agent_radius * np.cos(t)) / a) ** p + ((hy + agent_radius * np.sin(t)) / b) ** p

    grid = np.linspace(0.0, np.pi / 2, 513)
    vals = S(grid)
    i = int(np.argmax(vals))
    lo, hi = grid[max(i - 1, 0)], grid[min(i + 1, len(grid) - 1)]
    best = max(float(vals[i]), float(-minimize_scalar(lambda t: -S(t), bounds=(lo, hi), method="bounded",
                                                        options={"xatol": 1e-12}).fun))
    return max(1.0, best ** (1.0 / p) * (1.0 + 1e-12))


@dataclass(frozen=True)
class Box(Shape):
    """An axis-aligned box of the given width (x) and height (y), centred on the obstacle position."""

    width: float
    height: float
    type: ClassVar[str] = "box"
    kernel_code: ClassVar[int] = 1

    def half_extent(self) -> np.ndarray:
        """Half width and half height, (2,)."""
        return np.array([self.width / 2, self.height / 2])

    def inflated(self, agent_radius: float, box_p: float = 8.0) -> np.ndarray:
        """Half sizes k (w/2 + r_a, h/2 + r_a) of the superellipse containing the collision region, (2,)."""
        half = self.half_extent() + agent_radius
        return half * _box_growth(float(self.width / 2), float(self.height / 2), float(agent_radius), float(box_p))

    @staticmethod
    def scale(half: np.ndarray) -> float:
        """L^2 = a b_, the product of the inflated half sizes: b is in m^2."""
        return float(half[0] * half[1])

    def safe_set(self, r: np.ndarray, agent_radius: float, box_p: float = 8.0):
        """b = a b_ (s^2 - 1) of the superellipse s of p-norm box_p, and db/dr (see `barrier.safe_set`)."""
        half = self.inflated(agent_radius, box_p)
        scale = self.scale(half)
        u = r / half
        au = np.abs(u)
        S = np.maximum(np.sum(au**box_p, axis=-1), 1e-300)
        s2 = S ** (2.0 / box_p)
        # d(s^2)/dr_i = 2 S^(2/p - 1) |u_i|^(p-1) sign(u_i) / half_i
        ds2 = 2.0 * (S ** (2.0 / box_p - 1.0))[..., None] * au ** (box_p - 1) * np.sign(u) / half
        return scale * (s2 - 1.0), scale * ds2, scale

    def safe_set_hessian(self, r: np.ndarray, agent_radius: float, box_p: float = 8.0) -> np.ndarray:
        """d^2 b / dr^2, (..., 2, 2), analytic.

        With u_i = r_i / half_i, S = sum |u_i|^p and a_i = |u_i|^(p-1) sign(u_i) / half_i:
        H_ij = 2 L^2 [(2 - p) S^(2/p - 2) a_i a_j + delta_ij (p - 1) S^(2/p - 1) |u_i|^(p-2) / half_i^2].
        """
        half = self.inflated(agent_radius, box_p)
        scale = self.scale(half)
        u = r / half
        au = np.abs(u)
        S = np.maximum(np.sum(au**box_p, axis=-1), 1e-300)[..., None, None]
        a = au ** (box_p - 1) * np.sign(u) / half
        diag = (box_p - 1.0) * au ** (box_p - 2) / half**2
        H = (2.0 - box_p) * S ** (2.0 / box_p - 2.0) * a[..., :, None] * a[..., None, :]
        return 2.0 * scale * (H + S ** (2.0 / box_p - 1.0) * (diag[..., :, None] * np.eye(2)))

    def clearance(self, r: np.ndarray, agent_radius: float) -> np.ndarray:
        """Edge-to-edge distance between the agent's disk and the box, negative inside (signed box distance)."""
        q = np.abs(r) - self.half_extent()
        outside = np.linalg.norm(np.maximum(q, 0.0), axis=-1)
        inside = np.minimum(np.max(q, axis=-1), 0.0)
        return outside + inside - agent_radius

    def outline(self, k: int = 64) -> np.ndarray:
        """The boundary around the origin as a closed polygon (its four corners and the first again), (5, 2)."""
        hx, hy = self.half_extent()
        return np.array([[-hx, -hy], [hx, -hy], [hx, hy], [-hx, hy], [-hx, -hy]])
