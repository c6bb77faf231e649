"""Route stages of the search: BS-visit routes and hover offsets."""

from __future__ import annotations

import itertools
from typing import TYPE_CHECKING

import numpy as np

from coisac_env.scenario import Scenario
from coisac_env.trajectories import straight_line_trajectory
from optimizer.search.pattern import DIRS

if TYPE_CHECKING:
    from optimizer.search import Search

__all__ = ["route_trajectory", "route_options", "hover_points", "routes_stage", "offsets_stage"]


def route_trajectory(scenario: Scenario, uav: int, waypoints: np.ndarray) -> np.ndarray | None:
    """One UAV's path start -> waypoints -> end, hovering at each waypoint.

    Each leg takes the fewest whole slots its length allows at V_max (flown at constant
    speed, so the UAV is exactly at each waypoint at a slot time); the slots left over are
    hover slots, split evenly over the waypoints (the earlier ones get the remainder).
    Consecutive positions are at most V_max tau apart; the start and end points are exact.

    Args:
        scenario: the system.
        uav: the UAV k.
        waypoints: (W, 2) metres (W may be 0: the straight line at constant speed).

    Returns:
        (N, 2) metres, or None when the route is too long for the mission.
    """
    sc = scenario
    n = sc.num_slots
    pts = np.vstack([sc.start_xy[uav][None], np.asarray(waypoints, dtype=float).reshape(-1, 2), sc.end_xy[uav][None]])
    w = len(pts) - 2
    if w == 0:
        return straight_line_trajectory(sc)[:, uav]
    legs = np.linalg.norm(np.diff(pts, axis=0), axis=1)
    slots = np.ceil(legs / (sc.max_step_m * (1 - 1e-9)) - 1e-12).astype(int)  # whole slots per leg
    spare = (n - 1) - int(slots.sum())
    if spare < 0:
        return None
    hover = np.full(w, spare // w)
    hover[: spare % w] += 1
    times, knots = [0], [pts[0]]
    for i in range(len(legs)):
        times.append(times[-1] + int(slots[i]))
        knots.append(pts[i + 1])
        if i < w:
            times.append(times[-1] + int(hover[i]))
            knots.append(pts[i + 1])
    times = np.asarray(times, dtype=float)
    knots = np.asarray(knots)
    ts = np.arange(n, dtype=float)
    out = np.column_stack([np.interp(ts, times, knots[:, 0]), np.interp(ts, times, knots[:, 1])])
    out[0], out[-1] = sc.start_xy[uav], sc.end_xy[uav]
    return out


def route_options(scenario: Scenario) -> list[tuple[int, ...]]:
    """Each UAV's BS visits: none, one BS, or an ordered pair of BSs."""
    m = scenario.num_bs
    return [(), *((b,) for b in range(m)), *itertools.permutations(range(m), 2)]


def hover_points(path: np.ndarray, tol: float = 1e-3) -> np.ndarray:
    """The distinct points where a path stays for more than one slot: (W, 2)."""
    still = np.linalg.norm(np.diff(path, axis=0), axis=1) < tol
    out = []
    for n in np.nonzero(still)[0]:
        p = path[n]
        if not out or np.linalg.norm(out[-1] - p) > tol:
            out.append(p)
    return np.asarray(out).reshape(-1, 2)


def routes_stage(s: Search) -> None:
    sc = s.sc
    k = sc.num_uavs
    options = route_options(sc)
    per_uav = [[route_trajectory(sc, i, sc.bs_xy[list(o)]) for o in options] for i in range(k)]
    if s.opts.routes == "all" and len(options) ** k <= 20000:
        combos = [c for c in itertools.product(range(len(options)), repeat=k)]
        combos = [c for c in combos if all(per_uav[i][c[i]] is not None for i in range(k))]
        trajs = np.stack([np.stack([per_uav[i][c[i]] for i in range(k)], axis=1) for c in combos])
        vals = np.concatenate([s.traj_values(trajs[j : j + 64]) for j in range(0, len(trajs), 64)])
        for j in np.argsort(-vals)[: s.opts.route_keep]:
            if np.isfinite(vals[j]):
                s.offer(trajs[j])
        return
    # coordinate ascent over the UAVs' routes, from the incumbent's
    for _ in range(2):
        improved = False
        for i in range(k):
            cands = []
            for path in per_uav[i]:
                if path is None:
                    continue
                tr = s.best.traj.copy()
                tr[:, i] = path
                cands.append(tr)
            vals = s.traj_values(np.stack(cands))
            for j in np.argsort(-vals)[: max(1, s.opts.route_keep // 2)]:
                if np.isfinite(vals[j]) and s.offer(cands[j]):
                    improved = True
        if not improved:
            break


def offsets_stage(s: Search) -> None:
    """Hover offsets: for each UAV, its hover points moved on rings around where they are."""
    sc = s.sc
    for _ in range(2):
        improved = False
        for i in range(sc.num_uavs):
            path = s.best.traj[:, i]
            wps = hover_points(path)
            if not len(wps):
                continue
            cands = []
            for w_idx in range(len(wps)):
                for rad in s.opts.offsets_m:
                    for u in DIRS:
                        moved = wps.copy()
                        moved[w_idx] = wps[w_idx] + rad * u
                        p = route_trajectory(sc, i, moved)
                        if p is None:
                            continue
                        tr = s.best.traj.copy()
                        tr[:, i] = p
                        cands.append(tr)
            if not cands:
                continue
            vals = s.traj_values(np.stack(cands))
            for j in np.argsort(-vals)[:2]:
                if np.isfinite(vals[j]) and s.offer(cands[j]):
                    improved = True
                    break
        if not improved:
            break
