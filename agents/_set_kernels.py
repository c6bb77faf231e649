"""The set policy's actor as one compiled call (:class:`agents.set_policy.CompiledSetNet`).

The actor's arithmetic at K = M = 4 is about 240k multiply-adds and 4,600 tanh: as numpy calls
that took 110-170 us per decision, most of it in per-call overhead and in numpy's tanh. Here the
same layers are plain loops, the weights one flat vector (:func:`flat_weights`, one argument
instead of twenty), and tanh is computed from expm1 (``_tanh``: agrees with ``math.tanh`` to a
few units in the last place, and runs about 2x faster). The numbers are the network's:
tested equal to the torch network (float64) to 1e-6.

Compiled on first use and cached on disk (``cache=True``), a few seconds once per machine.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

#: LLVM may reorder the sums (vectorized dot products) and fuse multiply-adds; nothing else
_FASTMATH = {"reassoc", "contract"}


def flat_weights(mlps, heads) -> np.ndarray:
    """The actor's weights as one float64 vector in :func:`set_actor`'s order.

    Args:
        mlps: four (w1 (H, I), b1 (H,), w2 (H, H), b2 (H,)) for the self, BS, UAV encoders and the
            body (I = 4, 3, 3, 5 H + G).
        heads: (w_v (2, H), b_v (2,), w_d (1, H), b_d (1,)).
    """
    parts = [np.asarray(a, dtype=np.float64).ravel() for layers in (*mlps, heads) for a in layers]
    return np.ascontiguousarray(np.concatenate(parts))


def actor_weight_count(hidden: int, n_self: int, n_glob: int) -> int:
    """How many weights :func:`set_actor` reads: the four MLPs' (inputs ``n_self``, 3, 3 and
    5 H + ``n_glob``) and the two heads'."""
    h = hidden
    return sum(h * i + h + h * h + h for i in (n_self, 3, 3, 5 * h + n_glob)) + 3 * h + 3


@njit(cache=True, fastmath=_FASTMATH, inline="always")
def _tanh(s):
    """tanh(s) from expm1 (exact to rounding for small |s|, 1 beyond |s| = 20; NaN stays NaN)."""
    a = abs(s)
    if a > 20.0:
        return math.copysign(1.0, s)
    t = math.expm1(2.0 * a)
    return math.copysign(t / (t + 2.0), s)


@njit(cache=True, fastmath=_FASTMATH)
def _dense_tanh(x, w, b, out):
    """out (R, O) = tanh(x (R, I) w (O, I)^T + b (O,))."""
    for r in range(x.shape[0]):
        for o in range(w.shape[0]):
            s = b[o]
            for i in range(x.shape[1]):
                s += x[r, i] * w[o, i]
            out[r, o] = _tanh(s)


@njit(cache=True)
def _take(params, at, rows, cols):
    """The (rows, cols) block of ``params`` from offset ``at`` (a view) and the offset after it."""
    n = rows * cols
    return params[at : at + n].reshape((rows, cols)), at + n


