"""Compiled loops of the inner allocator (:mod:`coisac_env.allocation`), one environment at a time.

The allocator runs every env step, on arrays of a few dozen numbers per environment, where
numpy's per-call overhead (about a microsecond) is most of the cost; these numba kernels run
the same algorithms as plain loops. :mod:`coisac_env.allocation` documents the algorithms and
is the only caller. The rates and the MI the environments report are always computed by
:mod:`coisac_env.physics`: the objectives here only steer the search.

Compiled on first use and cached on disk (``cache=True``), so only the first process on a
machine pays the compile time (a few seconds).
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit, prange, types

_INV_LN2 = 1.0 / math.log(2.0)

# One signature for the kernels that callers reach with a literal flag (a constant True/False in
# a compiled caller) as well as a plain bool: without it numba compiles one specialization per
# literal value (issue 12: about 5 s of compile time). Inputs are typed read-only, which every
# array converts to; these few compile at import (from the cache after the first process).
_F8 = types.float64
_B1 = types.boolean
_I8 = types.int64


def _arr(ndim: int, readonly: bool = False, dtype=_F8) -> types.Array:
    return types.Array(dtype, ndim, "C", readonly=readonly)


# --- communication power ---------------------------------------------------------------------


@njit(cache=True)
def _fill_terms(gains, p):
    """p[m K + i, k] = G_mki, p[m K + i, K + k] = G_mki [i != k] for gains (M, K, K)."""
    m_, k_ = gains.shape[0], gains.shape[1]
    for m in range(m_):
        for k in range(k_):
            for i in range(k_):
                g = gains[m, k, i]
                p[m * k_ + i, k] = g
                p[m * k_ + i, k_ + k] = 0.0 if i == k else g


@njit(cache=True, inline="always")
def _received(eta, p, noise, ti):
    """ti = eta @ p + noise: total (ti[:K]) and interference (ti[K:]) power per UAV, W."""
    for c in range(ti.shape[0]):
        ti[c] = noise
    for j in range(eta.shape[0]):
        e = eta[j]
        if e != 0.0:
            for c in range(ti.shape[0]):
                ti[c] += e * p[j, c]


@njit(cache=True, inline="always")
def _log_ratio_sum(ti, k_):
    """sum_k log2(T_k / I_k), bits/s/Hz: one logarithm of the product unless it would overflow."""
    r = 1.0
    for k in range(k_):
        r *= ti[k] / ti[k_ + k]
    if 1e-300 < r < 1e300:
        return math.log(r) * _INV_LN2
    s = 0.0
    for k in range(k_):
        s += math.log(ti[k] / ti[k_ + k])
    return s * _INV_LN2


@njit(cache=True, inline="always")
def project_row(x, base, k_, cap, u):
    """x[base : base + K] projected onto {y >= 0, sum y <= cap} in place; u: (K,) scratch.

    max(x - theta, 0) with theta = max(0, max_j (sum_{i<=j} u_i - cap) / j), u = x sorted in
    decreasing order (insertion sort: K is small): for rows over the cap this is the simplex
    projection of Duchi et al. (2008) (the maximum is attained at their rho), for the others
    theta = 0, i.e. max(x, 0).
    """
    for i in range(k_):
        v = x[base + i]
        j = i
        while j > 0 and u[j - 1] < v:
            u[j] = u[j - 1]
            j -= 1
        u[j] = v
    theta = 0.0
    css = 0.0
    for j in range(k_):
        css += u[j]
        t = (css - cap) / (j + 1.0)
        if t > theta:
            theta = t
    for i in range(k_):
        x[base + i] = max(x[base + i] - theta, 0.0)


@njit(cache=True)
def project_rows(x, cap):
    """:func:`project_row` of every row of x (R, K), in place."""
    u = np.empty(x.shape[1])
    for r in range(x.shape[0]):
        project_row(x[r], 0, x.shape[1], cap, u)


@njit(cache=True)
def ascent_scratch(m_, k_):
    """Scratch floats :func:`_ascend_one` needs for M BSs and K UAVs."""
    return 4 * m_ * k_ + 9 * k_ + 2


@njit(cache=True)
def _ascend_one(p, p_max, noise, eta, iterations, m_, k_, work):
    """The monotone ascent of :func:`coisac_env.allocation.ascend_comm_power` from ``eta``
    (M K,), in place; returns its objective sum_k log2(T_k / I_k). ``work``: scratch of at
    least :func:`ascent_scratch` floats (allocated once per environment, not per start)."""
    mk, k2 = eta.shape[0], 2 * k_
    ti, grad, curv = work[:k2], work[k2 : k2 + mk], work[k2 + mk : k2 + 2 * mk]
    at = k2 + 2 * mk
    cand = work[at : at + 2 * mk].reshape((2, mk))
    at += 2 * mk
    cti = work[at : at + 2 * k2].reshape((2, k2))
    at += 2 * k2
    inv, u, cval = work[at : at + k2], work[at + k2 : at + k2 + k_], work[at + k2 + k_ : at + k2 + k_ + 2]
    _received(eta, p, noise, ti)
    val = _log_ratio_sum(ti, k_)
    step_newton, step_plain = 1.0, 0.0
    for it in range(iterations):
        for c in range(k2):
            inv[c] = 1.0 / ti[c]
        gnorm = 0.0
        for j in range(mk):
            g = 0.0
            h = 0.0
            for k in range(k_):
                a = p[j, k] * inv[k]
                b = p[j, k_ + k] * inv[k_ + k]
                g += a - b
                h += a * a - b * b
            grad[j] = g
            curv[j] = max(h, abs(g) * (4.0 / p_max))
            gnorm += g * g
        if it == 0:
            step_plain = 0.25 * p_max / max(math.sqrt(gnorm), 1e-300)
        for j in range(mk):
            d = grad[j] / curv[j] if curv[j] > 0.0 else 0.0
            cand[0, j] = eta[j] + step_newton * d
            cand[1, j] = eta[j] + step_plain * grad[j]
        for c in range(2):
            for m in range(m_):  # each BS's row onto {y >= 0, sum y <= P^c_max}
                project_row(cand[c], m * k_, k_, p_max, u)
            _received(cand[c], p, noise, cti[c])
            cval[c] = _log_ratio_sum(cti[c], k_)
        # keep the current point unless a proposal is strictly better; ties go to Newton
        best = -1
        best_val = val
        for c in range(2):
            if cval[c] > best_val:
                best, best_val = c, cval[c]
        ok_newton, ok_plain = cval[0] > val, cval[1] > val
        if best >= 0:
            eta[:] = cand[best]
            ti[:] = cti[best]
            val = best_val
        step_newton = min(step_newton * (2.0 if ok_newton else 0.25), 1.0)
        step_plain = step_plain * (2.0 if ok_plain else 0.25)
    return val


@njit(types.boolean(_arr(2, True), _F8, _arr(2, True), _I8, _I8, _B1, _arr(1, dtype=_I8)), cache=True)
def _rank_patterns(p, noise, subsets, m_, count, use_log, best_idx):
    """The ``count`` support patterns with the largest sum_k log2(T_k / I_k), best first, into
    best_idx; ties go to the lower index.

    Pattern v = sum_m s_m S^(M-1-m) (itertools.product order, as
    :func:`coisac_env.allocation.support_patterns`) gives BS m the powers subsets[s_m]. The
    patterns are enumerated with running sums over the BSs, the last BS innermost. Scores are
    products of the ratios T_k / I_k (the same order as the sum of logarithms, without a
    division per pattern) unless ``use_log``. Returns False if a product overflowed or
    underflowed (the caller then retries with logs).
    """
    s_, k_ = subsets.shape
    k2 = 2 * k_
    # contribution of BS m's subset s to [T, I] - noise
    contrib = np.zeros((m_, k2, s_))  # [m, c, s]: the S splits contiguous
    for m in range(m_):
        for s in range(s_):
            for i in range(k_):
                e = subsets[s, i]
                if e != 0.0:
                    for c in range(k2):
                        contrib[m, c, s] += e * p[m * k_ + i, c]
    best_score = np.full(count, -np.inf)
    for i in range(count):
        best_idx[i] = -1
    # stack[m] = noise + the contributions of BSs 0..m-1 at their current digits
    stack = np.empty((m_, k2))
    digits = np.zeros(m_, dtype=np.int64)
    for c in range(k2):
        stack[0, c] = noise
    for m in range(1, m_):
        for c in range(k2):
            stack[m, c] = stack[m - 1, c] + contrib[m - 1, c, 0]
    last = m_ - 1
    num_prefix = s_**last
    nums = np.empty(s_)
    dens = np.empty(s_)
    for pre in range(num_prefix):
        if pre > 0:  # odometer over the first M - 1 digits
            m = last - 1
            while digits[m] == s_ - 1:
                digits[m] = 0
                m -= 1
            digits[m] += 1
            for j in range(m, last):
                for c in range(k2):
                    stack[j + 1, c] = stack[j, c] + contrib[j, c, digits[j]]
        # the S patterns that differ in the last BS only: numerators and denominators first
        for s in range(s_):
            nums[s] = 1.0
            dens[s] = 1.0
        for k in range(k_):
            t0, i0 = stack[last, k], stack[last, k_ + k]
            for s in range(s_):
                nums[s] *= t0 + contrib[last, k, s]
                dens[s] *= i0 + contrib[last, k_ + k, s]
        for s in range(s_):
            if use_log:
                score = 0.0
                for k in range(k_):
                    score += math.log(
                        (stack[last, k] + contrib[last, k, s]) / (stack[last, k_ + k] + contrib[last, k_ + k, s])
                    )
            else:  # prod T / prod I against the threshold, without a division per pattern
                num, den = nums[s], dens[s]
                if not (num < np.inf and den > 0.0):
                    return False
                if not num > best_score[count - 1] * den:
                    continue
                score = num / den
            if score > best_score[count - 1]:
                v = pre * s_ + s
                j = count - 1
                while j > 0 and best_score[j - 1] < score:
                    best_score[j] = best_score[j - 1]
                    best_idx[j] = best_idx[j - 1]
                    j -= 1
                best_score[j] = score
                best_idx[j] = v
    return True


@njit(cache=True)
def _comm_one(gains, p_max, noise, subsets, num_starts, iterations, eta_out, val_out):
    """:func:`comm_allocate` for one environment: gains (M, K, K), eta_out (M, K)."""
    m_, k_ = gains.shape[0], gains.shape[1]
    mk = m_ * k_
    p = np.empty((mk, 2 * k_))
    _fill_terms(gains, p)
    top = np.empty(max(num_starts, 1), dtype=np.int64)
    if num_starts > 0 and not _rank_patterns(p, noise, subsets, m_, num_starts, False, top):
        _rank_patterns(p, noise, subsets, m_, num_starts, True, top)
    eta = np.empty(mk)
    best_eta = np.empty(mk)
    work = np.empty(ascent_scratch(m_, k_))
    best_val = -np.inf
    s_ = subsets.shape[0]
    for s in range(num_starts + 1):
        if s == 0:
            eta[:] = p_max / k_
        else:
            v = top[s - 1]
            for m in range(m_ - 1, -1, -1):  # the digits of v, last BS first
                for i in range(k_):
                    eta[m * k_ + i] = subsets[v % s_, i]
                v //= s_
        val = _ascend_one(p, p_max, noise, eta, iterations, m_, k_, work)
        if val > best_val:  # ties to the earlier start
            best_val = val
            best_eta[:] = eta
    for m in range(m_):
        for i in range(k_):
            eta_out[m, i] = best_eta[m * k_ + i]
    val_out[0] = best_val


@njit(cache=True)
def comm_allocate(gains, p_max, noise, subsets, num_starts, iterations, eta_out, val_out):
    """Optimized communication powers of every environment (see
    :func:`coisac_env.allocation.optimize_comm_power`).

    Args:
        gains: (E, M, K, K) MRT gains.
        subsets: (S, K) W, the per-BS splits of the support patterns (S^M patterns).
        num_starts: pattern starts besides uniform (at most S^M).
        eta_out: (E, M, K) W, written; val_out: (E,) objectives, written.
    """
    for e in range(gains.shape[0]):
        _comm_one(gains[e], p_max, noise, subsets, num_starts, iterations, eta_out[e], val_out[e : e + 1])


@njit(cache=True, parallel=True)
def comm_allocate_parallel(gains, p_max, noise, subsets, num_starts, iterations, eta_out, val_out):
    """:func:`comm_allocate` with the environments split over threads."""
    for e in prange(gains.shape[0]):
        _comm_one(gains[e], p_max, noise, subsets, num_starts, iterations, eta_out[e], val_out[e : e + 1])


@njit(cache=True)
def comm_ascend(gains, p_max, noise, init, iterations, eta_out, val_out):
    """:func:`_ascend_one` from init (E, M, K) for every environment, into eta_out, val_out."""
    e_, m_, k_ = gains.shape[0], gains.shape[1], gains.shape[2]
    mk = m_ * k_
    p = np.empty((mk, 2 * k_))
    eta = np.empty(mk)
    work = np.empty(ascent_scratch(m_, k_))
    for e in range(e_):
        _fill_terms(gains[e], p)
        for m in range(m_):
            for i in range(k_):
                eta[m * k_ + i] = init[e, m, i]
        val_out[e] = _ascend_one(p, p_max, noise, eta, iterations, m_, k_, work)
        for m in range(m_):
            for i in range(k_):
                eta_out[e, m, i] = eta[m * k_ + i]


# --- sensing power ---------------------------------------------------------------------------


@njit(cache=True, inline="always")
def _interference(cross, eta, out):
    """out[m, b] = sum_j cross[m, j, b] eta[j, b] for one environment."""
    m_, b_ = eta.shape
    for m in range(m_):  # the beam axis innermost: contiguous, vectorized
        for b in range(b_):
            out[m, b] = 0.0
        for j in range(m_):
            for b in range(b_):
                out[m, b] += cross[m, j, b] * eta[j, b]


@njit(cache=True)
def _sensing_value(signal, eta, interf, noise):
    """sum_m sum_b log2(1 + signal eta / (interference + noise)), exactly (log1p per beam)."""
    s = 0.0
    for m in range(eta.shape[0]):
        for b in range(eta.shape[1]):
            s += math.log1p(signal[m, b] * eta[m, b] / (interf[m, b] + noise))
    return s * _INV_LN2


@njit(cache=True, inline="always")
def _sensing_score(signal, inv_signal, eta, interf, noise, levels):
    """:func:`_sensing_value` up to rounding (about 1e-13 relative), for ranking iterates, and
    the water-filling levels (interference + noise) / signal of the next round, into levels.

    The logarithm of running products of the 1 + gamma_b, one logarithm per 1e200 (and one
    per factor above 1e100), instead of one per beam.
    """
    acc = 0.0
    prod = 1.0
    for m in range(eta.shape[0]):
        for b in range(eta.shape[1]):
            d = interf[m, b] + noise
            levels[m, b] = d * inv_signal[m, b]
            f = 1.0 + signal[m, b] * eta[m, b] / d
            if f > 1e100:  # would overflow the running product
                acc += math.log(f)
                continue
            prod *= f
            if prod > 1e200:
                acc += math.log(prod)
                prod = 1.0
    return (acc + math.log(prod)) * _INV_LN2


@njit(cache=True, inline="always")
def _waterfill_row(levels, budget, out):
    """out_b = (mu - levels_b)^+ with sum_b out_b = budget (levels > 0).

    Newton's method on the piecewise-linear f(mu) = sum_b (mu - levels_b)^+ from
    mu = budget + min(levels) (one active beam, at or above the root): each step solves for mu
    with the levels below the current mu active, mu falls monotonically and stops once the
    active set no longer changes (a few passes; no sort).
    """
    b_ = levels.shape[0]
    low = np.inf
    for b in range(b_):
        low = min(low, levels[b])
    mu = budget + low
    for _ in range(b_ + 1):
        total = 0.0
        count = 0.0
        for b in range(b_):  # branch-free, so that the loop vectorizes
            active = levels[b] < mu
            total += levels[b] if active else 0.0
            count += 1.0 if active else 0.0
        if count == 0.0:  # no budget: nothing to fill
            break
        new = (budget + total) / count
        if not new < mu:
            break
        mu = new
    for b in range(b_):
        out[b] = max(mu - levels[b], 0.0)


@njit(cache=True)
def _sensing_core(signal, inv_signal, cross, noise, budget, rounds, eta, best, interf, best_interf, levels):
    """The water-filling iterations of :func:`_sensing_one` into ``best`` (M, B), with scratch
    eta, interf, levels (M, B) and the interference of ``best`` left in best_interf; returns
    the best iterate's ranking score (:func:`_sensing_score`)."""
    m_, b_ = signal.shape
    best[:, :] = budget / b_  # uniform
    _interference(cross, best, interf)
    best_interf[:, :] = interf
    best_score = _sensing_score(signal, inv_signal, best, interf, noise, levels)
    for _ in range(rounds):
        for m in range(m_):
            _waterfill_row(levels[m], budget, eta[m])
        _interference(cross, eta, interf)
        score = _sensing_score(signal, inv_signal, eta, interf, noise, levels)  # and the next levels
        if score > best_score:  # ties to the earlier iterate
            best_score = score
            best[:, :] = eta
            best_interf[:, :] = interf
    return best_score


