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

A scheme that fixes some variables re-allocates only the others, by one rule,
:func:`scheme_reallocation`, which the AO's trajectory acceptance (``optimizer.ao``), the
global search and :func:`reallocate` all call. A scheme may bring its own rule
(``SchemeConfig.reallocation``, same signature): then every caller uses that one.
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np

from coisac_env.allocation import comm_objective, optimize_comm_power
from coisac_env.physics.comm import best_server_mask, channel_gains
from coisac_env.physics.metrics import Evaluation, evaluate, flat_beams
from coisac_env.physics.sensing import sensing_coefficients, sensing_sinr, slot_mi
from coisac_env.scenario import Scenario
from optimizer.blocks.sensing_time import solve_sensing_time
from optimizer.blocks.time_division import solve_delta
from optimizer.schemes import SCHEMES, SchemeConfig

__all__ = [
    "Allocation",
    "reallocate",
    "scheme_reallocation",
    "allocator_comm_power",
    "scheme_comm_power",
    "best_server_powers",
    "uniform_power_sensing",
    "uniform_power_delta",
]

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

    ``comm_power`` is only kept where the scheme allows it: not for uniform-power; for
    best-server it is moved by :func:`best_server_powers` onto the links that serve at this
    trajectory (a UAV whose server changed takes its power along) and kept as it is, without
    the comparison: the AO's re-association rule, whose comm block then re-optimizes it (the
    comparison with the allocator ends lower there: paper-1 R100 1303.17 against 1311.33).
    """
    sc = scenario
    cfg = SCHEMES["proposed"] if cfg is None else cfg
    gains = channel_gains(traj, sc)  # (N, M, K, K)
    eta = scheme_comm_power(sc, cfg, gains)
    if comm_power is None or not cfg.optimize_comm:
        return eta
    if cfg.best_server:
        return best_server_powers(sc, traj, comm_power, gains)
    val = comm_objective(gains, eta, sc.noise_uav_w)
    cur = comm_objective(gains, comm_power, sc.noise_uav_w)
    return np.where((cur > val)[:, None, None], comm_power, eta)


def best_server_powers(
    scenario: Scenario, traj: np.ndarray, comm_power: np.ndarray | None = None, gains: np.ndarray | None = None
) -> np.ndarray:
    """Comm powers (N, M, K) W on each UAV's strongest BS only.

    Without ``comm_power``: P^c_max shared equally by the UAVs a BS serves. With it: each UAV
    keeps its total power (from one server before), moved to its server at ``traj``, scaled
    down where a BS's load would exceed P^c_max.
    """
    sc = scenario
    mask = best_server_mask(channel_gains(traj, sc) if gains is None else gains)
    if comm_power is None:
        count = mask.sum(axis=-1, keepdims=True)
        return np.where(mask, sc.p_comm_max_w / np.maximum(count, 1), 0.0)
    per_uav = comm_power.sum(axis=1, keepdims=True)
    out = np.where(mask, per_uav, 0.0)
    load = out.sum(axis=-1, keepdims=True)
    return out * np.minimum(1.0, sc.p_comm_max_w / np.maximum(load, 1e-300))


def uniform_power_sensing(scenario: Scenario, delta: np.ndarray) -> np.ndarray:
    """The uniform-power scheme's sensing powers (N, M, B) W: P^s/delta[n] on every beam, capped at Q L P^s."""
    sc = scenario
    cap = sc.num_beams * sc.p_sense_max_w
    with np.errstate(divide="ignore"):
        level = np.where(delta > 0, sc.p_sense_max_w / np.where(delta > 0, delta, 1.0), cap)
    level = np.minimum(level, cap)
    return np.broadcast_to(level[:, None, None], (sc.num_slots, sc.num_bs, sc.num_beams)).copy()


