"""What every policy offers: a name, and either actions for the env or a whole plan.

Two kinds of policy are compared by :mod:`eval.compare`:

* **Reactive** policies (PPO, MAPPO) implement :class:`Policy`: ``act(obs) -> action`` for one
  step of the Gymnasium env, and are rolled out slot by slot.
* **Plan** policies (the AO-SCA oracle, the heuristics) implement :class:`PlanPolicy`:
  ``plan(scenario) -> Plan`` decides the whole mission at once. In the env such a policy is
  replayed (its trajectory and delta drive the env's steps, see :mod:`agents.rollout`).

Both end as one :class:`coisac_env.plan.Plan` per episode, so that every policy is scored by
the same evaluator (:meth:`Plan.evaluate`).
"""

from __future__ import annotations

from typing import Any, Protocol, runtime_checkable

from coisac_env.plan import Plan
from coisac_env.scenario import Scenario

__all__ = ["Policy", "PlanPolicy"]


@runtime_checkable
class Policy(Protocol):
    """A reactive policy: one action per env step.

    Attributes:
        name: the policy's label in tables and plan files (``scheme``).
    """

    name: str

    def reset(self, scenario: Scenario) -> None:
        """Called at the start of every episode with the episode's scenario."""

    def act(self, obs: Any) -> Any:
        """The action for observation ``obs`` (deterministic: evaluation, not exploration)."""


@runtime_checkable
class PlanPolicy(Protocol):
    """A policy that decides a whole mission at once.

    Attributes:
        name: the policy's label in tables and plan files (``scheme``).
    """

    name: str

    def plan(self, scenario: Scenario) -> Plan:
        """The plan for ``scenario`` (trajectory, delta and powers; ``scheme`` = ``name``)."""
