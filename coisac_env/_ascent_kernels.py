"""Compiled sweeps of the one-step rate ascent (:func:`coisac_env.ascent.ascent_next`).

The rule scores about 200 candidate states per decision at K = 4 (35 per UAV and sweep). As
numpy calls that took 1.4-2.2 ms per decision, most of it per-call overhead around arrays of a
few dozen numbers. These loops run the same steps in one compiled call; the numbers are the
physics' own: the gains come from :mod:`coisac_env.physics._kernels` (direction cosines,
phases, pair gains: :func:`coisac_env.physics.comm.channel_gains` of the nominal channel) and
the rates from :func:`coisac_env._allocation_kernels.comm_ascend` (the allocator's ascent of
:func:`coisac_env.allocation.ascend_comm_power`). Nothing here re-derives a gain or a SINR: the
code of this module is the rule's geometry (candidates, reach, separation along the backups)
and its bookkeeping. :mod:`coisac_env.ascent` documents the rule and is the only caller.

Compiled on first use and cached on disk (``cache=True``): about 16 s once per machine (numba
compiles the physics kernels these loops call again for them; a disk-cached kernel cannot be
linked into a new caller). Fewer compiled callers of :func:`_best_of` keep that down: each links
its whole library.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from coisac_env._allocation_kernels import comm_ascend
from coisac_env.physics._kernels import cosines_table, pair_gain, pair_gain_table, phases_table


@njit(cache=True)
def backup_path(sx, sy, ex, ey, step, moves, out):
    """out (moves + 1, 2): straight from (sx, sy) to (ex, ey) at ``step`` per move, then hovering
    (the straight-to-end backup of the env's separation shield, over the next ``moves`` moves)."""
    gx, gy = ex - sx, ey - sy
    dist = math.sqrt(gx * gx + gy * gy)
    den = max(dist, 1e-300)
    for t in range(moves + 1):
        done = min(t * step, dist) / den
        out[t, 0] = sx + done * gx
        out[t, 1] = sy + done * gy


@njit(cache=True)
def first_guesses(pos, tgt, end, step, reach, straight, nxt):
    """The rule's first guesses (see :func:`coisac_env.ascent.ascent_next`), into straight and nxt
    (K, 2): each UAV's step of at most ``step`` to its end point, and to its target unless that
    would leave the end point farther than ``reach`` (then the step to the end point)."""
    lim = reach * (1 + 1e-12)
    lim = lim * lim
    for k in range(pos.shape[0]):
        for goal, out in ((end, straight), (tgt, nxt)):
            gx, gy = goal[k, 0] - pos[k, 0], goal[k, 1] - pos[k, 1]
            f = min(math.sqrt(gx * gx + gy * gy), step) / max(math.sqrt(gx * gx + gy * gy), 1e-300)
            out[k, 0], out[k, 1] = pos[k, 0] + gx * f, pos[k, 1] + gy * f
        gx, gy = nxt[k, 0] - end[k, 0], nxt[k, 1] - end[k, 1]
        if gx * gx + gy * gy > lim:
            nxt[k, 0], nxt[k, 1] = straight[k, 0], straight[k, 1]


@njit(cache=True)
def _admissible(i, cand, keep_last, end, reach, backups, alt, step, inside, closest, path):
    """Which of UAV i's positions ``cand`` (C, 2) keep its end reachable (``keep_last``: the last
    in any case), into ``inside`` (C,); for those, the closest squared 3-D distance to the others'
    choices now and along their straight-to-end backups ``backups`` (K, T, 2), into ``closest``."""
    k_, t_ = backups.shape[0], backups.shape[1]
    lim = reach * (1 + 1e-12)
    lim = lim * lim
    n = cand.shape[0]
    for c in range(n):
        gx, gy = cand[c, 0] - end[i, 0], cand[c, 1] - end[i, 1]
        inside[c] = gx * gx + gy * gy <= lim or (keep_last and c == n - 1)
        closest[c] = np.inf
        if not inside[c]:
            continue
        backup_path(cand[c, 0], cand[c, 1], end[i, 0], end[i, 1], step, t_ - 1, path)
        for k in range(k_):
            if k == i:
                continue
            near = np.inf
            for t in range(t_):
                rx, ry = path[t, 0] - backups[k, t, 0], path[t, 1] - backups[k, t, 1]
                near = min(near, rx * rx + ry * ry)
            dz = alt[i] - alt[k]
            closest[c] = min(closest[c], near + dz * dz)


@njit(cache=True)
def _candidate_gains(i, cand, rows, nxt, alt, bs, geo):
    """(S, M, K, K) :func:`coisac_env.physics.comm.channel_gains` (nominal channel, one slot) of
    the states ``nxt`` with UAV i at ``cand[rows[s]]``: the others' directions and their pair
    gains computed once at ``nxt``, UAV i's directions and its row and column per state (the
    physics' per-entry loops, so the same numbers as the whole table)."""
    beta0, nx, ny, half, inv_np = geo
    k_, m_, s_ = nxt.shape[0], bs.shape[1], rows.shape[0]
    phi0, omega0, dist0 = np.empty((1, m_, k_)), np.empty((1, m_, k_)), np.empty((1, m_, k_))
    cosines_table(nxt.reshape((1, k_, 2)), bs, alt, phi0, omega0, dist0)
    phases0 = np.empty((8, m_ * k_))
    phases_table(phi0.reshape(-1), omega0.reshape(-1), half, half, float(nx), float(ny), phases0)
    beta = beta0 / (dist0 * dist0)  # (1, M, K) path gains at nxt; UAV i's entry is replaced per state
    same = np.empty((1, m_, k_, k_))
    pair_gain_table(phases0, beta, nx, ny, inv_np, same)
    own = np.empty((s_, 1, 2))
    for r in range(s_):
        own[r, 0, 0], own[r, 0, 1] = cand[rows[r], 0], cand[rows[r], 1]
    phi_i, omega_i, dist_i = np.empty((s_, m_, 1)), np.empty((s_, m_, 1)), np.empty((s_, m_, 1))
    cosines_table(own, bs, np.full(1, alt[i]), phi_i, omega_i, dist_i)
    phases_i = np.empty((8, s_ * m_))
    phases_table(phi_i.reshape(-1), omega_i.reshape(-1), half, half, float(nx), float(ny), phases_i)
    phases = np.empty((8, m_ * k_))  # one state's: the others' at nxt, UAV i's at its candidate
    phases[:] = phases0
    gains = np.empty((s_, m_, k_, k_))
    for r in range(s_):
        for m in range(m_):
            for c in range(8):
                phases[c, m * k_ + i] = phases_i[c, r * m_ + m]
        for m in range(m_):
            base = m * k_
            beta[0, m, i] = beta0 / (dist_i[r, m, 0] * dist_i[r, m, 0])
            for k in range(k_):
                for j in range(k_):
                    if k == i or j == i:
                        gains[r, m, k, j] = inv_np * beta[0, m, k] * pair_gain(phases, base + k, base + j, nx, ny)
                    else:
                        gains[r, m, k, j] = same[0, m, k, j]
    return gains


@njit(cache=True)
def _best_of(i, cand, use, nxt, tgt, alt, bs, eta0, step, attraction, slack, iterations, screen, geo, p_max, noise):
    """The highest-scoring of UAV i's candidates ``cand[use]`` (the first of equal ones) and its
    score r - attraction max(0, ||q - target|| / step - slack), r the next slot's sum rate with the others at
    ``nxt`` after ``iterations`` power-ascent steps from ``eta0``; ``screen`` > 0: only the
    ``screen`` best scores at ``eta0`` itself are ascended. ``geo`` = (beta0, Nx, Ny, u / 2, 1 / Np)."""
    k_, m_ = nxt.shape[0], bs.shape[1]
    rows = np.flatnonzero(use)
    s_ = rows.shape[0]
    gains = _candidate_gains(i, cand, rows, nxt, alt, bs, geo)
    penalty = np.empty(s_)
    for r in range(s_):
        tx, ty = cand[rows[r], 0] - tgt[i, 0], cand[rows[r], 1] - tgt[i, 1]
        penalty[r] = attraction * max(0.0, math.sqrt(tx * tx + ty * ty) / step - slack)
    init = np.empty((s_, m_, k_))
    for r in range(s_):
        init[r] = eta0
    eta, rate = np.empty((s_, m_, k_)), np.empty(s_)
    if 0 < screen < s_:  # rank at the start powers, ascend the best ``screen`` only
        comm_ascend(gains, p_max, noise, init, iterations * 0, eta, rate)  # an int64, not a literal: one compile
        top = _top_rows(rate - penalty, screen)
        rows, penalty, gains, init = rows[top], penalty[top], gains[top], init[:screen]
        eta, rate = eta[:screen], rate[:screen]
    comm_ascend(gains, p_max, noise, init, iterations, eta, rate)
    best, best_score = -1, -np.inf
    for r in range(rows.shape[0]):
        score = rate[r] - penalty[r]
        if best < 0 or score > best_score:
            best, best_score = rows[r], score
    return best, best_score


@njit(cache=True)
def _top_rows(score, n):
    """Indices of the ``n`` highest scores in increasing index order (ties to the lower index).
    Plain loops: n and the candidates are a few dozen, and numba's sorts take seconds to compile."""
    taken = np.zeros(score.shape[0], dtype=np.bool_)
    for _ in range(n):
        j = -1
        for r in range(score.shape[0]):
            if not taken[r] and (j < 0 or score[r] > score[j]):
                j = r
        taken[j] = True
    return np.flatnonzero(taken)


@njit(cache=True)
def _refinements(start, best, directions, out):
    """out (4, 2): the headings halfway between ``best``'s and its neighbours' (of ``directions``)
    from ``start``, at ``best``'s length, then at half of it; False if ``best`` is ``start``."""
    ox, oy = best[0] - start[0], best[1] - start[1]
    length = math.hypot(ox, oy)
    if length == 0:
        return False
    heading = math.atan2(oy, ox)
    for a in range(2):
        ang = heading + (a - 0.5) * (2 * math.pi / directions)  # half a heading either side
        ux, uy = math.cos(ang), math.sin(ang)
        out[a, 0], out[a, 1] = start[0] + ux * length, start[1] + uy * length
        out[2 + a, 0], out[2 + a, 1] = start[0] + ux * 0.5 * length, start[1] + uy * 0.5 * length
    return True


@njit(cache=True)
def ascent_sweeps(pos, nxt, straight, tgt, end, moves, alt, bs, eta0, step, reach, ahead, d2, attraction, slack,
                  passes, iterations, screen, refine, directions, geo, p_max, noise):  # fmt: skip
    """The rule's sweeps over the UAVs (see :func:`coisac_env.ascent.ascent_next`), ``nxt`` (K, 2) in place.

    Args:
        pos: (K, 2) current positions; nxt: (K, 2) first guesses, overwritten with the choices;
            straight: (K, 2) the steps to the end points; tgt, end: (K, 2) targets, end points.
        moves: (C, 2) candidate displacements; alt: (K,) altitudes; bs: (1, M, 2) BS positions.
        eta0: (M, K) comm powers the ascents start from, W; screen: ascend only this many of a
            UAV's best candidates at eta0 (0: all).
        step: V_max tau less the margin; reach: what the moves left still cover; ahead: backup
            moves checked; d2: D_min^2 with its margin (all metres).
        geo: (beta0, Nx, Ny, u / 2, 1 / Np) of the scenario's channel and arrays.
    """
    k_ = nxt.shape[0]
    t_ = ahead + 1
    backups = np.empty((k_, t_, 2))
    for k in range(k_):
        backup_path(nxt[k, 0], nxt[k, 1], end[k, 0], end[k, 1], step, ahead, backups[k])
    c_ = moves.shape[0] + 2
    cand = np.empty((c_, 2))
    inside, closest, ok = np.empty(c_, dtype=np.bool_), np.empty(c_), np.empty(c_, dtype=np.bool_)
    path = np.empty((t_, 2))
    more, inside4, closest4, ok4 = (
        np.empty((4, 2)),
        np.empty(4, dtype=np.bool_),
        np.empty(4),
        np.empty(4, dtype=np.bool_),
    )
    seen = np.empty((k_, k_, 2))  # the positions when UAV i last chose (its own row unused)
    chose = np.zeros(k_, dtype=np.bool_)
    for _ in range(passes):
        for i in range(k_):
            same = chose[i]
            for k in range(k_):
                if k != i and (seen[i, k, 0] != nxt[k, 0] or seen[i, k, 1] != nxt[k, 1]):
                    same = False
            if same:
                continue  # the same others: the same choice (its candidates are a subset of last time's)
            seen[i] = nxt
            chose[i] = True
            for c in range(moves.shape[0]):
                cand[c, 0], cand[c, 1] = pos[i, 0] + moves[c, 0], pos[i, 1] + moves[c, 1]
            cand[c_ - 2] = nxt[i]
            cand[c_ - 1] = straight[i]  # the best a UAV can do for its end point: always a candidate
            _admissible(i, cand, True, end, reach, backups, alt, step, inside, closest, path)
            for c in range(c_):
                ok[c] = inside[c] and closest[c] >= d2
            for c in range(c_ - 2, c_):  # the first guess and the straight step often repeat a
                for j in range(c):  # candidate (hovering, each other): an ok twin before wins the tie
                    if ok[j] and cand[j, 0] == cand[c, 0] and cand[j, 1] == cand[c, 1]:
                        ok[c] = False
            if not ok.any():  # no candidate keeps D_min: the one that comes least close
                j, far = -1, -np.inf
                for c in range(c_):
                    if inside[c] and (j < 0 or closest[c] > far):
                        j, far = c, closest[c]
                best = cand[j].copy()
            else:
                j, value = _best_of(i, cand, ok, nxt, tgt, alt, bs, eta0, step, attraction, slack, iterations, screen,
                                    geo, p_max, noise)  # fmt: skip
                best = cand[j].copy()
                # refine: one of the halfway headings if it scores higher (here, not in a helper:
                # each compiled caller of _best_of links its whole library, seconds of compile time)
                if refine and _refinements(pos[i], best, directions, more):
                    _admissible(i, more, False, end, reach, backups, alt, step, inside4, closest4, path)
                    for c in range(4):
                        ok4[c] = inside4[c] and closest4[c] >= d2
                    if ok4.any():
                        j, other = _best_of(i, more, ok4, nxt, tgt, alt, bs, eta0, step, attraction, slack, iterations,
                                            screen, geo, p_max, noise)  # fmt: skip
                        if other > value:
                            best = more[j].copy()
            nxt[i] = best
            backup_path(best[0], best[1], end[i, 0], end[i, 1], step, ahead, backups[i])