@njit(cache=True)
def _inverse_signal(signal, out):
    """out = 1 / max(signal, 1e-300), elementwise (M, B)."""
    for m in range(signal.shape[0]):
        for b in range(signal.shape[1]):
            out[m, b] = 1.0 / max(signal[m, b], 1e-300)


@njit(types.void(_arr(2, True), _arr(3, True), _F8, _F8, _I8, _B1, _arr(2), _arr(1)), cache=True)
def _sensing_one(signal, cross, noise, budget, rounds, exact, best, val_out):
    """:func:`sensing_allocate` for one environment: signal (M, B), cross (M, J, B), best (M, B)."""
    m_, b_ = signal.shape
    eta = np.empty((m_, b_))
    interf = np.empty((m_, b_))
    best_interf = np.empty((m_, b_))
    levels = np.empty((m_, b_))
    inv_signal = np.empty((m_, b_))
    _inverse_signal(signal, inv_signal)
    best_score = _sensing_core(signal, inv_signal, cross, noise, budget, rounds, eta, best, interf, best_interf, levels)
    val_out[0] = _sensing_value(signal, best, best_interf, noise) if exact else best_score


@njit(types.void(_arr(3, True), _arr(4, True), _F8, _arr(1, True), _I8, _B1, _arr(3), _arr(1)), cache=True)
def sensing_allocate(signal, cross, noise, budget, rounds, exact, eta_out, val_out):
    """Iterative water-filling of :func:`coisac_env.allocation.optimize_sensing_power`.

    Args:
        signal: (E, M, B); cross: (E, M, J, B) sensing coefficients.
        budget: (E,) per-BS power budget sum_b eta_mb, W.
        exact: the objective by log1p per beam, else the ranking score (:func:`_sensing_score`).
        eta_out: (E, M, B) W, written; val_out: (E,) objectives, written.
    """
    for e in range(signal.shape[0]):
        _sensing_one(signal[e], cross[e], noise, budget[e], rounds, exact, eta_out[e], val_out[e : e + 1])


