"""Communication power (P2.1): SCA on the difference-of-concave sum rate, MRT beams fixed.

For fixed trajectory and delta, with powers x = eta^c / P^c_max and gains normalised by the
UAV noise (Gn = G P^c_max / sigma_k^2), UAV k's rate is

    R_k = log2(1 + sum_{m,i} Gn_mki x_mi) - log2(1 + sum_m sum_{i != k} Gn_mki x_mi),

and the second (concave) term is replaced by its tangent at the current point (the paper's
(Rhat_upper_new) with B^c of (Bcoef_new)): a global upper bound, tight with matching gradient
there, so the surrogate is a concave minorant and every SCA step does not decrease the true
rate. The convex problem is built once with Parameters (DPP) and re-solved with new values.
The best-server benchmark passes a 0/1 mask that caps the powers of non-serving BSs at 0.

Start. SCA is a local method: from uniform powers it converges to a point where every BS
serves every UAV, while the best allocations often switch links off (at high SINR a little
interference costs more than a lot of extra signal brings). So, by default
(``allocator_start=True``), each slot's SCA starts from the better (by the true slot rate) of
the given powers and the env's per-slot allocator
(:func:`coisac_env.allocation.optimize_comm_power`, which scores the BS-to-UAV support
patterns), masked by the best-server mask when there is one. The objective is separable over
slots at fixed trajectory and delta, so the per-slot choice is the best of both, and the block
is never worse than either: in particular never worse than the env's allocator.
"""

from __future__ import annotations

import math
import time

import cvxpy as cp
import numpy as np

from coisac_env.allocation import optimize_comm_power
from coisac_env.physics.comm import channel_gains, comm_sinr, slot_rates
from coisac_env.scenario import Scenario
from optimizer._solve import BlockResult, solve_problem, usable

__all__ = ["CommPowerBlock", "rate_surrogate"]

LN2 = math.log(2.0)


def rate_surrogate(gains_n: np.ndarray, x: np.ndarray, x0: np.ndarray, weight: np.ndarray) -> np.ndarray:
    """The SCA surrogate of the weighted sum rate, in bits, evaluated with numpy (for tests).

    Args:
        gains_n: (N, M, K, K) noise-normalised gains per unit x (Gn above).
        x: (N, M, K) powers where the surrogate is evaluated (in units of P^c_max).
        x0: (N, M, K) the expansion point.
        weight: (N,) slot weights 1 - delta[n].

    Returns:
        (N,) surrogate of (1 - delta[n]) sum_k log2(1 + gamma_k[n]).
    """
    total = np.einsum("nmki,nmi->nk", gains_n, x)
    own = np.einsum("nmkk,nmk->nk", gains_n, x)
    interf, interf0 = total - own, np.einsum("nmki,nmi->nk", gains_n, x0) - np.einsum("nmkk,nmk->nk", gains_n, x0)
    tangent = np.log1p(interf0) + (interf - interf0) / (1.0 + interf0)
    return weight * ((np.log1p(total) - tangent) / LN2).sum(axis=-1)


