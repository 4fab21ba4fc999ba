"""Critic and actor bases: polynomial features with analytic Jacobians (THEORY.md §4).

A basis maps a `Context` (state, reference and the current task's obstacle at one or a batch of instants)
to the features phi, their Jacobian Jx = dphi/dx and their explicit time derivative phi_t, so that
d phi/dt = Jx x' + phi_t along any trajectory.
"""

from __future__ import annotations

from dataclasses import dataclass, replace
from functools import cached_property, lru_cache
from itertools import combinations_with_replacement

import numpy as np

from alsl_cli.model.barrier import BarrierParams, BarrierPoint, barrier
from alsl_cli.model.shapes import Shape

__all__ = ["BasisKind", "BASIS_KINDS", "Context", "monomial_exponents", "monomials", "monomials_jacobian", "Basis", "encounter_frame", "make_basis"]


@dataclass(frozen=True)
class BasisKind:
    """One kind of critic basis (`critic.basis`): its branch in the compiled kernel and what its monomials read.

    relpos: the monomials are of xi = [e ; p - z] (n + 2 arguments) instead of e; barrier: the task obstacle's
    barrier h is a further feature when the task has an obstacle.
    """

    name: str
    kernel_code: int
    relpos: bool
    barrier: bool


# the config's choices, in this order (the first is the default); the kernel codes are kernel.py's branches
BASIS_KINDS: dict[str, BasisKind] = {k.name: k for k in (
    BasisKind("error_barrier", 1, relpos=False, barrier=True),
    BasisKind("poly_relpos", 2, relpos=True, barrier=False),
    BasisKind("error", 0, relpos=False, barrier=False),
)}


@dataclass(frozen=True)
class Context:
    """State x, reference x_d and x_d', and the task obstacle's position z and velocity z' (leading batch axes)."""

    x: np.ndarray
    x_d: np.ndarray
    xd_dot: np.ndarray
    z: np.ndarray
    z_dot: np.ndarray

    @property
    def e(self) -> np.ndarray:
        """The tracking error e = x - x_d, (..., n)."""
        return self.x - self.x_d

    def take(self, idx) -> Context:
        """The contexts at index/indices idx of the leading axis."""
        return Context(*(np.asarray(a)[idx] for a in (self.x, self.x_d, self.xd_dot, self.z, self.z_dot)))

    def stack(self) -> np.ndarray:
        """Rows [x, x_d, x_d', z, z'] (the layout of `probe/states`)."""
        return np.concatenate([self.x, self.x_d, self.xd_dot, self.z, self.z_dot], axis=-1)

    @staticmethod
    def unstack(rows: np.ndarray, n: int) -> Context:
        """Split rows laid out by `stack` back into a Context (n states, 2-D obstacle position)."""
        rows = np.asarray(rows, dtype=float)
        cuts = np.cumsum([n, n, n, 2])
        return Context(*np.split(rows, cuts, axis=-1))


STATE_COLUMNS = "x[n], x_d[n], xd_dot[n], z[2], z_dot[2]"


@lru_cache(maxsize=64)
def _exponents(n: int, min_degree: int, max_degree: int) -> np.ndarray:
    rows = []
    for deg in range(min_degree, max_degree + 1):
        for combo in combinations_with_replacement(range(n), deg):
            rows.append(np.bincount(np.asarray(combo, dtype=int), minlength=n))
    out = np.array(rows, dtype=int).reshape(-1, n)
    out.flags.writeable = False   # shared by every Basis of these sizes (one per obstacle shape at a selection)
    return out


def monomial_exponents(n: int, min_degree: int, max_degree: int) -> np.ndarray:
    """All exponent vectors of n variables with total degree min..max, graded, in lexicographic order within a degree.

    For n = 2, degree 2: [2,0], [1,1], [0,2], i.e. z1^2, z1 z2, z2^2.
    """
    return _exponents(n, min_degree, max_degree)


def monomials(z: np.ndarray, exps: np.ndarray) -> np.ndarray:
    """prod_i z_i^{exps[k, i]} for every row k: shape (..., d)."""
    z = np.asarray(z, dtype=float)
    return np.prod(z[..., None, :] ** exps, axis=-1)


def monomials_jacobian(z: np.ndarray, exps: np.ndarray) -> np.ndarray:
    """d monomial_k / d z_i, analytic: shape (..., d, n)."""
    z = np.asarray(z, dtype=float)
    d, n = exps.shape
    jac = np.zeros(z.shape[:-1] + (d, n))
    for i in range(n):
        lowered = exps.copy()
        lowered[:, i] -= 1
        coef = exps[:, i].astype(float)
        active = coef > 0
        if active.any():
            jac[..., active, i] = coef[active] * monomials(z, np.maximum(lowered[active], 0))
    return jac


