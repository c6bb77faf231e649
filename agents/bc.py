"""Behaviour cloning from plans: (observation, action) pairs by replay, then supervised pretraining.

``coisac train --pretrain PLAN.json [PLAN.json ...]`` (:mod:`train.main`) calls both steps
before PPO fine-tunes the network:

1. :func:`demonstrations` replays every ``coisac-plan/1`` file (read by
   :func:`coisac_env.plan.read_plan`: JSON, never unpickled) through the env the algorithm
   learns on, with the run's env options: at slot n the action is the one that moves every
   UAV to the plan's q[n+1] with the plan's delta[n] (:func:`tracking_action`, which is
   :func:`coisac_env.gym_env.controls_to_action` for the plan's feasible moves; zero velocity
   on the last slot, whose motion the env ignores). It records the env's observation before each step (what the
   policy will see when it acts), that action, and the discounted return that followed
   (sum_{t >= n} gamma^{t-n} r_t with the env's rewards). For ``ppo`` a pair is CoISAC-v0's
   (observation, action); for ``ippo`` and ``mappo`` every UAV gives one pair per slot:
   (local observation + one-hot id [+ global state for mappo], (vx, vy, vote)) with
   vote = 2 delta - 1 (the mean vote then gives the plan's delta).

   One replay visits only the plan's own states, and a clone's small errors compound over
   N slots into states it never saw (covariate shift; on paper-1 a clone fitted to 4e-4 mean
   squared error still drifted 64 m from the plan). So ``noisy_replays`` more replays inject
   Gaussian noise (std ``noise``, in units of V_max tau per axis) into the *executed*
   velocities and label every state they visit with the *tracking* action: the velocity
   toward the plan's q[n+1] from where the UAV actually is (scaled back to the unit disc),
   with the plan's delta. This is DART (Laskey et al., "DART: Noise Injection for Robust
   Imitation Learning", CoRL 2017) with the plan as the supervisor.
2. :func:`pretrain` fits the policy's Gaussian mean to the actions and its value head to the
   returns by mean-squared error (Adam, mini-batches), leaving the log standard deviation
   as the hyperparameters set it, so PPO starts from the cloned behaviour with a value
   function that already knows what it is worth.

The powers in the plan are not imitated: the env's inner allocator picks them as always.
With the MI shield the env may raise a slot's delta above the plan's; the recorded action is
still the plan's delta (the shield is part of the env the policy acts in).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from coisac_env.errors import InputError
from coisac_env.plan import Plan, read_plan
from coisac_env.scenario import Scenario

__all__ = ["Demonstrations", "demonstrations", "read_plans", "pretrain", "tracking_action", "NOISY_REPLAYS", "NOISE",
           "EPOCHS", "LEARNING_RATE", "FINETUNE_HYPERPARAMETERS",
           "finetune_hyperparameters", "check_replay_args"]  # fmt: skip

#: Defaults of ``coisac train --pretrain`` (measured on paper-1 R60 against the oracle's plan,
#: docs/learning.md, "Behaviour cloning that holds"): 60 DART replays with velocity noise 0.05 V_max
#: and 1000 epochs at a learning rate of 3e-3 clone the plan to 97.4-98.9 % of its sum rate
#: (8 seeds); with 20 replays at noise 0.2 the clone reached 92-94 %: a wider noise visits
#: states the plan never comes near and spends the network's capacity on them.
NOISY_REPLAYS, NOISE, EPOCHS, LEARNING_RATE = 60, 0.05, 1000, 3e-3

#: PPO hyperparameters of the fine-tuning after ``--pretrain`` (under the run's own ``--hp``):
#: exploration at the DART noise (std e^log_std = NOISE: the states the clone was taught to
#: recover from) and a third of PPO's learning rate. With PPO's own std 0.61 and 3e-4, the first
#: 15,000 env steps threw the clone from 97.4-97.7 % of the oracle to 85.6-87.3 % (paper-1 R60,
#: seeds 0 and 1), and 150,000 steps did not win it back; with these it stayed within 0.5 and
#: 1.3 points of it over 24,000 steps (seeds 0, 1; docs/learning.md, "Behaviour cloning that holds").
FINETUNE_HYPERPARAMETERS: dict[str, Any] = {"learning_rate": 1e-4,
                                            "policy_kwargs": {"log_std_init": round(math.log(NOISE), 3)}}  # fmt: skip


def finetune_hyperparameters(overrides: dict[str, Any]) -> dict[str, Any]:
    """:data:`FINETUNE_HYPERPARAMETERS` with the run's ``overrides`` on top (``policy_kwargs``
    merged key by key; a non-dict ``policy_kwargs`` is passed through for
    :func:`agents.ppo.hyperparameters` to refuse)."""
    pk = overrides.get("policy_kwargs", {})
    tuned = {**FINETUNE_HYPERPARAMETERS, **overrides}
    tuned["policy_kwargs"] = {**FINETUNE_HYPERPARAMETERS["policy_kwargs"], **pk} if isinstance(pk, dict) else pk
    return tuned


@dataclass
class Demonstrations:
    """(observation, action) pairs with the returns that followed.

    Attributes:
        obs: (P, D) float32 policy inputs.
        actions: (P, A) float32 target actions in [-1, 1].
        returns: (P,) float64 discounted returns from each pair's step on (reward units).
        replayed_sum_rate: per plan, the env's episode sum rate of the replay (bits/s/Hz
            summed over slots; the env's own powers, so close to but not the plan's).
        plan_sum_rate: per plan, its own evaluated sum rate.
        max_deviation_m: per plan, the largest distance between the replay's and the plan's
            positions (the env's reachability shield moves a proposal only if the plan
            breaks a speed or reachability limit).
    """

    obs: np.ndarray
    actions: np.ndarray
    returns: np.ndarray
    replayed_sum_rate: list[float] = field(default_factory=list)
    plan_sum_rate: list[float] = field(default_factory=list)
    max_deviation_m: list[float] = field(default_factory=list)


def read_plans(paths: Sequence[str | Path], scenario: Scenario) -> list[Plan]:
    """The plan files, each checked to fit ``scenario`` (same K and M: the network's sizes).

    Raises:
        InputError: no file given, a file :func:`read_plan` refuses, or a plan for another K or M.
    """
    if not paths:
        raise InputError("--pretrain: expected at least one PLAN.json")
    plans = []
    for path in paths:
        plan = read_plan(path)
        sc = plan.scenario
        if (sc.num_uavs, sc.num_bs) != (scenario.num_uavs, scenario.num_bs):
            raise InputError(
                f"--pretrain: {str(path)!r} is a plan for K={sc.num_uavs}, M={sc.num_bs}; the run's scenario has "
                f"K={scenario.num_uavs}, M={scenario.num_bs}"
            )
        plans.append(plan)
    return plans


def _discounted(rewards: Sequence[float], gamma: float) -> np.ndarray:
    out = np.empty(len(rewards))
    acc = 0.0
    for n in range(len(rewards) - 1, -1, -1):
        acc = rewards[n] + gamma * acc
        out[n] = acc
    return out


def tracking_action(plan: Plan, n: int, pos: np.ndarray) -> np.ndarray:
    """(2K + 1,) float32 CoISAC-v0 action at slot n from positions ``pos`` (K, 2) m: each UAV's
    velocity toward the plan's q[n+1] (its own position on the last slot) in units of V_max,
    scaled back to the unit disc when farther than one move; then 2 delta[n] - 1."""
    traj = np.asarray(plan.trajectory, dtype=float)
    step = (traj[min(n + 1, len(traj) - 1)] - pos) / plan.scenario.max_step_m
    if n == len(traj) - 1:
        step = np.zeros_like(step)
    norm = np.linalg.norm(step, axis=-1, keepdims=True)
    step = step / np.maximum(norm, 1.0)
    return np.concatenate([step.ravel(), [2.0 * float(plan.delta[n]) - 1.0]]).astype(np.float32)


def _noisy(action: np.ndarray, k: int, noise: float, rng: np.random.Generator | None) -> np.ndarray:
    """``action`` with N(0, noise) added to its 2K velocity entries (delta untouched), clipped to [-1, 1]."""
    if rng is None or noise == 0:
        return action
    out = action.copy()
    out[: 2 * k] = np.clip(out[: 2 * k] + rng.normal(0.0, noise, 2 * k), -1.0, 1.0)
    return out


def _replay_single(plan: Plan, env_kwargs: dict[str, Any], gamma: float, noise: float = 0.0, rng=None):
    from coisac_env.gym_env import CoISACEnv

    env = CoISACEnv(scenario=plan.scenario, **env_kwargs)
    obs, _ = env.reset(seed=0)
    sc = env.sim.scenario
    xs, acts, rewards, dev = [], [], [], 0.0
    for n in range(sc.num_slots):
        dev = max(dev, float(np.max(np.linalg.norm(env.sim.pos[0] - plan.trajectory[n], axis=-1))))
        action = tracking_action(plan, n, env.sim.pos[0])
        xs.append(obs)
        acts.append(action)
        obs, reward, _, _, _ = env.step(_noisy(action, sc.num_uavs, noise, rng))
        rewards.append(reward)
    return np.stack(xs), np.stack(acts), _discounted(rewards, gamma), float(env.sim.total_rate[0]), dev


def _replay_agents(plan: Plan, env_kwargs: dict[str, Any], gamma: float, with_state: bool, noise: float = 0.0,
                   rng=None):  # fmt: skip
    from agents.ippo import agent_batch
    from coisac_env.parallel_env import CoISACParallelEnv

    kw = dict(env_kwargs)
    scheduler = kw.pop("scheduler", "vote")
    env = CoISACParallelEnv(scenario=plan.scenario, **kw)
    obs, _ = env.reset(seed=0)
    sc = env.sim.scenario
    uavs = [a for a in env.possible_agents if a.startswith("uav_")]
    xs, acts, rewards, dev = [], [], [], 0.0
    for n in range(sc.num_slots):
        dev = max(dev, float(np.max(np.linalg.norm(env.sim.pos[0] - plan.trajectory[n], axis=-1))))
        flat = tracking_action(plan, n, env.sim.pos[0])  # (2K + 1,)
        vel = flat[:-1].reshape(len(uavs), 2)
        if scheduler == "vote":
            per_agent = np.concatenate([vel, np.full((len(uavs), 1), flat[-1])], axis=1)
            sched = flat[-1]
        else:
            per_agent = vel
            sched = 2.0 * float(scheduler) - 1.0
        xs.append(agent_batch(obs, uavs, env.state() if with_state else None))
        acts.append(per_agent)
        executed = _noisy(flat, len(uavs), noise, rng)[:-1].reshape(len(uavs), 2)
        actions = {a: executed[i] for i, a in enumerate(uavs)}
        actions["scheduler"] = np.array([sched], dtype=np.float32)
        obs, rew, _, _, _ = env.step(actions)
        rewards.append(rew[uavs[0]])
    ret = _discounted(rewards, gamma)
    k = len(uavs)
    return np.concatenate(xs), np.concatenate(acts), np.repeat(ret, k), float(env.sim.total_rate[0]), dev


def check_replay_args(noisy_replays: Any, noise: Any, seed: Any) -> None:
    """Raise :class:`InputError` naming the ``--pretrain-*`` option unless ``noisy_replays`` and
    ``seed`` are integers >= 0 and ``noise`` a number in [0, 1] (every cloning replay's check)."""
    for name, value in (("noisy_replays", noisy_replays), ("seed", seed)):
        if isinstance(value, bool) or not isinstance(value, int) or value < 0:
            raise InputError(f"--pretrain-{name.replace('_', '-')}: expected an integer >= 0, got {value!r}")
    ok = isinstance(noise, (int, float)) and not isinstance(noise, bool) and 0.0 <= float(noise) <= 1.0
    if not ok:
        raise InputError(f"--pretrain-noise: expected a number in [0, 1], got {noise!r}")


def demonstrations(plans: Sequence[Plan], algo: str, env_kwargs: dict[str, Any] | None = None,
                   gamma: float = 0.995, noisy_replays: int = 0, noise: float = NOISE,
                   seed: int = 0) -> Demonstrations:  # fmt: skip
    """Replay ``plans`` through ``algo``'s env (see the module docstring).

    Args:
        plans: the plans (each replayed on its own scenario).
        algo: ``ppo``, ``ippo`` or ``mappo``.
        env_kwargs: the run's env options (``vec`` and ``randomize`` are dropped: a plan is
            replayed on its own scenario; ``scheduler`` for the multi-agent algorithms).
        gamma: the discount of the returns (the run's PPO ``gamma``).
        noisy_replays: further replays per plan with noise in the executed velocities, every
            visited state labelled with the tracking action (DART; module docstring).
        noise: the noise's standard deviation per velocity entry (units of V_max).
        seed: seeds the noise.

    Returns:
        The pairs of the clean replays first, then those of the noisy ones (plan by plan);
        the per-plan figures are the clean replay's.
    """
    check_replay_args(noisy_replays, noise, seed)
    kw = {k: v for k, v in dict(env_kwargs or {}).items() if k not in ("vec", "randomize")}
    if algo == "ppo":
        kw.pop("scheduler", None)
    parts = []
    demo = Demonstrations(np.empty(0), np.empty(0), np.empty(0))
    if algo not in ("ppo", "ippo", "mappo"):
        raise InputError(f"algo: expected ppo, ippo or mappo, got {algo!r}")
    rng = np.random.default_rng(seed)

    def replay(plan: Plan, noise_std: float = 0.0, gen=None):
        if algo == "ppo":
            return _replay_single(plan, kw, gamma, noise_std, gen)
        return _replay_agents(plan, kw, gamma, algo == "mappo", noise_std, gen)

    noisy = []
    for plan in plans:
        part = replay(plan)
        parts.append(part[:3])
        demo.replayed_sum_rate.append(part[3])
        demo.plan_sum_rate.append(float(plan.evaluate().sum_rate))
        demo.max_deviation_m.append(part[4])
        noisy += [replay(plan, float(noise), rng)[:3] for _ in range(noisy_replays)]
    parts += noisy
    demo.obs = np.concatenate([p[0] for p in parts]).astype(np.float32)
    demo.actions = np.concatenate([p[1] for p in parts]).astype(np.float32)
    demo.returns = np.concatenate([p[2] for p in parts]).astype(np.float64)
    return demo


def _losses(policy: Any, obs, actions, returns) -> tuple[Any, Any]:
    import torch

    mean = policy.get_distribution(obs).distribution.mean
    values = policy.predict_values(obs).flatten()
    return torch.mean((mean - actions) ** 2), torch.mean((values - returns) ** 2)


def pretrain(policy: Any, demo: Demonstrations, epochs: int = EPOCHS, learning_rate: float = LEARNING_RATE,
             batch_size: int = 256, vf_coef: float = 0.5, seed: int = 0) -> dict[str, float]:  # fmt: skip
    """Fit ``policy`` (an SB3 ``ActorCriticPolicy``) to ``demo`` by supervised regression.

    Loss per mini-batch: mean over pairs and entries of (Gaussian mean - action)^2, plus
    ``vf_coef`` times the mean of (V(obs) - return)^2. ``epochs`` passes over the shuffled
    pairs (the shuffle seeded by ``seed``), Adam with ``learning_rate``.

    Returns:
        ``pairs``, ``epochs``, ``action_mse_before`` / ``_after`` and ``value_mse_before`` /
        ``_after`` (over all pairs).
    """
    import torch

    if isinstance(epochs, bool) or not isinstance(epochs, int) or epochs < 1:
        raise InputError(f"--pretrain-epochs: expected an integer >= 1, got {epochs!r}")
    obs = torch.as_tensor(demo.obs, dtype=torch.float32)
    actions = torch.as_tensor(demo.actions, dtype=torch.float32)
    returns = torch.as_tensor(demo.returns, dtype=torch.float32)
    with torch.no_grad():
        a0, v0 = _losses(policy, obs, actions, returns)
    params = [p for name, p in policy.named_parameters() if name != "log_std"]
    optim = torch.optim.Adam(params, lr=learning_rate)
    gen = torch.Generator().manual_seed(int(seed))
    n = len(obs)
    policy.set_training_mode(True)
    for _ in range(epochs):
        order = torch.randperm(n, generator=gen)
        for start in range(0, n, batch_size):
            idx = order[start : start + batch_size]
            a_loss, v_loss = _losses(policy, obs[idx], actions[idx], returns[idx])
            loss = a_loss + vf_coef * v_loss
            optim.zero_grad()
            loss.backward()
            optim.step()
    policy.set_training_mode(False)
    with torch.no_grad():
        a1, v1 = _losses(policy, obs, actions, returns)
    return {"pairs": n, "epochs": epochs, "action_mse_before": float(a0), "action_mse_after": float(a1),
            "value_mse_before": float(v0), "value_mse_after": float(v1)}  # fmt: skip
