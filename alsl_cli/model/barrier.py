"""Safe-set functions b_q and the reciprocal barrier h_q = k / b_q with a sensing cut-off (Eq. 5, SPEC §2).

Everything is a function of the relative position r = p - z, so dh/dz = -dh/dp.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import lru_cache

import numpy as np
from scipy.optimize import minimize_scalar

from alsl_cli.model.obstacles import Box, Disk

__all__ = ["BarrierParams", "safe_set", "safe_set_geometry", "barrier"]


@dataclass(frozen=True)
class BarrierParams:
    """Gain k, floor eps of b (so h stays finite), sensing band [sense_on, sense_off] in metres, box p-norm."""

    gain: float = 1.0
    eps: float = 0.05
    sense_on: float = 1.5
    sense_off: float = 3.0
    box_p: float = 8.0


@lru_cache(maxsize=256)
def _box_growth(hx: float, hy: float, agent_radius: float, p: float) -> float:
    """Factor k >= 1 such that the superellipse of half sizes k (hx + r_a, hy + r_a) contains the inflated box.

    The collision region is the Minkowski sum of the box and the agent disk (straight edges, rounded corners).
    With half sizes hx + r_a, hy + r_a alone the superellipse cuts off the ends of the straight edges (at
    (hx + r_a, hy) its value exceeds 1), so it would miss part of the collision region. By symmetry and
    convexity it suffices that the corner arc (hx + r_a cos t, hy + r_a sin t), t in [0, pi/2], is inside.
    """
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


def _inflated(shape: Disk | Box, agent_radius: float, box_p: float = 8.0) -> np.ndarray:
    half = shape.half_extent() + agent_radius
    if shape.type == "box":
        half = half * _box_growth(float(shape.width / 2), float(shape.height / 2), float(agent_radius), float(box_p))
    return half


def safe_set_geometry(shape: Disk | Box, agent_radius: float, box_p: float = 8.0) -> tuple[np.ndarray, float]:
    """The inflated half sizes and the scale L^2 that `safe_set` uses (for compiled code that re-implements it)."""
    half = _inflated(shape, agent_radius, box_p)
    return half, float(half[0] ** 2 if shape.type == "disk" else half[0] * half[1])


def safe_set(r: np.ndarray, shape: Disk | Box, agent_radius: float, box_p: float = 8.0):
    """b(r) >= 0 outside the inflated obstacle and its gradient db/dr.

    Disk: b = |r|^2 - (rho + r_a)^2. Box: b = a b_ (s^2 - 1) with the superellipse
    s = (|r_x/a|^p + |r_y/b_|^p)^(1/p) of the inflated half sizes (a, b_) = k (w/2 + r_a, h/2 + r_a), the
    factor k >= 1 being the least that makes the superellipse contain the whole collision region (the box's
    Minkowski sum with the agent disk; tests check it); for a zero-size box and p = 2 this is the disk formula.

    Returns
    -------
    b : (...,) array, grad : (..., 2) array, scale : float (L^2, the squared length that makes b in m^2)
    """
    r = np.asarray(r, dtype=float)
    half = _inflated(shape, agent_radius, box_p)
    if shape.type == "disk":
        return np.sum(r * r, axis=-1) - half[0] ** 2, 2.0 * r, float(half[0] ** 2)
    scale = float(half[0] * half[1])
    u = r / half
    au = np.abs(u)
    S = np.maximum(np.sum(au**box_p, axis=-1), 1e-300)
    s2 = S ** (2.0 / box_p)
    # d(s^2)/dr_i = 2 S^(2/p - 1) |u_i|^(p-1) sign(u_i) / half_i
    ds2 = 2.0 * (S ** (2.0 / box_p - 1.0))[..., None] * au ** (box_p - 1) * np.sign(u) / half
    return scale * (s2 - 1.0), scale * ds2, scale


def _cutoff(delta: np.ndarray, on: float, off: float):
    """C1 smooth step: 1 for delta <= on, 0 for delta >= off; returns value and derivative."""
    tau = np.clip((delta - on) / (off - on), 0.0, 1.0)
    c = 1.0 - 3.0 * tau**2 + 2.0 * tau**3
    dc = np.where((delta > on) & (delta < off), (-6.0 * tau + 6.0 * tau**2) / (off - on), 0.0)
    return c, dc


def barrier(r: np.ndarray, shape: Disk | Box, agent_radius: float, params: BarrierParams):
    """h = k c(delta) / max(b, eps) and dh/dr, the reciprocal CBF of Eq. 5 with beta(s) = s / k.

    delta = sqrt(b + L^2) - L is the pseudo-clearance (exact for a disk), so the cut-off reads in metres.

    Returns
    -------
    h : (...,), grad_h : (..., 2) (with respect to the agent position; dh/dz = -grad_h), b : (...,)
    """
    b, db, scale = safe_set(r, shape, agent_radius, params.box_p)
    L = np.sqrt(scale)
    root = np.sqrt(np.maximum(b + scale, 1e-12))
    delta = root - L
    c, dc = _cutoff(delta, params.sense_on, params.sense_off)
    bb = np.maximum(b, params.eps)
    h = params.gain * c / bb
    dh_db = params.gain * dc / (2.0 * root) / bb - np.where(b > params.eps, params.gain * c / bb**2, 0.0)
    return h, dh_db[..., None] * db, b
