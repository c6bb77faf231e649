"""The value of a trajectory once powers and delta are re-allocated for it.

A trajectory move that looks worse at the old powers and delta is often better once the comm
powers, the sensing powers and the sensing schedule follow it (issue 9: on the segment from
the bs-visit route to a better one the fixed-power values fall 1264, 1238, 1206 while the
re-allocated ones rise 1275, 1287, ... 1465). Trajectory acceptance (Algorithm 1's repaired
rule) and the global search (:mod:`optimizer.search`) both judge a trajectory by
:func:`reallocate`:

1. comm powers per slot: the better (by the slot's rate coefficient r_n = sum_k log2(1 +
   gamma_k[n])) of the env's allocator (:func:`coisac_env.allocation.optimize_comm_power`)
   and the given powers, if any (the rate is separable over slots at a fixed trajectory);
2. delta and sensing powers jointly: :func:`optimizer.blocks.sensing_time.solve_sensing_time`
   (Lagrangian over the slots, the env's water-filling per slot, the given sensing powers
   offered rescaled).

Both steps are the project's own allocators; the value is the physics' :func:`evaluate`.
``fast=True`` uses a coarse delta grid and no refinement (about 10x cheaper, a lower value):
for ranking candidates, never for a reported figure.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from coisac_env.allocation import comm_objective, optimize_comm_power, uniform_sensing_power
from coisac_env.physics.comm import best_server_mask, channel_gains
from coisac_env.physics.metrics import Evaluation, evaluate, flat_beams
from coisac_env.physics.sensing import sensing_coefficients, sensing_sinr, slot_mi
from coisac_env.scenario import Scenario
from optimizer.blocks.sensing_time import solve_sensing_time
from optimizer.schemes import SCHEMES, SchemeConfig

__all__ = ["Allocation", "reallocate", "allocator_comm_power", "scheme_comm_power"]

#: (grid points, ternary refinements, multiplier bisections) of the sensing-time block
FULL_SCHEDULE = (61, 16, 30)
FAST_SCHEDULE = (41, 0, 20)


@dataclass(frozen=True)
class Allocation:
    """A trajectory's re-allocated plan.

    Attributes:
        traj: (N, K, 2) metres.
        delta: (N,) sensing fractions.
        comm_power: (N, M, K) W.
        sensing_power: (N, M, B) W (flat beams).
        evaluation: the physics' evaluation of the four.
        ok: the sensing-time block met the MI target (else delta = 1 and the plan misses it).
    """

    traj: np.ndarray
    delta: np.ndarray
    comm_power: np.ndarray
    sensing_power: np.ndarray
    evaluation: Evaluation
    ok: bool

    @property
    def sum_rate(self) -> float:
        """The sum rate if the plan is feasible by :func:`evaluate` (MI budget included), else -inf."""
        ev = self.evaluation
        return float(ev.sum_rate) if ev.feasible and np.isfinite(ev.sum_rate) else float("-inf")


def scheme_comm_power(scenario: Scenario, cfg: SchemeConfig, gains: np.ndarray) -> np.ndarray:
    """The comm powers a scheme allows, from the env allocator: (..., M, K) W for gains (..., M, K, K).

    ``proposed`` / ``uniform-time``: :func:`coisac_env.allocation.optimize_comm_power`;
    ``uniform-power``: P^c/K on every link; ``best-server``: the allocator on the serving
    links only (a non-serving link carries no signal, so the ascent gives it no power; it is
    zeroed all the same).
    """
    sc = scenario
    if not cfg.optimize_comm:
        return np.full(gains.shape[:-1], sc.p_comm_max_w / sc.num_uavs)
    if not cfg.best_server:
        return optimize_comm_power(gains, sc.p_comm_max_w, sc.noise_uav_w)[0]
    mask = best_server_mask(gains)  # (..., M, K)
    eta, _ = optimize_comm_power(gains * mask[..., None], sc.p_comm_max_w, sc.noise_uav_w)
    return eta * mask


def allocator_comm_power(
    scenario: Scenario, traj: np.ndarray, comm_power: np.ndarray | None = None, cfg: SchemeConfig | None = None
) -> np.ndarray:
    """Per slot the better of the scheme's allocator powers and ``comm_power``: (N, M, K) W.

    ``comm_power`` is only kept where the scheme allows it (not for uniform-power; for
    best-server only on the links that serve at this trajectory).
    """
    sc = scenario
    cfg = SCHEMES["proposed"] if cfg is None else cfg
    gains = channel_gains(traj, sc)  # (N, M, K, K)
    eta = scheme_comm_power(sc, cfg, gains)
    if comm_power is None or not cfg.optimize_comm:
        return eta
    if cfg.best_server:
        comm_power = comm_power * best_server_mask(gains)
    val = comm_objective(gains, eta, sc.noise_uav_w)
    cur = comm_objective(gains, comm_power, sc.noise_uav_w)
    return np.where((cur > val)[:, None, None], comm_power, eta)


def _uniform_power_schedule(sc: Scenario, traj: np.ndarray, target: float) -> tuple[np.ndarray, np.ndarray, bool]:
    """The uniform-power scheme's schedule: the smallest common delta meeting ``target`` with
    eta^s = P^s/delta on every beam (bisection; the AO's delta LP may then shorten slots)."""
    coef = sensing_coefficients(traj, sc)
    n = sc.num_slots

    def mi(d: float) -> float:
        dd = np.full(n, d)
        return float(slot_mi(sensing_sinr(coef, uniform_sensing_power(dd, sc)), dd).sum())

    if mi(1.0) < target:
        one = np.ones(n)
        return one, uniform_sensing_power(one, sc), False
    lo, hi = 0.0, 1.0
    for _ in range(50):
        mid = 0.5 * (lo + hi)
        lo, hi = (lo, mid) if mi(mid) >= target else (mid, hi)
    delta = np.full(n, hi)
    return delta, uniform_sensing_power(delta, sc), True


def reallocate(
    scenario: Scenario,
    traj: np.ndarray,
    comm_power: np.ndarray | None = None,
    sensing_power: np.ndarray | None = None,
    target_bits: float | None = None,
    uniform_delta: bool = False,
    fast: bool = False,
    scheme: SchemeConfig | None = None,
) -> Allocation:
    """Re-allocate comm powers, sensing powers and delta for ``traj``.

    Args:
        scenario: the system (its ``mi_min_bits`` is the budget).
        traj: (N, K, 2) metres (assumed kinematically feasible; :func:`evaluate` checks).
        comm_power: optional (N, M, K) W current powers, kept per slot where they are better.
        sensing_power: optional (N, M, B) or (N, M, Q, L) W current powers, offered rescaled.
        target_bits: the MI the schedule aims at (default R_min (1 + 2e-3), the AO's margin).
        uniform_delta: one delta for every slot (the uniform-time scheme).
        fast: coarse schedule (ranking only).
        scheme: the scheme whose freedoms the allocation may use (default ``proposed``;
            its ``uniform_delta`` overrides the argument): see :func:`scheme_comm_power`;
            ``uniform-power`` gets the uniform sensing powers at the smallest common delta.

    Returns:
        An :class:`Allocation` with the physics' evaluation.
    """
    sc = scenario
    traj = np.asarray(traj, dtype=float)
    target = sc.mi_min_bits * (1 + 2e-3) if target_bits is None else float(target_bits)
    cfg = SCHEMES["proposed"] if scheme is None else scheme
    uniform_delta = uniform_delta or cfg.uniform_delta
    eta_c = allocator_comm_power(sc, traj, comm_power, cfg)
    if not cfg.optimize_sensing:
        delta, eta_s, ok = _uniform_power_schedule(sc, traj, target)
        return Allocation(traj, delta, eta_c, eta_s, evaluate(sc, traj, delta, eta_c, eta_s), ok)
    eta_s0 = None if sensing_power is None else flat_beams(np.asarray(sensing_power, dtype=float), sc)
    grid, refine, bisect = FAST_SCHEDULE if fast else FULL_SCHEDULE
    delta, eta_s, res = solve_sensing_time(
        sc, traj, eta_c, eta_s0, target, uniform=uniform_delta, grid_points=grid, refine=refine, bisect=bisect
    )
    ev = evaluate(sc, traj, delta, eta_c, eta_s)
    return Allocation(traj, delta, eta_c, eta_s, ev, bool(res.ok))