def uniform_power_delta(
    scenario: Scenario, traj: np.ndarray, delta: np.ndarray | None, target: float, steps: int
) -> np.ndarray:
    """The uniform-power scheme's schedule (N,): ``delta`` scaled by one factor c >= 0.

    delta' = min(1, c delta) with the smallest c whose MI (sensing powers
    :func:`uniform_power_sensing` of delta') meets ``target`` (the slot MI d/(QL) sum log2(1 +
    gamma(P^s / d)) grows with d, so the MI grows with c); bisection in ``steps`` steps. Without
    ``delta`` (or an all-zero one) the shape is one common delta. Where the budget cannot be
    met, every slot with a positive delta goes to 1 (the caller's feasibility check then
    rejects the candidate).
    """
    sc = scenario
    base = np.ones(sc.num_slots) if delta is None or np.max(delta) <= 0 else np.asarray(delta, dtype=float)
    coef = sensing_coefficients(traj, sc)

    def mi_of(c: float) -> float:
        d = np.minimum(1.0, c * base)
        return float(slot_mi(sensing_sinr(coef, uniform_power_sensing(sc, d)), d).sum())

    c_hi = 1.0 / float(base[base > 0].min())
    if mi_of(c_hi) < target:
        return np.minimum(1.0, c_hi * base)
    lo = 0.0
    for _ in range(steps):
        mid = 0.5 * (lo + c_hi)
        lo, c_hi = (lo, mid) if mi_of(mid) >= target else (mid, c_hi)
    return np.minimum(1.0, c_hi * base)


def scheme_reallocation(
    scenario: Scenario,
    cfg: SchemeConfig,
    traj: np.ndarray,
    comm_power: np.ndarray | None,
    delta: np.ndarray | None,
    sensing_power: np.ndarray | None,
    target_bits: float,
    fast: bool = False,
    sensing_time: bool = True,
) -> tuple[np.ndarray, np.ndarray, np.ndarray, bool]:
    """The scheme ``cfg``'s re-allocation of trajectory ``traj``: (delta, comm_power, sensing_power, ok).

    Args:
        scenario: the system.
        cfg: the scheme; its own ``reallocation`` rule, if it has one, is used instead.
        traj: (N, K, 2) metres.
        comm_power: (N, M, K) W current powers or None.
        delta: (N,) current sensing fractions or None (the uniform-power schedule keeps
            their shape; the others re-choose delta from scratch).
        sensing_power: (N, M, B) W current sensing powers or None (offered rescaled).
        target_bits: the MI the schedule aims at.
        fast: coarse schedules (ranking only).
        sensing_time: run the joint sensing-time block (else, for schemes that optimize the
            sensing powers, only the delta LP at the current sensing powers).

    Comm powers: :func:`allocator_comm_power` (per slot the better of the scheme's allocator
    and the current powers). Delta and sensing powers: the sensing-time block (one delta for
    uniform-time), the delta LP when ``sensing_time`` is off, or for uniform-power the current
    delta rescaled by one factor (one common delta without one: :func:`uniform_power_delta`),
    powers P^s / delta. ``ok``: the schedule meets ``target_bits``.
    """
    if cfg.reallocation is not None:
        return cfg.reallocation(scenario, cfg, traj, comm_power, delta, sensing_power, target_bits, fast, sensing_time)
    sc = scenario
    eta_c = allocator_comm_power(sc, traj, comm_power, cfg)
    if not cfg.optimize_sensing:
        d = uniform_power_delta(sc, traj, delta, target_bits, 20 if fast else 45)
        eta_s = uniform_power_sensing(sc, d)
        ok = evaluate(sc, traj, d, eta_c, eta_s, check=False).radar_mi >= target_bits
        return d, eta_c, eta_s, bool(ok)
    eta_s0 = None if sensing_power is None else flat_beams(np.asarray(sensing_power, dtype=float), sc)
    if sensing_time:
        grid, refine, bisect = FAST_SCHEDULE if fast else FULL_SCHEDULE
        d, eta_s, res = solve_sensing_time(
            sc, traj, eta_c, eta_s0, target_bits, uniform=cfg.uniform_delta, grid_points=grid, refine=refine,
            bisect=bisect,
        )  # fmt: skip
        return d, eta_c, eta_s, bool(res.ok)
    d, res = solve_delta(sc, traj, eta_c, eta_s0, target_bits, uniform=cfg.uniform_delta)
    return d, eta_c, eta_s0, bool(res.ok)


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
    if uniform_delta and not cfg.uniform_delta:
        cfg = replace(cfg, uniform_delta=True)
    delta, eta_c, eta_s, ok = scheme_reallocation(sc, cfg, traj, comm_power, None, sensing_power, target, fast)
    return Allocation(traj, delta, eta_c, eta_s, evaluate(sc, traj, delta, eta_c, eta_s), ok)
