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

Stages (``SearchOptions``; the details and the measured figures are in docs/search.md):

1. *starts*: bs-visit, the straight line, any extra trajectories (a user's plan).
2. *routes* (:mod:`optimizer.search.routes`): each UAV visits 0, 1 or 2 BSs in order,
   hovering at each; then *offsets*: the hover points moved on rings around where they are.
3. *dp* (:mod:`optimizer.search.dp`): for one UAV at a time, the others fixed, a dynamic
   program over a square grid around its path (cell V_max tau / c, every move to a cell
   within c cells legal), cells closer than D_min to another UAV excluded.
4. *pattern* (:mod:`optimizer.search.pattern`): single-slot, hover-segment and tent moves of
   a few metres in 8 directions, ranked by the proxy's gain.
5. *polish*: AO-SCA from the search's plan (in :func:`optimizer.solve`).

The scheme decides the allocation both the proxy and the judge use
(:func:`optimizer.reallocate.scheme_comm_power`): ``uniform-time`` one common delta (the proxy
holds it at the incumbent's), ``uniform-power`` uniform powers, ``best-server`` the allocator
on each UAV's strongest-BS link only.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from coisac_env._kernel_calls import serial as serial_kernels
from coisac_env.plan import Plan
from coisac_env.scenario import Scenario
from coisac_env.trajectories import greedy_trajectory, straight_line_trajectory
from optimizer.reallocate import Allocation, reallocate
from optimizer.schemes import SchemeConfig
from optimizer.search.dp import dp_stage
from optimizer.search.pattern import pattern_stage
from optimizer.search.proxy import SlotProxy, separated
from optimizer.search.routes import offsets_stage, route_trajectory, routes_stage

__all__ = ["SearchOptions", "SEARCH_LEVELS", "SearchResult", "Search", "search", "route_trajectory", "SlotProxy"]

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


class Search:
    """State of one search run (the incumbent, the proxy, the records); the stages
    (:mod:`optimizer.search.routes`, ``dp``, ``pattern``) are functions of it."""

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
        return np.where(separated(self.sc, trajs), v, -np.inf)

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


def search(
    scenario: Scenario,
    cfg: SchemeConfig,
    options: SearchOptions | None = None,
    judge: Callable[[np.ndarray, np.ndarray | None, np.ndarray | None], Allocation] | None = None,
    log: Callable[[dict[str, Any]], None] | None = None,
    starts: list[np.ndarray] | tuple = (),
    seed: Allocation | None = None,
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
        seed: an incumbent to start from (e.g. AO-SCA's plan, with its own powers and delta):
            taken as it is when feasible, so the result is never below it.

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
        return _run(Search(sc, cfg, opts, judge, screen, log), starts, seed)


def _run(s: Search, starts, seed: Allocation | None) -> SearchResult:
    sc = s.sc
    t0 = time.perf_counter()
    if seed is not None and np.isfinite(seed.sum_rate):
        s.best = seed
        s._update_multiplier()
    for start in (greedy_trajectory(sc), straight_line_trajectory(sc), *starts):
        s.offer(np.asarray(start, dtype=float))
    s.record("starts", t0, 0)
    if s.best is None or not np.isfinite(s.best.sum_rate):
        s.best = None
        return SearchResult(None, s.stages, time.perf_counter() - t0)
    stages = [("routes", routes_stage), ("offsets", offsets_stage), ("dp", dp_stage), ("pattern", pattern_stage)]
    for cycle in range(1, s.opts.cycles + 1):
        before = s.best.sum_rate
        for name, stage in stages:
            if s.out_of_time():
                break
            t1, st0 = time.perf_counter(), s.proxy.states
            stage(s)
            s.record(name if cycle == 1 else f"{name}-{cycle}", t1, st0)
        if s.best.sum_rate <= before * (1 + 1e-4) or s.out_of_time():
            break
        stages = [("dp", dp_stage), ("pattern", pattern_stage)]  # later cycles: the local stages again
    return SearchResult(s.best, s.stages, time.perf_counter() - t0)


def allocation_plan(scenario: Scenario, alloc: Allocation, scheme: str) -> Plan:
    """The search's result as a :class:`Plan` (with metrics)."""
    return Plan(scenario, alloc.traj, alloc.delta, alloc.comm_power, alloc.sensing_power, scheme).with_metrics()