@njit(cache=True, fastmath=_FASTMATH)
def set_actor(uav, bs, glob, d_unit, params, hidden, vel, delta):
    """Velocity means vel (E, K, 2) and delta actions delta (E,) of :class:`agents.set_policy.SetNet`.

    Args:
        uav: (E, K, 6), bs: (E, M, 2), glob: (E, G) float64: :func:`agents.set_policy.set_features`
            (every UAV and BS valid; K >= 1, M >= 0).
        d_unit: D_min / L, the separation feature's unit.
        params: :func:`flat_weights`; hidden: H.
    """
    e_, k_, m_, g_ = uav.shape[0], uav.shape[1], bs.shape[1], glob.shape[1]
    h = hidden
    at = 0
    w = []  # (w1, b1, w2, b2) of the four MLPs, each weight a 2-D view
    for n_in in (4, 3, 3, 5 * h + g_):
        w1, at = _take(params, at, h, n_in)
        b1, at = _take(params, at, 1, h)
        w2, at = _take(params, at, h, h)
        b2, at = _take(params, at, 1, h)
        w.append((w1, b1[0], w2, b2[0]))
    wv, at = _take(params, at, 2, h)
    bv, at = _take(params, at, 1, 2)
    wd, at = _take(params, at, 1, h)
    bd, at = _take(params, at, 1, 1)
    pairs = k_ * (k_ - 1)  # ordered pairs of distinct UAVs
    own, rel_b, rel_u = np.empty((k_, 4)), np.empty((k_ * m_, 3)), np.empty((pairs, 3))
    tmp = np.empty((max(k_ * m_, pairs, k_), h))
    h_self, h_b, h_u = np.empty((k_, h)), np.empty((k_ * m_, h)), np.empty((pairs, h))
    x, z = np.empty((k_, 5 * h + g_)), np.empty((k_, h))
    for e in range(e_):
        r = 0
        for i in range(k_):
            px, py = uav[e, i, 0], uav[e, i, 1]
            own[i, 0], own[i, 1] = uav[e, i, 2] - px, uav[e, i, 3] - py
            own[i, 2], own[i, 3] = uav[e, i, 4], uav[e, i, 5]
            for m in range(m_):
                dx, dy = bs[e, m, 0] - px, bs[e, m, 1] - py
                c = i * m_ + m
                rel_b[c, 0], rel_b[c, 1], rel_b[c, 2] = dx, dy, math.sqrt(dx * dx + dy * dy)
            for j in range(k_):
                if j != i:  # [i, j] = q_j - q_i, UAV i's row, in j's order
                    dx, dy = uav[e, j, 0] - px, uav[e, j, 1] - py
                    sep = math.sqrt(dx * dx + dy * dy) / d_unit - 1.0
                    rel_u[r, 0], rel_u[r, 1], rel_u[r, 2] = dx, dy, min(4.0, max(-1.0, sep))
                    r += 1
        w1, b1, w2, b2 = w[0]
        _dense_tanh(own, w1, b1, tmp[:k_])
        _dense_tanh(tmp[:k_], w2, b2, h_self)
        w1, b1, w2, b2 = w[1]
        _dense_tanh(rel_b, w1, b1, tmp[: k_ * m_])
        _dense_tanh(tmp[: k_ * m_], w2, b2, h_b)
        w1, b1, w2, b2 = w[2]
        _dense_tanh(rel_u, w1, b1, tmp[:pairs])
        _dense_tanh(tmp[:pairs], w2, b2, h_u)
        for i in range(k_):  # [self, mean and max over the BSs, over the other UAVs, globals]
            for c in range(h):
                x[i, c] = h_self[i, c]
                total, big = 0.0, -np.inf
                for m in range(m_):
                    v = h_b[i * m_ + m, c]
                    total += v
                    big = max(big, v)
                x[i, h + c] = total / m_ if m_ > 0 else 0.0  # an empty set pools to zeros
                x[i, 2 * h + c] = big if m_ > 0 else 0.0
                total, big = 0.0, -np.inf
                for j in range(k_ - 1):
                    v = h_u[i * (k_ - 1) + j, c]
                    total += v
                    big = max(big, v)
                x[i, 3 * h + c] = total / (k_ - 1) if k_ > 1 else 0.0
                x[i, 4 * h + c] = big if k_ > 1 else 0.0
            for c in range(g_):
                x[i, 5 * h + c] = glob[e, c]
        w1, b1, w2, b2 = w[3]
        _dense_tanh(x, w1, b1, tmp[:k_])
        _dense_tanh(tmp[:k_], w2, b2, z)
        votes = 0.0
        for i in range(k_):
            for o in range(2):
                s = bv[0, o]
                for c in range(h):
                    s += z[i, c] * wv[o, c]
                vel[e, i, o] = s
            s = bd[0, 0]
            for c in range(h):
                s += z[i, c] * wd[0, c]
            votes += s
        delta[e] = votes / k_


@njit(cache=True)
def set_inputs(pos, end, slot, last_rate, bs, need, mi_min, last_delta, n_slots, step, rate_norm, uav, bs_out, glob):
    """:func:`agents.set_policy.set_features` of a simulator's state, into uav (E, K, 6), bs_out
    (E, M, 2) and glob (E, 4) (float32): one compiled call instead of about twenty numpy ones,
    the same float64 arithmetic, each value rounded to float32 once.

    Args:
        pos, end: (E, K, 2) positions and end points, m; slot: (E,) slots; last_rate: (E, K)
            log2(1 + gamma) of the last slot; bs: (E, M, 2) m; need: (E,) the remaining MI
            budget, bits; mi_min: the budget, bits; last_delta: (E,); n_slots: N (>= 2); step:
            V_max tau, m; rate_norm: the rate feature's unit.
    """
    length = step * (n_slots - 1)
    for e in range(pos.shape[0]):
        left = float(n_slots - 1 - slot[e])
        reach = left * step
        for k in range(pos.shape[1]):
            dx, dy = end[e, k, 0] - pos[e, k, 0], end[e, k, 1] - pos[e, k, 1]
            used = math.sqrt(dx * dx + dy * dy) / max(reach, 1e-300) if reach > 0 else 0.0
            uav[e, k, 0], uav[e, k, 1] = pos[e, k, 0] / length, pos[e, k, 1] / length
            uav[e, k, 2], uav[e, k, 3] = end[e, k, 0] / length, end[e, k, 1] / length
            uav[e, k, 4] = min(max(used, 0.0), 1.0)
            uav[e, k, 5] = last_rate[e, k] / rate_norm
        for m in range(bs.shape[1]):
            bs_out[e, m, 0], bs_out[e, m, 1] = bs[e, m, 0] / length, bs[e, m, 1] / length
        ttg = left / (n_slots - 1)
        budget = need[e] / mi_min if mi_min > 0 else 0.0
        glob[e, 0] = ttg
        glob[e, 1] = min(max(budget, 0.0), 1.0)
        glob[e, 2] = min(max(budget / max(ttg, 1.0 / (n_slots - 1)), 0.0), 5.0) / 5.0
        glob[e, 3] = last_delta[e]
