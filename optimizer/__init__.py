"""The paper's AO-SCA algorithm and its benchmark schemes (cvxpy + Clarabel): the oracle.

>>> from optimizer import solve                                  # doctest: +SKIP
>>> res = solve(get_scenario("paper-1"), scheme="proposed")        # doctest: +SKIP
>>> res.status, res.plan.metrics["sum_rate"], res.plan_dict["format"]   # doctest: +SKIP

``solve`` returns a :class:`Result`: ``.plan`` is a :class:`coisac_env.plan.Plan` (with
metrics) or None when the MI budget is infeasible, ``.plan_dict`` its ``coisac-plan/1`` dict,
``.history`` the per-iteration records, ``.status`` ``converged`` / ``max_iter`` / ``infeasible``.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable
from pathlib import Path
from typing import Any

from coisac_env.errors import InputError
from coisac_env.plan import Plan
from coisac_env.scenario import Scenario
from optimizer.ao import AOOptions, IterationRecord, Result, run_ao
from optimizer.blocks.trajectory import TrajectoryOptions
from optimizer.bound import upper_bound
from optimizer.schemes import SCHEMES, SchemeConfig

__all__ = ["solve", "Result", "SCHEMES", "SchemeConfig", "AOOptions", "TrajectoryOptions", "IterationRecord"]
__all__ += ["upper_bound"]


def solve(
    scenario: Scenario,
    scheme: str = "proposed",
    progress: Callable[[IterationRecord], None] | None = None,
    init_plan: Plan | str | Path | None = None,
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
    opts = AOOptions(**ao, trajectory=tr)
    return run_ao(scenario, SCHEMES[scheme], opts, progress, init_plan=init_plan)
