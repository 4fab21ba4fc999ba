"""Control-affine plants x' = f(x) + g(x) u (Eq. 1), vectorised over a leading batch axis."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

__all__ = ["Plant", "Eq29", "PlanarUAV", "Linear", "VL2010", "linearise", "integrate", "feedforward"]


class Plant:
    """Base of every plant: `f(x)` of shape (..., n), `g(x)` of shape (..., n, m).

    `position` lists the state components that are the vehicle's planar position (what obstacles see);
    `integrator` is the fixed-step scheme that suits the plant.
    """

    n: int = 0
    m: int = 0
    position: tuple[int, ...] = (0, 1)
    integrator: str = "rk4"

    def f(self, x: np.ndarray) -> np.ndarray:  # pragma: no cover - abstract
        raise NotImplementedError

    def g(self, x: np.ndarray) -> np.ndarray:  # pragma: no cover - abstract
        raise NotImplementedError

    def dynamics(self, x: np.ndarray, u: np.ndarray) -> np.ndarray:
        """x' = f(x) + g(x) u (Eq. 1)."""
        return self.f(x) + np.einsum("...ij,...j->...i", self.g(x), u)


@dataclass(frozen=True)
class Eq29(Plant):
    """The paper's Eq. 29: f = [-x1 + x2^2/2, -0.6 x2^2], g = [0, 1.2]^T."""

    n: int = 2
    m: int = 1
    integrator: str = "rk4"

    def f(self, x):
        x = np.asarray(x, dtype=float)
        return np.stack([-x[..., 0] + 0.5 * x[..., 1] ** 2, -0.6 * x[..., 1] ** 2], axis=-1)

    def g(self, x):
        x = np.asarray(x, dtype=float)
        return np.broadcast_to(np.array([[0.0], [1.2]]), x.shape[:-1] + (2, 1))


@dataclass(frozen=True)
class PlanarUAV(Plant):
    """Fully actuated planar vehicle: x = position, f = w (constant wind), g = I2."""

    wind: tuple[float, float] = (0.0, 0.0)
    n: int = 2
    m: int = 2
    # f and g are constant, so Euler is exact for a control held over the step.
    integrator: str = "euler"

    def f(self, x):
        x = np.asarray(x, dtype=float)
        return np.broadcast_to(np.asarray(self.wind, dtype=float), x.shape).copy()

    def g(self, x):
        x = np.asarray(x, dtype=float)
        return np.broadcast_to(np.eye(2), x.shape[:-1] + (2, 2))


@dataclass(frozen=True)
class Linear(Plant):
    """Linear plant f = A x, g = B (validation against the algebraic Riccati equation)."""

    A: np.ndarray = field(default_factory=lambda: np.zeros((2, 2)))
    B: np.ndarray = field(default_factory=lambda: np.eye(2))
    integrator: str = "rk4"

    def __post_init__(self):
        object.__setattr__(self, "A", np.asarray(self.A, dtype=float))
        object.__setattr__(self, "B", np.asarray(self.B, dtype=float))
        object.__setattr__(self, "n", self.A.shape[0])
        object.__setattr__(self, "m", self.B.shape[1])
        object.__setattr__(self, "position", tuple(range(min(2, self.A.shape[0]))))

    def f(self, x):
        return np.asarray(x, dtype=float) @ self.A.T

    def g(self, x):
        x = np.asarray(x, dtype=float)
        return np.broadcast_to(self.B, x.shape[:-1] + self.B.shape)


@dataclass(frozen=True)
class VL2010(Plant):
    """Vamvoudakis & Lewis (2010) benchmark; with Q = I, R = 1 the optimum is V* = x1^2/2 + x2^2."""

    n: int = 2
    m: int = 1
    integrator: str = "rk4"

    def f(self, x):
        x = np.asarray(x, dtype=float)
        x1, x2 = x[..., 0], x[..., 1]
        c = np.cos(2 * x1) + 2
        return np.stack([-x1 + x2, -0.5 * x1 - 0.5 * x2 * (1 - c**2)], axis=-1)

    def g(self, x):
        x = np.asarray(x, dtype=float)
        c = np.cos(2 * x[..., 0]) + 2
        return np.stack([np.zeros_like(c), c], axis=-1)[..., None]


def linearise(plant: Plant, x: np.ndarray, eps: float = 1e-6) -> tuple[np.ndarray, np.ndarray]:
    """Jacobian A = df/dx (central differences) and B = g at one state x (n,)."""
    x = np.asarray(x, dtype=float)
    A = np.empty((plant.n, plant.n))
    for k in range(plant.n):
        dx = np.zeros(plant.n)
        dx[k] = eps
        A[:, k] = (plant.f(x + dx) - plant.f(x - dx)) / (2 * eps)
    return A, np.array(plant.g(x), dtype=float)


def integrate(plant: Plant, x: np.ndarray, u: np.ndarray, dt: float) -> np.ndarray:
    """One fixed step of x' = f + g u with u held over the step (Euler or classic RK4)."""
    if plant.integrator == "euler":
        return x + dt * plant.dynamics(x, u)
    k1 = plant.dynamics(x, u)
    k2 = plant.dynamics(x + 0.5 * dt * k1, u)
    k3 = plant.dynamics(x + 0.5 * dt * k2, u)
    k4 = plant.dynamics(x + dt * k3, u)
    return x + dt / 6.0 * (k1 + 2 * k2 + 2 * k3 + k4)


def feedforward(plant: Plant, x_d: np.ndarray, xd_dot: np.ndarray) -> np.ndarray:
    """u_ff = g(x_d)^+ (x_d' - f(x_d)): least squares for under-actuated plants (SPEC §2)."""
    g = np.asarray(plant.g(x_d), dtype=float)
    rhs = xd_dot - plant.f(x_d)
    flat = g.reshape(-1, *g.shape[-2:])
    if np.all(flat == flat[0]):
        # a constant g (planar UAV, linear plants): one pseudo-inverse, not a batched SVD per time step
        return rhs @ np.linalg.pinv(flat[0]).T
    return np.einsum("...ij,...j->...i", np.linalg.pinv(g), rhs)