@njit(cache=True, parallel=True)
def sensing_allocate_parallel(signal, cross, noise, budget, rounds, exact, eta_out, val_out):
    """:func:`sensing_allocate` with the environments split over threads."""
    for e in prange(signal.shape[0]):
        _sensing_one(signal[e], cross[e], noise, budget[e], rounds, exact, eta_out[e], val_out[e : e + 1])


#: Environments from which the threaded drivers pay for their start-up (a few microseconds).
PARALLEL_FROM = 16


# --- the sensing-time block's slot MI (optimizer.blocks.sensing_time) ------------------------


@njit(cache=True)
def slot_scratch(m_, b_):
    """Scratch (7, M, B) for :func:`_slot_mi`: eta, best, interf, best_interf, levels, inv_signal, spare."""
    return np.empty((7, m_, b_))


@njit(_F8(_arr(2, True), _arr(3, True), _F8, _arr(2, True), _B1, _F8, _F8, _I8, _F8, _arr(3), _B1, _arr(2)), cache=True)
def _slot_mi(signal, cross, noise, eta_unit, has_unit, energy, floor, rounds, d, work, want, eta_out):
    """MI_n(d) of :class:`optimizer.blocks.sensing_time.SlotMI` for one slot, bits.

    The better of the water-filling at the budget energy / max(d, floor)
    (:func:`_sensing_core`, as :func:`coisac_env.allocation.optimize_sensing_power`) and, when
    ``has_unit``, eta_unit / d (the current powers at the full energy), each scored
    d / B sum_mb log2(1 + gamma_mb) by :func:`_sensing_score` (the exact sum to about 1e-13
    relative); 0 for d <= 0. signal, eta_unit (M, B), cross (M, J, B), work
    :func:`slot_scratch`; with ``want`` the chosen powers go to eta_out (M, B), W.
    """
    m_, b_ = signal.shape
    d = min(max(d, 0.0), 1.0)
    eta, best, interf, best_interf, levels, inv_signal, spare = (
        work[0], work[1], work[2], work[3], work[4], work[5], work[6],
    )  # fmt: skip
    if d <= 0.0 and not want:
        return 0.0
    _inverse_signal(signal, inv_signal)
    budget = energy / max(d, floor)
    score = _sensing_core(signal, inv_signal, cross, noise, budget, rounds, eta, best, interf, best_interf, levels)
    mi = d / b_ * score
    chosen = best
    if has_unit and d > 0.0:
        inv = 1.0 / d
        for m in range(m_):
            for b in range(b_):
                spare[m, b] = eta_unit[m, b] * inv
        _interference(cross, spare, interf)
        mi_r = d / b_ * _sensing_score(signal, inv_signal, spare, interf, noise, levels)
        if mi_r > mi:
            mi = mi_r
            chosen = spare
    if want:
        eta_out[:, :] = chosen
    return mi if d > 0.0 else 0.0


