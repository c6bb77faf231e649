"""Global trajectory search: routes, per-UAV grid dynamic programming, pattern moves, then AO-SCA.

AO-SCA (:mod:`optimizer.ao`) is a local method: its trajectory block refines a start and does
not discover where the UAVs should hover. This module searches trajectories globally and
hands its best plan to AO-SCA as a start (``optimizer.solve(..., search="fast"|"full")``).

Every candidate trajectory is judged the same way, by re-allocating powers and delta for it:

* **ranking** uses a Lagrangian proxy that is separable over slots. For a multiplier lam on the
  MI budget, a slot whose UAVs stand at positions p is worth

      v(p) = max_{d in grid} (1 - d) r(p) + lam MI(p, d),

  with r(p) the slot's sum of log2(1 + gamma_k) at the env allocator's comm powers
  (:func:`coisac_env.allocation.optimize_comm_power`) and MI(p, d) the slot's radar MI at
  sensing fraction d with the env's water-filled sensing powers
  (:func:`coisac_env.allocation.optimize_sensing_power`). A trajectory's proxy is the sum of
  its slots' values; lam is the incumbent's multiplier (the one at which the per-slot argmax
  meets the budget). Position states are evaluated in batches through the compiled kernels.
* **acceptance** uses the real thing: :func:`optimizer.reallocate.reallocate` (allocator comm
  powers, the sensing-time block) and the physics' :func:`evaluate`; a candidate replaces the
  incumbent only if it is feasible and its sum rate is higher.

Stages (``SearchOptions``):

1. *routes*: each UAV visits 0, 1 or 2 BSs in order (hovering at each, the hover time split
   evenly, leaving in time for its end point), every combination over the UAVs ranked by the
   proxy, the best few judged exactly; then hover offsets (rings of radius ``offsets_m`` around
   each visited BS) by coordinate ascent over the UAVs.
2. *DP-LNS*: for one UAV at a time, the others fixed, a dynamic program over a square grid
   (cell ``V_max tau / 3``: every move to one of the 29 cells within 3 cells is within the
   speed limit) around its current path (``dp_radius_m``), reward v(p) per (slot, cell), cells
   closer than D_min to another UAV excluded, start and end points exact.
3. *pattern moves*: single-slot moves of ``pattern_steps_m`` metres in 8 directions, batched;
   the best non-conflicting improving moves (one per slot, slots of one parity at a time) are
   applied together and judged exactly; a rejected batch halves the step.
4. *polish*: AO-SCA from the search's plan (in :func:`optimizer.solve`).

The scheme decides the allocation the search ranks with: ``uniform-time`` one common delta
(the proxy fixes it at the incumbent's), ``uniform-power`` uniform powers, ``best-server`` the
allocator restricted to each UAV's strongest BS; the judge is the same AO-SCA loop of that
scheme when it cannot use :func:`reallocate` (see :func:`judge`).
"""

from __future__ import annotations

import itertools
import math
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from coisac_env._kernel_calls import serial as serial_kernels
from coisac_env.allocation import optimize_sensing_power, uniform_sensing_power
from coisac_env.physics.comm import channel_gains, comm_sinr
from coisac_env.physics.sensing import sensing_coefficients, sensing_sinr, slot_mi
from coisac_env.plan import Plan
from coisac_env.scenario import Scenario
from coisac_env.trajectories import greedy_trajectory, straight_line_trajectory
from optimizer.reallocate import Allocation, reallocate, scheme_comm_power
from optimizer.schemes import SchemeConfig

__all__ = ["SearchOptions", "SEARCH_LEVELS", "SearchResult", "search", "route_trajectory", "SlotProxy"]

SEARCH_LEVELS = ("none", "fast", "full")
#: a candidate whose fast re-allocation is this much (relative) below the incumbent is not judged
SCREEN = 2e-3


