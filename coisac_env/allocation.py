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

import functools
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


def _many_short_rows(x: np.ndarray) -> bool:
    """True when x has short last rows (< 8) in bulk: numpy's per-row reduction loop then
    costs more than one vectorized operation per column (which gives the same numbers)."""
    return x.shape[-1] < 8 and x.size > 64 * x.shape[-1]


def _row_sum(x: np.ndarray) -> np.ndarray:
    """x.sum(axis=-1), bitwise (short rows are summed in order, as numpy does below 8)."""
    if not _many_short_rows(x):
        return x.sum(axis=-1)
    out = x[..., 0].copy()
    for j in range(1, x.shape[-1]):
        out += x[..., j]
    return out


def _row_prod(x: np.ndarray) -> np.ndarray:
    """x.prod(axis=-1) (short rows multiplied in order)."""
    if not _many_short_rows(x):
        return x.prod(axis=-1)
    out = x[..., 0].copy()
    for j in range(1, x.shape[-1]):
        out *= x[..., j]
    return out


def _row_max(x: np.ndarray) -> np.ndarray:
    """x.max(axis=-1) for finite x."""
    if not _many_short_rows(x):
        return x.max(axis=-1)
    out = x[..., 0].copy()
    for j in range(1, x.shape[-1]):
        np.maximum(out, x[..., j], out=out)
    return out


def _row_argmax(x: np.ndarray) -> np.ndarray:
    """x.argmax(axis=-1) (first maximum) for finite x."""
    if not _many_short_rows(x):
        return x.argmax(axis=-1)
    best, idx = x[..., 0].copy(), np.zeros(x.shape[:-1], dtype=np.intp)
    for j in range(1, x.shape[-1]):
        up = x[..., j] > best
        idx[up] = j
        np.maximum(best, x[..., j], out=best)
    return idx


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
    """Euclidean projection of each row x[..., :] onto {y >= 0, sum(y) <= cap}.

    max(x - theta, 0) with theta = max(0, max_j (sum_{i<=j} u_i - cap) / j), u = x sorted in
    decreasing order: for rows over the cap this is the simplex projection of Duchi et al.
    (2008) (the maximum is attained at their rho), for the others theta = 0, i.e. max(x, 0).
    """
    u = np.sort(x, axis=-1)[..., ::-1]
    k = x.shape[-1]
    if _many_short_rows(x):  # column-wise running sums and maxima beat numpy's per-row loops
        css = u.copy()
        for j in range(1, k):
            css[..., j] += css[..., j - 1]
        css -= cap
        css /= _counts(k)
        theta = _row_max(css)[..., None]
    else:
        css = np.cumsum(u, axis=-1)
        css -= cap
        css /= _counts(k)
        theta = css.max(axis=-1, keepdims=True)
    np.maximum(theta, 0.0, out=theta)
    out = x - theta
    return np.maximum(out, 0.0, out=out)


@functools.lru_cache(maxsize=16)
def _counts(k: int) -> np.ndarray:
    """1, 2, ..., k as floats."""
    return np.arange(1.0, k + 1.0)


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


