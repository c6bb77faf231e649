"""MAPPO: a shared actor on local observations, a centralized critic on the global state.

The actor is :mod:`agents.ippo`'s (one policy for every UAV, its local observation plus a
one-hot agent id, a delta vote per UAV with the default ``scheduler="vote"``). The critic
reads the PettingZoo env's global ``state()`` (:meth:`coisac_env.parallel_env.CoISACParallelEnv.state`,
CoISAC-v0's observation: every UAV's position, end point, reach ratio and last rate, the BSs,
the slot, the MI still missing and the last delta) and nothing else. Because every UAV gets
the same team reward, one value V(s) serves all agents, which is what centralized training
with decentralized execution asks for (Yu et al., "The Surprising Effectiveness of PPO in
Cooperative Multi-Agent Games", 2022).

How it is built on SB3's PPO (so the clipped objective, GAE, rollouts, checkpoints and
resume are SB3's own, unchanged):

* :class:`CentralStateVecEnv` gives every VecEnv slot (UAV k of game g) the input
  ``[local observation (2K + 2M + 7) | one-hot id (K) | global state (6K + 2M + 3)]``.
* :class:`CentralCriticPolicy` is an ``ActorCriticPolicy`` whose MLP extractor
  (:class:`SplitMlpExtractor`) feeds the first ``actor_dim = 3K + 2M + 7`` columns to the
  actor's layers and the remaining ones to the critic's: the actor cannot see the state and
  the critic cannot see the local part (both tested by perturbation and by gradients).

At execution (:class:`MAPPOPolicy`) each UAV acts on its own observation (+ id); the state
columns are filled from ``env.state()`` only because the network's input has them, and
changing them does not change any action.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np
import torch
from gymnasium import spaces
from stable_baselines3.common.policies import ActorCriticPolicy
from torch import nn

from agents.ippo import SharedPolicy
from coisac_env.errors import InputError
from coisac_env.scenario import Scenario
from coisac_env.vec import SharedUAVVecEnv

__all__ = [
    "CentralCriticPolicy",
    "CentralStateVecEnv",
    "MAPPOPolicy",
    "SplitMlpExtractor",
    "actor_dim",
    "make_mappo",
    "make_mappo_vec_env",
    "mappo_spaces",
]


def actor_dim(scenario: Scenario) -> int:
    """The actor's input size: the local observation (2K + 2M + 7) plus the one-hot id (K)."""
    return 3 * scenario.num_uavs + 2 * scenario.num_bs + 7


def mappo_spaces(scenario: Scenario, vote: bool = True) -> tuple[spaces.Box, spaces.Box]:
    """(input space, action space) of the MAPPO network on ``scenario``: the input is
    ``[local | id | state]`` (size 9K + 4M + 10), the action ``(vx, vy[, vote])``."""
    from coisac_env.gym_env import ObservationLayout
    from coisac_env.parallel_env import local_observation_space

    k = scenario.num_uavs
    base = local_observation_space(scenario)
    layout = ObservationLayout(scenario)
    low = np.concatenate([base.low, np.zeros(k, dtype=np.float32), layout.low])
    high = np.concatenate([base.high, np.ones(k, dtype=np.float32), layout.high])
    return spaces.Box(low, high, dtype=np.float32), spaces.Box(-1.0, 1.0, (3 if vote else 2,), np.float32)


class CentralStateVecEnv(SharedUAVVecEnv):
    """:class:`~coisac_env.vec.SharedUAVVecEnv` with the global state appended to every slot's input.

    Slot g * K + k (UAV k of game g) observes ``[local_k | one-hot k | state_g]``, where
    ``state_g`` is game g's CoISAC-v0 observation (the PettingZoo env's ``state()``); actions,
    rewards, delta and auto-reset are the parent's.
    """

    def __init__(self, n_games: int = 1, scheduler: Any = "vote", **kwargs: Any) -> None:
        super().__init__(n_games, scheduler=scheduler, **kwargs)
        self.observation_space = mappo_spaces(self.sim.scenario, vote=scheduler == "vote")[0]

    def _obs(self) -> np.ndarray:
        local = super()._obs().reshape(self.n_games, self.k, -1)
        state = self.layout.build(self.sim)  # (G, S)
        state = np.broadcast_to(state[:, None, :], (self.n_games, self.k, state.shape[-1]))
        return np.concatenate([local, state], axis=-1).reshape(self.num_envs, -1)


def make_mappo_vec_env(scenario: Scenario, n_games: int, seed: int = 0, **env_kwargs: Any):
    """The MAPPO training VecEnv (``n_games * K`` slots), seeded, with episode statistics."""
    from stable_baselines3.common.vec_env import VecMonitor

    env = CentralStateVecEnv(n_games, scenario=scenario, **env_kwargs)
    env.seed(seed)
    return VecMonitor(env)