@njit(cache=True)
def slot_mi_table(signal, cross, noise, eta_unit, has_unit, energy, floor, rounds, delta, want, mi_out, eta_out):
    """MI_n(delta[p, n]) (:func:`_slot_mi`) for every (p, n), into mi_out (P, N).

    Args:
        signal: (N, M, B); cross: (N, M, J, B) sensing coefficients; eta_unit: (N, M, B) W
            (read only when ``has_unit``).
        energy: Q L P^s_max, W; floor: the budget's delta floor.
        delta: (P, N) sensing fractions.
        want: also write the chosen powers to eta_out (P, N, M, B) W (else eta_out is not touched).
    """
    m_, b_ = signal.shape[1], signal.shape[2]
    work = slot_scratch(m_, b_)
    for p in range(delta.shape[0]):
        for n in range(delta.shape[1]):
            out = eta_out[p, n] if want else work[6]
            mi_out[p, n] = _slot_mi(
                signal[n], cross[n], noise, eta_unit[n], has_unit, energy, floor, rounds, delta[p, n], work, want, out
            )


@njit(cache=True)
def _memo_mi(memo, n, d, signal, cross, noise, eta_unit, has_unit, energy, floor, rounds, work):
    """:func:`_slot_mi` of slot n at d, looked up in / stored into ``memo`` (keyed by (n, d) exactly)."""
    key = (float(n), d)
    if key in memo:
        return memo[key]
    v = _slot_mi(signal[n], cross[n], noise, eta_unit[n], has_unit, energy, floor, rounds, d, work, False, work[6])
    memo[key] = v
    return v


