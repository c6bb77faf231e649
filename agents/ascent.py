"""The ``ascent`` heuristic: the one-step rate ascent's flight with the best allocation known for it.

The rule itself (:class:`AscentRule`, :func:`ascent_next`, :func:`ascent_trajectory`, ...) is
:mod:`coisac_env.ascent`; it is re-exported here, where the policies are.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from coisac_env.ascent import (
    PLAIN_RULE,
    SPARE_TARGETS,
    AscentRule,
    ascent_next,
    ascent_trajectory,
    ascent_velocities,
)
from coisac_env.physics.constraints import budget_met
from coisac_env.plan import Plan
from coisac_env.scenario import Scenario

__all__ = [
    "AscentRule",
    "PLAIN_RULE",
    "SPARE_TARGETS",
    "AscentPolicy",
    "ascent_next",
    "ascent_velocities",
    "ascent_trajectory",
]


@dataclass(frozen=True)
class AscentPolicy:
    """The ascent rule's trajectory, flown through the env, with the best allocation known for it.

    The trajectory is flown as greedy's is (:func:`agents.heuristics.simulate_plan`, the smallest
    constant delta meeting the budget, powers from the power model; the env's shields apply).
    With ``schedule="optimal"`` (and the optimized power model) delta and both powers are then
    re-chosen for that trajectory by the optimizer's re-allocation
    (:func:`optimizer.reallocate.reallocate`: the env allocator's comm powers, the sensing-time
    block's delta and water-filled sensing powers), kept only if that plan is feasible and
    better. On the 20 held-out random scenarios of the set policy the schedule is worth about 5
    points of the oracle over the env's latest-safe shield (docs/learning.md).

    With ``portfolio`` (the ``ascent+portfolio`` heuristic) it plans the flight of ``rule`` and
    of each variant of :data:`agents.set_policy.PORTFOLIO` of it, each as above, and keeps the
    best: a feasible plan first, then one meeting the budget, then the highest finite sum rate
    (a NaN or infinite one last), then the earlier rule. On the 20 held-out random scenarios of
    the set policy: 95.3 % of the oracle, none below 90 %, against 93.8 % for the rule alone
    (docs/learning.md, top section).

    Attributes:
        name: label in tables and plan files.
        power: the power model (``"optimized"`` or ``"uniform"``).
        rule: the ascent settings.
        schedule: ``"optimal"`` (re-allocated) or ``"constant"`` (greedy's smallest constant delta).
        portfolio: also the portfolio's variants of ``rule``, the best plan kept.
    """

    name: str = "ascent"
    power: str = "optimized"
    rule: AscentRule = AscentRule()
    schedule: str = "optimal"
    portfolio: bool = False

    def plan(self, scenario: Scenario) -> Plan:
        if self.schedule not in ("optimal", "constant"):
            raise ValueError(f"schedule: expected 'optimal' or 'constant', got {self.schedule!r}")
        if not self.portfolio:
            return self._plan_rule(scenario, self.rule)
        from agents.set_policy import portfolio_rules

        plans = [self._plan_rule(scenario, rule) for rule in portfolio_rules(self.rule, True)]
        evs = [p.evaluate() for p in plans]

        def rank(i: int) -> tuple:  # feasible, the budget met, the rate (not a number: last), the rule
            ev = evs[i]
            rate = ev.sum_rate if math.isfinite(ev.sum_rate) else -math.inf
            return (not ev.feasible, not budget_met(ev.radar_mi, scenario.mi_min_bits), -rate, i)

        return plans[min(range(len(plans)), key=rank)]

    def _plan_rule(self, scenario: Scenario, rule: AscentRule) -> Plan:
        """The plan of one rule's flight (see the class docstring)."""
        from agents.heuristics import _plan

        flown = _plan(scenario, ascent_trajectory(scenario, rule), self.power, self.name)
        if self.schedule == "constant" or self.power != "optimized":
            return flown
        from optimizer.reallocate import reallocate

        alloc = reallocate(scenario, flown.trajectory, flown.comm_power)
        ev = alloc.evaluation
        if not alloc.ok or ev.violations or not ev.sum_rate > flown.evaluate().sum_rate:
            return flown
        return Plan(scenario, alloc.traj, alloc.delta, alloc.comm_power, alloc.sensing_power, self.name)
