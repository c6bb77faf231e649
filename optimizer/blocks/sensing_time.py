"""Joint time division and sensing power: delta[n] and eta^s[n] together, by Lagrangian relaxation.

With the trajectory and the comm powers fixed, slot n's rate is (1 - delta[n]) r_n with
r_n = sum_k log2(1 + gamma_k[n]), and its MI is a function of delta[n] alone once the sensing
powers are chosen for that delta:

    MI_n(d) = max( MI at d of the env's water-filling over all Q L beams
                   (:func:`coisac_env.allocation.optimize_sensing_power`, energy d sum_b eta_mb
                   = Q L P^s used in full),
                   MI at d of the current powers rescaled to the same energy (eta d_0 / d) ).

The block solves

    max_delta  sum_n (1 - delta[n]) r_n   s.t.  sum_n MI_n(delta[n]) >= target,  0 <= delta <= 1

by Lagrangian relaxation: for a multiplier lam each slot maximizes -d r_n + lam MI_n(d) over
d in [0, 1] (a grid over d for every slot in one batched call, then a ternary refinement around
each slot's best grid point, every slot in one compiled call per multiplier), and lam is
bisected (geometric) until the MI budget is met from above. In the single-BS case MI_n is the
perspective of a concave function (concave in d) and the relaxation is exact; with several BSs
MI_n is close to concave. The returned point always meets the budget (the solution at the
feasible end of the lam bracket) by the compiled loop's MI, which is the physics' slot MI to
about 1e-13 relative (the AO's acceptance then checks the physics' own MI).

``uniform=True`` (the uniform-time benchmark): one delta for every slot, the smallest meeting
the budget (MI is nondecreasing in d: a grid then bisection on d).

This block is an extension of the paper's order (P2.3 at fixed delta, then P3 at fixed powers):
the LP of :mod:`optimizer.blocks.time_division` keeps the powers, so its energy cap u_n can only
shorten a sensing phase; here sensing time can move between slots with its powers.
"""

from __future__ import annotations

import time

import numpy as np

from coisac_env.allocation import sensing_time_argmax, sensing_time_mi, slot_mi_memo
from coisac_env.physics.comm import channel_gains, comm_sinr
from coisac_env.physics.metrics import flat_beams
from coisac_env.physics.sensing import sensing_coefficients
from coisac_env.scenario import Scenario
from optimizer._solve import BlockResult

__all__ = ["solve_sensing_time", "SlotMI", "rate_coefficients"]


def rate_coefficients(scenario: Scenario, traj: np.ndarray, comm_power: np.ndarray) -> np.ndarray:
    """r_n = sum_k log2(1 + gamma_k[n]) (N,): slot n's rate is (1 - delta[n]) r_n."""
    sinr = comm_sinr(channel_gains(traj, scenario), comm_power, scenario.noise_uav_w)
    return np.log2(1.0 + sinr).sum(axis=-1)


class SlotMI:
    """MI_n(d) and its sensing powers for any (P, N) array of deltas (one compiled call).

    Backed by :func:`coisac_env.allocation.sensing_time_mi` (the env's water-filling and the
    rescaled current powers, scored in the same compiled loop, no per-call copies of the
    coefficients); :meth:`argmax` is the block's per-slot step for one multiplier, with a memo
    of every MI_n(d) it evaluated (the instance belongs to one trajectory and one set of powers).

    Args:
        scenario: the system.
        traj: (N, K, 2) metres.
        sensing_power: optional (N, M, B) or (N, M, Q, L) current powers, offered rescaled
            (energy in full) next to the water-filling; None: water-filling only.
        coef: optional precomputed :func:`sensing_coefficients` of ``traj``.
    """

    def __init__(self, scenario: Scenario, traj: np.ndarray, sensing_power: np.ndarray | None = None, coef=None):
        self.sc = scenario
        self.coef = sensing_coefficients(traj, scenario) if coef is None else coef
        self.calls = 0
        self.eta0 = None
        if sensing_power is not None:
            eta0 = flat_beams(np.asarray(sensing_power, dtype=float), scenario)
            load = eta0.sum(axis=-1).max(axis=-1)  # (N,)
            # per unit delta: eta0 * u_n with u_n load = Q L P^s (energy at the cap)
            with np.errstate(divide="ignore", invalid="ignore"):
                scale = np.where(load > 0, scenario.num_beams * scenario.p_sense_max_w / load, 0.0)
            self.eta0 = eta0 * scale[:, None, None]
        self.memo = slot_mi_memo()

    def __call__(self, delta: np.ndarray, powers: bool = True) -> tuple[np.ndarray, np.ndarray | None]:
        """delta (P, N) -> MI (P, N) bits and powers (P, N, M, B) W (None unless ``powers``)."""
        self.calls += 1
        return sensing_time_mi(self.coef, delta, self.sc, self.eta0, powers=powers)

    def argmax(
        self, r: np.ndarray, lam: float, grid: np.ndarray, mi_grid: np.ndarray, refine: int
    ) -> tuple[np.ndarray, np.ndarray]:
        """argmax_d -d r_n + lam MI_n(d) per slot: the best grid point, then ternary search in its
        bracket (:func:`coisac_env.allocation.sensing_time_argmax`). Returns d (N,) and MI_n(d) (N,)."""
        self.calls += 1
        return sensing_time_argmax(self.coef, r, lam, grid, mi_grid, self.sc, self.eta0, refine, self.memo)


