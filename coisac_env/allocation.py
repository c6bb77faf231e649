"""The environments' inner allocator: the slot's powers, given the positions and delta.

Agents decide the motion and delta; the powers of the slot come from here. Two modes:

* ``"optimized"`` (default):

  - communication power eta^c (M, K) maximizing the slot's sum rate
    sum_k log2(1 + gamma_k) under the per-BS budgets sum_k eta^c_mk <= P^c_max. The problem
    is nonconvex (interference); :func:`optimize_comm_power` runs projected-gradient ascent
    with a per-slot Armijo step from the uniform point, accepting only improving steps, so
    its value is never below uniform's. Tests compare it with a cvxpy SCA multi-start solve.
  - sensing power eta^s (M, B) maximizing the slot's radar MI under the energy budget
    delta * sum_b eta^s_mb <= Q L P^s_max: :func:`optimize_sensing_power` runs iterative
    water-filling (each BS water-fills against the interference the other BSs cause, a few
    rounds) and keeps the best of that and uniform.

* ``"uniform"``: eta^c_mk = P^c_max / K, and the sensing energy spread evenly over the beams,
  eta^s_mb = P^s_max / delta (the energy budget used in full).

In both modes the sensing budget per beam is computed with max(delta, DELTA_FLOOR): for
delta below DELTA_FLOOR = 1e-3 the budget is not used in full (eta^s_mb <= 1000 P^s_max), which
keeps powers finite at delta = 0, where the MI is zero whatever the power.

Every function takes leading batch axes ``...`` (one per environment) and only numpy: no
cvxpy on the step path. The rates and MI are always computed by :mod:`coisac_env.physics`.
"""

from __future__ import annotations

import itertools

import numpy as np

from coisac_env.physics.sensing import SensingCoefficients, sensing_sinr
from coisac_env.scenario import Scenario

__all__ = [
    "DELTA_FLOOR",
    "POWER_MODES",
    "comm_objective",
    "uniform_comm_power",
    "optimize_comm_power",
    "ascend_comm_power",
    "support_patterns",
    "sensing_budget",
    "uniform_sensing_power",
    "optimize_sensing_power",
    "sensing_objective",
    "project_capped_simplex",
]

POWER_MODES = ("optimized", "uniform")
DELTA_FLOOR = 1e-3
_LN2 = np.log(2.0)


# --- communication power ---------------------------------------------------------------------


def uniform_comm_power(gains: np.ndarray, p_max: float) -> np.ndarray:
    """eta^c_mk = P^c_max / K: (..., M, K) W for gains (..., M, K, K)."""
    k = gains.shape[-1]
    return np.full(gains.shape[:-1], p_max / k)


