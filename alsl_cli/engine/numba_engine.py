"""The compiled step engine: the arguments of `kernel.advance` and the engine that calls it.

The arguments are named tuples, the fixed ones built by one function (`pack`); the engine calls the kernel on one
state or on each episode of a batch.

numba compiles `kernel.advance` for the types of these tuples, so every field keeps one type: float fields are
Python floats (float64), integer fields Python ints (int64), arrays float64 or int64, C-contiguous. The kernel is
handed their contents as plain tuples, which it unpacks in field order (tests/test_twins.py checks that the names
it unpacks are the fields): numba types a plain tuple in C but a named one in Python, about 6 µs more per call,
which is 10 % of a 100-step chunk.
"""

from __future__ import annotations

import contextlib
import time
from typing import NamedTuple

import numpy as np

from alsl_cli.engine import compiling
from alsl_cli.engine.numpy_engine import NumpyEngine
from alsl_cli.engine.state import EVENT_NONE, Buffers, Grids, LoopState, OnlineSettings, check_batch
from alsl_cli.model.basis import Basis
from alsl_cli.model.consolidation import no_consolidation
from alsl_cli.model.params import LearningParams
from alsl_cli.model.plants import Plant
from alsl_cli.model.shield import shield_radius

__all__ = ["Loop", "Dynamics", "Learner", "Scene", "Rules", "Scratch", "pack", "scratch", "NumbaEngine",
           "make_engine", "user_plant_reason"]


class Loop(NamedTuple):
    """The state `advance` steps in place, and the task it is in (one state: no batch axes).

    Attributes
    ----------
    x : ndarray, shape (n,)
        The plant state (updated in place).
    W : ndarray, shape (d,)
        The critic weights (updated in place).
    Wu : ndarray, shape (p, m)
        The actor weights (updated in place).
    frame : ndarray, shape (n, n)
        The current task's frame T (the identity: the world frame).
    cur : int
        The current task's obstacle index (-1: none yet).
    start : int
        The step the current task started at.
    selected : bool
        Whether the current task's selection has been made.
    n_bank : int
        The bank's size (no selection from an empty bank).
    cons_A, cons_c : ndarray, shape (d,)
        The consolidation pull A W - c of Eq. 22.
    """

    x: np.ndarray
    W: np.ndarray
    Wu: np.ndarray
    frame: np.ndarray
    cur: int
    start: int
    selected: bool
    n_bank: int
    cons_A: np.ndarray
    cons_c: np.ndarray


class Dynamics(NamedTuple):
    """The plant x' = f(x) + g(x) u (Eq. 1) as the kernel's `_f_into`/`_g_into` read it.

    Attributes
    ----------
    code : int
        The plant's branch (`Plant.kernel_code`): 0 planar UAV, 1 linear, 2 Eq. 29, 3 VL2010, 4 double integrator,
        5 unicycle; -1 a user plant, whose f and g are `f_fn` and `g_fn`.
    params : ndarray
        The plant's parameters its branch reads: the planar UAV's wind w (m/s, f = w), the double integrator's
        [drag] (1/m), the unicycle's [lookahead] (m, its nominal law), a user plant's theta (its float fields in
        the generated module's order, `userplant.CompiledPlant.theta`); zeros for the others.
    A : ndarray, shape (n, n)
        The linear plant's f = A x (zeros for the others).
    B : ndarray, shape (n, m)
        The constant input matrix g of the planar UAV, the linear plant and the double integrator (zeros for
        the others).
    vel : ndarray of int64, shape (2,)
        The planar velocity components (`Plant.velocity`; the position's for a first-order plant, unused there).
    tau : float
        The barrier point's look-ahead, s (`Plant.barrier_point`; 0: the position itself).
    order : int
        The position's relative degree (`Plant.relative_degree`): the shield's and the nominal law's branch.
    head : int
        The heading's state component when the barrier point sits ahead along it (`BarrierPoint.heading`, the
        unicycle's control point q = p + l [cos, sin]); -1: none.
    ell : float
        That offset l, m (`BarrierPoint.offset`; 0 without a heading).
    f_fn : numba first-class function, `userplant.F_TYPE`
        A user plant's compiled f, f_fn(x, params, out) (`userplant.compile_plant`); `userplant.no_f` (never
        called) for a built-in plant. Every plant's value has the same type, so a new user plant reuses the
        compiled `advance`.
    g_fn : numba first-class function, `userplant.G_TYPE`
        A user plant's compiled g, g_fn(x, params, out) with out (n, m); `userplant.no_g` for a built-in plant.
    """

    code: int
    params: np.ndarray
    A: np.ndarray
    B: np.ndarray
    vel: np.ndarray
    tau: float
    order: int
    head: int
    ell: float
    f_fn: object
    g_fn: object


