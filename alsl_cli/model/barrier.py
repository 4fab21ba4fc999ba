"""Safe-set functions b_q and the reciprocal barrier h_q = k / b_q with a sensing cut-off (Eq. 5, SPEC §2).

Everything is a function of the relative position r = p - z, so dh/dz = -dh/dp.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from alsl_cli.model.shapes import Shape

__all__ = ["BarrierParams", "safe_set", "barrier"]


@dataclass(frozen=True)
class BarrierParams:
    """Gain k, floor eps of b (so h stays finite), sensing band [sense_on, sense_off] in metres, box p-norm."""

    gain: float = 1.0
    eps: float = 0.05
    sense_on: float = 1.5
    sense_off: float = 3.0
    box_p: float = 8.0


def safe_set(r: np.ndarray, shape: Shape, agent_radius: float, box_p: float = 8.0):
    """b(r) >= 0 outside the inflated obstacle and its gradient db/dr (the shape's own `safe_set`).

    Disk: b = |r|^2 - (rho + r_a)^2. Box: b = a b_ (s^2 - 1) with the superellipse
    s = (|r_x/a|^p + |r_y/b_|^p)^(1/p) of the inflated half sizes (a, b_) = k (w/2 + r_a, h/2 + r_a), the
    factor k >= 1 being the least that makes the superellipse contain the whole collision region (the box's
    Minkowski sum with the agent disk; tests check it); for a zero-size box and p = 2 this is the disk formula.

    Returns
    -------
    b : (...,) array, grad : (..., 2) array, scale : float (L^2, the squared length that makes b in m^2)
    """
    return shape.safe_set(np.asarray(r, dtype=float), agent_radius, box_p)


def _cutoff(delta: np.ndarray, on: float, off: float):
    """C1 smooth step: 1 for delta <= on, 0 for delta >= off; returns value and derivative."""
    tau = np.clip((delta - on) / (off - on), 0.0, 1.0)
    c = 1.0 - 3.0 * tau**2 + 2.0 * tau**3
    dc = np.where((delta > on) & (delta < off), (-6.0 * tau + 6.0 * tau**2) / (off - on), 0.0)
    return c, dc


def barrier(r: np.ndarray, shape: Shape, agent_radius: float, params: BarrierParams):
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
