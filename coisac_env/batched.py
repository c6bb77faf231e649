"""Batched VecEnvs over one simulator, without Stable-Baselines3 (no torch import).

These classes keep SB3's ``VecEnv`` contract (below) with their own copy of its base class's
plumbing (:class:`VecEnvCore`: ``step``, ``seed``, ``set_options``, ``reset_infos``,
``_get_indices``), so that stepping them needs neither SB3 nor torch.
:mod:`coisac_env.vec` makes them SB3 ``VecEnv`` subclasses (the same code, with SB3's base
class added) for training; :func:`coisac_env.make_vec` returns the SB3 one when
``stable_baselines3`` is imported (or with ``sb3=True``), else the one of this module.

* :class:`CoISACBatchedEnv` (``coisac_env.make_vec(n_envs, ...)``): ``n_envs`` CoISAC-v0 envs
  stepped by one :class:`~coisac_env.sim.Simulator` with ``n_envs`` rows, i.e. one
  vectorized physics call per step. It gives the same transitions as ``n_envs`` separate
  CoISAC-v0 envs seeded ``seed + i`` (SB3's convention, tested).
* :class:`SharedUAVBatchedEnv`: parameter sharing over the UAV agents of the PettingZoo view,
  for MAPPO-style training with one SB3 policy: every UAV of every game is one VecEnv slot
  (``num_envs = n_games * K``), with its local observation plus a one-hot agent id, and the
  team reward. delta comes from ``scheduler``: ``"vote"`` (default; each UAV's action has a
  third entry, delta = (mean vote + 1) / 2), a constant in [0, 1], or a callable
  ``f(global_obs (n_games, D)) -> delta (n_games,)``.

Actions are checked in ``step_async``, before anything changes: an array of another shape
(never reshaped, even when the total size matches), a non-real dtype (strings, bools,
complex, objects) or a NaN/inf entry raises :class:`~coisac_env.errors.InputError` naming the
env index (and, for the parameter-sharing env, the game and the UAV) and the entry; the
envs go on as if that call had not been made.

Both follow SB3's auto-reset semantics: when an episode ends, the returned observation is
the first of the next episode and ``infos[i]["terminal_observation"]`` holds the last one
(``"TimeLimit.truncated"`` is False: episodes end by termination after N steps).

SB3's ``VecEnv`` contract (as ``DummyVecEnv`` keeps it):

* ``reset_infos[i]`` is env i's reset info after ``reset()`` and after each auto-reset
  (CoISAC-v0's reset info: ``mi_bits``, ``mi_remaining_bits``, ``episode_sum_rate``).
* ``indices``: ``env_method("episode_plan", indices=...)`` (and ``"episode_scenario"``)
  answers for each selected env (its game, for the parameter-sharing env); other methods
  are not per-environment and raise :class:`InputError` rather than running once per index.
  ``get_attr`` gives the shared attribute for every selected env; ``set_attr`` sets a shared
  attribute, so it must select every env (else :class:`InputError`).
* Reset options (``set_options``): none are taken; a non-empty one raises
  :class:`InputError` at the next ``reset()``, before anything changes.
"""

from __future__ import annotations

import warnings
from collections.abc import Callable, Iterable, Sequence
from copy import deepcopy
from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium import spaces

from coisac_env.errors import InputError
from coisac_env.gym_env import (
    SIM_OPTIONS,
    ObservationLayout,
    action_array,
    action_to_controls,
    check_env_options,
    check_reset_options,
    make_simulator,
    resolve_scenario,
    step_rewards,
)
from coisac_env.info import info_rows
from coisac_env.parallel_env import local_observation_space, local_observations
from coisac_env.plan import Plan

__all__ = ["CoISACBatchedEnv", "SharedUAVBatchedEnv", "VecEnvCore"]

_REWARD_KEYS = ("rate_scale", "separation_penalty", "mi_penalty")


