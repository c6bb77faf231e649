"""CoISAC-v0 as a Gymnasium ``VectorEnv`` on the batched simulator.

``gym.make_vec("CoISAC-v0", num_envs=n, vectorization_mode="vector_entry_point", **kwargs)``
builds :class:`CoISACVectorEnv`: ``n`` CoISAC-v0 environments stepped by one
:class:`~coisac_env.sim.Simulator` with ``n`` rows (one vectorized physics call per step),
with the same transitions as ``gym.vector.SyncVectorEnv`` of ``n`` CoISAC-v0 envs (tested):

* ``reset(seed=s)`` seeds environment i with ``s + i`` (a list gives one seed per
  environment; None draws fresh entropy), as ``SyncVectorEnv`` does;
* autoreset mode ``NEXT_STEP`` (Gymnasium's default): the step after an episode's last one
  resets that environment (its action is ignored, reward 0, not terminated) and returns the
  first observation of the next episode. Every episode lasts exactly N steps and the
  environments start together, so they always end together and reset together;
* observations (n, 6K + 2M + 3) float32, actions (n, 2K + 1), rewards (n,) float64,
  terminations and truncations (n,) bool (truncation never happens);
* ``infos``: CoISAC-v0's info keys as arrays over the environments, each with its ``_key``
  mask (Gymnasium's vector info convention): the step keys (``slot``, ``rate_per_uav``
  (n, K), ``sum_rate``, ...) are masked off in the environments reset by that call.

Keyword arguments are CoISAC-v0's (``scenario``, ``mi_min_bits``, ``power``, ``mi_shield``,
``randomize``, ``replay``, ``replay_mode``, ``rate_scale``, ``separation_penalty``,
``mi_penalty``, ``channel_redraw``), checked the same way; ``render_mode`` must be None. Actions are checked
before anything changes (shape ``(n, 2K + 1)`` exactly, real dtype, finite), as in the other
views. ``reset(options=...)`` takes no options: anything but None or ``{}`` raises
:class:`~coisac_env.errors.InputError` naming it.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium import spaces
from gymnasium.utils import seeding
from gymnasium.vector import AutoresetMode
from gymnasium.vector.utils import batch_space

from coisac_env.errors import InputError
from coisac_env.gym_env import (
    SIM_OPTIONS,
    ObservationLayout,
    action_array,
    action_to_controls,
    check_env_options,
    check_reset_options,
    make_simulator,
    step_rewards,
)
from coisac_env.info import info_columns
from coisac_env.plan import Plan

__all__ = ["CoISACVectorEnv", "check_reset_options"]


class CoISACVectorEnv(gym.vector.VectorEnv):
    """``num_envs`` CoISAC-v0 environments in one batched simulator (see the module docstring).

    Args:
        num_envs: number of environments (>= 1).
        **kwargs: CoISAC-v0's keyword arguments.
    """

    metadata = {"render_modes": [], "autoreset_mode": AutoresetMode.NEXT_STEP}

    def __init__(self, num_envs: int = 1, **kwargs: Any) -> None:
        if isinstance(num_envs, bool) or not isinstance(num_envs, (int, np.integer)) or num_envs < 1:
            raise InputError(f"num_envs: expected an integer >= 1, got {num_envs!r}")
        check_env_options(kwargs)
        if kwargs.get("render_mode") is not None:
            raise InputError(f"render_mode: the vector env does not render, got {kwargs['render_mode']!r}")
        sim_kwargs = {k: kwargs[k] for k in SIM_OPTIONS if k in kwargs}
        sim_kwargs.setdefault("scenario", "paper-1")
        self.num_envs = int(num_envs)
        self.sim = make_simulator(n_envs=self.num_envs, **sim_kwargs)
        sc = self.sim.scenario
        rs = kwargs.get("rate_scale")
        self.rate_scale = 1.0 / (10.0 * sc.num_uavs) if rs is None else float(rs)
        self.separation_penalty = float(kwargs.get("separation_penalty", 1.0))
        self.mi_penalty = float(kwargs.get("mi_penalty", 50.0))
        self.layout = ObservationLayout(sc)
        self.render_mode = None
        self.single_observation_space = spaces.Box(self.layout.low, self.layout.high, dtype=np.float32)
        self.single_action_space = spaces.Box(-1.0, 1.0, shape=(2 * sc.num_uavs + 1,), dtype=np.float32)
        self.observation_space = batch_space(self.single_observation_space, self.num_envs)
        self.action_space = batch_space(self.single_action_space, self.num_envs)
        self._rngs = [seeding.np_random()[0] for _ in range(self.num_envs)]
        self._autoreset = np.zeros(self.num_envs, dtype=bool)
        self._started = False

    # --- Gymnasium API -----------------------------------------------------------------------
    def reset(self, *, seed: int | Sequence[int | None] | None = None, options: dict[str, Any] | None = None):
        check_reset_options(options)
        seeds = self._seeds(seed)
        for i, s in enumerate(seeds):
            if s is not None:
                self._rngs[i] = seeding.np_random(s)[0]
        if seed is not None:
            self._np_random, self._np_random_seed = seeding.np_random(seeds[0])
        self.sim.reset(rngs=self._rngs)
        self._autoreset[:] = False
        self._started = True
        return self.layout.build(self.sim), self._reset_info()

    def step(self, actions: Any):
        if not self._started:
            raise InputError("step: call reset() first")
        a = action_array(actions, self.action_space.shape, "actions")
        n = self.num_envs
        if self._autoreset.all():  # every episode ended on the last call: this one starts the next
            self.sim.reset(rngs=self._rngs)
            self._autoreset[:] = False
            zeros = np.zeros(n, dtype=bool)
            return self.layout.build(self.sim), np.zeros(n), zeros, zeros.copy(), self._reset_info()
        vel, delta = action_to_controls(a, self.sim.scenario, self._describe)
        res = self.sim.step(vel, delta)
        reward = step_rewards(res, self.sim, self.rate_scale, self.separation_penalty, self.mi_penalty)
        terminated = res.done.astype(bool)
        self._autoreset = terminated.copy()
        info = self._with_masks(info_columns(self.sim, res))
        return self.layout.build(self.sim), reward.astype(float), terminated, np.zeros(n, dtype=bool), info

    def close_extras(self, **kwargs: Any) -> None:
        pass

    # --- helpers ---------------------------------------------------------------------------
    def _seeds(self, seed: int | Sequence[int | None] | None) -> list[int | None]:
        if seed is None:
            return [None] * self.num_envs
        if isinstance(seed, (int, np.integer)) and not isinstance(seed, bool):
            return [int(seed) + i for i in range(self.num_envs)]
        seeds = list(seed)
        if len(seeds) != self.num_envs:
            raise InputError(f"reset: seed: expected {self.num_envs} seeds, got {len(seeds)}")
        return seeds

    def _reset_info(self) -> dict[str, Any]:
        return self._with_masks(info_columns(self.sim))

    def _with_masks(self, columns: dict[str, np.ndarray]) -> dict[str, Any]:
        """Gymnasium's vector info: each key's array and its ``_key`` mask (every env has it)."""
        info: dict[str, Any] = {}
        for key, value in columns.items():
            info[key] = value
            info[f"_{key}"] = np.ones(self.num_envs, dtype=bool)
        return info

    def _describe(self, i: int) -> str:
        width = int(self.single_action_space.shape[0])
        return f"actions: env {i // width}, entry {i % width}"

    def episode_plan(self, env: int = 0, scheme: str = "env") -> Plan:
        """Environment ``env``'s current episode as a plan (see CoISAC-v0's ``episode_plan``)."""
        return self.sim.episode_plan(env, scheme=scheme)
