"""The compiled loop behind :func:`coisac_env.physics.geometry.array_gain_from_phases`.

Codebook beam gains are the one large array of the per-slot physics: M K B = 1,008 Fejer-kernel
products per slot in the paper's system, 258,048 per step of 256 batched environments. As a
numpy expression each product is about twenty passes over memory; this numba loop computes
each one in registers (the same formula, term by term). Compiled on first use and cached on
disk (``cache=True``).
"""

from __future__ import annotations

import numpy as np
from numba import njit, prange


@njit(cache=True, inline="always")
def _fejer_taylor(sh, n):
    """F_n from sin h by its Taylor form in sin h (for |sin h| below the threshold; scalar)."""
    nn = float(n * n)
    s2 = sh * sh
    return nn * (1.0 - s2 * ((nn - 1.0) / 3.0 - s2 * (2.0 * (nn - 1.0) * (nn - 4.0) / 45.0)))


@njit(cache=True, inline="always")
def _gain(d1, p, w, b, nx, ny, taylor_below, scale):
    shx = d1[0, p] * w[0, 0, b] + d1[1, p] * w[0, 1, b]
    snx = d1[2, p] * w[1, 0, b] + d1[3, p] * w[1, 1, b]
    shy = d1[4, p] * w[2, 0, b] + d1[5, p] * w[2, 1, b]
    sny = d1[6, p] * w[3, 0, b] + d1[7, p] * w[3, 1, b]
    den = shx * shy
    if abs(den) >= taylor_below:
        r = (snx * sny) / den
        return scale * (r * r)
    if abs(shx) < taylor_below:
        fx = _fejer_taylor(shx, nx)
    else:
        r = snx / shx
        fx = r * r
    if abs(shy) < taylor_below:
        fy = _fejer_taylor(shy, ny)
    else:
        r = sny / shy
        fy = r * r
    return scale * (fx * fy)


@njit(cache=True)
def gain_table(d1, w, nx, ny, taylor_below, scale, out):
    """out[p, b] = scale F_nx F_ny between direction p of d1 (8, P) and beam b of w (4, 2, B)."""
    for p in range(d1.shape[1]):
        for b in range(w.shape[2]):
            out[p, b] = _gain(d1, p, w, b, nx, ny, taylor_below, scale)


@njit(cache=True, parallel=True)
def gain_table_parallel(d1, w, nx, ny, taylor_below, scale, out):
    """:func:`gain_table` with the directions split over threads (for large P)."""
    for p in prange(d1.shape[1]):
        for b in range(w.shape[2]):
            out[p, b] = _gain(d1, p, w, b, nx, ny, taylor_below, scale)


PARALLEL_FROM = 65536  # gains from which the threaded loops pay for their start-up


def run_gain_table(d1: np.ndarray, w: np.ndarray, nx: int, ny: int, taylor_below: float, scale: float) -> np.ndarray:
    """(P, B) gains for contiguous float d1 (8, P) and w (4, 2, B)."""
    out = np.empty((d1.shape[1], w.shape[2]))
    kernel = gain_table_parallel if d1.shape[1] * w.shape[2] >= PARALLEL_FROM else gain_table
    kernel(d1, w, int(nx), int(ny), float(taylor_below), float(scale), out)
    return out


@njit(cache=True, inline="always")
def _coefficients_one(d1, inv_d2, w, nx, ny, taylor_below, scale, radar_gain, p, t, signal, cross):
    """Sensing coefficients of slot p: t_mkb = S_mkb / D_mk^2, then the sums over k."""
    m_, k_, b_ = inv_d2.shape[1], inv_d2.shape[2], w.shape[2]
    for m in range(m_):
        for k in range(k_):
            q = (p * m_ + m) * k_ + k
            for b in range(b_):
                t[m, k, b] = _gain(d1, q, w, b, nx, ny, taylor_below, scale) * inv_d2[p, m, k]
    for m in range(m_):
        for j in range(m_):
            for b in range(b_):
                s = 0.0
                for k in range(k_):
                    s += t[m, k, b] * t[j, k, b]
                if j == m:
                    signal[p, m, b] = radar_gain * s
                    cross[p, m, j, b] = 0.0
                else:
                    cross[p, m, j, b] = radar_gain * s


@njit(cache=True)
def coefficient_table(d1, inv_d2, w, nx, ny, taylor_below, scale, radar_gain, signal, cross):
    """Sensing coefficients of every slot p (see :func:`coisac_env.physics.sensing.sensing_coefficients`).

    Args:
        d1: (8, P M K) direction phases of every (slot, BS, UAV); inv_d2: (P, M, K) 1 / D^2.
        signal: (P, M, B) and cross: (P, M, J, B), written.
    """
    t = np.empty((inv_d2.shape[1], inv_d2.shape[2], w.shape[2]))
    for p in range(inv_d2.shape[0]):
        _coefficients_one(d1, inv_d2, w, nx, ny, taylor_below, scale, radar_gain, p, t, signal, cross)


@njit(cache=True, parallel=True)
def coefficient_table_parallel(d1, inv_d2, w, nx, ny, taylor_below, scale, radar_gain, signal, cross):
    """:func:`coefficient_table` with the slots split over threads."""
    for p in prange(inv_d2.shape[0]):
        t = np.empty((inv_d2.shape[1], inv_d2.shape[2], w.shape[2]))
        _coefficients_one(d1, inv_d2, w, nx, ny, taylor_below, scale, radar_gain, p, t, signal, cross)


def run_coefficient_table(
    d1: np.ndarray,
    inv_d2: np.ndarray,
    w: np.ndarray,
    nx: int,
    ny: int,
    taylor_below: float,
    scale: float,
    radar_gain: float,
) -> tuple[np.ndarray, np.ndarray]:
    """(signal (P, M, B), cross (P, M, M, B)) for contiguous d1 (8, P M K), inv_d2 (P, M, K), w (4, 2, B)."""
    p, m, _ = inv_d2.shape
    signal = np.empty((p, m, w.shape[2]))
    cross = np.empty((p, m, m, w.shape[2]))
    kernel = coefficient_table_parallel if inv_d2.size * w.shape[2] >= PARALLEL_FROM else coefficient_table
    kernel(d1, inv_d2, w, int(nx), int(ny), float(taylor_below), float(scale), float(radar_gain), signal, cross)
    return signal, cross