class VecEnvCore:
    """The concrete part of SB3's ``VecEnv`` base class (stable_baselines3 2.x,
    ``common/vec_env/base_vec_env.py``), with the same semantics, for envs that must not import
    SB3 (and torch): the attributes ``num_envs``, ``observation_space``, ``action_space``,
    ``reset_infos``, ``render_mode``, ``metadata`` and the seeds and options of the next reset,
    and ``step``, ``seed``, ``set_options``, ``has_attr``, ``unwrapped``,
    ``getattr_depth_check``, ``_get_indices``. Subclasses define ``reset``, ``step_async``,
    ``step_wait``, ``close``, ``get_attr``, ``set_attr``, ``env_method``, ``env_is_wrapped``
    and ``get_images``. No rendering (``render`` warns and returns None, as SB3's does without
    a render mode)."""

    def __init__(self, num_envs: int, observation_space: spaces.Space, action_space: spaces.Space) -> None:
        self.num_envs = num_envs
        self.observation_space = observation_space
        self.action_space = action_space
        self.reset_infos: list[dict[str, Any]] = [{} for _ in range(num_envs)]
        self._seeds: list[int | None] = [None for _ in range(num_envs)]
        self._options: list[dict[str, Any]] = [{} for _ in range(num_envs)]
        self.render_mode = None
        self.metadata = {"render_modes": []}

    def _reset_seeds(self) -> None:
        self._seeds = [None for _ in range(self.num_envs)]

    def _reset_options(self) -> None:
        self._options = [{} for _ in range(self.num_envs)]

    def step(self, actions: np.ndarray):
        """``step_async`` then ``step_wait``: (observations, rewards, dones, infos)."""
        self.step_async(actions)
        return self.step_wait()

    def seed(self, seed: int | None = None) -> Sequence[int | None]:
        """Seeds ``seed + i`` for env i at the next reset (a random ``seed`` when None, from
        numpy's global generator, as SB3 draws it); returns them."""
        if seed is None:
            seed = int(np.random.randint(0, np.iinfo(np.uint32).max, dtype=np.uint32))
        self._seeds = [seed + idx for idx in range(self.num_envs)]
        return self._seeds

    def set_options(self, options: list[dict] | dict | None = None) -> None:
        """Reset options of every env (one dict for all, or one per env) for the next reset."""
        if options is None:
            options = {}
        if isinstance(options, dict):
            self._options = deepcopy([options] * self.num_envs)
        else:
            self._options = deepcopy(options)

    def has_attr(self, attr_name: str) -> bool:
        try:
            self.get_attr(attr_name)
            return True
        except AttributeError:
            return False

    def render(self, mode: str | None = None) -> None:
        warnings.warn("You tried to call render() but no `render_mode` was passed to the env constructor.",
                      stacklevel=2)  # fmt: skip
        return None

    @property
    def unwrapped(self):
        return self

    def getattr_depth_check(self, name: str, already_found: bool) -> str | None:
        if hasattr(self, name) and already_found:
            return f"{type(self).__module__}.{type(self).__name__}"
        return None

    def _get_indices(self, indices) -> Iterable[int]:
        if indices is None:
            indices = range(self.num_envs)
        elif isinstance(indices, int):
            indices = [indices]
        return indices


