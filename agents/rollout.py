"""One episode of any policy in the env, ending as the episode's :class:`~coisac_env.plan.Plan`.

* A reactive policy (``act(obs)``, e.g. :class:`agents.ppo.SB3Policy`) is rolled out slot by
  slot in CoISAC-v0; the decision time is the time spent in ``act``.
* A policy with its own ``run_episode`` (the shared-policy MAPPO, which acts on the
  PettingZoo env) is handed the episode.
* A plan policy (``plan(scenario)``: AO-SCA, the heuristics, plan files) is replayed through
  the env in replay mode ``"full"`` (trajectory, delta and powers from the plan); the
  decision time is the plan's computation (for AO-SCA its solve time, also when cached).

Environment options (``env_kwargs``) are those of :class:`coisac_env.gym_env.CoISACEnv`; a
policy may carry its own (``policy.env_kwargs``, e.g. the MI shield it was trained with),
which the caller's override. ``randomize`` is dropped: the scenario is given.
"""

from __future__ import annotations

import time
from collections.abc import Mapping
from typing import Any

import numpy as np

from coisac_env.plan import Plan
from coisac_env.scenario import Scenario

__all__ = ["run_episode", "replay_plan", "episode_env_kwargs"]


def episode_env_kwargs(policy: Any, env_kwargs: Mapping[str, Any] | None = None) -> dict[str, Any]:
    """The policy's env options updated by the caller's, without ``randomize``."""
    kw = {**dict(getattr(policy, "env_kwargs", {}) or {}), **dict(env_kwargs or {})}
    kw.pop("randomize", None)
    return kw


def replay_plan(plan: Plan, scheme: str | None = None) -> Plan:
    """``plan`` played through CoISAC-v0 in replay mode ``"full"``: the env's episode plan."""
    from coisac_env.gym_env import CoISACEnv

    env = CoISACEnv(scenario=plan.scenario, replay=plan, replay_mode="full")
    env.reset(seed=0)
    zero = np.zeros(env.action_space.shape, dtype=np.float32)
    done = False
    while not done:
        _, _, done, _, _ = env.step(zero)
    out = env.episode_plan(scheme=scheme or plan.scheme)
    return Plan(out.scenario, out.trajectory, out.delta, out.comm_power, out.sensing_power, out.scheme,
                extra={k: v for k, v in plan.extra.items() if k != "episode"})  # fmt: skip


def run_episode(
    policy: Any, scenario: Scenario, episode: int = 0, env_kwargs: Mapping[str, Any] | None = None
) -> tuple[Plan, float]:
    """Play one episode; returns (the episode's plan, decision time in seconds).

    Args:
        policy: a reactive policy, a policy with ``run_episode``, or a plan policy.
        scenario: the episode's scenario.
        episode: seeds the env's reset.
        env_kwargs: env options (see the module docstring).
    """
    kw = episode_env_kwargs(policy, env_kwargs)
    name = getattr(policy, "name", "policy")
    if hasattr(policy, "run_episode"):
        return policy.run_episode(scenario, episode, kw)
    if hasattr(policy, "act"):
        from coisac_env.gym_env import CoISACEnv

        env = CoISACEnv(scenario=scenario, **kw)
        if hasattr(policy, "reset"):
            policy.reset(scenario)
        obs, _ = env.reset(seed=episode)
        spent = 0.0
        done = False
        while not done:
            start = time.perf_counter()
            action = policy.act(obs)
            spent += time.perf_counter() - start
            obs, _, terminated, truncated, _ = env.step(action)
            done = terminated or truncated
        return env.episode_plan(scheme=name), spent
    start = time.perf_counter()
    plan = policy.plan(scenario)
    spent = time.perf_counter() - start
    solve = getattr(policy, "last_solve_time_s", None)
    if solve:
        spent = float(solve)
    return replay_plan(plan, scheme=name), spent
