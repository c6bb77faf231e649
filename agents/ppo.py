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

Override any of them with ``make_ppo(env, **overrides)`` or ``coisac train --hp key=value``;
:func:`hyperparameters` checks every value (type, range, size limits; see :data:`HP_LIMITS`).
"""

from __future__ import annotations

import copy
import math
from pathlib import Path
from typing import Any

import torch

from coisac_env.errors import InputError

__all__ = ["PPO_HYPERPARAMETERS", "HP_LIMITS", "make_ppo", "load_ppo", "SB3Policy", "hyperparameters"]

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

#: name -> (integer?, low, low excluded?, high): the accepted range of each numeric hyperparameter.
#: The upper limits of the sizes keep a typo from allocating a rollout buffer larger than memory.
HP_LIMITS: dict[str, tuple[bool, float, bool, float]] = {
    "learning_rate": (False, 0.0, True, 1.0),
    "n_steps": (True, 2, False, 100_000),
    "batch_size": (True, 2, False, 1_000_000),
    "n_epochs": (True, 1, False, 1_000),
    "gamma": (False, 0.0, False, 1.0),
    "gae_lambda": (False, 0.0, False, 1.0),
    "clip_range": (False, 0.0, True, 10.0),
    "ent_coef": (False, 0.0, False, 1e3),
    "vf_coef": (False, 0.0, False, 1e3),
    "max_grad_norm": (False, 0.0, True, 1e6),
}
#: policy_kwargs accepted (and how many hidden layers of how many units at most).
POLICY_KWARGS = ("net_arch", "activation_fn", "log_std_init", "ortho_init")
MAX_LAYERS, MAX_UNITS = 8, 4096


def _check_number(name: str, value: Any, integer: bool, low: float, low_open: bool, high: float) -> None:
    ok = isinstance(value, int if integer else (int, float)) and not isinstance(value, bool)
    try:
        ok = ok and math.isfinite(float(value)) and (value > low if low_open else value >= low) and value <= high
    except OverflowError:
        ok = False
    if not ok:
        kind = "an integer" if integer else "a number"
        raise InputError(f"{name}: expected {kind} in {'(' if low_open else '['}{low:g}, {high:g}], got {value!r}")


def _check_layers(name: str, value: Any) -> None:
    ok = isinstance(value, list) and len(value) <= MAX_LAYERS
    ok = ok and all(isinstance(u, int) and not isinstance(u, bool) and 1 <= u <= MAX_UNITS for u in value)
    if not ok:
        raise InputError(f"{name}: expected a list of at most {MAX_LAYERS} layer sizes in [1, {MAX_UNITS}], "
                         f"got {value!r}")  # fmt: skip


def _check_policy_kwargs(pk: Any) -> None:
    if not isinstance(pk, dict):
        raise InputError(f"policy_kwargs: expected an object, got {pk!r}")
    for key, value in pk.items():
        name = f"policy_kwargs.{key}"
        if key not in POLICY_KWARGS:
            raise InputError(f"{name}: unknown (known: {', '.join(POLICY_KWARGS)})")
        if key == "net_arch":
            if isinstance(value, dict):
                if set(value) != {"pi", "vf"}:
                    raise InputError(f"{name}: expected a list or {{'pi': [...], 'vf': [...]}}, got {value!r}")
                for head in ("pi", "vf"):
                    _check_layers(f"{name}.{head}", value[head])
            else:
                _check_layers(name, value)
        elif key == "activation_fn" and value not in _ACTIVATIONS:
            raise InputError(f"{name}: expected one of {', '.join(_ACTIVATIONS)}, got {value!r}")
        elif key == "log_std_init":
            _check_number(name, value, False, -20.0, False, 5.0)
        elif key == "ortho_init" and not isinstance(value, bool):
            raise InputError(f"{name}: expected true or false, got {value!r}")


def hyperparameters(**overrides: Any) -> dict[str, Any]:
    """The defaults with ``overrides`` applied (``policy_kwargs`` merged key by key); JSON-ready.

    Raises:
        InputError: for an unknown name, a value of the wrong type (a string, a bool, a
            fraction for an integer) or out of its range (:data:`HP_LIMITS`), or unknown or
            malformed ``policy_kwargs`` (:data:`POLICY_KWARGS`).
    """
    hp = copy.deepcopy(PPO_HYPERPARAMETERS)
    for key, value in overrides.items():
        if key == "policy_kwargs" and isinstance(value, dict):
            hp["policy_kwargs"] = {**hp["policy_kwargs"], **value}
        elif key in hp:
            hp[key] = value
        else:
            raise InputError(f"unknown PPO hyperparameter {key!r} (known: {', '.join(sorted(hp))})")
    for key, limits in HP_LIMITS.items():
        _check_number(key, hp[key], *limits)
    _check_policy_kwargs(hp["policy_kwargs"])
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
    """A saved SB3 PPO model (``model.zip``) on the CPU, through SB3's own loader.

    Dangerous with files you did not write: SB3's loader unpickles parts of the file, and a
    crafted ``model.zip`` runs code while it loads. :mod:`agents.model_file` loads models
    without that (``--trust-model`` on the command line selects this loader).
    """
    from stable_baselines3 import PPO

    return PPO.load(str(path), env=env, device="cpu")


class SB3Policy:
    """A trained SB3 model as a reactive :class:`agents.base.Policy` (deterministic actions).

    Attributes:
        name: label in tables.
        model: the SB3 model (anything with ``predict(obs, deterministic=True)``).
        learned: what :func:`agents.model_file.load_model` knows of the model (its sizes and
            the K, M it was trained for), or None.
    """

    def __init__(self, model: Any, name: str = "ppo", learned: Any = None) -> None:
        self.model = model
        self.name = name
        self.learned = learned

    def check_scenario(self, scenario: Any) -> None:
        """Raise :class:`~coisac_env.errors.InputError` unless the model fits ``scenario`` (K, M, sizes)."""
        if self.learned is not None:
            self.learned.check_scenario(scenario, self.name)

    def reset(self, scenario: Any = None) -> None:
        if scenario is not None:
            self.check_scenario(scenario)

    def act(self, obs: Any) -> Any:
        action, _ = self.model.predict(obs, deterministic=True)
        return action