@dataclass(frozen=True)
class Basis:
    """A critic basis and its matching actor basis.

    kind:
      - ``error``: monomials of e = x - x_d of degree min..max.
      - ``error_barrier``: those plus the current task obstacle's barrier h_{q*} (the default).
      - ``poly_relpos``: monomials of xi = [e ; p - z_{q*}] of degree min..max (paper-literal reading).
    The actor basis is the monomials of one degree less (degree 0 dropped) plus, with a barrier, dh/dp, so
    the critic's greedy control -1/2 R^-1 g^T Jx^T W is representable for the planar UAV.
    """

    kind: str
    n: int
    min_degree: int
    max_degree: int
    shape: Shape | None = None
    agent_radius: float = 0.5
    barrier_params: BarrierParams = BarrierParams()
    position: tuple[int, ...] = (0, 1)
    frame: np.ndarray | None = None   # (n, n) T: the monomials are of T e (encounter frame); None = world frame
    look: BarrierPoint | None = None  # where the barrier feature looks (None: the position itself)

    @property
    def barrier_point(self) -> BarrierPoint:
        """The barrier feature's point (`BarrierPoint`): the plant's, or the position itself."""
        return self.look if self.look is not None else BarrierPoint(tuple(self.position))

    @property
    def T(self) -> np.ndarray:
        """The frame matrix T (n, n) the monomials are taken in (the identity in the world frame)."""
        return np.eye(self.n) if self.frame is None else self.frame

    def with_frame(self, frame: np.ndarray | None) -> Basis:
        """The same basis in another frame (an encounter's: see `encounter_frame`)."""
        return replace(self, frame=frame)

    @property
    def spec(self) -> BasisKind:
        """The basis kind's registry entry (`BASIS_KINDS`)."""
        return BASIS_KINDS[self.kind]

    @property
    def kernel_code(self) -> int:
        """The kind's branch in the compiled kernel."""
        return self.spec.kernel_code

    @property
    def xi_dim(self) -> int:
        """The dimension of the monomials' argument xi: n (the error), n + 2 with the relative position."""
        return self.n + 2 if self.spec.relpos else self.n

    @cached_property
    def exponents(self) -> np.ndarray:
        """Rows of integer monomial exponents over xi, one per polynomial feature."""
        return monomial_exponents(self.xi_dim, self.min_degree, self.max_degree)

    @property
    def has_barrier(self) -> bool:
        """Whether the basis carries the barrier feature h (kind error_barrier with an obstacle shape)."""
        return self.spec.barrier and self.shape is not None

    @property
    def d(self) -> int:
        """The number of features d (critic weights): the monomials, plus h when the basis has a barrier."""
        return len(self.exponents) + int(self.has_barrier)

    @property
    def feature_names(self) -> list[str]:
        """A readable name per feature, e.g. `e1^2`, `e1*e2`, `h` (reports and artifacts)."""
        names = ["xi" if self.spec.relpos else "e"]
        sym = [f"{names[0]}{i + 1}" for i in range(self.xi_dim)]
        out = ["*".join(f"{s}^{k}" if k > 1 else s for s, k in zip(sym, row, strict=True) if k) or "1" for row in self.exponents]
        return out + (["h"] if self.has_barrier else [])

    @property
    def exponent_table(self) -> np.ndarray:
        """(d, dim xi) exponents; a non-polynomial feature (h) is a row of -1."""
        ex = self.exponents
        if self.has_barrier:
            ex = np.vstack([ex, -np.ones((1, self.xi_dim), dtype=int)])
        return ex

    def with_shape(self, shape: Shape | None) -> Basis:
        """The same basis evaluated with another obstacle's barrier (a bank task's own obstacle)."""
        return replace(self, shape=shape)

    def _selector(self) -> np.ndarray:
        S = np.zeros((2, self.n))
        S[0, self.position[0]] = S[1, self.position[1]] = 1.0
        return S

    def features(self, ctx: Context, hb=None):
        """phi (..., d), Jx = dphi/dx (..., d, n) and phi_t = dphi/dt at fixed x (..., d).

        hb: the task barrier (h, dh/dp) if the caller has it already (saves a barrier evaluation).
        """
        e = ctx.e
        if self.spec.relpos:
            S = self._selector()
            p = e @ S.T + ctx.x_d @ S.T
            xi = np.concatenate([e, p - ctx.z], axis=-1)
            dphi = monomials_jacobian(xi, self.exponents)                     # (..., d, n+2)
            dxi_dx = np.vstack([np.eye(self.n), S])                         # (n+2, n)
            dxi_dt = np.concatenate([-ctx.xd_dot, -ctx.z_dot], axis=-1)      # (..., n+2)
            phi = monomials(xi, self.exponents)
            return phi, dphi @ dxi_dx, np.einsum("...dk,...k->...d", dphi, dxi_dt)
        # in a fixed frame T the input is T e: Jx = J(T e) T and phi_t = -Jx x_d' (T is constant within a task)
        eps = e @ self.T.T
        phi = monomials(eps, self.exponents)
        jx = monomials_jacobian(eps, self.exponents) @ self.T
        phi_t = -np.einsum("...dk,...k->...d", jx, ctx.xd_dot)
        if not self.has_barrier:
            return phi, jx, phi_t
        h, dh = hb if hb is not None else self.task_barrier(ctx)
        jh = _chain(dh, self.barrier_point.jacobian(ctx.x))                 # dh/dx = dh/dq J_q (..., n)
        ht = -np.sum(dh * ctx.z_dot, axis=-1)                                # dh/dz_a z_a' with dh/dz_a = -dh/dq
        return (np.concatenate([phi, h[..., None]], axis=-1),
                np.concatenate([jx, jh[..., None, :]], axis=-2),
                np.concatenate([phi_t, ht[..., None]], axis=-1))

    def values(self, ctx: Context) -> np.ndarray:
        """phi (..., d) alone (the selection's value terms need no derivatives)."""
        if self.spec.relpos:
            return self.features(ctx)[0]
        phi = monomials(ctx.e @ self.T.T, self.exponents)
        if not self.has_barrier:
            return phi
        return np.concatenate([phi, self.task_barrier(ctx)[0][..., None]], axis=-1)

    @cached_property
    def actor_exponents(self) -> np.ndarray:
        """Monomial exponents of the actor basis: one degree below the critic's, at least 1."""
        lo, hi = max(self.min_degree - 1, 1), max(self.max_degree - 1, 1)
        return monomial_exponents(self.xi_dim, lo, hi)

    def task_barrier(self, ctx: Context):
        """h_{q*} and dh/dq of the task obstacle at ctx (None without a barrier feature).

        q is the barrier point (`barrier_point`) and ctx.z the obstacle's point (`BarrierPoint.anchor`).
        """
        if not self.has_barrier:
            return None
        h, dh, _ = barrier(self.barrier_point.point(ctx.x) - ctx.z, self.shape, self.agent_radius,
                           self.barrier_params)
        return h, dh

    def actor_features(self, ctx: Context, hb=None) -> np.ndarray:
        """phi_u: monomials of one degree lower (at least 1) plus dh/dx with a barrier: (..., p).

        The monomials are of the world-frame error e whatever the basis's frame: the actor's output is a
        world-frame control, so its weights keep one meaning across the tasks' frames (rotated features with
        unrotated weights applied a rotated control at every switch, MODEL.md "encounter frame").
        hb: the task barrier (h, dh/dp) if the caller has it already (saves a barrier evaluation).
        """
        if self.spec.relpos:
            S = self._selector()
            xi = np.concatenate([ctx.e, ctx.x @ S.T - ctx.z], axis=-1)
            return monomials(xi, self.actor_exponents)
        base = monomials(ctx.e, self.actor_exponents)
        if not self.has_barrier:
            return base
        _, dh = hb if hb is not None else self.task_barrier(ctx)
        return np.concatenate([base, _chain(dh, self.barrier_point.jacobian(ctx.x))], axis=-1)


