"""What the step engines share (THEORY.md §7): events, settings, time grids, the loop state and the record buffers.

Both engines (`numpy_engine.NumpyEngine`, `numba_engine.NumbaEngine`) take one state (the online run) or a batch
of states (training episodes, `episodes.run_episodes`). Batch axes sit where each array is cheapest to use:

- in `LoopState` in front (x (*batch, n), W (*batch, d), Wu (*batch, p, m));
- in `Grids`, of the arrays that differ per episode (Z, Zd, Zdd, DE, DP), just before the last axis, where the draws
  are drawn (Z (T, Q, *batch, 2), DE (T, K, *batch, n));
- in `Buffers` in front (xs (*batch, T, n)), so that each episode's record is one contiguous block, which is what
  the compiled kernel writes.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import NamedTuple

import numpy as np

from alsl_cli.engine.step import desired_states, extrapolation_draws, reference_feedforward
from alsl_cli.model.consolidation import ConsolidationTerms
from alsl_cli.model.params import LearningParams
from alsl_cli.model.selection import SelectionWeights

__all__ = ["EVENT_NONE", "EVENT_SWITCH", "EVENT_SELECT", "EVENT_DIVERGED", "OnlineSettings", "S_TRAIN", "Grids",
           "LoopState", "Buffers", "make_grids", "check_batch"]

# what `advance` stopped at (both engines). The compiled kernel freezes these values in, and numba's cache
# checks kernel.py's own timestamp only: after changing one, touch kernel.py (or clear its __pycache__)
EVENT_NONE, EVENT_SWITCH, EVENT_SELECT, EVENT_DIVERGED = 0, 1, 2, 3


@dataclass(frozen=True)
class OnlineSettings:
    """Task switching, selection and consolidation settings of an online run, and the step engine."""

    consolidate: bool = True
    rule: str = "selected"     # bank tasks consolidated: selected (Eq. 17) | all (EWC) | random | exact | other
    pool: str = "all"          # all | offline (the offline bank only) | online (the run's finished tasks only)
    variant: str = "paper"     # paper | calibrated (THEORY.md §9)
    ahead: float = 2.0         # calibrated: seconds of reference the predicted encounter states cover
    spread: float = 0.0        # calibrated: metres off the reference the encounter states also sit
    max_cost: float = float("inf")   # a selected task is consolidated only if its J is at most this (relevance gate)
    recall: str = "pull"       # pull (Eq. 22: the EWC term) | start (the critic restarts at the recalled weights) | both
    normalise: bool = False    # calibrated: each Eq. 17 term divided by its spread over the candidates
    frame: str = "world"       # world | encounter: the critic's error monomials in each task's approach frame
    lam: float = 0.1
    m_sel: int = 2
    reset_per_task: bool = False
    switch: str = "proximity"
    hysteresis: float = 0.3
    schedule: tuple = ()
    probe: float = 0.5
    window: float = 2.0
    weights: SelectionWeights = SelectionWeights()
    fairness: str = "eq20"     # N_i of the fairness term: eq20 | eq19 (as printed) | run (this run's selections)
    fisher_normalised: bool = False   # the run's tasks' Fisher diagonals in the bank's form (bank.fisher)
    cov_floor: float = 0.0
    nodes: int = 32
    js: str = "table"
    states: int = 50
    record_every: int = 10
    diverge_error: float = 1e3
    diverge_weight: float = 1e6   # largest |W_i| of the critic (NaN fails this too)
    controller: str = "learned"  # learned (the actor) | nominal (u = u_ff - K e, THEORY.md §11)
    nominal_gain: float = 2.0
    shield: bool = False       # pass the control through the CBF-QP filter (cbf_qp, alsl_shielded)
    cbf_gamma: float = 2.0
    cbf_margin: float = 0.1    # metres added to the agent radius in the filter's safe sets
    engine: str = "numba"      # numba (compiled loop) | numpy (the reference implementation)
    chunk: int = 1000          # steps per engine call: the granularity of step timing and Ctrl-C
    probe_states: int = 256    # states a finished online task keeps (its Fisher diagonal is taken over them)


# Training episodes: one task on a schedule, no tracking-error bound (NaN, Inf and the weight bound stop them).
S_TRAIN = OnlineSettings(consolidate=False, switch="schedule", diverge_error=np.inf)


class Grids(NamedTuple):
    """Everything that depends on time only, precomputed once for the whole run (the kernel unpacks its fields).

    Attributes
    ----------
    t : ndarray, shape (T,)
        The step times, s.
    X_d, Xd_dot : ndarray, shape (T, n)
        The desired state x_d and its derivative x_d' at each step: the position reference lifted by the plant
        (`step.desired_states`).
    U_ff : ndarray, shape (T, m)
        The feedforward along the reference (zeros when feedforward is off).
    Z, Zd, Zdd : ndarray, shape (T, Q, *batch, 2)
        Every obstacle's position z_q (m), velocity z_q' (m/s) and acceleration z_q'' (m/s^2); a batch of episodes
        has one obstacle each.
    DE, DP : ndarray, shape (T, K, *batch, n)
        The extrapolation states' offsets in the error and in the position (K = 0: no extrapolation).
    lead : ndarray of int64, shape (T, K)
        Each extrapolation state's offset in time, in steps along the reference (extrapolation.ahead).
    sched : ndarray of int64, shape (T,)
        The scheduled obstacle index at each step (switch=schedule).
    """

    t: np.ndarray
    X_d: np.ndarray
    Xd_dot: np.ndarray
    U_ff: np.ndarray
    Z: np.ndarray
    Zd: np.ndarray
    Zdd: np.ndarray
    DE: np.ndarray
    DP: np.ndarray
    lead: np.ndarray
    sched: np.ndarray

    @property
    def batch(self) -> tuple[int, ...]:
        """The batch shape: () for one state, (B,) for B episodes."""
        return self.Z.shape[2:-1]

    def member(self, b: int) -> Grids:
        """Episode b's grids as one state's (contiguous copies of its obstacle and draws; the rest shared)."""
        own = lambda a: np.ascontiguousarray(a[:, :, b])  # noqa: E731
        return self._replace(Z=own(self.Z), Zd=own(self.Zd), Zdd=own(self.Zdd), DE=own(self.DE), DP=own(self.DP))


@dataclass
class LoopState:
    """The mutable state the engines advance in place.

    Attributes
    ----------
    x : ndarray, shape (*batch, n)
        The plant state.
    W : ndarray, shape (*batch, d)
        The critic weights.
    Wu : ndarray, shape (*batch, p, m)
        The actor weights.
    cur : int
        The current task's obstacle index (-1 before the first task).
    start : int
        The step the current task started at.
    selected : bool
        Whether the current task's selection (Eq. 17-20) has been made.
    cons : ConsolidationTerms
        The consolidation pull of Eq. 22 for the current task, shape (d,) each.
    frame : ndarray, shape (n, n)
        The current task's frame T (the identity: the world frame).
    """

    x: np.ndarray
    W: np.ndarray
    Wu: np.ndarray
    cur: int = -1
    start: int = 0
    selected: bool = False
    cons: ConsolidationTerms | None = None
    frame: np.ndarray | None = None


class Buffers(NamedTuple):
    """What the engines record at every step (the kernel unpacks its fields).

    Attributes
    ----------
    xs : ndarray, shape (*batch, T, n)
        The state at the start of each step.
    us : ndarray, shape (*batch, T, m)
        The control applied.
    ehjb : ndarray, shape (*batch, T)
        The HJB residual e_HJB (Eq. 14) at the state.
    bq : ndarray, shape (*batch, T, Q)
        Every obstacle's safe-set value b_q, m^2.
    cq : ndarray, shape (*batch, T, Q)
        Every obstacle's clearance, m (negative: a collision).
    Wall : ndarray, shape (*batch, T, d)
        The critic weights at each step, before the step's update.
    infeasible : ndarray of bool, shape (*batch, T)
        The CBF-QP filter had no feasible point (the control passed unfiltered).
    """

    xs: np.ndarray
    us: np.ndarray
    ehjb: np.ndarray
    bq: np.ndarray
    cq: np.ndarray
    Wall: np.ndarray
    infeasible: np.ndarray

    @staticmethod
    def empty(batch: tuple[int, ...], steps: int, n: int, m: int, nq: int, d: int) -> Buffers:
        """Buffers of NaN (never recorded) for `steps` steps; infeasible all False."""
        full = lambda *shape: np.full(batch + (steps,) + shape, np.nan)  # noqa: E731
        return Buffers(full(n), full(m), full(), full(nq), full(nq), full(d), np.zeros(batch + (steps,), dtype=bool))

    def member(self, b: int) -> Buffers:
        """Episode b's buffers (views: the kernel writes into the batch's arrays)."""
        return Buffers(*(a[b] for a in self))


def check_batch(g: Grids, S: OnlineSettings, consolidate: bool) -> None:
    """Refuse what a batch of episodes cannot run: its events would stop every episode at once.

    Raises
    ------
    ValueError
        When the grids have a batch axis and the settings switch by proximity, select, or filter the control.
    """
    if g.batch and (S.switch != "schedule" or consolidate or S.shield):
        raise ValueError("a batch of episodes runs one scheduled task, without selection or the CBF-QP filter")


def make_grids(plant, reference, obstacles, P: LearningParams, S: OnlineSettings, horizon, dt, rng) -> Grids:
    """Precompute the desired states, feedforward, obstacle motions, extrapolation draws and schedule on the grid.

    Parameters
    ----------
    plant, reference, obstacles
        The run's plant, reference and obstacles (Q of them; none: tracking only).
    P : LearningParams
        Feedforward on or off and the extrapolation draws' sizes.
    S : OnlineSettings
        The switching rule and schedule.
    horizon, dt : float
        The run's length and time step, s: T = horizon / dt + 1 steps.
    rng : numpy.random.Generator
        The extrapolation draws' stream.

    Returns
    -------
    Grids
        One state's grids (no batch axes).
    """
    steps = int(round(horizon / dt)) + 1
    t = np.arange(steps) * dt
    # (steps, obstacles, 2); a scenario without obstacles (tracking only) has an empty obstacle axis
    Z, Zd, Zdd = (np.stack([getattr(ob.motion, what)(t) for ob in obstacles], axis=1) if obstacles
                  else np.zeros((steps, 0, 2)) for what in ("position_at", "velocity_at", "acceleration_at"))
    DE, DP, lead = extrapolation_draws(rng, P, (steps, P.extrapolation, plant.n), dt)
    sched = np.zeros(steps, dtype=np.int64)
    if S.switch == "schedule":
        names = [ob.name for ob in obstacles]
        for ta, name in sorted((float(a), b) for a, b in S.schedule):
            sched[t >= ta - 1e-12] = names.index(name)
    X_d, Xd_dot = desired_states(plant, reference, t)
    return Grids(t, X_d, Xd_dot, reference_feedforward(plant, reference, t, P), Z, Zd, Zdd, DE, DP, lead, sched)