@dataclass(frozen=True)
class SearchOptions:
    """Knobs of the global search (see the module docstring for the stages).

    Attributes:
        routes: ``coordinate`` (each UAV's route chosen in turn, the others fixed, two rounds)
            or ``all`` (every combination of routes over the UAVs, ranked by the proxy).
        route_keep: how many of the best-ranked route combinations are judged exactly.
        offsets_m: hover-offset radii tried around each visited BS (8 directions each).
        dp_rounds: rounds of per-UAV dynamic programming (each UAV once per round).
        dp_radius_m: the DP's neighbourhood around the UAV's current path, metres.
        dp_max_states: the DP refines its grid (cell V_max tau / c, c = 3..8) while its
            (slot, cell) states stay below this.
        pattern_steps_m: step sizes of the pattern moves, metres (tried in this order).
        pattern_sweeps: sweeps per step size.
        delta_grid: points of the proxy's delta grid over [0, 1].
        cycles: rounds of the stages (after the first: DP and pattern moves only), while a
            round improves the sum rate by more than 0.01 %.
        time_limit_s: the search stops starting new stages after this many seconds.
    """

    routes: str = "coordinate"
    route_keep: int = 4
    offsets_m: tuple[float, ...] = (15.0, 30.0, 45.0)
    dp_rounds: int = 1
    dp_radius_m: float = 75.0
    dp_max_states: int = 20000
    pattern_steps_m: tuple[float, ...] = (4.0, 1.0)
    pattern_sweeps: int = 2
    delta_grid: int = 11
    cycles: int = 1
    time_limit_s: float = 240.0

    @classmethod
    def level(cls, name: str) -> SearchOptions:
        """The presets: ``fast`` (the default of :func:`optimizer.solve`) and ``full``."""
        if name == "fast":
            return cls()
        if name == "full":
            return cls(
                routes="all", route_keep=8, offsets_m=(10.0, 20.0, 30.0, 45.0), dp_rounds=3, dp_radius_m=150.0,
                dp_max_states=120000, cycles=3,
                pattern_steps_m=(8.0, 4.0, 2.0, 1.0, 0.5), pattern_sweeps=4, delta_grid=13, time_limit_s=200.0,
            )  # fmt: skip
        raise ValueError(f"search level: expected fast or full, got {name!r}")


@dataclass
class SearchResult:
    """What :func:`search` returns.

    Attributes:
        allocation: the best trajectory found with its re-allocated powers and delta (None when
            no candidate met the MI budget).
        stages: one dict per stage: name, sum rate after it, candidates ranked, judged, time.
        time_s: wall time, seconds.
    """

    allocation: Allocation | None
    stages: list[dict[str, Any]] = field(default_factory=list)
    time_s: float = 0.0

    @property
    def sum_rate(self) -> float:
        return float("-inf") if self.allocation is None else self.allocation.sum_rate


# --- the slot proxy ------------------------------------------------------------------------------


