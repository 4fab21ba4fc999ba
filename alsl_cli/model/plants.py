"""Control-affine plants x' = f(x) + g(x) u (Eq. 1), vectorised over a leading batch axis."""

from __future__ import annotations

import importlib
import inspect
from dataclasses import dataclass, field, fields, is_dataclass
from typing import ClassVar

import numpy as np

from alsl_cli.model.barrier import BarrierPoint

__all__ = ["Plant", "Eq29", "PlanarUAV", "Linear", "VL2010", "DoubleIntegrator", "Unicycle", "PLANTS", "PlantError", "make_plant", "load_plant", "user_plant_class",
           "check_plant", "riccati", "linearise", "integrate", "feedforward"]


# the plants a config can name (plant.name -> class), filled by Plant.__init_subclass__; `custom` (plant.target)
# is not one of them: it names a user class by its import path
PLANTS: dict[str, type] = {}
# what alsl calls on a plant: the methods on its class, the attributes on an instance
_METHODS = ("f", "g", "dynamics")
_ATTRS = ("n", "m", "position", "integrator")
# interface attributes a plant may set (not parameters either): the planar velocity of a second-order vehicle
_OPTIONAL = ("velocity",)


class PlantError(ValueError):
    """A plant that cannot be built.

    A user plant (plant.target) that cannot be imported, is not a plant class or has the wrong shapes, or a
    built-in plant given unusable parameters.
    """