def _ascent_matrices(gains: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Flattened gain matrices of :func:`ascend_comm_power` for gains (..., M, K, K).

    Returns:
        p: (..., M K, 2K): eta_flat @ p = [T_k - sigma^2, I_k - sigma^2] (total and
            interference received power, per UAV k), eta_flat[m K + i] = eta_mi.
        q: (..., 4K, 2 M K): [1/T, 1/I, 1/T^2, 1/I^2] @ q = [gradient, -diagonal Hessian] of
            sum_k ln(T_k / I_k) in eta_flat.
    """
    m, k = gains.shape[-3], gains.shape[-1]
    mk = m * k
    off_mask, sign = _flat_masks(m, k)
    p = np.empty((*gains.shape[:-3], mk, 2 * k))
    p[..., :k] = np.swapaxes(gains, -2, -1).reshape(*gains.shape[:-3], mk, k)  # [(m, i), k] = G_mki
    np.multiply(p[..., :k], off_mask, out=p[..., k:])  # zero where i == k
    q = np.zeros((*gains.shape[:-3], 4 * k, 2 * mk))
    ps = p * sign
    q[..., : 2 * k, :mk] = np.swapaxes(ps, -2, -1)
    q[..., 2 * k :, mk:] = np.swapaxes(p * ps, -2, -1)
    return p, q


@functools.lru_cache(maxsize=16)
def _flat_masks(m: int, k: int) -> tuple[np.ndarray, np.ndarray]:
    """(M K, K) 1 - [i == k] and the (2K,) signs [+1]*K + [-1]*K of :func:`_ascent_matrices`."""
    return np.tile(1.0 - np.eye(k), (m, 1)), np.concatenate([np.ones(k), -np.ones(k)])


def ascend_comm_power(
    gains: np.ndarray, p_max: float, noise_w: float, init: np.ndarray, iterations: int = 12
) -> tuple[np.ndarray, np.ndarray]:
    """Monotone local ascent of sum_k log2(1 + gamma_k) from ``init`` (see :func:`optimize_comm_power`).

    Each iteration proposes two projected steps, a curvature-scaled (diagonal Newton) one and
    a plain gradient one, each with its own step length (doubled on success, quartered on
    failure; the Newton one capped at 1), and moves to the better one only if it improves the
    objective.

    Args:
        gains: (..., M, K, K); init: (..., M, K) feasible powers, W.

    Returns:
        eta (..., M, K) W and its objective (...,).
    """
    m, k = gains.shape[-3], gains.shape[-1]
    init = np.asarray(init, dtype=float)
    batch = np.broadcast_shapes(gains.shape[:-3], init.shape[:-2])
    gains = np.broadcast_to(gains, (*batch, m, k, k))
    p, q = _ascent_matrices(gains)
    eta, val, ti = _ascend(
        p, q, p_max, noise_w, np.broadcast_to(init, (*batch, m, k)).reshape(*batch, 1, m * k), iterations
    )
    return eta.reshape(*batch, m, k), val[..., 0]


def _ascend(p, q, p_max, noise_w, eta, iterations, tol=0.0):
    """The ascent on flat powers eta (..., S, M K) with :func:`_ascent_matrices` p, q.

    Returns eta (..., S, M K), its objective (..., S) in bits and [T, I] (..., S, 2K). With
    tol > 0 it stops once no start improves by more than tol (relative) in an iteration.
    """
    k2 = p.shape[-1]
    k, mk = k2 // 2, p.shape[-2]
    batch = eta.shape[:-1]
    width = mk + k2 + 1
    # rows: the current point, the Newton and the plain proposal; columns: eta | T, I | value
    z = np.empty((*batch, 3, width))
    z[..., 0, :mk] = eta
    ti = eta @ p + noise_w
    z[..., 0, mk:-1] = ti
    z[..., 0, -1] = _row_sum(np.log2(ti[..., :k] / ti[..., k:]))
    flat = z.reshape(-1, 3, width)
    rows = np.arange(flat.shape[0])
    y = np.empty((*batch, 2 * k2))
    dirs = np.empty((*batch, 2, mk))
    p_c = p[..., None, :, :]
    steps = None  # (..., S, 2): Newton and plain step lengths
    step_cap = np.array([1.0, np.inf])
    # views into the buffers, made once (numpy call overhead dominates for one environment)
    cur = z[..., 0, :]
    eta, val, cur_ti = cur[..., :mk], cur[..., -1], cur[..., mk:-1]
    eta_b, val_b = eta[..., None, :], val[..., None]
    y_inv, y_sq = y[..., :k2], y[..., k2:]
    d_newton, d_plain, d_rows = dirs[..., 0, :], dirs[..., 1, :], dirs.reshape(*batch, 2, mk // k, k)
    c_eta, c_tiv, c_val, every = z[..., 1:, :mk], z[..., 1:, mk:-1], z[..., 1:, -1], z[..., :, -1]
    for _ in range(iterations):
        np.divide(1.0, cur_ti, out=y_inv)
        np.multiply(y_inv, y_inv, out=y_sq)
        gh = y @ q  # (..., S, 2 M K): gradient, -diagonal Hessian
        grad = gh[..., :mk]
        curv = np.maximum(gh[..., mk:], np.abs(grad) * (4.0 / p_max))
        if steps is None:
            plain = 0.25 * p_max / np.maximum(np.sqrt((grad * grad).sum(axis=-1)), 1e-300)
            steps = np.empty((*batch, 2))
            steps[..., 0] = 1.0
            steps[..., 1] = plain
        np.divide(grad, curv, out=d_newton)
        d_plain[...] = grad
        dirs *= steps[..., None]
        dirs += eta_b
        cand = project_capped_simplex(d_rows, p_max).reshape(*batch, 2, mk)
        c_eta[...] = cand
        c_ti = cand @ p_c
        c_ti += noise_w
        c_tiv[...] = c_ti
        ratio = c_ti[..., :k] / c_ti[..., k:]
        c_val[...] = _row_sum(np.log2(ratio, out=ratio))  # (..., S, 2)
        ok = c_val > val_b
        old = val.copy() if tol > 0 else None
        # keep the current point unless a proposal is strictly better; ties go to Newton
        cur[...] = flat[rows, _row_argmax(every).reshape(-1)].reshape(cur.shape)
        steps = np.minimum(steps * np.where(ok, 2.0, 0.25), step_cap)
        if tol > 0 and np.all(val - old <= tol * np.abs(old)):
            break
    return z[..., 0, :mk].copy(), z[..., 0, -1].copy(), z[..., 0, mk:-1].copy()


def _best_patterns(ratio: np.ndarray, count: int) -> np.ndarray:
    """Indices (..., count) of the patterns with the largest sum_k log2(ratio_k), best first.

    ratio: (..., V, K) T_k / I_k >= 1 of each pattern. Ranked by the product of the ratios (the
    same order, without a logarithm per entry) when no product overflows, for large batches.
    """
    if ratio.size <= 16384 or ratio.shape[-1] >= 8:  # a few envs: the plain ranking is cheaper
        return np.argsort(-_row_sum(np.log2(ratio)), axis=-1)[..., :count]
    score = _row_prod(ratio)
    if not np.isfinite(score).all():
        score = _row_sum(np.log2(ratio))
    v = score.shape[-1]
    if count < v:
        top = np.argpartition(-score, count - 1, axis=-1)[..., :count]  # the best, unordered
    else:
        top = np.broadcast_to(np.arange(v), score.shape).copy()
    order = np.argsort(-np.take_along_axis(score, top, axis=-1), axis=-1, kind="stable")
    return np.take_along_axis(top, order, axis=-1)


def optimize_comm_power(
    gains: np.ndarray,
    p_max: float,
    noise_w: float,
    iterations: int = 12,
    num_starts: int = 4,
    patterns: np.ndarray | None = None,
    tol: float = 0.0,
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
        tol: stop the ascent early once no start of any batch entry improves by more than
            ``tol`` (relative) in an iteration; 0 runs all ``iterations``.

    Returns:
        eta: (..., M, K) W, and its objective (...,) in bits/s/Hz (before the (1 - delta) factor).
    """
    m, k = gains.shape[-3], gains.shape[-1]
    batch = gains.shape[:-3]
    if patterns is None:
        patterns = support_patterns(m, k, p_max)
    p, q = _ascent_matrices(gains)  # (..., M K, 2K), (..., 4K, 2 M K)
    starts = [np.full((*batch, 1, m * k), p_max / k)]
    num_starts = min(num_starts, len(patterns))
    if num_starts > 0:
        flat = patterns.reshape(len(patterns), m * k)  # (V, M K)
        ti = flat @ p + noise_w  # (..., V, 2K): total and interference power per pattern
        best = _best_patterns(ti[..., :k] / ti[..., k:], num_starts)  # (..., S)
        starts.append(flat[best])
    init = np.concatenate(starts, axis=-2)  # (..., 1 + S, M K)
    eta, val, _ = _ascend(p, q, p_max, noise_w, init, iterations, tol)
    idx = np.argmax(val, axis=-1)  # (...,)
    eta = np.take_along_axis(eta, idx[..., None, None], axis=-2)[..., 0, :]
    val = np.take_along_axis(val, idx[..., None], axis=-1)[..., 0]
    return eta.reshape(*batch, m, k), val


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
    count = (mu > srt).sum(axis=-1)  # the active levels are a prefix
    rows = mu.reshape(-1, mu.shape[-1])
    mu_star = rows[np.arange(len(rows)), (np.maximum(count, 1) - 1).reshape(-1)].reshape(count.shape)
    return np.maximum(mu_star[..., None] - levels, 0.0)


def _sensing_value(coef: SensingCoefficients, eta: np.ndarray, interference: np.ndarray) -> np.ndarray:
    """:func:`sensing_objective` given the interference sum_j cross_mjb eta_jb of ``eta``."""
    return np.log2(1.0 + coef.signal * eta / (interference + coef.noise_w)).sum(axis=(-2, -1))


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
    eta = best
    # the interference of each iterate serves both its objective and the next round's levels
    interference = np.einsum("...mjb,...jb->...mb", coef.cross, eta)
    best_val = _sensing_value(coef, eta, interference)
    signal = np.maximum(coef.signal, 1e-300)
    for _ in range(rounds):
        eta = _waterfill((interference + coef.noise_w) / signal, budget)
        interference = np.einsum("...mjb,...jb->...mb", coef.cross, eta)
        val = _sensing_value(coef, eta, interference)
        better = val > best_val
        best = np.where(better[..., None, None], eta, best)
        best_val = np.where(better, val, best_val)
    return best, best_val
