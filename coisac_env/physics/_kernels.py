"""Compiled loops behind the per-slot physics (numba, one formula per quantity).

Every environment step evaluates one slot per environment, on arrays of a few dozen to a
thousand numbers each, where numpy's per-call overhead (about a microsecond) and its one
pass over memory per arithmetic operation are most of the cost. The functions of
:mod:`coisac_env.physics.geometry`, :mod:`~coisac_env.physics.comm` and
:mod:`~coisac_env.physics.sensing` that document these quantities call the loops below;
there is no second numpy version. Codebook beam gains are the largest array: M K B = 1,008
Fejer-kernel products per slot in the paper's system, 258,048 per step of 256 batched
environments.

Compiled on first use and cached on disk (``cache=True``): only the first process on a machine
pays the compile time. Loops over more than PARALLEL_FROM numbers use numba's threads.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit, prange, types, vectorize

#: Below this |sin h| the phase-based Fejer kernel uses its Taylor form in s = sin h,
#: n^2 (1 - (n^2 - 1) s^2 / 3 + 2 (n^2 - 1)(n^2 - 4) s^4 / 45) (error O(n^6 s^6)). Above it the
#: angle-difference ratio has a relative error of about 1e-16 / |s|, so 1e-4 keeps both
#: branches near 1e-12 (a threshold of 1e-6 with the s^2 form alone reaches 2e-9).
FEJER_TAYLOR_BELOW = 1e-4

#: Array sizes (numbers computed) from which the threaded loops pay for their start-up.
PARALLEL_FROM = 65536


@njit(cache=True, inline="always")
def fejer_sin(sh, snh, n):
    """F_n = (sin(n h) / sin h)^2 from sin h and sin(n h); the Taylor form where |sin h| is tiny."""
    if abs(sh) < FEJER_TAYLOR_BELOW:
        nn = float(n * n)
        s2 = sh * sh
        return nn * (1.0 - s2 * ((nn - 1.0) / 3.0 - s2 * (2.0 * (nn - 1.0) * (nn - 4.0) / 45.0)))
    r = snh / sh
    return r * r


@vectorize(cache=True)  # compiled at first call (an explicit signature would compile at import)
def fejer_sin_ufunc(sh, snh, n):
    """:func:`fejer_sin` as a broadcasting ufunc."""
    return fejer_sin(sh, snh, n)


@njit(cache=True, inline="always")
def array_gain_from_sines(shx, snx, shy, sny, nx, ny):
    """F_nx F_ny from the four sines: one ratio where |sin hx sin hy| is not tiny (both axes
    then have |sin h| >= the threshold), else :func:`fejer_sin` per axis."""
    den = shx * shy
    if abs(den) >= FEJER_TAYLOR_BELOW:
        r = (snx * sny) / den
        return r * r
    return fejer_sin(shx, snx, nx) * fejer_sin(shy, sny, ny)


@njit(cache=True, inline="always")
def _beam_gain(d1, p, w, b, nx, ny):
    """F_nx F_ny between direction p of phases d1 (8, P) and beam b of weights w (4, 2, B):
    sin(a - b) = sin a cos b - cos a sin b, with w = [cos b, -sin b] per phase pair."""
    shx = d1[0, p] * w[0, 0, b] + d1[1, p] * w[0, 1, b]
    snx = d1[2, p] * w[1, 0, b] + d1[3, p] * w[1, 1, b]
    shy = d1[4, p] * w[2, 0, b] + d1[5, p] * w[2, 1, b]
    sny = d1[6, p] * w[3, 0, b] + d1[7, p] * w[3, 1, b]
    return array_gain_from_sines(shx, snx, shy, sny, nx, ny)


# --- geometry --------------------------------------------------------------------------------


_IN3 = types.Array(types.float64, 3, "C", readonly=True)
_OUT3 = types.Array(types.float64, 3, "C")


# one signature (inputs read-only, which every array converts to): the env's compiled slot and
# the Python callers pass arrays of different mutability, once two specializations
@njit(types.void(_IN3, _IN3, types.Array(types.float64, 1, "C", readonly=True), _OUT3, _OUT3, _OUT3), cache=True)
def cosines_table(traj, bs, alt, phi, omega, dist):
    """phi, omega, dist (P, M, K) of positions traj (P, K, 2), BSs bs (1 or P, M, 2) (one
    layout for every row, or one per row), altitudes alt (K,)."""
    per_row = bs.shape[0] > 1
    for p in range(traj.shape[0]):
        r = p if per_row else 0
        for m in range(bs.shape[1]):
            for k in range(traj.shape[1]):
                dx = traj[p, k, 0] - bs[r, m, 0]
                dy = traj[p, k, 1] - bs[r, m, 1]
                d = math.sqrt(dx * dx + dy * dy + alt[k] * alt[k])
                phi[p, m, k] = dx / d
                omega[p, m, k] = dy / d
                dist[p, m, k] = d


@njit(cache=True)
def phases_table(phi, omega, hx, hy, nx, ny, out):
    """out (8, P): sin, cos of hx phi, nx hx phi, hy omega, ny hy omega for phi, omega (P,)."""
    for p in range(phi.shape[0]):
        ax = hx * phi[p]
        ay = hy * omega[p]
        out[0, p], out[1, p] = math.sin(ax), math.cos(ax)
        out[2, p], out[3, p] = math.sin(nx * ax), math.cos(nx * ax)
        out[4, p], out[5, p] = math.sin(ay), math.cos(ay)
        out[6, p], out[7, p] = math.sin(ny * ay), math.cos(ny * ay)


# --- communication ---------------------------------------------------------------------------


@njit(cache=True, inline="always")
def pair_gain(d, a, c, nx, ny):
    """|a_a^H a_c|^2 = F_nx F_ny between directions a and c of the phases d (8, ...)."""
    shx = d[0, a] * d[1, c] - d[1, a] * d[0, c]
    snx = d[2, a] * d[3, c] - d[3, a] * d[2, c]
    shy = d[4, a] * d[5, c] - d[5, a] * d[4, c]
    sny = d[6, a] * d[7, c] - d[7, a] * d[6, c]
    return array_gain_from_sines(shx, snx, shy, sny, nx, ny)


@njit(cache=True)
def pair_gain_table(d, beta, nx, ny, scale, out):
    """out[p, m, k, i] = scale beta[p, m, k] F_nx F_ny between the directions of UAVs k and i
    seen from BS m: d (8, P M K) phases, beta (P, M, K), out (P, M, K, K)."""
    m_, k_ = beta.shape[1], beta.shape[2]
    for p in range(beta.shape[0]):
        for m in range(m_):
            base = (p * m_ + m) * k_
            for k in range(k_):
                for i in range(k_):
                    out[p, m, k, i] = scale * beta[p, m, k] * pair_gain(d, base + k, base + i, nx, ny)


# --- sensing ---------------------------------------------------------------------------------


@njit(cache=True)
def gain_table(d1, w, nx, ny, scale, out):
    """out[p, b] = scale F_nx F_ny between direction p of d1 (8, P) and beam b of w (4, 2, B)."""
    for p in range(d1.shape[1]):
        for b in range(w.shape[2]):
            out[p, b] = scale * _beam_gain(d1, p, w, b, nx, ny)


@njit(cache=True, parallel=True)
def gain_table_parallel(d1, w, nx, ny, scale, out):
    """:func:`gain_table` with the directions split over threads."""
    for p in prange(d1.shape[1]):
        for b in range(w.shape[2]):
            out[p, b] = scale * _beam_gain(d1, p, w, b, nx, ny)


@njit(cache=True, inline="always")
def _coefficients_one(d1, inv_d2, w, nx, ny, scale, radar_gain, p, t, signal, cross):
    """Sensing coefficients of slot p: t_mkb = S_mkb / D_mk^2, then the sums over k."""
    m_, k_, b_ = inv_d2.shape[1], inv_d2.shape[2], w.shape[2]
    for m in range(m_):
        for k in range(k_):
            q = (p * m_ + m) * k_ + k
            for b in range(b_):
                t[m, k, b] = scale * _beam_gain(d1, q, w, b, nx, ny) * inv_d2[p, m, k]
    for m in range(m_):  # the beam axis innermost: contiguous, vectorized
        for j in range(m_):
            row = signal[p, m] if j == m else cross[p, m, j]
            for b in range(b_):
                row[b] = 0.0
            for k in range(k_):
                for b in range(b_):
                    row[b] += t[m, k, b] * t[j, k, b]
            for b in range(b_):
                row[b] *= radar_gain
        for b in range(b_):
            cross[p, m, m, b] = 0.0


@njit(cache=True)
def coefficient_table(d1, inv_d2, w, nx, ny, scale, radar_gain, signal, cross):
    """Sensing coefficients of every slot p (see :func:`coisac_env.physics.sensing.sensing_coefficients`).

    Args:
        d1: (8, P M K) direction phases of every (slot, BS, UAV); inv_d2: (P, M, K) 1 / D^2.
        signal: (P, M, B) and cross: (P, M, J, B), written.
    """
    t = np.empty((inv_d2.shape[1], inv_d2.shape[2], w.shape[2]))
    for p in range(inv_d2.shape[0]):
        _coefficients_one(d1, inv_d2, w, nx, ny, scale, radar_gain, p, t, signal, cross)


@njit(cache=True, parallel=True)
def coefficient_table_parallel(d1, inv_d2, w, nx, ny, scale, radar_gain, signal, cross):
    """:func:`coefficient_table` with the slots split over threads."""
    for p in prange(inv_d2.shape[0]):
        t = np.empty((inv_d2.shape[1], inv_d2.shape[2], w.shape[2]))
        _coefficients_one(d1, inv_d2, w, nx, ny, scale, radar_gain, p, t, signal, cross)


@njit(cache=True, inline="always")
def _sensing_sinr_one(signal, cross, power, noise, e, out):
    m_, b_ = signal.shape[1], signal.shape[2]
    for m in range(m_):  # out holds the interference first; the beam axis innermost
        row = out[e, m]
        for b in range(b_):
            row[b] = noise
        for j in range(m_):
            for b in range(b_):
                row[b] += cross[e, m, j, b] * power[e, j, b]
        for b in range(b_):
            row[b] = signal[e, m, b] * power[e, m, b] / row[b]


@njit(cache=True)
def sensing_sinr_table(signal, cross, power, noise, out):
    """out (E, M, B) = signal eta / (sum_j cross_mjb eta_jb + noise) for signal, power (E, M, B),
    cross (E, M, J, B)."""
    for e in range(signal.shape[0]):
        _sensing_sinr_one(signal, cross, power, noise, e, out)


@njit(cache=True, parallel=True)
def sensing_sinr_table_parallel(signal, cross, power, noise, out):
    """:func:`sensing_sinr_table` with the rows split over threads."""
    for e in prange(signal.shape[0]):
        _sensing_sinr_one(signal, cross, power, noise, e, out)