class _BatchedBase(VecEnvCore):
    """Shared machinery: one simulator of ``n_games`` rows, per-game generators, rewards."""

    def __init__(self, n_games: int, num_envs: int, observation_space, action_space, **kwargs: Any) -> None:
        check_env_options(kwargs)
        if kwargs.get("render_mode") is not None:
            raise InputError(f"render_mode: the VecEnvs do not render, got {kwargs['render_mode']!r}")
        sim_kwargs = {k: kwargs[k] for k in SIM_OPTIONS if k in kwargs}
        sim_kwargs.setdefault("scenario", "paper-1")
        self.sim = make_simulator(n_envs=n_games, **sim_kwargs)
        sc = self.sim.scenario
        rs = kwargs.get("rate_scale")
        self.rate_scale = 1.0 / (10.0 * sc.num_uavs) if rs is None else float(rs)
        self.separation_penalty = float(kwargs.get("separation_penalty", 1.0))
        self.mi_penalty = float(kwargs.get("mi_penalty", 50.0))
        self.render_mode = None
        self.n_games = n_games
        self.layout = ObservationLayout(sc)
        self._rngs = [np.random.default_rng() for _ in range(n_games)]
        self._actions: np.ndarray | None = None
        super().__init__(num_envs, observation_space(sc, self.layout), action_space(sc))

    def _game_seeds(self) -> list[int | None]:
        raise NotImplementedError

    #: Methods ``env_method`` answers per environment: name -> f(self, game, *args, **kwargs).
    PER_ENV_METHODS = {
        "episode_plan": lambda self, game, *a, **kw: self.episode_plan(game, *a, **kw),
        "episode_scenario": lambda self, game: self.sim.episode_scenario(game),
    }

    def _game(self, i: int) -> int:
        """The game (simulator row) of VecEnv slot ``i``."""
        return i

    def _reset_infos(self, slots: Sequence[int]) -> list[dict[str, Any]]:
        """CoISAC-v0's reset info of each slot's game (:func:`coisac_env.info.info_rows`)."""
        return info_rows(self.sim, None, [self._game(int(i)) for i in slots])

    def _reset_sim(self) -> None:
        for i, options in enumerate(self._options):
            check_reset_options(options, where=f"reset: env {i}")
        for g, seed in enumerate(self._game_seeds()):
            if seed is not None:
                self._rngs[g] = np.random.default_rng(seed)
        self.sim.reset(rngs=self._rngs)
        self._reset_seeds()
        self._reset_options()
        self.reset_infos = self._reset_infos(range(self.num_envs))

    def _auto_reset(self, games_done: np.ndarray, slots_done: np.ndarray) -> None:
        """Reset the finished games and refresh their slots' ``reset_infos``."""
        self.sim.reset(mask=games_done, rngs=self._rngs)
        slots = np.flatnonzero(slots_done)
        for i, info in zip(slots, self._reset_infos(slots), strict=True):
            self.reset_infos[i] = info

    def _advance(self, vel: np.ndarray, delta: np.ndarray):
        res = self.sim.step(vel, delta)
        reward = step_rewards(res, self.sim, self.rate_scale, self.separation_penalty, self.mi_penalty)
        return res, reward.astype(np.float32)

    def episode_plan(self, game: int = 0, scheme: str = "env") -> Plan:
        """Game ``game``'s current episode as a plan (before its auto-reset: see ``infos``)."""
        return self.sim.episode_plan(game, scheme=scheme)

    def _describe(self, i: int) -> str:
        """Names the flat index ``i`` of the (num_envs, A) action batch."""
        width = int(np.prod(self.action_space.shape))
        return f"actions: env {i // width}, entry {i % width}"

    def _check_actions(self, actions: Any) -> np.ndarray:
        """The (num_envs, A) batch as float64, or InputError (see the module docstring)."""
        a = action_array(actions, (self.num_envs, *self.action_space.shape), "actions")
        finite = np.isfinite(a)
        if not finite.all():
            bad = int(np.flatnonzero(~finite.ravel())[0])
            raise InputError(f"{self._describe(bad)}: must be finite, got {float(a.flat[bad])!r}")
        return a.astype(np.float64, copy=False)

    # --- VecEnv plumbing -------------------------------------------------------------------
    def step_async(self, actions: np.ndarray) -> None:
        self._actions = None
        self._actions = self._check_actions(actions)

    def close(self) -> None:
        pass

    def get_attr(self, attr_name: str, indices=None) -> list[Any]:
        return [getattr(self, attr_name, None) for _ in self._get_indices(indices)]

    def set_attr(self, attr_name: str, value: Any, indices=None) -> None:
        chosen = set(self._get_indices(indices))
        if chosen != set(range(self.num_envs)):
            raise InputError(f"set_attr: {attr_name!r} is shared by every env of this VecEnv (one simulator); "
                             f"it cannot be set for envs {sorted(chosen)} alone")  # fmt: skip
        setattr(self, attr_name, value)

    def env_method(self, method_name: str, *method_args, indices=None, **method_kwargs) -> list[Any]:
        method = self.PER_ENV_METHODS.get(method_name)
        if method is None:
            raise InputError(f"env_method: {method_name!r} is not a per-environment method of this VecEnv "
                             f"(known: {', '.join(self.PER_ENV_METHODS)})")  # fmt: skip
        return [method(self, self._game(i), *method_args, **method_kwargs) for i in self._get_indices(indices)]

    def env_is_wrapped(self, wrapper_class: type[gym.Wrapper], indices=None) -> list[bool]:
        return [False for _ in self._get_indices(indices)]

    def get_images(self) -> Sequence[np.ndarray | None]:
        return [None for _ in range(self.num_envs)]