class Learner(NamedTuple):
    """The critic and actor bases and their update laws (THEORY.md §5-6, Eq. 16, 22, 25-28).

    Attributes
    ----------
    kind : int
        The basis kind's branch (`Basis.kernel_code`): 0 error, 1 error_barrier, 2 poly_relpos.
    exps : ndarray of int64, shape (d_p, dim xi)
        The critic's monomial exponents (d_p polynomial features).
    aexps : ndarray of int64, shape (p_a, dim xi)
        The actor's monomial exponents.
    pos : ndarray of int64, shape (2,)
        The state components that are the planar position.
    has_barrier : bool
        Whether the barrier h of the current obstacle is a further critic feature (and dh/dx actor features).
    Q, R_inv : ndarray, shapes (n, n), (m, m)
        The cost's state weight and the inverse of its control weight.
    critic_rate, actor_rate : float
        The learning rates alpha_c (Eq. 16) and alpha_u (Eq. 28), 1/s.
    norm_power : float
        The power k of the normalisation (1 + sigma^T sigma)^k of Eq. 16.
    floor_idx : ndarray of int64, shape (F,)
        The critic weights kept at or above a floor (THEORY.md §5).
    floors : ndarray, shape (F,)
        Their floors.
    semi_implicit : bool
        The consolidation pull taken implicitly (Eq. 22; see `consolidation.consolidated_step`).
    u_max : float
        The actor's saturation |u_hat| <= u_max.
    quad : ndarray of int64, shape (q, 3)
        critic.floor_form=eigen: the quadratic error monomials (weight k, i, j) whose matrix P is kept at
        eigenvalues >= eig_floor (`LearningParams.quad`); no rows: no such projection.
    eig_floor : float
        That smallest eigenvalue.
    """

    kind: int
    exps: np.ndarray
    aexps: np.ndarray
    pos: np.ndarray
    has_barrier: bool
    Q: np.ndarray
    R_inv: np.ndarray
    critic_rate: float
    actor_rate: float
    norm_power: float
    floor_idx: np.ndarray
    floors: np.ndarray
    semi_implicit: bool
    u_max: float
    quad: np.ndarray
    eig_floor: float


class Scene(NamedTuple):
    """The obstacles' shapes, safe sets and barriers (Eq. 2, 5, THEORY.md §2) and the CBF-QP filter's safe sets.

    Attributes
    ----------
    shapes : ndarray of int64, shape (Q,)
        Each obstacle's shape branch (`Shape.kernel_code`): 0 disk, 1 box.
    halves : ndarray, shape (Q, 2)
        The safe sets' inflated half sizes, m (`Shape.geometry` with the agent radius).
    scales : ndarray, shape (Q,)
        The safe sets' scale L^2, m^2.
    extents : ndarray, shape (Q, 2)
        The physical half extents, m (the clearance).
    agent_radius : float
        The agent's radius, m.
    box_p : float
        The superellipse's p-norm of a box's safe set.
    gain, eps : float
        The barrier's gain k and the floor of b in h = k c / max(b, eps).
    sense_on, sense_off : float
        The sensing cut-off's band, m of pseudo-clearance.
    linear : bool
        Below b = eps, h's tangent at eps continued (barrier.continuation=linear) instead of h clamped.
    shield_halves : ndarray, shape (Q, 2)
        The filter's safe sets' half sizes (the agent radius plus cbf_margin plus the barrier point's offset), m.
    shield_scales : ndarray, shape (Q,)
        Their scales L^2, m^2.
    """

    shapes: np.ndarray
    halves: np.ndarray
    scales: np.ndarray
    extents: np.ndarray
    agent_radius: float
    box_p: float
    gain: float
    eps: float
    sense_on: float
    sense_off: float
    linear: bool
    shield_halves: np.ndarray
    shield_scales: np.ndarray


