"""The search's ranking proxy: Lagrangian values of slot position states, batched.

See :mod:`optimizer.search` for how the proxy ranks candidates and docs/search.md for the
definition v(p) = max_d (1 - d) r(p) + lam MI(p, d).
"""

from __future__ import annotations

import math

import numpy as np

from coisac_env.allocation import comm_objective, optimize_sensing_power, uniform_sensing_power
from coisac_env.physics.comm import channel_gains
from coisac_env.physics.sensing import sensing_coefficients, sensing_sinr, slot_mi
from coisac_env.scenario import Scenario
from optimizer.reallocate import scheme_comm_power
from optimizer.schemes import SchemeConfig

__all__ = ["SlotProxy", "separated"]


class SlotProxy:
    """Lagrangian values of slot position states, batched (see the module docstring).

    Args:
        scenario: the system.
        cfg: the scheme (which allocation the proxy assumes).
        delta_grid: points of the delta grid over [0, 1] (``fixed_delta`` replaces it).
        chunk: position states per batched call (bounds memory: the sensing cross
            coefficients take M^2 B floats per state).
    """

    def __init__(self, scenario: Scenario, cfg: SchemeConfig, delta_grid: int = 11, chunk: int = 2048):
        self.sc = scenario
        self.cfg = cfg
        self.grid = np.linspace(0.0, 1.0, int(delta_grid))
        self.chunk = int(chunk)
        self.states = 0  # position states evaluated (for the stage records)

    def tables(self, pos: np.ndarray, grid: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
        """Rate coefficients and MI on the delta grid of position states.

        Args:
            pos: (P, K, 2) UAV positions of P slot states, metres.
            grid: optional (G,) deltas (default: the proxy's grid).

        Returns:
            r (P,) = sum_k log2(1 + gamma_k) at the scheme's comm powers, and mi (G, P) bits,
            the slot's radar MI at each delta with the scheme's sensing powers.
        """
        sc, cfg = self.sc, self.cfg
        grid = self.grid if grid is None else np.asarray(grid, dtype=float)
        pos = np.asarray(pos, dtype=float)
        p = len(pos)
        r = np.empty(p)
        mi = np.empty((len(grid), p))
        for lo in range(0, p, self.chunk):
            hi = min(p, lo + self.chunk)
            q = pos[lo:hi, None]  # (C, 1, K, 2): one-slot trajectories
            gains = channel_gains(q, sc)[:, 0]  # (C, M, K, K)
            eta_c = scheme_comm_power(sc, cfg, gains)
            r[lo:hi] = comm_objective(gains, eta_c, sc.noise_uav_w)
            coef = sensing_coefficients(q, sc)
            for gi, d in enumerate(grid):
                dd = np.full((hi - lo, 1), d)
                if cfg.optimize_sensing:
                    eta_s, _ = optimize_sensing_power(coef, dd, sc, exact_value=False)
                else:
                    eta_s = uniform_sensing_power(dd, sc)
                mi[gi, lo:hi] = slot_mi(sensing_sinr(coef, eta_s), dd)[:, 0] if d > 0 else 0.0
        self.states += p
        return r, mi

    def values(self, r: np.ndarray, mi: np.ndarray, lam: float, grid: np.ndarray | None = None) -> np.ndarray:
        """max_d (1 - d) r + lam MI(d) over the grid: (P,)."""
        grid = self.grid if grid is None else grid
        return ((1.0 - grid)[:, None] * r[None, :] + lam * mi).max(axis=0)

    def multiplier(self, r: np.ndarray, mi: np.ndarray, target: float, grid: np.ndarray | None = None) -> float:
        """The smallest lam (geometric bisection) at which the per-slot argmax meets ``target``.

        Args:
            r: (N,) and mi: (G, N): the tables of one trajectory's slots.
        """
        grid = self.grid if grid is None else grid
        if len(grid) == 1:  # one fixed delta: the rate a bit of MI costs when delta grows
            tot = float(mi.sum())
            return float(r.sum() * grid[0] / tot) if tot > 0 else 0.0

        def met(lam: float) -> bool:
            g = ((1.0 - grid)[:, None] * r[None, :] + lam * mi).argmax(axis=0)
            return float(mi[g, np.arange(mi.shape[1])].sum()) >= target

        hi = float(np.median(r) / max(float(mi[-1].mean()), 1e-12))
        for _ in range(60):
            if met(hi):
                break
            hi *= 4.0
        lo = hi / 4.0
        for _ in range(60):
            if not met(lo):
                break
            lo /= 4.0
        for _ in range(40):
            mid = math.sqrt(lo * hi)
            lo, hi = (lo, mid) if met(mid) else (mid, hi)
            if hi / lo - 1.0 < 1e-4:
                break
        return hi


def separated(scenario: Scenario, traj: np.ndarray) -> np.ndarray:
    """(T,) True where every pair of UAVs keeps D_min (1 + 1e-6) in every slot: traj (T, N, K, 2).

    Slightly stricter than the evaluator's check (which allows 1e-6 below D_min), so a
    candidate that passes here passes there.
    """
    sc = scenario
    k = sc.num_uavs
    if k < 2 or sc.d_min_m <= 0:
        return np.ones(traj.shape[0], dtype=bool)
    i, j = np.triu_indices(k, 1)
    alt = sc.altitudes
    d2 = ((traj[..., i, :] - traj[..., j, :]) ** 2).sum(-1) + (alt[i] - alt[j]) ** 2  # (T, N, P)
    return (d2 >= sc.d_min_m**2 * (1 + 1e-6)).all(axis=(-2, -1))
