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

from dataclasses import dataclass

import numpy as np

from coisac_env.physics.sensing import sensing_coefficients, sensing_sinr, slot_mi
from coisac_env.plan import Plan, straight_line_trajectory
from coisac_env.scenario import Scenario
from coisac_env.trajectories import _assign_bs, _clip, _step, greedy_trajectory  # noqa: F401  (re-exported)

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

    Not ``coisac plan straight``: that reference plan (:func:`coisac_env.plan.straight_plan`)
    keeps uniform powers; this policy takes the power model's powers per slot (by default the
    env's optimized allocator), as a learned policy's episode would.

    Attributes:
        name: label in tables and plan files.
        power: the power model (``"optimized"`` or ``"uniform"``).
    """

    name: str = "straight"
    power: str = "optimized"

    def plan(self, scenario: Scenario) -> Plan:
        return _plan(scenario, straight_line_trajectory(scenario), self.power, self.name)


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