def _split_gains(gains: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    k = gains.shape[-1]
    diag = np.diagonal(gains, axis1=-2, axis2=-1).copy()  # (..., M, K): G_mkk
    off = gains * (1.0 - np.eye(k))  # (..., M, K, K): zero on i == k
    return diag, off


def _comm_terms(diag, off, eta, noise_w):
    """Signal S_k, interference-plus-noise I_k (both (..., K)) at powers eta (..., M, K)."""
    sig = np.einsum("...mk,...mk->...k", diag, eta)
    inn = np.einsum("...mki,...mi->...k", off, eta) + noise_w
    return sig, inn


def comm_objective(gains: np.ndarray, comm_power: np.ndarray, noise_w: float) -> np.ndarray:
    """sum_k log2(1 + gamma_k) (...,) for one slot: gains (..., M, K, K), powers (..., M, K).

    The same SINR as :func:`coisac_env.physics.comm.comm_sinr` (tested equal); a helper for
    the allocator's line search, not a second definition of the reported rate.
    """
    diag, off = _split_gains(gains)
    sig, inn = _comm_terms(diag, off, comm_power, noise_w)
    return np.log2(1.0 + sig / inn).sum(axis=-1)


def project_capped_simplex(x: np.ndarray, cap: float) -> np.ndarray:
    """Euclidean projection of each row x[..., :] onto {y >= 0, sum(y) <= cap}."""
    y = np.maximum(x, 0.0)
    over = y.sum(axis=-1) > cap
    if not np.any(over):
        return y
    # Projection onto the simplex sum = cap (Duchi et al. 2008), for the rows over the cap.
    u = -np.sort(-x, axis=-1)
    css = np.cumsum(u, axis=-1) - cap
    idx = np.arange(1, x.shape[-1] + 1)
    cond = u - css / idx > 0
    rho = cond.shape[-1] - 1 - np.argmax(cond[..., ::-1], axis=-1)
    theta = np.take_along_axis(css, rho[..., None], axis=-1) / (rho[..., None] + 1.0)
    proj = np.maximum(x - theta, 0.0)
    return np.where(over[..., None], proj, y)


def support_patterns(num_bs: int, num_uavs: int, p_max: float, limit: int = 4096) -> np.ndarray:
    """Candidate starting points: every BS splits P^c_max evenly over a subset of the UAVs.

    All (2^K)^M combinations (the empty subset means the BS is silent) when there are at
    most ``limit`` of them; otherwise only the (K + 1)^M single-UAV-or-silent vertices, and
    when even those exceed ``limit``, none.

    Returns:
        (V, M, K) W.
    """
    subsets = np.array(list(itertools.product((0.0, 1.0), repeat=num_uavs)))  # (2^K, K)
    if len(subsets) ** num_bs > limit:
        subsets = np.vstack([np.zeros(num_uavs), np.eye(num_uavs)])
        if len(subsets) ** num_bs > limit:
            return np.zeros((0, num_bs, num_uavs))
    subsets = p_max * subsets / np.maximum(subsets.sum(axis=1, keepdims=True), 1.0)
    idx = np.array(list(itertools.product(range(len(subsets)), repeat=num_bs)))
    return subsets[idx]


def _take(pick: np.ndarray, a: np.ndarray) -> np.ndarray:
    """a[pick[...], ...] along a's first axis (of length 2), pick (...,) broadcast to a[0]."""
    cond = pick.reshape(pick.shape + (1,) * (a.ndim - 1 - pick.ndim))
    return np.where(cond, a[1], a[0])


def ascend_comm_power(
    gains: np.ndarray, p_max: float, noise_w: float, init: np.ndarray, iterations: int = 12
) -> tuple[np.ndarray, np.ndarray]:
    """Monotone local ascent of sum_k log2(1 + gamma_k) from ``init`` (see :func:`optimize_comm_power`).

    Each iteration proposes two projected steps, a curvature-scaled (diagonal Newton) one and
    a plain gradient one, each with its own step length (doubled on success, quartered on
    failure), and moves to the better one only if it improves the objective.

    Args:
        gains: (..., M, K, K); init: (..., M, K) feasible powers, W.

    Returns:
        eta (..., M, K) W and its objective (...,).
    """
    diag, off = _split_gains(gains)
    d2, o2 = diag**2, off**2
    eta = np.array(init, dtype=float)
    sig, inn = _comm_terms(diag, off, eta, noise_w)
    tot = sig + inn
    val = np.log2(tot / inn).sum(axis=-1)
    batch = val.shape
    newton = np.ones(batch)
    plain = None
    for _ in range(iterations):
        inv_t, inv_i = 1.0 / tot, 1.0 / inn
        # d/d eta_mi of ln-rate: sum_k G_mki / T_k - sum_{k != i} G_mki / I_k  (I_k with noise)
        grad = np.einsum("...mki,...k->...mi", off, inv_t - inv_i) + diag * inv_t[..., None, :]
        hess = np.einsum("...mki,...k->...mi", o2, inv_i**2 - inv_t**2) - d2 * (inv_t**2)[..., None, :]
        curv = np.maximum(-hess, np.abs(grad) / (0.25 * p_max))
        if plain is None:
            plain = 0.25 * p_max / np.maximum(np.sqrt((grad**2).sum(axis=(-2, -1))), 1e-300)
        cand = project_capped_simplex(
            np.stack([eta + newton[..., None, None] * grad / curv, eta + plain[..., None, None] * grad]), p_max
        )
        c_sig, c_inn = _comm_terms(diag, off, cand, noise_w)
        c_tot = c_sig + c_inn
        c_val = np.log2(c_tot / c_inn).sum(axis=-1)  # (2, ...)
        ok_newton, ok_plain = c_val[0] > val, c_val[1] > val
        pick = c_val[1] > c_val[0]
        better = ok_newton | ok_plain
        eta = np.where(better[..., None, None], _take(pick, cand), eta)
        tot = np.where(better[..., None], _take(pick, c_tot), tot)
        inn = np.where(better[..., None], _take(pick, c_inn), inn)
        val = np.where(better, _take(pick, c_val), val)
        newton = np.where(ok_newton, np.minimum(newton * 2.0, 1.0), newton * 0.25)
        plain = np.where(ok_plain, plain * 2.0, plain * 0.25)
    return eta, val


def optimize_comm_power(
    gains: np.ndarray,
    p_max: float,
    noise_w: float,
    iterations: int = 12,
    num_starts: int = 4,
    patterns: np.ndarray | None = None,
) -> tuple[np.ndarray, np.ndarray]:
    """Communication powers maximizing one slot's sum of log2(1 + gamma_k).

    The problem is nonconvex: at high SINR a little interference costs more than a lot of
    extra signal brings, so the best allocations often switch links off. The allocator
    therefore (1) scores every support pattern of :func:`support_patterns` (each BS splitting
    its budget evenly over a subset of UAVs) in one vectorized evaluation, (2) runs
    :func:`ascend_comm_power` from uniform and from the ``num_starts`` best patterns, and
    (3) keeps the best result. Every ascent is monotone and uniform is one of the starts, so
    the value is never below uniform's.

    Args:
        gains: (..., M, K, K) MRT gains of one slot
            (:func:`coisac_env.physics.comm.channel_gains` with N = 1, slot axis dropped).
        p_max: P^c_max, W.
        noise_w: sigma_k^2, W.
        iterations: ascent iterations per start.
        num_starts: how many of the best patterns to start from (besides uniform).
        patterns: optional precomputed (V, M, K) patterns (default :func:`support_patterns`).

    Returns:
        eta: (..., M, K) W, and its objective (...,) in bits/s/Hz (before the (1 - delta) factor).
    """
    m, k = gains.shape[-3], gains.shape[-1]
    if patterns is None:
        patterns = support_patterns(m, k, p_max)
    starts = [uniform_comm_power(gains, p_max)[None]]
    num_starts = min(num_starts, len(patterns))
    if num_starts > 0:
        flat = patterns.reshape(len(patterns), m * k)  # (V, M K)
        g_full = np.swapaxes(gains, -3, -2).reshape(*gains.shape[:-3], k, m * k)  # [k, (m, i)]
        d_full = g_full * np.tile(np.eye(k), (1, m))  # keep i == k
        t = g_full @ flat.T + noise_w  # (..., K, V) total received power incl. noise
        s = d_full @ flat.T  # (..., K, V)
        score = np.log2(t / (t - s)).sum(axis=-2)  # (..., V)
        best = np.argsort(-score, axis=-1)[..., :num_starts]  # (..., S)
        starts.append(np.moveaxis(patterns[best], -3, 0))
    init = np.concatenate(starts, axis=0)  # (1 + S, ..., M, K)
    eta, val = ascend_comm_power(gains[None], p_max, noise_w, init, iterations)
    idx = np.argmax(val, axis=0)  # (...,)
    eta = np.take_along_axis(eta, idx[None, ..., None, None], axis=0)[0]
    val = np.take_along_axis(val, idx[None], axis=0)[0]
    return eta, val


# --- sensing power ---------------------------------------------------------------------------


def sensing_budget(delta: np.ndarray, scenario: Scenario) -> np.ndarray:
    """Per-BS sensing power budget sum_b eta^s_mb = Q L P^s_max / max(delta, DELTA_FLOOR), W."""
    return scenario.num_beams * scenario.p_sense_max_w / np.maximum(np.asarray(delta, dtype=float), DELTA_FLOOR)


def uniform_sensing_power(delta: np.ndarray, scenario: Scenario) -> np.ndarray:
    """eta^s_mb = P^s_max / max(delta, DELTA_FLOOR) on every beam: (..., M, B) for delta (...,)."""
    per_beam = sensing_budget(delta, scenario) / scenario.num_beams
    shape = (*np.shape(delta), scenario.num_bs, scenario.num_beams)
    return np.broadcast_to(np.asarray(per_beam)[..., None, None], shape).copy()


def sensing_objective(coef: SensingCoefficients, sensing_power: np.ndarray) -> np.ndarray:
    """sum_m sum_b log2(1 + gamma^s_mb) (...,) for one slot (the MI before delta / (Q L))."""
    return np.log2(1.0 + sensing_sinr(coef, sensing_power)).sum(axis=(-2, -1))


def _waterfill(levels: np.ndarray, budget: np.ndarray) -> np.ndarray:
    """x_b = (mu - levels_b)^+ with sum_b x_b = budget, along the last axis (levels > 0)."""
    srt = np.sort(levels, axis=-1)
    css = np.cumsum(srt, axis=-1)
    j = np.arange(1, levels.shape[-1] + 1)
    mu = (budget[..., None] + css) / j  # water level if the j lowest levels are active
    active = mu > srt  # True for a prefix
    count = active.sum(axis=-1)
    mu_star = np.take_along_axis(mu, (np.maximum(count, 1) - 1)[..., None], axis=-1)
    return np.maximum(mu_star - levels, 0.0)


def optimize_sensing_power(
    coef: SensingCoefficients, delta: np.ndarray, scenario: Scenario, rounds: int = 2
) -> tuple[np.ndarray, np.ndarray]:
    """Sensing powers maximizing one slot's MI under the energy budget.

    Iterative water-filling: starting from uniform, each BS water-fills its budget against
    noise plus the interference of the other BSs' current powers, ``rounds`` times; the best
    of the iterates (uniform included) by the exact objective is returned, so the result is
    never below uniform. Without interference (one BS) one round is the exact optimum.

    Args:
        coef: one slot's :class:`~coisac_env.physics.sensing.SensingCoefficients`, signal (..., M, B).
        delta: (...,) sensing fractions.
        scenario: the system.
        rounds: water-filling rounds.

    Returns:
        eta^s: (..., M, B) W, and its objective (...,) sum_m sum_b log2(1 + gamma^s_mb).
    """
    budget = np.broadcast_to(sensing_budget(delta, scenario)[..., None], coef.signal.shape[:-1])
    best = uniform_sensing_power(delta, scenario)
    best_val = sensing_objective(coef, best)
    eta = best
    signal = np.maximum(coef.signal, 1e-300)
    for _ in range(rounds):
        interference = np.einsum("...mjb,...jb->...mb", coef.cross, eta)
        eta = _waterfill((interference + coef.noise_w) / signal, budget)
        val = sensing_objective(coef, eta)
        better = val > best_val
        best = np.where(better[..., None, None], eta, best)
        best_val = np.where(better, val, best_val)
    return best, best_val
