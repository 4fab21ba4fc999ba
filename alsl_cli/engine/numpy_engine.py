"""The reference step engine in plain numpy, over one state or a batch of episodes.

It takes the step of `step.learn_step` (THEORY.md §7) with task detection, the selection event, the CBF-QP filter and
the divergence check. A user plant runs behind `checked_plant`: a call of its f or g that raises (sys.exit
included) or returns complex or mis-shaped values stops the run as a `PlantFault` naming the plant and the call.
"""

from __future__ import annotations

import copy
import functools

import numpy as np

from alsl_cli.engine.state import (
    EVENT_DIVERGED,
    EVENT_NONE,
    EVENT_SELECT,
    EVENT_SWITCH,
    Buffers,
    Grids,
    LoopState,
    OnlineSettings,
    check_batch,
)
from alsl_cli.engine.step import learn_step
from alsl_cli.model.barrier import BarrierPoint, barrier_at
from alsl_cli.model.basis import Basis, Context
from alsl_cli.model.obstacles import clearance
from alsl_cli.model.params import LearningParams
from alsl_cli.model.plants import Plant, integrate
from alsl_cli.model.shield import cbf_constraints, qp_filter, shield_radius

__all__ = ["PlantFault", "checked_plant", "ahead_context", "NumpyEngine"]


class PlantFault(Exception):
    """A call of a user plant's method failed mid-run: it raised (SystemExit included) or broke the plant contract.

    Parameters
    ----------
    target : str
        The plant's class as plant.target names it, ``module:Class``.
    call : str
        The call, e.g. ``f(x)``.
    what : str
        What went wrong, e.g. ``raised ValueError: out of range``.
    step : int, optional
        The run's step when it happened (None: outside the time loop).
    """

    def __init__(self, target: str, call: str, what: str, step: int | None = None):
        super().__init__(target, call, what, step)
        self.target, self.call, self.what, self.step = target, call, what, step

    def __str__(self) -> str:
        return f"plant.target={self.target!r}: {self.call} {self.what}"

    def at(self, step: int) -> PlantFault:
        """The same fault at the run's step `step` (kept if already known)."""
        return self if self.step is not None else PlantFault(self.target, self.call, self.what, step)


# The plant contract of the methods a user plant may define, checked at every call: the trailing shape of the
# result for (n, m), after the batch axes of the state (the first argument); None: only that the call returns
# (lift's pair of arrays and barrier_point's object are checked where they are used).
_RETURNS = {"f": lambda n, m: (n,), "g": lambda n, m: (n, m), "dynamics": lambda n, m: (n,),
            "nominal": lambda n, m: (m,), "lift": None, "barrier_point": None}


def _checked(method, target: str, name: str, trailing: tuple[int, ...] | None, finite: bool):
    """`method` (bound) raising PlantFault when it raises or its result breaks the contract.

    The result must be real numbers of the contract's shape (with `finite`, also finite where the arguments are);
    it is returned unchanged (the numbers are the plant's). With `trailing` None, only a raise is a fault.
    """
    shown = f"{name}(x)" if trailing is not None else f"{name}(...)"

    @functools.wraps(method)
    def call(*args):
        try:
            out = method(*args)
            arr = None if trailing is None else np.asarray(out)
        except (Exception, SystemExit) as err:   # KeyboardInterrupt is Ctrl-C: the run is interrupted, not failed
            raise PlantFault(target, shown, f"raised {type(err).__name__}: {err}") from None
        if arr is None:
            return out
        x = args[0]
        want = np.shape(x)[:-1] + trailing
        if arr.dtype.kind not in "biuf":
            raise PlantFault(target, f"{name}(x)", f"returned {arr.dtype} values for x of shape {np.shape(x)}; "
                                                   "expected real numbers")
        if arr.shape != want:
            raise PlantFault(target, f"{name}(x)", f"returned shape {arr.shape} for x of shape {np.shape(x)}; "
                                                   f"expected {want}")
        if finite and not np.all(np.isfinite(arr)) and all(np.all(np.isfinite(a)) for a in (x, *args)):
            raise PlantFault(target, f"{name}(x)", f"returned a non-finite value at x = {np.round(x, 4).tolist()}")
        return out
    call.checks_finite = finite
    return call


