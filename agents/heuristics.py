"""Hand-made plan policies: the floor any learned policy has to beat.

* :class:`StraightPolicy` flies the straight lines at constant speed with the smallest
  constant delta that meets the MI budget.
* :class:`GreedyPolicy` detours: each UAV flies toward "its" BS (a distinct one per UAV,
  chosen to keep the detour short), hovers above it, and leaves just in time to reach its end
  point; delta again the smallest constant that meets the budget on that trajectory.

Both choose only the motion and delta, the decisions an RL agent makes in the env; the powers
of every slot come from a power model: ``"optimized"`` (default) is the env's inner allocator
(:mod:`coisac_env.allocation`: per-slot projected-gradient comm power, water-filled sensing
power), ``"uniform"`` its uniform mode (eta^c = P^c_max / K, eta^s = P^s_max / delta on every
beam, the energy budget used in full). A heuristic's plan is therefore what the env would make
of the same motion and delta.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from itertools import permutations

import numpy as np

from coisac_env.physics.sensing import sensing_coefficients, sensing_sinr, slot_mi
from coisac_env.plan import Plan, straight_line_trajectory
from coisac_env.scenario import Scenario

__all__ = [
    "POWER_MODES",
    "StraightPolicy",
    "GreedyPolicy",
    "simulate_plan",
    "smallest_constant_delta",
    "greedy_trajectory",
]

POWER_MODES = ("optimized", "uniform")


def _sensing_power(scenario: Scenario, traj: np.ndarray, delta: np.ndarray, mode: str) -> np.ndarray:
    """The env allocator's sensing powers (N, M, B) W for every slot (they depend on delta, not on comm)."""
    from coisac_env import allocation

    if mode not in POWER_MODES:
        raise ValueError(f"power mode: expected one of {POWER_MODES}, got {mode!r}")
    if mode == "uniform":
        return allocation.uniform_sensing_power(delta, scenario)
    return allocation.optimize_sensing_power(sensing_coefficients(traj, scenario), delta, scenario)[0]


def _mi(scenario: Scenario, traj: np.ndarray, d: float, mode: str) -> float:
    delta = np.full(scenario.num_slots, d)
    sinr = sensing_sinr(sensing_coefficients(traj, scenario), _sensing_power(scenario, traj, delta, mode))
    return float(slot_mi(sinr, delta).sum())


def simulate_plan(scenario: Scenario, traj: np.ndarray, delta: np.ndarray, mode: str = "optimized",
                  scheme: str = "env") -> Plan:  # fmt: skip
    """Fly ``traj`` with ``delta`` through the env's simulator: the episode plan, powers by the env's allocator.

    Args:
        scenario: the system.
        traj: (N, K, 2) metres (start at q^I, end at q^F, moves within V_max tau).
        delta: (N,) sensing fractions.
        mode: the allocator, ``"optimized"`` or ``"uniform"``.
        scheme: the plan's ``scheme``.
    """
    from coisac_env.sim import Simulator

    if mode not in POWER_MODES:
        raise ValueError(f"power mode: expected one of {POWER_MODES}, got {mode!r}")
    sim = Simulator(scenario, n_envs=1, power=mode)
    for n in range(scenario.num_slots):
        nxt = traj[min(n + 1, scenario.num_slots - 1)]
        sim.step(((nxt - traj[n]) / scenario.slot_s)[None], np.array([delta[n]]))
    plan = sim.episode_plan(0, scheme=scheme)
    return Plan(plan.scenario, plan.trajectory, plan.delta, plan.comm_power, plan.sensing_power, scheme)


def smallest_constant_delta(scenario: Scenario, traj: np.ndarray, mode: str = "optimized", tol: float = 1e-7) -> float:
    """The smallest constant delta whose radar MI meets ``scenario.mi_min_bits`` on ``traj``.

    The MI at a constant delta, delta * G(budget / delta) with G the best per-slot MI for a
    sensing energy budget, grows with delta (G is concave with G(0) = 0), so bisection finds
    it. Returns 1.0 when even delta = 1 misses the budget (the plan then shows the shortfall
    as a ``radar_mi`` violation), 0.0 when the budget is zero.
    """
    need = scenario.mi_min_bits
    if need <= 0:
        return 0.0
    if _mi(scenario, traj, 1.0, mode) < need:
        return 1.0
    lo, hi = 0.0, 1.0
    while hi - lo > tol:
        mid = 0.5 * (lo + hi)
        if _mi(scenario, traj, mid, mode) >= need * (1 + 1e-9):
            hi = mid
        else:
            lo = mid
    return hi


def _plan(scenario: Scenario, traj: np.ndarray, mode: str, scheme: str) -> Plan:
    d = smallest_constant_delta(scenario, traj, mode)
    return simulate_plan(scenario, traj, np.full(scenario.num_slots, d), mode, scheme)


@dataclass(frozen=True)
class StraightPolicy:
    """Straight lines at constant speed, the smallest constant delta meeting the MI budget.

    Attributes:
        name: label in tables and plan files.
        power: the power model (``"optimized"`` or ``"uniform"``).
    """

    name: str = "straight"
    power: str = "optimized"

    def plan(self, scenario: Scenario) -> Plan:
        return _plan(scenario, straight_line_trajectory(scenario), self.power, self.name)


def _assign_bs(scenario: Scenario) -> list[int | None]:
    """A distinct BS per UAV minimising the total detour start -> BS -> end (None: no BS left)."""
    start, end, bs = scenario.start_xy, scenario.end_xy, scenario.bs_xy
    detour = np.linalg.norm(start[:, None] - bs[None], axis=-1) + np.linalg.norm(bs[None] - end[:, None], axis=-1)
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


@dataclass(frozen=True)
class GreedyPolicy:
    """Detour toward a distinct BS per UAV, hover, leave in time; smallest constant delta.

    Attributes:
        name: label in tables and plan files.
        power: the power model (``"optimized"`` or ``"uniform"``).
    """

    name: str = "greedy"
    power: str = "optimized"

    def plan(self, scenario: Scenario) -> Plan:
        return _plan(scenario, greedy_trajectory(scenario), self.power, self.name)
