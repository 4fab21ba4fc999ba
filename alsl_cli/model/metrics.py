"""Run metrics (SPEC §7): collisions, clearances, tracking errors, control effort, per-task HJB figures, timing."""

from __future__ import annotations

import numpy as np

from alsl_cli.model.barrier import barrier_at
from alsl_cli.model.basis import Context
from alsl_cli.model.critic import e_hjb, hjb_terms
from alsl_cli.model.plants import feedforward

__all__ = ["rmse", "rmse_state", "hjb_converge_time", "avoidance_side", "selection_relevance", "probe_residual", "forgetting", "summarise"]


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
    """Convergence time of the HJB residual (delta_{i,HJB}, SPEC §8); None if it never converges.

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
    """Share of the consolidated tasks whose kind (dynamic/static) is the current task's; None if none were."""
    hits = [k == rec.kind for rec in tasks for k in rec.selected_kinds]
    return float(np.mean(hits)) if hits else None


def probe_residual(template, plant, P, task, W: np.ndarray, agent_radius: float) -> float:
    """E = 1/2 mean e_HJB(W)^2 over a bank task's probe states, with that task's own obstacle (Eq. 15)."""
    basis = template.with_shape(task.shape).with_frame(task.frame)
    ctx = Context.unstack(task.probe, plant.n)
    u_ff = feedforward(plant, ctx.x_d, ctx.xd_dot) if P.feedforward else np.zeros(ctx.x.shape[:-1] + (plant.m,))
    h = (barrier_at(plant.barrier_point(), ctx.x, ctx.z, task.shape, agent_radius, P.barrier)[0]
         if task.shape is not None else 0.0)
    return float(0.5 * np.mean(e_hjb(W, hjb_terms(basis, plant, ctx, P.Q, P.R_inv, u_ff, h)) ** 2))


def forgetting(template, plant, P, bank, W_final: np.ndarray, agent_radius: float) -> dict:
    """Forgetting per bank task: the residual of the run's final weights against the task's own (SPEC §8).

    Per bank task, the residual of the final weights and of the task's own (its mean weights) on its probe states,
    and their ratio (1: nothing forgotten; lower is better); with the median ratio of the offline and of the
    online tasks.
    """
    per = {}
    for task in bank:
        own = probe_residual(template, plant, P, task, task.mean, agent_radius)
        final = probe_residual(template, plant, P, task, W_final, agent_radius)
        per[task.name] = {"own": own, "final": final, "ratio": final / own if own > 0 else None,
                          "online": task.online}
    med = lambda rows: float(np.median(rows)) if rows else None  # noqa: E731
    return {"tasks": per,
            "median_ratio_offline": med([v["ratio"] for v in per.values() if not v["online"] and v["ratio"]]),
            "median_ratio_online": med([v["ratio"] for v in per.values() if v["online"] and v["ratio"]])}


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


def summarise(result, obstacle_names: list[str], threshold: float, dt: float, pos=(0, 1)) -> dict:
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

    Returns
    -------
    dict
    """
    e = (result.x - result.x_d)[..., list(pos)]   # the position error, m
    tasks = []
    for rec in result.tasks:
        m = (result.t >= rec.start) & (result.t <= rec.end)
        last = m & (result.t >= rec.end - 1.0)
        window_e = result.e_hjb[m]
        tasks.append({
            "obstacle": rec.obstacle, "kind": rec.kind, "start": rec.start, "end": rec.end,
            "global_index": rec.global_index,
            "rmse": rmse(e[m]),
            "hjb_median": float(np.median(np.abs(window_e))) if m.any() else None,
            "hjb_last_second_mean": float(np.mean(np.abs(result.e_hjb[last]))) if last.any() else None,
            # the paper's delta_{i,HJB} criterion: median |e_HJB| over the window's last second
            "hjb_last_second_median": float(np.median(np.abs(result.e_hjb[last]))) if last.any() else None,
            "hjb_converge_time": hjb_converge_time(result.t[m], window_e, threshold),
            "family": rec.family, "selected": list(rec.selected), "selected_kinds": list(rec.selected_kinds),
            "selection_cost": list(rec.selection_cost), "recalled_same": rec.recalled_same,
            "selection_time_s": rec.selection_time_s,
        })
    contact = result.clearance < 0
    return {
        "collisions": int(np.any(contact, axis=1).sum()),
        "collisions_per_obstacle": {n: int(contact[:, q].sum()) for q, n in enumerate(obstacle_names)},
        "min_clearance": {n: float(np.min(result.clearance[:, q])) for q, n in enumerate(obstacle_names)},
        "min_safe_set": {n: float(np.min(result.barrier[:, q])) for q, n in enumerate(obstacle_names)},
        "rmse": rmse(e),
        "max_error": float(np.max(np.linalg.norm(e, axis=-1))),
        "rmse_state": rmse_state(result.x, result.x_d),
        "control_effort": float(np.sum(np.sum(result.u * result.u, axis=-1)) * dt),
        "filter_infeasible_steps": int(np.sum(result.infeasible)),
        "avoidance": ({n: avoidance_side(result.t, result.x, result.x_d, result.clearance[:, q], pos)
                       for q, n in enumerate(obstacle_names)} if len(result.t) > 1 else {}),
        "selection_relevance": selection_relevance(result.tasks),
        "tasks": tasks,
    }