def _chain(dh: np.ndarray, J: np.ndarray) -> np.ndarray:
    """dh/dx = dh/dq J_q: (..., 2) times (..., 2, n) -> (..., n).

    Each column of a constant J_q (the position, or p + tau v) has one nonzero entry, so every product is exact
    and this equals the former dh @ L bit for bit.
    """
    return np.matmul(dh[..., None, :], J)[..., 0, :]


def encounter_frame(xd_dot: np.ndarray, z_dot: np.ndarray, n: int, position=(0, 1), velocity=()) -> np.ndarray:
    """T (n, n): the identity, its position (and velocity) block the rotation of the approach direction onto e1.

    The approach direction is the reference's velocity relative to the obstacle, x_d' - z'. A second-order plant's
    planar velocity (`Plant.velocity`) turns with its position: rotating the position alone would pair the rotated
    position error with the world-frame velocity error in the cross monomials, and a quadratic value that is the
    same in every direction (the double integrator's LQR start, P = [[a I, b I], [b I, c I]]) would change.
    """
    p = list(position)
    v = np.asarray(xd_dot, dtype=float)[p] - np.asarray(z_dot, dtype=float)
    c, s = v / max(float(np.linalg.norm(v)), 1e-12) if np.linalg.norm(v) > 1e-12 else (1.0, 0.0)
    T = np.eye(n)
    for block in (p, list(velocity)):
        if block:
            T[np.ix_(block, block)] = [[c, s], [-s, c]]
    return T


def make_basis(kind: str, n: int, min_degree: int, max_degree: int, shape=None, agent_radius: float = 0.5,
               barrier_params: BarrierParams = BarrierParams(), position=(0, 1), look: BarrierPoint | None = None
               ) -> Basis:
    """A Basis; `error_barrier` without an obstacle degrades to `error` (validation tasks).

    look: the plant's barrier point (`Plant.barrier_point`); None or the position itself: the position.
    """
    if BASIS_KINDS[kind].barrier and shape is None:
        kind = "error"
    look = look if look is not None and not look.is_position else None
    return Basis(kind, n, min_degree, max_degree, shape, agent_radius, barrier_params, tuple(position), look=look)
