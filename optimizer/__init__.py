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
from coisac_env.plan import Plan
from coisac_env.scenario import Scenario
from optimizer.ao import AOOptions, IterationRecord, Result, load_init_plan, run_ao, start_names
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
            search of :mod:`optimizer.search` seeded with its plan (and offered bs-visit,
            straight and ``init_plan``'s trajectory re-allocated), then AO-SCA from the search's
            plan if it is better: never below ``none`` (``full`` runs the ``fast`` search
            first, so never below ``fast``). Schemes with a fixed trajectory (``static``)
            always run ``none``. ``Result.search`` records the stages.
        search_log: optional callback receiving each search stage's record.
        **options: fields of :class:`AOOptions` (``max_iter``, ``tol``, ``mi_margin``,
            ``sensing_objective``, ``max_beams``, ``init``, ``allocator_start``) and of
            :class:`TrajectoryOptions` (``max_outer``, ``max_inner``, ``psi0_m``, ...).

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
    with serial_kernels():  # many mid-size batches: threads lose here (see _kernel_calls.serial)
        if search == "none" or not cfg.optimize_trajectory:
            return run_ao(scenario, cfg, AOOptions(**ao, trajectory=tr), progress, init_plan=init_plan)
        return _solve_with_search(scenario, cfg, search, ao, tr, progress, init_plan, search_log)


def _solve_with_search(scenario, cfg, level, ao, tr, progress, init_plan, search_log) -> Result:
    """AO-SCA alone (the ``none`` result); the global search from its own starts; AO-SCA from the
    search's plan; the better of the two AO-SCA results. So the result is never below
    ``search="none"``, and ``full`` (the ``fast`` search, then the ``full`` stages from its
    plan) never below ``fast``. The search is not seeded with AO-SCA's plan: from there it stays
    in AO-SCA's basin (paper-2: 1523 seeded, 1540 unseeded)."""
    import time

    from optimizer.search import allocation_plan

    t0 = time.perf_counter()
    if init_plan is not None:  # read (and checked) once: AO-SCA and the search both start from it
        init_plan = load_init_plan(scenario, init_plan)
    extra = [] if init_plan is None else [init_plan.trajectory]
    pool = _search_pool()
    if pool is None:
        base = run_ao(scenario, cfg, AOOptions(**ao, trajectory=tr), progress, init_plan=init_plan)
        seed, stages = _search_levels(scenario, cfg, level, extra, search_log)
    else:  # the search in a forked process while AO-SCA runs here: one core each
        with pool:
            # by name: the forked child has the registry, and a scheme's own rule need not pickle
            job = pool.submit(_search_levels, scenario, cfg.name, level, extra, None)
            base = run_ao(scenario, cfg, AOOptions(**ao, trajectory=tr), progress, init_plan=init_plan)
            seed, stages = job.result()
        for rec in stages if search_log else ():
            search_log(rec)
    record = {"level": level, "sum_rate": None if seed is None else seed.sum_rate, "stages": stages,
              "time_s": sum(st["time_s"] for st in stages), "ao_time_s": base.time_s,
              "ao_sum_rate": None if base.plan is None else base.evaluation.sum_rate}  # fmt: skip
    res = base
    base_rate = base.evaluation.sum_rate if base.plan is not None else float("-inf")
    if seed is not None:
        plan = allocation_plan(scenario, seed, cfg.name)
        polish = run_ao(scenario, cfg, AOOptions(**{**ao, "init": ()}, trajectory=tr), progress, init_plan=plan)
        if polish.plan is not None and polish.evaluation.sum_rate > base_rate:
            rename = {"init_plan": "search"}
            for st in polish.starts:
                st["name"] = rename.get(st["name"], st["name"])
            polish.starts = [*base.starts, *polish.starts]
            polish.start = rename.get(polish.start, polish.start)
            polish.start_histories = {**base.start_histories,
                                      **{rename.get(k, k): v for k, v in polish.start_histories.items()}}  # fmt: skip
            res = polish
    res.search = record
    res.time_s = time.perf_counter() - t0
    if res.plan is not None:
        res.plan.extra.setdefault("optimizer", {}).update(
            {"search": level, "search_sum_rate": record["sum_rate"], "time_s": res.time_s,
             "start": res.start, "starts": res.starts}
        )  # fmt: skip
    return res


def _search_levels(scenario, cfg, level, extra, search_log):
    """The search of one level for scheme ``cfg``, a config or a registered name (``full``: the
    ``fast`` search, then the ``full`` stages from its plan): (best allocation or None, stage
    records)."""
    import dataclasses
    import time

    from optimizer.search import SearchOptions
    from optimizer.search import search as run_search

    cfg = SCHEMES[cfg] if isinstance(cfg, str) else cfg
    t0 = time.perf_counter()
    seed, stages, found = None, [], None
    for lv in ("fast",) if level == "fast" else ("fast", "full"):
        opts = SearchOptions.level(lv)
        left = opts.time_limit_s - (time.perf_counter() - t0)
        opts = dataclasses.replace(opts, time_limit_s=max(left, 0.0))
        found = run_search(scenario, cfg, opts, log=search_log, starts=extra if found is None else (), seed=seed)
        stages += [{**st, "level": lv} for st in found.stages]
        seed = found.allocation or seed
    return seed, stages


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
