"""The pattern stage of the search: single-slot, hover-segment and tent moves."""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np

from optimizer.search.proxy import separated

if TYPE_CHECKING:
    from optimizer.search import Search

__all__ = ["DIRS", "pattern_stage"]

#: the 8 unit directions of the moves
DIRS = np.stack([np.cos(np.arange(8) * np.pi / 4), np.sin(np.arange(8) * np.pi / 4)], axis=1)


def _pattern_moves(s: Search, step_m: float, parity: int, singles: int = 3) -> list[np.ndarray]:
    """Single-UAV moves of ``step_m`` in slots of one parity, ranked by the proxy.

    Returns candidate trajectories: first every slot's best improving move applied together,
    then the ``singles`` best moves alone (tried when the joint one is rejected).
    """
    sc = s.sc
    n, k = sc.num_slots, sc.num_uavs
    cur = s.best.traj
    vmax = sc.max_step_m * (1 - 1e-6)
    slots = np.arange(1 + parity, n - 1, 2)
    tt, kk, dd = (a.ravel() for a in np.meshgrid(slots, np.arange(k), np.arange(8), indexing="ij"))
    new = cur[tt, kk] + step_m * DIRS[dd]
    ok = np.linalg.norm(new - cur[tt - 1, kk], axis=1) <= vmax
    ok &= np.linalg.norm(cur[tt + 1, kk] - new, axis=1) <= vmax
    states = cur[tt].copy()
    states[np.arange(len(tt)), kk] = new
    ok &= separated(sc, states[:, None])
    if not ok.any():
        return []
    tt, states = tt[ok], states[ok]
    r, mi = s.proxy.tables(np.concatenate([cur[slots], states]), s._grid())
    v = s.proxy.values(r, mi, s.lam, s._grid())
    base = dict(zip(slots.tolist(), v[: len(slots)], strict=True))
    gain = v[len(slots) :] - np.array([base[t] for t in tt.tolist()])
    joint = cur.copy()
    moved = 0
    for t in slots.tolist():
        sel = np.nonzero(tt == t)[0]
        if not len(sel):
            continue
        j = sel[np.argmax(gain[sel])]
        if gain[j] > 1e-9:
            joint[t] = states[j]
            moved += 1
    out = [joint] if moved > 1 else []
    for j in np.argsort(-gain)[:singles]:
        if gain[j] > 1e-9:
            one = cur.copy()
            one[tt[j]] = states[j]
            out.append(one)
    return out


def _segment_moves(s: Search, step_m: float, keep: int = 3) -> list[np.ndarray]:
    """Coordinated moves of several slots of one UAV by up to ``step_m``, ranked by the proxy.

    Two shapes: a whole hover segment (a run of slots where the UAV stays put) shifted
    rigidly, and a tent around one slot (half-width 1-3 slots: the slot moves by ``step_m``,
    its neighbours by linearly less), which moves a slot whose legs are at the speed limit.
    Candidates breaking the speed limit or the separation are dropped. Returns the ``keep``
    best improving ones.
    """
    sc = s.sc
    cur = s.best.traj
    n = sc.num_slots
    cands: list[tuple[np.ndarray, int, int]] = []
    for k in range(sc.num_uavs):
        still = np.linalg.norm(np.diff(cur[:, k], axis=0), axis=1) < 1e-6  # (N-1,)
        shapes = []
        for a, b in _runs(still):  # slots a..b at one point
            a, b = max(a, 1), min(b, n - 2)
            if b > a:
                shapes.append((a, b, np.ones(b - a + 1)))
        for t in range(1, n - 1):
            for w in (1, 2, 3):
                a, b = max(1, t - w), min(n - 2, t + w)
                shapes.append((a, b, 1.0 - np.abs(np.arange(a, b + 1) - t) / (w + 1)))
        for a, b, weight in shapes:
            for u in DIRS:
                tr = cur.copy()
                tr[a : b + 1, k] += step_m * weight[:, None] * u
                cands.append((tr, a, b, k))
    return _best_candidates(s, cands, keep)


def _best_candidates(s: Search, cands: list, keep: int) -> list[np.ndarray]:
    """The ``keep`` candidates (traj, a, b, k: changed on slots a..b of UAV k) of largest positive
    proxy gain, among those keeping the speed limit and the separation."""
    if not cands:
        return []
    sc = s.sc
    cur = s.best.traj
    vmax = sc.max_step_m * (1 - 1e-6)
    keep_idx = []
    for i, (tr, a, b, k) in enumerate(cands):
        legs = np.linalg.norm(np.diff(tr[a - 1 : b + 2, k], axis=0), axis=1)
        if legs.max() <= vmax and separated(sc, tr[None, a : b + 1])[0]:
            keep_idx.append(i)
    if not keep_idx:
        return []
    states = np.concatenate([cands[i][0][cands[i][1] : cands[i][2] + 1] for i in keep_idx])
    base = np.concatenate([cur[cands[i][1] : cands[i][2] + 1] for i in keep_idx])
    r, mi = s.proxy.tables(np.concatenate([states, base]), s._grid())
    v = s.proxy.values(r, mi, s.lam, s._grid())
    dv = v[: len(states)] - v[len(states) :]
    bounds = np.cumsum([0] + [cands[i][2] - cands[i][1] + 1 for i in keep_idx])
    gains = np.add.reduceat(dv, bounds[:-1])
    order = np.argsort(-gains)[:keep]
    return [cands[keep_idx[j]][0] for j in order if gains[j] > 1e-9]


def _runs(flags: np.ndarray) -> list[tuple[int, int]]:
    """Slot ranges (a, b) such that flags[a..b-1] are all True (a stay from slot a to slot b)."""
    out, start = [], None
    for i, f in enumerate(flags.tolist()):
        if f and start is None:
            start = i
        elif not f and start is not None:
            out.append((start, i))
            start = None
    if start is not None:
        out.append((start, len(flags)))
    return out


def pattern_stage(s: Search) -> None:
    for step in s.opts.pattern_steps_m:
        for _ in range(s.opts.pattern_sweeps):
            if s.out_of_time():
                return
            moved = False
            for parity in (0, 1):
                for tr in _pattern_moves(s, step, parity):  # all moves together, then singly
                    if s.offer(tr):
                        moved = True
                        break
            for tr in _segment_moves(s, step):
                if s.offer(tr):
                    moved = True
                    break
            if not moved:
                break
