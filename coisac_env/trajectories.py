"""Reference trajectories shared by the heuristics and the optimizer's multi-start.

* :func:`straight_line_trajectory` (re-exported from :mod:`coisac_env.plan`): constant-speed
  straight lines from start to end.
* :func:`greedy_trajectory` ("bs-visit"): each UAV flies toward a distinct BS (chosen to keep
  the detour short), hovers above it, and leaves just in time to reach its end point.

They live here (not in ``agents``) so that the optimizer can start from them without
depending on the agents package. :data:`NAMED_TRAJECTORIES` names them for the optimizer's
starts (``AOOptions.init``) and for the fixed path of a scheme that does not optimize it
(``SchemeConfig.fixed_trajectory``).
"""

from __future__ import annotations

import math
from itertools import permutations

import numpy as np

from coisac_env.errors import InputError
from coisac_env.plan import straight_line_trajectory
from coisac_env.scenario import Scenario

__all__ = ["straight_line_trajectory", "greedy_trajectory", "NAMED_TRAJECTORIES", "named_trajectory"]


def _detours(scenario: Scenario) -> np.ndarray:
    """(K, M) metres: each UAV's path length start -> BS -> end by way of each BS."""
    start, end, bs = scenario.start_xy, scenario.end_xy, scenario.bs_xy
    return np.linalg.norm(start[:, None] - bs[None], axis=-1) + np.linalg.norm(bs[None] - end[:, None], axis=-1)


def _assign_bs(scenario: Scenario) -> list[int | None]:
    """A distinct BS per UAV minimising the total detour start -> BS -> end (None: no BS left)."""
    detour = _detours(scenario)
    k, m = detour.shape
    if k <= m:
        best = min(permutations(range(m), k), key=lambda p: sum(detour[i, p[i]] for i in range(k)))
        return list(best)
    # More UAVs than BSs: the M UAVs with the shortest detours get one each, the others fly straight.
    order = np.argsort(detour.min(axis=1))
    out: list[int | None] = [None] * k
    free = set(range(m))
    for i in order:
        if free:
            j = min(free, key=lambda j: detour[i, j])
            out[int(i)] = j
            free.discard(j)
    return out


def _clip(v: np.ndarray, length: float) -> np.ndarray:
    n = float(np.linalg.norm(v))
    return v if n <= length else v * (length / n)


def _step(q: np.ndarray, target: np.ndarray, end: np.ndarray, step: float, reach: float) -> np.ndarray:
    """A move of at most ``step`` from q toward target that ends within ``reach`` of ``end``.

    Alternating projections onto the two disks (move disk around q, reach disk around end);
    falls back to the straight step toward ``end``, which is always in both.
    """
    p = q + _clip(target - q, step)
    for _ in range(60):
        if np.linalg.norm(p - end) <= reach and np.linalg.norm(p - q) <= step:
            return p
        p = end + _clip(p - end, reach)
        p = q + _clip(p - q, step)
    if np.linalg.norm(p - end) <= reach * (1 + 1e-12):
        return p
    return q + _clip(end - q, step)


def greedy_trajectory(scenario: Scenario, margin: float = 1e-6) -> np.ndarray:
    """Each UAV flies toward its BS, hovers above it, and leaves just in time: (N, K, 2) metres.

    Moves are capped at ``(1 - margin) V_max tau`` and keep every UAV able to reach its end
    point in the slots left. A move that would come within D_min of a UAV already placed in
    that slot is replaced by staying put or by the straight step toward the end point,
    whichever keeps the separation (if neither does, the move is kept and the plan shows the
    violation).
    """
    sc = scenario
    n, k = sc.num_slots, sc.num_uavs
    step = sc.max_step_m * (1 - margin)
    alt = sc.altitudes
    assign = _assign_bs(sc)
    traj = np.empty((n, k, 2))
    traj[0] = sc.start_xy
    for t in range(n - 1):
        left = n - 2 - t  # moves left after this one
        for i in range(k):
            q, end = traj[t, i], sc.end_xy[i]
            target = end if assign[i] is None else sc.bs_xy[assign[i]]
            reach = left * step
            if t == n - 2:
                traj[t + 1, i] = end
                continue
            options = [_step(q, target, end, step, reach)]
            if np.linalg.norm(q - end) <= reach:
                options.append(q.copy())
            options.append(q + _clip(end - q, step))
            chosen = options[0]
            for cand in options:
                if all(
                    math.hypot(*(cand - traj[t + 1, j])) ** 2 + (alt[i] - alt[j]) ** 2 >= sc.d_min_m**2
                    for j in range(i)
                ):
                    chosen = cand
                    break
            traj[t + 1, i] = chosen
    return traj


#: name -> builder of a reference trajectory, ``f(scenario) -> (N, K, 2)`` metres.
NAMED_TRAJECTORIES = {"straight": straight_line_trajectory, "bs-visit": greedy_trajectory}


def named_trajectory(scenario: Scenario, name: str) -> np.ndarray:
    """The reference trajectory called ``name`` (a key of :data:`NAMED_TRAJECTORIES`): (N, K, 2) m."""
    try:
        build = NAMED_TRAJECTORIES[name]
    except (KeyError, TypeError):
        raise InputError(f"trajectory: expected one of {', '.join(NAMED_TRAJECTORIES)}, got {name!r}") from None
    return build(scenario)
