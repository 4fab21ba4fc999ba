"""Safe-set functions b_q and the reciprocal barrier h_q = k / b_q with a sensing cut-off (Eq. 5, THEORY.md §2).

Everything is a function of the relative position r = q - z_a of the vehicle's barrier point q(x) and the
obstacle's point z_a (`BarrierPoint`), so dh/dz_a = -dh/dq.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from alsl_cli.model.shapes import Shape

__all__ = ["BarrierParams", "BarrierPoint", "safe_set", "safe_set_hessian", "barrier", "barrier_at"]


@dataclass(frozen=True)
class BarrierParams:
    """Gain k, floor eps of b (so h stays finite), sensing band [sense_on, sense_off] in metres, box p-norm."""

    gain: float = 1.0
    eps: float = 0.05
    sense_on: float = 1.5
    sense_off: float = 3.0
    box_p: float = 8.0
    continuation: str = "clamp"   # below b = eps: "clamp" (h = k / eps) or "linear" (h's tangent at eps continued)


@dataclass(frozen=True)
class BarrierPoint:
    """Where a barrier looks: the vehicle's point q(x) and the obstacle's point z_a = z + tau z' (THEORY.md §2).

    q(x) = x[position] + tau x[velocity] + l [cos x[heading], sin x[heading]].

    For a plant whose input acts on its position (relative degree 1) q is the position itself. For a plant whose
    input acts on the velocity (the double integrator), a barrier of the position cannot steer (g^T dh/dx = 0),
    so the critic's barrier looks at the relative look-ahead point (p - z) + tau (v - z'), on which the input acts
    through dq/dv = tau I. For a unicycle (state [p; theta]) a barrier of p cannot steer sideways either (the
    speed acts along the heading only), so it looks at the control point q = p + l [cos theta, sin theta], l
    metres ahead, on which the input acts through the invertible q' = M(theta) u (relative degree 1); the
    obstacle's point is z itself there (tau = 0).

    Attributes
    ----------
    position : tuple of int
        The state components that are the planar position.
    velocity : tuple of int
        The state components that are the planar velocity (empty: no look-ahead in time).
    lookahead : float
        tau, s (0: no look-ahead in time).
    heading : int or None
        The state component that is the heading theta, rad (None: no offset along it).
    offset : float
        l, m: how far ahead along the heading the point sits (0: none).
    """

    position: tuple[int, ...] = (0, 1)
    velocity: tuple[int, ...] = ()
    lookahead: float = 0.0
    heading: int | None = None
    offset: float = 0.0

    @property
    def ahead(self) -> bool:
        """Whether the point looks ahead in time (tau > 0 along declared velocity components)."""
        return bool(self.velocity) and self.lookahead > 0

    @property
    def turns(self) -> bool:
        """Whether the point sits l > 0 ahead along a heading state (its Jacobian then depends on the state)."""
        return self.heading is not None and self.offset > 0

    @property
    def is_position(self) -> bool:
        """Whether q is the position itself (neither look-ahead nor heading offset)."""
        return not (self.ahead or self.turns)

    def point(self, x: np.ndarray) -> np.ndarray:
        """q(x) = p + tau v + l [cos theta, sin theta] at the states x (..., n): (..., 2)."""
        x = np.asarray(x, dtype=float)
        q = x[..., list(self.position)]
        if self.ahead:
            q = q + self.lookahead * x[..., list(self.velocity)]
        if self.turns:
            th = x[..., self.heading]
            q = q + self.offset * np.stack([np.cos(th), np.sin(th)], axis=-1)
        return q

    def jacobian(self, x: np.ndarray) -> np.ndarray:
        """J_q = dq/dx at the states x (..., n): (..., 2, n).

        A constant matrix (broadcast over the batch axes) unless the point turns with a heading: then its heading
        column is l [-sin theta, cos theta].
        """
        x = np.asarray(x, dtype=float)
        n = x.shape[-1]
        L = np.zeros((2, n))
        L[[0, 1], list(self.position)] = 1.0
        if self.ahead:
            L[[0, 1], list(self.velocity)] += self.lookahead
        if not self.turns:
            return np.broadcast_to(L, x.shape[:-1] + (2, n))
        J = np.array(np.broadcast_to(L, x.shape[:-1] + (2, n)))
        th = x[..., self.heading]
        J[..., 0, self.heading] += -self.offset * np.sin(th)
        J[..., 1, self.heading] += self.offset * np.cos(th)
        return J

    def anchor(self, z: np.ndarray, z_dot: np.ndarray, z_ddot: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """The obstacle's point z_a = z + tau z' and its velocity z_a' = z' + tau z'' (the arrays themselves at tau = 0).

        Parameters
        ----------
        z, z_dot, z_ddot : ndarray, shape (..., 2)
            The obstacle's position, velocity and acceleration.

        Returns
        -------
        z_a, za_dot : ndarray, shape (..., 2)
        """
        if not self.ahead:
            return z, z_dot
        return z + self.lookahead * z_dot, z_dot + self.lookahead * z_ddot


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


def safe_set_hessian(r: np.ndarray, shape: Shape, agent_radius: float, box_p: float = 8.0) -> np.ndarray:
    """d^2 b / dr^2, (..., 2, 2) (the shape's own `safe_set_hessian`): the curvature term of a second-order CBF."""
    return shape.safe_set_hessian(np.asarray(r, dtype=float), agent_radius, box_p)


def _cutoff(delta: np.ndarray, on: float, off: float):
    """C1 smooth step: 1 for delta <= on, 0 for delta >= off; returns value and derivative."""
    tau = np.clip((delta - on) / (off - on), 0.0, 1.0)
    c = 1.0 - 3.0 * tau**2 + 2.0 * tau**3
    dc = np.where((delta > on) & (delta < off), (-6.0 * tau + 6.0 * tau**2) / (off - on), 0.0)
    return c, dc


def barrier(r: np.ndarray, shape: Shape, agent_radius: float, params: BarrierParams):
    """h = k c(delta) / max(b, eps) and dh/dr, the reciprocal CBF of Eq. 5 with beta(s) = s / k.

    delta = sqrt(b + L^2) - L is the pseudo-clearance (exact for a disk), so the cut-off reads in metres. Below
    b = eps, params.continuation "clamp" holds h = k c / eps (no gradient), "linear" continues h's tangent at eps,
    h = k c (2 - b / eps) / eps (C1 at eps, gradient -k c / eps^2 down to contact and inside).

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
    if params.continuation == "linear":
        # below eps the tangent at eps: h = k c (2 - b/eps) / eps, C1 at eps, dh/db = -k c / eps^2 to contact and in
        above, inv = b > params.eps, (2.0 - b / params.eps) / params.eps
        h = np.where(above, params.gain * c / bb, params.gain * c * inv)
        dh_db = np.where(above, params.gain * dc / (2.0 * root) / bb - params.gain * c / bb**2,
                         params.gain * dc / (2.0 * root) * inv - params.gain * c / params.eps**2)
        return h, dh_db[..., None] * db, b
    h = params.gain * c / bb
    dh_db = params.gain * dc / (2.0 * root) / bb - np.where(b > params.eps, params.gain * c / bb**2, 0.0)
    return h, dh_db[..., None] * db, b


def barrier_at(look: BarrierPoint, x: np.ndarray, z: np.ndarray, shape: Shape, agent_radius: float,
               params: BarrierParams):
    """`barrier` at the states x (..., n): of the relative point look.point(x) - z, z the obstacle's point.

    Returns
    -------
    h : (...,), grad_h : (..., 2) (with respect to the barrier point q), b : (...,)
    """
    return barrier(look.point(x) - z, shape, agent_radius, params)
