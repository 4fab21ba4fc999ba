"""Run metrics (THEORY.md §13): collisions, clearances, tracking errors, control effort, per-task HJB figures, timing."""

from __future__ import annotations

import numpy as np

from alsl_cli.model.barrier import barrier_at
from alsl_cli.model.basis import Context
from alsl_cli.model.critic import e_hjb, floored, hjb_terms, sigma
from alsl_cli.model.plants import feedforward

__all__ = ["rmse", "rmse_state", "hjb_converge_time", "avoidance_side", "selection_relevance", "outcome_rank",
           "selection_outcome", "probe_terms", "probe_residual", "best_residual", "forgetting", "feedback_effort",
           "improvement", "trajectory_metrics", "window_metrics", "summarise"]


def rmse(e: np.ndarray) -> float:
    """sqrt(mean_t ||e(t)||^2); NaN for an empty window."""
    return float(np.sqrt(np.mean(np.sum(e * e, axis=-1)))) if len(e) else float("nan")


def rmse_state(x: np.ndarray, x_d: np.ndarray) -> float:
    """The full-state tracking error sqrt(mean_t ||x(t) - x_d(t)||^2) over all n state components.

    Unweighted, so its units are mixed (m and m/s for a state [p; v]); for a plant whose state is its planar
    position it is the position RMSE.

    Parameters
    ----------
    x, x_d : numpy.ndarray
        The state and the desired state, ``(T, n)``.

    Returns
    -------
    float
        NaN for an empty record.
    """
    return rmse(np.asarray(x) - np.asarray(x_d))


