"""The alternating loop: comm, sensing power, sensing time, delta, trajectory, until the rate settles.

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
from pathlib import Path
from typing import Any

import numpy as np

from coisac_env.allocation import optimize_sensing_power
from coisac_env.errors import InputError
from coisac_env.physics.channels.expected import planning_channel
from coisac_env.physics.comm import best_server_mask, channel_gains
from coisac_env.physics.metrics import Evaluation, evaluate, flat_beams
from coisac_env.physics.sensing import sensing_coefficients, sensing_sinr, slot_mi
from coisac_env.plan import Plan, read_plan
from coisac_env.scenario import Scenario
from coisac_env.trajectories import NAMED_TRAJECTORIES, named_trajectory
from optimizer._solve import BlockResult, usable
from optimizer.blocks.comm_power import CommPowerBlock
from optimizer.blocks.sensing_power import solve_sensing_power
from optimizer.blocks.sensing_time import SlotMI, rate_coefficients, solve_sensing_time
from optimizer.blocks.time_division import solve_delta
from optimizer.blocks.trajectory import MIPrice, Reschedule, TrajectoryOptions, mi_max_step, trajectory_block
from optimizer.reallocate import best_server_powers, scheme_reallocation, uniform_power_sensing
from optimizer.schemes import SchemeConfig

__all__ = ["AOOptions", "IterationRecord", "Result", "run_ao", "INIT_TRAJECTORIES", "PLAN_MODELS", "start_names"]

#: the channel models :attr:`AOOptions.plan_model` can plan on
PLAN_MODELS = ("nominal", "average")
#: the named initial trajectories of :attr:`AOOptions.init`
INIT_TRAJECTORIES = tuple(NAMED_TRAJECTORIES)


@dataclass(frozen=True)
class AOOptions:
    """Options of the alternating loop.

    Attributes:
        max_iter: AO iterations cap.
        tol: relative improvement of the sum rate over one AO iteration below which it counts
            as stalled.
        patience: consecutive stalled iterations after which it stops (``converged``). The
            trajectory block's radius doubles at each AO iteration, so with 2 a stalled
            iteration (often a trajectory step rejected at too large a radius) is retried
            (paper-1 R60: 1490.95 instead of 1470.69, 70 s instead of 26 s wall).
        mi_margin: the delta block aims at R_min (1 + mi_margin) so that the trajectory block
            has room to move (the true budget R_min is what acceptance checks).
        sensing_objective: ``max_mi`` (default) or ``min_power`` (the paper's P2.3 objective).
        max_beams: beams per (slot, BS) kept in the sensing block (None: all).
        init: the initial trajectories to start the loop from, each run separately with its
            own ``max_iter`` (the best feasible result wins): ``straight`` (constant-speed
            straight lines) and ``bs-visit`` (:func:`coisac_env.trajectories.greedy_trajectory`:
            each UAV detours to a distinct BS, hovers, leaves in time). None: both for schemes
            that optimize the trajectory, only ``straight`` for the static scheme (which
            ignores any other).
        allocator_start: start the comm block from the better of the current powers and the
            env's allocator (:func:`coisac_env.allocation.optimize_comm_power`) per slot, and
            offer the env's water-filled sensing powers
            (:func:`coisac_env.allocation.optimize_sensing_power`) as a candidate before the
            sensing block (accepted under the usual rules).
        sensing_time: run the joint time-division + sensing-power block
            (:mod:`optimizer.blocks.sensing_time`) after the sensing block, before the delta
            LP, in every scheme that optimizes the sensing powers (one delta for all slots in
            ``uniform-time``). False: the paper's P2.3 then P3 only.
        trajectory: options of Algorithm 1.
        plan_model: the channel the loop plans on: ``nominal`` (the paper's model, whatever
            ``scenario.channel`` says) or ``average`` (``scenario.channel``'s expected power
            factors, :mod:`coisac_env.physics.channels.expected`: every block and every
            acceptance check then computes on the mean channel at its own trajectory; the
            trajectory block's gradients take the factors frozen at its SCA point). The MI
            budget stays ``scenario.mi_min_bits``; the expected MI of a fluctuating target is
            handled by :func:`optimizer.solve` (it raises the budget the loop sees).
    """

    max_iter: int = 10
    tol: float = 1e-3
    mi_margin: float = 2e-3
    sensing_objective: str = "max_mi"
    max_beams: int | None = 32
    init: tuple[str, ...] | None = None
    patience: int = 1
    allocator_start: bool = True
    sensing_time: bool = True
    trajectory: TrajectoryOptions = field(default_factory=TrajectoryOptions)
    plan_model: str = "nominal"

    def __post_init__(self) -> None:
        if self.plan_model not in PLAN_MODELS:
            raise InputError(f"plan_model: expected one of {', '.join(PLAN_MODELS)}, got {self.plan_model!r}")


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
        status: ``converged``, ``max_iter``, ``no_progress`` (every solver call of the run
            failed: the plan is the start, refined at most by the closed-form blocks) or
            ``infeasible``.
        history: one :class:`IterationRecord` per AO iteration (iteration 0 is the start).
        scheme: the scheme's name.
        time_s: wall time, seconds.
        evaluation: the physics' evaluation of the final iterate (also when infeasible).
        best_mi: the largest radar MI found (bits); for an infeasible budget, how close it got.
        start: the name of the start whose result was returned (``straight``, ``bs-visit``,
            ``init_plan``).
        starts: one dict per start tried: name, status, objective (its final sum rate, None
            when infeasible), radar_mi, iterations, time_s, how it was initialized.
        start_histories: every start's history (``history`` is the winner's).
        search: the global search's record when one ran (:func:`optimizer.solve` with
            ``search="fast"|"full"``): level, sum rate, stages, time; empty otherwise.
        planning: with a budget margin or ``plan_model="average"`` (:func:`optimizer.solve`):
            the MI target, the budgets the loop was run on, the average model's figures and
            whether the target was met; empty otherwise.
    """

    plan: Plan | None
    status: str
    history: list[IterationRecord]
    scheme: str
    time_s: float
    evaluation: Evaluation | None = None
    best_mi: float = float("nan")
    start: str = ""
    starts: list[dict[str, Any]] = field(default_factory=list)
    start_histories: dict[str, list[IterationRecord]] = field(default_factory=dict)
    search: dict[str, Any] = field(default_factory=dict)
    planning: dict[str, Any] = field(default_factory=dict)

    @property
    def feasible(self) -> bool:
        return self.plan is not None

    @property
    def plan_dict(self) -> dict[str, Any] | None:
        """The plan as a ``coisac-plan/1`` dict with metrics (None when infeasible)."""
        return None if self.plan is None else self.plan.to_dict()

    def block_times(self) -> dict[str, float]:
        """Total wall time per block over the run (every start), seconds."""
        out: dict[str, float] = {}
        histories = list(self.start_histories.values()) or [self.history]
        for rec in (r for h in histories for r in h):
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


def _mi_at(sc, traj, delta, eta_c, eta_s) -> float:
    return evaluate(sc, traj, delta, eta_c, eta_s, check=False).radar_mi


def _initial_state(sc: Scenario, cfg: SchemeConfig, opts: AOOptions, traj: np.ndarray) -> tuple[_State, bool, float]:
    """The trajectory ``traj``, uniform powers and the smallest uniform delta meeting the MI budget."""
    n, m, k = sc.num_slots, sc.num_bs, sc.num_uavs
    traj = np.array(traj, dtype=float)
    eta_c = best_server_powers(sc, traj) if cfg.best_server else np.full((n, m, k), sc.p_comm_max_w / k)
    target = sc.mi_min_bits * (1 + opts.mi_margin)
    ones = np.ones(n)
    if not cfg.optimize_sensing:
        # eta^s = P^s/delta depends on delta: the MI grows with delta; bisect on a uniform delta
        def mi_of(d: float) -> float:
            return _mi_at(sc, traj, np.full(n, d), eta_c, uniform_power_sensing(sc, np.full(n, d)))

        full = mi_of(1.0)
        if full < target:
            return _State(traj, ones, eta_c, uniform_power_sensing(sc, ones)), False, full
        lo, hi = 0.0, 1.0
        for _ in range(60):
            mid = 0.5 * (lo + hi)
            lo, hi = (lo, mid) if mi_of(mid) >= target else (mid, hi)
        delta = np.full(n, hi)
        return _State(traj, delta, eta_c, uniform_power_sensing(sc, delta)), True, mi_of(hi)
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
                    eta_c = best_server_powers(sc, traj)
        if full < target:
            return _State(traj, ones, eta_c, eta_s), False, full
    d = min(1.0, target / full)
    delta = np.full(n, d)
    return _State(traj, delta, eta_c, eta_s), True, _mi_at(sc, traj, delta, eta_c, eta_s)


def _info(res: BlockResult, accepted: bool) -> dict[str, Any]:
    info = {
        "status": res.status,
        "time_s": res.time_s,
        "iterations": res.iterations,
        "solver": res.solver,
        "accepted": bool(accepted),
        "value": None if not math.isfinite(res.value) else res.value,
    }
    if res.solves:  # the block's solver runs (solver, status, interior-point iterations)
        info["solves"] = [dict(s) for s in res.solves]
    return info


def start_names(cfg: SchemeConfig, opts: AOOptions, allow_empty: bool = False) -> tuple[str, ...]:
    """The named initial trajectories a scheme runs (see :attr:`AOOptions.init`).

    ``allow_empty``: an empty ``init`` is allowed (the run has another start, a plan).
    """
    if not cfg.optimize_trajectory:
        return (cfg.fixed_trajectory,)
    names = INIT_TRAJECTORIES if opts.init is None else tuple(opts.init)
    bad = [x for x in names if x not in INIT_TRAJECTORIES]
    if bad or not (names or allow_empty):
        raise InputError(f"init: expected a non-empty tuple of {', '.join(INIT_TRAJECTORIES)}, got {names!r}")
    return tuple(dict.fromkeys(names))


def _named_state(sc: Scenario, cfg: SchemeConfig, opts: AOOptions, name: str) -> tuple[_State, bool, float, str]:
    return (*_initial_state(sc, cfg, opts, named_trajectory(sc, name)), "uniform")


def load_init_plan(scenario: Scenario, init_plan: Plan | str | Path) -> Plan:
    """A start plan (a :class:`Plan` or a ``coisac-plan/1`` file), checked against the scenario's sizes."""
    plan = init_plan if isinstance(init_plan, Plan) else read_plan(init_plan)
    sc, ps = scenario, plan.scenario
    sizes = ("num_slots", "num_uavs", "num_bs", "num_beams")
    for name in sizes:
        if getattr(ps, name) != getattr(sc, name):
            raise InputError(f"init_plan: {name} is {getattr(ps, name)}, the scenario has {getattr(sc, name)}")
    return plan


def _plan_state(sc: Scenario, cfg: SchemeConfig, opts: AOOptions, plan: Plan) -> tuple[_State, bool, float, str]:
    """A start from a plan: its own trajectory, powers and delta when they are feasible for this
    scenario and scheme, else its trajectory with the usual initialization."""
    compatible = cfg.optimize_comm and cfg.optimize_sensing and not cfg.uniform_delta and not cfg.best_server
    traj = np.array(plan.trajectory, dtype=float)
    if compatible:
        eta_s = flat_beams(plan.sensing_power, sc).copy()
        ev = evaluate(sc, traj, plan.delta, plan.comm_power, eta_s)
        if ev.feasible and ev.radar_mi >= sc.mi_min_bits:
            return _State(traj, plan.delta.copy(), plan.comm_power.copy(), eta_s), True, ev.radar_mi, "plan"
    state, ok, mi = _initial_state(sc, cfg, opts, traj)
    return state, ok, mi, "plan trajectory"


def _sensing_allocator_candidate(sc: Scenario, state: _State) -> np.ndarray:
    """Per slot, the better (by the slot's MI) of the current sensing powers and the env's water-filling."""
    coef = sensing_coefficients(state.traj, sc)
    eta_a = optimize_sensing_power(coef, state.delta, sc)[0]
    mi_cur = slot_mi(sensing_sinr(coef, state.eta_s), state.delta)
    mi_a = slot_mi(sensing_sinr(coef, eta_a), state.delta)
    return np.where((mi_a > mi_cur)[:, None, None], eta_a, state.eta_s)


def _rescheduler(sc: Scenario, cfg: SchemeConfig, opts: AOOptions) -> Reschedule:
    """The scheme's re-allocation of a trajectory candidate (Algorithm 1's acceptance, docs departure 12):
    :func:`optimizer.reallocate.scheme_reallocation` (or the scheme's own rule), aiming at
    R_min (1 + mi_margin) so that it restores the MI the q-step spent."""
    target = sc.mi_min_bits * (1 + opts.mi_margin)

    def run(q, eta_c, delta, eta_s, fast):
        d, eta_c, eta_s, _ = scheme_reallocation(sc, cfg, q, eta_c, delta, eta_s, target, fast, opts.sensing_time)
        return d, eta_c, eta_s

    return run


def _mi_pricer(sc: Scenario, cfg: SchemeConfig) -> MIPrice:
    """The schedule's multiplier of the MI budget at a plan, from its slots' optimality conditions.

    At the sensing-time block's optimum every slot with 0 < delta[n] < 1 satisfies
    r_n = lam MI_n'(delta[n]) (r_n the slot's rate coefficient, MI_n(d) the slot's MI with its
    sensing powers re-chosen for d: :class:`optimizer.blocks.sensing_time.SlotMI`; for
    uniform-power the uniform powers P^s / d). So lam = sum r_n / sum MI_n'(delta[n]) over
    those slots (one delta for all slots: all of them), MI_n' by central differences (one
    batched call). 0 when no slot is interior.
    """
    h = 1e-3

    def price(q, eta_c, delta, eta_s) -> float:
        delta = np.asarray(delta, dtype=float)
        inner = (delta > h) & (delta < 1.0 - h)
        if not inner.any():
            return 0.0
        both = np.stack([delta + h, delta - h])
        if cfg.optimize_sensing:
            mi, _ = SlotMI(sc, q, eta_s)(both, powers=False)
        else:
            coef = sensing_coefficients(q, sc)
            mi = np.stack([slot_mi(sensing_sinr(coef, uniform_power_sensing(sc, d)), d) for d in both])
        slope = (mi[0] - mi[1]) / (2 * h)
        r = rate_coefficients(sc, q, eta_c)
        den = float(slope[inner].sum())
        return float(r[inner].sum()) / den if den > 0 else 0.0

    return price


#: blocks that call a conic solver (a run where none of them ever succeeds ends ``no_progress``)
SOLVER_BLOCKS = ("comm_power", "sensing_power", "trajectory")


def _solver_succeeded(name: str, res: BlockResult) -> bool:
    """True when a solver-backed block's call produced at least one usable solver point."""
    if name == "trajectory":
        return res.ok  # the trajectory block's ok: some q-step solve was usable
    return usable(res.status) or res.iterations > 1


def run_ao(
    scenario: Scenario,
    cfg: SchemeConfig,
    options: AOOptions | None = None,
    progress: Callable[[IterationRecord], None] | None = None,
    init_plan: Plan | str | Path | None = None,
) -> Result:
    """Run one scheme's alternating optimization from every start; return the best.

    The starts are the named trajectories of :attr:`AOOptions.init` (see :func:`start_names`)
    and, for schemes that optimize the trajectory, ``init_plan`` (its trajectory, and its
    powers and delta when they are feasible). Each start runs the whole loop with its own
    ``max_iter`` and its own monotone acceptance; the feasible result with the largest sum
    rate wins (ties: the earlier start).

    Args:
        scenario: the system (its ``mi_min_bits`` is the budget).
        cfg: the scheme configuration.
        options: :class:`AOOptions` (with ``plan_model="average"`` the evaluations, the
            acceptance and the plan's metrics are the average model's).
        progress: called with each :class:`IterationRecord` as it completes (every start).
        init_plan: an extra start: a :class:`coisac_env.plan.Plan` or a plan file.

    Returns:
        A :class:`Result` (``start``, ``starts`` and ``start_histories`` say which start won
        and how each ended).
    """
    t0 = time.perf_counter()
    sc = scenario
    opts = options or AOOptions()
    starts: list[tuple[str, Callable[[], tuple[_State, bool, float, str]]]] = []
    for name in start_names(cfg, opts, allow_empty=init_plan is not None):
        starts.append((name, lambda name=name: _named_state(sc, cfg, opts, name)))
    skipped = []
    if init_plan is not None:
        plan0 = load_init_plan(sc, init_plan)
        if cfg.optimize_trajectory:
            starts.append(("init_plan", lambda: _plan_state(sc, cfg, opts, plan0)))
        else:
            skipped.append({"name": "init_plan", "status": "skipped", "objective": None, "radar_mi": None,
                            "iterations": 0, "time_s": 0.0, "init": "fixed trajectory scheme"})  # fmt: skip
    results: list[tuple[str, Result]] = []
    summary: list[dict[str, Any]] = []
    for name, make in starts:
        with planning_channel(sc.channel if opts.plan_model == "average" else None):  # nominal: no scope
            res = _run_start(sc, cfg, opts, make, progress, name)
        results.append((name, res))
        summary.append(
            {
                "name": name,
                "status": res.status,
                "objective": None if res.plan is None else float(res.evaluation.sum_rate),
                "radar_mi": float(res.best_mi),
                "iterations": len(res.history) - 1,
                "time_s": res.time_s,
                "init": res.history[0].blocks["init"].get("from", ""),
            }
        )
    summary += skipped
    feasible = [(n, r) for n, r in results if r.plan is not None]
    if feasible:
        name, best = max(feasible, key=lambda nr: nr[1].evaluation.sum_rate)  # max keeps the first of ties
    else:
        name, best = max(results, key=lambda nr: nr[1].best_mi)
    wall = time.perf_counter() - t0
    plan = best.plan
    if plan is not None:
        info = {"optimizer": {"status": best.status, "iterations": len(best.history) - 1, "time_s": wall,
                              "start": name, "starts": summary}}  # fmt: skip
        plan = Plan(sc, plan.trajectory, plan.delta, plan.comm_power, plan.sensing_power, cfg.name, plan.metrics, info)
    return Result(
        plan, best.status, best.history, cfg.name, wall, best.evaluation,
        max(r.best_mi for _, r in results) if plan is None else best.best_mi,
        name, summary, {n: r.history for n, r in results},
    )  # fmt: skip


def _run_start(
    sc: Scenario,
    cfg: SchemeConfig,
    opts: AOOptions,
    make: Callable[[], tuple[_State, bool, float, str]],
    progress: Callable[[IterationRecord], None] | None,
    start: str,
) -> Result:
    """The alternating loop from one start (its Result has no start bookkeeping)."""
    t0 = time.perf_counter()
    target = sc.mi_min_bits * (1 + opts.mi_margin)
    state, ok, mi0, how = make()
    state.ev = evaluate(sc, state.traj, state.delta, state.eta_c, state.eta_s)
    ok = ok and state.ev.feasible
    init_info = {"init": {"status": "ok" if ok else "infeasible", "time_s": time.perf_counter() - t0,
                          "accepted": ok, "start": start, "from": how}}  # fmt: skip
    history = [IterationRecord(0, state.ev.sum_rate, state.ev.radar_mi, init_info)]
    if progress:
        progress(history[0])
    if not ok:
        return Result(
            None, "infeasible", history, cfg.name, time.perf_counter() - t0, state.ev, max(mi0, state.ev.radar_mi)
        )

    comm_block = CommPowerBlock(sc, allocator_start=opts.allocator_start) if cfg.optimize_comm else None
    psi = opts.trajectory.psi0_m or sc.max_step_m
    reschedule = _rescheduler(sc, cfg, opts)
    mi_price = _mi_pricer(sc, cfg) if opts.trajectory.mi_price else None
    status = "max_iter"
    solver_calls = solver_successes = 0
    stalled = 0

    def consider(name: str, cand: _State, res: BlockResult, blocks: dict) -> None:
        nonlocal solver_calls, solver_successes
        ev = evaluate(sc, cand.traj, cand.delta, cand.eta_c, cand.eta_s)
        accepted = res.ok and ev.feasible and ev.radar_mi >= sc.mi_min_bits and ev.sum_rate >= state.ev.sum_rate
        if accepted:
            state.traj, state.delta, state.eta_c, state.eta_s, state.ev = (
                cand.traj, cand.delta, cand.eta_c, cand.eta_s, ev,
            )  # fmt: skip
        blocks[name] = _info(res, accepted)
        if name in SOLVER_BLOCKS:
            solver_calls += 1
            solver_successes += _solver_succeeded(name, res)

    for it in range(1, opts.max_iter + 1):
        start_rate = state.ev.sum_rate
        blocks: dict[str, dict[str, Any]] = {}
        if comm_block is not None:
            mask = best_server_mask(channel_gains(state.traj, sc)) if cfg.best_server else None
            eta_c, res = comm_block.solve(state.traj, state.delta, state.eta_c, mask)
            consider("comm_power", _State(state.traj, state.delta, eta_c, state.eta_s), res, blocks)
        if cfg.optimize_sensing:
            if opts.allocator_start:
                t1 = time.perf_counter()
                eta_s = _sensing_allocator_candidate(sc, state)
                res = BlockResult("closed_form", float("nan"), time.perf_counter() - t1, 1, "water-filling", True)
                consider("sensing_init", _State(state.traj, state.delta, state.eta_c, eta_s), res, blocks)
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
            if opts.sensing_time:
                delta, eta_s, res = solve_sensing_time(
                    sc, state.traj, state.eta_c, state.eta_s, target, uniform=cfg.uniform_delta
                )
                consider("sensing_time", _State(state.traj, delta, state.eta_c, eta_s), res, blocks)
        delta, res = solve_delta(sc, state.traj, state.eta_c, state.eta_s, target, uniform=cfg.uniform_delta)
        eta_s = state.eta_s if cfg.optimize_sensing else uniform_power_sensing(sc, delta)
        consider("time_division", _State(state.traj, delta, state.eta_c, eta_s), res, blocks)
        if cfg.optimize_trajectory:
            step = trajectory_block(
                sc, state.traj, state.delta, state.eta_c, state.eta_s, psi=min(2 * psi, sc.max_step_m),
                options=opts.trajectory, reschedule=reschedule, mi_price=mi_price,
            )  # fmt: skip
            psi = step.psi
            consider("trajectory", _State(step.traj, step.delta, step.eta_c, step.eta_s), step.result, blocks)
            info = blocks["trajectory"]
            info["accepted"] = bool(info["accepted"] and step.moved_m)  # a kept trajectory is no move
            info.update(moved_m=step.moved_m, candidates=step.candidates)
        rec = IterationRecord(it, state.ev.sum_rate, state.ev.radar_mi, blocks)
        history.append(rec)
        if progress:
            progress(rec)
        if state.ev.sum_rate - start_rate <= opts.tol * max(abs(start_rate), 1e-12):
            stalled += 1
            if stalled >= opts.patience:
                status = "converged"
                break
        else:
            stalled = 0
    if solver_calls and not solver_successes:
        status = "no_progress"
    plan = Plan(sc, state.traj, state.delta, state.eta_c, state.eta_s, scheme=cfg.name).with_metrics()
    return Result(plan, status, history, cfg.name, time.perf_counter() - t0, state.ev, state.ev.radar_mi)
