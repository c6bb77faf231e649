"""The DP-LNS stage of the search: one UAV at a time over a grid, the others fixed."""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np

if TYPE_CHECKING:
    from optimizer.search import Search

__all__ = ["dp_stage"]


def _moves(c: int) -> np.ndarray:
    """Grid offsets (dx, dy) within c cells (a move of at most c h metres): (O, 2)."""
    r = range(-c, c + 1)
    return np.array([(dx, dy) for dx in r for dy in r if dx * dx + dy * dy <= c * c])


def _dp_allowed(s: Search, uav: int, c: int) -> tuple[np.ndarray, np.ndarray]:
    """The DP's grid (cell V_max tau / c) around the UAV's path and its allowed (slot, cell) mask."""
    sc = s.sc
    n = sc.num_slots
    cur = s.best.traj
    step = sc.max_step_m * (1 - 1e-6)
    h = step / c
    lo = cur[:, uav].min(axis=0) - s.opts.dp_radius_m
    hi = cur[:, uav].max(axis=0) + s.opts.dp_radius_m
    px, py = np.meshgrid(np.arange(lo[0], hi[0] + h, h), np.arange(lo[1], hi[1] + h, h), indexing="ij")
    cells = np.stack([px, py], axis=-1)  # (X, Y, 2)
    d_start = np.linalg.norm(cells - sc.start_xy[uav], axis=-1)
    d_end = np.linalg.norm(cells - sc.end_xy[uav], axis=-1)
    alt = sc.altitudes
    allowed = np.zeros((n, *px.shape), dtype=bool)
    for t in range(1, n - 1):
        ok = (d_start <= t * step) & (d_end <= (n - 1 - t) * step)
        ok &= np.linalg.norm(cells - cur[t, uav], axis=-1) <= s.opts.dp_radius_m
        for j in range(sc.num_uavs):
            if j != uav:
                sep2 = ((cells - cur[t, j]) ** 2).sum(-1) + (alt[uav] - alt[j]) ** 2
                ok &= sep2 >= sc.d_min_m**2 * (1 + 1e-6)
        allowed[t] = ok
    return cells, allowed


def _dp_path(s: Search, uav: int) -> np.ndarray | None:
    """The proxy-best path of one UAV over a grid around its current path, the others fixed.

    The cell is V_max tau / c with c the finest of 3..8 whose (slot, cell) states stay within
    ``dp_max_states`` (a move to any cell within c cells is then within the speed limit).
    """
    sc = s.sc
    n = sc.num_slots
    c = 3
    cells, allowed = _dp_allowed(s, uav, c)
    while c < 8:
        est = allowed.sum() * ((c + 1) / c) ** 2
        if est > s.opts.dp_max_states:
            break
        c += 1
        cells, allowed = _dp_allowed(s, uav, c)
    offsets = _moves(c)
    start, end = sc.start_xy[uav], sc.end_xy[uav]
    cur = s.best.traj
    idx = np.argwhere(allowed)  # (P, 3): slot, ix, iy
    if not len(idx):
        return None
    states = cur[idx[:, 0]].copy()  # (P, K, 2)
    states[:, uav] = cells[idx[:, 1], idx[:, 2]]
    r, mi = s.proxy.tables(states, s._grid())
    reward = np.full(allowed.shape, -np.inf)
    reward[idx[:, 0], idx[:, 1], idx[:, 2]] = s.proxy.values(r, mi, s.lam, s._grid())
    nx, ny = allowed.shape[1:]
    value = reward[1].copy()
    back = np.zeros((n, nx, ny), dtype=np.int16)
    pad = c
    for t in range(2, n - 1):
        padded = np.full((nx + 2 * pad, ny + 2 * pad), -np.inf)
        padded[pad:-pad, pad:-pad] = value
        shifted = np.stack([padded[pad - dx : pad - dx + nx, pad - dy : pad - dy + ny] for dx, dy in offsets])
        arg = shifted.argmax(axis=0)
        best_prev = np.take_along_axis(shifted, arg[None], axis=0)[0]
        value = np.where(allowed[t], reward[t] + best_prev, -np.inf)
        back[t] = arg
    if not np.isfinite(value).any():
        return None
    ix, iy = np.unravel_index(int(np.argmax(value)), value.shape)
    path = np.empty((n, 2))
    path[0], path[-1] = start, end
    for t in range(n - 2, 0, -1):
        path[t] = cells[ix, iy]
        if t > 1:
            dx, dy = offsets[back[t, ix, iy]]
            ix, iy = ix - dx, iy - dy
    return path


def dp_stage(s: Search) -> None:
    for _ in range(s.opts.dp_rounds):
        improved = False
        for i in range(s.sc.num_uavs):
            if s.out_of_time():
                return
            path = _dp_path(s, i)
            if path is None:
                continue
            tr = s.best.traj.copy()
            tr[:, i] = path
            improved |= s.offer(tr)
        if not improved:
            break