class Rules(NamedTuple):
    """The time step, the events and the controller (THEORY.md §9-11).

    Attributes
    ----------
    dt : float
        The time step, s.
    switch : int
        Task detection: 0 proximity (the nearest obstacle, with hysteresis), 1 the schedule.
    hysteresis : float
        How much nearer (m of clearance) a new obstacle must be to switch.
    probe_steps : float
        The probe period before a task's selection, in steps.
    consolidate : bool
        Whether the selection event is raised.
    diverge_error : float
        The tracking error |x - x_d| that stops a run as diverged, m.
    diverge_weight : float
        The critic weight |W_i| that stops a run as diverged.
    nominal : bool
        The nominal controller u = u_ff - K e instead of the actor (THEORY.md §11).
    shield : bool
        The control passes through the CBF-QP filter.
    nominal_gain : float
        The nominal controller's K, 1/s.
    cbf_gamma : float
        The filter's decay rate gamma, 1/s.
    """

    dt: float
    switch: int
    hysteresis: float
    probe_steps: float
    consolidate: bool
    diverge_error: float
    diverge_weight: float
    nominal: bool
    shield: bool
    nominal_gain: float
    cbf_gamma: float


class Scratch(NamedTuple):
    """The buffers `advance` works in (it allocates nothing itself); see `scratch` for their shapes."""

    per_obstacle: tuple
    hjb: tuple
    vectors: tuple
    matrices: tuple
    qp: tuple


def scratch(n: int, m: int, d: int, nq: int, nv: int, pu: int, pa: int) -> Scratch:
    """The kernel's scratch buffers for n states, m inputs, d critic and pu actor features, nq obstacles.

    nv is the dimension of the monomials' argument xi, pa the number of actor monomials. Their layout is what
    `kernel.advance` unpacks: per obstacle (h, dh/dx, dh/dy, b, clearance), the HJB terms' work (`kernel._hjb_into`),
    the step's vectors and matrices, and the QP filter's work (`kernel._qp_filter`).
    """
    z = np.zeros
    return Scratch((z(nq), z(nq), z(nq), z(nq), z(nq)),
                   (z(d), z((d, n)), z(d), z(nv), z((d, nv)), z(n), z((n, m)), z(d), z(m)),
                   (z(d), z(d), z(d), z(pu), z(m), z(m), z(n), z(n), z(n), z(n), z(n), z(n), z(n), z(2), z(2), z(n),
                    z(n), z(m), z(d), z(m), z(m), z(2), z(2), z(n), z(m)),
                   (z((d, m)), z((d, m)), z((pa, nv)), z((n, m)), z((n, n)), z((n, n))),
                   (z((nq, m)), z(nq), z(m), z(m), z((2, 2)), z(2)))


def _pairs(rows: list) -> np.ndarray:
    """(obstacles, 2) per-obstacle half sizes, also for a scenario without obstacles (the kernel wants 2-D)."""
    return np.array(rows, dtype=float).reshape(len(rows), 2)


def _geometry(obstacles: list, radius: float, box_p: float) -> tuple[np.ndarray, np.ndarray]:
    """The obstacles' safe-set half sizes (Q, 2) and scales (Q,) for an agent of the given radius."""
    geo = [ob.shape.geometry(radius, box_p) for ob in obstacles]
    return _pairs([h for h, _ in geo]), np.array([sc for _, sc in geo], dtype=float)


