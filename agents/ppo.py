"""PPO for CoISAC-v0 (stable-baselines3 ``MlpPolicy``), with hyperparameters chosen for the task.

Why these values (the defaults of :data:`PPO_HYPERPARAMETERS`):

* ``gamma = 0.995``: the objective is the undiscounted mission sum rate over N = 40 slots and
  the MI budget is judged at the end of the episode; a discount of 0.99 would weigh the last
  slot at 0.99^40 = 0.67 of the first, 0.995 keeps it at 0.82 while still taming the variance.
* ``n_steps = 256`` per env with 8 envs: 2048 samples (51 episodes) per update, enough whole
  episodes for the end-of-mission budget term to show in every batch.
* ``batch_size = 256``, ``n_epochs = 10``, ``learning_rate = 3e-4``, ``clip_range = 0.2``,
  ``gae_lambda = 0.95``: the SB3/continuous-control defaults, which are robust; no annealing so
  that ``--resume`` continues with the same schedule.
* ``ent_coef = 0.0`` and ``log_std_init = -0.5``: actions are bounded motions and a delta;
  a moderately narrow initial Gaussian (std 0.6 in the [-1, 1] action box) explores without
  spending most of its samples on clipped, saturated actions.
* ``net_arch = [128, 128]`` (separate policy and value heads), ``tanh``: the observation is
  small (positions, time, MI so far); two layers of 128 are plenty and fast on a CPU.

Override any of them with ``make_ppo(env, **overrides)`` or ``coisac train --hp key=value``.
"""

from __future__ import annotations

import copy
from pathlib import Path
from typing import Any

import torch

__all__ = ["PPO_HYPERPARAMETERS", "make_ppo", "load_ppo", "SB3Policy", "hyperparameters"]

PPO_HYPERPARAMETERS: dict[str, Any] = {
    "learning_rate": 3e-4,
    "n_steps": 256,
    "batch_size": 256,
    "n_epochs": 10,
    "gamma": 0.995,
    "gae_lambda": 0.95,
    "clip_range": 0.2,
    "ent_coef": 0.0,
    "vf_coef": 0.5,
    "max_grad_norm": 0.5,
    "policy_kwargs": {"net_arch": {"pi": [128, 128], "vf": [128, 128]}, "activation_fn": "tanh", "log_std_init": -0.5},
}

_ACTIVATIONS = {"tanh": torch.nn.Tanh, "relu": torch.nn.ReLU, "elu": torch.nn.ELU}


def hyperparameters(**overrides: Any) -> dict[str, Any]:
    """The defaults with ``overrides`` applied (``policy_kwargs`` merged key by key); JSON-ready."""
    hp = copy.deepcopy(PPO_HYPERPARAMETERS)
    for key, value in overrides.items():
        if key == "policy_kwargs" and isinstance(value, dict):
            hp["policy_kwargs"] = {**hp["policy_kwargs"], **value}
        elif key in hp:
            hp[key] = value
        else:
            raise ValueError(f"unknown PPO hyperparameter {key!r} (known: {', '.join(sorted(hp))})")
    return hp


def _sb3_kwargs(hp: dict[str, Any]) -> dict[str, Any]:
    kw = copy.deepcopy(hp)
    pk = kw["policy_kwargs"]
    if isinstance(pk.get("activation_fn"), str):
        pk["activation_fn"] = _ACTIVATIONS[pk["activation_fn"]]
    return kw


def make_ppo(env: Any, seed: int | None = None, tensorboard_log: str | Path | None = None, verbose: int = 0,
             **overrides: Any):  # fmt: skip
    """A fresh SB3 PPO with :data:`PPO_HYPERPARAMETERS` (plus ``overrides``) on ``env``.

    Args:
        env: a Gymnasium env or an SB3 ``VecEnv`` (the parameter-sharing adapter included).
        seed: seeds SB3's torch, numpy and the env.
        tensorboard_log: folder for TensorBoard logs (ignored when tensorboard is missing).
        verbose: SB3 verbosity.
        **overrides: hyperparameters replacing the defaults.
    """
    from stable_baselines3 import PPO

    if tensorboard_log is not None:
        try:
            import tensorboard  # noqa: F401
        except ImportError:
            tensorboard_log = None
    return PPO(
        "MlpPolicy", env, seed=seed, verbose=verbose, device="cpu",
        tensorboard_log=None if tensorboard_log is None else str(tensorboard_log),
        **_sb3_kwargs(hyperparameters(**overrides)),
    )  # fmt: skip


def load_ppo(path: str | Path, env: Any = None):
    """A saved SB3 PPO model (``model.zip``) on the CPU."""
    from stable_baselines3 import PPO

    return PPO.load(str(path), env=env, device="cpu")


class SB3Policy:
    """A trained SB3 model as a reactive :class:`agents.base.Policy` (deterministic actions).

    Attributes:
        name: label in tables.
        model: the SB3 model (anything with ``predict(obs, deterministic=True)``).
    """

    def __init__(self, model: Any, name: str = "ppo") -> None:
        self.model = model
        self.name = name

    def reset(self, scenario: Any = None) -> None:
        pass

    def act(self, obs: Any) -> Any:
        action, _ = self.model.predict(obs, deterministic=True)
        return action
