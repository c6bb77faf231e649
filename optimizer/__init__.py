"""The paper's AO-SCA algorithm and its benchmark schemes (cvxpy + Clarabel): the oracle.

>>> from optimizer import solve                                  # doctest: +SKIP
>>> res = solve(get_scenario("paper-1"), scheme="proposed")        # doctest: +SKIP
>>> res.status, res.plan.metrics["sum_rate"], res.plan_dict["format"]   # doctest: +SKIP

``solve`` returns a :class:`Result`: ``.plan`` is a :class:`coisac_env.plan.Plan` (with
metrics) or None when the MI budget is infeasible, ``.plan_dict`` its ``coisac-plan/1`` dict,
``.history`` the per-iteration records, ``.status`` ``converged`` / ``max_iter`` / ``no_progress``
(every solver call failed) / ``infeasible``; ``.search`` the global search's stages.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable
from pathlib import Path
from typing import Any

from coisac_env._kernel_calls import serial as serial_kernels
from coisac_env.errors import InputError
from coisac_env.physics.channels.expected import planning_channel
from coisac_env.plan import Plan
from coisac_env.scenario import Scenario
from optimizer.ao import PLAN_MODELS, AOOptions, IterationRecord, Result, load_init_plan, run_ao, start_names
from optimizer.blocks.trajectory import TrajectoryOptions
from optimizer.bound import certified_gap, upper_bound
from optimizer.schemes import SCHEMES, SchemeConfig

__all__ = [
    "solve",
    "Result",
    "SCHEMES",
    "SchemeConfig",
    "AOOptions",
    "TrajectoryOptions",
    "IterationRecord",
    "SEARCH_LEVELS",
    "PLAN_MODELS",
    "BUDGET_STEPS",
    "CHANCE_DRAWS",
    "CHANCE_SEED",
    "upper_bound",
    "certified_gap",
]

#: ``search`` levels of :func:`solve`: the paper's AO-SCA alone, or a global search first
SEARCH_LEVELS = ("none", "fast", "full")


def solve(
    scenario: Scenario,
    scheme: str = "proposed",
    progress: Callable[[IterationRecord], None] | None = None,
    init_plan: Plan | str | Path | None = None,
    search: str = "fast",
    search_log: Callable[[dict[str, Any]], None] | None = None,
    budget_margin: float = 0.0,
    mi_confidence: float | None = None,
    **options: Any,
) -> Result:
    """Optimize one scenario with one scheme.

    Args:
        scenario: the system; its ``mi_min_bits`` is the MI budget.
        scheme: one of :data:`SCHEMES` (``proposed``, ``static``, ``uniform-power``,
            ``uniform-time``, ``best-server``).
        progress: optional callback receiving each :class:`IterationRecord` (of every start).
        init_plan: an extra start (a :class:`coisac_env.plan.Plan` or a ``coisac-plan/1``
            file, e.g. a learned policy's episode plan): its trajectory, and its powers and
            delta when they are feasible. Ignored by the static scheme (fixed trajectory).
        search: ``none``: the paper's AO-SCA alone, from the named starts (``init``) and
            ``init_plan``; ``fast`` (default) / ``full``: that, then the global trajectory
            search of :mod:`optimizer.search`, twice: offered bs-visit, straight and
            ``init_plan``'s trajectory re-allocated, and the same plus the one-step rate
            ascent's flight (:data:`SEARCH_START_SETS`); then AO-SCA from each search's plan,
            keeping the best: never below ``none`` (``full`` runs the ``fast`` searches first,
            so never below ``fast``). Schemes with a fixed trajectory (``static``)
            always run ``none``. ``Result.search`` records the stages.
        search_log: optional callback receiving each search stage's record.
        budget_margin: plan for an MI of ``mi_min_bits * (1 + budget_margin)`` (>= 0), so that
            the plan keeps the budget under a random channel (``coisac optimize --mi-margin``).
            Not :attr:`AOOptions.mi_margin`, the delta block's internal aim above the budget.
        mi_confidence: a chance target p in (0, 1) (``coisac optimize --mi-confidence``): the
            budget the loop sees is raised until the plan's MI meets ``mi_min_bits (1 +
            budget_margin)`` in a share >= p of :data:`CHANCE_DRAWS` draws of
            ``scenario.channel`` (seed :data:`CHANCE_SEED`): B' <- B' B_target / q, q the
            draws' (1 - p)-quantile of the MI, at most :data:`BUDGET_STEPS` solves. None: no
            chance target.
        **options: fields of :class:`AOOptions` (``max_iter``, ``tol``, ``mi_margin``,
            ``sensing_objective``, ``max_beams``, ``init``, ``allocator_start``,
            ``plan_model``) and of :class:`TrajectoryOptions` (``max_outer``, ``max_inner``,
            ``psi0_m``, ...).

    ``plan_model="average"`` plans on ``scenario.channel``'s average model
    (:mod:`coisac_env.physics.channels.expected`): the expected power factors of the 3GPP
    model inside every block, and for a Swerling target the **expected** MI as the budget:
    E[MI] (closed form, :func:`~coisac_env.physics.channels.expected.expected_radar_mi`) is
    concave-lower than the MI the blocks see, so the loop is run on a raised budget
    B' = B_target * MI / E[MI] (the ratio at the previous plan), warm-started from it, until
    E[MI] >= B_target (at most :data:`BUDGET_STEPS` solves; the first with ``search``, the
    others ``none`` from the previous plan). With a budget margin or the average model, the
    returned plan's scenario and metrics are the true budget's, on the paper's model (what
    ``coisac evaluate`` prints); ``plan.extra["optimizer"]["planning"]`` and
    ``Result.planning`` hold the planning record (target, budgets tried, the average model's
    sum rate and the expected MI); ``Result.evaluation`` stays the last run's own (the
    planning model's, on its raised budget). Nominal and no margin: exactly the plain oracle.

    Returns:
        A :class:`Result`: the best feasible result over the starts (``Result.start`` names
        it, ``Result.starts`` lists each start's final objective).
    """
    if scheme not in SCHEMES:
        raise InputError(f"scheme: expected one of {', '.join(SCHEMES)}, got {scheme!r}")
    ao_fields = {f.name for f in dataclasses.fields(AOOptions)} - {"trajectory"}
    tr_fields = {f.name for f in dataclasses.fields(TrajectoryOptions)}
    unknown = set(options) - ao_fields - tr_fields
    if unknown:
        raise InputError(f"unknown optimizer option(s): {', '.join(sorted(unknown))}")
    tr = TrajectoryOptions(**{k: v for k, v in options.items() if k in tr_fields})
    ao = {k: v for k, v in options.items() if k in ao_fields}
    if isinstance(ao.get("init"), str):
        ao["init"] = (ao["init"],)
    elif ao.get("init") is not None:
        ao["init"] = tuple(ao["init"])
    if search not in SEARCH_LEVELS:
        raise InputError(f"search: expected one of {', '.join(SEARCH_LEVELS)}, got {search!r}")
    cfg = SCHEMES[scheme]
    start_names(cfg, AOOptions(**ao), allow_empty=True)  # a bad ``init`` fails now, not after the search
    margin = _check_margin(budget_margin)
    confidence = _check_confidence(mi_confidence)
    with serial_kernels():  # many mid-size batches: threads lose here (see _kernel_calls.serial)
        if margin == 0.0 and confidence is None and ao.get("plan_model", "nominal") == "nominal":
            return _solve_once(scenario, cfg, search, ao, tr, progress, init_plan, search_log)
        return _solve_for_budget(scenario, cfg, search, ao, tr, progress, init_plan, search_log, margin, confidence)


def _solve_once(scenario, cfg, search, ao, tr, progress, init_plan, search_log) -> Result:
    """One oracle run: AO-SCA alone, or with the global search."""
    if search == "none" or not cfg.optimize_trajectory:
        return run_ao(scenario, cfg, AOOptions(**ao, trajectory=tr), progress, init_plan=init_plan)
    return _solve_with_search(scenario, cfg, search, ao, tr, progress, init_plan, search_log)


#: most oracle runs of a Swerling average-model or a chance-target plan (each raises the budget the loop sees)
BUDGET_STEPS = 4
#: draws (and their seed) by which a chance target ``mi_confidence`` is judged; not seed 0, the
#: default of ``coisac evaluate --draws`` and ``bench/robustness.py``, so that an evaluation
#: with the defaults is out of sample
CHANCE_DRAWS = 200
CHANCE_SEED = 1
#: a raised budget is set this much above the estimate B * MI / E[MI] (so the fixed point is
#: reached from above rather than approached from below)
BUDGET_STEP_SLACK = 1e-3


def _check_confidence(value: Any) -> float | None:
    if value is None:
        return None
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not (0.0 < value < 1.0):  # nan too
        raise InputError(f"mi_confidence: expected a probability in (0, 1) or None, got {value!r}")
    return float(value)


def _check_margin(value: Any) -> float:
    import math

    if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value) or value < 0:
        raise InputError(f"budget_margin: expected a finite number >= 0, got {value!r}")
    if value > 10:
        raise InputError(f"budget_margin: expected at most 10 (an MI of 11 times the budget), got {value!r}")
    return float(value)


def _solve_for_budget(scenario, cfg, search, ao, tr, progress, init_plan, search_log, margin, confidence) -> Result:
    """The oracle on a raised budget: ``mi_min_bits (1 + margin)``; for the average model of a
    Swerling target the budget that makes the expected MI meet it; with ``confidence`` p the
    budget whose plan meets the target in a share >= p of :data:`CHANCE_DRAWS` draws of
    ``scenario.channel`` (seed :data:`CHANCE_SEED`). See :func:`solve`."""
    import math
    import time
    from dataclasses import asdict

    import numpy as np

    from coisac_env.physics.channels import tgpp_uma_av
    from coisac_env.physics.channels.expected import expected_radar_mi, has_mean_factors
    from coisac_env.physics.constraints import budget_met
    from coisac_env.physics.stochastic import evaluate_draws

    t0 = time.perf_counter()
    average = ao.get("plan_model", "nominal") == "average"
    if average and has_mean_factors(scenario.channel):
        tgpp_uma_av.check_heights(scenario.altitudes)  # the model's range: fail now, not in the search process
    target = scenario.mi_min_bits * (1.0 + margin)
    expected = average and scenario.channel.swerling != 0
    chance = confidence is not None
    judged = scenario.with_overrides(mi_min_bits=target)  # the draws' budget test is against the target
    planned, start, steps, res = target, init_plan, [], None
    for step in range(BUDGET_STEPS if expected or chance else 1):
        sc = scenario.with_overrides(mi_min_bits=planned)
        opts = ao if step == 0 else {**ao, "init": ()}  # later steps: from the previous plan only
        run = _solve_once(sc, cfg, search if step == 0 else "none", opts, tr, progress, start, search_log)
        if run.plan is None:  # the raised budget is out of reach: keep the previous plan, if any
            steps.append({"mi_min_bits": planned, "sum_rate": None, "radar_mi": None, "expected_radar_mi": None})
            res = run if res is None else res
            break
        res, p = run, run.plan
        rec = {"mi_min_bits": planned, "sum_rate": res.evaluation.sum_rate, "radar_mi": res.evaluation.radar_mi,
               "expected_radar_mi": expected_radar_mi(scenario, p.trajectory, p.delta, p.sensing_power)
               if expected else None}  # fmt: skip
        steps.append(rec)
        if chance:
            draws = evaluate_draws(judged, p.trajectory, p.delta, p.comm_power, p.sensing_power, CHANCE_DRAWS,
                                   CHANCE_SEED)  # fmt: skip
            quantile = float(np.quantile(draws.radar_mi, 1.0 - confidence))
            rec.update(budget_met_probability=draws.budget_met_probability, mi_quantile=quantile)
            if draws.budget_met_probability >= confidence or not quantile > 0:
                break
            planned *= target / quantile * (1 + BUDGET_STEP_SLACK)
        elif expected and math.isfinite(got := rec["expected_radar_mi"]) and not budget_met(got, target):
            planned *= target / got * (1 + BUDGET_STEP_SLACK)  # (a NaN or infinite MI: no step to take)
        else:
            break
        start = p
    ran = [i for i, st in enumerate(steps) if st["sum_rate"] is not None]
    plan_step = ran[-1] if ran else len(steps) - 1  # the run whose plan is returned
    last = steps[plan_step]
    if chance:
        met = last.get("budget_met_probability", 0.0) >= confidence
    else:
        reached = last["expected_radar_mi"] if expected else last["radar_mi"]  # the MI the target is for
        met = reached is not None and budget_met(reached, target)
    record = {"plan_model": "average" if average else "nominal", "channel": asdict(scenario.channel),
              "budget_margin": margin, "mi_target_bits": target, "expected_mi": expected,
              "mi_confidence": confidence, "chance_draws": CHANCE_DRAWS if chance else None,
              "chance_seed": CHANCE_SEED if chance else None,
              "target_met": bool(met), "steps": steps, "plan_step": plan_step,
              "time_s": time.perf_counter() - t0}  # fmt: skip
    res.planning = record
    res.time_s = record["time_s"]
    if res.plan is not None:
        p = res.plan
        extra = {**p.extra, "optimizer": {**p.extra.get("optimizer", {}), "planning": record}}
        res.plan = Plan(scenario, p.trajectory, p.delta, p.comm_power, p.sensing_power, p.scheme, {}, extra)
        res.plan = res.plan.with_metrics()
    return res


def _solve_with_search(scenario, cfg, level, ao, tr, progress, init_plan, search_log) -> Result:
    """AO-SCA alone (the ``none`` result); the global search from each start set of
    :data:`SEARCH_START_SETS`; AO-SCA from each search's plan; the best of these AO-SCA results.
    So the result is never below ``search="none"`` nor below AO-SCA from either search, and
    ``full`` (the ``fast`` searches, then the ``full`` stages from the better one) never below
    ``fast``. The search is not seeded with AO-SCA's plan: from there it stays in AO-SCA's basin
    (paper-2: 1523 seeded, 1540 unseeded)."""
    import time

    import numpy as np

    from optimizer.search import allocation_plan

    t0 = time.perf_counter()
    if init_plan is not None:  # read (and checked) once: AO-SCA and the search both start from it
        init_plan = load_init_plan(scenario, init_plan)
    extra = [] if init_plan is None else [init_plan.trajectory]
    channel = scenario.channel if ao.get("plan_model", "nominal") == "average" else None  # None: the paper's
    pool = _search_pool()
    if pool is None:
        base = run_ao(scenario, cfg, AOOptions(**ao, trajectory=tr), progress, init_plan=init_plan)
        seeds, names, stages = _search_levels(scenario, cfg, level, extra, search_log, channel)
    else:  # the search in a forked process while AO-SCA runs here: one core each
        with pool:
            # by name: the forked child has the registry, and a scheme's own rule need not pickle
            job = pool.submit(_search_levels, scenario, cfg.name, level, extra, None, channel)
            base = run_ao(scenario, cfg, AOOptions(**ao, trajectory=tr), progress, init_plan=init_plan)
            seeds, names, stages = job.result()
        for rec in stages if search_log else ():
            search_log(rec)
    valid = [a for a in seeds if a is not None]
    record = {"level": level, "sum_rate": max((a.sum_rate for a in valid), default=None), "stages": stages,
              "searches": [None if a is None else a.sum_rate for a in seeds], "search_names": names,
              "time_s": sum(st["time_s"] for st in stages), "ao_time_s": base.time_s,
              "ao_sum_rate": None if base.plan is None else base.evaluation.sum_rate}  # fmt: skip
    res = base
    best_rate = base.evaluation.sum_rate if base.plan is not None else float("-inf")
    polished, record["polished"] = [], []  # one per search (None: nothing found, or a repeat)
    for seed in seeds:  # AO-SCA from every search's plan: the best of them, never below one alone
        if seed is None or any(seed.sum_rate == o.sum_rate and np.array_equal(seed.traj, o.traj) for o in polished):
            record["polished"].append(None)
            continue
        polished.append(seed)
        with planning_channel(channel):
            plan = allocation_plan(scenario, seed, cfg.name)
        polish = run_ao(scenario, cfg, AOOptions(**{**ao, "init": ()}, trajectory=tr), progress, init_plan=plan)
        record["polished"].append(None if polish.plan is None else polish.evaluation.sum_rate)
        if polish.plan is not None and polish.evaluation.sum_rate > best_rate:
            record["won"] = len(record["polished"]) - 1  # the index into ``searches`` and ``search_names``
            rename = {"init_plan": "search"}
            for st in polish.starts:
                st["name"] = rename.get(st["name"], st["name"])
            polish.starts = [*base.starts, *polish.starts]
            polish.start = rename.get(polish.start, polish.start)
            polish.start_histories = {**base.start_histories,
                                      **{rename.get(k, k): v for k, v in polish.start_histories.items()}}  # fmt: skip
            res, best_rate = polish, polish.evaluation.sum_rate
    res.search = record
    res.time_s = time.perf_counter() - t0
    if res.plan is not None:
        res.plan.extra.setdefault("optimizer", {}).update(
            {"search": level, "search_sum_rate": record["sum_rate"], "time_s": res.time_s,
             "start": res.start, "starts": res.starts}
        )  # fmt: skip
    return res


#: the start sets the ``fast`` search runs from, one search each (see :func:`_search_levels`):
#: its own starts (bs-visit, straight) and the same plus the one-step rate ascent's flight
#: (:func:`coisac_env.ascent.ascent_trajectory`). The search keeps its best start as the
#: incumbent, so one start set can lead it into a better basin and the other into a worse one:
#: on the 20 held-out random scenarios of docs/learning.md the ascent set was -2.6 % to +10.3 %
#: against the first (15 higher), on the paper suite -1.1 % to +2.0 % (paper-1-k4 higher).
SEARCH_START_SETS = ("own", "ascent")


def _search_levels(scenario, cfg, level, extra, search_log, channel=None):
    """The search of one level for scheme ``cfg``, a config or a registered name: ``fast`` from
    each of :data:`SEARCH_START_SETS` (``extra`` in both); ``full``: those, then the ``full``
    stages from the better of them. Returns (the allocations found, one per search, None where
    nothing met the budget; each search's name, its start set or ``"full"``; stage records, each
    with its ``level`` and ``start`` set).
    ``channel``: plan on its average model
    (:func:`~coisac_env.physics.channels.expected.planning_channel`); None: the paper's."""
    import dataclasses
    import time

    from coisac_env.ascent import ascent_trajectory
    from optimizer.search import SearchOptions
    from optimizer.search import search as run_search

    cfg = SCHEMES[cfg] if isinstance(cfg, str) else cfg
    # the flight on the paper's channel, outside the planning scope (the rule's sweeps are nominal)
    flight = ascent_trajectory(scenario) if "ascent" in SEARCH_START_SETS else None
    found, stages, own_s = [], [], 0.0
    with planning_channel(channel):
        for name in SEARCH_START_SETS:
            t0 = time.perf_counter()
            starts = list(extra) if name == "own" else [*extra, flight]
            res = run_search(scenario, cfg, SearchOptions.level("fast"), log=search_log, starts=starts)
            stages += [{**st, "level": "fast", "start": name} for st in res.stages]
            found.append(res.allocation)
            own_s += time.perf_counter() - t0 if name == "own" else 0.0
        valid = [a for a in found if a is not None]
        if level == "full" and valid:  # its time limit counts the first fast search, as with one
            opts = SearchOptions.level("full")
            opts = dataclasses.replace(opts, time_limit_s=max(opts.time_limit_s - own_s, 0.0))
            best = max(valid, key=lambda a: a.sum_rate)
            res = run_search(scenario, cfg, opts, log=search_log, starts=(), seed=best)
            stages += [{**st, "level": "full", "start": "best"} for st in res.stages]
            found.append(res.allocation or best)
    return found, [*SEARCH_START_SETS, "full"][: len(found)], stages


def _search_pool():
    """A one-process pool (fork) for the search beside AO-SCA, or None to run both here.

    Used when the machine has a second core and the ``fork`` start method exists (the child
    inherits the compiled kernels; :mod:`coisac_env._kernel_calls` runs its loops serially,
    as the optimizer does anyway). ``COISAC_SEARCH_PROCESS=0`` turns it off. The numbers do
    not depend on it: the same search, the same AO-SCA.
    """
    import multiprocessing as mp
    import os
    from concurrent.futures import ProcessPoolExecutor

    if os.environ.get("COISAC_SEARCH_PROCESS", "1") == "0" or (os.cpu_count() or 1) < 2:
        return None
    if "fork" not in mp.get_all_start_methods():
        return None
    return ProcessPoolExecutor(max_workers=1, mp_context=mp.get_context("fork"))
