"""Time division (P3): the LP in delta[n] for fixed powers and trajectory, in closed form.

With powers and trajectory fixed, R[n] = (1 - delta[n]) r_n with r_n = sum_k log2(1 + gamma_k[n])
and the radar MI is sum_n c_n delta[n] with c_n = (1/QL) sum_m sum_b log2(1 + gamma^s_mb[n]);
the sensing-energy constraint delta[n] sum_b eta^s_mb[n] <= Q L P^s_max caps delta[n] at u_n. So

    (P3)  min_delta  sum_n r_n delta[n]   s.t.  sum_n c_n delta[n] >= R_min,  0 <= delta[n] <= u_n,

a fractional knapsack: fill slots in increasing order of r_n / c_n up to u_n until the budget is
met (the last one partially). The uniform-time benchmark has one delta for every slot:
delta = R_min / sum_n c_n, feasible when it is at most min_n u_n.
"""

from __future__ import annotations

import time

import numpy as np

from coisac_env.physics.comm import channel_gains, comm_sinr
from coisac_env.physics.metrics import flat_beams
from coisac_env.physics.sensing import sensing_coefficients, sensing_sinr
from coisac_env.scenario import Scenario
from optimizer._solve import BlockResult

__all__ = ["delta_coefficients", "solve_delta", "knapsack_delta", "uniform_delta"]


def delta_coefficients(
    scenario: Scenario, traj: np.ndarray, comm_power: np.ndarray, sensing_power: np.ndarray
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The LP's data: rate r_n, MI c_n per unit delta, and the energy cap u_n.

    Args:
        scenario: the system.
        traj: (N, K, 2) metres.
        comm_power: (N, M, K) W.
        sensing_power: (N, M, B) or (N, M, Q, L) W.

    Returns:
        r: (N,) bits/s/Hz; c: (N,) bits per unit delta; u: (N,) in [0, 1].
    """
    sc = scenario
    sp = flat_beams(sensing_power, sc)
    sinr = comm_sinr(channel_gains(traj, sc), comm_power, sc.noise_uav_w)
    r = np.log2(1.0 + sinr).sum(axis=-1)
    gs = sensing_sinr(sensing_coefficients(traj, sc), sp)
    c = np.log2(1.0 + gs).sum(axis=(-2, -1)) / sc.num_beams
    load = sp.sum(axis=-1).max(axis=-1)  # (N,) the most loaded BS
    with np.errstate(divide="ignore"):
        u = np.where(load > 0, sc.num_beams * sc.p_sense_max_w / np.where(load > 0, load, 1.0), 1.0)
    return r, c, np.clip(u, 0.0, 1.0)


def knapsack_delta(r: np.ndarray, c: np.ndarray, u: np.ndarray, target: float) -> tuple[np.ndarray, bool]:
    """The closed-form optimum of (P3): min r.delta s.t. c.delta >= target, 0 <= delta <= u.

    Returns:
        (delta, feasible). When infeasible, delta = u where c > 0 (the most MI possible).
    """
    r, c, u = (np.asarray(a, dtype=float) for a in (r, c, u))
    delta = np.zeros_like(c)
    useful = np.flatnonzero((c > 0) & (u > 0))
    if target <= 0:
        return delta, True
    if float(c[useful] @ u[useful]) < target:
        delta[useful] = u[useful]
        return delta, False
    order = useful[np.argsort(r[useful] / c[useful], kind="stable")]
    need = float(target)
    for n in order:
        full = c[n] * u[n]
        if full >= need:
            delta[n] = min(u[n], need / c[n])
            break
        delta[n] = u[n]
        need -= full
    return delta, True


def uniform_delta(c: np.ndarray, u: np.ndarray, target: float) -> tuple[np.ndarray, bool]:
    """One delta for every slot: the smallest meeting the budget, if within every cap."""
    total = float(np.sum(c))
    d = 0.0 if target <= 0 else (np.inf if total <= 0 else target / total)
    cap = float(np.min(u))
    if d > cap:
        return np.full(len(c), cap), False
    return np.full(len(c), d), True


def solve_delta(
    scenario: Scenario,
    traj: np.ndarray,
    comm_power: np.ndarray,
    sensing_power: np.ndarray,
    target_bits: float,
    uniform: bool = False,
) -> tuple[np.ndarray, BlockResult]:
    """(P3) at fixed powers and trajectory; ``uniform`` for the uniform-time benchmark.

    Returns:
        delta (N,) and the block result (status ``closed_form`` or ``infeasible``; value = sum rate).
    """
    t0 = time.perf_counter()
    r, c, u = delta_coefficients(scenario, traj, comm_power, sensing_power)
    delta, ok = uniform_delta(c, u, target_bits) if uniform else knapsack_delta(r, c, u, target_bits)
    value = float(r @ (1.0 - delta))
    status = "closed_form" if ok else "infeasible"
    return delta, BlockResult(status, value, time.perf_counter() - t0, 1, "closed_form", ok)