def checked_plant(plant: Plant, finite: bool = False) -> Plant:
    """A user plant whose f and g (and dynamics, nominal where it defines its own) check every call; alsl's as it is.

    A shallow copy of the plant, its methods bound to the copy (so f calling self.g is checked too); a plant checked
    so already is returned as it is; a class whose instances take no attributes (__slots__) runs unchecked.

    Parameters
    ----------
    plant : Plant
    finite : bool
        Also refuse a non-finite result of finite arguments (a diagnosis: a plant may overflow where a run
        diverges).

    Returns
    -------
    Plant
        Of the same class and parameters: the same numbers, or a `PlantFault`.
    """
    cls = type(plant)
    if (cls.__module__.split(".")[0] == "alsl_cli"
            or getattr(getattr(plant, "__dict__", {}).get("f"), "checks_finite", None) == finite):
        return plant
    checked = copy.copy(plant)
    target = f"{cls.__module__}:{cls.__qualname__}"
    try:
        for name, trailing in _RETURNS.items():
            if name in ("f", "g") or getattr(cls, name) is not getattr(Plant, name):
                bound = getattr(cls, name).__get__(checked, cls)
                if not callable(bound):   # a property standing for the method: its value is what the plant gives
                    continue
                object.__setattr__(checked, name, _checked(bound, target, name,
                                                           trailing and trailing(plant.n, plant.m), finite))
    except AttributeError:
        return plant
    return checked


def ahead_context(g: Grids, k: int, lead: np.ndarray, cur: int, e: np.ndarray,
                  look: BarrierPoint) -> tuple[Context, np.ndarray]:
    """The contexts of the extrapolation states lead[j] steps on (clipped to the grid), carrying the error e.

    Parameters
    ----------
    g : Grids
        The run's grids.
    k : int
        The current step.
    lead : ndarray of int, shape (K,)
        Each state's offset in steps.
    cur : int
        The current task's obstacle (-1: none, z = 0).
    e : ndarray, shape (*batch, n)
        The current tracking error.
    look : BarrierPoint
        The plant's barrier point: the contexts carry the obstacle's point (`BarrierPoint.anchor`).

    Returns
    -------
    Context
        With leading axes (K, *batch).
    ndarray, shape (K, *batch, m)
        The feedforward at those times.
    """
    kk = np.minimum(k + lead, len(g.t) - 1)
    lead_shape = (len(kk),) + e.shape[:-1]

    def later(a):   # a[kk] (K, c), broadcast over the batch axes
        return np.broadcast_to(a[kk].reshape((len(kk),) + (1,) * (e.ndim - 1) + a.shape[1:]), lead_shape + a.shape[1:])

    z, z_dot = (look.anchor(g.Z[kk, cur], g.Zd[kk, cur], g.Zdd[kk, cur]) if cur >= 0
                else (np.zeros(lead_shape + (2,)), np.zeros(lead_shape + (2,))))
    x_d = later(g.X_d)
    return Context(x_d + e, x_d, later(g.Xd_dot), z, z_dot), later(g.U_ff)