class CommPowerBlock:
    """(P2.1) for one scenario, built once (DPP) and re-solved.

    Args:
        scenario: the system.
        max_sca: cap on SCA iterations per call.
        tol: relative improvement of the true sum rate below which SCA stops.
        allocator_start: start each slot from the better of the given powers and
            :func:`coisac_env.allocation.optimize_comm_power` (see the module docstring).
    """

    def __init__(self, scenario: Scenario, max_sca: int = 8, tol: float = 1e-4, allocator_start: bool = True) -> None:
        sc = self.scenario = scenario
        self.max_sca, self.tol, self.allocator_start = max_sca, tol, allocator_start
        n, m, k = sc.num_slots, sc.num_bs, sc.num_uavs
        self.shape = (n, m, k)
        self.x = cp.Variable((n, m * k), nonneg=True, name="x_comm")
        self.t = cp.Variable(n * k, name="t_total")
        self.gain = cp.Parameter((n * k, m * k), nonneg=True, name="gain")  # row n*K+k, col m*K+i
        self.weight = cp.Parameter(n * k, nonneg=True, name="weight")  # 1 - delta[n]
        self.lin = cp.Parameter((n, m * k), nonneg=True, name="lin")  # tangent slopes
        self.cap = cp.Parameter((n, m * k), nonneg=True, name="cap")  # 1, or 0 for masked links
        rows = np.repeat(np.arange(n), k)
        per_bs = np.kron(np.eye(m), np.ones((k, 1)))  # (M*K, M): sums over UAVs at each BS
        cons = [
            self.t == cp.sum(cp.multiply(self.gain, self.x[rows, :]), axis=1),
            self.x <= self.cap,
            self.x @ per_bs <= 1.0,
        ]
        obj = cp.sum(cp.multiply(self.weight, cp.log(1.0 + self.t))) - cp.sum(cp.multiply(self.lin, self.x))
        self.problem = cp.Problem(cp.Maximize(obj), cons)
        assert self.problem.is_dcp(dpp=True)

    def _true_rate(self, gains: np.ndarray, eta: np.ndarray, delta: np.ndarray) -> float:
        return float(slot_rates(comm_sinr(gains, eta, self.scenario.noise_uav_w), delta).sum())

    def start_point(self, gains: np.ndarray, x0: np.ndarray, cap: np.ndarray) -> np.ndarray:
        """Per slot, the better of x0 and the env allocator's powers (units of P^c_max, masked by cap)."""
        sc = self.scenario
        p = sc.p_comm_max_w
        eta_a, _ = optimize_comm_power(gains, p, sc.noise_uav_w)
        x_a = np.clip(eta_a / p, 0.0, None) * cap
        x_a /= np.maximum(1.0, x_a.sum(axis=-1, keepdims=True))
        no_sensing = np.zeros(len(x0))  # per-slot rate before the (1 - delta) weight
        r0 = slot_rates(comm_sinr(gains, x0 * p, sc.noise_uav_w), no_sensing)
        ra = slot_rates(comm_sinr(gains, x_a * p, sc.noise_uav_w), no_sensing)
        return np.where((ra > r0)[:, None, None], x_a, x0)

    def solve(
        self, traj: np.ndarray, delta: np.ndarray, eta0: np.ndarray, mask: np.ndarray | None = None
    ) -> tuple[np.ndarray, BlockResult]:
        """SCA iterations from ``eta0`` until the true sum rate stops improving.

        Args:
            traj: (N, K, 2) metres (the MRT beams follow it).
            delta: (N,) sensing fractions.
            eta0: (N, M, K) starting powers, W (must meet the power budget).
            mask: optional (N, M, K) boolean, the links allowed to carry power.

        Returns:
            eta: (N, M, K) W, never worse than ``eta0`` in true sum rate (nor, with
            ``allocator_start``, than the env's allocator); and the block result.
        """
        t0 = time.perf_counter()
        sc = self.scenario
        n, m, k = self.shape
        p = sc.p_comm_max_w
        gains = channel_gains(traj, sc)
        gn = gains * p / sc.noise_uav_w
        self.gain.value = np.ascontiguousarray(gn.transpose(0, 2, 1, 3).reshape(n * k, m * k))
        w = np.clip(1.0 - np.asarray(delta, dtype=float), 0.0, None)
        self.weight.value = np.repeat(w, k)
        cap = np.ones(self.shape) if mask is None else np.asarray(mask, dtype=float)
        self.cap.value = cap.reshape(n, m * k)
        x0 = np.clip(np.asarray(eta0, dtype=float) / p, 0.0, None) * cap
        given = self._true_rate(gains, x0 * p, delta)
        if self.allocator_start:
            x0 = self.start_point(gains, x0, cap)
        best = self._true_rate(gains, x0 * p, delta)
        status, solver, value, it = "skipped", "", float("nan"), 0
        eye = np.eye(k, dtype=bool)
        for it in range(1, self.max_sca + 1):  # noqa: B007
            total0 = np.einsum("nmki,nmi->nk", gn, x0)
            interf0 = total0 - np.einsum("nmkk,nmk->nk", gn, x0)
            # slope on x_mi of sum_k w_n ln(1 + I_k): sum_{k != i} w_n Gn_mki / (1 + I_k)
            slope = np.einsum("nmki,nk->nmi", np.where(eye, 0.0, gn), w[:, None] / (1.0 + interf0))
            self.lin.value = np.clip(slope, 0.0, None).reshape(n, m * k)
            status, solver, _ = solve_problem(self.problem)
            if not usable(status) or self.x.value is None:
                break
            x = np.clip(self.x.value.reshape(self.shape), 0.0, None) * cap
            x /= np.maximum(1.0, x.sum(axis=-1, keepdims=True))  # solver tolerance on the budget
            rate = self._true_rate(gains, x * p, delta)
            value = float(rate_surrogate(gn, x, x0, w).sum())
            if rate < best:
                break
            gain, best, x0 = rate - best, rate, x
            if gain <= self.tol * max(abs(best), 1e-12):
                break
        ok = usable(status) or it > 1 or best > given
        return x0 * p, BlockResult(status, value, time.perf_counter() - t0, it, solver, ok)