class CoISACBatchedEnv(_BatchedBase):
    """``n_envs`` CoISAC-v0 environments in one batched simulator (SB3's VecEnv contract, without SB3).

    Args:
        n_envs: number of environments.
        **kwargs: CoISAC-v0's keyword arguments (``scenario``, ``mi_min_bits``, ``power``,
            ``mi_shield``, ``randomize``, ``replay``, ``replay_mode``, ``rate_scale``,
            ``separation_penalty``, ``mi_penalty``, ``channel_redraw``); no rendering.

    ``infos[i]`` has ``sum_rate``, ``rate_per_uav``, ``mi_slot_bits``, ``mi_bits``, ``delta``,
    ``separation_m``, ``mi_shortfall_bits``, ``episode_sum_rate`` (CoISAC-v0's meanings),
    plus ``terminal_observation`` and ``TimeLimit.truncated`` at episode ends.
    """

    def __init__(self, n_envs: int, **kwargs: Any) -> None:
        super().__init__(
            n_envs,
            n_envs,
            lambda sc, layout: spaces.Box(layout.low, layout.high, dtype=np.float32),
            lambda sc: spaces.Box(-1.0, 1.0, shape=(2 * sc.num_uavs + 1,), dtype=np.float32),
            **kwargs,
        )

    def _game_seeds(self) -> list[int | None]:
        return list(self._seeds)

    def reset(self) -> np.ndarray:
        self._reset_sim()
        return self.layout.build(self.sim)

    def step_wait(self):
        if self._actions is None:
            raise RuntimeError("step_wait: no actions (call step_async first)")
        vel, delta = action_to_controls(self._actions, self.sim.scenario, self._describe)
        res, reward = self._advance(vel, delta)
        obs = self.layout.build(self.sim)
        done = res.done.copy()
        infos = info_rows(self.sim, res)  # CoISAC-v0's info of every environment
        if done.any():
            for i in np.flatnonzero(done):
                infos[i]["terminal_observation"] = obs[i].copy()
                infos[i]["TimeLimit.truncated"] = False
            self._auto_reset(done, done)
            obs = self.layout.build(self.sim)
        return obs, reward, done, infos