class Plant:
    """Base of every plant: `f(x)` of shape (..., n), `g(x)` of shape (..., n, m), and `lift` (THEORY.md §12).

    `position` lists the state components that are the vehicle's planar position (what obstacles see and what
    the tracking error in metres is measured on); `integrator` is the fixed-step scheme that suits the plant;
    `lift` maps the planar position reference (p_d, p_d', p_d'') to the desired state x_d and x_d', which the
    feedforward u_ff = g(x_d)^+ (x_d' - f(x_d)) then makes a solution of the plant.
    """

    n: int = 0
    m: int = 0
    position: tuple[int, ...] = (0, 1)
    integrator: str = "rk4"
    # the state components that are the planar velocity, p' = x[velocity] (a second-order vehicle: its position
    # barrier has relative degree 2, so the shield is a higher-order CBF and the critic's barrier looks ahead);
    # empty: the input acts on the position directly
    velocity: tuple[int, ...] = ()
    # the name a config selects it by (plant.name, conf/plant/<config_name>.yaml): a class that sets it is
    # registered in PLANTS when it is defined. Its dataclass fields other than the interface's (n, m, position,
    # integrator) are its parameters, given as plant.<field> keys.
    config_name: ClassVar[str | None] = None
    # whether `position` is a planar position that can follow a reference among obstacles (False: a benchmark
    # system whose states are not a place, run on validation tasks only)
    vehicle: ClassVar[bool] = True
    # the numba kernel's code for this plant's f and g (alsl_cli.engine.kernel._f_into/_g_into), or None: run on
    # the numpy engine. Read from the class itself, never inherited (`compiled_code`): a subclass that overrides f
    # or g must not run on its parent's compiled dynamics.
    kernel_code: ClassVar[int | None] = None

    def __init_subclass__(cls, **kwargs):
        super().__init_subclass__(**kwargs)
        name = cls.__dict__.get("config_name")
        if name is not None:
            if name in PLANTS and PLANTS[name].__qualname__ != cls.__qualname__:
                raise PlantError(f"plant name {name!r} is taken by {PLANTS[name].__qualname__}")
            PLANTS[name] = cls

    @classmethod
    def compiled_code(cls) -> int | None:
        """The kernel code declared by this very class (None when only a parent declares one)."""
        return cls.__dict__.get("kernel_code")

    @classmethod
    def parameters(cls) -> tuple[str, ...]:
        """The config keys this plant reads (plant.<key>): its dataclass fields but n, m, position, integrator."""
        if not is_dataclass(cls):
            return ()
        return tuple(f.name for f in fields(cls) if f.init and f.name not in _ATTRS + _OPTIONAL)

    def kernel_params(self) -> np.ndarray:
        """The parameters the kernel's branch for this plant (`kernel_code`) reads, as floats (none: zeros (n,))."""
        return np.zeros(self.n)

    @property
    def relative_degree(self) -> int:
        """The relative degree of the planar position: 2 for a plant that declares `velocity`, 1 otherwise."""
        return 2 if self.velocity else 1

    def barrier_point(self) -> BarrierPoint:
        """Where the critic's barrier looks (`BarrierPoint`): the position itself, unless the plant looks ahead."""
        return BarrierPoint(tuple(self.position))

    def has_nominal(self) -> bool:
        """Whether `nominal` applies: one input per state, or a second-order vehicle with two inputs."""
        return self.m == self.n or (self.relative_degree == 2 and self.m == 2)

    def nominal(self, x: np.ndarray, x_d: np.ndarray, u_ff: np.ndarray, gain: float) -> np.ndarray:
        """The plant's own tracking law (the `nominal` controller, THEORY.md §11), closed-loop poles at -gain.

        A first-order plant with one input per state: u = u_ff - K e. A second-order vehicle: the critically
        damped PD u = u_ff + g_v(x)^-1 (-K^2 e_p - 2 K e_v) (g_v: the velocity rows of g; K = 2 gives the
        feasibility study's Kp = Kd = 4).

        Parameters
        ----------
        x, x_d : ndarray, shape (..., n)
            The state and the desired state.
        u_ff : ndarray, shape (..., m)
            The feedforward at x_d.
        gain : float
            K, 1/s.

        Returns
        -------
        ndarray, shape (..., m)
        """
        e = np.asarray(x, dtype=float) - x_d
        if self.relative_degree == 1:
            return u_ff - gain * e
        pos, vel = list(self.position), list(self.velocity)
        acc = -gain**2 * e[..., pos] - 2.0 * gain * e[..., vel]
        g_v = np.asarray(self.g(x), dtype=float)[..., vel, :]
        return u_ff + np.einsum("...ij,...j->...i", np.linalg.inv(g_v), acc)

    def lqr(self, x_lin: np.ndarray, Q: np.ndarray, R: np.ndarray, feedforward: bool) -> np.ndarray:
        """P (n, n) of the `lqr` critic start at x_lin: the Riccati solution of the linearised error dynamics.

        See `riccati`, which calls this; a plant whose error dynamics at one state are not stabilisable overrides
        it (`Unicycle`).
        """
        return _care(self, x_lin, Q, R, feedforward)

    def f(self, x: np.ndarray) -> np.ndarray:  # pragma: no cover - abstract
        """The drift f(x) of Eq. 1, (..., n) for states (..., n)."""
        raise NotImplementedError

    def g(self, x: np.ndarray) -> np.ndarray:  # pragma: no cover - abstract
        """The input matrix g(x) of Eq. 1, (..., n, m) for states (..., n)."""
        raise NotImplementedError

    def dynamics(self, x: np.ndarray, u: np.ndarray) -> np.ndarray:
        """x' = f(x) + g(x) u (Eq. 1)."""
        return self.f(x) + np.einsum("...ij,...j->...i", self.g(x), u)

    def lift(self, p_d: np.ndarray, pd_dot: np.ndarray, pd_ddot: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """The desired state and its derivative that a planar position reference asks of this plant (THEORY.md §12).

        The default is for a plant whose state is the planar position itself (n = 2, position = (0, 1), e.g.
        `PlanarUAV`): x_d = p_d, x_d' = p_d'. A plant with more states overrides it with a dynamically consistent
        lift, so that the feedforward u_ff = g(x_d)^+ (x_d' - f(x_d)) makes x_d a solution.

        Parameters
        ----------
        p_d, pd_dot, pd_ddot : ndarray, shape (..., 2)
            The reference position (m), velocity (m/s) and acceleration (m/s^2), leading time/batch axes.

        Returns
        -------
        x_d, xd_dot : ndarray, shape (..., n)
            The desired state and its time derivative.

        Raises
        ------
        PlantError
            For a plant whose state is not its planar position and that defines no lift of its own.
        """
        if self.n != 2 or tuple(self.position) != (0, 1):
            raise PlantError(f"{type(self).__name__} (n={self.n}, position={tuple(self.position)}) defines no lift "
                             "from a planar position reference to its state (Plant.lift)")
        return np.asarray(p_d, dtype=float), np.asarray(pd_dot, dtype=float)


@dataclass(frozen=True)
class Eq29(Plant):
    """The paper's Eq. 29: f = [-x1 + x2^2/2, -0.6 x2^2], g = [0, 1.2]^T."""

    config_name: ClassVar[str | None] = "eq29"
    vehicle: ClassVar[bool] = False
    kernel_code: ClassVar[int | None] = 2

    n: int = 2
    m: int = 1
    integrator: str = "rk4"

    def f(self, x):
        """f = [-x1 + x2^2/2, -0.6 x2^2]."""
        x = np.asarray(x, dtype=float)
        return np.stack([-x[..., 0] + 0.5 * x[..., 1] ** 2, -0.6 * x[..., 1] ** 2], axis=-1)

    def g(self, x):
        """g = [0, 1.2]^T."""
        x = np.asarray(x, dtype=float)
        return np.broadcast_to(np.array([[0.0], [1.2]]), x.shape[:-1] + (2, 1))


@dataclass(frozen=True)
class PlanarUAV(Plant):
    """Fully actuated planar vehicle: x = position, f = w (constant wind), g = I2."""

    config_name: ClassVar[str | None] = "planar_uav"
    kernel_code: ClassVar[int | None] = 0

    wind: tuple[float, float] = (0.0, 0.0)
    n: int = 2
    m: int = 2
    # f and g are constant, so Euler is exact for a control held over the step.
    integrator: str = "euler"

    def __post_init__(self):
        object.__setattr__(self, "wind", tuple(float(w) for w in self.wind))

    def kernel_params(self) -> np.ndarray:
        """The wind w, m/s."""
        return np.asarray(self.wind, dtype=float)

    def f(self, x):
        """f = w, the constant wind."""
        x = np.asarray(x, dtype=float)
        return np.broadcast_to(np.asarray(self.wind, dtype=float), x.shape).copy()

    def g(self, x):
        """g = I2."""
        x = np.asarray(x, dtype=float)
        return np.broadcast_to(np.eye(2), x.shape[:-1] + (2, 2))


@dataclass(frozen=True)
class Linear(Plant):
    """Linear plant f = A x, g = B (validation against the algebraic Riccati equation)."""

    config_name: ClassVar[str | None] = "linear"
    kernel_code: ClassVar[int | None] = 1

    A: np.ndarray = field(default_factory=lambda: np.zeros((2, 2)))
    B: np.ndarray = field(default_factory=lambda: np.eye(2))
    integrator: str = "rk4"

    def __post_init__(self):
        if self.A is None or self.B is None:
            raise PlantError("plant=linear needs plant.A (n x n) and plant.B (n x m)")
        try:
            A, B = np.asarray(self.A, dtype=float), np.asarray(self.B, dtype=float)
        except ValueError:   # ragged rows
            raise PlantError("rows of one length expected (A n x n, B n x m)") from None
        if A.ndim != 2 or A.shape[0] != A.shape[1] or B.ndim != 2 or B.shape[0] != A.shape[0]:
            raise PlantError(f"plant.A must be n x n and plant.B n x m, got {A.shape} and {B.shape}")
        if A.shape[0] < 1 or B.shape[1] < 1:
            raise PlantError(f"plant.A must be n x n and plant.B n x m with n, m >= 1, got {A.shape} and {B.shape}")
        object.__setattr__(self, "A", A)
        object.__setattr__(self, "B", B)
        object.__setattr__(self, "n", self.A.shape[0])
        object.__setattr__(self, "m", self.B.shape[1])
        object.__setattr__(self, "position", tuple(range(min(2, self.A.shape[0]))))

    def f(self, x):
        """f = A x."""
        return np.asarray(x, dtype=float) @ self.A.T

    def g(self, x):
        """g = B."""
        x = np.asarray(x, dtype=float)
        return np.broadcast_to(self.B, x.shape[:-1] + self.B.shape)


@dataclass(frozen=True)
class VL2010(Plant):
    """Vamvoudakis & Lewis (2010) benchmark; with Q = I, R = 1 the optimum is V* = x1^2/2 + x2^2."""

    config_name: ClassVar[str | None] = "vl2010"
    vehicle: ClassVar[bool] = False
    kernel_code: ClassVar[int | None] = 3

    n: int = 2
    m: int = 1
    integrator: str = "rk4"

    def f(self, x):
        """f = [-x1 + x2, -x1/2 - x2 (1 - (cos 2x1 + 2)^2) / 2]."""
        x = np.asarray(x, dtype=float)
        x1, x2 = x[..., 0], x[..., 1]
        c = np.cos(2 * x1) + 2
        return np.stack([-x1 + x2, -0.5 * x1 - 0.5 * x2 * (1 - c**2)], axis=-1)

    def g(self, x):
        """g = [0, cos 2x1 + 2]^T."""
        x = np.asarray(x, dtype=float)
        c = np.cos(2 * x[..., 0]) + 2
        return np.stack([np.zeros_like(c), c], axis=-1)[..., None]


@dataclass(frozen=True)
class DoubleIntegrator(Plant):
    """A planar point mass with quadratic drag: x = [p; v], u = acceleration, f = [v; -c |v| v], g = [0; I2].

    The drag's Jacobian d(-c |v| v)/dv = -c (|v| I + v v^T / |v|) depends on the speed, so the error dynamics
    are nonlinear (THEORY.md §12). A position reference lifts to x_d = [p_d; p_d'], x_d' = [p_d'; p_d''], so that
    u_ff = p_d'' + c |p_d'| p_d'.
    """

    config_name: ClassVar[str | None] = "double_integrator"
    kernel_code: ClassVar[int | None] = 4

    drag: float = 0.3
    lookahead: float = 0.5
    n: int = 4
    m: int = 2
    position: tuple[int, ...] = (0, 1)
    velocity: tuple[int, ...] = (2, 3)
    integrator: str = "rk4"

    def __post_init__(self):
        for key, unit in (("drag", "1/m"), ("lookahead", "s")):
            v = getattr(self, key)
            if isinstance(v, bool) or not isinstance(v, int | float | np.floating | np.integer):
                raise PlantError(f"plant.{key} must be a number >= 0 ({unit}), got {v!r}")
            if not np.isfinite(v) or v < 0:
                raise PlantError(f"plant.{key} must be a finite number >= 0 ({unit}), got {v!r}")
            object.__setattr__(self, key, float(v))

    def kernel_params(self) -> np.ndarray:
        """[drag], 1/m."""
        return np.array([self.drag])

    def barrier_point(self) -> BarrierPoint:
        """The relative look-ahead point (p - z) + tau (v - z'), tau = plant.lookahead (THEORY.md §2)."""
        return BarrierPoint(tuple(self.position), tuple(self.velocity), self.lookahead)

    def f(self, x):
        """f = [v; -c |v| v]."""
        x = np.asarray(x, dtype=float)
        v = x[..., 2:4]
        speed = np.sqrt(np.sum(v * v, axis=-1, keepdims=True))
        return np.concatenate([v, -self.drag * speed * v], axis=-1)

    def g(self, x):
        """g = [0; I2]."""
        x = np.asarray(x, dtype=float)
        return np.broadcast_to(np.vstack([np.zeros((2, 2)), np.eye(2)]), x.shape[:-1] + (4, 2))

    def lift(self, p_d, pd_dot, pd_ddot):
        """x_d = [p_d; p_d'], x_d' = [p_d'; p_d''] (see `Plant.lift`)."""
        p_d, pd_dot, pd_ddot = (np.asarray(a, dtype=float) for a in (p_d, pd_dot, pd_ddot))
        return np.concatenate([p_d, pd_dot], axis=-1), np.concatenate([pd_dot, pd_ddot], axis=-1)


# a reference speed below this (m/s) has no direction: the heading is held there (the reference's held ends)
_STILL = 1e-9


def _held_heading(theta: np.ndarray, moving: np.ndarray) -> np.ndarray:
    """theta where moving, elsewhere the nearest moving time's along the leading axis (forward, then back fill).

    0 where no time moves; without a time axis (one sample) 0 where it does not move.
    """
    if theta.ndim == 0:
        return theta if moving else np.zeros_like(theta)
    T = theta.shape[0]
    idx = np.where(moving, np.arange(T).reshape((T,) + (1,) * (theta.ndim - 1)), -1)
    fwd = np.maximum.accumulate(idx, axis=0)                        # the last moving time at or before
    bwd = np.flip(np.minimum.accumulate(np.flip(np.where(idx < 0, T, idx), axis=0), axis=0), axis=0)  # first after
    src = np.where(fwd >= 0, fwd, bwd)
    held = np.take_along_axis(theta, np.clip(src, 0, T - 1), axis=0)
    return np.where(src < T, held, 0.0)


@dataclass(frozen=True)
class Unicycle(Plant):
    """A kinematic unicycle: x = [px, py, theta], u = [s, omega], f = 0, g = [[cos, 0], [sin, 0], [0, 1]].

    s is the forward speed (m/s), omega the turn rate (rad/s), theta the heading (rad) (THEORY.md §12). p is the rear-axle point (what obstacles, collisions and the position RMSE see). Only the speed moves p and
    only along the heading, so a barrier of p cannot steer sideways: the barrier point is the control point
    q = p + l [cos theta, sin theta], l = plant.lookahead metres ahead, whose q' = M(theta) u with
    M = [[cos, -l sin], [sin, l cos]], det M = l, is invertible (relative degree 1): the critic's barrier feature,
    the cost's barrier, the CBF filter and the nominal law all act on q.

    A position reference lifts exactly (`lift`): theta_d the direction of p_d', x_d' = [p_d'; omega_d], so that
    u_ff = [|p_d'|, omega_d]. The tracking error e = x - x_d includes the heading error theta - theta_d in
    radians (theta is integrated without wrapping and theta_d unwrapped along time, so the two stay
    comparable); theta itself never enters a feature, only the error and, through q, cos theta and sin theta.
    """

    config_name: ClassVar[str | None] = "unicycle"
    kernel_code: ClassVar[int | None] = 5

    lookahead: float = 0.3
    n: int = 3
    m: int = 2
    position: tuple[int, ...] = (0, 1)
    integrator: str = "rk4"

    # the heading's state component (not a parameter)
    HEADING: ClassVar[int] = 2

    def __post_init__(self):
        v = self.lookahead
        if isinstance(v, bool) or not isinstance(v, int | float | np.floating | np.integer):
            raise PlantError(f"plant.lookahead must be a number > 0 (m), got {v!r}")
        if not np.isfinite(v) or v <= 0:
            raise PlantError(f"plant.lookahead must be a finite number > 0 (m), got {v!r}")
        object.__setattr__(self, "lookahead", float(v))

    def kernel_params(self) -> np.ndarray:
        """[lookahead], m."""
        return np.array([self.lookahead])

    def barrier_point(self) -> BarrierPoint:
        """The control point q = p + l [cos theta, sin theta], l = plant.lookahead; the obstacle's point is z."""
        return BarrierPoint(tuple(self.position), heading=self.HEADING, offset=self.lookahead)

    def has_nominal(self) -> bool:
        """True: the control-point law (`nominal`)."""
        return True

    def nominal(self, x, x_d, u_ff, gain):
        """The control-point law u = M(theta)^-1 (q_d' - K (q - q_d)): q - q_d decays at rate K exactly.

        q_d = p_d + l [cos theta_d, sin theta_d] and q_d' = M(theta_d) u_ff, which is p_d' + l omega_d
        [-sin theta_d, cos theta_d] when u_ff is the lifted feedforward [s_d, omega_d] (and 0 with
        control.feedforward=false, as u_ff is in the other plants' law). The heading is the internal dynamics.

        Parameters
        ----------
        x, x_d : ndarray, shape (..., 3)
            The state and the desired state.
        u_ff : ndarray, shape (..., 2)
            The feedforward at x_d.
        gain : float
            K, 1/s.

        Returns
        -------
        ndarray, shape (..., 2)
        """
        x, x_d, u_ff = (np.asarray(a, dtype=float) for a in (x, x_d, u_ff))
        look = self.barrier_point()
        c, s = np.cos(x[..., 2]), np.sin(x[..., 2])
        cd, sd = np.cos(x_d[..., 2]), np.sin(x_d[..., 2])
        ell = self.lookahead
        qd_dot = np.stack([cd * u_ff[..., 0] - ell * sd * u_ff[..., 1], sd * u_ff[..., 0] + ell * cd * u_ff[..., 1]],
                          axis=-1)
        v = qd_dot - gain * (look.point(x) - look.point(x_d))
        return np.stack([c * v[..., 0] + s * v[..., 1], (-s * v[..., 0] + c * v[..., 1]) / ell], axis=-1)

    def lqr(self, x_lin, Q, R, feedforward):
        """P of the `lqr` start in the control point: J_q^T P_q J_q at x_lin.

        The error dynamics linearised at a state (f = 0, so A = 0; g of rank 2 in 3 states) leave the lateral
        error uncontrollable: there is no stabilising Riccati solution at any state (the heading turns p only
        while it moves, and x_lin carries no speed). The control point q has e_q' = M(theta) u_hat, fully
        actuated, so P_q solves the Riccati equation of (0, M(theta_lin)) with Q's position block and R, and
        V = e_q^T P_q e_q with e_q ~ J_q e gives P = J_q^T P_q J_q (rank 2: the heading error is weighted only
        through q). Its greedy control -R^-1 g^T P e = -R^-1 M^T P_q e_q is the LQR law of q.
        """
        x_lin = np.asarray(x_lin, dtype=float)
        look = self.barrier_point()
        J = look.jacobian(x_lin)
        M = J @ np.asarray(self.g(x_lin), dtype=float)
        pos = list(self.position)
        P_q = _solve_care(np.zeros((2, 2)), M, np.asarray(Q, dtype=float)[np.ix_(pos, pos)], R, x_lin)
        return J.T @ P_q @ J

    def f(self, x):
        """f = 0."""
        x = np.asarray(x, dtype=float)
        return np.zeros(x.shape)

    def g(self, x):
        """g = [[cos theta, 0], [sin theta, 0], [0, 1]]."""
        x = np.asarray(x, dtype=float)
        th = x[..., 2]
        out = np.zeros(x.shape[:-1] + (3, 2))
        out[..., 0, 0] = np.cos(th)
        out[..., 1, 0] = np.sin(th)
        out[..., 2, 1] = 1.0
        return out

    def lift(self, p_d, pd_dot, pd_ddot):
        """x_d = [p_d; theta_d], x_d' = [p_d'; omega_d] (see `Plant.lift`).

        theta_d = atan2(p_d'), omega_d = (x' y'' - y' x'') / |p_d'|^2, unwrapped along the leading (time) axis
        when there is one. Where the reference stands still (|p_d'| < 1e-9: its held ends) the nearest moving
        time's heading is held and omega_d = 0; one standing sample has theta_d = 0.
        """
        p_d, pd_dot, pd_ddot = (np.asarray(a, dtype=float) for a in (p_d, pd_dot, pd_ddot))
        vx, vy = pd_dot[..., 0], pd_dot[..., 1]
        speed2 = vx * vx + vy * vy
        moving = np.sqrt(speed2) >= _STILL
        theta = np.arctan2(vy, vx)
        if theta.ndim:
            theta = _held_heading(theta, moving)
            theta = np.unwrap(theta, axis=0)
        elif not moving:
            theta = np.zeros_like(theta)
        omega = np.where(moving, (vx * pd_ddot[..., 1] - vy * pd_ddot[..., 0]) / np.where(moving, speed2, 1.0), 0.0)
        return (np.concatenate([p_d, theta[..., None]], axis=-1),
                np.concatenate([pd_dot, omega[..., None]], axis=-1))


def _resolve(target: str):
    module, sep, attr = target.partition(":")
    if not sep or not module or not attr:
        raise PlantError(f"expected 'module:Class' (e.g. mypackage.plants:MyPlant), got {target!r}")
    try:
        obj = importlib.import_module(module)
    except ModuleNotFoundError as err:
        raise PlantError(f"no module {err.name!r} to import") from None
    except (Exception, SystemExit) as err:   # the module's own code failed while importing it
        raise PlantError(f"importing {module} failed: {type(err).__name__}: {err}") from None
    for part in attr.split("."):
        if not hasattr(obj, part):
            raise PlantError(f"{module} has no attribute {attr!r}")
        obj = getattr(obj, part)
    return obj


def user_plant_class(target: str) -> type:
    """The user plant class `module:Class`, imported and checked to have the plant interface (nothing called).

    A Plant subclass, or a class defining f, g and dynamics: `sys:exit` or `os:abort` is refused, not run.

    Raises
    ------
    PlantError
        When the module cannot be imported, or the object is not such a class.
    """
    cls = _resolve(target)
    if not inspect.isclass(cls):
        raise PlantError(f"{target} is a {type(cls).__name__}, not a class; expected a subclass of "
                         "alsl_cli.model.plants.Plant")
    if not issubclass(cls, Plant):
        missing = [k for k in _METHODS if not callable(getattr(cls, k, None))]
        if missing:
            raise PlantError(f"class {cls.__name__} is not a subclass of alsl_cli.model.plants.Plant and lacks "
                             f"{', '.join(missing)} (a plant defines f(x), g(x), dynamics(x, u), n, m, position "
                             "and integrator)")
    return cls


def load_plant(target: str, params: dict | None = None) -> Plant:
    """The user plant `module:Class` built from its parameters (`Plant.parameters`) and checked with `check_plant`.

    The class is checked first (`user_plant_class`): nothing of the user's is called before it is known to be one.
    """
    cls = user_plant_class(target)
    # the user's code may raise anything, sys.exit() and KeyboardInterrupt included: it is the plant's error
    try:
        plant = cls(**(params or {}))
    except (Exception, SystemExit, KeyboardInterrupt) as err:
        args = ", ".join(f"{k}={v!r}" for k, v in (params or {}).items())
        raise PlantError(f"{cls.__name__}({args}) failed: {type(err).__name__}: {err}") from None
    try:
        check_plant(plant)
    except PlantError:
        raise
    except (Exception, SystemExit, KeyboardInterrupt) as err:   # e.g. a property of the user's class that raises
        raise PlantError(f"checking {cls.__name__} failed: {type(err).__name__}: {err}") from None
    return plant


def _is_int(v) -> bool:
    return isinstance(v, int | np.integer) and not isinstance(v, bool)


# the batch sizes check_plant calls f and g with (besides one state): the compiled engine's 1, and a few more
_BATCHES = (3, 1, 2, 7)


def _batch(x: np.ndarray, b: int) -> np.ndarray:
    """b distinct states around x, (b, n)."""
    return x * (1.0 + 0.5 * np.arange(b))[:, None] * np.where(np.arange(b) % 2, -1.0, 1.0)[:, None]


def check_plant(plant) -> None:
    """Check a plant against the plant contract; raise PlantError where it fails.

    n, m must be integers >= 1, position must index states, integrator be euler or rk4, and f, g return finite
    real float arrays of shape (n,), (n, m) at a test state and (b, n), (b, n, m) for batches of b = 3, 1, 2, 7
    states (`_BATCHES`). A plant that declares `velocity` must have p' = x[velocity] with no input in the
    position rows.
    """
    name = type(plant).__name__
    missing = [k for k in (*_METHODS, *_ATTRS) if not hasattr(plant, k)]
    if missing:
        raise PlantError(f"{name} has no {', '.join(missing)}")
    n, m = plant.n, plant.m
    if not (_is_int(n) and _is_int(m) and n >= 1 and m >= 1):
        raise PlantError(f"{name} has n={n!r}, m={m!r}; expected integers >= 1 (states, inputs)")
    pos = plant.position
    if (not isinstance(pos, tuple | list) or not pos or not all(_is_int(i) and 0 <= i < n for i in pos)
            or len(set(pos)) != len(pos)):
        raise PlantError(f"{name}.position={pos!r}; expected distinct state indices in 0..{n - 1}")
    vel = getattr(plant, "velocity", ())
    if vel and (not isinstance(vel, tuple | list) or len(vel) != len(pos)
                or not all(_is_int(i) and 0 <= i < n for i in vel) or set(vel) & set(pos) or len(set(vel)) != len(vel)):
        raise PlantError(f"{name}.velocity={vel!r}; expected {len(pos)} distinct state indices in 0..{n - 1} other "
                         f"than position={tuple(pos)!r}")
    if plant.integrator not in ("euler", "rk4"):
        raise PlantError(f"{name}.integrator={plant.integrator!r}; expected 'euler' or 'rk4'")
    x = np.linspace(0.1, 0.3, n)   # a test state off the origin (a plant singular at 0 still shows its shapes)
    for what, arg in (("x", x), *((f"a batch of {b} state{'s' * (b > 1)}", _batch(x, b)) for b in _BATCHES)):
        lead = arg.shape[:-1]
        for fn, want in (("f", lead + (n,)), ("g", lead + (n, m))):
            try:
                out = np.asarray(getattr(plant, fn)(arg))
            except (Exception, SystemExit, KeyboardInterrupt) as err:
                raise PlantError(f"{name}.{fn}({what}) failed: {type(err).__name__}: {err}") from None
            if out.dtype.kind != "f":   # complex, int, bool, object: alsl computes in real floats
                raise PlantError(f"{name}.{fn}({what}) returns {out.dtype} values; expected real floats (float64)")
            if out.shape != want:
                raise PlantError(f"{name}.{fn}({what}) has shape {out.shape}; expected {want} for n={n}, m={m}")
            if not np.all(np.isfinite(out)):
                raise PlantError(f"{name}.{fn}({what}) is not finite")
    if vel:   # a second-order vehicle: p' = x[velocity], and the input acts on the velocity only
        f_p, g_p = np.asarray(plant.f(x), dtype=float)[list(pos)], np.asarray(plant.g(x), dtype=float)[list(pos)]
        if not (np.allclose(f_p, x[list(vel)], rtol=1e-9, atol=1e-12) and np.all(g_p == 0)):
            raise PlantError(f"{name}.velocity={tuple(vel)!r} but f's position rows are not x[velocity] or g's "
                             "position rows are not zero (a second-order vehicle has p' = v)")


def make_plant(name: str, params: dict | None = None, target: str | None = None) -> Plant:
    """The plant called `name` (plant.name) built from its parameters, or the user class `target` (name=custom).

    Parameters
    ----------
    name : str
        A registered plant (`PLANTS`) or ``"custom"``.
    params : dict, optional
        The plant's parameters (`Plant.parameters`), passed to its constructor.
    target : str, optional
        ``module:Class`` of a user plant (name=custom), built from `params` (its dataclass fields).

    Raises
    ------
    PlantError
        For an unknown name, or a plant that cannot be built (see `load_plant`).
    """
    if name in PLANTS:
        try:
            return PLANTS[name](**(params or {}))
        except PlantError:
            raise
        except (TypeError, ValueError) as err:
            raise PlantError(f"plant={name}: {err}") from None
    if name != "custom" or not target:
        raise PlantError(f"unknown plant {name!r}: expected one of {', '.join(sorted(PLANTS))} or custom "
                         "(with plant.target 'module:Class')")
    return load_plant(target, params)


def riccati(plant: Plant, x_lin: np.ndarray, Q: np.ndarray, R: np.ndarray, feedforward: bool) -> np.ndarray:
    """P of the algebraic Riccati equation of the error dynamics linearised at x_lin (the `lqr` critic start).

    With feedforward on an Euler plant (the planar UAV) the error dynamics are e' = u_hat, so A = 0. A plant may
    define its own (`Plant.lqr`: the unicycle's is in its control point). Raises PlantError when there is no
    stabilising solution (an unstabilisable (A, B) pair).
    """
    if isinstance(plant, Plant):
        return plant.lqr(np.asarray(x_lin, dtype=float), Q, R, feedforward)
    return _care(plant, x_lin, Q, R, feedforward)


def _care(plant, x_lin: np.ndarray, Q: np.ndarray, R: np.ndarray, feedforward: bool) -> np.ndarray:
    """The stabilising solution of the CARE of (A, B) = `linearise(plant, x_lin)` (A = 0: Euler with feedforward)."""
    A, B = linearise(plant, x_lin)
    if plant.integrator == "euler" and feedforward:
        A = np.zeros_like(A)
    return _solve_care(A, B, Q, R, x_lin)


def _solve_care(A, B, Q, R, x_lin) -> np.ndarray:
    from scipy.linalg import solve_continuous_are  # here, not at import: a CLI start-up needs no scipy

    try:
        P = solve_continuous_are(A, B, Q, R)
    except (np.linalg.LinAlgError, ValueError) as err:
        raise PlantError(f"the error dynamics linearised at x = {np.round(x_lin, 6).tolist()} have no stabilising "
                         f"Riccati solution ({err})") from None
    if not np.all(np.isfinite(P)):
        raise PlantError(f"the Riccati solution at x = {np.round(x_lin, 6).tolist()} is not finite")
    # scipy may return a finite P for an unstabilisable pair (an uncontrollable mode at 0, anisotropic Q: P ~ 1e8
    # on the unicycle): refuse one whose closed loop A - B R^-1 B^T P is not stable
    poles = np.linalg.eigvals(A - B @ np.linalg.solve(R, B.T @ P))
    if not np.all(poles.real < -1e-9 * max(1.0, float(np.max(np.abs(poles))))):
        raise PlantError(f"the error dynamics linearised at x = {np.round(x_lin, 6).tolist()} have no stabilising "
                         f"Riccati solution (closed-loop poles {np.round(poles, 6).tolist()})")
    return P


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
    """u_ff = g(x_d)^+ (x_d' - f(x_d)): least squares for under-actuated plants (THEORY.md §3)."""
    g = np.asarray(plant.g(x_d), dtype=float)
    rhs = xd_dot - plant.f(x_d)
    flat = g.reshape(-1, *g.shape[-2:])
    if np.all(flat == flat[0]):
        # a constant g (planar UAV, linear plants): one pseudo-inverse, not a batched SVD per time step
        return rhs @ np.linalg.pinv(flat[0]).T
    return np.einsum("...ij,...j->...i", np.linalg.pinv(g), rhs)
