"""The alternating loop: comm power, sensing power, delta, trajectory, until the rate settles.

Every block's output is a *candidate*: it is accepted only if the physics (:func:`evaluate`)
finds it feasible (every constraint of (P1), the MI budget included) and its true sum rate is
not below the current one; otherwise the previous iterate is kept and the rejection recorded.
So the objective sequence in the history is non-decreasing and every iterate is truly
feasible. See docs/optimizer.md for the order, the margins and the departures from the paper.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from coisac_env.physics.comm import best_server_mask, channel_gains
from coisac_env.physics.metrics import Evaluation, evaluate
from coisac_env.plan import Plan, straight_line_trajectory
from coisac_env.scenario import Scenario
from optimizer._solve import BlockResult
from optimizer.blocks.comm_power import CommPowerBlock
from optimizer.blocks.sensing_power import solve_sensing_power
from optimizer.blocks.time_division import solve_delta
from optimizer.blocks.trajectory import TrajectoryOptions, mi_max_step, trajectory_block
from optimizer.schemes import SchemeConfig

__all__ = ["AOOptions", "IterationRecord", "Result", "run_ao"]


@dataclass(frozen=True)
class AOOptions:
    """Options of the alternating loop.

    Attributes:
        max_iter: AO iterations cap.
        tol: relative improvement of the sum rate over one AO iteration below which it stops.
        mi_margin: the delta block aims at R_min (1 + mi_margin) so that the trajectory block
            has room to move (the true budget R_min is what acceptance checks).
        sensing_objective: ``max_mi`` (default) or ``min_power`` (the paper's P2.3 objective).
        max_beams: beams per (slot, BS) kept in the sensing block (None: all).
        trajectory: options of Algorithm 1.
    """

    max_iter: int = 10
    tol: float = 1e-3
    mi_margin: float = 2e-3
    sensing_objective: str = "max_mi"
    max_beams: int | None = 32
    trajectory: TrajectoryOptions = field(default_factory=TrajectoryOptions)


@dataclass(frozen=True)
class IterationRecord:
    """One AO iteration: the accepted objective and MI after it, and each block's outcome."""

    iteration: int
    objective: float
    radar_mi: float
    blocks: dict[str, dict[str, Any]]

    def to_dict(self) -> dict[str, Any]:
        return {
            "iteration": self.iteration,
            "objective": self.objective,
            "radar_mi": self.radar_mi,
            "blocks": self.blocks,
        }


@dataclass
class Result:
    """What :func:`optimizer.solve` returns.

    Attributes:
        plan: the optimized :class:`coisac_env.plan.Plan` with metrics, or None when the MI
            budget could not be met (status ``infeasible``).
        status: ``converged``, ``max_iter`` or ``infeasible``.
        history: one :class:`IterationRecord` per AO iteration (iteration 0 is the start).
        scheme: the scheme's name.
        time_s: wall time, seconds.
        evaluation: the physics' evaluation of the final iterate (also when infeasible).
        best_mi: the largest radar MI found (bits); for an infeasible budget, how close it got.
    """

    plan: Plan | None
    status: str
    history: list[IterationRecord]
    scheme: str
    time_s: float
    evaluation: Evaluation | None = None
    best_mi: float = float("nan")

    @property
    def feasible(self) -> bool:
        return self.plan is not None

    @property
    def plan_dict(self) -> dict[str, Any] | None:
        """The plan as a ``coisac-plan/1`` dict with metrics (None when infeasible)."""
        return None if self.plan is None else self.plan.to_dict()

    def block_times(self) -> dict[str, float]:
        """Total wall time per block over the run, seconds."""
        out: dict[str, float] = {}
        for rec in self.history:
            for name, info in rec.blocks.items():
                out[name] = out.get(name, 0.0) + float(info.get("time_s", 0.0))
        return out


@dataclass
class _State:
    traj: np.ndarray
    delta: np.ndarray
    eta_c: np.ndarray
    eta_s: np.ndarray  # (N, M, B)
    ev: Evaluation | None = None


def _uniform_sensing(sc: Scenario, delta: np.ndarray) -> np.ndarray:
    """The uniform-power benchmark's sensing powers: P^s/delta[n] on every beam, capped at Q L P^s."""
    cap = sc.num_beams * sc.p_sense_max_w
    with np.errstate(divide="ignore"):
        level = np.where(delta > 0, sc.p_sense_max_w / np.where(delta > 0, delta, 1.0), cap)
    level = np.minimum(level, cap)
    return np.broadcast_to(level[:, None, None], (sc.num_slots, sc.num_bs, sc.num_beams)).copy()


def _best_server_powers(sc: Scenario, traj: np.ndarray, eta_c: np.ndarray | None = None) -> np.ndarray:
    """Powers restricted to each UAV's strongest BS; a UAV whose server changed takes its power along."""
    mask = best_server_mask(channel_gains(traj, sc))
    if eta_c is None:
        count = mask.sum(axis=-1, keepdims=True)
        return np.where(mask, sc.p_comm_max_w / np.maximum(count, 1), 0.0)
    per_uav = eta_c.sum(axis=1, keepdims=True)  # each UAV's power (one server before)
    out = np.where(mask, per_uav, 0.0)
    load = out.sum(axis=-1, keepdims=True)
    return out * np.minimum(1.0, sc.p_comm_max_w / np.maximum(load, 1e-300))


def _mi_at(sc, traj, delta, eta_c, eta_s) -> float:
    return evaluate(sc, traj, delta, eta_c, eta_s, check=False).radar_mi


def _initial_state(sc: Scenario, cfg: SchemeConfig, opts: AOOptions) -> tuple[_State, bool, float]:
    """Straight lines, uniform powers and the smallest uniform delta meeting the MI budget."""
    n, m, k = sc.num_slots, sc.num_bs, sc.num_uavs
    traj = straight_line_trajectory(sc)
    eta_c = _best_server_powers(sc, traj) if cfg.best_server else np.full((n, m, k), sc.p_comm_max_w / k)
    target = sc.mi_min_bits * (1 + opts.mi_margin)
    ones = np.ones(n)
    if not cfg.optimize_sensing:
        # eta^s = P^s/delta depends on delta: the MI grows with delta; bisect on a uniform delta
        def mi_of(d: float) -> float:
            return _mi_at(sc, traj, np.full(n, d), eta_c, _uniform_sensing(sc, np.full(n, d)))

        full = mi_of(1.0)
        if full < target:
            return _State(traj, ones, eta_c, _uniform_sensing(sc, ones)), False, full
        lo, hi = 0.0, 1.0
        for _ in range(60):
            mid = 0.5 * (lo + hi)
            lo, hi = (lo, mid) if mi_of(mid) >= target else (mid, hi)
        delta = np.full(n, hi)
        return _State(traj, delta, eta_c, _uniform_sensing(sc, delta)), True, mi_of(hi)
    eta_s = np.full((n, m, sc.num_beams), sc.p_sense_max_w)
    full = _mi_at(sc, traj, ones, eta_c, eta_s)
    if full < target:
        # concentrate the sensing energy at delta = 1, then bend the trajectory toward the MI
        eta_try, _ = solve_sensing_power(sc, traj, ones, eta_s, target, objective="max_mi", max_beams=opts.max_beams)
        mi_try = _mi_at(sc, traj, ones, eta_c, eta_try)
        if mi_try > full:
            eta_s, full = eta_try, mi_try
        if full < target and cfg.optimize_trajectory:
            traj_try, mi_try = mi_max_step(sc, traj, ones, eta_s, sc.max_step_m)
            if mi_try > full:
                traj, full = traj_try, mi_try
                if cfg.best_server:
                    eta_c = _best_server_powers(sc, traj)
        if full < target:
            return _State(traj, ones, eta_c, eta_s), False, full
    d = min(1.0, target / full)
    delta = np.full(n, d)
    return _State(traj, delta, eta_c, eta_s), True, _mi_at(sc, traj, delta, eta_c, eta_s)


def _info(res: BlockResult, accepted: bool) -> dict[str, Any]:
    return {
        "status": res.status,
        "time_s": res.time_s,
        "iterations": res.iterations,
        "solver": res.solver,
        "accepted": bool(accepted),
        "value": None if not math.isfinite(res.value) else res.value,
    }


def run_ao(
    scenario: Scenario,
    cfg: SchemeConfig,
    options: AOOptions | None = None,
    progress: Callable[[IterationRecord], None] | None = None,
) -> Result:
    """Run one scheme's alternating optimization.

    Args:
        scenario: the system (its ``mi_min_bits`` is the budget).
        cfg: the scheme configuration.
        options: :class:`AOOptions`.
        progress: called with each :class:`IterationRecord` as it completes.

    Returns:
        A :class:`Result`.
    """
    t0 = time.perf_counter()
    sc = scenario
    opts = options or AOOptions()
    target = sc.mi_min_bits * (1 + opts.mi_margin)
    state, ok, mi0 = _initial_state(sc, cfg, opts)
    state.ev = evaluate(sc, state.traj, state.delta, state.eta_c, state.eta_s)
    init_info = {"init": {"status": "ok" if ok else "infeasible", "time_s": time.perf_counter() - t0, "accepted": ok}}
    history = [IterationRecord(0, state.ev.sum_rate, state.ev.radar_mi, init_info)]
    if progress:
        progress(history[0])
    if not ok or not state.ev.feasible:
        return Result(
            None, "infeasible", history, cfg.name, time.perf_counter() - t0, state.ev, max(mi0, state.ev.radar_mi)
        )

    comm_block = CommPowerBlock(sc) if cfg.optimize_comm else None
    psi = opts.trajectory.psi0_m or sc.max_step_m
    project = (lambda q, e: _best_server_powers(sc, q, e)) if cfg.best_server else None
    status = "max_iter"

    def consider(name: str, cand: _State, res: BlockResult, blocks: dict) -> None:
        ev = evaluate(sc, cand.traj, cand.delta, cand.eta_c, cand.eta_s)
        accepted = res.ok and ev.feasible and ev.radar_mi >= sc.mi_min_bits and ev.sum_rate >= state.ev.sum_rate
        if accepted:
            state.traj, state.delta, state.eta_c, state.eta_s, state.ev = (
                cand.traj, cand.delta, cand.eta_c, cand.eta_s, ev,
            )  # fmt: skip
        blocks[name] = _info(res, accepted)

    for it in range(1, opts.max_iter + 1):
        start = state.ev.sum_rate
        blocks: dict[str, dict[str, Any]] = {}
        if comm_block is not None:
            mask = best_server_mask(channel_gains(state.traj, sc)) if cfg.best_server else None
            eta_c, res = comm_block.solve(state.traj, state.delta, state.eta_c, mask)
            consider("comm_power", _State(state.traj, state.delta, eta_c, state.eta_s), res, blocks)
        if cfg.optimize_sensing:
            eta_s, res = solve_sensing_power(
                sc,
                state.traj,
                state.delta,
                state.eta_s,
                target,
                objective=opts.sensing_objective,
                max_beams=opts.max_beams,
            )
            consider("sensing_power", _State(state.traj, state.delta, state.eta_c, eta_s), res, blocks)
        delta, res = solve_delta(sc, state.traj, state.eta_c, state.eta_s, target, uniform=cfg.uniform_delta)
        eta_s = state.eta_s if cfg.optimize_sensing else _uniform_sensing(sc, delta)
        consider("time_division", _State(state.traj, delta, state.eta_c, eta_s), res, blocks)
        if cfg.optimize_trajectory:
            traj, eta_c, psi, res = trajectory_block(
                sc, state.traj, state.delta, state.eta_c, state.eta_s, psi=min(2 * psi, sc.max_step_m),
                options=opts.trajectory, project=project,
            )  # fmt: skip
            consider("trajectory", _State(traj, state.delta, eta_c, state.eta_s), res, blocks)
        rec = IterationRecord(it, state.ev.sum_rate, state.ev.radar_mi, blocks)
        history.append(rec)
        if progress:
            progress(rec)
        if state.ev.sum_rate - start <= opts.tol * max(abs(start), 1e-12):
            status = "converged"
            break
    plan = Plan(sc, state.traj, state.delta, state.eta_c, state.eta_s, scheme=cfg.name).with_metrics()
    plan = Plan(
        sc, plan.trajectory, plan.delta, plan.comm_power, plan.sensing_power, cfg.name, plan.metrics,
        {"optimizer": {"status": status, "iterations": len(history) - 1, "time_s": time.perf_counter() - t0}},
    )  # fmt: skip
    return Result(plan, status, history, cfg.name, time.perf_counter() - t0, state.ev, state.ev.radar_mi)