def solve_sensing_time(
    scenario: Scenario,
    traj: np.ndarray,
    comm_power: np.ndarray,
    sensing_power: np.ndarray | None,
    target_bits: float,
    uniform: bool = False,
    grid_points: int = 61,
    refine: int = 16,
    bisect: int = 30,
) -> tuple[np.ndarray, np.ndarray, BlockResult]:
    """The joint (delta, sensing power) step at fixed trajectory and comm powers.

    Args:
        scenario: the system.
        traj: (N, K, 2) metres.
        comm_power: (N, M, K) W (fixed).
        sensing_power: (N, M, B) current sensing powers, offered rescaled per slot (None: only
            the water-filling).
        target_bits: the MI budget to meet (R_min, possibly with a margin).
        uniform: one delta for every slot (the uniform-time benchmark).
        grid_points: grid over delta in [0, 1].
        refine: ternary-search iterations per slot around the best grid point (0: grid only).
        bisect: bisection steps on the multiplier (or on the uniform delta).

    Returns:
        delta (N,), sensing powers (N, M, B) W, and the block result (status ``lagrangian`` /
        ``uniform`` or ``infeasible``; value = sum_n (1 - delta[n]) r_n, the sum rate).
    """
    t0 = time.perf_counter()
    sc = scenario
    n = sc.num_slots
    r = rate_coefficients(sc, traj, comm_power)
    f = SlotMI(sc, traj, sensing_power)
    grid = np.linspace(0.0, 1.0, grid_points)
    mi_grid, _ = f(np.broadcast_to(grid[:, None], (grid_points, n)), powers=False)  # (G, N)

    def finish(delta: np.ndarray, status: str, ok: bool, it: int):
        mi, eta = f(delta[None])
        ok = ok and float(mi.sum()) >= target_bits
        value = float(r @ (1.0 - delta))
        res = BlockResult(status if ok else "infeasible", value, time.perf_counter() - t0, it, "grid+ternary", ok)
        return delta, eta[0], res

    if float(mi_grid[-1].sum()) < target_bits:
        return finish(np.ones(n), "infeasible", False, 0)
    if target_bits <= 0:
        return finish(np.zeros(n), "uniform" if uniform else "lagrangian", True, 0)
    if uniform:
        tot = mi_grid.sum(axis=1)
        g = int(np.argmax(tot >= target_bits))
        lo, hi = (grid[g - 1], grid[g]) if g > 0 else (0.0, 0.0)
        for _ in range(bisect):
            mid = 0.5 * (lo + hi)
            if float(f(np.full((1, n), mid), powers=False)[0].sum()) >= target_bits:
                hi = mid
            else:
                lo = mid
        return finish(np.full(n, hi), "uniform", True, bisect)

    def step(lam: float) -> tuple[np.ndarray, float]:
        d, mi = f.argmax(r, lam, grid, mi_grid, refine)
        return d, float(mi.sum())

    # bracket lam: MI(lam) grows with lam (0 at lam = 0)
    lam_hi = float(np.median(r) / max(float(mi_grid[-1].mean()), 1e-12))
    d_hi, mi_hi = step(lam_hi)
    for _ in range(60):
        if mi_hi >= target_bits:
            break
        lam_hi *= 4.0
        d_hi, mi_hi = step(lam_hi)
    else:
        # the Lagrangian never reaches the budget (should not happen: delta = 1 does)
        return finish(np.ones(n), "infeasible", False, 0)
    lam_lo = lam_hi / 4.0
    for _ in range(60):
        d_lo, mi_lo = step(lam_lo)
        if mi_lo < target_bits:
            break
        lam_hi, d_hi, lam_lo = lam_lo, d_lo, lam_lo / 4.0
    it = 0
    for it in range(1, bisect + 1):  # noqa: B007
        lam = float(np.sqrt(lam_lo * lam_hi))
        d, mi = step(lam)
        if mi >= target_bits:
            lam_hi, d_hi = lam, d
        else:
            lam_lo = lam
        if lam_hi / lam_lo - 1.0 < 1e-6:
            break
    return finish(d_hi, "lagrangian", True, it)