class SharedUAVBatchedEnv(_BatchedBase):
    """Parameter sharing over UAV agents: ``n_games * K`` VecEnv slots, slot g * K + k is UAV k of game g.

    Args:
        n_games: number of parallel missions.
        scheduler: ``"vote"``, a constant delta in [0, 1], or ``f(global_obs) -> delta``.
        **kwargs: CoISAC-v0's keyword arguments.

    Observation: the UAV's local observation (:mod:`coisac_env.parallel_env`) followed by a
    one-hot agent id (K). Action: ``Box(-1, 1, (3,))`` with ``"vote"`` (velocity, delta
    vote), else ``Box(-1, 1, (2,))``. Reward: the game's team reward, to every UAV.
    """

    def __init__(
        self, n_games: int = 1, scheduler: str | float | Callable[[np.ndarray], np.ndarray] = "vote", **kwargs: Any
    ) -> None:
        if isinstance(scheduler, str) and scheduler != "vote":
            raise InputError(f"scheduler: expected 'vote', a number in [0, 1] or a callable, got {scheduler!r}")
        if not (isinstance(scheduler, str) or callable(scheduler)):
            ok = isinstance(scheduler, (int, float, np.integer, np.floating)) and not isinstance(scheduler, bool)
            if not (ok and 0.0 <= float(scheduler) <= 1.0):
                raise InputError(f"scheduler: expected 'vote', a number in [0, 1] or a callable, got {scheduler!r}")
        self.scheduler = scheduler
        vote = scheduler == "vote"

        def obs_space(sc, layout):
            base = local_observation_space(sc)
            low = np.concatenate([base.low, np.zeros(sc.num_uavs, dtype=np.float32)])
            high = np.concatenate([base.high, np.ones(sc.num_uavs, dtype=np.float32)])
            return spaces.Box(low, high, dtype=np.float32)

        k = resolve_scenario(kwargs.get("scenario", "paper-1")).num_uavs
        super().__init__(
            n_games,
            n_games * k,
            obs_space,
            lambda sc: spaces.Box(-1.0, 1.0, shape=(3 if vote else 2,), dtype=np.float32),
            **kwargs,
        )
        self.k = k
        self._ids = np.broadcast_to(np.eye(k, dtype=np.float32), (n_games, k, k))

    def _game(self, i: int) -> int:
        return i // self.k

    def _game_seeds(self) -> list[int | None]:
        # the seed of game g is the seed given to its first UAV slot
        return [self._seeds[g * self.k] for g in range(self.n_games)]

    def _obs(self) -> np.ndarray:
        local = local_observations(self.sim, self.layout)  # (G, K, D)
        return np.concatenate([local, self._ids], axis=-1).reshape(self.num_envs, -1)

    def reset(self) -> np.ndarray:
        self._reset_sim()
        return self._obs()

    def _describe(self, i: int) -> str:
        width = int(np.prod(self.action_space.shape))
        slot = i // width
        return f"actions: env {slot} (game {slot // self.k}, uav_{slot % self.k}), entry {i % width}"

    def step_wait(self):
        if self._actions is None:
            raise RuntimeError("step_wait: no actions (call step_async first)")
        g, k = self.n_games, self.k
        a = np.clip(self._actions.reshape(g, k, -1), -1.0, 1.0)
        if self.scheduler == "vote":
            delta_a = a[..., 2].mean(axis=-1)
        elif callable(self.scheduler):
            out = action_array(self.scheduler(self.layout.build(self.sim)), (g,), "scheduler's delta")
            if not np.isfinite(out).all():
                raise InputError(f"scheduler's delta: must be finite, got {out.tolist()!r}")
            delta_a = 2.0 * out.astype(float) - 1.0
        else:
            delta_a = np.full(g, 2.0 * float(self.scheduler) - 1.0)
        flat = np.concatenate([a[..., :2].reshape(g, 2 * k), delta_a[:, None]], axis=-1)
        vel, delta = action_to_controls(flat, self.sim.scenario)
        res, reward = self._advance(vel, delta)
        obs = self._obs()
        done = np.repeat(res.done, k)
        rewards = np.repeat(reward, k)
        infos = info_rows(self.sim, res, [i // k for i in range(self.num_envs)])  # each UAV its game's info
        for i, info in enumerate(infos):
            info["agent"] = f"uav_{i % k}"
        if res.done.any():
            for i in np.flatnonzero(done):
                infos[i]["terminal_observation"] = obs[i].copy()
                infos[i]["TimeLimit.truncated"] = False
            self._auto_reset(res.done, done)
            obs = self._obs()
        return obs, rewards, done, infos