def _dynamics(plant: Plant) -> Dynamics:
    """The plant's kernel code and its constant parts (zeros where the plant has none).

    A user plant (no kernel code of its own) gets code -1, its compiled f and g and their theta
    (`userplant.compile_plant`; `NumbaEngine.supports` has said it compiles).
    """
    from alsl_cli.engine import userplant

    code = type(plant).compiled_code()
    n, m = plant.n, plant.m
    if code is None:
        compiled, why = userplant.compile_plant(plant)
        if compiled is None:
            raise ValueError(f"plant {type(plant).__name__}'s {why}")
        code, params, (f_fn, g_fn) = -1, compiled.theta, (compiled.f_fn, compiled.g_fn)
        A = np.zeros((n, n))
    else:
        params = np.array(plant.kernel_params(), dtype=float)
        f_fn, g_fn = userplant.builtin_functions()
        A = np.array(getattr(plant, "A", np.zeros((n, n))), dtype=float)
    # copies, writable and C-ordered for every plant: a read-only B (the planar UAV's) is another kernel signature,
    # and numba compiled the whole kernel again for it
    B = np.array(plant.g(np.zeros(n)), dtype=float) if code in (0, 1, 4) else np.zeros((n, m))
    look = plant.barrier_point()
    # the velocity the HOCBF and the PD law read (a second-order plant's own, also when its point looks nowhere)
    vel = look.velocity if look.ahead else (plant.velocity if plant.relative_degree == 2 else look.position)
    return Dynamics(code, params, A, B, np.asarray(vel, dtype=np.int64),
                    float(look.lookahead if look.ahead else 0.0), int(plant.relative_degree),
                    int(look.heading) if look.turns else -1, float(look.offset) if look.turns else 0.0, f_fn, g_fn)


def pack(template: Basis, plant: Plant, obstacles: list, agent_radius: float, P: LearningParams,
         S: OnlineSettings, dt: float, consolidate: bool) -> tuple[Dynamics, Learner, Scene, Rules]:
    """The kernel's fixed arguments for a run: the plant, the learner, the scene and the rules.

    Parameters
    ----------
    template : Basis
        The critic basis (its kind, exponents and position components).
    plant : Plant
        A plant the kernel runs (`NumbaEngine.supports`): a kernel code, or a user plant whose f and g compile.
    obstacles : list of Obstacle
        The scene's obstacles.
    agent_radius : float
        The agent's radius, m.
    P : LearningParams
        Cost, rates, normalisation, floors, barrier.
    S : OnlineSettings
        Switching, control, shield and divergence settings.
    dt : float
        The time step, s.
    consolidate : bool
        Whether the selection event is raised.

    Returns
    -------
    Dynamics, Learner, Scene, Rules
    """
    b = P.barrier
    halves, scales = _geometry(obstacles, agent_radius, b.box_p)
    shield_halves, shield_scales = _geometry(obstacles, shield_radius(plant, agent_radius, S.cbf_margin), b.box_p)
    return (_dynamics(plant),
            Learner(template.kernel_code, template.exponents.astype(np.int64),
                    template.actor_exponents.astype(np.int64), np.asarray(template.position[:2], dtype=np.int64),
                    template.spec.barrier, P.Q, P.R_inv, float(P.critic_rate), float(P.actor_rate),
                    float(P.norm_power), P.floor_idx.astype(np.int64), P.floors.astype(float),
                    bool(P.semi_implicit), float(P.u_max), P.quad.astype(np.int64).reshape(-1, 3),
                    float(P.eig_floor)),
            Scene(np.array([ob.shape.kernel_code for ob in obstacles], dtype=np.int64), halves, scales,
                  _pairs([ob.shape.half_extent() for ob in obstacles]), float(agent_radius), float(b.box_p),
                  float(b.gain), float(b.eps), float(b.sense_on), float(b.sense_off), b.continuation == "linear",
                  shield_halves, shield_scales),
            Rules(float(dt), 0 if S.switch == "proximity" else 1, float(S.hysteresis), float(S.probe / dt),
                  bool(consolidate), float(S.diverge_error), float(S.diverge_weight), S.controller == "nominal",
                  bool(S.shield), float(S.nominal_gain), float(S.cbf_gamma)))