def _mlp(sizes: list[int], in_dim: int, activation: type[nn.Module]) -> tuple[nn.Sequential, int]:
    layers: list[nn.Module] = []
    last = in_dim
    for size in sizes:
        layers += [nn.Linear(last, size), activation()]
        last = size
    return nn.Sequential(*layers), last


class SplitMlpExtractor(nn.Module):
    """SB3's ``MlpExtractor`` with the input split: columns ``[:actor_dim]`` to the actor's
    layers, ``[actor_dim:]`` to the critic's.

    Args:
        feature_dim: the whole input's size (actor part + state).
        actor_dim: the actor part's size.
        net_arch: ``{"pi": [...], "vf": [...]}`` or one list for both.
        activation_fn: the hidden layers' activation class.

    ``forward(features (B, feature_dim)) -> (latent_pi (B, pi[-1]), latent_vf (B, vf[-1]))``.
    """

    def __init__(self, feature_dim: int, actor_dim: int, net_arch: Any, activation_fn: type[nn.Module]) -> None:
        super().__init__()
        if not 0 < actor_dim < feature_dim:
            raise InputError(f"actor_dim: expected 0 < actor_dim < {feature_dim}, got {actor_dim!r}")
        pi, vf = (net_arch["pi"], net_arch["vf"]) if isinstance(net_arch, dict) else (net_arch, net_arch)
        self.actor_dim = actor_dim
        self.policy_net, self.latent_dim_pi = _mlp(list(pi), actor_dim, activation_fn)
        self.value_net, self.latent_dim_vf = _mlp(list(vf), feature_dim - actor_dim, activation_fn)

    def forward(self, features: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        return self.forward_actor(features), self.forward_critic(features)

    def forward_actor(self, features: torch.Tensor) -> torch.Tensor:
        return self.policy_net(features[..., : self.actor_dim])

    def forward_critic(self, features: torch.Tensor) -> torch.Tensor:
        return self.value_net(features[..., self.actor_dim :])


class CentralCriticPolicy(ActorCriticPolicy):
    """SB3 ``ActorCriticPolicy`` with a centralized critic (see the module docstring).

    Args:
        observation_space: ``[local | id | state]`` (:func:`mappo_spaces`).
        action_space, lr_schedule: as ``ActorCriticPolicy``.
        actor_dim: size of the ``[local | id]`` part (:func:`actor_dim`).
        **kwargs: ``ActorCriticPolicy``'s (``net_arch``, ``activation_fn``, ``log_std_init``,
            ``ortho_init``); the features extractor is the plain flatten, shared.
    """

    def __init__(self, observation_space, action_space, lr_schedule, actor_dim: int = 0, **kwargs: Any) -> None:
        self.actor_dim = int(actor_dim)
        super().__init__(observation_space, action_space, lr_schedule, **kwargs)

    def _build_mlp_extractor(self) -> None:
        self.mlp_extractor = SplitMlpExtractor(self.features_dim, self.actor_dim, self.net_arch, self.activation_fn)

    def _get_constructor_parameters(self) -> dict[str, Any]:
        return {**super()._get_constructor_parameters(), "actor_dim": self.actor_dim}


def make_mappo(env: Any, scenario: Scenario, seed: int | None = None, tensorboard_log: str | Path | None = None,
               verbose: int = 0, **overrides: Any):  # fmt: skip
    """A fresh SB3 PPO with :class:`CentralCriticPolicy` on ``env`` (a :class:`CentralStateVecEnv`),
    with :data:`agents.ppo.PPO_HYPERPARAMETERS` plus ``overrides``."""
    from stable_baselines3 import PPO

    from agents.ppo import _sb3_kwargs, hyperparameters

    if tensorboard_log is not None:
        try:
            import tensorboard  # noqa: F401
        except ImportError:
            tensorboard_log = None
    kw = _sb3_kwargs(hyperparameters(**overrides))
    kw["policy_kwargs"] = {**kw["policy_kwargs"], "actor_dim": actor_dim(scenario)}
    return PPO(
        CentralCriticPolicy, env, seed=seed, verbose=verbose, device="cpu",
        tensorboard_log=None if tensorboard_log is None else str(tensorboard_log), **kw,
    )  # fmt: skip


class MAPPOPolicy(SharedPolicy):
    """A trained MAPPO model as a policy over the PettingZoo env (decentralized execution:
    each UAV's action depends on its own observation and id only)."""

    with_state = True

    def __init__(self, model: Any, name: str = "mappo", learned: Any = None) -> None:
        super().__init__(model, name=name, learned=learned)