def hjb_converge_time(t: np.ndarray, e_hjb: np.ndarray, threshold: float, window: float = 0.1) -> float | None:
    """Convergence time of the HJB residual (delta_{i,HJB}, THEORY.md §13); None if it never converges.

    The seconds after the window start at which the median |e_HJB| over the next `window` seconds first falls
    below the threshold.
    """
    if len(t) < 2:
        return None
    dt = t[1] - t[0]
    w = max(1, int(round(window / dt)))
    a = np.abs(e_hjb)
    for k in range(0, max(1, len(a) - w + 1), max(1, w // 4)):
        if np.median(a[k:k + w]) < threshold:
            return float(t[k] - t[0])
    return None


def selection_relevance(tasks) -> float | None:
    """Share of the consolidated tasks whose kind (dynamic/static) is the current task's; None if none were.

    The kind-match figure: it reads the obstacles' kinds, not the weights, so a bank whose tasks all hold the same
    weights scores as well as the real one. :func:`selection_outcome` scores what the recalled weights do.
    """
    hits = [k == rec.kind for rec in tasks for k in rec.selected_kinds]
    return float(np.mean(hits)) if hits else None


def outcome_rank(residuals: dict[str, float], selected) -> float | None:
    """How the selected candidates' residuals rank among the others': 1 best, 0 worst, 1/2 chance.

    For each selected candidate, the share of the candidates not selected with a larger residual, ties counted
    one half (the normalised rank, an AUC); their mean. None without a selection or a candidate left out.

    Parameters
    ----------
    residuals : dict of str to float
        Each candidate's residual on the current encounter (lower: its weights fit it better).
    selected : iterable of str
        The candidates chosen.

    Returns
    -------
    float or None
    """
    chosen = [s for s in selected if s in residuals]
    others = np.array([e for name, e in residuals.items() if name not in chosen], dtype=float)
    if not chosen or not len(others):
        return None
    return float(np.mean([(np.sum(others > residuals[s]) + 0.5 * np.sum(others == residuals[s])) / len(others)
                          for s in chosen]))


def selection_outcome(template, plant, P, memory, tasks, agent_radius: float) -> dict:
    """Selection relevance by outcome: whether the recalled weights fit the encounter better than the others.

    For each task window that selected, every candidate's mean weights are scored by the probe residual (Eq. 15)
    on the states of the encounter itself (the online task the window became, its obstacle and frame), and the
    selected ones ranked among them (:func:`outcome_rank`: 1 best, 1/2 chance, 0 worst). Equal weights in every
    bank task give exactly 1/2; weights swapped between the kinds score low.

    Parameters
    ----------
    template, plant, P
        The run's critic basis, plant and learning parameters.
    memory : list of BankTask
        The bank and the run's finished online tasks (the candidates and the encounters, by name).
    tasks : list of TaskRecord
        The run's task windows.
    agent_radius : float
        The agent's radius, m.

    Returns
    -------
    dict
        ``windows``: one score per selecting window (None where the window was not remembered), ``mean``: their
        mean (None without any).
    """
    by_name = {b.name: b for b in memory}
    windows = []
    for rec in tasks:
        if not rec.selected:
            continue
        encounter = by_name.get(rec.online_name)
        cands = [c for c in rec.candidates if c in by_name and c != rec.online_name]
        if encounter is None or len(cands) < 2:
            windows.append(None)
            continue
        terms = probe_terms(template, plant, P, encounter, agent_radius)   # once per encounter
        res = {c: _residual(by_name[c].mean, terms) for c in cands}
        windows.append(outcome_rank(res, rec.selected))
    scored = [w for w in windows if w is not None]
    return {"windows": windows, "mean": float(np.mean(scored)) if scored else None}


def probe_residual(template, plant, P, task, W: np.ndarray, agent_radius: float) -> float:
    """E = 1/2 mean e_HJB(W)^2 over a bank task's probe states, with that task's own obstacle (Eq. 15)."""
    return _residual(W, probe_terms(template, plant, P, task, agent_radius))


def _residual(W: np.ndarray, terms) -> float:
    """E = 1/2 mean e_HJB(W)^2 over the states of `terms` (Eq. 15)."""
    return float(0.5 * np.mean(e_hjb(W, terms) ** 2))


def probe_terms(template, plant, P, task, agent_radius: float):
    """The HJB terms (Eq. 14) of a bank task's basis at its probe states, with that task's own obstacle."""
    basis = template.with_shape(task.shape).with_frame(task.frame)
    ctx = Context.unstack(task.probe, plant.n)
    u_ff = feedforward(plant, ctx.x_d, ctx.xd_dot) if P.feedforward else np.zeros(ctx.x.shape[:-1] + (plant.m,))
    h = (barrier_at(plant.barrier_point(), ctx.x, ctx.z, task.shape, agent_radius, P.barrier)[0]
         if task.shape is not None else 0.0)
    return hjb_terms(basis, plant, ctx, P.Q, P.R_inv, u_ff, h)


def best_residual(template, plant, P, task, starts, agent_radius: float) -> tuple[float, np.ndarray]:
    """The task's own residual minimiser: min over W of E(W) = 1/2 mean e_HJB(W)^2 on its probe states (Eq. 15).

    e_HJB is quadratic in W (Eq. 14), so E is a quartic with local minima: a bounded Gauss-Newton least-squares
    fit (scipy's trust-region reflective, Jacobian sigma of Eq. 16) from each start, on the critic's floors
    (`P.floor_idx`, `P.floors`), keeping the lowest. Started at W, it never ends above E(W).

    Parameters
    ----------
    template, plant, P, task, agent_radius
        As :func:`probe_residual`.
    starts : sequence of ndarray, shape (d,)
        The starting weights (e.g. the task's stored mean and the weights being scored).

    Returns
    -------
    E : float
        The lowest residual found.
    W : ndarray, shape (d,)
        Its weights.
    """
    return _fit(probe_terms(template, plant, P, task, agent_radius), starts, P)


def _fit(terms, starts, P) -> tuple[float, np.ndarray]:
    """`best_residual` on the HJB terms of a task's probe states."""
    from scipy.optimize import least_squares

    k = np.sqrt(1.0 / terms.r0.shape[0])   # 1/2 sum (k e)^2 = 1/2 mean e^2
    d = terms.s0.shape[-1]
    lo = np.full(d, -np.inf)
    lo[P.floor_idx] = P.floors
    best = (np.inf, None)
    for W in starts:
        W = floored(np.asarray(W, dtype=float), P)
        if not np.all(np.isfinite(W)):
            continue
        f = W[P.floor_idx]   # strictly inside the bounds, as the solver asks
        W[P.floor_idx] = np.where(f <= P.floors, P.floors + 1e-12 * np.maximum(1.0, np.abs(P.floors)), f)
        fit = least_squares(lambda w: k * e_hjb(w, terms), W, jac=lambda w: k * sigma(w, terms),
                            bounds=(lo, np.full(d, np.inf)), method="trf", x_scale="jac", xtol=1e-12,
                            ftol=1e-12, gtol=1e-12, max_nfev=200)
        for cand in (fit.x, W):   # the start itself bounds the result from above
            E = _residual(cand, terms)
            if E < best[0]:
                best = (E, cand)
    return best


def forgetting(template, plant, P, bank, W_final: np.ndarray, agent_radius: float) -> dict:
    """Forgetting per bank task: the final weights' residual against the task's own minimiser (THEORY.md §13).

    Per bank task, on its probe states: ``own``, the residual of its stored weights; ``best``, its residual
    minimiser's (:func:`best_residual` from the stored and the final weights, so never above either);
    ``final``, the run's final weights'; ``excess = final - best`` (0: nothing forgotten) and ``ratio =
    final / best`` (1: nothing forgotten; None when the minimiser fits exactly). The medians are over the
    offline tasks and over the online tasks but the last, whose stored weights are the final ones by
    construction (``last``); a ratio of 0 or 1 counts like any other.
    """
    per = {}
    last = next((t.name for t in reversed(bank) if t.online), None)
    for task in bank:
        terms = probe_terms(template, plant, P, task, agent_radius)   # once per task, for all three
        own, final = _residual(task.mean, terms), _residual(W_final, terms)
        best = min(_fit(terms, (task.mean, W_final), P)[0], own, final)
        per[task.name] = {"own": own, "best": best, "final": final, "excess": final - best,
                          "ratio": final / best if best > 0 else None, "online": task.online,
                          "last": task.name == last}

    def med(key, online):
        rows = [v[key] for v in per.values() if v["online"] == online and not v["last"] and v[key] is not None]
        return float(np.median(rows)) if rows else None

    return {"tasks": per, "median_ratio_offline": med("ratio", False), "median_ratio_online": med("ratio", True),
            "median_excess_offline": med("excess", False), "median_excess_online": med("excess", True)}


def feedback_effort(u: np.ndarray, u_ff: np.ndarray, R: np.ndarray, dt: float) -> float:
    """The paper's control cost: the integral of û^T R û dt, û = u - u_ff (Eq. 3's input term).

    The feedforward the reference needs on its own is left out (``control_effort`` is the total, u^T u).

    Parameters
    ----------
    u, u_ff : numpy.ndarray
        The applied control and the feedforward, ``(T, m)``.
    R : numpy.ndarray
        The input weight, ``(m, m)``.
    dt : float
        The time step, s.

    Returns
    -------
    float
    """
    du = np.asarray(u) - np.asarray(u_ff)
    return float(np.sum(np.einsum("ti,ij,tj->t", du, np.asarray(R, dtype=float), du)) * dt)


def improvement(learned: float | None, start: float | None) -> float | None:
    """learned / start: an HJB figure of the run over the same figure of its initial critic at the same states.

    Below 1: learning lowered the residual; exactly 1 for a critic that never changed. None where either is
    missing or the start's is 0 (it already solved the HJB there: nothing to learn).
    """
    if learned is None or start is None or not np.isfinite(start) or start <= 0:
        return None
    return float(learned / start)


def avoidance_side(t: np.ndarray, x: np.ndarray, x_d: np.ndarray, clearance: np.ndarray, pos=(0, 1)) -> dict:
    """The side on which the agent passes an obstacle (paper §IV).

    At the closest approach: the time, the lateral offset from the reference (the error's component to the left
    of the reference direction, metres) and the side, `left` or `right`.
    """
    k = int(np.argmin(clearance))
    p = list(pos)
    vel = np.gradient(x_d[:, p], t, axis=0)[k]
    e = (x - x_d)[k, p]
    lateral = float((vel[0] * e[1] - vel[1] * e[0]) / max(np.linalg.norm(vel), 1e-12))
    return {"t": float(t[k]), "lateral": lateral, "side": "left" if lateral > 0 else "right"}


def trajectory_metrics(x: np.ndarray, x_d: np.ndarray, u: np.ndarray, clearance: np.ndarray,
                       barrier: np.ndarray, dt: float, obstacle_names: list[str], pos=(0, 1)) -> dict:
    """The metrics of summary.json that a run's recorded time series determine (its run.h5 holds them all).

    Collisions (steps in contact with any obstacle, and per obstacle), the least clearance and safe-set value
    per obstacle, the position RMSE and max error, the full-state RMSE and the control effort. The summary's
    writer (:func:`summarise`) and its readers' check against run.h5 both compute them here.

    Parameters
    ----------
    x, x_d : numpy.ndarray
        State and desired state, ``(T, n)``.
    u : numpy.ndarray
        Control, ``(T, m)``.
    clearance, barrier : numpy.ndarray
        Clearance [m] and safe-set value per obstacle, ``(T, Q)``.
    dt : float
        The time step, s.
    obstacle_names : list of str
        The Q obstacles, in column order.
    pos : tuple of int
        The state components that are the planar position.

    Returns
    -------
    dict
        Keyed as summary.json.
    """
    e = (x - x_d)[..., list(pos)]   # the position error, m
    contact = clearance < 0
    return {
        "collisions": int(np.any(contact, axis=1).sum()),
        "collisions_per_obstacle": {n: int(contact[:, q].sum()) for q, n in enumerate(obstacle_names)},
        "min_clearance": {n: float(np.min(clearance[:, q])) for q, n in enumerate(obstacle_names)},
        "min_safe_set": {n: float(np.min(barrier[:, q])) for q, n in enumerate(obstacle_names)},
        "rmse": rmse(e),
        "max_error": float(np.max(np.linalg.norm(e, axis=-1))),
        "rmse_state": rmse_state(x, x_d),
        "control_effort": float(np.sum(np.sum(u * u, axis=-1)) * dt),
    }


def window_metrics(t: np.ndarray, e: np.ndarray, e_hjb: np.ndarray, start: float, end: float) -> dict:
    """A task window's position RMSE and median |e_HJB| over the samples with start <= t <= end (None: none).

    `e` is the position error ``(T, 2)``; shared by :func:`summarise` and the summary readers' check.
    """
    m = (t >= start) & (t <= end)
    return {"rmse": rmse(e[m]), "hjb_median": float(np.median(np.abs(e_hjb[m]))) if m.any() else None}


def summarise(result, obstacle_names: list[str], threshold: float, dt: float, pos=(0, 1), R=None,
              outcome: dict | None = None) -> dict:
    """The metrics block of summary.json from an OnlineResult.

    Parameters
    ----------
    result : OnlineResult
        The run.
    obstacle_names : list of str
        The scenario's obstacles, in order.
    threshold : float
        The HJB residual's convergence threshold (delta_HJB).
    dt : float
        The time step, s.
    pos : tuple of int
        The state components that are the planar position (`Plant.position`): `rmse` and `max_error` (overall
        and per task) are position errors in metres, whatever else the state holds; `rmse_state` is the
        unweighted error over all n state components (:func:`rmse_state`).
    R : numpy.ndarray, optional
        The cost's input weight (m, m) for ``feedback_effort`` (identity if None).
    outcome : dict, optional
        :func:`selection_outcome` of the run (``selection_outcome`` and each window's).

    Returns
    -------
    dict
    """
    e = (result.x - result.x_d)[..., list(pos)]   # the position error, m
    med = lambda a: float(np.median(np.abs(a))) if len(a) and np.all(np.isfinite(a)) else None  # noqa: E731
    windows = iter(outcome["windows"] if outcome else ())
    tasks = []
    for rec in result.tasks:
        m = (result.t >= rec.start) & (result.t <= rec.end)
        last = m & (result.t >= rec.end - 1.0)
        window_e = result.e_hjb[m]
        start_last = med(result.e_hjb_start[last]) if last.any() else None
        learned_last = float(np.median(np.abs(result.e_hjb[last]))) if last.any() else None
        tasks.append({
            "obstacle": rec.obstacle, "kind": rec.kind, "start": rec.start, "end": rec.end,
            "global_index": rec.global_index,
            **window_metrics(result.t, e, result.e_hjb, rec.start, rec.end),
            "hjb_last_second_mean": float(np.mean(np.abs(result.e_hjb[last]))) if last.any() else None,
            # the paper's delta_{i,HJB} criterion: median |e_HJB| over the window's last second
            "hjb_last_second_median": learned_last,
            "hjb_converge_time": hjb_converge_time(result.t[m], window_e, threshold),
            # the same figures of the initial critic at the run's own states (what not learning scores there)
            "hjb_start_median": med(result.e_hjb_start[m]) if m.any() else None,
            "hjb_start_last_second_median": start_last,
            "hjb_improvement": improvement(learned_last, start_last),
            "family": rec.family, "selected": list(rec.selected), "selected_kinds": list(rec.selected_kinds),
            "selection_cost": list(rec.selection_cost), "recalled_same": rec.recalled_same,
            "selection_time_s": rec.selection_time_s,
            "selection_outcome": next(windows, None) if rec.selected else None,
        })
    return {
        **trajectory_metrics(result.x, result.x_d, result.u, result.clearance, result.barrier, dt, obstacle_names,
                             pos),
        "feedback_effort": feedback_effort(result.u, result.u_ff, np.eye(result.u.shape[-1]) if R is None else R, dt),
        "filter_infeasible_steps": int(np.sum(result.infeasible)),
        "avoidance": ({n: avoidance_side(result.t, result.x, result.x_d, result.clearance[:, q], pos)
                       for q, n in enumerate(obstacle_names)} if len(result.t) > 1 else {}),
        "selection_relevance": selection_relevance(result.tasks),
        "selection_outcome": outcome["mean"] if outcome else None,
        "hjb_improvement": (float(np.median(ratios)) if (ratios := [t["hjb_improvement"] for t in tasks
                                                                   if t["hjb_improvement"] is not None]) else None),
        "tasks": tasks,
    }