class NumbaEngine:
    """The compiled engine: `kernel.advance` over the built-in plants and bases, the same events as NumpyEngine.

    It calls the copy of the kernel with the run's switches (`variants.kernel_for`): the same step, compiled
    without the other plants' and controllers' branches.

    A batch of episodes (see `NumpyEngine`) runs episode by episode, each through the whole chunk.
    The parameters are NumpyEngine's.
    """

    name = "numba"

    def __init__(self, template: Basis, plant: Plant, obstacles: list, agent_radius: float, P: LearningParams,
                 S: OnlineSettings, g: Grids, dt: float, consolidate: bool, n_bank: int):
        from alsl_cli.engine import variants

        check_batch(g, S, consolidate)
        self.batched = bool(g.batch)
        # one state's grids per call: the batch's episodes each
        self.grids = [tuple(g.member(b)) for b in range(g.batch[0])] if g.batch else [tuple(g)]
        self.args = pack(template, plant, obstacles, agent_radius, P, S, dt, consolidate)
        dynamics, learner, _, rules = self.args
        # the kernel with this run's plant, basis and controller only (compile time; `variants`)
        self.kernel = variants.kernel_for(variants.switches(dynamics, learner, rules, g))
        self.fixed = tuple(tuple(a) for a in self.args)
        self.n_bank = n_bank
        self._compiled = False
        n, m, d = plant.n, plant.m, template.d
        self.work = tuple(scratch(n, m, d, len(obstacles), template.xi_dim,
                                  len(template.actor_exponents) + (n if template.has_barrier else 0),
                                  len(template.actor_exponents)))

    # the shapes kernel._safe_set and kernel._clearance have branches for (Shape.kernel_code): disk, box
    SHAPE_CODES = frozenset({0, 1})

    @classmethod
    def supports(cls, plant, obstacles=()) -> bool:
        """Whether the kernel has the plant's dynamics and every obstacle's shape; every basis kind it has.

        The plant's class declares a kernel code (`Plant.compiled_code`) or is a user plant whose f and g compile
        (`user_plant_reason`), each shape's class one of SHAPE_CODES.
        """
        shapes_ok = all(getattr(type(ob.shape), "kernel_code", None) in cls.SHAPE_CODES for ob in obstacles)
        return shapes_ok and cls.plant_reason(plant) is None

    @classmethod
    def plant_reason(cls, plant) -> str | None:
        """Why the kernel cannot run the plant, as a clause after "plant X's"; None when it can.

        A built-in plant (its class declares a kernel code) runs. A user plant runs when the kernel reproduces
        everything the numpy engine asks of it (`user_plant_reason`) and its f and g compile
        (`userplant.compile_plant`, cached per process and on disk).

        Parameters
        ----------
        plant : Plant

        Returns
        -------
        str or None
        """
        if not isinstance(plant, Plant):
            return "class is not a subclass of alsl_cli.model.plants.Plant"
        if type(plant).compiled_code() is not None:
            return None
        why = user_plant_reason(plant)
        if why is not None:
            return why
        from alsl_cli.engine import userplant

        return userplant.compile_plant(plant)[1]

    def _call(self, grids: tuple, k0: int, k_stop: int, x, W, Wu, st: LoopState, out: Buffers):
        loop = Loop(x, W, Wu, st.frame, st.cur, st.start, st.selected, self.n_bank, st.cons.A, st.cons.c)
        # the first call compiles (or loads from numba's cache): with a linear inliner, at LLVM -O1 (`compiling`)
        with contextlib.nullcontext() if self._compiled else compiling.kernel_compile():
            got = self.kernel.advance(k0, k_stop, tuple(loop), grids, *self.fixed, tuple(out), self.work)
        self._compiled = True
        return got

    def warmup(self) -> float:
        """Compile (or load from numba's cache) with a call that runs no step; returns the seconds taken."""
        t0 = time.perf_counter()
        dynamics, learner, scene, _ = self.args
        (n, m), nq = dynamics.B.shape, scene.shapes.shape[0]
        d = learner.exps.shape[0] + int(learner.has_barrier)
        pu = learner.aexps.shape[0] + (n if learner.has_barrier else 0)
        st = LoopState(np.zeros(n), np.zeros(d), np.zeros((pu, m)), cur=0, cons=no_consolidation(d), frame=np.eye(n))
        self._call(self.grids[0], 0, 0, st.x, st.W, st.Wu, st, Buffers.empty((), 0, n, m, nq, d))
        return time.perf_counter() - t0

    def advance(self, k0: int, k_stop: int, st: LoopState, out: Buffers) -> tuple[int, int, int]:
        """Run steps k0..k_stop-1 in place on st and out; stop early at an event (see `NumpyEngine.advance`)."""
        if not self.batched:
            k, event, cand = self._call(self.grids[0], k0, k_stop, st.x, st.W, st.Wu, st, out)
            return int(k), int(event), int(cand)
        for b, grids in enumerate(self.grids):
            k, event, _ = self._call(grids, k0, k_stop, st.x[b], st.W[b], st.Wu[b], st, out.member(b))
            if event != EVENT_NONE:
                return int(k), int(event), b
        return k_stop, EVENT_NONE, st.cur


