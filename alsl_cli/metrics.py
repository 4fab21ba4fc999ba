"""Run metrics (SPEC §7): collisions, clearances, tracking errors, control effort, per-task HJB figures, timing."""

from __future__ import annotations

import numpy as np

__all__ = ["rmse", "hjb_converge_time", "summarise"]


def rmse(e: np.ndarray) -> float:
    """sqrt(mean_t ||e(t)||^2); NaN for an empty window."""
    return float(np.sqrt(np.mean(np.sum(e * e, axis=-1)))) if len(e) else float("nan")


def hjb_converge_time(t: np.ndarray, e_hjb: np.ndarray, threshold: float, window: float = 0.1) -> float | None:
    """Seconds after the window start at which the median |e_HJB| over the next `window` seconds first falls
    below the threshold (delta_{i,HJB}); None if it never does."""
    if len(t) < 2:
        return None
    dt = t[1] - t[0]
    w = max(1, int(round(window / dt)))
    a = np.abs(e_hjb)
    for k in range(0, max(1, len(a) - w + 1), max(1, w // 4)):
        if np.median(a[k:k + w]) < threshold:
            return float(t[k] - t[0])
    return None


def summarise(result, obstacle_names: list[str], threshold: float, dt: float) -> dict:
    """The metrics block of summary.json from an OnlineResult."""
    e = result.x - result.x_d
    tasks = []
    for rec in result.tasks:
        m = (result.t >= rec.start) & (result.t <= rec.end)
        window_e = result.e_hjb[m]
        tasks.append({
            "obstacle": rec.obstacle, "kind": rec.kind, "start": rec.start, "end": rec.end,
            "global_index": rec.global_index,
            "rmse": rmse(e[m]),
            "hjb_median": float(np.median(np.abs(window_e))) if m.any() else None,
            "hjb_last_second_mean": float(np.mean(np.abs(result.e_hjb[m & (result.t >= rec.end - 1.0)])))
            if m.any() else None,
            "hjb_converge_time": hjb_converge_time(result.t[m], window_e, threshold),
            "selected": list(rec.selected), "selection_cost": list(rec.selection_cost),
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
        "control_effort": float(np.sum(np.sum(result.u * result.u, axis=-1)) * dt),
        "tasks": tasks,
    }