class SlotProxy:
    """Lagrangian values of slot position states, batched (see the module docstring).

    Args:
        scenario: the system.
        cfg: the scheme (which allocation the proxy assumes).
        delta_grid: points of the delta grid over [0, 1] (``fixed_delta`` replaces it).
        chunk: position states per batched call (bounds memory: the sensing cross
            coefficients take M^2 B floats per state).
    """

    def __init__(self, scenario: Scenario, cfg: SchemeConfig, delta_grid: int = 11, chunk: int = 2048):
        self.sc = scenario
        self.cfg = cfg
        self.grid = np.linspace(0.0, 1.0, int(delta_grid))
        self.chunk = int(chunk)
        self.states = 0  # position states evaluated (for the stage records)

    def tables(self, pos: np.ndarray, grid: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
        """Rate coefficients and MI on the delta grid of position states.

        Args:
            pos: (P, K, 2) UAV positions of P slot states, metres.
            grid: optional (G,) deltas (default: the proxy's grid).

        Returns:
            r (P,) = sum_k log2(1 + gamma_k) at the scheme's comm powers, and mi (G, P) bits,
            the slot's radar MI at each delta with the scheme's sensing powers.
        """
        sc, cfg = self.sc, self.cfg
        grid = self.grid if grid is None else np.asarray(grid, dtype=float)
        pos = np.asarray(pos, dtype=float)
        p = len(pos)
        r = np.empty(p)
        mi = np.empty((len(grid), p))
        for lo in range(0, p, self.chunk):
            hi = min(p, lo + self.chunk)
            q = pos[lo:hi, None]  # (C, 1, K, 2): one-slot trajectories
            gains = channel_gains(q, sc)[:, 0]  # (C, M, K, K)
            eta_c = scheme_comm_power(sc, cfg, gains)
            r[lo:hi] = np.log2(1.0 + comm_sinr(gains, eta_c, sc.noise_uav_w)).sum(axis=-1)
            coef = sensing_coefficients(q, sc)
            for gi, d in enumerate(grid):
                dd = np.full((hi - lo, 1), d)
                if cfg.optimize_sensing:
                    eta_s, _ = optimize_sensing_power(coef, dd, sc, exact_value=False)
                else:
                    eta_s = uniform_sensing_power(dd, sc)
                mi[gi, lo:hi] = slot_mi(sensing_sinr(coef, eta_s), dd)[:, 0] if d > 0 else 0.0
        self.states += p
        return r, mi

    def values(self, r: np.ndarray, mi: np.ndarray, lam: float, grid: np.ndarray | None = None) -> np.ndarray:
        """max_d (1 - d) r + lam MI(d) over the grid: (P,)."""
        grid = self.grid if grid is None else grid
        return ((1.0 - grid)[:, None] * r[None, :] + lam * mi).max(axis=0)

    def multiplier(self, r: np.ndarray, mi: np.ndarray, target: float, grid: np.ndarray | None = None) -> float:
        """The smallest lam (geometric bisection) at which the per-slot argmax meets ``target``.

        Args:
            r: (N,) and mi: (G, N): the tables of one trajectory's slots.
        """
        grid = self.grid if grid is None else grid
        if len(grid) == 1:  # one fixed delta: the rate a bit of MI costs when delta grows
            tot = float(mi.sum())
            return float(r.sum() * grid[0] / tot) if tot > 0 else 0.0

        def met(lam: float) -> bool:
            g = ((1.0 - grid)[:, None] * r[None, :] + lam * mi).argmax(axis=0)
            return float(mi[g, np.arange(mi.shape[1])].sum()) >= target

        hi = float(np.median(r) / max(float(mi[-1].mean()), 1e-12))
        for _ in range(60):
            if met(hi):
                break
            hi *= 4.0
        lo = hi / 4.0
        for _ in range(60):
            if not met(lo):
                break
            lo /= 4.0
        for _ in range(40):
            mid = math.sqrt(lo * hi)
            lo, hi = (lo, mid) if met(mid) else (mid, hi)
            if hi / lo - 1.0 < 1e-4:
                break
        return hi


# --- routes --------------------------------------------------------------------------------------


def route_trajectory(scenario: Scenario, uav: int, waypoints: np.ndarray) -> np.ndarray | None:
    """One UAV's path start -> waypoints -> end, hovering at each waypoint.

    Each leg takes the fewest whole slots its length allows at V_max (flown at constant
    speed, so the UAV is exactly at each waypoint at a slot time); the slots left over are
    hover slots, split evenly over the waypoints (the earlier ones get the remainder).
    Consecutive positions are at most V_max tau apart; the start and end points are exact.

    Args:
        scenario: the system.
        uav: the UAV k.
        waypoints: (W, 2) metres (W may be 0: the straight line at constant speed).

    Returns:
        (N, 2) metres, or None when the route is too long for the mission.
    """
    sc = scenario
    n = sc.num_slots
    pts = np.vstack([sc.start_xy[uav][None], np.asarray(waypoints, dtype=float).reshape(-1, 2), sc.end_xy[uav][None]])
    w = len(pts) - 2
    if w == 0:
        return straight_line_trajectory(sc)[:, uav]
    legs = np.linalg.norm(np.diff(pts, axis=0), axis=1)
    slots = np.ceil(legs / (sc.max_step_m * (1 - 1e-9)) - 1e-12).astype(int)  # whole slots per leg
    spare = (n - 1) - int(slots.sum())
    if spare < 0:
        return None
    hover = np.full(w, spare // w)
    hover[: spare % w] += 1
    times, knots = [0], [pts[0]]
    for i in range(len(legs)):
        times.append(times[-1] + int(slots[i]))
        knots.append(pts[i + 1])
        if i < w:
            times.append(times[-1] + int(hover[i]))
            knots.append(pts[i + 1])
    times = np.asarray(times, dtype=float)
    knots = np.asarray(knots)
    ts = np.arange(n, dtype=float)
    out = np.column_stack([np.interp(ts, times, knots[:, 0]), np.interp(ts, times, knots[:, 1])])
    out[0], out[-1] = sc.start_xy[uav], sc.end_xy[uav]
    return out


def _route_options(scenario: Scenario) -> list[tuple[int, ...]]:
    """Each UAV's BS visits: none, one BS, or an ordered pair of BSs."""
    m = scenario.num_bs
    return [(), *((b,) for b in range(m)), *itertools.permutations(range(m), 2)]


def _separated(scenario: Scenario, traj: np.ndarray) -> np.ndarray:
    """(T,) True where every pair of UAVs keeps D_min (1 + 1e-6) in every slot: traj (T, N, K, 2).

    Slightly stricter than the evaluator's check (which allows 1e-6 below D_min), so a
    candidate that passes here passes there.
    """
    sc = scenario
    k = sc.num_uavs
    if k < 2 or sc.d_min_m <= 0:
        return np.ones(traj.shape[0], dtype=bool)
    i, j = np.triu_indices(k, 1)
    alt = sc.altitudes
    d2 = ((traj[..., i, :] - traj[..., j, :]) ** 2).sum(-1) + (alt[i] - alt[j]) ** 2  # (T, N, P)
    return (d2 >= sc.d_min_m**2 * (1 + 1e-6)).all(axis=(-2, -1))


# --- the search ----------------------------------------------------------------------------------


class _Search:
    """State of one search run (the incumbent, the proxy, the records)."""

    def __init__(
        self, sc: Scenario, cfg: SchemeConfig, opts: SearchOptions, judge: Callable, screen: Callable | None,
        log: Callable | None,
    ):  # fmt: skip
        self.sc, self.cfg, self.opts = sc, cfg, opts
        self.judge, self.screen = judge, screen
        self.screened = 0
        self.log = log
        grid = np.array([0.0]) if cfg.uniform_delta else None
        self.proxy = SlotProxy(sc, cfg, opts.delta_grid)
        self.fixed_grid = grid  # set per incumbent for uniform-time
        self.best: Allocation | None = None
        self.lam = 0.0
        self.judged = 0
        self.stages: list[dict[str, Any]] = []
        self.t0 = time.perf_counter()
        self.target = sc.mi_min_bits * (1 + 2e-3)

    # proxy helpers
    def _grid(self) -> np.ndarray | None:
        return self.fixed_grid

    def traj_values(self, trajs: np.ndarray) -> np.ndarray:
        """Proxy value of each trajectory (T, N, K, 2) at the incumbent's multiplier; -inf if not separated."""
        t, n, k, _ = trajs.shape
        r, mi = self.proxy.tables(trajs.reshape(t * n, k, 2), self._grid())
        v = self.proxy.values(r, mi, self.lam, self._grid()).reshape(t, n).sum(axis=1)
        return np.where(_separated(self.sc, trajs), v, -np.inf)

    def offer(self, traj: np.ndarray) -> bool:
        """Judge a trajectory exactly; it becomes the incumbent if feasible and better.

        A screen first: the fast re-allocation (a lower value than the full one, within about
        0.1 %) must come within ``SCREEN`` of the incumbent, else the full judge is skipped.
        """
        self.judged += 1
        base = self.best
        eta_c = None if base is None else base.comm_power
        eta_s = None if base is None else base.sensing_power
        best = base.sum_rate if base is not None else -np.inf
        if base is not None and self.screen is not None:
            self.screened += 1
            if self.screen(traj, eta_c, eta_s).sum_rate < best * (1 - SCREEN):
                return False
        alloc = self.judge(traj, eta_c, eta_s)
        if alloc.sum_rate > best:
            self.best = alloc
            self._update_multiplier()
            return True
        return False

    def _update_multiplier(self) -> None:
        a = self.best
        if self.cfg.uniform_delta:
            self.fixed_grid = np.array([float(a.delta[0])])
        r, mi = self.proxy.tables(a.traj, self._grid())
        self.lam = self.proxy.multiplier(r, mi, self.target, self._grid())

    def record(self, name: str, t_start: float, states0: int) -> None:
        rec = {
            "stage": name,
            "sum_rate": None if self.best is None else self.best.sum_rate,
            "states": self.proxy.states - states0,
            "judged": self.judged,
            "screened": self.screened,
            "time_s": time.perf_counter() - t_start,
        }
        self.stages.append(rec)
        if self.log:
            self.log(rec)

    def out_of_time(self) -> bool:
        return time.perf_counter() - self.t0 > self.opts.time_limit_s

    # stages
    def routes(self) -> None:
        sc = self.sc
        k = sc.num_uavs
        options = _route_options(sc)
        per_uav = [[route_trajectory(sc, i, sc.bs_xy[list(o)]) for o in options] for i in range(k)]
        if self.opts.routes == "all" and len(options) ** k <= 20000:
            combos = [c for c in itertools.product(range(len(options)), repeat=k)]
            combos = [c for c in combos if all(per_uav[i][c[i]] is not None for i in range(k))]
            trajs = np.stack([np.stack([per_uav[i][c[i]] for i in range(k)], axis=1) for c in combos])
            vals = np.concatenate([self.traj_values(trajs[j : j + 64]) for j in range(0, len(trajs), 64)])
            for j in np.argsort(-vals)[: self.opts.route_keep]:
                if np.isfinite(vals[j]):
                    self.offer(trajs[j])
            return
        # coordinate ascent over the UAVs' routes, from the incumbent's
        for _ in range(2):
            improved = False
            for i in range(k):
                cands = []
                for path in per_uav[i]:
                    if path is None:
                        continue
                    tr = self.best.traj.copy()
                    tr[:, i] = path
                    cands.append(tr)
                vals = self.traj_values(np.stack(cands))
                for j in np.argsort(-vals)[: max(1, self.opts.route_keep // 2)]:
                    if np.isfinite(vals[j]) and self.offer(cands[j]):
                        improved = True
            if not improved:
                break

    def offsets(self) -> None:
        """Hover offsets: for each UAV, its hover points moved on rings around where they are."""
        sc = self.sc
        for _ in range(2):
            improved = False
            for i in range(sc.num_uavs):
                path = self.best.traj[:, i]
                wps = _hover_points(path)
                if not len(wps):
                    continue
                cands = []
                for w_idx in range(len(wps)):
                    for rad in self.opts.offsets_m:
                        for u in _DIRS:
                            moved = wps.copy()
                            moved[w_idx] = wps[w_idx] + rad * u
                            p = route_trajectory(sc, i, moved)
                            if p is None:
                                continue
                            tr = self.best.traj.copy()
                            tr[:, i] = p
                            cands.append(tr)
                if not cands:
                    continue
                vals = self.traj_values(np.stack(cands))
                for j in np.argsort(-vals)[:2]:
                    if np.isfinite(vals[j]) and self.offer(cands[j]):
                        improved = True
                        break
            if not improved:
                break

    def dp(self) -> None:
        for _ in range(self.opts.dp_rounds):
            improved = False
            for i in range(self.sc.num_uavs):
                if self.out_of_time():
                    return
                path = _dp_path(self, i)
                if path is None:
                    continue
                tr = self.best.traj.copy()
                tr[:, i] = path
                improved |= self.offer(tr)
            if not improved:
                break

    def pattern(self) -> None:
        for step in self.opts.pattern_steps_m:
            for _ in range(self.opts.pattern_sweeps):
                if self.out_of_time():
                    return
                moved = False
                for parity in (0, 1):
                    for tr in _pattern_moves(self, step, parity):  # all moves together, then singly
                        if self.offer(tr):
                            moved = True
                            break
                for tr in _segment_moves(self, step):
                    if self.offer(tr):
                        moved = True
                        break
                if not moved:
                    break


def _hover_points(path: np.ndarray, tol: float = 1e-3) -> np.ndarray:
    """The distinct points where a path stays for more than one slot: (W, 2)."""
    still = np.linalg.norm(np.diff(path, axis=0), axis=1) < tol
    out = []
    for n in np.nonzero(still)[0]:
        p = path[n]
        if not out or np.linalg.norm(out[-1] - p) > tol:
            out.append(p)
    return np.asarray(out).reshape(-1, 2)


_DIRS = np.stack([np.cos(np.arange(8) * np.pi / 4), np.sin(np.arange(8) * np.pi / 4)], axis=1)


def _moves(c: int) -> np.ndarray:
    """Grid offsets (dx, dy) within c cells (a move of at most c h metres): (O, 2)."""
    r = range(-c, c + 1)
    return np.array([(dx, dy) for dx in r for dy in r if dx * dx + dy * dy <= c * c])


def _dp_allowed(s: _Search, uav: int, c: int) -> tuple[np.ndarray, np.ndarray]:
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


def _dp_path(s: _Search, uav: int) -> np.ndarray | None:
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


def _pattern_moves(s: _Search, step_m: float, parity: int, singles: int = 3) -> list[np.ndarray]:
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
    new = cur[tt, kk] + step_m * _DIRS[dd]
    ok = np.linalg.norm(new - cur[tt - 1, kk], axis=1) <= vmax
    ok &= np.linalg.norm(cur[tt + 1, kk] - new, axis=1) <= vmax
    states = cur[tt].copy()
    states[np.arange(len(tt)), kk] = new
    ok &= _separated(sc, states[:, None])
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


def _segment_moves(s: _Search, step_m: float, keep: int = 3) -> list[np.ndarray]:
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
            for u in _DIRS:
                tr = cur.copy()
                tr[a : b + 1, k] += step_m * weight[:, None] * u
                cands.append((tr, a, b, k))
    return _best_candidates(s, cands, keep)


def _best_candidates(s: _Search, cands: list, keep: int) -> list[np.ndarray]:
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
        if legs.max() <= vmax and _separated(sc, tr[None, a : b + 1])[0]:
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


def search(
    scenario: Scenario,
    cfg: SchemeConfig,
    options: SearchOptions | None = None,
    judge: Callable[[np.ndarray, np.ndarray | None, np.ndarray | None], Allocation] | None = None,
    log: Callable[[dict[str, Any]], None] | None = None,
    starts: list[np.ndarray] | tuple = (),
) -> SearchResult:
    """Search trajectories globally for one scheme (see the module docstring).

    Args:
        scenario: the system (its ``mi_min_bits`` is the budget).
        cfg: the scheme; its trajectory must be free (``optimize_trajectory``).
        options: :class:`SearchOptions` (default: the ``fast`` preset).
        judge: (traj, comm_power, sensing_power) -> :class:`Allocation`, the exact value of a
            trajectory (default: :func:`optimizer.reallocate.reallocate` with the scheme's
            delta rule).
        log: called with each stage's record as it ends.
        starts: extra trajectories (N, K, 2) offered before the stages (e.g. a user's plan);
            the bs-visit and straight-line trajectories are always offered.

    Returns:
        A :class:`SearchResult`; its allocation is feasible by :func:`evaluate` (or None).
    """
    if not cfg.optimize_trajectory:
        raise ValueError(f"scheme {cfg.name!r} has a fixed trajectory: nothing to search")
    sc = scenario
    opts = options or SearchOptions()
    screen = None
    if judge is None:

        def judge(traj, eta_c, eta_s):
            return reallocate(sc, traj, comm_power=eta_c, sensing_power=eta_s, scheme=cfg)

        def screen(traj, eta_c, eta_s):
            return reallocate(sc, traj, comm_power=eta_c, sensing_power=eta_s, scheme=cfg, fast=True)

    with serial_kernels():  # thousands of mid-size batches: threads lose (see _kernel_calls.serial)
        return _run(_Search(sc, cfg, opts, judge, screen, log), starts)


def _run(s: _Search, starts) -> SearchResult:
    sc = s.sc
    t0 = time.perf_counter()
    for start in (greedy_trajectory(sc), straight_line_trajectory(sc), *starts):
        s.offer(np.asarray(start, dtype=float))
    s.record("starts", t0, 0)
    if s.best is None or not np.isfinite(s.best.sum_rate):
        s.best = None
        return SearchResult(None, s.stages, time.perf_counter() - t0)
    stages = [("routes", s.routes), ("offsets", s.offsets), ("dp", s.dp), ("pattern", s.pattern)]
    for cycle in range(1, s.opts.cycles + 1):
        before = s.best.sum_rate
        for name, stage in stages:
            if s.out_of_time():
                break
            t1, st0 = time.perf_counter(), s.proxy.states
            stage()
            s.record(name if cycle == 1 else f"{name}-{cycle}", t1, st0)
        if s.best.sum_rate <= before * (1 + 1e-4) or s.out_of_time():
            break
        stages = [("dp", s.dp), ("pattern", s.pattern)]  # later cycles: the local stages again
    return SearchResult(s.best, s.stages, time.perf_counter() - t0)


def allocation_plan(scenario: Scenario, alloc: Allocation, scheme: str) -> Plan:
    """The search's result as a :class:`Plan` (with metrics)."""
    return Plan(scenario, alloc.traj, alloc.delta, alloc.comm_power, alloc.sensing_power, scheme).with_metrics()