# the methods of Plant a user plant may not override for the kernel: it reproduces the base class's versions only
_FIXED_METHODS = ("dynamics", "nominal")


def user_plant_reason(plant: Plant) -> str | None:
    """Why the kernel cannot reproduce a user plant (no kernel code) apart from its f and g; None when it can.

    The kernel has the base class's `dynamics` (f + g u) and `nominal` law, RK4, a planar position of 2
    components, a planar velocity of 2 (a second-order plant: the PD law and the higher-order CBF read it) or
    none, and any `BarrierPoint` on that position.

    Parameters
    ----------
    plant : Plant

    Returns
    -------
    str or None
        A clause after "plant X's" (e.g. "nominal is its own: ...").
    """
    cls = type(plant)
    for name in _FIXED_METHODS:
        if getattr(cls, name) is not getattr(Plant, name):
            return (f"{name} is its own (the compiled engine has the built-in {name} only: Plant.{name})")
    if getattr(plant, "integrator", "rk4") != "rk4":
        return f"integrator is {plant.integrator!r} (the compiled engine integrates a user plant with rk4 only)"
    pos, vel = tuple(plant.position), tuple(plant.velocity)
    if len(pos) != 2:
        return f"position has {len(pos)} components (the compiled engine needs a planar position, 2)"
    if plant.relative_degree == 2 and len(vel) != 2:
        return f"velocity has {len(vel)} components (the compiled engine needs a planar velocity, 2)"
    try:
        look = plant.barrier_point()
    except Exception as err:   # noqa: BLE001 - the numpy engine will say it properly
        return f"barrier_point fails ({type(err).__name__}: {err})"
    if tuple(look.position) != pos or (look.ahead and len(look.velocity) != 2):
        return (f"barrier point {look} is not on its position {pos} (the compiled engine's point: position + "
                "lookahead velocity + offset along a heading)")
    return None


def make_engine(name: str, template: Basis, plant: Plant, obstacles: list, agent_radius: float, P: LearningParams,
                S: OnlineSettings, g: Grids, dt: float, consolidate: bool, n_bank: int):
    """The engine called `name`: numba where it supports the plant, else the numpy reference.

    A user plant whose compiled f and g differ from its numpy ones over this run's states (`scenario_reason`) runs
    on numpy too, with one warning line. The other parameters are NumpyEngine's.
    """
    compiling.guard_numba_cache()   # whichever engine: the model's cached helpers (divergence) compile in a run too
    numba = name == "numba" and NumbaEngine.supports(plant, obstacles)
    if numba and (why := scenario_reason(plant, g)) is not None:
        compiling.warn(f"plant {type(plant).__name__}'s {why}: it runs on the numpy engine, about 1 ms per step")
        numba = False
    cls = NumbaEngine if numba else NumpyEngine
    return cls(template, plant, obstacles, agent_radius, P, S, g, dt, consolidate, n_bank)


def scenario_reason(plant: Plant, g: Grids, count: int = 32) -> str | None:
    """Why a compiled user plant's f and g are not its numpy ones over a run's state range; None when they are.

    The states: `count` fixed draws, uniform over the box of the run's desired states widened by half its size
    and 1 on each side (where the run's states go). A built-in plant (its own kernel code) has nothing to check.

    Parameters
    ----------
    plant : Plant
        A plant `NumbaEngine.supports`.
    g : Grids
        The run's grids (their desired states X_d).
    count : int

    Returns
    -------
    str or None
        A clause after "plant X's", as `userplant.compile_plant`'s.
    """
    if type(plant).compiled_code() is not None:
        return None
    from alsl_cli.engine import userplant

    compiled, why = userplant.compile_plant(plant)
    if compiled is None:
        return why
    lo, hi = np.min(g.X_d, axis=0), np.max(g.X_d, axis=0)
    pad = 0.5 * (hi - lo) + 1.0
    states = np.random.default_rng(11).uniform(lo - pad, hi + pad, (count, plant.n))
    return userplant.disagreement(compiled, plant, states)