class NumpyEngine:
    """The reference step engine: plain numpy, one step at a time, the same events as the compiled kernel.

    The state may carry a leading batch axis (training episodes, one obstacle each): every step is then taken for
    all episodes at once. A batch runs one task on a schedule without selection and without the CBF-QP filter.

    Parameters
    ----------
    template : Basis
        The critic basis; each task evaluates it with its obstacle's shape and frame.
    plant : Plant
        The plant.
    obstacles : list of Obstacle
        The scene's obstacles (a batch: the one whose shape every episode's obstacle has).
    agent_radius : float
        The agent's radius, m.
    P : LearningParams
        Cost, rates, normalisation, floors, barrier.
    S : OnlineSettings
        Switching, control, shield and divergence settings.
    g : Grids
        The run's grids.
    dt : float
        The time step, s.
    consolidate : bool
        Whether the selection event is raised (after the probe period of each task).
    n_bank : int
        The bank's size (no selection from an empty bank); the online run updates it as tasks join.
    """

    name = "numpy"

    def __init__(self, template: Basis, plant: Plant, obstacles: list, agent_radius: float, P: LearningParams,
                 S: OnlineSettings, g: Grids, dt: float, consolidate: bool, n_bank: int):
        check_batch(g, S, consolidate)
        self.template, self.obstacles, self.ra, self.P, self.S = template, obstacles, agent_radius, P, S
        self.plant = checked_plant(plant)
        self.g, self.dt, self.consolidate, self.n_bank = g, dt, consolidate, n_bank
        self.pos = list(plant.position)
        self.probe_steps = S.probe / dt
        # the obstacles' points where the barrier looks (the obstacles themselves unless the plant looks ahead)
        self.look = plant.barrier_point()
        self.Za, self.Zad = self.look.anchor(g.Z, g.Zd, g.Zdd)

    def warmup(self) -> float:
        """Nothing to compile: 0 s."""
        return 0.0

    def advance(self, k0: int, k_stop: int, st: LoopState, out: Buffers) -> tuple[int, int, int]:
        """Run steps k0..k_stop-1 in place on st and out; stop early at an event.

        Returns
        -------
        k : int
            The step to continue from (an event's step; after divergence, the step after the one that broke a
            bound).
        event : int
            EVENT_NONE, EVENT_SWITCH, EVENT_SELECT or EVENT_DIVERGED.
        candidate : int
            The obstacle switched to; the current one otherwise; after divergence in a batch, the first episode
            that diverged.

        Raises
        ------
        PlantFault
            A call of a user plant failed (`checked_plant`), with the step it failed in.
        """
        g, P, S = self.g, self.P, self.S
        steps = len(g.t)
        k = k0
        try:
            for k in range(k0, k_stop):
                p = st.x[..., self.pos]
                c_all = np.moveaxis(np.array([clearance(p, g.Z[k, q], ob.shape, self.ra)
                                              for q, ob in enumerate(self.obstacles)]), 0, -1)
                if not self.obstacles:   # tracking only: no tasks
                    pass
                elif S.switch == "proximity":
                    cand = int(np.argmin(c_all))
                    if st.cur < 0 or (cand != st.cur and c_all[cand] < c_all[st.cur] - S.hysteresis):
                        return k, EVENT_SWITCH, cand
                elif g.sched[k] != st.cur:
                    return k, EVENT_SWITCH, int(g.sched[k])
                if (self.consolidate and not st.selected and self.n_bank > 0 and k - st.start >= self.probe_steps
                        and k - st.start >= 2):
                    return k, EVENT_SELECT, st.cur
                # without a current obstacle (a scenario without obstacles) there is no barrier and z = 0, as in the kernel
                cur = st.cur
                basis = self.template.with_shape(self.obstacles[cur].shape if cur >= 0 else None).with_frame(st.frame)
                z, z_dot = (self.Za[k, cur], self.Zad[k, cur]) if cur >= 0 else (np.zeros(2), np.zeros(2))
                ctx = Context(st.x, np.broadcast_to(g.X_d[k], st.x.shape), np.broadcast_to(g.Xd_dot[k], st.x.shape),
                              z, z_dot)
                hq = [barrier_at(self.look, st.x, self.Za[k, q], ob.shape, self.ra, P.barrier)
                      for q, ob in enumerate(self.obstacles)]
                hb = (hq[cur][:2] if cur >= 0 else (0.0, np.zeros(2))) if basis.has_barrier else None
                draws = (g.DE[k], g.DP[k]) if g.DE.shape[1] else None
                ahead = (ahead_context(g, k, g.lead[k], st.cur, st.x - g.X_d[k], self.look)
                         if draws is not None and P.ahead > 0 else None)
                res = learn_step(basis, self.plant, ctx, g.U_ff[k], sum(h[0] for h in hq), st.W, st.Wu, P, st.cons,
                                 self.dt, draws, hb, ahead)
                u = res.u_hat
                if S.controller == "nominal":
                    u = self.plant.nominal(st.x, g.X_d[k], g.U_ff[k], S.nominal_gain)
                if S.shield:
                    A, c = cbf_constraints(self.plant, st.x, g.Z[k], g.Zd[k], g.Zdd[k], [ob.shape for ob in self.obstacles],
                                           shield_radius(self.plant, self.ra, S.cbf_margin), P.barrier.box_p, S.cbf_gamma)
                    u, feasible = qp_filter(u, A, c)
                    out.infeasible[k] = not feasible
                out.xs[..., k, :], out.us[..., k, :], out.ehjb[..., k], out.Wall[..., k, :] = st.x, u, res.e_hjb, st.W
                out.cq[..., k, :] = c_all
                out.bq[..., k, :] = np.moveaxis(np.array([h[2] for h in hq]), 0, -1)
                st.W[:], st.Wu[:] = res.W, res.Wu
                if k < steps - 1:
                    st.x[:] = integrate(self.plant, st.x, u, self.dt)
                bad = (~(np.all(np.isfinite(st.x), axis=-1) & np.all(np.abs(st.W) <= S.diverge_weight, axis=-1))
                       | (np.linalg.norm(st.x - g.X_d[k], axis=-1) > S.diverge_error))
                if bad.any():
                    return k + 1, EVENT_DIVERGED, int(np.argmax(bad)) if g.batch else st.cur
        except PlantFault as fault:   # the step it failed in: the run keeps the steps before it
            raise fault.at(k) from None
        return k_stop, EVENT_NONE, st.cur