@njit(cache=True)
def slot_argmax(
    signal, cross, noise, eta_unit, has_unit, energy, floor, rounds, r, lam, grid, mi_grid, refine, memo, d_out, mi_out
):
    """argmax_d -d r_n + lam MI_n(d) for every slot n: the best grid point, then ``refine``
    ternary steps in its bracket and the bracket's midpoint, kept only if strictly better
    (:func:`optimizer.blocks.sensing_time._per_slot`, one slot at a time).

    Args:
        r: (N,) rate coefficients; lam: the multiplier; grid: (G,) deltas; mi_grid: (G, N)
            MI_n(grid[g]) bits.
        memo: a numba typed dict (n, d) -> MI_n(d) shared by the calls of one block solve:
            the ternary points are exact functions of the bracket, so later multipliers
            that retrace a path reuse its evaluations.
        d_out: (N,) the chosen deltas; mi_out: (N,) their MI_n, bits (written).
    """
    n_, g_ = r.shape[0], grid.shape[0]
    m_, b_ = signal.shape[1], signal.shape[2]
    work = slot_scratch(m_, b_)
    for n in range(n_):
        g = 0
        best_v = -grid[0] * r[n] + lam * mi_grid[0, n]
        for i in range(1, g_):
            v = -grid[i] * r[n] + lam * mi_grid[i, n]
            if v > best_v:  # the first maximum, as np.argmax
                g, best_v = i, v
        d_out[n] = grid[g]
        mi_out[n] = mi_grid[g, n]
        if refine <= 0:
            continue
        lo = grid[max(g - 1, 0)]
        hi = grid[min(g + 1, g_ - 1)]
        for _ in range(refine):
            m1 = lo + (hi - lo) / 3.0
            m2 = hi - (hi - lo) / 3.0
            mi1 = _memo_mi(memo, n, m1, signal, cross, noise, eta_unit, has_unit, energy, floor, rounds, work)
            mi2 = _memo_mi(memo, n, m2, signal, cross, noise, eta_unit, has_unit, energy, floor, rounds, work)
            v1 = -m1 * r[n] + lam * mi1
            v2 = -m2 * r[n] + lam * mi2
            if v1 >= v2:
                hi = m2
            else:
                lo = m1
        mid = 0.5 * (lo + hi)
        mi_mid = _memo_mi(memo, n, mid, signal, cross, noise, eta_unit, has_unit, energy, floor, rounds, work)
        if -mid * r[n] + lam * mi_mid > best_v:
            d_out[n] = mid
            mi_out[n] = mi_mid
